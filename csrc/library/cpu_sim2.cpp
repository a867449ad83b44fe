// The CPU kernels of Sim2 (library/cpu_kernels.h).
#include "groups/sim2/sim2.h"
#include "library/cpu_kernels.h"

void torchlie::add_cpu_kernels_sim2(KernelSink& sink) { add_cpu_kernels<Sim2>(sink, "sim2"); }
