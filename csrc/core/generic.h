// Group-generic per-element math, written once against a group's generator table.
//
// A group G provides: K (dof), N (matrix size), D (Euclidean point dimension), gens[K][N*N]
// (the note's generators), and the per-element functions exp, log, inv, adjoint, jl, jl_inv
// (closed forms where they exist; the others forward to the generic versions below).
#pragma once

#include "core/matrix_functions.h"
#include "core/series.h"
#include "core/small_matrix.h"

namespace torchlie {

template <class G>
struct Generic {
  static constexpr int K = G::K, N = G::N, NN = G::N * G::N;

  static real gen_norm2(int k) {
    real s = 0;
    for (int e = 0; e < NN; ++e) s += G::gens[k][e] * G::gens[k][e];
    return s;
  }

  // alg(v) = sum v_i G_i (eq 2)
  static void hat(const real* v, real* M) {
    for (int e = 0; e < NN; ++e) M[e] = 0;
    // fully unrolled, so that the tests on the constexpr generator table fold away
#pragma GCC unroll 16
    for (int k = 0; k < K; ++k)
#pragma GCC unroll 16
      for (int e = 0; e < NN; ++e)
        if (G::gens[k][e] != 0) M[e] += v[k] * G::gens[k][e];
  }

  // least-squares coefficients: the generators are mutually orthogonal (Frobenius), so
  // vee(M)_i = <G_i, M> / <G_i, G_i>
  static void vee(const real* M, real* v) {
    // fully unrolled, so that the tests on the constexpr generator table fold away
#pragma GCC unroll 16
    for (int k = 0; k < K; ++k) {
      real s = 0;
#pragma GCC unroll 16
      for (int e = 0; e < NN; ++e)
        if (G::gens[k][e] != 0) s += G::gens[k][e] * M[e];
      v[k] = s / gen_norm2(k);
    }
  }

  // adjoint of vee: <vee(M), w> = <M, vee_star(w)>
  static void vee_star(const real* w, real* M) {
    for (int e = 0; e < NN; ++e) M[e] = 0;
    // fully unrolled, so that the tests on the constexpr generator table fold away
#pragma GCC unroll 16
    for (int k = 0; k < K; ++k) {
      const real c = w[k] / gen_norm2(k);
#pragma GCC unroll 16
      for (int e = 0; e < NN; ++e)
        if (G::gens[k][e] != 0) M[e] += c * G::gens[k][e];
    }
  }

  // gamma_i = <G_i, M> (the transpose of hat)
  static void hat_transpose(const real* M, real* g) {
    // fully unrolled, so that the tests on the constexpr generator table fold away
#pragma GCC unroll 16
    for (int k = 0; k < K; ++k) {
      real s = 0;
#pragma GCC unroll 16
      for (int e = 0; e < NN; ++e)
        if (G::gens[k][e] != 0) s += G::gens[k][e] * M[e];
      g[k] = s;
    }
  }

  // ad_v (K x K): ad_v w = vee([hat v, hat w])
  static void ad(const real* v, real* A) {
    real H[NN], C[NN], t1[NN], t2[NN], col[K];
    hat(v, H);
#pragma GCC unroll 16
    for (int j = 0; j < K; ++j) {
      matmul<N, N, N>(H, G::gens[j], t1);
      matmul<N, N, N>(G::gens[j], H, t2);
      for (int e = 0; e < NN; ++e) C[e] = t1[e] - t2[e];
      vee(C, col);
      for (int i = 0; i < K; ++i) A[i * K + j] = col[i];
    }
  }

  // Adj_X by its definition, conjugation (eq 17): column j = vee(X G_j X^-1)
  static void adjoint_by_conjugation(const real* X, real* A) {
    real Y[NN], t1[NN], M[NN], col[K];
    G::inv(X, Y);
#pragma GCC unroll 16
    for (int j = 0; j < K; ++j) {
      matmul<N, N, N>(X, G::gens[j], t1);
      matmul<N, N, N>(t1, Y, M);
      vee(M, col);
      for (int i = 0; i < K; ++i) A[i * K + j] = col[i];
    }
  }

