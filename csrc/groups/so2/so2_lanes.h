// SO2's lane bodies, shared with SE2's exp: exp (lane-wise sin and cos) and log (lane-wise atan2).
#pragma once
// (simd/lanes.h first: its no-trapping-math pragma covers everything the block files include)
#include "simd/lanes.h"

#include "groups/se2/se2.h"
#include "groups/so2/so2.h"

namespace torchlie {

// The whole exp of n <= kCoeffBlock contiguous SO2 / SE2 tangents (theta / (x, y, theta)) into
// 2 x 2 / 3 x 3 matrices (eq 39, eq 50-53): cos and sin by sincos_lane, and for SE2
// V = [[a, -b], [b, a]] with a = sin t / t, b = (1 - cos t) / t -- their series below t^2 = 1
// (the terms of remainder_series, as trig1 / trig2), else the closed forms with 1 - cos t as
// sin^2 t / (1 + cos t) where cos t >= 1/2 (no cancellation near t = 2 pi k). A non-finite entry
// gives an all-NaN element; |t| >= 2^20 pi/2 takes the scalar formula (std::sin / std::cos).
template <class T, bool kSE2>
__attribute__((always_inline)) inline void planar_exp_block_impl(const T* v, T* X, int n) {
  constexpr int K = kSE2 ? 3 : 1, N = kSE2 ? 3 : 2, NN = N * N;
  const int np = padded_lanes(n);
  alignas(64) double th[kCoeffBlock], ux[kCoeffBlock], uy[kCoeffBlock], out[NN][kCoeffBlock];
  uint64_t special = 0;  // bit l: a non-finite entry or a huge angle (the scalar path below)
  for (int l = 0; l < n; ++l) {
    th[l] = v[l * K + K - 1];
    ux[l] = kSE2 ? static_cast<double>(v[l * K]) : 0.0;
    uy[l] = kSE2 ? static_cast<double>(v[l * K + 1]) : 0.0;
    const bool ok = std::abs(th[l]) < kMaxSinCos && ux[l] * 0 == 0 && uy[l] * 0 == 0;
    special |= static_cast<uint64_t>(!ok) << l;
  }
  for (int l = n; l < np; ++l) th[l] = ux[l] = uy[l] = 0;
#pragma omp simd
  for (int l = 0; l < np; ++l) {
    const double t = std::abs(th[l]) < kMaxSinCos ? th[l] : 0.0;  // (NaN compares false)
    const SinCosLane sc = sincos_lane(t);
    out[0][l] = sc.c, out[1][l] = -sc.s;
    out[N][l] = sc.s, out[N + 1][l] = sc.c;
    if constexpr (kSE2) {
      const double t2 = t * t;
      double as = 0, bs = 0;
      for (int j = kSeriesTerms - 1; j >= 0; --j) {
        as = kInvFactorial.v[2 * j + 1] - t2 * as;
        bs = kInvFactorial.v[2 * j + 2] - t2 * bs;
      }
      const bool series = t2 < kTrigSeriesT2;
      const double it = 1 / (series ? 1.0 : t);
      const double omc = sc.c < 0.5 ? 1 - sc.c : sc.s * sc.s / (1 + sc.c);  // 1 - cos t
      const double a = series ? as : sc.s * it, b = series ? t * bs : omc * it;
      out[2][l] = a * ux[l] - b * uy[l];
      out[5][l] = b * ux[l] + a * uy[l];
      out[6][l] = 0, out[7][l] = 0, out[8][l] = 1;
    }
  }
  for (int l = 0; l < n; ++l)
#pragma GCC unroll 9
    for (int e = 0; e < NN; ++e) X[l * NN + e] = static_cast<T>(out[e][l]);
  if (special)
    for (int l = 0; l < n; ++l)
      if (special >> l & 1) {
        real vb[3] = {ux[l], uy[l], th[l]}, Xb[9];
        bool finite = vb[0] * 0 == 0 && vb[1] * 0 == 0 && vb[2] * 0 == 0;
        if constexpr (kSE2)
          SE2::exp(vb, Xb);
        else
          SO2::exp(vb + 2, Xb);
        for (int e = 0; e < NN; ++e) X[l * NN + e] = finite ? static_cast<T>(Xb[e]) : std::numeric_limits<T>::quiet_NaN();
      }
}

// The log of n <= kCoeffBlock contiguous SO2 matrices (n x 2 x 2) into angles in (-pi, pi]:
// theta = atan2(X10 - X01, X00 + X11) lane-wise, atan on [0, tan(pi/8)] by the Taylor series of
// so3_log_block_impl after the same reductions, pi/4, pi/2 and pi added as two-part constants (so
// that the sum is rounded once). A matrix with a non-finite entry gives NaN, as SO2::log.
template <class T>
__attribute__((always_inline)) inline void so2_log_block_impl(const T* X, T* v, int n) {
  const int np = padded_lanes(n);
  alignas(64) double ys[kCoeffBlock], xs[kCoeffBlock], th[kCoeffBlock];
  uint64_t bad = 0;
  for (int l = 0; l < n; ++l) {
    const double x00 = X[4 * l], x01 = X[4 * l + 1], x10 = X[4 * l + 2], x11 = X[4 * l + 3];
    ys[l] = x10 - x01, xs[l] = x00 + x11;
    bad |= static_cast<uint64_t>(!((x00 + x01 + x10 + x11) * 0 == 0)) << l;
  }
  for (int l = n; l < np; ++l) ys[l] = 0, xs[l] = 1;
  constexpr double kPi4Lo = 3.061616997868383e-17, kPi2Lo = 6.123233995736766e-17, kPiLo = 1.2246467991473532e-16;
  constexpr double kPi = 3.14159265358979311600e+00;
#pragma omp simd
  for (int l = 0; l < np; ++l) {
    const double y = ys[l], x = xs[l], ay = std::abs(y), ax = std::abs(x);
    const double mn = std::min(ay, ax), mx = std::max(ay, ax);
    const bool red = mn > kTanPi8 * mx;
    const double den = red ? mn + mx : mx;
    const double z = (red ? mn - mx : mn) / (den > 0 ? den : 1.0);  // (x = y = 0: z = 0, theta = 0)
    const double u = z * z, u2 = u * u;
    double Pe = 0, Po = 0;
#pragma GCC unroll 11
    for (int k = 10; k >= 0; --k) Pe = kInvOdd[2 * k] + u2 * Pe;
#pragma GCC unroll 10
    for (int k = 9; k >= 0; --k) Po = kInvOdd[2 * k + 1] + u2 * Po;
    const double zp = z * (Pe - u * Po);                   // atan(z)
    const double at = red ? kPi4 + (zp + kPi4Lo) : zp;     // atan(mn / mx) in [0, pi/4]
    const double a = ay <= ax ? at : kPi2 - (at - kPi2Lo);  // atan2(|y|, |x|) in [0, pi/2]
    const double b = x < 0 ? kPi - (a - kPiLo) : a;        // atan2(|y|, x) in [0, pi]
    // (-pi, pi]: y = -0, or a y < 0 so small that the angle rounds to -pi, gives +pi (as SO2::log)
    th[l] = y < 0 && b < kPi ? -b : b;
  }
  for (int l = 0; l < n; ++l) v[l] = bad >> l & 1 ? std::numeric_limits<T>::quiet_NaN() : static_cast<T>(th[l]);
}
}  // namespace torchlie
