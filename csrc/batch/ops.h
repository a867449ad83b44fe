// The CPU kernels of every op, templated on the group: Ops<G>::exp, Ops<G>::exp_backward, ...
// Each validates its operands (batch/checks.h), allocates its outputs from the output cache
// (memory/output_cache.h) and runs the group's block function (batch/blocks.h) where it has one,
// the generic per-element loop (batch/loop.h) otherwise.
#pragma once
#include <ATen/core/Tensor.h>
#include <ATen/Dispatch.h>

#include <array>
#include <tuple>
#include <type_traits>
#include <utility>

#include "batch/blocks.h"
#include "batch/loop.h"
#include "batch/normal_equations.h"
#include "core/generic.h"

namespace torchlie {

// One block function call over one block, for Ops::over_blocks: run(p, o, n) with the operand
// pointers p, the output pointers o and the element count n. Its return type names the call, so
// that block_functions (batch/blocks.h) can ask whether the block function takes float32 operands.
#define TORCHLIE_BLOCK_CALL(...) [](const auto& p, const auto& o, int n) -> decltype(__VA_ARGS__) { __VA_ARGS__; }

// ============================================================== the operations
template <class G>
struct Ops {
  using Gen = Generic<G>;
  static constexpr int K = G::K, N = G::N;
  // elements per parallel chunk for the exp / exp_backward block functions: the 3 x 3 Taylor
  // exponential of SL3 / Aff2 (G::kExpBlockGrain) is worth splitting into smaller chunks than the
  // closed forms of the other groups
  static constexpr int64_t kExpBlockGrain = [] {
    if constexpr (requires { G::kExpBlockGrain; })
      return G::kExpBlockGrain;
    else
      return kGrainLight;
  }();

  // elements per parallel chunk of log and its backward: the 3 x 3 series and Schur forms of SL3 /
  // Aff2 are heavy
  static constexpr int64_t kLogGrain = (K >= 6 && N == 3) ? kGrainHeavy : kGrainLight;

  // The float32 path of the heavy formulas (logarithms, series, Jacobians, their backward;
  // batch/loop.h): through the float64 instance, except for SO2, whose formulas are all cheap.
  static constexpr Float32Path kHeavy = K > 1 ? kFloat32ViaFloat64 : kFloat32Inline;

  // The block function of run (a TORCHLIE_BLOCK_CALL) over the batch (run_blocks, batch/blocks.h)
  template <int NIN, int NOUT, class Run>
  static void over_blocks(int64_t grain, const std::array<at::Tensor, NIN>& ins,
                          const std::array<int64_t, NIN>& in_elem, std::array<at::Tensor, NOUT>& outs,
                          const std::array<int64_t, NOUT>& out_elem, Run run) {
    run_blocks<NIN, NOUT>(grain, ins, in_elem, outs, out_elem, block_functions<NIN, NOUT>(run));
  }
  // ... and for every dtype: float16 / bfloat16 through float32
  template <int NIN, int NOUT, class Run>
  static void over_blocks_any_dtype(int64_t grain, const std::array<at::Tensor, NIN>& ins,
                                    const std::array<int64_t, NIN>& in_elem, std::array<at::Tensor, NOUT>& outs,
                                    const std::array<int64_t, NOUT>& out_elem, Run run) {
    const auto fns = block_functions<NIN, NOUT>(run);
    if (float_or_double(ins[0])) return run_blocks<NIN, NOUT>(grain, ins, in_elem, outs, out_elem, fns);
    through_float32<NIN, NOUT>(ins, outs, [&](const auto& in, auto& o) {
      run_blocks<NIN, NOUT>(grain, in, in_elem, o, out_elem, fns);
    });
  }

