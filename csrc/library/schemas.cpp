// Operator schemas: one TORCH_LIBRARY block for the whole library, from the op table
// (library/ops.def) for every group (library/groups.def), and the functions of no group
// (library/functions.def). The CPU kernels are registered per group
// (library/cpu_<group>.cpp), the Autograd kernels in library/autograd.cpp, the fake kernels and
// reference_backward's kernel in torchlie/_ops.py.
#include <torch/library.h>

#include <string>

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
#include "library/ops.def"
#undef TORCHLIE_OP
#undef TORCHLIE_FORWARD_OP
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
