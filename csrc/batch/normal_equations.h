// The fused Gauss-Newton normal equations of the point action (act_normal_equations).
#pragma once
#include <ATen/core/Tensor.h>
#include <ATen/Dispatch.h>
#include <ATen/Parallel.h>

#include <array>
#include <tuple>

#include "batch/checks.h"
#include "core/generic.h"
#include "memory/output_cache.h"
#include "simd/dispatch.h"
#include "simd/nonfinite.h"

namespace torchlie {

// Moments from which the Gauss-Newton normal equations of the point action follow for any
// group: with q = X p~ (p~ = (p, 1)), x^ = q / q_n = (x, 1) and the left perturbation
// d act(exp(d) X, p) / dd_k = Dh(q) G_k q (eq 35), Dh(q) = [I, -x] / q_n,
//   J_ak = sum_{m,j} Dh_am q_j (G_k)_mj,   so
//   (J^T W J)_kl = sum_{(m,j),(m',j')} (G_k)_mj (G_l)_m'j' M_{mj,m'j'},
//   M_{mj,m'j'} = sum_i w_i S_mm'(x_i) x^_j x^_j',   S = [I, -x]^T [I, -x] = [[I, -x], [-x^T, |x|^2]],
//   (J^T W r)_k = sum_{m,j} (G_k)_mj sum_i w_i sigma_m x^_j,   sigma = (r, -x . r).
// Per point this accumulates (d + 2) x n(n+1)/2 moments (S has d + 2 distinct entries: 1, -x_a,
// |x|^2; x^ x^^T is symmetric) and n x n gradient moments instead of forming the d x k Jacobian
// and its k(k+1)/2 products: 24 + 9 multiply-adds per point for SL3 instead of ~150. The
// generators are sparse (<= 3 nonzeros), so the contraction with them per problem is cheap.
template <int N, int D>
struct NormalMoments {
  static constexpr int NS = D + 2, NQ = N * (N + 1) / 2;
  real m[NS][NQ] = {};
  real gm[N][N] = {};
  real cost = 0;

  inline void add(const real* X, const real* ph, const real* tg, real w) {
    real q[N];
    matmul<N, N, 1>(X, ph, q);
    if constexpr (D == N) {  // linear action (SO2): J_ak = (G_k q)_a, S = I, x^ = q
      real pr[NQ];
      int e = 0;
      for (int j = 0; j < N; ++j)
        for (int jj = j; jj < N; ++jj) pr[e++] = q[j] * q[jj];
      for (int e2 = 0; e2 < NQ; ++e2) m[0][e2] += w * pr[e2];
      for (int a = 0; a < N; ++a) {
        const real r = q[a] - tg[a];
        cost += w * r * r;
        for (int j = 0; j < N; ++j) gm[a][j] += w * r * q[j];
      }
      return;
    }
    const real iw = 1 / q[D];
    real xh[N + 1], sv[NS], sig[N + 1];  // N + 1: keeps the (discarded at run time) D == N path in bounds
    real xx = 0, xr = 0, rr = 0;
    for (int a = 0; a < D; ++a) {
      xh[a] = q[a] * iw;
      const real r = xh[a] - tg[a];
      sig[a] = w * r;
      xx += xh[a] * xh[a], xr += xh[a] * r, rr += r * r;
    }
    xh[D] = 1;
    sig[D] = -w * xr;
    cost += w * rr;
    sv[0] = w;
    for (int a = 0; a < D; ++a) sv[1 + a] = -w * xh[a];
    sv[D + 1] = w * xx;
    real pr[NQ];
    int e = 0;
    for (int j = 0; j < N; ++j)
      for (int jj = j; jj < N; ++jj) pr[e++] = xh[j] * xh[jj];
    for (int s = 0; s < NS; ++s)
      for (int e2 = 0; e2 < NQ; ++e2) m[s][e2] += sv[s] * pr[e2];
    for (int mm = 0; mm < N; ++mm)
      for (int j = 0; j < N; ++j) gm[mm][j] += sig[mm] * xh[j];
  }

  static constexpr int pair_index(int j, int jj) {  // index of (min, max) in the packed upper triangle
    const int a = j < jj ? j : jj, b = j < jj ? jj : j;
    return a * N - a * (a - 1) / 2 + (b - a);
  }
  // where M_{mj,m'j'} lives in m (flattened: s * NQ + pair), or -1 where it is 0
  static constexpr int slot(int mm, int j, int mm2, int j2) {
    int s;
    if (D == N || (mm < D && mm2 < D)) {
      if (mm != mm2) return -1;
      s = 0;
    } else if (mm < D) {
      s = 1 + mm;
    } else if (mm2 < D) {
      s = 1 + mm2;
    } else {
      s = D + 1;
    }
    return s * NQ + pair_index(j, j2);
  }

  // The terms of JtWJ_kl = sum (G_k)_e (G_l)_f M(e, f) over the generators' nonzeros, k <= l, in the
  // order finish() adds them, as a table computed at compile time (the generators are constants):
  // A[kl] += c * m[slot].
  template <class G>
  struct Terms {
    struct Term {
      int kl, slot;
      real c;
    };
    static constexpr int K = G::K;
    template <bool kCount>
    static constexpr auto build() {
      std::array<Term, kCount ? 1 : count()> out{};
      int n = 0;
      for (int k = 0; k < K; ++k)
        for (int l = k; l < K; ++l)
          for (int e = 0; e < N * N; ++e) {
            if (G::gens[k][e] == 0) continue;
            for (int f = 0; f < N * N; ++f) {
              if (G::gens[l][f] == 0) continue;
              const int sl = slot(e / N, e % N, f / N, f % N);
              if (sl < 0) continue;
              if constexpr (!kCount) out[n] = Term{k * K + l, sl, G::gens[k][e] * G::gens[l][f]};
              ++n;
            }
          }
      if constexpr (kCount)
        out[0].kl = n;
      return out;
    }
    static constexpr int count() { return build<true>()[0].kl; }
    static constexpr auto table = build<false>();
  };

