// Sim(3), section 10 of the note: tangent (u, omega, lambda), elements [R t; 0 1/s],
// s = e^lambda, alg(u, w, lambda) = [w_x u; 0 -lambda] (eq 151).
#pragma once
#include "so3.h"

namespace torchlie {

struct Sim3 {
  static constexpr int K = 7, N = 4, D = 3;
  static constexpr const char* name = "Sim3";
  static constexpr real gens[K][N * N] = {
      {0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0},
      {0, 0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0},
      {0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 0},
      {0, 0, 0, 0, 0, 0, -1, 0, 0, 1, 0, 0, 0, 0, 0, 0},
      {0, 0, 1, 0, 0, 0, 0, 0, -1, 0, 0, 0, 0, 0, 0, 0},
      {0, -1, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0},
      {0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, -1}};

  // V = X I + Y w_x + Z w_x^2 (eq 146-150)
  static void v_matrix(const real* w, real lam, real* V) {
    const real t2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2], t = std::sqrt(t2);
    real W1, W2, W3;
    sim_coeffs(t2, t, lam, W1, W2, W3);
    poly_skew(expm1f_(lam), W2, W3, w, V);
  }

  static void exp(const real* v, real* X) {  // eq 136-151
    const real* u = v;
    const real* w = v + 3;
    const real lam = v[6];
    const real t2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2], t = std::sqrt(t2);
    real R[9], V[9];
    poly_skew(1, trig1(t2, t), trig2(t2, t), w, R);
    v_matrix(w, lam, V);
    for (int i = 0; i < 3; ++i) {
      X[i * 4 + 0] = R[i * 3 + 0], X[i * 4 + 1] = R[i * 3 + 1], X[i * 4 + 2] = R[i * 3 + 2];
      X[i * 4 + 3] = V[i * 3 + 0] * u[0] + V[i * 3 + 1] * u[1] + V[i * 3 + 2] * u[2];
    }
    X[12] = 0, X[13] = 0, X[14] = 0, X[15] = std::exp(-lam);
  }
  static void log(const real* X, real* v) {
    const real R[9] = {X[0], X[1], X[2], X[4], X[5], X[6], X[8], X[9], X[10]};
    SO3::log(R, v + 3);
    const real lam = -std::log(X[15]);
    v[6] = lam;
    real V[9], Vi[9];
    v_matrix(v + 3, lam, V);
    inv3(V, Vi);
    const real tr[3] = {X[3], X[7], X[11]};
    matmul<3, 3, 1>(Vi, tr, v);
  }
  static void inv(const real* X, real* Y) {  // eq 132: [R^T, -s R^T t; 0, s]
    const real s = 1 / X[15];
    for (int i = 0; i < 3; ++i) {
      for (int j = 0; j < 3; ++j) Y[i * 4 + j] = X[j * 4 + i];
      Y[i * 4 + 3] = -s * (X[0 * 4 + i] * X[3] + X[1 * 4 + i] * X[7] + X[2 * 4 + i] * X[11]);
    }
    Y[12] = 0, Y[13] = 0, Y[14] = 0, Y[15] = s;
  }
  static void adjoint(const real* X, real* A) {  // eq 153: [[sR, s t_x R, -s t], [0, R, 0], [0, 0, 1]]
    const real s = 1 / X[15];
    const real R[9] = {X[0], X[1], X[2], X[4], X[5], X[6], X[8], X[9], X[10]};
    const real tv[3] = {X[3], X[7], X[11]};
    real T[9], TR[9];
    skew(tv, T);
    matmul<3, 3, 3>(T, R, TR);
    for (int i = 0; i < 49; ++i) A[i] = 0;
    for (int i = 0; i < 3; ++i) {
      for (int j = 0; j < 3; ++j) {
        A[i * 7 + j] = s * R[i * 3 + j];
        A[i * 7 + j + 3] = s * TR[i * 3 + j];
        A[(i + 3) * 7 + j + 3] = R[i * 3 + j];
      }
      A[i * 7 + 6] = -s * tv[i];
    }
    A[48] = 1;
  }
  static void jl(const real* v, real* J) { jl_closed(v, J); }

  // ---- jl(v) = phi(ad_v) specialised to the block structure (not yet wired into jl).
  // ad_v = [[W + lam I, U, -u], [0, W, 0], [0, 0, 0]] (W = w_x, U = u_x), block upper
  // triangular, so phi(ad_v) = [[A, B, c], [0, J_so3(w), 0], [0, 0, 1]] with
  //   A = phi(W + lam I) = int_0^1 e^{s lam} exp(sW) ds = a0 I + a1 W + a2 W^2,
  //   [B c] = int int_{s+r<=1} e^{s lam} exp(sW) [U, -u] diag(exp(rW), 1) ds dr.
  // With exp(sW) = sum_p g_p(s) W^p (g_0 = 1, g_1 = s trig1(s^2 t^2), g_2 = s^2 trig2) and
  // G_q(x) = int_0^x g_q (G_0 = x, G_1 = g_2, G_2 = x^3 trig3(x^2 t^2)):
  //   B = sum_{p,q<=2} c_pq W^p U W^q,  c = -(c00 u + c10 W u + c20 W^2 u),
  //   c_pq = int_0^1 e^{s lam} g_p(s) G_q(1-s) ds,  a_p = int_0^1 e^{s lam} g_p(s) ds.
  // The one-dimensional integrals are evaluated by 16-point Gauss-Legendre quadrature; the
  // integrands are entire with bandwidth |lam| + 2 theta, so for |lam| + 2 theta <= kQuadBand
  // the quadrature error is far below rounding, and for theta <= pi the integrands are
  // nonnegative (no cancellation in the sums). Outside that band: the generic series.
  static constexpr real kQuadBand = 11.0;
  static constexpr int kGL = 16;
  static constexpr real kGLNode[kGL][2] = {  // (node on [0,1], weight), symmetric: s_i + s_{15-i} = 1
      {5.29953250417503369933e-03, 1.35762297058770474037e-02},
      {2.77124884633837119548e-02, 3.11267619693239464178e-02},
      {6.71843988060841280669e-02, 4.75792558412463924104e-02},
      {1.22297795822498483055e-01, 6.23144856277669360245e-02},
      {1.91061877798678125774e-01, 7.47979944082883660465e-02},
      {2.70991611171386306812e-01, 8.45782596975012691256e-02},
      {3.59198224610370543371e-01, 9.13017075224617944361e-02},
      {4.52493745081181279906e-01, 9.47253052275342481302e-02},
      {5.47506254918818720094e-01, 9.47253052275342481302e-02},
      {6.40801775389629456629e-01, 9.13017075224617944361e-02},
      {7.29008388828613693188e-01, 8.45782596975012691256e-02},
      {8.08938122201321874226e-01, 7.47979944082883660465e-02},
      {8.77702204177501516945e-01, 6.23144856277669360245e-02},
      {9.32815601193915871960e-01, 4.75792558412463924104e-02},
      {9.72287511536616288045e-01, 3.11267619693239464178e-02},
      {9.94700467495824966328e-01, 1.35762297058770474037e-02}};

  // blocks of jl: A (3x3), B (3x3), c (3), Jr = J_so3(w) (3x3); false if outside the band
  static bool jl_blocks(const real* v, real* A, real* B, real* c, real* Jr) {
    const real* u = v;
    const real* w = v + 3;
    const real lam = v[6];
    const real t2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2], t = std::sqrt(t2);
    if (!(std::abs(lam) + 2 * t <= kQuadBand)) return false;
    real h1[kGL], h2[kGL], h3[kGL], e[kGL];
    for (int i = 0; i < kGL; ++i) {
      const real s = kGLNode[i][0];
      const RotCoeffs k = rot_coeffs(s * s * t2);
      h1[i] = s * k.A, h2[i] = s * s * k.B, h3[i] = s * s * s * k.C;
      e[i] = std::exp(s * lam) * kGLNode[i][1];
    }
    real a[3] = {0, 0, 0}, cq[3][3] = {};
    for (int i = 0; i < kGL; ++i) {
      const int j = kGL - 1 - i;  // s_j = 1 - s_i
      const real g[3] = {e[i], e[i] * h1[i], e[i] * h2[i]};
      const real G[3] = {kGLNode[j][0], h2[j], h3[j]};
      for (int p = 0; p < 3; ++p) {
        a[p] += g[p];
        for (int q = 0; q < 3; ++q) cq[p][q] += g[p] * G[q];
      }
    }
    poly_skew(a[0], a[1], a[2], w, A);
    const RotCoeffs k = rot_coeffs(t2);
    poly_skew(1, k.B, k.C, w, Jr);
    // c = -(c00 u + c10 w x u + c20 w x (w x u))
    real wu[3], wwu[3];
    cross(w, u, wu);
    cross(w, wu, wwu);
    for (int i = 0; i < 3; ++i) c[i] = -(cq[0][0] * u[i] + cq[1][0] * wu[i] + cq[2][0] * wwu[i]);
    // B = U M0 + W (U M1) + W^2 (U M2), M_p = sum_q c_pq W^q
    real U[9], W[9], M[9], T0[9], T1[9], T2[9], X[9];
    skew(u, U);
    skew(w, W);
    poly_skew(cq[0][0], cq[0][1], cq[0][2], w, M);
    matmul<3, 3, 3>(U, M, T0);
    poly_skew(cq[1][0], cq[1][1], cq[1][2], w, M);
    matmul<3, 3, 3>(U, M, T1);
    poly_skew(cq[2][0], cq[2][1], cq[2][2], w, M);
    matmul<3, 3, 3>(U, M, T2);
    // W (T1 + W T2)
    matmul<3, 3, 3>(W, T2, X);
    for (int i = 0; i < 9; ++i) X[i] += T1[i];
    matmul<3, 3, 3>(W, X, T1);
    for (int i = 0; i < 9; ++i) B[i] = T0[i] + T1[i];
    return true;
  }

  static void jl_closed(const real* v, real* J) {
    real A[9], B[9], c[3], Jr[9];
    if (!jl_blocks(v, A, B, c, Jr)) return Generic<Sim3>::jl_series(v, J);
    for (int i = 0; i < 49; ++i) J[i] = 0;
    for (int i = 0; i < 3; ++i) {
      for (int j = 0; j < 3; ++j) {
        J[i * 7 + j] = A[i * 3 + j];
        J[i * 7 + j + 3] = B[i * 3 + j];
        J[(i + 3) * 7 + j + 3] = Jr[i * 3 + j];
      }
      J[i * 7 + 6] = c[i];
    }
    J[48] = 1;
  }

  // jl^-1 = [[A^-1, -A^-1 B Jr^-1, -A^-1 c], [0, Jr^-1, 0], [0, 0, 1]]
  static void jl_inv_closed(const real* v, real* J) {
    real A[9], B[9], c[3], Jr[9];
    if (!jl_blocks(v, A, B, c, Jr)) return Generic<Sim3>::jl_inv_by_inversion(v, J);
    real Ai[9], Ji[9], T[9], X[9], y[3];
    inv3(A, Ai);
    SO3::jl_inv(v + 3, Ji);
    matmul<3, 3, 3>(Ai, B, T);
    matmul<3, 3, 3>(T, Ji, X);
    matmul<3, 3, 1>(Ai, c, y);
    for (int i = 0; i < 49; ++i) J[i] = 0;
    for (int i = 0; i < 3; ++i) {
      for (int j = 0; j < 3; ++j) {
        J[i * 7 + j] = Ai[i * 3 + j];
        J[i * 7 + j + 3] = -X[i * 3 + j];
        J[(i + 3) * 7 + j + 3] = Ji[i * 3 + j];
      }
      J[i * 7 + 6] = -y[i];
    }
    J[48] = 1;
  }
  static void jl_inv(const real* v, real* J) { jl_inv_closed(v, J); }
};

}  // namespace torchlie
