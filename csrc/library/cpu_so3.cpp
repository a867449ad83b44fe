// The CPU kernels of SO3 (library/register_cpu.h).
#include "groups/so3/so3.h"
#include "library/register_cpu.h"

TORCH_LIBRARY_IMPL(torchlie, CPU, m) { torchlie::register_cpu_kernels<torchlie::SO3>(m, "so3"); }