  // jl(v) = phi(ad_v), phi(A) = sum A^n/(n+1)!, exact (scaling and squaring)
  static void jl_series(const real* v, real* J) {
    real A[K * K], E[K * K];
    ad(v, A);
    expm_phi<K>(A, E, J);
  }

  static void jl_inv_by_inversion(const real* v, real* Ji) {
    real J[K * K];
    G::jl(v, J);
    invert<K>(J, Ji);
  }

  static void jr(const real* v, real* J) {
    real m[K];
    for (int i = 0; i < K; ++i) m[i] = -v[i];
    G::jl(m, J);
  }
  static void jr_inv(const real* v, real* J) {
    real m[K];
    for (int i = 0; i < K; ++i) m[i] = -v[i];
    G::jl_inv(m, J);
  }

  // ------------------------------------------------------------ backward formulas
  // exp: gv = jr(v)^T gamma, gamma_i = <G_i, X^T gX>   (d exp(v) = exp(v) hat(jr(v) dv))
  static void exp_backward(const real* v, const real* X, const real* gX, real* gv) {
    real M[NN], gam[K], J[K * K];
    matmul_tn<N, N, N>(X, gX, M);
    hat_transpose(M, gam);
    jr(v, J);
    matmul_tn<K, K, 1>(J, gam, gv);
  }

  // log: gX = X^-T vee_star(jr_inv(v)^T gv)   (d log = jr_inv(v) vee(X^-1 dX) along the group)
  static void log_backward(const real* X, const real* v, const real* gv, real* gX) {
    real Ji[K * K], w[K], W[NN], Y[NN];
    jr_inv(v, Ji);
    matmul_tn<K, K, 1>(Ji, gv, w);
    vee_star(w, W);
    G::inv(X, Y);
    matmul_tn<N, N, N>(Y, W, gX);
  }

  // inv: gX = -Y^T gY Y^T
  static void inv_backward(const real* Y, const real* gY, real* gX) {
    real t[NN];
    matmul_tn<N, N, N>(Y, gY, t);
    matmul_nt<N, N, N>(t, Y, gX);
    for (int e = 0; e < NN; ++e) gX[e] = -gX[e];
  }

  // d vee(X A X^-1) for fixed A, contracted with W = vee_star(g):
  //   gX += W Y^T A^T - M^T W Y^T,  M = X A Y
  static void conj_backward_accumulate(const real* X, const real* Y, const real* A, const real* W, real* gX) {
    real t1[NN], t2[NN], M[NN], WYt[NN];
    matmul<N, N, N>(X, A, t1);
    matmul<N, N, N>(t1, Y, M);
    matmul_nt<N, N, N>(W, Y, WYt);          // W Y^T
    matmul_nt<N, N, N>(WYt, A, t1);         // W Y^T A^T
    matmul_tn<N, N, N>(M, WYt, t2);         // M^T W Y^T
    for (int e = 0; e < NN; ++e) gX[e] += t1[e] - t2[e];
  }

  static void adjoint_backward(const real* X, const real* gA, real* gX) {
    real Y[NN], W[NN], col[K];
    G::inv(X, Y);
    for (int e = 0; e < NN; ++e) gX[e] = 0;
    for (int j = 0; j < K; ++j) {
      for (int i = 0; i < K; ++i) col[i] = gA[i * K + j];
      vee_star(col, W);
      conj_backward_accumulate(X, Y, G::gens[j], W, gX);
    }
  }

  static void adjoint_apply(const real* X, const real* a, real* out) {
    real A[K * K];
    G::adjoint(X, A);
    matmul<K, K, 1>(A, a, out);
  }
  static void adjoint_apply_backward(const real* X, const real* a, const real* g, real* gX, real* ga) {
    real Adj[K * K], Y[NN], W[NN], H[NN];
    G::adjoint(X, Adj);
    matmul_tn<K, K, 1>(Adj, g, ga);
    G::inv(X, Y);
    vee_star(g, W);
    hat(a, H);
    for (int e = 0; e < NN; ++e) gX[e] = 0;
    conj_backward_accumulate(X, Y, H, W, gX);
  }

