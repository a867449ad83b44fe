// SE(3), section 9 of the note: tangent (u, omega) (translation first, eq 117-118),
// elements [R t; 0 1].
#pragma once
#include "groups/so3/so3.h"

namespace torchlie {

// Block functions (groups/se3/se3_blocks.cpp): n <= kCoeffBlock contiguous elements, in double,
// rounded once on the store; an element with a non-finite entry in any input is all-NaN.
// exp: n x 6 tangents -> n x 4 x 4; log: matrices -> tangents;
// backward: gv = dL/dv from v, X = exp(v), g = dL/dX; gX = dL/dX from X, v = log(X), gv = dL/dv.
void se3_exp_block(const double* v, double* X, int n);
void se3_exp_block(const float* v, float* X, int n);
void se3_log_block(const double* X, double* v, int n);
void se3_log_block(const float* X, float* v, int n);
void se3_exp_backward_block(const double* v, const double* X, const double* g, double* gv, int n);
void se3_exp_backward_block(const float* v, const float* X, const float* g, float* gv, int n);
void se3_log_backward_block(const double* X, const double* v, const double* gv, double* gX, int n);
void se3_log_backward_block(const float* X, const float* v, const float* gv, float* gX, int n);
// the point action and its backward on Euclidean points (n, 3) (core/action_lanes.h)
void se3_act_block(const double* X, const double* p, double* out, int n);
void se3_act_block(const float* X, const float* p, float* out, int n);
void se3_act_backward_block(const double* X, const double* p, const double* g, double* gX, double* gp, int n);
void se3_act_backward_block(const float* X, const float* p, const float* g, float* gX, float* gp, int n);
void se3_act_jacobian_block(const double* X, const double* p, double* J, int n);
void se3_act_jacobian_block(const float* X, const float* p, float* J, int n);
void se3_act_jacobian_backward_block(const double* X, const double* p, const double* gJ, double* gX, double* gp,
                                     int n);
void se3_act_jacobian_backward_block(const float* X, const float* p, const float* gJ, float* gX, float* gp, int n);

struct SE3 {
  static constexpr int K = 6, N = 4, D = 3;
  static constexpr const char* name = "SE3";
  // eq 118: alg(u, w) = [w_x u; 0 0]. The OCR'd eq 116 prints G4..G6 with the opposite
  // sign; eq 118 is the definition and is used here (docs/conventions.md).
  static constexpr real gens[K][N * N] = {
      {0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0},
      {0, 0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0},
      {0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 0},
      {0, 0, 0, 0, 0, 0, -1, 0, 0, 1, 0, 0, 0, 0, 0, 0},
      {0, 0, 1, 0, 0, 0, 0, 0, -1, 0, 0, 0, 0, 0, 0, 0},
      {0, -1, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0}};

