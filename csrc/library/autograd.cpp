// Autograd kernels of the forward ops, in C++ (registered under the Autograd key by
// library/registration.cpp).
//
// Every differentiable op of the table has a torch::autograd::Function, one for all groups, whose
// forward calls torchlie::<key>_<op> below autograd and saves its inputs (and, for exp / log,
// the output), and whose backward calls torchlie::<key>_<op>_backward. Doing this in C++ instead of a Python
// torch.autograd.Function removes the Python frames, the ctx object and the saved_tensors
// unpacking from every differentiable call: at B = 1 the SE3 exp forward + sum + backward
// costs about what a built-in ATen op costs (README, "Small batches").
//
// Higher-order gradients: a backward that runs with grad mode on (autograd.grad with
// create_graph=True, gradgradcheck) must itself be differentiable. The C++ backward ops are
// not, so there the backward calls torchlie::reference_backward, whose only kernel is the
// CompositeImplicitAutograd one registered in torchlie/_ops.py: the pure-PyTorch backward
// formulas of torchlie.reference, recorded by autograd like any composition of torch ops.
//
// The ops, their Functions and what each saves come from the op table (library/ops.def).
// torch.compile (AOTAutograd) traces the backward with grad mode off, so compiled graphs hold
// the C++ backward ops.
#include <ATen/core/dispatch/Dispatcher.h>
#include <torch/csrc/autograd/custom_function.h>
#include <torch/csrc/autograd/forward_grad.h>
#include <torch/csrc/autograd/variable.h>

#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "library/kernel_sink.h"

namespace torchlie {
namespace autograd {

// the groups of the table, by index (library/groups.def)
enum Group : int64_t {
#define TORCHLIE_GROUP(Type, key) k_##key,
#include "library/groups.def"
#undef TORCHLIE_GROUP
  kGroups
};
constexpr const char* kGroupKeys[] = {
#define TORCHLIE_GROUP(Type, key) #key,
#include "library/groups.def"
#undef TORCHLIE_GROUP
};

// (a named namespace: the Functions below, of external linkage, derive from these)
namespace detail {

using torch::autograd::AutogradContext;
using torch::autograd::variable_list;

// the differentiable ops of the table, by index
enum Op : int {
#define TORCHLIE_OP(op, Fn, kind, fwd, bwd) k_##op,
#define TORCHLIE_FORWARD_OP(op, fwd)
#include "library/ops.def"
#undef TORCHLIE_OP
#undef TORCHLIE_FORWARD_OP
};
constexpr const char* kOpNames[] = {
#define TORCHLIE_OP(op, Fn, kind, fwd, bwd) #op,
#define TORCHLIE_FORWARD_OP(op, fwd)
#include "library/ops.def"
#undef TORCHLIE_OP
#undef TORCHLIE_FORWARD_OP
};

inline std::string op_name(int64_t group, int op) { return std::string(kGroupKeys[group]) + "_" + kOpNames[op]; }

template <class Sig>
c10::TypedOperatorHandle<Sig> find_op(const std::string& name) {
  return c10::Dispatcher::singleton().findSchemaOrThrow(("torchlie::" + name).c_str(), "").typed<Sig>();
}

// The dispatcher handles of op O (forward and backward) of every group: looked up on first use
// (the schemas are registered by static initialisers of another translation unit, so not at this
// one's static init).
template <int O, class FwdSig, class BwdSig>
struct Handles {
  struct Pair {
    c10::TypedOperatorHandle<FwdSig> fwd;
    c10::TypedOperatorHandle<BwdSig> bwd;
  };
  static const Pair& of(int64_t group) {
    static const std::vector<Pair> table = [] {
      std::vector<Pair> t;
      for (int64_t g = 0; g < kGroups; ++g)
        t.push_back({find_op<FwdSig>(op_name(g, O)), find_op<BwdSig>(op_name(g, O) + "_backward")});
      return t;
    }();
    return table[group];
  }
};

// The differentiable backward (grad mode on inside backward): torchlie::reference_backward.
variable_list reference_backward(int64_t group, int op, variable_list args, int64_t kind) {
  static const auto h =
      find_op<std::vector<Tensor>(std::string_view, std::string_view, at::TensorList, int64_t)>(
          "reference_backward");
  return h.call(kGroupKeys[group], kOpNames[op], args, kind);
}

// Does t carry a forward-mode tangent at any level (a dual tensor of torch.autograd.forward_ad,
// torch.func.jvp or jacfwd)? The Functions below have no forward-mode formula, and a tangent they
// dropped would read as zero: such calls raise instead. (The namespace objects, torchlie.SE3.exp
// etc., run forward-mode AD through their own autograd.Functions, torchlie/_transforms.py, whose
// jvp is the op's tangent formula, before it reaches these kernels.)
bool has_forward_grad(const Tensor& t) {
  const auto* meta = t.defined() ? torch::autograd::impl::get_autograd_meta(t) : nullptr;
  return meta && meta->fw_grad_ && !meta->fw_grad_->empty();
}
bool has_forward_grad(int64_t) { return false; }
bool requires_grad(const Tensor& t) { return t.requires_grad(); }
bool requires_grad(int64_t) { return false; }
template <class... Args>
bool any_requires_grad(const Args&... args) {
  return (requires_grad(args) || ...);
}
template <class... Args>
bool any_forward_grad(const Args&... args) {
  return (has_forward_grad(args) || ...);
}

// The Autograd kernel of Function Fn for a group. Without grad (grad mode off, or no input
// requiring grad) it goes straight to the kernel below autograd: no graph node is allocated.
template <class Fn, class... Args>
Tensor autograd_kernel(int64_t group, Args... args) {
  TORCH_CHECK_NOT_IMPLEMENTED(!any_forward_grad(args...), "torchlie::", op_name(group, Fn::kOp),
                              ": forward-mode AD (forward_ad dual tensors, torch.func.jvp, jacfwd) is not "
                              "implemented for the registered op; call it through the namespace objects "
                              "(torchlie.SE3.exp, ...), which support it");
  if (!at::GradMode::is_enabled() || !any_requires_grad(args...)) {
    at::AutoDispatchBelowADInplaceOrView below;
    return Fn::H::of(group).fwd.call(args...);
  }
  return Fn::apply(group, args...);
}

// The kinds of Function of the op table (library/ops.def). One Function per op serves every
// group: the forward takes the group's index as its first argument and saves it in
// ctx->saved_data["group"] for the backward (one graph-node type per op, not per (group, op),
// keeps this translation unit a fraction of the build). Each backward returns an undefined
// gradient for the group index.

// exp (saves v and X), log (saves X and v): backward(input, output, grad)
template <class Self, int O>
struct SavesOutputFn : torch::autograd::Function<Self> {
  static constexpr int kOp = O;
  using H = Handles<O, Tensor(const Tensor&), Tensor(const Tensor&, const Tensor&, const Tensor&)>;