  static at::Tensor exp(const at::Tensor& v_) {
    check_tangent<G>("exp", v_);
    const auto v = v_.contiguous();
    const auto batch = batch_of(v, 1);
    std::array<at::Tensor, 1> out{new_output(concat(batch, {N, N}), v.options())};
    if constexpr (HasExpBlock<G>) {  // all groups
      const int64_t B = numel_of(batch);
      if (B == 0) return out[0];
      over_blocks_any_dtype<1, 1>(kExpBlockGrain, {v}, {K}, out, {N * N},
                                  TORCHLIE_BLOCK_CALL(G::exp_block(p[0], o[0], n)));
    } else {
      run_batched<1, 1, kHeavy>({v}, {1}, batch, out, kGrainLight,
                                [](const real* const* in, real* const* o) { G::exp(in[0], o[0]); });
    }
    return out[0];
  }

  static at::Tensor exp_backward(const at::Tensor& v_, const at::Tensor& X_, const at::Tensor& g_) {
    const char* op = "exp_backward";
    check_tangent<G>(op, v_);
    check_matrix<G>(op, X_);
    check_same_dtype(G::name, op, v_, X_);
    check_batch(G::name, op, X_, 2, batch_of(v_, 1), "group element");
    check_gradient(G::name, op, v_, g_, concat(batch_of(v_, 1), {N, N}));
    const auto v = v_.contiguous(), X = X_.contiguous(), g = g_.to(v.scalar_type()).contiguous();
    const auto batch = batch_of(v, 1);
    std::array<at::Tensor, 1> out{new_output(concat(batch, {K}), v.options())};
    if constexpr (HasExpBackwardBlock<G>) {  // all groups
      const int64_t B = numel_of(batch);
      if (B == 0) return out[0];
      over_blocks_any_dtype<3, 1>(kExpBlockGrain, {v, X, g}, {K, N * N, N * N}, out, {K},
                                  TORCHLIE_BLOCK_CALL(G::exp_backward_block(p[0], p[1], p[2], o[0], n)));
    } else {
      run_batched<3, 1, kHeavy>({v, X, g}, {1, 2, 2}, batch, out, kGrainLight,
                                [](const real* const* in, real* const* o) {
                                  Gen::exp_backward(in[0], in[1], in[2], o[0]);
                                });
    }
    return out[0];
  }

  static at::Tensor log(const at::Tensor& X_) {
    check_matrix<G>("log", X_);
    const auto X = X_.contiguous();
    const auto batch = batch_of(X, 2);
    std::array<at::Tensor, 1> out{new_output(concat(batch, {K}), X.options())};
    if constexpr (HasLogBlock<G>) {  // all groups
      const int64_t B = numel_of(batch);
      if (B == 0) return out[0];
      over_blocks_any_dtype<1, 1>(kLogGrain, {X}, {N * N}, out, {K},
                                  TORCHLIE_BLOCK_CALL(G::log_block(p[0], o[0], n)));
    } else {
      run_batched<1, 1, kHeavy>({X}, {2}, batch, out, kLogGrain,
                                [](const real* const* in, real* const* o) { G::log(in[0], o[0]); });
    }
    return out[0];
  }

  static at::Tensor log_backward(const at::Tensor& X_, const at::Tensor& v_, const at::Tensor& g_) {
    const char* op = "log_backward";
    check_matrix<G>(op, X_);
    check_tangent<G>(op, v_);
    check_same_dtype(G::name, op, X_, v_);
    check_batch(G::name, op, v_, 1, batch_of(X_, 2), "tangent");
    check_gradient(G::name, op, X_, g_, concat(batch_of(X_, 2), {K}));
    const auto X = X_.contiguous(), v = v_.contiguous(), g = g_.to(X.scalar_type()).contiguous();
    const auto batch = batch_of(X, 2);
    std::array<at::Tensor, 1> out{new_output(concat(batch, {N, N}), X.options())};
    // (the checks above leave every operand of the one batch shape the block loops need)
    if constexpr (HasLogBackwardBlock<G>) {  // all groups
      const int64_t B = numel_of(batch);
      if (B == 0) return out[0];
      over_blocks_any_dtype<3, 1>(kLogGrain, {X, v, g}, {N * N, K, K}, out, {N * N},
                                  TORCHLIE_BLOCK_CALL(G::log_backward_block(p[0], p[1], p[2], o[0], n)));
    } else {
      run_batched<3, 1, kHeavy>({X, v, g}, {2, 1, 1}, batch, out, kGrainLight,
                                [](const real* const* in, real* const* o) {
                                  Gen::log_backward(in[0], in[1], in[2], o[0]);
                                });
    }
    return out[0];
  }

