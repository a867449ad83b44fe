// CPU kernels of SE2 (one translation unit per group so the build compiles in parallel).
#include <torch/library.h>

#include "groups/se2.h"
#include "kernels.h"

TORCH_LIBRARY_IMPL(torchlie, CPU, m) { torchlie::register_cpu_kernels<torchlie::SE2>(m, "se2"); }
