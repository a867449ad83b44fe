// Sim2's block functions (declared in groups/sim2/sim2.h): exp and log of n <= kCoeffBlock
// contiguous elements lane-wise, compiled for every instruction set through simd_dispatch. The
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
template <class T>
__attribute__((always_inline)) inline void sim2_exp_block_impl(const T* v, T* X, int n) {
  const int np = padded_lanes(n);
  alignas(64) double vs[4][kCoeffBlock], out[9][kCoeffBlock];
  uint64_t special = 0;
  for (int l = 0; l < n; ++l) {
#pragma GCC unroll 4
    for (int k = 0; k < 4; ++k) vs[k][l] = v[4 * l + k];
    const bool ok = std::abs(vs[2][l]) < kMaxSinCos && std::abs(vs[3][l]) <= kMaxExpLane && vs[0][l] * 0 == 0 &&
                    vs[1][l] * 0 == 0;
    special |= static_cast<uint64_t>(!ok) << l;
  }
  for (int l = n; l < np; ++l)
    for (int k = 0; k < 4; ++k) vs[k][l] = 0;
#pragma omp simd
  for (int l = 0; l < np; ++l) {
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
  for (int l = 0; l < n; ++l)
#pragma GCC unroll 9
    for (int e = 0; e < 9; ++e) X[9 * l + e] = static_cast<T>(out[e][l]);
  if (special)
    for (int l = 0; l < n; ++l)
      if (special >> l & 1) {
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
  uint64_t bad = 0, special = 0;
  for (int l = 0; l < n; ++l) {
    const T* x = X + 9 * l;
    bool finite = true;
#pragma GCC unroll 9
    for (int e = 0; e < 9; ++e) finite &= static_cast<double>(x[e]) * 0 == 0;
    ys[l] = static_cast<double>(x[3]) - x[1], xs[l] = static_cast<double>(x[0]) + x[4];
    tx[l] = x[2], ty[l] = x[5], sc[l] = x[8];
    bad |= static_cast<uint64_t>(!finite) << l;
    special |= static_cast<uint64_t>(finite && !(sc[l] >= kMinScale && sc[l] <= kMaxScale)) << l;
  }
  for (int l = n; l < np; ++l) ys[l] = 0, xs[l] = 1, tx[l] = ty[l] = 0, sc[l] = 1;
#pragma omp simd
  for (int l = 0; l < np; ++l) {
    const double t = atan2_lane(ys[l], xs[l]);
    const double s22 = sc[l] >= kMinScale && sc[l] <= kMaxScale ? sc[l] : 1.0;  // (NaN compares false)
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
    for (int k = 0; k < 4; ++k) v[4 * l + k] = bad >> l & 1 ? std::numeric_limits<T>::quiet_NaN() : static_cast<T>(out[k][l]);
  if (special)
    for (int l = 0; l < n; ++l)
      if (special >> l & 1) {
        real Xb[9], vb[4];
        for (int e = 0; e < 9; ++e) Xb[e] = X[9 * l + e];
        Sim2::log(Xb, vb);
        for (int k = 0; k < 4; ++k) v[4 * l + k] = static_cast<T>(vb[k]);
      }
}

template <class T>
TORCHLIE_LANE_BODY(Sim2ExpLanes, (const T* v, T* X, int n), sim2_exp_block_impl<T>(v, X, n));
template <class T>
TORCHLIE_LANE_BODY(Sim2LogLanes, (const T* X, T* v, int n), sim2_log_block_impl<T>(X, v, n));
}  // namespace

void sim2_exp_block(const double* v, double* X, int n) { simd_dispatch<Sim2ExpLanes<double>>(v, X, n); }
void sim2_exp_block(const float* v, float* X, int n) { simd_dispatch<Sim2ExpLanes<float>>(v, X, n); }
void sim2_log_block(const double* X, double* v, int n) { simd_dispatch<Sim2LogLanes<double>>(X, v, n); }
void sim2_log_block(const float* X, float* v, int n) { simd_dispatch<Sim2LogLanes<float>>(X, v, n); }

}  // namespace torchlie
