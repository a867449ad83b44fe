// The CPU kernels of Sim2 (library/register_cpu.h).
#include "groups/sim2/sim2.h"
#include "library/register_cpu.h"

TORCH_LIBRARY_IMPL(torchlie, CPU, m) { torchlie::register_cpu_kernels<torchlie::Sim2>(m, "sim2"); }
