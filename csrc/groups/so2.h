// SO(2), section 3 of the note: rotations of the plane, tangent theta.
#pragma once
#include "../group_generic.h"
#include "../vec_math.h"

namespace torchlie {

struct SO2 {
  static constexpr int K = 1, N = 2, D = 2;
  static constexpr const char* name = "SO2";
  static constexpr real gens[K][N * N] = {{0, -1, 1, 0}};  // eq 38

  // float / double batches: the vectorised block (vec_math.cpp; same formulas lane-wise)
  template <class T>
  static void exp_block(const T* v, T* X, int n) { so2_exp_block(v, X, n); }
  static void exp(const real* v, real* X) {  // eq 39
    const real c = std::cos(v[0]), s = std::sin(v[0]);
    X[0] = c, X[1] = -s, X[2] = s, X[3] = c;
  }
  template <class T>
  static void log_block(const T* X, T* v, int n) { so2_log_block(X, v, n); }
  static void log(const real* X, real* v) {  // in (-pi, pi]; atan2 would map an Inf entry to a finite angle
    const real t = std::atan2(X[2] - X[1], X[0] + X[3]);
    // atan2(-0.0, x < 0) = -pi: map it to +pi, the principal range is (-pi, pi]
    v[0] = std::isfinite(X[0] + X[1] + X[2] + X[3]) ? (t == -M_PI ? M_PI : t) : std::numeric_limits<real>::quiet_NaN();
  }
  static void inv(const real* X, real* Y) { transpose<2, 2>(X, Y); }  // eq 37
  static void adjoint(const real*, real* A) { A[0] = 1; }            // eq 44
  static void jl(const real*, real* J) { J[0] = 1; }
  static void jl_inv(const real*, real* J) { J[0] = 1; }
};

}  // namespace torchlie
