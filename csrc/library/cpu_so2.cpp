// The CPU kernels of SO2 (library/register_cpu.h).
#include "groups/so2/so2.h"
#include "library/register_cpu.h"

TORCH_LIBRARY_IMPL(torchlie, CPU, m) { torchlie::register_cpu_kernels<torchlie::SO2>(m, "so2"); }
