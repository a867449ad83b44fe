// The CPU kernels of one group, from the op table (library/ops.def): Ops<G>::<op> and
// Ops<G>::<op>_backward (batch/ops.h) under torchlie::<key>_<op> and torchlie::<key>_<op>_backward.
// Each group's kernels are their own translation unit (library/cpu_<key>.cpp), so the build
// compiles the groups in parallel; library/registration.cpp registers them.
#pragma once
#include <string>

#include "batch/ops.h"
#include "library/kernel_sink.h"

namespace torchlie {

template <class G>
void add_cpu_kernels(KernelSink& sink, const std::string& key) {
  using O = Ops<G>;
  // add() takes the name as const char*: each std::string lives until its add() returns
#define TORCHLIE_OP(op, Fn, kind, fwd, bwd)            \
  sink.add((key + "_" #op).c_str(), &O::op);          \
  sink.add((key + "_" #op "_backward").c_str(), &O::op##_backward);
#define TORCHLIE_FORWARD_OP(op, fwd) sink.add((key + "_" #op).c_str(), &O::op);
#define TORCHLIE_FUSED_OP(op, fwd, bwd)              \
  sink.add((key + "_" #op).c_str(), &O::op);          \
  sink.add((key + "_" #op "_backward").c_str(), &O::op##_backward);
#include "library/ops.def"
#undef TORCHLIE_OP
#undef TORCHLIE_FORWARD_OP
#undef TORCHLIE_FUSED_OP
}

}  // namespace torchlie
