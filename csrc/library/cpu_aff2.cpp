// The CPU kernels of Aff2 (library/cpu_kernels.h).
#include "groups/aff2/aff2.h"
#include "library/cpu_kernels.h"

void torchlie::add_cpu_kernels_aff2(KernelSink& sink) { add_cpu_kernels<Aff2>(sink, "aff2"); }