  static at::Tensor inv(const at::Tensor& X_) {
    check_matrix<G>("inv", X_);
    const auto X = X_.contiguous();
    const auto batch = batch_of(X, 2);
    std::array<at::Tensor, 1> out{new_output(X.sizes(), X.options())};
    run_batched<1, 1>({X}, {2}, batch, out, kGrainLight,
                      [](const real* const* in, real* const* o) { G::inv(in[0], o[0]); });
    return out[0];
  }

  static at::Tensor inv_backward(const at::Tensor& Y_, const at::Tensor& g_) {
    check_matrix<G>("inv_backward", Y_);
    check_gradient(G::name, "inv_backward", Y_, g_, Y_.sizes());
    const auto Y = Y_.contiguous(), g = g_.to(Y.scalar_type()).contiguous();
    const auto batch = batch_of(Y, 2);
    std::array<at::Tensor, 1> out{new_output(Y.sizes(), Y.options())};
    run_batched<2, 1>({Y, g}, {2, 2}, batch, out, kGrainLight,
                      nonfinite_from_outputs(
                          [](const real* const* in, real* const* o) { Gen::inv_backward(in[0], in[1], o[0]); }));
    return out[0];
  }

  static at::Tensor compose(const at::Tensor& X_, const at::Tensor& Y_) {
    check_matrix<G>("compose", X_);
    check_matrix<G>("compose", Y_);
    check_same_dtype(G::name, "compose", X_, Y_);
    const auto X = X_.contiguous(), Y = Y_.contiguous();
    const auto batch = broadcast_batch(G::name, "compose", batch_of(X, 2), batch_of(Y, 2), X_, Y_);
    std::array<at::Tensor, 1> out{new_output(concat(batch, {N, N}), X.options())};
    run_batched<2, 1>({X, Y}, {2, 2}, batch, out, kGrainLight,
                      nonfinite_from_outputs(
                          [](const real* const* in, real* const* o) { matmul<N, N, N>(in[0], in[1], o[0]); }));
    return out[0];
  }

  static std::tuple<at::Tensor, at::Tensor> compose_backward(const at::Tensor& X_, const at::Tensor& Y_,
                                                             const at::Tensor& g_) {
    const char* op = "compose_backward";
    check_matrix<G>(op, X_);
    check_matrix<G>(op, Y_);
    check_same_dtype(G::name, op, X_, Y_);
    check_gradient(G::name, op, X_, g_,
                   concat(broadcast_batch(G::name, op, batch_of(X_, 2), batch_of(Y_, 2), X_, Y_), {N, N}));
    const auto X = X_.contiguous(), Y = Y_.contiguous(), g = g_.to(X.scalar_type()).contiguous();
    const auto batch = batch_of(g, 2);
    std::array<at::Tensor, 2> out{new_output(g.sizes(), X.options()), new_output(g.sizes(), X.options())};
    run_batched<3, 2>({X, Y, g}, {2, 2, 2}, batch, out, kGrainLight,
                      nonfinite_from_outputs([](const real* const* in, real* const* o) {
                        matmul_nt<N, N, N>(in[2], in[1], o[0]);  // gZ Y^T
                        matmul_tn<N, N, N>(in[0], in[2], o[1]);  // X^T gZ
                      }));
    return {out[0].sum_to_size(X_.sizes()), out[1].sum_to_size(Y_.sizes())};
  }

