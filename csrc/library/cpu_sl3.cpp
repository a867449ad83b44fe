// The CPU kernels of SL3 (library/cpu_kernels.h).
#include "groups/sl3/sl3.h"
#include "library/cpu_kernels.h"

void torchlie::add_cpu_kernels_sl3(KernelSink& sink) { add_cpu_kernels<SL3>(sink, "sl3"); }
