// The CPU kernels of SE2 (library/register_cpu.h).
#include "groups/se2/se2.h"
#include "library/register_cpu.h"

TORCH_LIBRARY_IMPL(torchlie, CPU, m) { torchlie::register_cpu_kernels<torchlie::SE2>(m, "se2"); }