  // The action block functions' case: Euclidean points, X and p of the output's batch shape (no
  // broadcast); homogeneous points and broadcast batches take the per-element loop.
  static bool euclidean_one_batch(int pd, const at::Tensor& X, const at::Tensor& p, at::IntArrayRef batch) {
    return pd == G::D && batch_of(X, 2).equals(batch) && batch_of(p, 1).equals(batch);
  }

  static at::Tensor act(const at::Tensor& X_, const at::Tensor& p_) {
    check_matrix<G>("act", X_);
    const int pd = check_points<G>("act", p_);
    check_same_dtype(G::name, "act", X_, p_);
    const auto X = X_.contiguous(), p = p_.contiguous();
    const auto batch = broadcast_batch(G::name, "act", batch_of(X, 2), batch_of(p, 1), X_, p_);
    std::array<at::Tensor, 1> out{new_output(concat(batch, {pd}), X.options())};
    if constexpr (HasActBlock<G>) {
      if (euclidean_one_batch(pd, X, p, batch)) {  // the group's block function
        if (numel_of(batch) == 0) return out[0];
        over_blocks_any_dtype<2, 1>(kGrainLight, {X, p}, {N * N, G::D}, out, {G::D},
                                    TORCHLIE_BLOCK_CALL(G::act_block(p[0], p[1], o[0], n)));
        return out[0];
      }
    }
    run_batched<2, 1>({X, p}, {2, 1}, batch, out, kGrainLight,
                      [pd](const real* const* in, real* const* o) {
                        // pd as a constant of each branch: the point's lift then lives in registers
                        // (a run-time pd left it on the stack, and the AVX2 body's vector loads of
                        // it stalled on store forwarding)
                        if (pd == G::D)
                          Gen::act(in[0], in[1], G::D, o[0]);
                        else
                          Gen::act(in[0], in[1], N, o[0]);
                      });
    return out[0];
  }

  static std::tuple<at::Tensor, at::Tensor> act_backward(const at::Tensor& X_, const at::Tensor& p_,
                                                         const at::Tensor& g_) {
    const char* op = "act_backward";
    check_matrix<G>(op, X_);
    const int pd = check_points<G>(op, p_);
    check_same_dtype(G::name, op, X_, p_);
    check_gradient(G::name, op, X_, g_, concat(broadcast_batch(G::name, op, batch_of(X_, 2), batch_of(p_, 1), X_, p_), {pd}));
    const auto X = X_.contiguous(), p = p_.contiguous(), g = g_.to(X.scalar_type()).contiguous();
    const auto batch = batch_of(g, 1);
    std::array<at::Tensor, 2> out{new_output(concat(batch, {N, N}), X.options()),
                                  new_output(concat(batch, {pd}), X.options())};
    if constexpr (HasActBackwardBlock<G>) {
      if (euclidean_one_batch(pd, X, p, batch)) {  // the group's block function
        if (numel_of(batch) == 0) return {out[0], out[1]};
        over_blocks_any_dtype<3, 2>(kGrainLight, {X, p, g}, {N * N, G::D, G::D}, out, {N * N, G::D},
                                    TORCHLIE_BLOCK_CALL(G::act_backward_block(p[0], p[1], p[2], o[0], o[1], n)));
        return {out[0], out[1]};
      }
    }
    run_batched<3, 2>({X, p, g}, {2, 1, 1}, batch, out, kGrainLight,
                      [pd](const real* const* in, real* const* o) {
                        if (pd == G::D)  // (pd constant in each branch, as in act)
                          Gen::act_backward(in[0], in[1], in[2], G::D, o[0], o[1]);
                        else
                          Gen::act_backward(in[0], in[1], in[2], N, o[0], o[1]);
                      });
    return {out[0].sum_to_size(X_.sizes()), out[1].sum_to_size(p_.sizes())};
  }

