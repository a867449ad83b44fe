// The CPU kernels of SE3 (library/register_cpu.h).
#include "groups/se3/se3.h"
#include "library/register_cpu.h"

TORCH_LIBRARY_IMPL(torchlie, CPU, m) { torchlie::register_cpu_kernels<torchlie::SE3>(m, "se3"); }
