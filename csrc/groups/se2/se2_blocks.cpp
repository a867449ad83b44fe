// SE2's block functions (declared in groups/se2/se2.h): the exp and log lanes of SO2
// (groups/so2/so2_lanes.h) with the translation, and the exp and log backward, compiled for every instruction set through simd_dispatch.
#include "groups/so2/so2_lanes.h"

namespace torchlie {

namespace {

// a = (t/2) cot(t/2) and alpha = (a - 1) / t = -t vinv for t = atan2(y, x), from the sums y, x
// themselves: vinv's series below t^2 = 1, else alpha = (t num / 2 - den) / (t den) and a = 1 +
// t alpha with cot(t/2) = num / den (half_cot_ratio_lane, groups/so2/so2_lanes.h), one division
struct HalfCotAlpha {
  double a, alpha;
};
__attribute__((always_inline)) inline HalfCotAlpha half_cot_alpha_lane(double t, double y, double x) {
  const double t2 = t * t, vinv = vinv_series_lane(t2);
  const HalfCotRatio q = half_cot_ratio_lane(y, x);
  const double td = t * q.den, alpha = (0.5 * t * q.num - q.den) / (td != 0 ? td : 1.0);
  return t2 < 1 ? HalfCotAlpha{1 - t2 * vinv, -t * vinv} : HalfCotAlpha{1 + t * alpha, alpha};
}
// Does a lane of se2_log_backward_impl take the vector path: |t| < 2^20 pi/2 and sums that
// half_cot_lane serves (NaN compares false); the others take Generic<SE2>::log_backward
__attribute__((always_inline)) inline bool se2_log_backward_lane_ok(double t, double y, double x) {
  return std::abs(t) < kMaxSinCos && half_cot_lane_ok(t, y, x);
}
// The exp backward of n <= kCoeffBlock contiguous elements, Generic<SE2>::exp_backward lane-wise:
// gv = jr(v)^T gamma, gamma_i = <G_i, X^T g>, jr(v) = jl(-v) = [[A, tB, tCx - By], [-tB, A,
// Bx + tCy], [0, 0, 1]] (A, B, C = trig1, trig2, trig3 of t). A non-finite entry of v, X or g gives
// an all-NaN element (as the per-element loop); |t| >= 2^20 pi/2 takes the per-element formula.
template <class T, class Stg>
__attribute__((always_inline)) inline void se2_exp_backward_impl(const T* v, const T* X, const T* g, T* gv, int n) {
  const int np = padded_lanes(n);
  alignas(64) double vs[3][kCoeffBlock], xs[9][kCoeffBlock], gs[9][kCoeffBlock], out[3][kCoeffBlock];
  const uint64_t bad = nonfinite_elements(v, n, 3) | nonfinite_elements(X, n, 9) | nonfinite_elements(g, n, 9);
  for (int l = 0; l < n; ++l)
    for (int k = 0; k < 3; ++k) vs[k][l] = v[3 * l + k];
  stage_elements<Stg, 9>(xs, n, X);
  stage_elements<Stg, 9>(gs, n, g);
  for (int l = n; l < np; ++l) {
    for (int k = 0; k < 3; ++k) vs[k][l] = 0;
    for (int e = 0; e < 9; ++e) xs[e][l] = gs[e][l] = 0;
  }
  int nhuge = 0;
#pragma omp simd reduction(+ : nhuge)
  for (int l = 0; l < np; ++l) {
    nhuge += std::abs(vs[2][l]) < kMaxSinCos ? 0 : 1;  // (NaN compares false)
    const PlanarGamma gm = planar_gamma_lane<false>(xs, gs, l);
    const double g0 = gm.g0, g1 = gm.g1, g2 = gm.g2;
    const double t = std::abs(vs[2][l]) < kMaxSinCos ? vs[2][l] : 0.0;
    const SinCosLane sc = sincos_lane(t);
    const auto [A, tB, B, C] = se2_coeffs_lane(t, sc.s, sc.c);
    const double x = vs[0][l], y = vs[1][l], tC = t * C;
    out[0][l] = A * g0 - tB * g1;
    out[1][l] = tB * g0 + A * g1;
    out[2][l] = (tC * x - B * y) * g0 + (B * x + tC * y) * g1 + g2;
  }
  for (int l = 0; l < n; ++l)
    for (int k = 0; k < 3; ++k) gv[3 * l + k] = static_cast<T>(out[k][l]);
  nan_fill(bad, gv, n, 3);
  for (int l = 0; nhuge && l < n; ++l)
    if (!(bad >> l & 1) && !(std::abs(vs[2][l]) < kMaxSinCos)) {
      real vb[3], Xb[9], gb[9], o[3];
      for (int k = 0; k < 3; ++k) vb[k] = vs[k][l];
      for (int e = 0; e < 9; ++e) Xb[e] = xs[e][l], gb[e] = gs[e][l];
      Generic<SE2>::exp_backward(vb, Xb, gb, o);
      for (int k = 0; k < 3; ++k) gv[3 * l + k] = static_cast<T>(o[k]);
    }
}

// The log backward of n <= kCoeffBlock contiguous elements, Generic<SE2>::log_backward lane-wise:
// gX = X^-T vee_star(jr_inv(v)^T gv). The inverse of jr(v) above in closed form is
// jr_inv(v) = [[a, -t/2, y/2 - alpha x], [t/2, a, -x/2 - alpha y], [0, 0, 1]] with a = (t/2)
// cot(t/2) and alpha = (a - 1) / t (the rotation block [[A, tB], [-tB, A]]^-1 has A / (A^2 +
// (tB)^2) = a and tB / (A^2 + (tB)^2) = t/2; its product with the last column of jr reduces to
// those entries), a and alpha from X's rotation sums as the log takes t from them
// (half_cot_alpha_lane): no sine or cosine. A non-finite entry of X, v or gv gives an all-NaN
// element; |t| >= 2^20 pi/2, or rotation sums that half_cot_lane_ok refuses, take the per-element
// formula.
template <class T, class Stg>
__attribute__((always_inline)) inline void se2_log_backward_impl(const T* X, const T* v, const T* gv, T* gX, int n) {
  const int np = padded_lanes(n);
  alignas(64) double vs[3][kCoeffBlock], xs[9][kCoeffBlock], gs[3][kCoeffBlock], out[9][kCoeffBlock];
  const uint64_t bad = nonfinite_elements(X, n, 9) | nonfinite_elements(v, n, 3) | nonfinite_elements(gv, n, 3);
  for (int l = 0; l < n; ++l)
    for (int k = 0; k < 3; ++k) vs[k][l] = v[3 * l + k], gs[k][l] = gv[3 * l + k];
  stage_elements<Stg, 9>(xs, n, X);  // (rows 0, 1 of X are read)
  for (int l = n; l < np; ++l) {
    for (int k = 0; k < 3; ++k) vs[k][l] = gs[k][l] = 0;
    for (int e = 0; e < 9; ++e) xs[e][l] = (e % 4 == 0);
  }
  int nspecial = 0;
#pragma omp simd reduction(+ : nspecial)
  for (int l = 0; l < np; ++l) {
    const double ys = xs[3][l] - xs[1][l], xc = xs[0][l] + xs[4][l];
    nspecial += se2_log_backward_lane_ok(vs[2][l], ys, xc) ? 0 : 1;
    const double t = std::abs(vs[2][l]) < kMaxSinCos ? vs[2][l] : 0.0;
    const HalfCotAlpha k = half_cot_alpha_lane(t, ys, xc);
    const double x = vs[0][l], y = vs[1][l], a = k.a, b = 0.5 * t, al = k.alpha;
    const double q0 = 0.5 * y - al * x, q1 = -0.5 * x - al * y;
    const double g0 = gs[0][l], g1 = gs[1][l];
    const double w0 = a * g0 + b * g1, w1 = -b * g0 + a * g1, h = 0.5 * (q0 * g0 + q1 * g1 + gs[2][l]);
    planar_log_backward_store<false>(xs, 1.0, w0, w1, h, 0.0, out, l);  // gX = X^-T vee_star(w)
  }
  for (int l = 0; l < n; ++l)
#pragma GCC unroll 9
    for (int e = 0; e < 9; ++e) gX[9 * l + e] = static_cast<T>(out[e][l]);
  nan_fill(bad, gX, n, 9);
  for (int l = 0; nspecial && l < n; ++l)
    if (!(bad >> l & 1) && !se2_log_backward_lane_ok(vs[2][l], xs[3][l] - xs[1][l], xs[0][l] + xs[4][l])) {
      real Xb[9], vb[3], gb[3], o[9];
      for (int e = 0; e < 9; ++e) Xb[e] = X[9 * l + e];
      for (int k = 0; k < 3; ++k) vb[k] = vs[k][l], gb[k] = gs[k][l];
      Generic<SE2>::log_backward(Xb, vb, gb, o);
      for (int e = 0; e < 9; ++e) gX[9 * l + e] = static_cast<T>(o[e]);
    }
}

template <class T>
TORCHLIE_LANE_BODY(Se2ExpBackwardLanes, (const T* v, const T* X, const T* g, T* gv, int n),
                   se2_exp_backward_impl<T, Staging>(v, X, g, gv, n));
template <class T>
TORCHLIE_LANE_BODY(Se2LogBackwardLanes, (const T* X, const T* v, const T* gv, T* gX, int n),
                   se2_log_backward_impl<T, Staging>(X, v, gv, gX, n));
template <class T>
TORCHLIE_LANE_BODY(Se2ExpLanes, (const T* v, T* X, int n), planar_exp_block_impl<T, true, Staging>(v, X, n));
template <class T>
TORCHLIE_LANE_BODY(Se2LogLanes, (const T* X, T* v, int n), planar_log_block_impl<T, true>(X, v, n));
}  // namespace

void se2_exp_block(const double* v, double* X, int n) { simd_dispatch<Se2ExpLanes<double>>(v, X, n); }
void se2_exp_block(const float* v, float* X, int n) { simd_dispatch_float32<Se2ExpLanes<float>>(v, X, n); }
void se2_exp_backward_block(const double* v, const double* X, const double* g, double* gv, int n) {
  simd_dispatch<Se2ExpBackwardLanes<double>>(v, X, g, gv, n);
}
void se2_exp_backward_block(const float* v, const float* X, const float* g, float* gv, int n) {
  simd_dispatch_float32<Se2ExpBackwardLanes<float>>(v, X, g, gv, n);
}
void se2_log_backward_block(const double* X, const double* v, const double* gv, double* gX, int n) {
  simd_dispatch<Se2LogBackwardLanes<double>>(X, v, gv, gX, n);
}
void se2_log_backward_block(const float* X, const float* v, const float* gv, float* gX, int n) {
  simd_dispatch_float32<Se2LogBackwardLanes<float>>(X, v, gv, gX, n);
}
void se2_log_block(const double* X, double* v, int n) { simd_dispatch<Se2LogLanes<double>>(X, v, n); }
void se2_log_block(const float* X, float* v, int n) { simd_dispatch_float32<Se2LogLanes<float>>(X, v, n); }

}  // namespace torchlie
