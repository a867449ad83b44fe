#pragma once
// Lane math shared by the groups' block functions (groups/<group>/*_blocks.cpp): the argument
// reduction and polynomials of sin / cos and atan lane-wise, and the AVX2 helpers that move four
// elements between their storage layout and registers. Each includer compiles these for every
// instruction set through simd_dispatch (simd/dispatch.h).
// FP operations never trap here (default environment), so the compiler may evaluate both sides
// of a select: this is what lets the branch-free loops below if-convert and vectorise. It does not
// change any result.
#pragma GCC optimize("no-trapping-math")
#include "simd/dispatch.h"
#include "simd/nonfinite.h"

#include <algorithm>
#include <cmath>
#include <limits>

#if TORCHLIE_X86
#include <immintrin.h>
#endif

#include "core/series.h"

namespace torchlie {

// Lane loops run over padded_lanes(n) lanes, inputs padded (simd/dispatch.h); the output arrays
// are kCoeffBlock long. The AVX2 staging moves four elements at a time:
// pad4 is its count.
inline int pad4(int n) { return (n + 3) & ~3; }
inline const double* pad_lanes(const double* x, double* buf, int n) {
  if (n == padded_lanes(n)) return x;
  for (int l = 0; l < n; ++l) buf[l] = x[l];
  for (int l = n; l < padded_lanes(n); ++l) buf[l] = 0;
  return buf;
}


namespace {
// pi/2 in three parts of 33 + 33 + 53 bits (fdlibm's pio2_1, pio2_2, pio2_2t): k * P1 and
// k * P2 are exact for k < 2^20, so the reduced argument is accurate to ~1e-30 absolute.
constexpr double kTwoOverPi = 6.36619772367581382433e-01;
constexpr double kP1 = 1.57079632673412561417e+00;
constexpr double kP2 = 6.07710050630396597660e-11;
constexpr double kP3 = 2.02226624879595063154e-21;
// vinv series: (1 - (t/2) cot(t/2)) / t^2 = sum_j c_j t^(2j) (Bernoulli numbers, core/series.h)
constexpr double kVinv[11] = {1.0 / 12, 1.0 / 720, 1.0 / 30240, 1.0 / 1209600, 1.0 / 47900160,
                              5.284190138687493e-10, 1.3382536530684679e-11, 3.3896802963225827e-13,
                              8.586062056277845e-15, 2.174868698558062e-16, 5.5090028283602295e-18};
constexpr double kRoundMagic = 6755399441055744.0;  // 1.5 * 2^52: x + M - M rounds to an integer
constexpr double kMaxReduce = 1048576.0;            // 2^20
// Cephes sin.c coefficients, |r| <= pi/4
constexpr double S0 = 1.58962301576546568060e-10, S1 = -2.50507477628578072866e-8,
                 S2 = 2.75573136213857245213e-6, S3 = -1.98412698295895385996e-4,
                 S4 = 8.33333333332211858878e-3, S5 = -1.66666666666666307295e-1;
constexpr double C0 = -1.13585365213876817300e-11, C1 = 2.08757008419747316778e-9,
                 C2 = -2.75573141792967388112e-7, C3 = 2.48015872888517045348e-5,
                 C4 = -1.38888888888730564116e-3, C5 = 4.16666666666665929218e-2;
}  // namespace

// sin and cos of x lane-wise: the reduction and polynomials of rot_coeffs_block_impl (groups/so3/so3_lanes.h), for the
// full angle and either sign (exact reduction for |x| < 2^20 pi/2 = kMaxSinCos; the caller clamps
// other lanes and patches them). Returned by value, so that the calling loop still vectorises.
constexpr double kMaxSinCos = kMaxReduce * 1.5707963267948966;
struct SinCosLane {
  double s, c;
};
__attribute__((always_inline)) inline SinCosLane sincos_lane(double x) {
  const double kd = (x * kTwoOverPi + kRoundMagic) - kRoundMagic;
  const double r1 = x - kd * kP1, w = kd * kP2;
  const double r0 = r1 - w;
  const double t0 = ((r1 - r0) - w) - kd * kP3;
  // renormalise (TwoSum): kd * kP3 reaches 2e-15 for |kd| near 2^20, many ulps of r0, and the
  // polynomials below add the tail to first order only (sin(r + d) ~ sin r + d): 3.5 ulp at
  // |x| = 1.6e6 without this
  const double r = r0 + t0, bv = r - r0;
  const double tail = (r0 - (r - bv)) + (t0 - bv);
  const double z = r * r;
  const double sr = r + (r * z * (((((S0 * z + S1) * z + S2) * z + S3) * z + S4) * z + S5) + tail);
  const double cr = 1 - 0.5 * z + (z * z * (((((C0 * z + C1) * z + C2) * z + C3) * z + C4) * z + C5) - tail * r);
  const int q = static_cast<int>(kd) & 3;  // x = kd pi/2 + r: the quadrant (two's complement for kd < 0)
  const double sw = (q & 1) ? cr : sr, cw = (q & 1) ? sr : cr;
  return {(q & 2) ? -sw : sw, ((q + 1) & 2) ? -cw : cw};
}

namespace {
constexpr double kPi4 = 7.85398163397448309616e-01, kPi2 = 1.57079632679489661923e+00;
constexpr double kTanPi8 = 4.14213562373095048802e-01;
struct InvOdd {  // 1 / (2k + 1)
  double v[21];
  constexpr InvOdd() : v() {
    for (int k = 0; k < 21; ++k) v[k] = 1.0 / (2 * k + 1);
  }
};
constexpr InvOdd kInvOddTable{};
constexpr const double* kInvOdd = kInvOddTable.v;
}  // namespace

#if TORCHLIE_X86
// Four elements between storage and registers (one __m256d per entry, lane e = element e).
// Tangents (n x 6): a 6 x 4 transpose of 24 contiguous entries.
TORCHLIE_TARGET_AVX2 inline void load_tangents4(const double* v, __m256d* c) {
  const __m256d L0 = _mm256_loadu_pd(v), L1 = _mm256_loadu_pd(v + 4), L2 = _mm256_loadu_pd(v + 8),
                L3 = _mm256_loadu_pd(v + 12), L4 = _mm256_loadu_pd(v + 16), L5 = _mm256_loadu_pd(v + 20);
  const __m256d P0 = _mm256_permute2f128_pd(L0, L3, 0x20), Q0 = _mm256_permute2f128_pd(L1, L4, 0x31);
  const __m256d P1 = _mm256_permute2f128_pd(L0, L3, 0x31), Q1 = _mm256_permute2f128_pd(L2, L5, 0x20);
  const __m256d P2 = _mm256_permute2f128_pd(L1, L4, 0x20), Q2 = _mm256_permute2f128_pd(L2, L5, 0x31);
  c[0] = _mm256_unpacklo_pd(P0, Q0), c[1] = _mm256_unpackhi_pd(P0, Q0);
  c[2] = _mm256_unpacklo_pd(P1, Q1), c[3] = _mm256_unpackhi_pd(P1, Q1);
  c[4] = _mm256_unpacklo_pd(P2, Q2), c[5] = _mm256_unpackhi_pd(P2, Q2);
}
TORCHLIE_TARGET_AVX2 inline void load_tangents4(const float* v, __m256d* c) {
  // element e's entries 0..3 and 2..5 as two 4-float rows; two 4 x 4 transposes give the columns
  __m128 a0 = _mm_loadu_ps(v), a1 = _mm_loadu_ps(v + 6), a2 = _mm_loadu_ps(v + 12), a3 = _mm_loadu_ps(v + 18);
  __m128 b0 = _mm_loadu_ps(v + 2), b1 = _mm_loadu_ps(v + 8), b2 = _mm_loadu_ps(v + 14), b3 = _mm_loadu_ps(v + 20);
  _MM_TRANSPOSE4_PS(a0, a1, a2, a3);  // entries 0, 1, 2, 3
  _MM_TRANSPOSE4_PS(b0, b1, b2, b3);  // entries 2, 3, 4, 5
  c[0] = _mm256_cvtps_pd(a0), c[1] = _mm256_cvtps_pd(a1), c[2] = _mm256_cvtps_pd(a2);
  c[3] = _mm256_cvtps_pd(a3), c[4] = _mm256_cvtps_pd(b2), c[5] = _mm256_cvtps_pd(b3);
}
TORCHLIE_TARGET_AVX2 inline void store_tangents4(const __m256d* c, double* v) {
  const __m256d P0 = _mm256_unpacklo_pd(c[0], c[1]), Q0 = _mm256_unpackhi_pd(c[0], c[1]);
  const __m256d P1 = _mm256_unpacklo_pd(c[2], c[3]), Q1 = _mm256_unpackhi_pd(c[2], c[3]);
  const __m256d P2 = _mm256_unpacklo_pd(c[4], c[5]), Q2 = _mm256_unpackhi_pd(c[4], c[5]);
  _mm256_storeu_pd(v + 0, _mm256_permute2f128_pd(P0, P1, 0x20));
  _mm256_storeu_pd(v + 4, _mm256_permute2f128_pd(P2, Q0, 0x20));
  _mm256_storeu_pd(v + 8, _mm256_permute2f128_pd(Q1, Q2, 0x20));
  _mm256_storeu_pd(v + 12, _mm256_permute2f128_pd(P0, P1, 0x31));
  _mm256_storeu_pd(v + 16, _mm256_permute2f128_pd(P2, Q0, 0x31));
  _mm256_storeu_pd(v + 20, _mm256_permute2f128_pd(Q1, Q2, 0x31));
}
TORCHLIE_TARGET_AVX2 inline void store_tangents4(const __m256d* c, float* v) {
  __m128 a0 = _mm256_cvtpd_ps(c[0]), a1 = _mm256_cvtpd_ps(c[1]), a2 = _mm256_cvtpd_ps(c[2]), a3 = _mm256_cvtpd_ps(c[3]);
  __m128 b0 = _mm256_cvtpd_ps(c[4]), b1 = _mm256_cvtpd_ps(c[5]), b2 = _mm_setzero_ps(), b3 = _mm_setzero_ps();
  _MM_TRANSPOSE4_PS(a0, a1, a2, a3);  // element e: entries 0..3
  _MM_TRANSPOSE4_PS(b0, b1, b2, b3);  // element e: entries 4, 5, -, -
  const __m128 a[4] = {a0, a1, a2, a3}, b[4] = {b0, b1, b2, b3};
  for (int e = 0; e < 4; ++e) {
    _mm_storeu_ps(v + 6 * e, a[e]);
    _mm_storel_pi(reinterpret_cast<__m64*>(v + 6 * e + 4), b[e]);
  }
}
// 4 x 4 matrices: row[e][i] = row i of element e
TORCHLIE_TARGET_AVX2 inline void load_rows4(const double* X, __m256d (*row)[4]) {
  for (int e = 0; e < 4; ++e)
    for (int i = 0; i < 4; ++i) row[e][i] = _mm256_loadu_pd(X + e * 16 + 4 * i);
}
TORCHLIE_TARGET_AVX2 inline void load_rows4(const float* X, __m256d (*row)[4]) {
  for (int e = 0; e < 4; ++e)
    for (int i = 0; i < 4; ++i) row[e][i] = _mm256_cvtps_pd(_mm_loadu_ps(X + e * 16 + 4 * i));
}
// the 4 x 4 transpose: (row i of elements 0..3) <-> (entries (i, 0..3) across the elements)
TORCHLIE_TARGET_AVX2 inline void transpose4(const __m256d* in, __m256d* out) {
  const __m256d T0 = _mm256_unpacklo_pd(in[0], in[1]), T1 = _mm256_unpackhi_pd(in[0], in[1]);
  const __m256d T2 = _mm256_unpacklo_pd(in[2], in[3]), T3 = _mm256_unpackhi_pd(in[2], in[3]);
  out[0] = _mm256_permute2f128_pd(T0, T2, 0x20), out[1] = _mm256_permute2f128_pd(T1, T3, 0x20);
  out[2] = _mm256_permute2f128_pd(T0, T2, 0x31), out[3] = _mm256_permute2f128_pd(T1, T3, 0x31);
}
TORCHLIE_TARGET_AVX2 inline void store_row4(const __m256d& r, double* X) { _mm256_storeu_pd(X, r); }
TORCHLIE_TARGET_AVX2 inline void store_row4(const __m256d& r, float* X) {
  _mm_storeu_ps(X, _mm256_cvtpd_ps(r));
}
// element-wise: does any of the given 4-entry rows of one element hold a non-finite value
TORCHLIE_TARGET_AVX2 inline bool any_nonfinite(const __m256d* r, int m) {
  const __m256d z = _mm256_setzero_pd();
  __m256d q = z;
  for (int i = 0; i < m; ++i) q = q + r[i] * z;
  return _mm256_movemask_pd(_mm256_cmp_pd(q, q, _CMP_UNORD_Q)) != 0;
}
// four elements at a time between storage and the staging buffers, by register transposes
template <class T>
TORCHLIE_TARGET_AVX2 inline void stage_tangents4(double (*dst)[kCoeffBlock], int l, const T* v,
                                                               uint64_t& bad) {
  __m256d c[6];
  load_tangents4(v, c);
  const __m256d z = _mm256_setzero_pd();
  const __m256d q = (c[0] * z + c[1] * z) + (c[2] * z + c[3] * z) + (c[4] * z + c[5] * z);
  bad |= static_cast<uint64_t>(_mm256_movemask_pd(_mm256_cmp_pd(q, q, _CMP_UNORD_Q))) << l;
  for (int k = 0; k < 6; ++k) _mm256_store_pd(&dst[k][l], c[k]);
}
// rows 0..2 of four 4 x 4 matrices -> entries (i, 0..2) into R3x3 and (i, 3) into col3
template <class T>
TORCHLIE_TARGET_AVX2 inline void stage_matrices4(double (*R3)[kCoeffBlock], double (*col3)[kCoeffBlock],
                                                               int l, const T* X, uint64_t& bad) {
  __m256d row[4][4];
  load_rows4(X, row);
  for (int e = 0; e < 4; ++e)
    if (any_nonfinite(row[e], 4)) bad |= uint64_t{1} << (l + e);
  for (int i = 0; i < 3; ++i) {
    const __m256d in[4] = {row[0][i], row[1][i], row[2][i], row[3][i]};
    __m256d o[4];
    transpose4(in, o);
    _mm256_store_pd(&R3[3 * i][l], o[0]);
    _mm256_store_pd(&R3[3 * i + 1][l], o[1]);
    _mm256_store_pd(&R3[3 * i + 2][l], o[2]);
    _mm256_store_pd(&col3[i][l], o[3]);
  }
}

#endif

}  // namespace torchlie
