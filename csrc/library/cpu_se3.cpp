// The CPU kernels of SE3 (library/cpu_kernels.h).
#include "groups/se3/se3.h"
#include "library/cpu_kernels.h"

void torchlie::add_cpu_kernels_se3(KernelSink& sink) { add_cpu_kernels<SE3>(sink, "se3"); }