  static void adjoint_transpose_apply(const real* X, const real* w, real* out) {
    real A[K * K];
    G::adjoint(X, A);
    matmul_tn<K, K, 1>(A, w, out);
  }
  static void adjoint_transpose_apply_backward(const real* X, const real* w, const real* h, real* gX, real* gw) {
    real Adj[K * K], Y[NN], W[NN], H[NN];
    G::adjoint(X, Adj);
    matmul<K, K, 1>(Adj, h, gw);
    G::inv(X, Y);
    vee_star(w, W);
    hat(h, H);
    for (int e = 0; e < NN; ++e) gX[e] = 0;
    conj_backward_accumulate(X, Y, H, W, gX);
  }

  // ------------------------------------------------------------ point action
  // pd = G::D (Euclidean) or G::N (homogeneous). q = X [p;1] or X p.
  static bool euclidean(int pd) { return pd == G::D && G::D < G::N; }

  static void lift(const real* p, int pd, real* ph) {
    for (int i = 0; i < pd; ++i) ph[i] = p[i];
    if (euclidean(pd)) ph[G::D] = 1;
  }

  static void act(const real* X, const real* p, int pd, real* out) {
    real ph[N] = {}, q[N];
    lift(p, pd, ph);
    matmul<N, N, 1>(X, ph, q);
    if (euclidean(pd)) {
      const real iw = 1 / q[G::D];
      for (int i = 0; i < G::D; ++i) out[i] = q[i] * iw;
    } else {
      for (int i = 0; i < N; ++i) out[i] = q[i];
    }
  }

  // from the gradient w.r.t. q = X ph to those w.r.t. X and p
  static void q_backward(const real* X, const real* ph, const real* gq, int pd, real* gX, real* gp) {
    for (int i = 0; i < N; ++i)
      for (int j = 0; j < N; ++j) gX[i * N + j] = gq[i] * ph[j];
    real t[N];
    matmul_tn<N, N, 1>(X, gq, t);
    for (int i = 0; i < pd; ++i) gp[i] = t[i];
  }

  static void act_backward(const real* X, const real* p, const real* g, int pd, real* gX, real* gp) {
    real ph[N] = {}, q[N], gq[N];
    lift(p, pd, ph);
    matmul<N, N, 1>(X, ph, q);
    if (euclidean(pd)) {
      const real iw = 1 / q[G::D];
      real s = 0;
      for (int i = 0; i < G::D; ++i) gq[i] = g[i] * iw, s += g[i] * q[i];
      gq[G::D] = -s * iw * iw;
    } else {
      for (int i = 0; i < N; ++i) gq[i] = g[i];
    }
    q_backward(X, ph, gq, pd, gX, gp);
  }

  // d act(exp(delta) X, p) / d delta at 0 (eq 35 composed with the dehomogenisation)
  static void act_jacobian(const real* X, const real* p, int pd, real* J) {
    real ph[N] = {}, q[N], r[K][N];
    lift(p, pd, ph);
    matmul<N, N, 1>(X, ph, q);
#pragma GCC unroll 16
    for (int k = 0; k < K; ++k) matmul<N, N, 1>(G::gens[k], q, r[k]);
    if (euclidean(pd)) {
      const real iw = 1 / q[G::D];
      for (int a = 0; a < G::D; ++a)
        for (int k = 0; k < K; ++k) J[a * K + k] = (r[k][a] - q[a] * iw * r[k][G::D]) * iw;
    } else {
      for (int a = 0; a < N; ++a)
        for (int k = 0; k < K; ++k) J[a * K + k] = r[k][a];
    }
  }

