// The CPU kernels of SO3 (library/cpu_kernels.h).
#include "groups/so3/so3.h"
#include "library/cpu_kernels.h"

void torchlie::add_cpu_kernels_so3(KernelSink& sink) { add_cpu_kernels<SO3>(sink, "so3"); }
