// The CPU kernels of Aff2 (library/register_cpu.h).
#include "groups/aff2/aff2.h"
#include "library/register_cpu.h"

TORCH_LIBRARY_IMPL(torchlie, CPU, m) { torchlie::register_cpu_kernels<torchlie::Aff2>(m, "aff2"); }
