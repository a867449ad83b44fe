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
  static void jl(const real* v, real* J) { Generic<Sim3>::jl_series(v, J); }
  static void jl_inv(const real* v, real* J) { Generic<Sim3>::jl_inv_by_inversion(v, J); }
};

}  // namespace torchlie
