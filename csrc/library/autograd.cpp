// Autograd kernels of the forward ops, in C++: TORCH_LIBRARY_IMPL(torchlie, Autograd, m).
//
// Every differentiable forward op torchlie::<key>_<op> gets a torch::autograd::Function whose
// forward calls the op below autograd and saves its inputs (and, for exp / log, the output),
// and whose backward calls torchlie::<key>_<op>_backward. Doing this in C++ instead of a Python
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
#include <torch/library.h>

#include <array>
#include <string>
#include <utility>


namespace torchlie {
namespace autograd {

// Tags naming the groups, so that a graph node reads e.g.
// torch::autograd::CppNode<torchlie::autograd::Exp<torchlie::autograd::SE3>>.
#define TORCHLIE_GROUP(Type, group_key)            \
  struct Type {                                    \
    static constexpr const char* key = #group_key; \
  };
#include "library/groups.def"
#undef TORCHLIE_GROUP

// (a named namespace: the Functions below, of external linkage, derive from these)
namespace detail {

using at::Tensor;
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

template <class Sig>
c10::TypedOperatorHandle<Sig> find_op(const std::string& name) {
  return c10::Dispatcher::singleton().findSchemaOrThrow(("torchlie::" + name).c_str(), "").typed<Sig>();
}

// The dispatcher handles of one (group, op): looked up on first use (the schemas are registered
// by static initialisers of another translation unit, so not at this one's static init).
template <class G, int O, class FwdSig, class BwdSig>
struct Handles {
  static std::string name() { return std::string(G::key) + "_" + kOpNames[O]; }
  static const c10::TypedOperatorHandle<FwdSig>& fwd() {
    static const auto h = find_op<FwdSig>(std::string(G::key) + "_" + kOpNames[O]);
    return h;
  }
  static const c10::TypedOperatorHandle<BwdSig>& bwd() {
    static const auto h = find_op<BwdSig>(std::string(G::key) + "_" + kOpNames[O] + "_backward");
    return h;
  }
};

// The differentiable backward (grad mode on inside backward): torchlie::reference_backward.
variable_list reference_backward(const char* group, int op, variable_list args, int64_t kind) {
  static const auto h =
      find_op<std::vector<Tensor>(c10::string_view, c10::string_view, at::TensorList, int64_t)>(
          "reference_backward");
  return h.call(group, kOpNames[op], args, kind);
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

// The Autograd kernel of Function Fn. Without grad (grad mode off, or no input requiring grad) it
// goes straight to the kernel below autograd: no graph node is allocated.
template <class Fn, class... Args>
Tensor autograd_kernel(Args... args) {
  TORCH_CHECK_NOT_IMPLEMENTED(!any_forward_grad(args...), "torchlie::", Fn::H::name(),
                              ": forward-mode AD (forward_ad dual tensors, torch.func.jvp, jacfwd) is not "
                              "implemented for the registered op; call it through the namespace objects "
                              "(torchlie.SE3.exp, ...), which support it");
  if (!at::GradMode::is_enabled() || !any_requires_grad(args...)) {
    at::AutoDispatchBelowADInplaceOrView below;
    return Fn::H::fwd().call(args...);
  }
  return Fn::apply(args...);
}

// The kinds of Function of the op table (library/ops.def).

// exp (saves v and X), log (saves X and v): backward(input, output, grad)
template <class G, int O, class Self>
struct SavesOutputFn : torch::autograd::Function<Self> {
  using H = Handles<G, O, Tensor(const Tensor&), Tensor(const Tensor&, const Tensor&, const Tensor&)>;

  static Tensor kernel(const Tensor& x) { return autograd_kernel<Self>(x); }
  static Tensor forward(AutogradContext* ctx, const Tensor& x) {
    at::AutoDispatchBelowADInplaceOrView below;
    Tensor y = H::fwd().call(x);
    ctx->save_for_backward({x, y});
    return y;
  }
  static variable_list backward(AutogradContext* ctx, variable_list grads) {
    auto s = ctx->get_saved_variables();
    if (at::GradMode::is_enabled()) return reference_backward(G::key, O, {s[0], s[1], grads[0]}, 0);
    at::AutoDispatchBelowADInplaceOrView below;
    return {H::bwd().call(s[0], s[1], grads[0])};
  }
};

// one input, one saved tensor (its input, or with kSavesOutput its output): backward(saved, grad)
template <class G, int O, class Self, bool kSavesOutput>
struct UnarySavingFn : torch::autograd::Function<Self> {
  using H = Handles<G, O, Tensor(const Tensor&), Tensor(const Tensor&, const Tensor&)>;

  static Tensor kernel(const Tensor& x) { return autograd_kernel<Self>(x); }
  static Tensor forward(AutogradContext* ctx, const Tensor& x) {
    at::AutoDispatchBelowADInplaceOrView below;
    Tensor y = H::fwd().call(x);
    ctx->save_for_backward({kSavesOutput ? y : x});
    return y;
  }
  static variable_list backward(AutogradContext* ctx, variable_list grads) {
    auto s = ctx->get_saved_variables();
    if (at::GradMode::is_enabled()) return reference_backward(G::key, O, {s[0], grads[0]}, 0);
    at::AutoDispatchBelowADInplaceOrView below;
    return {H::bwd().call(s[0], grads[0])};
  }
};
// inv saves its output Y (the gradient is -Y^T g Y^T); adjoint saves X
template <class G, int O, class Self>
using InvFn = UnarySavingFn<G, O, Self, true>;
template <class G, int O, class Self>
using UnaryFn = UnarySavingFn<G, O, Self, false>;

// compose, act, act_jacobian, adjoint_apply, adjoint_transpose_apply: backward(X, b, grad) -> (gX, gb)
template <class G, int O, class Self>
struct BinaryFn : torch::autograd::Function<Self> {
  using H = Handles<G, O, Tensor(const Tensor&, const Tensor&),
                    std::tuple<Tensor, Tensor>(const Tensor&, const Tensor&, const Tensor&)>;

  static Tensor kernel(const Tensor& X, const Tensor& b) { return autograd_kernel<Self>(X, b); }
  static Tensor forward(AutogradContext* ctx, const Tensor& X, const Tensor& b) {
    at::AutoDispatchBelowADInplaceOrView below;
    Tensor y = H::fwd().call(X, b);
    ctx->save_for_backward({X, b});
    return y;
  }
  static variable_list backward(AutogradContext* ctx, variable_list grads) {
    auto s = ctx->get_saved_variables();
    if (at::GradMode::is_enabled()) return reference_backward(G::key, O, {s[0], s[1], grads[0]}, 0);
    at::AutoDispatchBelowADInplaceOrView below;
    auto [gX, gb] = H::bwd().call(s[0], s[1], grads[0]);
    return {gX, gb};
  }
};

// jacobian(v, kind): backward(v, grad, kind)
template <class G, int O, class Self>
struct JacobianFn : torch::autograd::Function<Self> {
  using H = Handles<G, O, Tensor(const Tensor&, int64_t), Tensor(const Tensor&, const Tensor&, int64_t)>;

  static Tensor kernel(const Tensor& v, int64_t kind) { return autograd_kernel<Self>(v, kind); }
  static Tensor forward(AutogradContext* ctx, const Tensor& v, int64_t kind) {
    at::AutoDispatchBelowADInplaceOrView below;
    Tensor J = H::fwd().call(v, kind);
    ctx->save_for_backward({v});
    ctx->saved_data["kind"] = kind;
    return J;
  }
  static variable_list backward(AutogradContext* ctx, variable_list grads) {
    auto s = ctx->get_saved_variables();
    const int64_t kind = ctx->saved_data["kind"].toInt();
    if (at::GradMode::is_enabled()) {
      auto r = reference_backward(G::key, O, {s[0], grads[0]}, kind);
      return {r[0], Tensor()};
    }
    at::AutoDispatchBelowADInplaceOrView below;
    return {H::bwd().call(s[0], grads[0], kind), Tensor()};
  }
};

}  // namespace detail

// The Functions by name (the name of a graph node, e.g. in a grad_fn or an anomaly trace:
// torch::autograd::CppNode<torchlie::autograd::Exp<torchlie::autograd::SE3>>).
#define TORCHLIE_OP(op, Fn, kind, fwd, bwd) \
  template <class G>                        \
  struct Fn : detail::kind<G, detail::k_##op, Fn<G>> {};
#define TORCHLIE_FORWARD_OP(op, fwd)
#include "library/ops.def"
#undef TORCHLIE_OP
#undef TORCHLIE_FORWARD_OP

namespace {

template <class G>
void register_group(torch::Library& m) {
  // m.impl takes the name as const char*: each std::string lives until its impl() returns
#define TORCHLIE_OP(op, Fn, kind, fwd, bwd) m.impl((std::string(G::key) + "_" #op).c_str(), TORCH_FN(Fn<G>::kernel));
#define TORCHLIE_FORWARD_OP(op, fwd)
#include "library/ops.def"
#undef TORCHLIE_OP
#undef TORCHLIE_FORWARD_OP
}

}  // namespace
}  // namespace autograd
}  // namespace torchlie

// The Autograd alias key: CPU tensors and meta / fake tensors (torch.compile) take the same
// path. Other devices are served by the Python reference (torchlie/_group.py never sends them
// to these ops).
TORCH_LIBRARY_IMPL(torchlie, Autograd, m) {
  using namespace torchlie::autograd;
#define TORCHLIE_GROUP(Type, key) register_group<Type>(m);
#include "library/groups.def"
#undef TORCHLIE_GROUP
}