  static void act_jacobian_backward(const real* X, const real* p, const real* gJ, int pd, real* gX, real* gp) {
    real ph[N] = {}, q[N], r[K][N], gr[N], gq[N];
    lift(p, pd, ph);
    matmul<N, N, 1>(X, ph, q);
#pragma GCC unroll 16
    for (int k = 0; k < K; ++k) matmul<N, N, 1>(G::gens[k], q, r[k]);
    for (int i = 0; i < N; ++i) gq[i] = 0;
    if (euclidean(pd)) {
      constexpr int D = G::D;
      const real iw = 1 / q[D], iw2 = iw * iw;
      // J[a][k] = r_k[a]/w - q_a r_k[D]/w^2
      for (int k = 0; k < K; ++k) {
        real s = 0;
        for (int i = 0; i < N; ++i) gr[i] = 0;
        for (int a = 0; a < D; ++a) {
          const real G_ak = gJ[a * K + k];
          gr[a] = G_ak * iw;
          s += G_ak * q[a];
          gq[a] -= G_ak * r[k][D] * iw2;
          gq[D] += G_ak * (-r[k][a] * iw2 + 2 * q[a] * r[k][D] * iw2 * iw);
        }
        gr[D] = -s * iw2;
        real t[N];
        matmul_tn<N, N, 1>(G::gens[k], gr, t);
        for (int i = 0; i < N; ++i) gq[i] += t[i];
      }
    } else {
      for (int k = 0; k < K; ++k) {
        real col[N], t[N];
        for (int a = 0; a < N; ++a) col[a] = gJ[a * K + k];
        matmul_tn<N, N, 1>(G::gens[k], col, t);
        for (int i = 0; i < N; ++i) gq[i] += t[i];
      }
    }
    q_backward(X, ph, gq, pd, gX, gp);
  }

  // ------------------------------------------------------------ Jacobian-of-exp backward
  // kind: 0 jl, 1 jr, 2 jl_inv, 3 jr_inv. J = phi(s ad_v) (s = +1 for jl, -1 for jr), so
  // dL/dv_i = s <L_phi(s ad_v^T, Gamma'), ad_{e_i}> with the adjoint Frechet derivative of
  // phi taken from the top-right block of phi([[B, Gamma'],[0, B]]), B = s ad_v^T;
  // for the inverses Gamma' = -J^-T Gamma J^-T, with J^-1 = G::jl_inv (the group's closed form
  // where it has one: finite up to the poles of jl^-1 at rotation angles 2 pi k, where inverting
  // the computed jl would divide by an exactly zero determinant).
  static void jacobian_backward(const real* v, const real* gJ, int kind, real* gv) {
    constexpr int K2 = 2 * K;
    const real s = (kind == 1 || kind == 3) ? -1 : 1;
    real A[K * K], Gm[K * K];
    ad(v, A);
    for (int i = 0; i < K * K; ++i) Gm[i] = gJ[i];
    if (kind >= 2) {
      real sv[K], Ji[K * K], t[K * K];
      for (int i = 0; i < K; ++i) sv[i] = s * v[i];
      G::jl_inv(sv, Ji);
      matmul_tn<K, K, K>(Ji, gJ, t);     // J^-T Gamma
      matmul_nt<K, K, K>(t, Ji, Gm);     // J^-T Gamma J^-T
      for (int i = 0; i < K * K; ++i) Gm[i] = -Gm[i];
    }
    real Bk[K2 * K2], E[K2 * K2], P[K2 * K2];
    for (int i = 0; i < K2 * K2; ++i) Bk[i] = 0;
    for (int i = 0; i < K; ++i)
      for (int j = 0; j < K; ++j) {
        Bk[i * K2 + j] = s * A[j * K + i];
        Bk[(i + K) * K2 + (j + K)] = s * A[j * K + i];
        Bk[i * K2 + (j + K)] = Gm[i * K + j];
      }
    expm_phi<K2>(Bk, E, P);
    real gA[K * K];
    for (int i = 0; i < K; ++i)
      for (int j = 0; j < K; ++j) gA[i * K + j] = P[i * K2 + (j + K)];
    for (int i = 0; i < K; ++i) {
      real e[K], Ai[K * K];
      for (int j = 0; j < K; ++j) e[j] = (i == j) ? 1 : 0;
      ad(e, Ai);
      gv[i] = s * frob_inner<K * K>(gA, Ai);
    }
  }
};

}  // namespace torchlie