  static at::Tensor act_jacobian(const at::Tensor& X_, const at::Tensor& p_) {
    check_matrix<G>("act_jacobian", X_);
    const int pd = check_points<G>("act_jacobian", p_);
    check_same_dtype(G::name, "act_jacobian", X_, p_);
    const auto X = X_.contiguous(), p = p_.contiguous();
    const auto batch = broadcast_batch(G::name, "act_jacobian", batch_of(X, 2), batch_of(p, 1), X_, p_);
    std::array<at::Tensor, 1> out{new_output(concat(batch, {pd, K}), X.options())};
    if constexpr (HasActJacobianBlock<G>) {
      if (euclidean_one_batch(pd, X, p, batch)) {  // the group's block function
        if (numel_of(batch) == 0) return out[0];
        over_blocks_any_dtype<2, 1>(kGrainLight, {X, p}, {N * N, G::D}, out, {G::D * K},
                                    TORCHLIE_BLOCK_CALL(G::act_jacobian_block(p[0], p[1], o[0], n)));
        return out[0];
      }
    }
    run_batched<2, 1>({X, p}, {2, 1}, batch, out, kGrainLight,
                      [pd](const real* const* in, real* const* o) {
                        if (pd == G::D)  // (pd constant in each branch, as in act)
                          Gen::act_jacobian(in[0], in[1], G::D, o[0]);
                        else
                          Gen::act_jacobian(in[0], in[1], N, o[0]);
                      });
    return out[0];
  }

  static std::tuple<at::Tensor, at::Tensor> act_jacobian_backward(const at::Tensor& X_, const at::Tensor& p_,
                                                                  const at::Tensor& g_) {
    const char* op = "act_jacobian_backward";
    check_matrix<G>(op, X_);
    const int pd = check_points<G>(op, p_);
    check_same_dtype(G::name, op, X_, p_);
    check_gradient(G::name, op, X_, g_,
                   concat(broadcast_batch(G::name, op, batch_of(X_, 2), batch_of(p_, 1), X_, p_), {pd, K}));
    const auto X = X_.contiguous(), p = p_.contiguous(), g = g_.to(X.scalar_type()).contiguous();
    const auto batch = batch_of(g, 2);
    std::array<at::Tensor, 2> out{new_output(concat(batch, {N, N}), X.options()),
                                  new_output(concat(batch, {pd}), X.options())};
    if constexpr (HasActJacobianBackwardBlock<G>) {
      if (euclidean_one_batch(pd, X, p, batch)) {  // the group's block function
        if (numel_of(batch) == 0) return {out[0], out[1]};
        over_blocks_any_dtype<3, 2>(kGrainLight, {X, p, g}, {N * N, G::D, G::D * K}, out, {N * N, G::D},
                                    TORCHLIE_BLOCK_CALL(G::act_jacobian_backward_block(p[0], p[1], p[2], o[0], o[1], n)));
        return {out[0], out[1]};
      }
    }
    run_batched<3, 2, kHeavy>({X, p, g}, {2, 1, 2}, batch, out, kGrainLight,
                              [pd](const real* const* in, real* const* o) {
                                if (pd == G::D)  // (pd constant in each branch, as in act)
                                  Gen::act_jacobian_backward(in[0], in[1], in[2], G::D, o[0], o[1]);
                                else
                                  Gen::act_jacobian_backward(in[0], in[1], in[2], N, o[0], o[1]);
                              });
    return {out[0].sum_to_size(X_.sizes()), out[1].sum_to_size(p_.sizes())};
  }

  static at::Tensor adjoint(const at::Tensor& X_) {
    check_matrix<G>("adjoint", X_);
    const auto X = X_.contiguous();
    const auto batch = batch_of(X, 2);
    std::array<at::Tensor, 1> out{new_output(concat(batch, {K, K}), X.options())};
    run_batched<1, 1>({X}, {2}, batch, out, kGrainLight,
                      [](const real* const* in, real* const* o) { G::adjoint(in[0], o[0]); });
    return out[0];
  }