  template <int64_t G>
  static Tensor kernel(const Tensor& x) {
    return autograd_kernel<Self>(G, x);
  }
  static Tensor forward(AutogradContext* ctx, int64_t group, const Tensor& x) {
    at::AutoDispatchBelowADInplaceOrView below;
    Tensor y = H::of(group).fwd.call(x);
    ctx->save_for_backward({x, y});
    ctx->saved_data["group"] = group;
    return y;
  }
  static variable_list backward(AutogradContext* ctx, variable_list grads) {
    auto s = ctx->get_saved_variables();
    const int64_t group = ctx->saved_data["group"].toInt();
    if (at::GradMode::is_enabled()) return {Tensor(), reference_backward(group, O, {s[0], s[1], grads[0]}, 0)[0]};
    at::AutoDispatchBelowADInplaceOrView below;
    return {Tensor(), H::of(group).bwd.call(s[0], s[1], grads[0])};
  }
};

// one input, one saved tensor (its input, or with kSavesOutput its output): backward(saved, grad)
template <class Self, int O, bool kSavesOutput>
struct UnarySavingFn : torch::autograd::Function<Self> {
  static constexpr int kOp = O;
  using H = Handles<O, Tensor(const Tensor&), Tensor(const Tensor&, const Tensor&)>;

  template <int64_t G>
  static Tensor kernel(const Tensor& x) {
    return autograd_kernel<Self>(G, x);
  }
  static Tensor forward(AutogradContext* ctx, int64_t group, const Tensor& x) {
    at::AutoDispatchBelowADInplaceOrView below;
    Tensor y = H::of(group).fwd.call(x);
    ctx->save_for_backward({kSavesOutput ? y : x});
    ctx->saved_data["group"] = group;
    return y;
  }
  static variable_list backward(AutogradContext* ctx, variable_list grads) {
    auto s = ctx->get_saved_variables();
    const int64_t group = ctx->saved_data["group"].toInt();
    if (at::GradMode::is_enabled()) return {Tensor(), reference_backward(group, O, {s[0], grads[0]}, 0)[0]};
    at::AutoDispatchBelowADInplaceOrView below;
    return {Tensor(), H::of(group).bwd.call(s[0], grads[0])};
  }
};
// inv saves its output Y (the gradient is -Y^T g Y^T); adjoint saves X
template <class Self, int O>
using InvFn = UnarySavingFn<Self, O, true>;
template <class Self, int O>
using UnaryFn = UnarySavingFn<Self, O, false>;

// compose, act, act_jacobian, adjoint_apply, adjoint_transpose_apply: backward(X, b, grad) -> (gX, gb)
template <class Self, int O>
struct BinaryFn : torch::autograd::Function<Self> {
  static constexpr int kOp = O;
  using H = Handles<O, Tensor(const Tensor&, const Tensor&),
                    std::tuple<Tensor, Tensor>(const Tensor&, const Tensor&, const Tensor&)>;

