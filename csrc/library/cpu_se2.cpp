// The CPU kernels of SE2 (library/cpu_kernels.h).
#include "groups/se2/se2.h"
#include "library/cpu_kernels.h"

void torchlie::add_cpu_kernels_se2(KernelSink& sink) { add_cpu_kernels<SE2>(sink, "se2"); }
