// SO2's lane bodies, shared with SE2: exp (lane-wise sin and cos) and log (lane-wise atan2).
#pragma once
// (simd/lanes.h first: its no-trapping-math pragma covers everything the block files include)
#include "simd/lanes.h"

#include "groups/se2/se2.h"
#include "groups/so2/so2.h"

namespace torchlie {

// SE2's V = [[a, -b], [b, a]] (eq 52) and the coefficients A = a, B, C of its left Jacobian
// (SE2::jl; t B = b) lane-wise from t and its sine and cosine: a = trig1 = sin t / t,
// B = trig2 = (1 - cos t) / t^2, b = t B, C = trig3 = (t - sin t) / t^3 -- their series below
// t^2 = 1 (the terms of remainder_series), else the closed forms with 1 - cos t as
// sin^2 t / (1 + cos t) where cos t >= 1/2 (no cancellation near t = 2 pi k). (Callers that use
// only a and b leave B and C to dead-code elimination.) Returned by value: a variable whose
// address is taken inside an omp simd loop becomes a per-lane array, and the loop is then not
// vectorised.
struct Se2Coeffs {
  double a, b, B, C;
};
__attribute__((always_inline)) inline Se2Coeffs se2_coeffs_lane(double t, double s, double c) {
  const double t2 = t * t;
  double as = 0, bs = 0, cs = 0;
  for (int j = kSeriesTerms - 1; j >= 0; --j) {
    as = kInvFactorial.v[2 * j + 1] - t2 * as;
    bs = kInvFactorial.v[2 * j + 2] - t2 * bs;
    cs = kInvFactorial.v[2 * j + 3] - t2 * cs;
  }
  const bool series = t2 < kTrigSeriesT2;
  const double it = 1 / (series ? 1.0 : t);
  const double omc = c < 0.5 ? 1 - c : s * s / (1 + c);  // 1 - cos t
  return {series ? as : s * it, series ? t * bs : omc * it, series ? bs : omc * it * it,
          series ? cs : (t - s) * it * it * it};
}

// The pieces of the planar 3 x 3 groups' (SE2, Sim2) backward lane bodies, on per-entry buffers
// (xs[e][l] = X_e, gs[e][l] = g_e of lane l).
// gamma_i = <G_i, X^T g> of the exp backward: (X^T g)_02, (X^T g)_12, (X^T g)_10 - (X^T g)_01, and
// for Sim2 also -(X^T g)_22.
struct PlanarGamma {
  double g0, g1, g2, g3;
};
template <bool kSim2>
__attribute__((always_inline)) inline PlanarGamma planar_gamma_lane(const double (*xs)[kCoeffBlock],
                                                                   const double (*gs)[kCoeffBlock], int l) {
  const auto M = [&](int a, int b) {  // (X^T g)_ab
    return xs[a][l] * gs[b][l] + xs[3 + a][l] * gs[3 + b][l] + xs[6 + a][l] * gs[6 + b][l];
  };
  return {M(0, 2), M(1, 2), M(1, 0) - M(0, 1), kSim2 ? -M(2, 2) : 0.0};
}
// gX = Y^T vee_star(w) of the log backward, Y = X^-1 = [R^T, -s R^T t; 0, s] (s = 1 / X22; SE2:
// s = 1): rows 0, 1 of Y are (X00, X10, y02), (X01, X11, y12); h = w_2 / 2 (the rotation
// generator's norm^2 is 2); for Sim2 w3 the dilation's component (row 2 of Y is (0, 0, s)).
template <bool kSim2>
__attribute__((always_inline)) inline void planar_log_backward_store(const double (*xs)[kCoeffBlock], double s, double w0,
                                                                     double w1, double h, double w3,
                                                                     double (*out)[kCoeffBlock], int l) {
  const double x00 = xs[0][l], x01 = xs[1][l], x02 = xs[2][l], x10 = xs[3][l], x11 = xs[4][l], x12 = xs[5][l];
  const double c0 = x00 * x02 + x10 * x12, c1 = x01 * x02 + x11 * x12;
  const double y0[3] = {x00, x10, kSim2 ? -s * c0 : -c0}, y1[3] = {x01, x11, kSim2 ? -s * c1 : -c1};
#pragma GCC unroll 3
  for (int r = 0; r < 3; ++r) {
    out[3 * r][l] = y1[r] * h;
    out[3 * r + 1][l] = -y0[r] * h;
    if constexpr (kSim2)
      out[3 * r + 2][l] = y0[r] * w0 + y1[r] * w1 - (r == 2 ? s * w3 : 0.0);
    else
      out[3 * r + 2][l] = y0[r] * w0 + y1[r] * w1;
  }
}

// Does a lane of planar_exp_block_impl take the vector path: a finite tangent with |theta| < 2^20
// pi/2 (NaN compares false); the other lanes take the scalar formula.
template <bool kSE2>
__attribute__((always_inline)) inline bool planar_exp_lane_ok(const double* th, const double* ux, const double* uy,
                                                              int l) {
  if constexpr (kSE2)
    return std::abs(th[l]) < kMaxSinCos && ux[l] * 0 == 0 && uy[l] * 0 == 0;
  else
    return std::abs(th[l]) < kMaxSinCos;
}

// The whole exp of n <= kCoeffBlock contiguous SO2 / SE2 tangents (theta / (x, y, theta)) into
// 2 x 2 / 3 x 3 matrices (eq 39, eq 50-53): cos and sin by sincos_lane, and for SE2 V by
// se2_coeffs_lane. A non-finite entry gives an all-NaN element; |t| >= 2^20 pi/2 takes the
// scalar formula (std::sin / std::cos).
template <class T, bool kSE2, class Stg>
__attribute__((always_inline)) inline void planar_exp_block_impl(const T* v, T* X, int n) {
  constexpr int K = kSE2 ? 3 : 1, N = kSE2 ? 3 : 2, NN = N * N;
  const int np = padded_lanes(n);
  alignas(64) double th[kCoeffBlock], ux[kCoeffBlock], uy[kCoeffBlock], out[NN][kCoeffBlock];
  for (int l = 0; l < n; ++l) {
    th[l] = v[l * K + K - 1];
    if constexpr (kSE2) ux[l] = v[l * K], uy[l] = v[l * K + 1];
  }
  for (int l = n; l < np; ++l) th[l] = ux[l] = uy[l] = 0;
  int nspecial = 0;
#pragma omp simd reduction(+ : nspecial)
  for (int l = 0; l < np; ++l) {
    nspecial += planar_exp_lane_ok<kSE2>(th, ux, uy, l) ? 0 : 1;
    const double t = std::abs(th[l]) < kMaxSinCos ? th[l] : 0.0;
    const SinCosLane sc = sincos_lane(t);
    out[0][l] = sc.c, out[1][l] = -sc.s;
    out[N][l] = sc.s, out[N + 1][l] = sc.c;
    if constexpr (kSE2) {
      const Se2Coeffs k = se2_coeffs_lane(t, sc.s, sc.c);
      const double a = k.a, b = k.b;
      out[2][l] = a * ux[l] - b * uy[l];
      out[5][l] = b * ux[l] + a * uy[l];
      out[6][l] = 0, out[7][l] = 0, out[8][l] = 1;
    }
  }
  unstage_elements<Stg, NN>(out, n, X);
  if (nspecial)
    for (int l = 0; l < n; ++l)
      if (!planar_exp_lane_ok<kSE2>(th, ux, uy, l)) {
        real vb[3] = {kSE2 ? ux[l] : 0.0, kSE2 ? uy[l] : 0.0, th[l]}, Xb[9];
        bool finite = vb[0] * 0 == 0 && vb[1] * 0 == 0 && vb[2] * 0 == 0;
        if constexpr (kSE2)
          SE2::exp(vb, Xb);
        else
          SO2::exp(vb + 2, Xb);
        for (int e = 0; e < NN; ++e) X[l * NN + e] = finite ? static_cast<T>(Xb[e]) : std::numeric_limits<T>::quiet_NaN();
      }
}

// atan2(y, x) in (-pi, pi] lane-wise: atan on [0, tan(pi/8)] by atan_poly (simd/lanes.h) after
// the reductions of so3_log_block_impl, pi/4, pi/2 and pi added as two-part constants (so
// that the sum is rounded once); y = -0, or a y < 0 so small that the angle rounds to -pi, gives
// +pi (as SO2::log). x = y = 0 gives 0.
__attribute__((always_inline)) inline double atan2_lane(double y, double x) {
  constexpr double kPi4Lo = 3.061616997868383e-17, kPi2Lo = 6.123233995736766e-17, kPiLo = 1.2246467991473532e-16;
  constexpr double kPi = 3.14159265358979311600e+00;
  const double ay = std::abs(y), ax = std::abs(x);
  const double mn = std::min(ay, ax), mx = std::max(ay, ax);
  const bool red = mn > kTanPi8 * mx;
  const double den = red ? mn + mx : mx;
  const double z = (red ? mn - mx : mn) / (den > 0 ? den : 1.0);
  const double zp = z * atan_poly(z * z);               // atan(z)
  const double at = red ? kPi4 + (zp + kPi4Lo) : zp;     // atan(mn / mx) in [0, pi/4]
  const double a = ay <= ax ? at : kPi2 - (at - kPi2Lo);  // atan2(|y|, |x|) in [0, pi/2]
  const double b = x < 0 ? kPi - (a - kPiLo) : a;        // atan2(|y|, x) in [0, pi]
  return y < 0 && b < kPi ? -b : b;
}

// vinv = (1 - (t/2) cot(t/2)) / t^2 by its series for t^2 < 1 (kVinv, simd/lanes.h: 11 terms, the
// first omitted below 1.4e-19)
__attribute__((always_inline)) inline double vinv_series_lane(double t2) {
  double vinv = kVinv[10];
#pragma GCC unroll 10
  for (int j = 9; j >= 0; --j) vinv = kVinv[j] + t2 * vinv;
  return vinv;
}
// cot(t / 2) = (1 + cos t) / sin t = num / den for t = atan2(y, x), from x and y themselves: (r +
// x) / y for x >= 0, y / (r - x) for x < 0 (no cancellation either side), r = |(x, y)|
struct HalfCotRatio {
  double num, den;
};
__attribute__((always_inline)) inline HalfCotRatio half_cot_ratio_lane(double y, double x) {
  const double r = std::sqrt(x * x + y * y);
  return {x >= 0 ? r + x : y, x >= 0 ? y : r - x};
}
// (t / 2) cot(t / 2) for t = atan2(y, x): 1 - t^2 vinv for t^2 < 1 (where y may vanish), else
// (t / 2) num / den
__attribute__((always_inline)) inline double half_cot_lane(double t, double y, double x) {
  const double t2 = t * t, vinv = vinv_series_lane(t2);
  const HalfCotRatio q = half_cot_ratio_lane(y, x);
  return t2 < 1 ? 1 - t2 * vinv : 0.5 * t * q.num / (q.den != 0 ? q.den : 1.0);
}
// Does half_cot_lane serve angle t of sums (y, x) as they are: t in the series' range, or x and y
// where their squares neither overflow nor lose precision (NaN compares false)
__attribute__((always_inline)) inline bool half_cot_lane_ok(double t, double y, double x) {
  const double m = std::max(std::abs(x), std::abs(y));
  return t * t < 1 || (m >= 0x1p-480 && m <= 0x1p480);
}

// The log of n <= kCoeffBlock contiguous SO2 / SE2 matrices (n x 2 x 2 / n x 3 x 3) into
// theta in (-pi, pi] / (x, y, theta): theta = atan2_lane(X10 - X01, X00 + X11); for SE2 the
// translation part V^-1 t with V^-1 = [[A, t / 2], [-t / 2, A]], A = (t / 2) cot(t / 2) (the
// inverse of eq 52's V = [[a, -b], [b, a]]: a / (a^2 + b^2) and b / (a^2 + b^2)), by
// half_cot_lane from the same two sums the angle is taken from (an element that
// half_cot_lane_ok refuses scales them first).
// A matrix with a non-finite entry gives an all-NaN element, as the per-element loop does.
template <class T, bool kSE2>
__attribute__((always_inline)) inline void planar_log_block_impl(const T* X, T* v, int n) {
  constexpr int K = kSE2 ? 3 : 1, N = kSE2 ? 3 : 2, NN = N * N;
  const int np = padded_lanes(n);
  alignas(64) double ys[kCoeffBlock], xs[kCoeffBlock], tx[kCoeffBlock], ty[kCoeffBlock], out[K][kCoeffBlock];
  const uint64_t bad = nonfinite_elements(X, n, NN);
  for (int l = 0; l < n; ++l) {
    const T* x = X + l * NN;
    const double x00 = x[0], x01 = x[1], x10 = x[N], x11 = x[N + 1];
    ys[l] = x10 - x01, xs[l] = x00 + x11;
    if constexpr (kSE2) tx[l] = x[2], ty[l] = x[5];
  }
  for (int l = n; l < np; ++l) ys[l] = 0, xs[l] = 1, tx[l] = ty[l] = 0;
  int nspecial = 0;
#pragma omp simd reduction(+ : nspecial)
  for (int l = 0; l < np; ++l) {
    const double t = atan2_lane(ys[l], xs[l]);
    out[K - 1][l] = t;
    if constexpr (kSE2) {
      nspecial += half_cot_lane_ok(t, ys[l], xs[l]) ? 0 : 1;
      const double A = half_cot_lane(t, ys[l], xs[l]), h = 0.5 * t;
      out[0][l] = A * tx[l] + h * ty[l];
      out[1][l] = -h * tx[l] + A * ty[l];
    }
  }
  for (int l = 0; l < n; ++l)
    for (int k = 0; k < K; ++k) v[l * K + k] = static_cast<T>(out[k][l]);
  nan_fill(bad, v, n, K);
  if constexpr (kSE2)
    for (int l = 0; nspecial && l < n; ++l) {
      const double t = out[2][l];
      if (bad >> l & 1 || half_cot_lane_ok(t, ys[l], xs[l])) continue;
      const double m = std::max(std::abs(xs[l]), std::abs(ys[l]));
      const double A = half_cot_lane(t, ys[l] / m, xs[l] / m), h = 0.5 * t;
      v[l * K] = static_cast<T>(A * tx[l] + h * ty[l]);
      v[l * K + 1] = static_cast<T>(-h * tx[l] + A * ty[l]);
    }
}
}  // namespace torchlie