  template <class G>
  inline void finish(real* A, real* g) const {
    constexpr int K = G::K;
    for (int k = 0; k < K; ++k) {
      real gk = 0;
      for (int e = 0; e < N * N; ++e)
        if (G::gens[k][e] != 0) gk += G::gens[k][e] * gm[e / N][e % N];
      g[k] = gk;
    }
    for (int e = 0; e < K * K; ++e) A[e] = 0;
    const real* mf = &m[0][0];
    for (const auto& t : Terms<G>::table) A[t.kl] += t.c * mf[t.slot];
    for (int k = 0; k < K; ++k)
      for (int l = k + 1; l < K; ++l) A[l * K + k] = A[k * K + l];
  }
};

// The moments of NormalMoments<3, 2> (the planar groups SE2, Sim2, Aff2, SL3) over the P points of
// one problem: m (4 x 6), gm (3 x 3) and the cost, the same terms as NormalMoments::add summed in
// another order, by a loop vectorised across points (batch/planar_normal_equations.cpp; a
// translation unit of its own, so that the groups' kernels are compiled as they are without it).
void planar_moments(const real* X, const float* p, const float* target, const float* weight, int64_t P, real* m,
                    real* gm, real* cost);
void planar_moments(const real* X, const double* p, const double* target, const double* weight, int64_t P, real* m,
                    real* gm, real* cost);

// Fused Gauss-Newton normal equations of the point action, one problem per batch element:
// r_i = act(X, p_i) - target_i, J_i = act_jacobian(X, p_i) (d x k),
//   JtWJ = sum_i w_i J_i^T J_i,  JtWr = sum_i w_i J_i^T r_i,  wrss = sum_i w_i |r_i|^2.
// X (..., n, n), p and target (..., P, d), weight (..., P). Its first-order backward is
// act_normal_equations_backward (below).
// act_normal_equations' operand checks (also its backward's, named op)
template <class G>
void check_normal_equations_operands(const char* op, const at::Tensor& X_, const at::Tensor& p_, const at::Tensor& t_,
                                     const at::Tensor& w_) {
  constexpr int D = G::D;
  check_matrix<G>(op, X_);
  TORCH_CHECK_TYPE(X_.scalar_type() == at::kFloat || X_.scalar_type() == at::kDouble, G::name, ".", op,
                   ": expected float32 or float64, got ", X_.scalar_type());
  for (const at::Tensor* t : {&p_, &t_, &w_}) check_same_dtype(G::name, op, X_, *t);
  const auto batch = batch_of(X_, 2);
  TORCH_CHECK_VALUE(p_.dim() == X_.dim() && p_.size(-1) == D && batch_of(p_, 2).equals(batch), G::name, ".", op,
                    ": expected points of shape (..., P, ", D, ") with the batch shape of X ", shape_str(X_.sizes()),
                    ", got ", shape_str(p_.sizes()));
  TORCH_CHECK_VALUE(t_.sizes().equals(p_.sizes()), G::name, ".", op, ": targets must have the shape of the points ",
                    shape_str(p_.sizes()), ", got ", shape_str(t_.sizes()));
  TORCH_CHECK_VALUE(w_.sizes().equals(p_.sizes().slice(0, p_.dim() - 1)), G::name, ".", op,
                    ": weights must have shape ", shape_str(p_.sizes().slice(0, p_.dim() - 1)), ", got ",
                    shape_str(w_.sizes()));
}

template <class G>
std::tuple<at::Tensor, at::Tensor, at::Tensor> act_normal_equations(const at::Tensor& X_, const at::Tensor& p_,
                                                                    const at::Tensor& t_, const at::Tensor& w_) {
  constexpr int K = G::K, N = G::N, D = G::D;
  check_normal_equations_operands<G>("act_normal_equations", X_, p_, t_, w_);
  const auto batch = batch_of(X_, 2);
  const auto X = X_.contiguous(), p = p_.contiguous(), t = t_.contiguous(), w = w_.contiguous();
  const int64_t B = numel_of(batch), P = p.size(-2);
  auto A = new_output(concat(batch, {K, K}), X.options());
  auto g = new_output(concat(batch, {K}), X.options());
  auto c = new_output(batch, X.options());
  if (B == 0) return {A, g, c};
  AT_DISPATCH_FLOATING_TYPES(X.scalar_type(), "act_normal_equations", [&] {
    const scalar_t *Xp = X.const_data_ptr<scalar_t>(), *pp = p.const_data_ptr<scalar_t>(),
                   *tp = t.const_data_ptr<scalar_t>(), *wp = w.const_data_ptr<scalar_t>();
    scalar_t *Ap = A.mutable_data_ptr<scalar_t>(), *gp = g.mutable_data_ptr<scalar_t>(),
             *cp = c.mutable_data_ptr<scalar_t>();
    at::parallel_for(0, B, std::max<int64_t>(1, 8192 / std::max<int64_t>(P, 1)), [&](int64_t b0, int64_t b1) {
      for (int64_t b = b0; b < b1; ++b) {
        real Xe[N * N];
        for (int e = 0; e < N * N; ++e) Xe[e] = Xp[b * N * N + e];
        NormalMoments<N, D> mom;
        if constexpr (N == 3 && D == 2)
          planar_moments(Xe, pp + b * P * D, tp + b * P * D, wp + b * P, P, &mom.m[0][0], &mom.gm[0][0], &mom.cost);
        else
        for (int64_t i = 0; i < P; ++i) {
          const int64_t pi = b * P + i;
          real ph[N], tg[D];
          for (int a = 0; a < D; ++a) ph[a] = pp[pi * D + a], tg[a] = tp[pi * D + a];
          if constexpr (D < N) ph[D] = 1;
          mom.add(Xe, ph, tg, wp[pi]);
        }
        real acc[K * K], gacc[K];
        mom.template finish<G>(acc, gacc);
        for (int e = 0; e < K * K; ++e) Ap[b * K * K + e] = static_cast<scalar_t>(acc[e]);
        for (int k = 0; k < K; ++k) gp[b * K + k] = static_cast<scalar_t>(gacc[k]);
        cp[b] = static_cast<scalar_t>(mom.cost);
      }
    });
  });
  return {A, g, c};
}

// The gradients of a normal-equations op's three sums (JtWJ (..., k, k), JtWr (..., k), cost
// (...)), checked against X's batch shape and device and converted to X's dtype, contiguous.
template <class G>
std::array<at::Tensor, 3> sum_gradients(const char* op, const at::Tensor& X, const at::Tensor& gH,
                                        const at::Tensor& gg, const at::Tensor& gc) {
  constexpr int K = G::K;
  const auto batch = batch_of(X, 2);
  check_gradient(G::name, op, X, gH, concat(batch, {K, K}));
  check_gradient(G::name, op, X, gg, concat(batch, {K}));
  check_gradient(G::name, op, X, gc, batch);
  const auto dtype = X.scalar_type();
  return {gH.to(dtype).contiguous(), gg.to(dtype).contiguous(), gc.to(dtype).contiguous()};
}

// One problem's gradients of JtWJ (k x k, row-major gH) and JtWr (gg) as the backward passes use
// them: S = gH + gH^T (JtWJ is a symmetric function of J) and gg, in double.
template <int K, class T>
__attribute__((always_inline)) inline void load_sum_gradients(const T* gH, const T* gg, real (*S)[K], real* gge) {
  for (int k = 0; k < K; ++k) {
    gge[k] = gg[k];
    for (int l = 0; l < K; ++l) S[k][l] = real(gH[k * K + l]) + real(gH[l * K + k]);
  }
}

// One point's term of act_normal_equations' backward. With q = X p~, x = q_{0..d-1} / q_d
// (x = q for d = n), r = x - target and J_ak = ((G_k q)_a - x_a (G_k q)_d) / q_d (G_k q for
// d = n) -- Generic<G>::act and act_jacobian -- and S = gH + gH^T:
//   Jbar_a = w (S J_a + r_a gg),  rbar_a = w (J_a . gg + 2 gc r_a),
//   wbar = sum_a (J_a . S J_a / 2 + r_a J_a . gg + gc r_a^2),
// taken back through J and r to q, then to X (added to gX, the n x n entries), the point (gp)
// and its target (gt). The generators enter only through G_k q and its adjoint, whose zero
// entries fold away at compile time (the loops over the constexpr table are unrolled), so J's
// structural zeros drop out of S J as well.
template <class G>
struct ActedPoint {
  static constexpr int K = G::K, N = G::N, D = G::D;
  static constexpr bool kDehomogenise = D < N;
  __attribute__((always_inline)) static inline void backward(const real* X, const real* p, const real* target, real w,
                                                             const real (*S)[K], const real* gg, real gc, real* gX,
                                                             real* gp, real* gt, real& gw) {
    real ph[N], q[N];
    for (int a = 0; a < D; ++a) ph[a] = p[a];
    if constexpr (kDehomogenise) ph[D] = 1;
    matmul<N, N, 1>(X, ph, q);
    const real iw = kDehomogenise ? 1 / q[N - 1] : real(1);
    real x[D], r[D], Gq[K][N], J[D][K];
    for (int a = 0; a < D; ++a) x[a] = q[a] * iw, r[a] = x[a] - target[a];
#pragma GCC unroll 16
    for (int k = 0; k < K; ++k) {
#pragma GCC unroll 16
      for (int m = 0; m < N; ++m) Gq[k][m] = 0;
#pragma GCC unroll 16
      for (int e = 0; e < N * N; ++e)
        if (G::gens[k][e] != 0) Gq[k][e / N] += G::gens[k][e] * q[e % N];  // the test folds at compile time
#pragma GCC unroll 16
      for (int a = 0; a < D; ++a) J[a][k] = kDehomogenise ? (Gq[k][a] - x[a] * Gq[k][N - 1]) * iw : Gq[k][a];
    }
    real Jbar[D][K], rbar[D];
    gw = 0;
    for (int a = 0; a < D; ++a) {
      real Jg = 0, JSJ = 0;
#pragma GCC unroll 16
      for (int k = 0; k < K; ++k) {
        real SJ = 0;
#pragma GCC unroll 16
        for (int l = 0; l < K; ++l) SJ += S[k][l] * J[a][l];
        Jg += J[a][k] * gg[k];
        JSJ += J[a][k] * SJ;
        Jbar[a][k] = w * (SJ + r[a] * gg[k]);
      }
      rbar[a] = w * (Jg + 2 * gc * r[a]);
      gw += JSJ / 2 + r[a] * Jg + gc * r[a] * r[a];
      gt[a] = -rbar[a];
    }
    // through J to G_k q (then q), x and 1 / q_d
    real qbar[N] = {}, xbar[D], iwbar = 0;
    for (int a = 0; a < D; ++a) xbar[a] = rbar[a];
#pragma GCC unroll 16
    for (int k = 0; k < K; ++k) {
      real Gqbar[N] = {};
#pragma GCC unroll 16
      for (int a = 0; a < D; ++a) {
        if constexpr (kDehomogenise) {
          Gqbar[a] = Jbar[a][k] * iw;
          Gqbar[N - 1] -= Jbar[a][k] * x[a] * iw;
          xbar[a] -= Jbar[a][k] * Gq[k][N - 1] * iw;
          iwbar += Jbar[a][k] * (Gq[k][a] - x[a] * Gq[k][N - 1]);
        } else {
          Gqbar[a] = Jbar[a][k];
        }
      }
#pragma GCC unroll 16
      for (int e = 0; e < N * N; ++e)
        if (G::gens[k][e] != 0) qbar[e % N] += G::gens[k][e] * Gqbar[e / N];
    }
    // x = q_{0..d-1} / q_d
    for (int a = 0; a < D; ++a) qbar[a] += xbar[a] * iw;
    if constexpr (kDehomogenise) {
      for (int a = 0; a < D; ++a) iwbar += xbar[a] * q[a];
      qbar[N - 1] -= iwbar * iw * iw;
    }
    // q = X p~
    for (int i = 0; i < N; ++i)
      for (int j = 0; j < N; ++j) gX[i * N + j] += qbar[i] * ph[j];
    for (int j = 0; j < D; ++j) {
      real s = 0;
      for (int i = 0; i < N; ++i) s += X[i * N + j] * qbar[i];
      gp[j] = s;
    }
  }
};

// act_normal_equations_backward over problems [b0, b1) (P points each), compiled for AVX2+FMA
// and baseline through simd_dispatch_avx2 (ActBackwardBody)
template <class G, class T>
__attribute__((always_inline)) inline void act_backward_range(const T* Xp, const T* pp, const T* tp, const T* wp,
                                                              const T* gHp, const T* ggp, const T* gcp, T* gXp,
                                                              T* gpp, T* gtp, T* gwp, int64_t P, int64_t b0,
                                                              int64_t b1) {
  constexpr int K = G::K, N = G::N, D = G::D;
  for (int64_t b = b0; b < b1; ++b) {
    real Xe[N * N], S[K][K], gge[K], gXe[N * N] = {};
    for (int e = 0; e < N * N; ++e) Xe[e] = Xp[b * N * N + e];
    load_sum_gradients<K>(gHp + b * K * K, ggp + b * K, S, gge);
    const real gce = gcp[b];
    for (int64_t i = 0; i < P; ++i) {
      const int64_t pi = b * P + i;
      real pe[D], te[D], gpe[D], gte[D], gwe;
      for (int a = 0; a < D; ++a) pe[a] = pp[pi * D + a], te[a] = tp[pi * D + a];
      ActedPoint<G>::backward(Xe, pe, te, real(wp[pi]), S, gge, gce, gXe, gpe, gte, gwe);
      for (int a = 0; a < D; ++a) {
        gpp[pi * D + a] = static_cast<T>(gpe[a]);
        gtp[pi * D + a] = static_cast<T>(gte[a]);
      }
      gwp[pi] = static_cast<T>(gwe);
    }
    for (int e = 0; e < N * N; ++e) gXp[b * N * N + e] = static_cast<T>(gXe[e]);
  }
}
template <class G, class T>
struct ActBackwardBody {
  template <class... A>
  TORCHLIE_TARGET_AVX2 __attribute__((always_inline)) static void simd(A... a) {
    act_backward_range<G, T>(a...);
  }
  template <class... A>
  __attribute__((always_inline)) static void baseline(A... a) {
    act_backward_range<G, T>(a...);
  }
};

// The backward of act_normal_equations (a first-order backward, as project_normal_equations'):
// from the gradients gH (..., k, k), gg (..., k), gc (...) of its three sums, with S = gH + gH^T,
// per point Jbar = w (J S + r gg^T) (d x k), rbar = w (J gg + 2 gc r) and
// wbar = sum_a (J_a . S J_a / 2 + r_a J_a . gg + gc r_a^2), then through r = act(X, p) - target
// and J = act_jacobian(X, p) (ActedPoint above): the gradients of X (its n x n entries), p,
// target and the weights.
template <class G>
std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor> act_normal_equations_backward(
    const at::Tensor& X_, const at::Tensor& p_, const at::Tensor& t_, const at::Tensor& w_, const at::Tensor& gH_,
    const at::Tensor& gg_, const at::Tensor& gc_) {
  const char* op = "act_normal_equations_backward";
  check_normal_equations_operands<G>(op, X_, p_, t_, w_);
  const auto batch = batch_of(X_, 2);
  const auto sums = sum_gradients<G>(op, X_, gH_, gg_, gc_);
  const at::Tensor &gH = sums[0], &gg = sums[1], &gc = sums[2];
  const auto X = X_.contiguous(), p = p_.contiguous(), t = t_.contiguous(), w = w_.contiguous();
  const int64_t B = numel_of(batch), P = p.size(-2);
  auto gX = new_output(X.sizes(), X.options());
  auto gp = new_output(p.sizes(), X.options());
  auto gt = new_output(t.sizes(), X.options());
  auto gw = new_output(w.sizes(), X.options());
  if (B == 0) return {gX, gp, gt, gw};
  AT_DISPATCH_FLOATING_TYPES(X.scalar_type(), "act_normal_equations_backward", [&] {
    const scalar_t *Xp = X.const_data_ptr<scalar_t>(), *pp = p.const_data_ptr<scalar_t>(),
                   *tp = t.const_data_ptr<scalar_t>(), *wp = w.const_data_ptr<scalar_t>(),
                   *gHp = gH.const_data_ptr<scalar_t>(), *ggp = gg.const_data_ptr<scalar_t>(),
                   *gcp = gc.const_data_ptr<scalar_t>();
    scalar_t *gXp = gX.mutable_data_ptr<scalar_t>(), *gpp = gp.mutable_data_ptr<scalar_t>(),
             *gtp = gt.mutable_data_ptr<scalar_t>(), *gwp = gw.mutable_data_ptr<scalar_t>();
    at::parallel_for(0, B, std::max<int64_t>(1, 4096 / std::max<int64_t>(P, 1)), [&](int64_t b0, int64_t b1) {
      simd_dispatch_avx2<ActBackwardBody<G, scalar_t>>(Xp, pp, tp, wp, gHp, ggp, gcp, gXp, gpp, gtp, gwp, P, b0, b1);
    });
  });
  return {gX, gp, gt, gw};
}

// One point's term of project_normal_equations, added to the upper triangle of H, to g and to the
// cost; returns whether the point is in front of the camera, and ORs the non-finite bits of its
// depth into `bad` (a depth that overflowed to Inf or NaN poisons the problem instead of passing
// or failing the in-front test). With q = X p~, x = q_{0..d-1} / q_d
// (x = q for d = n), h = C x, z = h_{d-1}, pi = h_{0..d-2} / z:
//   J_ak = sum_m Mq_am (G_k q)_m,  Mq = (1/z) (C_{0..d-2,:} - pi C_{d-1,:}) Dh(q),
//   Dh(q) = [I, -x] / q_d (the dehomogenisation; I for d = n),
// so the generators enter only through G_k q, whose zero entries fold away at compile time (the
// loops over the constexpr generator table are unrolled).
template <class G>
struct ProjectedPoint {
  static constexpr int K = G::K, N = G::N, D = G::D;
  static constexpr bool row_used(int k, int m) {
    for (int j = 0; j < N; ++j)
      if (G::gens[k][m * N + j] != 0) return true;
    return false;
  }
  // one point's intermediate values (the backward differentiates through them)
  struct Values {
    real ph[N], q[N], iw, x[D], h[D], iz, pa[D - 1], r[D - 1], M[D - 1][D], xm[D - 1], Mq[D - 1][N], J[D - 1][K];
  };
  // v from the point; false behind the camera (and v past h, iz unset), ORing the non-finite bits
  // of the depth into `bad`
  __attribute__((always_inline)) static inline bool evaluate(const real* X, const real* C, const real* p,
                                                             const real* target, Values& v, uint64_t& bad) {
    for (int a = 0; a < D; ++a) v.ph[a] = p[a];
    if constexpr (D < N) v.ph[D] = 1;
    matmul<N, N, 1>(X, v.ph, v.q);
    v.iw = D < N ? 1 / v.q[N - 1] : real(1);
    for (int a = 0; a < D; ++a) v.x[a] = v.q[a] * v.iw;
    matmul<D, D, 1>(C, v.x, v.h);
    const real z = v.h[D - 1];
    bad |= nonfinite_bits(z);
    if (!(z > 0)) return false;  // behind the camera or on its plane
    v.iz = 1 / z;
    for (int a = 0; a < D - 1; ++a) {
      v.pa[a] = v.h[a] * v.iz;
      v.r[a] = v.pa[a] - target[a];
      real xm = 0;
      for (int m = 0; m < D; ++m) {
        v.M[a][m] = (C[a * D + m] - v.pa[a] * C[(D - 1) * D + m]) * v.iz;
        v.Mq[a][m] = v.M[a][m] * v.iw;
        xm += v.M[a][m] * v.x[m];
      }
      v.xm[a] = xm;
      if constexpr (D < N) v.Mq[a][D] = -xm * v.iw;
    }
#pragma GCC unroll 16
    for (int k = 0; k < K; ++k) {
      real Gq[N] = {};
#pragma GCC unroll 16
      for (int e = 0; e < N * N; ++e)
        if (G::gens[k][e] != 0) Gq[e / N] += G::gens[k][e] * v.q[e % N];  // the test folds at compile time
      for (int a = 0; a < D - 1; ++a) {
        real s = 0;
#pragma GCC unroll 16
        for (int m = 0; m < N; ++m)
          if (row_used(k, m)) s += v.Mq[a][m] * Gq[m];  // only the rows where G_k has an entry
        v.J[a][k] = s;
      }
    }
    return true;
  }
  static inline bool add(const real* X, const real* C, const real* p, const real* target, real w, real (*H)[K],
                         real* g, real& cost, uint64_t& bad) {
    Values v;
    if (!evaluate(X, C, p, target, v, bad)) return false;
    for (int a = 0; a < D - 1; ++a) {
      cost += w * v.r[a] * v.r[a];
#pragma GCC unroll 16
      for (int k = 0; k < K; ++k) {
        const real wJ = w * v.J[a][k];
        g[k] += wJ * v.r[a];
#pragma GCC unroll 16
        for (int l = k; l < K; ++l) H[k][l] += wJ * v.J[a][l];
      }
    }
    return true;
  }

