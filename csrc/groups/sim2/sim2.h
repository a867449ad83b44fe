// Sim(2), section 5 of the note: tangent (x, y, theta, lambda), elements [R t; 0 1/s],
// s = e^lambda.
#pragma once
#include "groups/so2/so2.h"

namespace torchlie {

// Block functions (groups/sim2/sim2_blocks.cpp): the exp of n <= kCoeffBlock contiguous tangents
// (n x 4 -> n x 3 x 3) and the log of n elements (n x 3 x 3 -> n x 4), lane-wise (SO2's sin / cos
// and atan2, e^-lambda and log by exp_lane / log_lane, V in the complex form of sim_coeffs)
void sim2_exp_block(const double* v, double* X, int n);
void sim2_exp_block(const float* v, float* X, int n);
void sim2_log_block(const double* X, double* v, int n);
void sim2_log_block(const float* X, float* v, int n);
// ... and their backward (Generic<Sim2>'s formulas with jr / jr_inv in closed form, lane-wise)
void sim2_exp_backward_block(const double* v, const double* X, const double* g, double* gv, int n);
void sim2_exp_backward_block(const float* v, const float* X, const float* g, float* gv, int n);
void sim2_log_backward_block(const double* X, const double* v, const double* gv, double* gX, int n);
void sim2_log_backward_block(const float* X, const float* v, const float* gv, float* gX, int n);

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

  // float / double batches: the vectorised blocks (declared above)
  template <class T>
  static void exp_block(const T* v, T* X, int n) { sim2_exp_block(v, X, n); }
  template <class T>
  static void log_block(const T* X, T* v, int n) { sim2_log_block(X, v, n); }
  template <class T>
  static void exp_backward_block(const T* v, const T* X, const T* g, T* gv, int n) {
    sim2_exp_backward_block(v, X, g, gv, n);
  }
  template <class T>
  static void log_backward_block(const T* X, const T* v, const T* gv, T* gX, int n) {
    sim2_log_backward_block(X, v, gv, gX, n);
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
    real x = X[2], y = X[5];
    // a, b ~ e^-lambda / |lambda| for a large dilation: a^2 + b^2 would overflow, so solve with
    // V / m and t / m (m = max(|a|, |b|)) there
    const real m = std::max(std::abs(a), std::abs(b));
    if (m > 1e100) a /= m, b /= m, x /= m, y /= m;
    const real f = 1 / (a * a + b * b);
    v[0] = f * (a * x + b * y);
    v[1] = f * (-b * x + a * y);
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
  static void jl(const real* v, real* J) { jl_closed(v, J); }

  // ---- jl(v) = phi(ad_v) in closed form (not yet wired into jl).
  // ad_v = [[lam I + theta J, -J t, -t], [0, 0, 0], [0, 0, 0]] (t = (x, y)), so
  //   jl = [[phi1(P), phi2(P) [-J t, -t]], [0, I]],  P = lam I + theta J ~ z = lam + i theta,
  // phi1(z) = (e^z - 1)/z, phi2(z) = (e^z - 1 - z)/z^2 (a + i b acts as a I + b J).
  // |z| < 2: Taylor series sum z^n/(n+k)! (27 terms: first omitted < 1e-21 relative);
  // otherwise the closed form with e^z - 1 = expm1(lam) cos(theta) - 2 sin^2(theta/2) + i e^lam sin(theta).
  static void phi12(real lam, real th, real& a1, real& b1, real& a2, real& b2) {
    const real r2 = lam * lam + th * th;
    if (r2 < 4) {
      constexpr int NT = 27;
      real p1 = 0, q1 = 0, p2 = 0, q2 = 0;  // Horner in complex
      for (int n = NT - 1; n >= 0; --n) {
        real np = p1 * lam - q1 * th + inv_factorial(n + 1);
        q1 = p1 * th + q1 * lam, p1 = np;
        np = p2 * lam - q2 * th + inv_factorial(n + 2);
        q2 = p2 * th + q2 * lam, p2 = np;
      }
      a1 = p1, b1 = q1, a2 = p2, b2 = q2;
      return;
    }
    const real sh = std::sin(0.5 * th);
    const real er = std::expm1(lam) * std::cos(th) - 2 * sh * sh, ei = std::exp(lam) * std::sin(th);
    // divide by z: (er + i ei)(lam - i th)/r2; for lam > -kSimScaledLambda (e^lam > 1e299) by
    // (lam - i th)/r2 first, as er lam would overflow while the quotient is finite
    if (lam > -kSimScaledLambda) {
      const real ql = lam / r2, qt = th / r2;
      a1 = er * ql + ei * qt, b1 = ei * ql - er * qt;
      const real fr = a1 - 1, fi = b1;
      a2 = fr * ql + fi * qt, b2 = fi * ql - fr * qt;
      return;
    }
    a1 = (er * lam + ei * th) / r2, b1 = (ei * lam - er * th) / r2;
    const real fr = a1 - 1, fi = b1;
    a2 = (fr * lam + fi * th) / r2, b2 = (fi * lam - fr * th) / r2;
  }

  static void jl_closed(const real* v, real* J) {
    real a1, b1, a2, b2;
    phi12(v[3], v[2], a1, b1, a2, b2);
    const real x = v[0], y = v[1];
    // columns: phi2 * (y, -x) and phi2 * (-x, -y)
    J[0] = a1, J[1] = -b1, J[2] = a2 * y + b2 * x, J[3] = -a2 * x + b2 * y;
    J[4] = b1, J[5] = a1, J[6] = b2 * y - a2 * x, J[7] = -b2 * x - a2 * y;
    J[8] = 0, J[9] = 0, J[10] = 1, J[11] = 0;
    J[12] = 0, J[13] = 0, J[14] = 0, J[15] = 1;
  }

  // jl^-1 = [[1/phi1(P), -(phi2/phi1)(P) [-J t, -t]], [0, I]]
  static void jl_inv_closed(const real* v, real* J) {
    real a1, b1, a2, b2;
    phi12(v[3], v[2], a1, b1, a2, b2);
    // 1/phi1 = conj(phi1) / |phi1|^2, with phi1 scaled by m = max(|a1|, |b1|) where |phi1|^2
    // would overflow (phi1 ~ e^lam / |z| at a large lambda)
    const real m = std::max(std::abs(a1), std::abs(b1));
    const real sc = m > 1e100 ? m : 1, as = a1 / sc, bs = b1 / sc;
    const real d = 1 / (as * as + bs * bs) / sc;
    const real ia = as * d, ib = -bs * d;                          // 1/phi1
    const real pa = -(a2 * ia - b2 * ib), pb = -(a2 * ib + b2 * ia);  // -phi2/phi1
    const real x = v[0], y = v[1];
    J[0] = ia, J[1] = -ib, J[2] = pa * y + pb * x, J[3] = -pa * x + pb * y;
    J[4] = ib, J[5] = ia, J[6] = pb * y - pa * x, J[7] = -pb * x - pa * y;
    J[8] = 0, J[9] = 0, J[10] = 1, J[11] = 0;
    J[12] = 0, J[13] = 0, J[14] = 0, J[15] = 1;
  }
  static void jl_inv(const real* v, real* J) { jl_inv_closed(v, J); }
};

}  // namespace torchlie