  static at::Tensor adjoint_backward(const at::Tensor& X_, const at::Tensor& g_) {
    check_matrix<G>("adjoint_backward", X_);
    check_gradient(G::name, "adjoint_backward", X_, g_, concat(batch_of(X_, 2), {K, K}));
    const auto X = X_.contiguous(), g = g_.to(X.scalar_type()).contiguous();
    const auto batch = batch_of(X, 2);
    std::array<at::Tensor, 1> out{new_output(X.sizes(), X.options())};
    run_batched<2, 1, kHeavy>({X, g}, {2, 2}, batch, out, kGrainLight,
                              [](const real* const* in, real* const* o) {
                                Gen::adjoint_backward(in[0], in[1], o[0]);
                              });
    return out[0];
  }

  template <bool Transpose>
  static at::Tensor adjoint_apply_impl(const char* op, const at::Tensor& X_, const at::Tensor& a_) {
    check_matrix<G>(op, X_);
    check_tangent<G>(op, a_);
    check_same_dtype(G::name, op, X_, a_);
    const auto X = X_.contiguous(), a = a_.contiguous();
    const auto batch = broadcast_batch(G::name, op, batch_of(X, 2), batch_of(a, 1), X_, a_);
    std::array<at::Tensor, 1> out{new_output(concat(batch, {K}), X.options())};
    run_batched<2, 1>({X, a}, {2, 1}, batch, out, kGrainLight,
                      [](const real* const* in, real* const* o) {
                        if constexpr (Transpose)
                          Gen::adjoint_transpose_apply(in[0], in[1], o[0]);
                        else
                          Gen::adjoint_apply(in[0], in[1], o[0]);
                      });
    return out[0];
  }
  template <bool Transpose>
  static std::tuple<at::Tensor, at::Tensor> adjoint_apply_backward_impl(const char* op, const at::Tensor& X_,
                                                                        const at::Tensor& a_, const at::Tensor& g_) {
    check_matrix<G>(op, X_);
    check_tangent<G>(op, a_);
    check_same_dtype(G::name, op, X_, a_);
    check_gradient(G::name, op, X_, g_, concat(broadcast_batch(G::name, op, batch_of(X_, 2), batch_of(a_, 1), X_, a_), {K}));
    const auto X = X_.contiguous(), a = a_.contiguous(), g = g_.to(X.scalar_type()).contiguous();
    const auto batch = batch_of(g, 1);
    std::array<at::Tensor, 2> out{new_output(concat(batch, {N, N}), X.options()),
                                  new_output(concat(batch, {K}), X.options())};
    run_batched<3, 2>({X, a, g}, {2, 1, 1}, batch, out, kGrainLight,
                      [](const real* const* in, real* const* o) {
                        if constexpr (Transpose)
                          Gen::adjoint_transpose_apply_backward(in[0], in[1], in[2], o[0], o[1]);
                        else
                          Gen::adjoint_apply_backward(in[0], in[1], in[2], o[0], o[1]);
                      });
    return {out[0].sum_to_size(X_.sizes()), out[1].sum_to_size(a_.sizes())};
  }
  static at::Tensor adjoint_apply(const at::Tensor& X, const at::Tensor& a) {
    return adjoint_apply_impl<false>("adjoint_apply", X, a);
  }
  static std::tuple<at::Tensor, at::Tensor> adjoint_apply_backward(const at::Tensor& X, const at::Tensor& a,
                                                                   const at::Tensor& g) {
    return adjoint_apply_backward_impl<false>("adjoint_apply_backward", X, a, g);
  }
  static at::Tensor adjoint_transpose_apply(const at::Tensor& X, const at::Tensor& w) {
    return adjoint_apply_impl<true>("adjoint_transpose_apply", X, w);
  }
  static std::tuple<at::Tensor, at::Tensor> adjoint_transpose_apply_backward(const at::Tensor& X, const at::Tensor& w,
                                                                             const at::Tensor& g) {
    return adjoint_apply_backward_impl<true>("adjoint_transpose_apply_backward", X, w, g);
  }

