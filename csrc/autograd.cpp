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
// formulas of torchlie/reference.py, recorded by autograd like any composition of torch ops.
// torch.compile (AOTAutograd) traces the backward with grad mode off, so compiled graphs hold
// the C++ backward ops.
#include <ATen/core/dispatch/Dispatcher.h>
#include <torch/csrc/autograd/custom_function.h>
#include <torch/library.h>

#include <array>
#include <string>
#include <utility>

#include "op_names.h"

namespace torchlie {
namespace autograd {

// Tags naming the groups, so that a graph node reads e.g.
// torch::autograd::CppNode<torchlie::autograd::Exp<torchlie::autograd::SE3>>.
#define TORCHLIE_GROUP_TAG(Name, index) \
  struct Name {                         \
    static constexpr int kIndex = index; \
  };
TORCHLIE_GROUP_TAG(SO2, 0)
TORCHLIE_GROUP_TAG(SE2, 1)
TORCHLIE_GROUP_TAG(Sim2, 2)
TORCHLIE_GROUP_TAG(Aff2, 3)
TORCHLIE_GROUP_TAG(SL3, 4)
TORCHLIE_GROUP_TAG(SO3, 5)
TORCHLIE_GROUP_TAG(SE3, 6)
TORCHLIE_GROUP_TAG(Sim3, 7)
#undef TORCHLIE_GROUP_TAG

namespace {

using at::Tensor;
using torch::autograd::AutogradContext;
using torch::autograd::variable_list;

enum Op : int { kExp, kLog, kInv, kAdjoint, kCompose, kAct, kActJacobian, kAdjointApply, kAdjointTransposeApply, kJacobian };
constexpr const char* kOpNames[] = {"exp",     "log", "inv", "adjoint", "compose", "act", "act_jacobian",
                                    "adjoint_apply", "adjoint_transpose_apply", "jacobian"};

template <class Sig>
c10::TypedOperatorHandle<Sig> find_op(const std::string& name) {
  return c10::Dispatcher::singleton().findSchemaOrThrow(("torchlie::" + name).c_str(), "").typed<Sig>();
}

// The dispatcher handles of one (group, op): looked up on first use (the schemas are registered
// by static initialisers of another translation unit, so not at this one's static init).
template <class G, int O, class FwdSig, class BwdSig>
struct Handles {
  static const c10::TypedOperatorHandle<FwdSig>& fwd() {
    static const auto h = find_op<FwdSig>(std::string(kGroupKeys[G::kIndex]) + "_" + kOpNames[O]);
    return h;
  }
  static const c10::TypedOperatorHandle<BwdSig>& bwd() {
    static const auto h = find_op<BwdSig>(std::string(kGroupKeys[G::kIndex]) + "_" + kOpNames[O] + "_backward");
    return h;
  }
};

// The differentiable backward (grad mode on inside backward): torchlie::reference_backward.
variable_list reference_backward(int group, int op, variable_list args, int64_t kind) {
  static const auto h =
      find_op<std::vector<Tensor>(c10::string_view, c10::string_view, at::TensorList, int64_t)>(
          "reference_backward");
  return h.call(kGroupKeys[group], kOpNames[op], args, kind);
}

// exp (saves v and X), log (saves X and v): backward(input, output, grad)
template <class G, int O, class Self>
struct SavesOutputFn : torch::autograd::Function<Self> {
  using H = Handles<G, O, Tensor(const Tensor&), Tensor(const Tensor&, const Tensor&, const Tensor&)>;

  static Tensor forward(AutogradContext* ctx, const Tensor& x) {
    at::AutoDispatchBelowADInplaceOrView below;
    Tensor y = H::fwd().call(x);
    ctx->save_for_backward({x, y});
    return y;
  }
  static variable_list backward(AutogradContext* ctx, variable_list grads) {
    auto s = ctx->get_saved_variables();
    if (at::GradMode::is_enabled()) return reference_backward(G::kIndex, O, {s[0], s[1], grads[0]}, 0);
    at::AutoDispatchBelowADInplaceOrView below;
    return {H::bwd().call(s[0], s[1], grads[0])};
  }
};

// inv (saves its output Y: the gradient is -Y^T g Y^T), adjoint (saves X): backward(saved, grad)
template <class G, int O, class Self>
struct UnaryFn : torch::autograd::Function<Self> {
  using H = Handles<G, O, Tensor(const Tensor&), Tensor(const Tensor&, const Tensor&)>;
  static constexpr bool kSavesOutput = O == kInv;

  static Tensor forward(AutogradContext* ctx, const Tensor& x) {
    at::AutoDispatchBelowADInplaceOrView below;
    Tensor y = H::fwd().call(x);
    ctx->save_for_backward({kSavesOutput ? y : x});
    return y;
  }
  static variable_list backward(AutogradContext* ctx, variable_list grads) {
    auto s = ctx->get_saved_variables();
    if (at::GradMode::is_enabled()) return reference_backward(G::kIndex, O, {s[0], grads[0]}, 0);
    at::AutoDispatchBelowADInplaceOrView below;
    return {H::bwd().call(s[0], grads[0])};
  }
};

// compose, act, act_jacobian, adjoint_apply, adjoint_transpose_apply: backward(X, b, grad) -> (gX, gb)
template <class G, int O, class Self>
struct BinaryFn : torch::autograd::Function<Self> {
  using H = Handles<G, O, Tensor(const Tensor&, const Tensor&),
                    std::tuple<Tensor, Tensor>(const Tensor&, const Tensor&, const Tensor&)>;

