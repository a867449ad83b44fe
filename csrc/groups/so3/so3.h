// SO(3), section 8 of the note: tangent omega (axis-angle), elements R.
#pragma once
#include "core/generic.h"
#include "simd/dispatch.h"

namespace torchlie {

// Block functions (groups/so3/so3_blocks.cpp): n <= kCoeffBlock contiguous elements at once, in
// double, rounded once on the store; an element with a non-finite entry in any input is all-NaN.
// exp (n x 3 tangents -> n x 3 x 3) and log (matrices -> tangents)
void so3_exp_block(const double* w, double* R, int n);
void so3_exp_block(const float* w, float* R, int n);
void so3_log_matrices_block(const double* R, double* w, int n);
void so3_log_matrices_block(const float* R, float* w, int n);
// backward: gw from w, R = exp(w), g = dL/dR; gR from R, w = log(R), gv = dL/dw
void so3_exp_backward_block(const double* w, const double* R, const double* g, double* gw, int n);
void so3_exp_backward_block(const float* w, const float* R, const float* g, float* gw, int n);
void so3_log_backward_block(const double* R, const double* w, const double* gv, double* gR, int n);
void so3_log_backward_block(const float* R, const float* w, const float* gv, float* gR, int n);

struct SO3 {
  static constexpr int K = 3, N = 3, D = 3;
  static constexpr const char* name = "SO3";
  static constexpr real gens[K][N * N] = {  // eq 95
      {0, 0, 0, 0, 0, -1, 0, 1, 0},
      {0, 0, 1, 0, 0, 0, -1, 0, 0},
      {0, -1, 0, 1, 0, 0, 0, 0, 0}};

  template <class T>  // float / double: n <= kCoeffBlock elements at once (declared above)
  static void exp_block(const T* w, T* R, int n) { so3_exp_block(w, R, n); }
  template <class T>
  static void exp_backward_block(const T* w, const T* R, const T* g, T* gw, int n) {
    so3_exp_backward_block(w, R, g, gw, n);
  }
  template <class T>
  static void log_backward_block(const T* R, const T* w, const T* gv, T* gR, int n) {
    so3_log_backward_block(R, w, gv, gR, n);
  }

  // Unit quaternion (w >= 0) of a rotation by Shepperd's method: the largest of
  // (trace, R00, R11, R22) picks the stable branch, so it is accurate up to and including
  // theta = pi (no division by sin theta anywhere).
  static void quaternion(const real* R, real* q /* w, x, y, z */) {
    const real tr = R[0] + R[4] + R[8];
    if (tr >= R[0] && tr >= R[4] && tr >= R[8]) {
      const real s = 2 * std::sqrt(1 + tr);
      q[0] = 0.25 * s, q[1] = (R[7] - R[5]) / s, q[2] = (R[2] - R[6]) / s, q[3] = (R[3] - R[1]) / s;
    } else if (R[0] >= R[4] && R[0] >= R[8]) {
      const real s = 2 * std::sqrt(1 + R[0] - R[4] - R[8]);
      q[0] = (R[7] - R[5]) / s, q[1] = 0.25 * s, q[2] = (R[1] + R[3]) / s, q[3] = (R[2] + R[6]) / s;
    } else if (R[4] >= R[8]) {
      const real s = 2 * std::sqrt(1 + R[4] - R[0] - R[8]);
      q[0] = (R[2] - R[6]) / s, q[1] = (R[1] + R[3]) / s, q[2] = 0.25 * s, q[3] = (R[5] + R[7]) / s;
    } else {
      const real s = 2 * std::sqrt(1 + R[8] - R[0] - R[4]);
      q[0] = (R[3] - R[1]) / s, q[1] = (R[2] + R[6]) / s, q[2] = (R[5] + R[7]) / s, q[3] = 0.25 * s;
    }
    if (q[0] < 0) for (int i = 0; i < 4; ++i) q[i] = -q[i];
  }

  // omega = theta * axis with theta = 2 atan2(|q_v|, q_w) in [0, pi]. Also returns the
  // half-angle cosine/sine ratio needed by V^-1 (eq 125) so callers need no trig.
  static void log_with_half_angle(const real* R, real* w, real& theta, real& half_cot) {
    real q[4];
    quaternion(R, q);
    const real n = std::sqrt(q[1] * q[1] + q[2] * q[2] + q[3] * q[3]);
    theta = 2 * std::atan2(n, q[0]);
    real f;
    const real x = n / q[0];
    if (q[0] > 0 && x < 1e-4) {
      f = (2 / q[0]) * (1 - x * x * (1.0 / 3 - x * x / 5));  // 2 atan(x)/n, relative error < x^6/7
    } else {
      f = theta / n;
    }
    w[0] = f * q[1], w[1] = f * q[2], w[2] = f * q[3];
    half_cot = n > 0 ? (0.5 * theta) * q[0] / n : 1;  // (theta/2) cot(theta/2)
  }
  static void log(const real* R, real* w) {
    real t, hc;
    log_with_half_angle(R, w, t, hc);
  }
  template <class T>  // float / double: n <= kCoeffBlock whole elements at once (declared above)
  static void log_block(const T* R, T* w, int n) { so3_log_matrices_block(R, w, n); }
  static void inv(const real* X, real* Y) { transpose<3, 3>(X, Y); }  // eq 93
  static void adjoint(const real* X, real* A) {                      // eq 110
    for (int i = 0; i < 9; ++i) A[i] = X[i];
  }
  // jl = I + B w_x + C w_x^2 (= V of eq 124); jl^-1 = I - w_x/2 + c w_x^2 (eq 125)
  static void jl(const real* w, real* J) {
    const RotCoeffs k = rot_coeffs(w[0] * w[0] + w[1] * w[1] + w[2] * w[2]);
    poly_skew(1, k.B, k.C, w, J);
  }
  static void jl_inv(const real* w, real* J) {
    const real t2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2], t = std::sqrt(t2);
    poly_skew(1, -0.5, vinv_coeff(t2, t), w, J);
  }
};

}  // namespace torchlie
