// Sim2's block functions (declared in groups/sim2/sim2.h): exp and log of n <= kCoeffBlock
// contiguous elements and their backward lane-wise, compiled for every instruction set through simd_dispatch. The
// rotation part is SO2's (sincos_lane, atan2_lane, groups/so2/so2_lanes.h), the dilation e^-lambda
// by exp_lane / log_lane (simd/lanes.h), and V by sim2_v_coeffs_lane below.
#include "groups/so2/so2_lanes.h"
#include "groups/sim2/sim2.h"

namespace torchlie {

namespace {
// V = [[a, -b], [b, a]] (eq 67) lane-wise: a + i b = mu = (e^(i t) - e^-lambda) / (lambda + i t),
// the complex form of sim_coeffs' W_1 + i t W_2 (core/series.h), from t, lambda, sin t, cos t and
// el = e^-lambda. For |lambda + i t| < 1 the Taylor series e^-lambda sum_n z^n / (n + 1)!,
// z = lambda + i t (20 terms: the first omitted is below 1/21! = 2e-20; the sum has no
// cancellation there, |phi_1(z)| >= 1 - 1/e); otherwise the closed form, whose numerator
// (cos t - el) + i sin t cancels only near the pole t = 2 pi k, lambda = 0, as sim_coeffs' does.
// Returned by value (a variable whose address is taken inside an omp simd loop stops the loop
// from vectorising).
struct Sim2VCoeffs {
  double a, b;
};
__attribute__((always_inline)) inline Sim2VCoeffs sim2_v_coeffs_lane(double t, double lam, double s, double c,
                                                                    double el) {
  double p = 0, q = 0;  // Horner in complex: p + i q = sum_n z^n / (n + 1)!
#pragma GCC unroll 20
  for (int n = 19; n >= 0; --n) {
    const double np = p * lam - q * t + kInvFactorial.v[n + 1];
    q = p * t + q * lam, p = np;
  }
  const double r2 = lam * lam + t * t;
  const bool series = r2 < 1;
  const double ir2 = 1 / (series ? 1.0 : r2), nr = c - el;
  return {series ? el * p : (lam * nr + t * s) * ir2, series ? el * q : (lam * s - t * nr) * ir2};
}

// The exp of n contiguous tangents (x, y, theta, lambda) into 3 x 3 matrices (eq 59-68). A
// non-finite entry gives an all-NaN element; |theta| >= 2^20 pi/2 or |lambda| > kMaxExpLane take
// the per-element formula (Sim2::exp).
// Does a lane of sim2_exp_block_impl take the vector path: a finite tangent with |theta| < 2^20
// pi/2 and |lambda| <= kMaxExpLane (NaN compares false)
__attribute__((always_inline)) inline bool sim2_exp_lane_ok(const double (*vs)[kCoeffBlock], int l) {
  return std::abs(vs[2][l]) < kMaxSinCos && std::abs(vs[3][l]) <= kMaxExpLane && vs[0][l] * 0 == 0 && vs[1][l] * 0 == 0;
}
template <class T, class Stg>
__attribute__((always_inline)) inline void sim2_exp_block_impl(const T* v, T* X, int n) {
  const int np = padded_lanes(n);
  alignas(64) double vs[4][kCoeffBlock], out[9][kCoeffBlock];
  for (int l = 0; l < n; ++l)
#pragma GCC unroll 4
    for (int k = 0; k < 4; ++k) vs[k][l] = v[4 * l + k];
  for (int l = n; l < np; ++l)
    for (int k = 0; k < 4; ++k) vs[k][l] = 0;
  int nspecial = 0;
#pragma omp simd reduction(+ : nspecial)
  for (int l = 0; l < np; ++l) {
    nspecial += sim2_exp_lane_ok(vs, l) ? 0 : 1;
    const double t = std::abs(vs[2][l]) < kMaxSinCos ? vs[2][l] : 0.0;  // (NaN compares false)
    const double lam = std::abs(vs[3][l]) <= kMaxExpLane ? vs[3][l] : 0.0;
    const SinCosLane sc = sincos_lane(t);
    const double el = exp_lane(-lam);
    const Sim2VCoeffs k = sim2_v_coeffs_lane(t, lam, sc.s, sc.c, el);
    const double x = vs[0][l], y = vs[1][l];
    out[0][l] = sc.c, out[1][l] = -sc.s, out[2][l] = k.a * x - k.b * y;
    out[3][l] = sc.s, out[4][l] = sc.c, out[5][l] = k.b * x + k.a * y;
    out[6][l] = 0, out[7][l] = 0, out[8][l] = el;
  }
  unstage_elements<Stg, 9>(out, n, X);
  if (nspecial)
    for (int l = 0; l < n; ++l)
      if (!sim2_exp_lane_ok(vs, l)) {
        real vb[4], Xb[9];
        bool finite = true;
        for (int k = 0; k < 4; ++k) vb[k] = vs[k][l], finite &= vb[k] * 0 == 0;
        Sim2::exp(vb, Xb);
        for (int e = 0; e < 9; ++e) X[9 * l + e] = finite ? static_cast<T>(Xb[e]) : std::numeric_limits<T>::quiet_NaN();
      }
}

// The log of n contiguous 3 x 3 matrices into (x, y, theta, lambda): theta = atan2_lane(X10 -
// X01, X00 + X11), lambda = -log_lane(X22), (x, y) = V^-1 t with V^-1 = [[a, b], [-b, a]] /
// (a^2 + b^2), a and b (and t) scaled by max(|a|, |b|) above 1e100 as Sim2::log does. A matrix
// with a non-finite entry gives an all-NaN element; X22 outside [e^-kMaxExpLane, e^kMaxExpLane]
// (or not positive) takes the per-element formula (Sim2::log).
template <class T>
__attribute__((always_inline)) inline void sim2_log_block_impl(const T* X, T* v, int n) {
  constexpr double kMinScale = 9.85967654375977e-305, kMaxScale = 1.0142320547350045e+304;  // e^-+700
  const int np = padded_lanes(n);
  alignas(64) double ys[kCoeffBlock], xs[kCoeffBlock], tx[kCoeffBlock], ty[kCoeffBlock], sc[kCoeffBlock],
      out[4][kCoeffBlock];
  const uint64_t bad = nonfinite_elements(X, n, 9);
  for (int l = 0; l < n; ++l) {
    const T* x = X + 9 * l;
    ys[l] = static_cast<double>(x[3]) - x[1], xs[l] = static_cast<double>(x[0]) + x[4];
    tx[l] = x[2], ty[l] = x[5], sc[l] = x[8];
  }
  for (int l = n; l < np; ++l) ys[l] = 0, xs[l] = 1, tx[l] = ty[l] = 0, sc[l] = 1;
  int nspecial = 0;
#pragma omp simd reduction(+ : nspecial)
  for (int l = 0; l < np; ++l) {
    const double t = atan2_lane(ys[l], xs[l]);
    const bool in_range = sc[l] >= kMinScale && sc[l] <= kMaxScale;  // (NaN compares false)
    nspecial += in_range ? 0 : 1;
    const double s22 = in_range ? sc[l] : 1.0;
    const double lam = -log_lane(s22);
    const SinCosLane cs = sincos_lane(t);
    const Sim2VCoeffs k = sim2_v_coeffs_lane(t, lam, cs.s, cs.c, s22);
    const double m = std::max(std::abs(k.a), std::abs(k.b)), im = m > 1e100 ? 1 / m : 1.0;
    const double a = k.a * im, b = k.b * im, x = tx[l] * im, y = ty[l] * im;
    const double f = 1 / (a * a + b * b);
    out[0][l] = f * (a * x + b * y);
    out[1][l] = f * (-b * x + a * y);
    out[2][l] = t, out[3][l] = lam;
  }
  for (int l = 0; l < n; ++l)
#pragma GCC unroll 4
    for (int k = 0; k < 4; ++k) v[4 * l + k] = static_cast<T>(out[k][l]);
  nan_fill(bad, v, n, 4);
  if (nspecial)
    for (int l = 0; l < n; ++l)
      if (!(bad >> l & 1) && !(sc[l] >= kMinScale && sc[l] <= kMaxScale)) {
        real Xb[9], vb[4];
        for (int e = 0; e < 9; ++e) Xb[e] = X[9 * l + e];
        Sim2::log(Xb, vb);
        for (int k = 0; k < 4; ++k) v[4 * l + k] = static_cast<T>(vb[k]);
      }
}

// phi_1(z) = (e^z - 1)/z = a1 + i b1 and phi_2(z) = (e^z - 1 - z)/z^2 = a2 + i b2 of
// z = lam + i th lane-wise (Sim2::phi12): the Taylor series (27 terms) for |z| < 2, else the
// closed forms with e^z - 1 = (e^lam - 1) cos th - 2 sin^2(th/2) + i e^lam sin th (|lam| <= 690:
// no scaled variant needed); sin and cos from sincos_lane(th / 2), e^lam from exp_lane.
struct Sim2Phi12 {
  double a1, b1, a2, b2;
};
__attribute__((always_inline)) inline Sim2Phi12 sim2_phi12_lane(double lam, double th) {
  double p1 = 0, q1 = 0, p2 = 0, q2 = 0;
#pragma GCC unroll 27
  for (int n = 26; n >= 0; --n) {
    double np = p1 * lam - q1 * th + kInvFactorial.v[n + 1];
    q1 = p1 * th + q1 * lam, p1 = np;
    np = p2 * lam - q2 * th + kInvFactorial.v[n + 2];
    q2 = p2 * th + q2 * lam, p2 = np;
  }
  const double r2 = lam * lam + th * th;
  const bool series = r2 < 4;
  const SinCosLane h = sincos_lane(0.5 * th);
  const double e = exp_lane(lam), sn = 2 * h.s * h.c, cs = 1 - 2 * h.s * h.s;
  const double er = (e - 1) * cs - 2 * h.s * h.s, ei = e * sn, ir2 = 1 / (series ? 1.0 : r2);
  const double a1 = (er * lam + ei * th) * ir2, b1 = (ei * lam - er * th) * ir2;
  const double fr = a1 - 1, fi = b1;
  return {series ? p1 : a1, series ? q1 : b1, series ? p2 : (fr * lam + fi * th) * ir2,
          series ? q2 : (fi * lam - fr * th) * ir2};
}

// The exp and log backward of n contiguous elements, Generic<Sim2>'s formulas lane-wise:
// gv = jr(v)^T gamma, gamma_i = <G_i, X^T g>, and gX = X^-T vee_star(jr_inv(v)^T gv), with
// jr(v) = jl(-v) and jr_inv(v) = jl_inv(-v) in Sim2::jl_closed's / jl_inv_closed's closed forms
// from sim2_phi12_lane(-lambda, -theta). A non-finite entry of any operand gives an all-NaN
// element; |theta| >= 2^20 pi or |lambda| > 690 take the per-element formulas.
// Does a lane of the backward bodies below take the vector path: |theta| < 2^20 pi/2 and |lambda|
// <= 690 (NaN compares false)
__attribute__((always_inline)) inline bool sim2_backward_lane_ok(const double (*vs)[kCoeffBlock], int l) {
  return std::abs(vs[2][l]) < kMaxSinCos && std::abs(vs[3][l]) <= 690;
}
template <class T, class Stg>
__attribute__((always_inline)) inline void sim2_exp_backward_impl(const T* v, const T* X, const T* g, T* gv, int n) {
  const int np = padded_lanes(n);
  alignas(64) double vs[4][kCoeffBlock], xs[9][kCoeffBlock], gs[9][kCoeffBlock], out[4][kCoeffBlock];
  const uint64_t bad = nonfinite_elements(v, n, 4) | nonfinite_elements(X, n, 9) | nonfinite_elements(g, n, 9);
  stage_elements<Stg, 4>(vs, n, v);
  stage_elements<Stg, 9>(xs, n, X);
  stage_elements<Stg, 9>(gs, n, g);
  for (int l = n; l < np; ++l) {
    for (int k = 0; k < 4; ++k) vs[k][l] = 0;
    for (int e = 0; e < 9; ++e) xs[e][l] = gs[e][l] = 0;
  }
  int nspecial = 0;
#pragma omp simd reduction(+ : nspecial)
  for (int l = 0; l < np; ++l) {
    nspecial += sim2_backward_lane_ok(vs, l) ? 0 : 1;
    const auto [g0, g1, g2, g3] = planar_gamma_lane<true>(xs, gs, l);
    // (the special lanes clamped; NaN compares false)
    const double th = std::abs(vs[2][l]) < kMaxSinCos ? vs[2][l] : 0.0, lam = std::abs(vs[3][l]) <= 690 ? vs[3][l] : 0.0;
    const double x = vs[0][l], y = vs[1][l];
    const Sim2Phi12 k = sim2_phi12_lane(-lam, -th);
    // jr = [[a1, -b1, -(a2 y + b2 x), a2 x - b2 y], [b1, a1, a2 x - b2 y, b2 x + a2 y], [0 0 1 0], [0 0 0 1]]
    const double c = k.a2 * x - k.b2 * y;
    out[0][l] = k.a1 * g0 + k.b1 * g1;
    out[1][l] = -k.b1 * g0 + k.a1 * g1;
    out[2][l] = -(k.a2 * y + k.b2 * x) * g0 + c * g1 + g2;
    out[3][l] = c * g0 + (k.b2 * x + k.a2 * y) * g1 + g3;
  }
  for (int l = 0; l < n; ++l)
    for (int k = 0; k < 4; ++k) gv[4 * l + k] = static_cast<T>(out[k][l]);
  nan_fill(bad, gv, n, 4);
  for (int l = 0; nspecial && l < n; ++l)
    if (!(bad >> l & 1) && !sim2_backward_lane_ok(vs, l)) {
      real vb[4], Xb[9], gb[9], o[4];
      for (int k = 0; k < 4; ++k) vb[k] = vs[k][l];
      for (int e = 0; e < 9; ++e) Xb[e] = xs[e][l], gb[e] = gs[e][l];
      Generic<Sim2>::exp_backward(vb, Xb, gb, o);
      for (int k = 0; k < 4; ++k) gv[4 * l + k] = static_cast<T>(o[k]);
    }
}

template <class T, class Stg>
__attribute__((always_inline)) inline void sim2_log_backward_impl(const T* X, const T* v, const T* gv, T* gX, int n) {
  const int np = padded_lanes(n);
  alignas(64) double vs[4][kCoeffBlock], xs[9][kCoeffBlock], gs[4][kCoeffBlock], out[9][kCoeffBlock];
  const uint64_t bad = nonfinite_elements(X, n, 9) | nonfinite_elements(v, n, 4) | nonfinite_elements(gv, n, 4);
  stage_elements<Stg, 4>(vs, n, v);
  stage_elements<Stg, 4>(gs, n, gv);
  stage_elements<Stg, 9>(xs, n, X);
  for (int l = n; l < np; ++l) {
    for (int k = 0; k < 4; ++k) vs[k][l] = gs[k][l] = 0;
    for (int e = 0; e < 9; ++e) xs[e][l] = (e % 4 == 0);
  }
  int nspecial = 0;
#pragma omp simd reduction(+ : nspecial)
  for (int l = 0; l < np; ++l) {
    nspecial += sim2_backward_lane_ok(vs, l) ? 0 : 1;
    // (the special lanes clamped; NaN compares false)
    const double th = std::abs(vs[2][l]) < kMaxSinCos ? vs[2][l] : 0.0, lam = std::abs(vs[3][l]) <= 690 ? vs[3][l] : 0.0;
    const double x = -vs[0][l], y = -vs[1][l];
    const Sim2Phi12 k = sim2_phi12_lane(-lam, -th);
    // jl_inv(-v) (Sim2::jl_inv_closed): 1/phi1 with phi1 in units of max(|a1|, |b1|) above 1e100
    const double m = std::max(std::abs(k.a1), std::abs(k.b1)), sc = m > 1e100 ? m : 1.0;
    const double as = k.a1 / sc, bs = k.b1 / sc, d = 1 / (as * as + bs * bs) / sc;
    const double ia = as * d, ib = -bs * d, pa = -(k.a2 * ia - k.b2 * ib), pb = -(k.a2 * ib + k.b2 * ia);
    const double J02 = pa * y + pb * x, J03 = -pa * x + pb * y, J12 = pb * y - pa * x, J13 = -pb * x - pa * y;
    const double g0 = gs[0][l], g1 = gs[1][l];
    // w = Ji^T gv, then gX = X^-T vee_star(w)
    const double w0 = ia * g0 + ib * g1, w1 = -ib * g0 + ia * g1;
    const double h = 0.5 * (J02 * g0 + J12 * g1 + gs[2][l]), w3 = J03 * g0 + J13 * g1 + gs[3][l];
    planar_log_backward_store<true>(xs, 1 / xs[8][l], w0, w1, h, w3, out, l);
  }
  for (int l = 0; l < n; ++l)
#pragma GCC unroll 9
    for (int e = 0; e < 9; ++e) gX[9 * l + e] = static_cast<T>(out[e][l]);
  nan_fill(bad, gX, n, 9);
  for (int l = 0; nspecial && l < n; ++l)
    if (!(bad >> l & 1) && !sim2_backward_lane_ok(vs, l)) {
      real Xb[9], vb[4], gb[4], o[9];
      for (int e = 0; e < 9; ++e) Xb[e] = xs[e][l];
      for (int k = 0; k < 4; ++k) vb[k] = vs[k][l], gb[k] = gs[k][l];
      Generic<Sim2>::log_backward(Xb, vb, gb, o);
      for (int e = 0; e < 9; ++e) gX[9 * l + e] = static_cast<T>(o[e]);
    }
}

template <class T>
TORCHLIE_LANE_BODY(Sim2ExpLanes, (const T* v, T* X, int n), sim2_exp_block_impl<T, Staging>(v, X, n));
template <class T>
TORCHLIE_LANE_BODY(Sim2LogLanes, (const T* X, T* v, int n), sim2_log_block_impl<T>(X, v, n));
template <class T>
TORCHLIE_LANE_BODY(Sim2ExpBackwardLanes, (const T* v, const T* X, const T* g, T* gv, int n),
                   sim2_exp_backward_impl<T, Staging>(v, X, g, gv, n));
template <class T>
TORCHLIE_LANE_BODY(Sim2LogBackwardLanes, (const T* X, const T* v, const T* gv, T* gX, int n),
                   sim2_log_backward_impl<T, Staging>(X, v, gv, gX, n));
}  // namespace

void sim2_exp_block(const double* v, double* X, int n) { simd_dispatch<Sim2ExpLanes<double>>(v, X, n); }
void sim2_exp_block(const float* v, float* X, int n) { simd_dispatch_float32<Sim2ExpLanes<float>>(v, X, n); }
void sim2_log_block(const double* X, double* v, int n) { simd_dispatch<Sim2LogLanes<double>>(X, v, n); }
void sim2_log_block(const float* X, float* v, int n) { simd_dispatch_float32<Sim2LogLanes<float>>(X, v, n); }
void sim2_exp_backward_block(const double* v, const double* X, const double* g, double* gv, int n) {
  simd_dispatch<Sim2ExpBackwardLanes<double>>(v, X, g, gv, n);
}
void sim2_exp_backward_block(const float* v, const float* X, const float* g, float* gv, int n) {
  simd_dispatch_float32<Sim2ExpBackwardLanes<float>>(v, X, g, gv, n);
}
void sim2_log_backward_block(const double* X, const double* v, const double* gv, double* gX, int n) {
  simd_dispatch<Sim2LogBackwardLanes<double>>(X, v, gv, gX, n);
}
void sim2_log_backward_block(const float* X, const float* v, const float* gv, float* gX, int n) {
  simd_dispatch_float32<Sim2LogBackwardLanes<float>>(X, v, gv, gX, n);
}

}  // namespace torchlie
