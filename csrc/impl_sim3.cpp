// CPU kernels of Sim3 (one translation unit per group so the build compiles in parallel).
#include <torch/library.h>

#include "groups/sim3.h"
#include "kernels.h"

TORCH_LIBRARY_IMPL(torchlie, CPU, m) { torchlie::register_cpu_kernels<torchlie::Sim3>(m, "sim3"); }
