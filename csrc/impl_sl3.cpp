// CPU kernels of SL3 (one translation unit per group so the build compiles in parallel).
#include <torch/library.h>

#include "groups/sl3.h"
#include "kernels.h"

TORCH_LIBRARY_IMPL(torchlie, CPU, m) { torchlie::register_cpu_kernels<torchlie::SL3>(m, "sl3"); }