  static Tensor forward(AutogradContext* ctx, const Tensor& X, const Tensor& b) {
    at::AutoDispatchBelowADInplaceOrView below;
    Tensor y = H::fwd().call(X, b);
    ctx->save_for_backward({X, b});
    return y;
  }
  static variable_list backward(AutogradContext* ctx, variable_list grads) {
    auto s = ctx->get_saved_variables();
    if (at::GradMode::is_enabled()) return reference_backward(G::kIndex, O, {s[0], s[1], grads[0]}, 0);
    at::AutoDispatchBelowADInplaceOrView below;
    auto [gX, gb] = H::bwd().call(s[0], s[1], grads[0]);
    return {gX, gb};
  }
};

// jacobian(v, kind): backward(v, grad, kind)
template <class G, class Self>
struct JacobianFn : torch::autograd::Function<Self> {
  using H = Handles<G, kJacobian, Tensor(const Tensor&, int64_t), Tensor(const Tensor&, const Tensor&, int64_t)>;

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
      auto r = reference_backward(G::kIndex, kJacobian, {s[0], grads[0]}, kind);
      return {r[0], Tensor()};
    }
    at::AutoDispatchBelowADInplaceOrView below;
    return {H::bwd().call(s[0], grads[0], kind), Tensor()};
  }
};

}  // namespace

// The Functions by name (the name of a graph node, e.g. in a grad_fn or an anomaly trace).
template <class G> struct Exp : SavesOutputFn<G, kExp, Exp<G>> {};
template <class G> struct Log : SavesOutputFn<G, kLog, Log<G>> {};
template <class G> struct Inv : UnaryFn<G, kInv, Inv<G>> {};
template <class G> struct Adjoint : UnaryFn<G, kAdjoint, Adjoint<G>> {};
template <class G> struct Compose : BinaryFn<G, kCompose, Compose<G>> {};
template <class G> struct Act : BinaryFn<G, kAct, Act<G>> {};
template <class G> struct ActJacobian : BinaryFn<G, kActJacobian, ActJacobian<G>> {};
template <class G> struct AdjointApply : BinaryFn<G, kAdjointApply, AdjointApply<G>> {};
template <class G> struct AdjointTransposeApply : BinaryFn<G, kAdjointTransposeApply, AdjointTransposeApply<G>> {};
template <class G> struct Jacobian : JacobianFn<G, Jacobian<G>> {};

namespace {

bool any_requires_grad(const Tensor& a) { return a.requires_grad(); }
bool any_requires_grad(const Tensor& a, const Tensor& b) { return a.requires_grad() || b.requires_grad(); }
bool any_requires_grad(const Tensor& a, int64_t) { return a.requires_grad(); }

// The Autograd kernel of Fn. Without grad (grad mode off, or no input requiring grad) it goes
// straight to the kernel below autograd: no graph node is allocated.
template <class Fn, class... Args>
Tensor autograd_kernel(Args... args) {
  if (!at::GradMode::is_enabled() || !any_requires_grad(args...)) {
    at::AutoDispatchBelowADInplaceOrView below;
    return Fn::H::fwd().call(args...);
  }
  return Fn::apply(args...);
}

template <class G>
void register_group(torch::Library& m) {
  const std::string key = kGroupKeys[G::kIndex];
  // m.impl takes the name as const char*; the strings live until registration returns
  std::array<std::string, std::size(kOpNames)> names;
  for (size_t i = 0; i < names.size(); ++i) names[i] = key + "_" + kOpNames[i];
  auto n = [&](int op) { return names[op].c_str(); };
  using T = const Tensor&;
  m.impl(n(kExp), TORCH_FN((autograd_kernel<Exp<G>, T>)));
  m.impl(n(kLog), TORCH_FN((autograd_kernel<Log<G>, T>)));
  m.impl(n(kInv), TORCH_FN((autograd_kernel<Inv<G>, T>)));
  m.impl(n(kAdjoint), TORCH_FN((autograd_kernel<Adjoint<G>, T>)));
  m.impl(n(kCompose), TORCH_FN((autograd_kernel<Compose<G>, T, T>)));
  m.impl(n(kAct), TORCH_FN((autograd_kernel<Act<G>, T, T>)));
  m.impl(n(kActJacobian), TORCH_FN((autograd_kernel<ActJacobian<G>, T, T>)));
  m.impl(n(kAdjointApply), TORCH_FN((autograd_kernel<AdjointApply<G>, T, T>)));
  m.impl(n(kAdjointTransposeApply), TORCH_FN((autograd_kernel<AdjointTransposeApply<G>, T, T>)));
  m.impl(n(kJacobian), TORCH_FN((autograd_kernel<Jacobian<G>, T, int64_t>)));
}

}  // namespace
}  // namespace autograd
}  // namespace torchlie

// The Autograd alias key: CPU tensors and meta / fake tensors (torch.compile) take the same
// path. Other devices are served by the Python reference (torchlie/_group.py never sends them
// to these ops).
TORCH_LIBRARY_IMPL(torchlie, Autograd, m) {
  using namespace torchlie::autograd;
  register_group<SO2>(m);
  register_group<SE2>(m);
  register_group<Sim2>(m);
  register_group<Aff2>(m);
  register_group<SL3>(m);
  register_group<SO3>(m);
  register_group<SE3>(m);
  register_group<Sim3>(m);
}