  // The backward of one point's term: with S = gH + gH^T, the gradients of
  // L = <gH, w J^T J> + <gg, w J^T r> + gc w |r|^2 with respect to J, r and w are
  //   Jbar_a = w (S J_a + r_a gg),  rbar_a = w (J_a . gg + 2 gc r_a),
  //   wbar = sum_a (J_a . S J_a / 2 + r_a J_a . gg + gc r_a^2),
  // taken back through the forward's intermediate values (evaluate) to X (added to gX, the n x n
  // entries), C (added to gC), the point (gp), its target (gt) and its weight (gw). Behind the
  // camera every gradient is 0 (the point has weight 0). ORs the depth's non-finite bits into `bad`
  // as the forward does.
  __attribute__((always_inline)) static inline void backward(const real* X, const real* C, const real* p,
                                                             const real* target, real w, const real (*S)[K],
                                                             const real* gg, real gc, real* gX, real* gC, real* gp,
                                                             real* gt, real& gw, uint64_t& bad) {
    Values v;
    for (int a = 0; a < D; ++a) gp[a] = 0;
    for (int a = 0; a < D - 1; ++a) gt[a] = 0;
    gw = 0;
    if (!evaluate(X, C, p, target, v, bad)) return;
    real Jbar[D - 1][K], rbar[D - 1];
    for (int a = 0; a < D - 1; ++a) {
      real Jg = 0, JSJ = 0;
      for (int k = 0; k < K; ++k) {
        real SJ = 0;
        for (int l = 0; l < K; ++l) SJ += S[k][l] * v.J[a][l];
        Jg += v.J[a][k] * gg[k];
        JSJ += v.J[a][k] * SJ;
        Jbar[a][k] = w * (SJ + v.r[a] * gg[k]);
      }
      rbar[a] = w * (Jg + 2 * gc * v.r[a]);
      gw += JSJ / 2 + v.r[a] * Jg + gc * v.r[a] * v.r[a];
    }
    // J_ak = sum_m Mq_am (G_k q)_m
    real Mqbar[D - 1][N] = {}, qbar[N] = {};
#pragma GCC unroll 16
    for (int k = 0; k < K; ++k) {
      real Gq[N] = {}, Gqbar[N] = {};
#pragma GCC unroll 16
      for (int e = 0; e < N * N; ++e)
        if (G::gens[k][e] != 0) Gq[e / N] += G::gens[k][e] * v.q[e % N];
      for (int a = 0; a < D - 1; ++a)
#pragma GCC unroll 16
        for (int m = 0; m < N; ++m)
          if (row_used(k, m)) {
            Mqbar[a][m] += Jbar[a][k] * Gq[m];
            Gqbar[m] += Jbar[a][k] * v.Mq[a][m];
          }
#pragma GCC unroll 16
      for (int e = 0; e < N * N; ++e)
        if (G::gens[k][e] != 0) qbar[e % N] += G::gens[k][e] * Gqbar[e / N];
    }
    // Mq_am = M_am iw (m < d), Mq_ad = -xm_a iw (d < n), xm_a = sum_m M_am x_m
    real Mbar[D - 1][D], xbar[D] = {}, iwbar = 0;
    for (int a = 0; a < D - 1; ++a)
      for (int m = 0; m < D; ++m) {
        Mbar[a][m] = Mqbar[a][m] * v.iw;
        iwbar += Mqbar[a][m] * v.M[a][m];
      }
    if constexpr (D < N)
      for (int a = 0; a < D - 1; ++a) {
        const real xmbar = -Mqbar[a][D] * v.iw;
        iwbar -= Mqbar[a][D] * v.xm[a];
        for (int m = 0; m < D; ++m) {
          Mbar[a][m] += xmbar * v.x[m];
          xbar[m] += xmbar * v.M[a][m];
        }
      }
    // M_am = (C_am - pa_a C_{d-1,m}) iz, r = pa - target, pa = h_{0..d-2} iz, iz = 1 / h_{d-1}
    real hbar[D] = {}, izbar = 0;
    for (int a = 0; a < D - 1; ++a) {
      real pabar = rbar[a];
      for (int m = 0; m < D; ++m) {
        gC[a * D + m] += Mbar[a][m] * v.iz;
        gC[(D - 1) * D + m] -= Mbar[a][m] * v.pa[a] * v.iz;
        pabar -= Mbar[a][m] * C[(D - 1) * D + m] * v.iz;
        izbar += Mbar[a][m] * (C[a * D + m] - v.pa[a] * C[(D - 1) * D + m]);
      }
      gt[a] = -rbar[a];
      hbar[a] = pabar * v.iz;
      izbar += pabar * v.h[a];
    }
    hbar[D - 1] = -izbar * v.iz * v.iz;
    // h = C x
    for (int i = 0; i < D; ++i)
      for (int m = 0; m < D; ++m) {
        gC[i * D + m] += hbar[i] * v.x[m];
        xbar[m] += C[i * D + m] * hbar[i];
      }
    // x = q_{0..d-1} iw, iw = 1 / q_d (d < n)
    for (int m = 0; m < D; ++m) qbar[m] += xbar[m] * v.iw;
    if constexpr (D < N) {
      for (int m = 0; m < D; ++m) iwbar += xbar[m] * v.q[m];
      qbar[N - 1] -= iwbar * v.iw * v.iw;
    }
    // q = X p~
    for (int i = 0; i < N; ++i)
      for (int j = 0; j < N; ++j) gX[i * N + j] += qbar[i] * v.ph[j];
    for (int j = 0; j < D; ++j) {
      real s = 0;
      for (int i = 0; i < N; ++i) s += X[i * N + j] * qbar[i];
      gp[j] = s;
    }
  }
};

// Fused Gauss-Newton normal equations of the projected point action (a pinhole camera of
// intrinsics C, (d x d), at pose X): per point x_i = act(X, p_i), h_i = C x_i,
//   r_i = pi(h_i) - uv_i,  pi(h) = h_{0..d-2} / h_{d-1},
//   J_i = d r_i / d delta under X <- exp(delta) X = (1/h_{d-1}) [I, -pi(h_i)] C act_jacobian(X, p_i),
// summed over the points in front of the camera (h_{d-1} > 0; the others get weight 0):
//   JtWJ = sum w_i J_i^T J_i,  JtWr = sum w_i J_i^T r_i,  wrss = sum w_i |r_i|^2,
// and the number of points in front. A NaN or Inf in any operand of a problem, or a depth h_{d-1}
// that is not finite, makes its three sums NaN: nothing non-finite is hidden by the in-front test.
// X (..., n, n), p (..., P, d), uv (..., P, d-1), C (..., d, d), weight (..., P), one batch shape.
// project_normal_equations' operand checks (also its backward's, named op)
template <class G>
void check_projection_operands(const char* op, const at::Tensor& X_, const at::Tensor& p_, const at::Tensor& uv_,
                               const at::Tensor& C_, const at::Tensor& w_) {
  constexpr int D = G::D;
  check_matrix<G>(op, X_);
  TORCH_CHECK_TYPE(X_.scalar_type() == at::kFloat || X_.scalar_type() == at::kDouble, G::name, ".", op,
                   ": expected float32 or float64, got ", X_.scalar_type());
  for (const at::Tensor* t : {&p_, &uv_, &C_, &w_}) check_same_dtype(G::name, op, X_, *t);
  const auto batch = batch_of(X_, 2);
  TORCH_CHECK_VALUE(p_.dim() == X_.dim() && p_.size(-1) == D && batch_of(p_, 2).equals(batch), G::name, ".", op,
                    ": expected points of shape (..., P, ", D, ") with the batch shape of X ", shape_str(X_.sizes()),
                    ", got ", shape_str(p_.sizes()));
  const auto per_point = p_.sizes().slice(0, p_.dim() - 1);
  TORCH_CHECK_VALUE(uv_.dim() == p_.dim() && uv_.size(-1) == D - 1 && batch_of(uv_, 1).equals(per_point), G::name,
                    ".", op, ": expected image points of shape ", shape_str(concat(per_point, {D - 1})), ", got ",
                    shape_str(uv_.sizes()));
  TORCH_CHECK_VALUE(C_.sizes().equals(concat(batch, {D, D})), G::name, ".", op, ": expected intrinsics of shape ",
                    shape_str(concat(batch, {D, D})), ", got ", shape_str(C_.sizes()));
  TORCH_CHECK_VALUE(w_.sizes().equals(per_point), G::name, ".", op, ": weights must have shape ",
                    shape_str(per_point), ", got ", shape_str(w_.sizes()));
}

template <class G>
std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor> project_normal_equations(
    const at::Tensor& X_, const at::Tensor& p_, const at::Tensor& uv_, const at::Tensor& C_, const at::Tensor& w_) {
  constexpr int K = G::K, N = G::N, D = G::D;
  check_projection_operands<G>("project_normal_equations", X_, p_, uv_, C_, w_);
  const auto batch = batch_of(X_, 2);
  const auto X = X_.contiguous(), p = p_.contiguous(), uv = uv_.contiguous(), C = C_.contiguous(),
             w = w_.contiguous();
  const int64_t B = numel_of(batch), P = p.size(-2);
  auto A = new_output(concat(batch, {K, K}), X.options());
  auto g = new_output(concat(batch, {K}), X.options());
  auto c = new_output(batch, X.options());
  auto count = new_output(batch, X.options().dtype(at::kLong));
  if (B == 0) return {A, g, c, count};
  AT_DISPATCH_FLOATING_TYPES(X.scalar_type(), "project_normal_equations", [&] {
    const scalar_t *Xp = X.const_data_ptr<scalar_t>(), *pp = p.const_data_ptr<scalar_t>(),
                   *up = uv.const_data_ptr<scalar_t>(), *Cp = C.const_data_ptr<scalar_t>(),
                   *wp = w.const_data_ptr<scalar_t>();
    scalar_t *Ap = A.mutable_data_ptr<scalar_t>(), *gp = g.mutable_data_ptr<scalar_t>(),
             *cp = c.mutable_data_ptr<scalar_t>();
    int64_t* np = count.mutable_data_ptr<int64_t>();
    at::parallel_for(0, B, std::max<int64_t>(1, 8192 / std::max<int64_t>(P, 1)), [&](int64_t b0, int64_t b1) {
      for (int64_t b = b0; b < b1; ++b) {
        real Xe[N * N], Ce[D * D];
        uint64_t bad = 0;
        for (int e = 0; e < N * N; ++e) Xe[e] = Xp[b * N * N + e], bad |= nonfinite_bits(Xe[e]);
        for (int e = 0; e < D * D; ++e) Ce[e] = Cp[b * D * D + e], bad |= nonfinite_bits(Ce[e]);
        real H[K][K] = {}, gv[K] = {}, cost = 0;
        int64_t in_front = 0;
        for (int64_t i = 0; i < P; ++i) {
          const int64_t pi = b * P + i;
          real pe[D], target[D - 1];
          for (int a = 0; a < D; ++a) pe[a] = pp[pi * D + a], bad |= nonfinite_bits(pe[a]);
          for (int a = 0; a < D - 1; ++a) target[a] = up[pi * (D - 1) + a], bad |= nonfinite_bits(target[a]);
          const real wi = wp[pi];
          bad |= nonfinite_bits(wi);
          in_front += ProjectedPoint<G>::add(Xe, Ce, pe, target, wi, H, gv, cost, bad);
        }
        const bool nonfinite = (bad >> 63) != 0;
        const real nan = std::numeric_limits<real>::quiet_NaN();
        for (int k = 0; k < K; ++k) {
          gp[b * K + k] = static_cast<scalar_t>(nonfinite ? nan : gv[k]);
          for (int l = k; l < K; ++l) {
            const scalar_t v = static_cast<scalar_t>(nonfinite ? nan : H[k][l]);
            Ap[b * K * K + k * K + l] = v, Ap[b * K * K + l * K + k] = v;
          }
        }
        cp[b] = static_cast<scalar_t>(nonfinite ? nan : cost);
        np[b] = in_front;
      }
    });
  });
  return {A, g, c, count};
}

// project_normal_equations_backward over problems [b0, b1) (P points each), compiled for AVX2+FMA
// and baseline through simd_dispatch_avx2 (ProjectionBackwardBody)
template <class G, class T>
__attribute__((always_inline)) inline void projection_backward_range(
    const T* Xp, const T* pp, const T* up, const T* Cp, const T* wp, const T* gHp, const T* ggp, const T* gcp, T* gXp,
    T* gpp, T* guvp, T* gCp, T* gwp, int64_t P, int64_t b0, int64_t b1) {
  constexpr int K = G::K, N = G::N, D = G::D;
  using scalar_t = T;
  for (int64_t b = b0; b < b1; ++b) {
    real Xe[N * N], Ce[D * D], S[K][K], gge[K], gXe[N * N] = {}, gCe[D * D] = {};
    uint64_t bad = 0;
    for (int e = 0; e < N * N; ++e) Xe[e] = Xp[b * N * N + e], bad |= nonfinite_bits(Xe[e]);
    for (int e = 0; e < D * D; ++e) Ce[e] = Cp[b * D * D + e], bad |= nonfinite_bits(Ce[e]);
    load_sum_gradients<K>(gHp + b * K * K, ggp + b * K, S, gge);
    const real gce = gcp[b];
    for (int64_t i = 0; i < P; ++i) {
      const int64_t pi = b * P + i;
      real pe[D], target[D - 1], gpe[D], gte[D - 1], gwe;
      for (int a = 0; a < D; ++a) pe[a] = pp[pi * D + a], bad |= nonfinite_bits(pe[a]);
      for (int a = 0; a < D - 1; ++a) target[a] = up[pi * (D - 1) + a], bad |= nonfinite_bits(target[a]);
      const real wi = wp[pi];
      bad |= nonfinite_bits(wi);
      ProjectedPoint<G>::backward(Xe, Ce, pe, target, wi, S, gge, gce, gXe, gCe, gpe, gte, gwe, bad);
      for (int a = 0; a < D; ++a) gpp[pi * D + a] = static_cast<scalar_t>(gpe[a]);
      for (int a = 0; a < D - 1; ++a) guvp[pi * (D - 1) + a] = static_cast<scalar_t>(gte[a]);
      gwp[pi] = static_cast<scalar_t>(gwe);
    }
    const bool nonfinite = (bad >> 63) != 0;
    const real nan = std::numeric_limits<real>::quiet_NaN();
    for (int e = 0; e < N * N; ++e) gXp[b * N * N + e] = static_cast<scalar_t>(nonfinite ? nan : gXe[e]);
    for (int e = 0; e < D * D; ++e) gCp[b * D * D + e] = static_cast<scalar_t>(nonfinite ? nan : gCe[e]);
    if (nonfinite)
      for (int64_t i = 0; i < P; ++i) {
        const int64_t pi = b * P + i;
        for (int a = 0; a < D; ++a) gpp[pi * D + a] = static_cast<scalar_t>(nan);
        for (int a = 0; a < D - 1; ++a) guvp[pi * (D - 1) + a] = static_cast<scalar_t>(nan);
        gwp[pi] = static_cast<scalar_t>(nan);
      }
  }
}
template <class G, class T>
struct ProjectionBackwardBody {
  template <class... A>
  TORCHLIE_TARGET_AVX2 __attribute__((always_inline)) static void simd(A... a) {
    projection_backward_range<G, T>(a...);
  }
  template <class... A>
  __attribute__((always_inline)) static void baseline(A... a) {
    projection_backward_range<G, T>(a...);
  }
};

// The backward of project_normal_equations (a first-order backward: the Python wrapper's
// autograd.Function calls it; a backward that must itself be differentiable composes torch ops):
// from the gradients gH (..., k, k), gg (..., k), gc (...) of its three sums, the gradients of
// X (the n x n entries), p, uv, C and the weights, one pass over each problem's points
// (ProjectedPoint::backward). The number of points in front has no gradient. A problem whose
// sums are NaN (a non-finite operand or depth) gets NaN gradients.
template <class G>
std::tuple<at::Tensor, at::Tensor, at::Tensor, at::Tensor, at::Tensor> project_normal_equations_backward(
    const at::Tensor& X_, const at::Tensor& p_, const at::Tensor& uv_, const at::Tensor& C_, const at::Tensor& w_,
    const at::Tensor& gH_, const at::Tensor& gg_, const at::Tensor& gc_) {
  const char* op = "project_normal_equations_backward";
  check_projection_operands<G>(op, X_, p_, uv_, C_, w_);
  const auto batch = batch_of(X_, 2);
  const auto sums = sum_gradients<G>(op, X_, gH_, gg_, gc_);
  const at::Tensor &gH = sums[0], &gg = sums[1], &gc = sums[2];
  const auto X = X_.contiguous(), p = p_.contiguous(), uv = uv_.contiguous(), C = C_.contiguous(),
             w = w_.contiguous();
  const int64_t B = numel_of(batch), P = p.size(-2);
  auto gX = new_output(X.sizes(), X.options());
  auto gp = new_output(p.sizes(), X.options());
  auto guv = new_output(uv.sizes(), X.options());
  auto gC = new_output(C.sizes(), X.options());
  auto gw = new_output(w.sizes(), X.options());
  if (B == 0) return {gX, gp, guv, gC, gw};
  AT_DISPATCH_FLOATING_TYPES(X.scalar_type(), "project_normal_equations_backward", [&] {
    const scalar_t *Xp = X.const_data_ptr<scalar_t>(), *pp = p.const_data_ptr<scalar_t>(),
                   *up = uv.const_data_ptr<scalar_t>(), *Cp = C.const_data_ptr<scalar_t>(),
                   *wp = w.const_data_ptr<scalar_t>(), *gHp = gH.const_data_ptr<scalar_t>(),
                   *ggp = gg.const_data_ptr<scalar_t>(), *gcp = gc.const_data_ptr<scalar_t>();
    scalar_t *gXp = gX.mutable_data_ptr<scalar_t>(), *gpp = gp.mutable_data_ptr<scalar_t>(),
             *guvp = guv.mutable_data_ptr<scalar_t>(), *gCp = gC.mutable_data_ptr<scalar_t>(),
             *gwp = gw.mutable_data_ptr<scalar_t>();
    at::parallel_for(0, B, std::max<int64_t>(1, 4096 / std::max<int64_t>(P, 1)), [&](int64_t b0, int64_t b1) {
      simd_dispatch_avx2<ProjectionBackwardBody<G, scalar_t>>(Xp, pp, up, Cp, wp, gHp, ggp, gcp, gXp, gpp, guvp, gCp,
                                                               gwp, P, b0, b1);
    });
  });
  return {gX, gp, guv, gC, gw};
}

}  // namespace torchlie
