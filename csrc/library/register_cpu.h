// The CPU kernels of one group, registered from the op table (library/ops.def): Ops<G>::<op> and
// Ops<G>::<op>_backward (batch/ops.h) under torchlie::<key>_<op> and torchlie::<key>_<op>_backward.
// Each group's registration is its own translation unit (library/cpu_<key>.cpp), so the build
// compiles the groups in parallel.
#pragma once
#include <torch/library.h>

#include <string>

#include "batch/ops.h"

namespace torchlie {

template <class G>
void register_cpu_kernels(torch::Library& m, const std::string& key) {
  using O = Ops<G>;
  // m.impl takes the name as const char*: each std::string lives until its impl() returns
#define TORCHLIE_OP(op, Fn, kind, fwd, bwd)                    \
  m.impl((key + "_" #op).c_str(), TORCH_FN(O::op));           \
  m.impl((key + "_" #op "_backward").c_str(), TORCH_FN(O::op##_backward));
#define TORCHLIE_FORWARD_OP(op, fwd) m.impl((key + "_" #op).c_str(), TORCH_FN(O::op));
#include "library/ops.def"
#undef TORCHLIE_OP
#undef TORCHLIE_FORWARD_OP
}

}  // namespace torchlie
