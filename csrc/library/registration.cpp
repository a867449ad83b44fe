// The library's registration, in one translation unit (the only one that includes
// <torch/library.h>): one TORCH_LIBRARY block with every schema, from the op table
// (library/ops.def) for every group (library/groups.def) and the functions of no group
// (library/functions.def); and the kernels of the other units, handed over as function pointers
// (library/kernel_sink.h): the CPU kernels (library/cpu_<group>.cpp, estimation/estimation.cpp)
// and the Autograd kernels (library/autograd.cpp). The fake kernels and reference_backward's
// kernel are registered in torchlie/_ops.py.
#include <torch/library.h>

#include <string>

#include "library/kernel_sink.h"

namespace torchlie {
namespace {

// KernelSink::add as torch::Library::impl
class LibrarySink final : public KernelSink {
 public:
  explicit LibrarySink(torch::Library& m) : m_(m) {}
#define TORCHLIE_SINK_ADD(R, ...) \
  void add(const char* name, R (*kernel)(__VA_ARGS__)) override { m_.impl(name, kernel); }
  TORCHLIE_KERNEL_SIGNATURES(TORCHLIE_SINK_ADD)
#undef TORCHLIE_SINK_ADD

 private:
  torch::Library& m_;
};

}  // namespace
}  // namespace torchlie

TORCH_LIBRARY(torchlie, m) {
  const char* const keys[] = {
#define TORCHLIE_GROUP(Type, key) #key,
#include "library/groups.def"
#undef TORCHLIE_GROUP
  };
  for (const char* key : keys) {
    const std::string k = key;
#define TORCHLIE_OP(op, Fn, kind, fwd, bwd) \
  m.def((k + "_" #op fwd).c_str());         \
  m.def((k + "_" #op "_backward" bwd).c_str());
#define TORCHLIE_FORWARD_OP(op, fwd) m.def((k + "_" #op fwd).c_str());
#define TORCHLIE_FUSED_OP(op, fwd, bwd) \
  m.def((k + "_" #op fwd).c_str());     \
  m.def((k + "_" #op "_backward" bwd).c_str());
#include "library/ops.def"
#undef TORCHLIE_OP
#undef TORCHLIE_FORWARD_OP
#undef TORCHLIE_FUSED_OP
  }
  // the functions that belong to no group (library/functions.def)
#define TORCHLIE_FUNCTION(name, schema) m.def(#name schema);
#include "library/functions.def"
#undef TORCHLIE_FUNCTION
  // The differentiable backward of any op of any group (group key, op name as in the schemas
  // above, the backward op's tensor arguments, the jacobian kind or 0): what the Autograd
  // kernels (library/autograd.cpp) call when a backward runs with grad mode on. Its one kernel is
  // CompositeImplicitAutograd, in Python (torchlie/_ops.py): the formulas of torchlie.reference.
  m.def("reference_backward(str group, str op, Tensor[] args, int kind) -> Tensor[]");
}

TORCH_LIBRARY_IMPL(torchlie, CPU, m) {
  torchlie::LibrarySink sink(m);
#define TORCHLIE_GROUP(Type, key) torchlie::add_cpu_kernels_##key(sink);
#include "library/groups.def"
#undef TORCHLIE_GROUP
  torchlie::add_function_kernels(sink);
}

// The Autograd alias key: CPU tensors and meta / fake tensors (torch.compile) take the same
// path. Other devices are served by the Python reference (torchlie/_group.py never sends them
// to these ops).
TORCH_LIBRARY_IMPL(torchlie, Autograd, m) {
  torchlie::LibrarySink sink(m);
  torchlie::add_autograd_kernels(sink);
}
