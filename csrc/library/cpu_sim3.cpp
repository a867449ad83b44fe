// The CPU kernels of Sim3 (library/register_cpu.h).
#include "groups/sim3/sim3.h"
#include "library/register_cpu.h"

TORCH_LIBRARY_IMPL(torchlie, CPU, m) { torchlie::register_cpu_kernels<torchlie::Sim3>(m, "sim3"); }
