// The fused Gauss-Newton normal equations of the point action (act_normal_equations).
#pragma once
#include <ATen/core/Tensor.h>
#include <ATen/Dispatch.h>
#include <ATen/Parallel.h>

#include <tuple>

#include "batch/checks.h"
#include "core/generic.h"
#include "memory/output_cache.h"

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
  // M_{mj,m'j'} from the moments
  inline real M(int mm, int j, int mm2, int j2) const {
    int s;
    if (D == N || (mm < D && mm2 < D)) {
      if (mm != mm2) return 0;
      s = 0;
    } else if (mm < D) {
      s = 1 + mm;
    } else if (mm2 < D) {
      s = 1 + mm2;
    } else {
      s = D + 1;
    }
    return m[s][pair_index(j, j2)];
  }

  template <class G>
  inline void finish(real* A, real* g) const {
    constexpr int K = G::K;
    // nonzeros of each generator (a handful)
    int nnz[K], idx[K][N * N];
    for (int k = 0; k < K; ++k) {
      nnz[k] = 0;
      for (int e = 0; e < N * N; ++e)
        if (G::gens[k][e] != 0) idx[k][nnz[k]++] = e;
    }
    for (int k = 0; k < K; ++k) {
      real gk = 0;
      for (int a = 0; a < nnz[k]; ++a) gk += G::gens[k][idx[k][a]] * gm[idx[k][a] / N][idx[k][a] % N];
      g[k] = gk;
      for (int l = k; l < K; ++l) {
        real akl = 0;
        for (int a = 0; a < nnz[k]; ++a) {
          const int e = idx[k][a];
          for (int c = 0; c < nnz[l]; ++c) {
            const int f = idx[l][c];
            akl += G::gens[k][e] * G::gens[l][f] * M(e / N, e % N, f / N, f % N);
          }
        }
        A[k * K + l] = akl, A[l * K + k] = akl;
      }
    }
  }
};

// Fused Gauss-Newton normal equations of the point action, one problem per batch element:
// r_i = act(X, p_i) - target_i, J_i = act_jacobian(X, p_i) (d x k),
//   JtWJ = sum_i w_i J_i^T J_i,  JtWr = sum_i w_i J_i^T r_i,  wrss = sum_i w_i |r_i|^2.
// X (..., n, n), p and target (..., P, d), weight (..., P). Forward only (a solver's inner
// loop); the Python wrapper composes differentiable ops when gradients are required.
template <class G>
std::tuple<at::Tensor, at::Tensor, at::Tensor> act_normal_equations(const at::Tensor& X_, const at::Tensor& p_,
                                                                    const at::Tensor& t_, const at::Tensor& w_) {
  constexpr int K = G::K, N = G::N, D = G::D;
  const char* op = "act_normal_equations";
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

}  // namespace torchlie
