// CPU kernels of SE3 (one translation unit per group so the build compiles in parallel).
#include <torch/library.h>

#include "groups/se3.h"
#include "kernels.h"

TORCH_LIBRARY_IMPL(torchlie, CPU, m) { torchlie::register_cpu_kernels<torchlie::SE3>(m, "se3"); }
