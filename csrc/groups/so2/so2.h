// SO(2), section 3 of the note: rotations of the plane, tangent theta.
#pragma once
#include "core/generic.h"
#include "simd/dispatch.h"

namespace torchlie {

// Block functions (groups/so2/so2_blocks.cpp): n <= kCoeffBlock contiguous elements, lane-wise
// sin / cos (exp) and atan2 (log), and their backward (gv = dL/dv from v, X = exp(v), g = dL/dX;
// gX = dL/dX from X, v = log(X), gv = dL/dv), in double, rounded once on the store; a non-finite
// entry gives an all-NaN element.
void so2_exp_block(const double* v, double* X, int n);
void so2_exp_block(const float* v, float* X, int n);
void so2_exp_backward_block(const double* v, const double* X, const double* g, double* gv, int n);
void so2_exp_backward_block(const float* v, const float* X, const float* g, float* gv, int n);
void so2_log_backward_block(const double* X, const double* v, const double* gv, double* gX, int n);
void so2_log_backward_block(const float* X, const float* v, const float* gv, float* gX, int n);
void so2_log_block(const double* X, double* v, int n);
void so2_log_block(const float* X, float* v, int n);

struct SO2 {
  static constexpr int K = 1, N = 2, D = 2;
  static constexpr const char* name = "SO2";
  static constexpr real gens[K][N * N] = {{0, -1, 1, 0}};  // eq 38

  // float / double batches: the vectorised block (declared above; same formulas lane-wise)
  template <class T>
  static void exp_block(const T* v, T* X, int n) { so2_exp_block(v, X, n); }
  static void exp(const real* v, real* X) {  // eq 39
    const real c = std::cos(v[0]), s = std::sin(v[0]);
    X[0] = c, X[1] = -s, X[2] = s, X[3] = c;
  }
  template <class T>
  static void exp_backward_block(const T* v, const T* X, const T* g, T* gv, int n) {
    so2_exp_backward_block(v, X, g, gv, n);
  }
  template <class T>
  static void log_block(const T* X, T* v, int n) { so2_log_block(X, v, n); }
  template <class T>
  static void log_backward_block(const T* X, const T* v, const T* gv, T* gX, int n) {
    so2_log_backward_block(X, v, gv, gX, n);
  }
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