  // kind: 0 jl, 1 jr, 2 jl_inv, 3 jr_inv
  static at::Tensor jacobian(const at::Tensor& v_, int64_t kind) {
    TORCH_CHECK_VALUE(kind >= 0 && kind <= 3, G::name, ".jacobian: kind must be 0 (jl), 1 (jr), 2 (jl_inv) or 3 (jr_inv)");
    static const char* const names[] = {"jl", "jr", "jl_inv", "jr_inv"};
    check_tangent<G>(names[kind], v_);
    const auto v = v_.contiguous();
    const auto batch = batch_of(v, 1);
    std::array<at::Tensor, 1> out{new_output(concat(batch, {K, K}), v.options())};
    const int k = static_cast<int>(kind);
    run_batched<1, 1, kHeavy>({v}, {1}, batch, out, kGrainHeavy,
                              [k](const real* const* in, real* const* o) {
                                // jr(v) = jl(-v), jr_inv(v) = jl_inv(-v) (Generic::jr, jr_inv):
                                // each closed form inlined once, for both signs
                                real neg[K];
                                for (int i = 0; i < K; ++i) neg[i] = -in[0][i];
                                const real* arg = (k == 1 || k == 3) ? neg : in[0];
                                if (k < 2)
                                  G::jl(arg, o[0]);
                                else
                                  G::jl_inv(arg, o[0]);
                              });
    return out[0];
  }

  static at::Tensor jacobian_backward(const at::Tensor& v_, const at::Tensor& g_, int64_t kind) {
    TORCH_CHECK_VALUE(kind >= 0 && kind <= 3, G::name, ".jacobian_backward: kind must be 0..3");
    check_tangent<G>("jacobian_backward", v_);
    check_gradient(G::name, "jacobian_backward", v_, g_, concat(batch_of(v_, 1), {K, K}));
    const auto v = v_.contiguous(), g = g_.to(v.scalar_type()).contiguous();
    const auto batch = batch_of(v, 1);
    std::array<at::Tensor, 1> out{new_output(v.sizes(), v.options())};
    const int k = static_cast<int>(kind);
    run_batched<2, 1, kHeavy>({v, g}, {1, 2}, batch, out, kGrainHeavy,
                              [k](const real* const* in, real* const* o) {
                                Gen::jacobian_backward(in[0], in[1], k, o[0]);
                              });
    return out[0];
  }

  static std::tuple<at::Tensor, at::Tensor, at::Tensor> act_normal_equations(const at::Tensor& X, const at::Tensor& p,
                                                                            const at::Tensor& target,
                                                                            const at::Tensor& weight) {
    return torchlie::act_normal_equations<G>(X, p, target, weight);
  }
  static std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor> act_normal_equations_backward(
      const at::Tensor& X, const at::Tensor& p, const at::Tensor& target, const at::Tensor& weight,
      const at::Tensor& grad_H, const at::Tensor& grad_g, const at::Tensor& grad_cost) {
    return torchlie::act_normal_equations_backward<G>(X, p, target, weight, grad_H, grad_g, grad_cost);
  }

  static std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor> project_normal_equations(
      const at::Tensor& X, const at::Tensor& p, const at::Tensor& uv, const at::Tensor& K, const at::Tensor& weight) {
    return torchlie::project_normal_equations<G>(X, p, uv, K, weight);
  }
  static std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor> project_normal_equations_backward(
      const at::Tensor& X, const at::Tensor& p, const at::Tensor& uv, const at::Tensor& K, const at::Tensor& weight,
      const at::Tensor& grad_H, const at::Tensor& grad_g, const at::Tensor& grad_cost) {
    return torchlie::project_normal_equations_backward<G>(X, p, uv, K, weight, grad_H, grad_g, grad_cost);
  }
};

#undef TORCHLIE_BLOCK_CALL

}  // namespace torchlie
