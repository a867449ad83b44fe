// CPU kernels of Aff2 (one translation unit per group so the build compiles in parallel).
#include <torch/library.h>

#include "groups/aff2.h"
#include "kernels.h"

TORCH_LIBRARY_IMPL(torchlie, CPU, m) { torchlie::register_cpu_kernels<torchlie::Aff2>(m, "aff2"); }
