// The CPU kernels of Sim3 (library/cpu_kernels.h).
#include "groups/sim3/sim3.h"
#include "library/cpu_kernels.h"

void torchlie::add_cpu_kernels_sim3(KernelSink& sink) { add_cpu_kernels<Sim3>(sink, "sim3"); }
