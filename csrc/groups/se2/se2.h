// SE(2), section 4 of the note: tangent (x, y, theta), elements [R t; 0 1].
#pragma once
#include "groups/so2/so2.h"

namespace torchlie {

// Block functions (groups/se2/se2_blocks.cpp): the exp of n <= kCoeffBlock contiguous tangents
// (n x 3 -> n x 3 x 3) and the log of n elements (n x 3 x 3 -> n x 3), lane-wise like SO2's; the
// exp backward gv = dL/dv from v, X = exp(v), g = dL/dX and the log backward gX = dL/dX from X,
// v = log(X), gv = dL/dv (Generic<SE2>'s formulas lane-wise)
void se2_exp_block(const double* v, double* X, int n);
void se2_exp_block(const float* v, float* X, int n);
void se2_exp_backward_block(const double* v, const double* X, const double* g, double* gv, int n);
void se2_exp_backward_block(const float* v, const float* X, const float* g, float* gv, int n);
void se2_log_block(const double* X, double* v, int n);
void se2_log_block(const float* X, float* v, int n);
void se2_log_backward_block(const double* X, const double* v, const double* gv, double* gX, int n);
void se2_log_backward_block(const float* X, const float* v, const float* gv, float* gX, int n);

struct SE2 {
  static constexpr int K = 3, N = 3, D = 2;
  static constexpr const char* name = "SE2";
  static constexpr real gens[K][N * N] = {  // eq 49
      {0, 0, 1, 0, 0, 0, 0, 0, 0},
      {0, 0, 0, 0, 0, 1, 0, 0, 0},
      {0, -1, 0, 1, 0, 0, 0, 0, 0}};

  // V of eq 52 is [[a, -b], [b, a]] with a = sin t / t, b = (1 - cos t)/t
  static void v_coeffs(real t, real& a, real& b) {
    const real t2 = t * t;
    a = trig1(t2, t);
    b = t * trig2(t2, t);
  }

  // float / double batches: the vectorised block (declared above; same formulas lane-wise)
  template <class T>
  static void exp_block(const T* v, T* X, int n) { se2_exp_block(v, X, n); }
  static void exp(const real* v, real* X) {  // eq 50-53
    const real t = v[2], c = std::cos(t), s = std::sin(t);
    real a, b;
    v_coeffs(t, a, b);
    X[0] = c, X[1] = -s, X[2] = a * v[0] - b * v[1];
    X[3] = s, X[4] = c, X[5] = b * v[0] + a * v[1];
    X[6] = 0, X[7] = 0, X[8] = 1;
  }
  template <class T>
  static void exp_backward_block(const T* v, const T* X, const T* g, T* gv, int n) {
    se2_exp_backward_block(v, X, g, gv, n);
  }
  template <class T>
  static void log_block(const T* X, T* v, int n) { se2_log_block(X, v, n); }
  template <class T>
  static void log_backward_block(const T* X, const T* v, const T* gv, T* gX, int n) {
    se2_log_backward_block(X, v, gv, gX, n);
  }
  static void inv(const real* X, real* Y) {  // eq 48
    Y[0] = X[0], Y[1] = X[3], Y[3] = X[1], Y[4] = X[4];
    Y[2] = -(X[0] * X[2] + X[3] * X[5]);
    Y[5] = -(X[1] * X[2] + X[4] * X[5]);
    Y[6] = 0, Y[7] = 0, Y[8] = 1;  // the exact structural row (as the reference writes it)
  }
  static void adjoint(const real* X, real* A) {  // eq 55
    A[0] = X[0], A[1] = X[1], A[2] = X[5];
    A[3] = X[3], A[4] = X[4], A[5] = -X[2];
    A[6] = 0, A[7] = 0, A[8] = 1;
  }
  // Left Jacobian [[A, -tB, t C x + B y], [tB, A, -B x + t C y], [0, 0, 1]] with A, B, C the
  // coefficients of eq 154-159.
  static void jl(const real* v, real* J) {
    const real t = v[2], t2 = t * t;
    const real A = trig1(t2, t), B = trig2(t2, t), C = trig3(t2, t);
    J[0] = A, J[1] = -t * B, J[2] = t * C * v[0] + B * v[1];
    J[3] = t * B, J[4] = A, J[5] = -B * v[0] + t * C * v[1];
    J[6] = 0, J[7] = 0, J[8] = 1;
  }
  static void jl_inv(const real* v, real* J) { Generic<SE2>::jl_inv_by_inversion(v, J); }
};

}  // namespace torchlie
