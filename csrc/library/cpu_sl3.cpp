// The CPU kernels of SL3 (library/register_cpu.h).
#include "groups/sl3/sl3.h"
#include "library/register_cpu.h"

TORCH_LIBRARY_IMPL(torchlie, CPU, m) { torchlie::register_cpu_kernels<torchlie::SL3>(m, "sl3"); }