  template <class T>  // float / double: n <= kCoeffBlock elements at once (declared above)
  static void exp_block(const T* v, T* X, int n) { se3_exp_block(v, X, n); }
  template <class T>
  static void log_block(const T* X, T* v, int n) { se3_log_block(X, v, n); }
  template <class T>
  static void exp_backward_block(const T* v, const T* X, const T* g, T* gv, int n) {
    se3_exp_backward_block(v, X, g, gv, n);
  }
  template <class T>
  static void log_backward_block(const T* X, const T* v, const T* gv, T* gX, int n) {
    se3_log_backward_block(X, v, gv, gX, n);
  }
  template <class T>  // Euclidean points (n, 3)
  static void act_block(const T* X, const T* p, T* out, int n) { se3_act_block(X, p, out, n); }
  template <class T>
  static void act_backward_block(const T* X, const T* p, const T* g, T* gX, T* gp, int n) {
    se3_act_backward_block(X, p, g, gX, gp, n);
  }
  template <class T>
  static void act_jacobian_block(const T* X, const T* p, T* J, int n) { se3_act_jacobian_block(X, p, J, n); }
  template <class T>
  static void act_jacobian_backward_block(const T* X, const T* p, const T* gJ, T* gX, T* gp, int n) {
    se3_act_jacobian_backward_block(X, p, gJ, gX, gp, n);
  }
  static void inv(const real* X, real* Y) {  // eq 114
    for (int i = 0; i < 3; ++i) {
      for (int j = 0; j < 3; ++j) Y[i * 4 + j] = X[j * 4 + i];
      Y[i * 4 + 3] = -(X[0 * 4 + i] * X[3] + X[1 * 4 + i] * X[7] + X[2 * 4 + i] * X[11]);
    }
    Y[12] = 0, Y[13] = 0, Y[14] = 0, Y[15] = 1;  // the exact structural row (as the reference writes it)
  }
  static void adjoint(const real* X, real* A) {  // eq 127: [[R, t_x R], [0, R]]
    const real R[9] = {X[0], X[1], X[2], X[4], X[5], X[6], X[8], X[9], X[10]};
    const real tv[3] = {X[3], X[7], X[11]};
    real T[9], TR[9];
    skew(tv, T);
    matmul<3, 3, 3>(T, R, TR);
    for (int i = 0; i < 36; ++i) A[i] = 0;
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) {
        A[i * 6 + j] = R[i * 3 + j];
        A[i * 6 + j + 3] = TR[i * 3 + j];
        A[(i + 3) * 6 + j + 3] = R[i * 3 + j];
      }
  }
  // Barfoot's Q(u, w), the top-right block of the left Jacobian [[J, Q], [0, J]]:
  // Q = u_x/2 + C1 (w_x u_x + u_x w_x + w_x u_x w_x)
  //           + C2 (w_x^2 u_x + u_x w_x^2 - 3 w_x u_x w_x)
  //           + C3 (w_x u_x w_x^2 + w_x^2 u_x w_x)
  // C1 = (t - sin t)/t^3, C2 = (t^2 + 2 cos t - 2)/(2 t^4), C3 = (2t - 3 sin t + t cos t)/(2 t^5)
  // written through the remainder functions as C1 = trig3, C2 = trig4,
  // C3 = (trig4 - 3 trig5)/2 so that none of them cancels near 0.
  static void q_block(const real* u, const real* w, real* Q) {
    const real t2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2], t = std::sqrt(t2);
    const real C1 = trig3(t2, t), C2 = trig4(t2, t), C3 = 0.5 * (trig4(t2, t) - 3 * trig5(t2, t));
    real W[9], U[9], WU[9], UW[9], WUW[9], WW[9], WWU[9], UWW[9], WUWW[9], WWUW[9];
    skew(w, W);
    skew(u, U);
    matmul<3, 3, 3>(W, U, WU);
    matmul<3, 3, 3>(U, W, UW);
    matmul<3, 3, 3>(WU, W, WUW);
    matmul<3, 3, 3>(W, W, WW);
    matmul<3, 3, 3>(WW, U, WWU);
    matmul<3, 3, 3>(UW, W, UWW);
    matmul<3, 3, 3>(WUW, W, WUWW);
    matmul<3, 3, 3>(W, WUW, WWUW);
    for (int i = 0; i < 9; ++i)
      Q[i] = 0.5 * U[i] + C1 * (WU[i] + UW[i] + WUW[i]) + C2 * (WWU[i] + UWW[i] - 3 * WUW[i]) +
             C3 * (WUWW[i] + WWUW[i]);
  }
  static void jl(const real* v, real* J) {
    real Jr[9], Q[9];
    SO3::jl(v + 3, Jr);
    q_block(v, v + 3, Q);
    for (int i = 0; i < 36; ++i) J[i] = 0;
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) {
        J[i * 6 + j] = Jr[i * 3 + j];
        J[i * 6 + j + 3] = Q[i * 3 + j];
        J[(i + 3) * 6 + j + 3] = Jr[i * 3 + j];
      }
  }
  static void jl_inv(const real* v, real* J) {  // [[J^-1, -J^-1 Q J^-1], [0, J^-1]]
    real Ji[9], Q[9], t[9], B[9];
    SO3::jl_inv(v + 3, Ji);
    q_block(v, v + 3, Q);
    matmul<3, 3, 3>(Ji, Q, t);
    matmul<3, 3, 3>(t, Ji, B);
    for (int i = 0; i < 36; ++i) J[i] = 0;
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) {
        J[i * 6 + j] = Ji[i * 3 + j];
        J[i * 6 + j + 3] = -B[i * 3 + j];
        J[(i + 3) * 6 + j + 3] = Ji[i * 3 + j];
      }
  }
};

}  // namespace torchlie
