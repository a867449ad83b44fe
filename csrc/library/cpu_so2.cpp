// The CPU kernels of SO2 (library/cpu_kernels.h).
#include "groups/so2/so2.h"
#include "library/cpu_kernels.h"

void torchlie::add_cpu_kernels_so2(KernelSink& sink) { add_cpu_kernels<SO2>(sink, "so2"); }