  template <int64_t G>
  static Tensor kernel(const Tensor& X, const Tensor& b) {
    return autograd_kernel<Self>(G, X, b);
  }
  static Tensor forward(AutogradContext* ctx, int64_t group, const Tensor& X, const Tensor& b) {
    at::AutoDispatchBelowADInplaceOrView below;
    Tensor y = H::of(group).fwd.call(X, b);
    ctx->save_for_backward({X, b});
    ctx->saved_data["group"] = group;
    return y;
  }
  static variable_list backward(AutogradContext* ctx, variable_list grads) {
    auto s = ctx->get_saved_variables();
    const int64_t group = ctx->saved_data["group"].toInt();
    if (at::GradMode::is_enabled()) {
      auto r = reference_backward(group, O, {s[0], s[1], grads[0]}, 0);
      return {Tensor(), r[0], r[1]};
    }
    at::AutoDispatchBelowADInplaceOrView below;
    auto [gX, gb] = H::of(group).bwd.call(s[0], s[1], grads[0]);
    return {Tensor(), gX, gb};
  }
};

// jacobian(v, kind): backward(v, grad, kind)
template <class Self, int O>
struct JacobianFn : torch::autograd::Function<Self> {
  static constexpr int kOp = O;
  using H = Handles<O, Tensor(const Tensor&, int64_t), Tensor(const Tensor&, const Tensor&, int64_t)>;

  template <int64_t G>
  static Tensor kernel(const Tensor& v, int64_t kind) {
    return autograd_kernel<Self>(G, v, kind);
  }
  static Tensor forward(AutogradContext* ctx, int64_t group, const Tensor& v, int64_t kind) {
    at::AutoDispatchBelowADInplaceOrView below;
    Tensor J = H::of(group).fwd.call(v, kind);
    ctx->save_for_backward({v});
    ctx->saved_data["group"] = group;
    ctx->saved_data["kind"] = kind;
    return J;
  }
  static variable_list backward(AutogradContext* ctx, variable_list grads) {
    auto s = ctx->get_saved_variables();
    const int64_t group = ctx->saved_data["group"].toInt();
    const int64_t kind = ctx->saved_data["kind"].toInt();
    if (at::GradMode::is_enabled()) return {Tensor(), reference_backward(group, O, {s[0], grads[0]}, kind)[0], Tensor()};
    at::AutoDispatchBelowADInplaceOrView below;
    return {Tensor(), H::of(group).bwd.call(s[0], grads[0], kind), Tensor()};
  }
};

}  // namespace detail

// The Functions by name (the name of a graph node, e.g. in a grad_fn or an anomaly trace:
// torch::autograd::CppNode<torchlie::autograd::Exp>).
#define TORCHLIE_OP(op, Fn, kind, fwd, bwd) \
  struct Fn : detail::kind<Fn, detail::k_##op> {};
#define TORCHLIE_FORWARD_OP(op, fwd)
#include "library/ops.def"
#undef TORCHLIE_OP
#undef TORCHLIE_FORWARD_OP

namespace {

template <int64_t G>
void add_group(KernelSink& sink) {
  const std::string key = kGroupKeys[G];
  // add() takes the name as const char*: each std::string lives until its add() returns
#define TORCHLIE_OP(op, Fn, kind, fwd, bwd) sink.add((key + "_" #op).c_str(), &Fn::kernel<G>);
#define TORCHLIE_FORWARD_OP(op, fwd)
#include "library/ops.def"
#undef TORCHLIE_OP
#undef TORCHLIE_FORWARD_OP
}

}  // namespace
}  // namespace autograd

// Registered under the Autograd alias key by library/registration.cpp: CPU tensors and meta /
// fake tensors (torch.compile) take the same path. Other devices are served by the Python
// reference (torchlie/_group.py never sends them to these ops).
void add_autograd_kernels(KernelSink& sink) {
#define TORCHLIE_GROUP(Type, key) autograd::add_group<autograd::k_##key>(sink);
#include "library/groups.def"
#undef TORCHLIE_GROUP
}

}  // namespace torchlie
