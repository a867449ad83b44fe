// Sim(2), section 5 of the note: tangent (x, y, theta, lambda), elements [R t; 0 1/s],
// s = e^lambda.
#pragma once
#include "so2.h"

namespace torchlie {

struct Sim2 {
  static constexpr int K = 4, N = 3, D = 2;
  static constexpr const char* name = "Sim2";
  static constexpr real gens[K][N * N] = {  // eq 58
      {0, 0, 1, 0, 0, 0, 0, 0, 0},
      {0, 0, 0, 0, 0, 1, 0, 0, 0},
      {0, -1, 0, 1, 0, 0, 0, 0, 0},
      {0, 0, 0, 0, 0, 0, 0, 0, -1}};

  // V = [[a, -b], [b, a]] (eq 67 with a = X, b = theta Y)
  static void v_coeffs(real t, real lam, real& a, real& b) {
    real W1, W2, W3;
    sim_coeffs(t * t, std::abs(t), lam, W1, W2, W3);
    a = W1, b = t * W2;
  }

  static void exp(const real* v, real* X) {  // eq 59-68
    const real t = v[2], lam = v[3], c = std::cos(t), s = std::sin(t);
    real a, b;
    v_coeffs(t, lam, a, b);
    X[0] = c, X[1] = -s, X[2] = a * v[0] - b * v[1];
    X[3] = s, X[4] = c, X[5] = b * v[0] + a * v[1];
    X[6] = 0, X[7] = 0, X[8] = std::exp(-lam);
  }
  static void log(const real* X, real* v) {
    const real R[4] = {X[0], X[1], X[3], X[4]};
    real t;
    SO2::log(R, &t);
    const real lam = -std::log(X[8]);
    real a, b;
    v_coeffs(t, lam, a, b);
    const real f = 1 / (a * a + b * b);
    v[0] = f * (a * X[2] + b * X[5]);
    v[1] = f * (-b * X[2] + a * X[5]);
    v[2] = t, v[3] = lam;
  }
  static void inv(const real* X, real* Y) {  // eq 57: [R^T, -s R^T t; 0, s]
    const real s = 1 / X[8];
    Y[0] = X[0], Y[1] = X[3], Y[3] = X[1], Y[4] = X[4];
    Y[2] = -s * (X[0] * X[2] + X[3] * X[5]);
    Y[5] = -s * (X[1] * X[2] + X[4] * X[5]);
    Y[6] = 0, Y[7] = 0, Y[8] = s;
  }
  static void adjoint(const real* X, real* A) {  // eq 70
    const real s = 1 / X[8], t0 = X[2], t1 = X[5];
    A[0] = s * X[0], A[1] = s * X[1], A[2] = s * t1, A[3] = -s * t0;
    A[4] = s * X[3], A[5] = s * X[4], A[6] = -s * t0, A[7] = -s * t1;
    A[8] = 0, A[9] = 0, A[10] = 1, A[11] = 0;
    A[12] = 0, A[13] = 0, A[14] = 0, A[15] = 1;
  }
  static void jl(const real* v, real* J) { Generic<Sim2>::jl_series(v, J); }
  static void jl_inv(const real* v, real* J) { Generic<Sim2>::jl_inv_by_inversion(v, J); }
};

}  // namespace torchlie
