#pragma once
// Lane math shared by the groups' block functions (groups/<group>/*_blocks.cpp): the argument
// reduction and polynomials of sin / cos and atan lane-wise, and the staging that moves four
// elements between their storage layout and vector registers. Each includer compiles these for
// every instruction set through simd_dispatch (simd/dispatch.h).
// FP operations never trap here (default environment), so the compiler may evaluate both sides
// of a select: this is what lets the branch-free loops below if-convert and vectorise. It does not
// change any result.
#pragma GCC optimize("no-trapping-math")
#include "simd/dispatch.h"
#include "simd/nonfinite.h"

#include <algorithm>
#include <bit>
#include <cmath>
#include <limits>

#if TORCHLIE_X86
#include <immintrin.h>
#endif

#include "core/series.h"

namespace torchlie {

// Lane loops run over padded_lanes(n) lanes, inputs padded (simd/dispatch.h); the output arrays
// are kCoeffBlock long. The staging below moves four elements at a time: pad4 is its count.
inline int pad4(int n) { return (n + 3) & ~3; }

// an element with a non-finite input (bit l of bad) gets an all-NaN output
template <class T>
__attribute__((always_inline)) inline void nan_fill(uint64_t bad, T* out, int n, int m) {
  if (bad)
    for (int l = 0; l < n; ++l)
      if (bad >> l & 1)
        for (int k = 0; k < m; ++k) out[l * m + k] = std::numeric_limits<T>::quiet_NaN();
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
struct InvOdd {  // 1 / (2k + 1): the atanh series of log_lane
  double v[12];
  constexpr InvOdd() : v() {
    for (int k = 0; k < 12; ++k) v[k] = 1.0 / (2 * k + 1);
  }
};
constexpr InvOdd kInvOddTable{};
constexpr const double* kInvOdd = kInvOddTable.v;
// atan(z) = z P(z^2) for |z| <= tan(pi/8): P of degree 12, minimax in relative error on
// [0, tan^2(pi/8)] (Remez, 60-digit mpmath); with the coefficients rounded to double, |P - atan(z)/z|
// <= 1.8e-18 there, against 3e-18 for the 21 terms of the Taylor series sum (-u)^k / (2k + 1)
constexpr double kAtanPoly[13] = {
    1.0,
    -0.33333333333333326,
    0.19999999999997164,
    -0.14285714285345977,
    0.11111111086234791,
    -0.09090908089243596,
    0.07692281734014912,
    -0.06666214020896226,
    0.058769147610624684,
    -0.05217804287059713,
    0.045013995233727434,
    -0.0334299490527468,
    0.01515465377610028,
};
// P(u) as Pe(u^2) + u Po(u^2): two independent Horner chains of half the length (the lane loops
// are latency-bound otherwise)
__attribute__((always_inline)) inline double atan_poly(double u) {
  const double u2 = u * u;
  double Pe = 0, Po = 0;
#pragma GCC unroll 7
  for (int k = 6; k >= 0; --k) Pe = kAtanPoly[2 * k] + u2 * Pe;
#pragma GCC unroll 6
  for (int k = 5; k >= 0; --k) Po = kAtanPoly[2 * k + 1] + u2 * Po;
  return Pe + u * Po;
}
}  // namespace

// e^x lane-wise for |x| <= kMaxExpLane (the caller patches other lanes): x = n ln 2 + r by
// Cody-Waite (ln 2 in two parts, fdlibm's ln2_hi / ln2_lo; n ln2_hi is exact for |n| < 2^21),
// |r| <= ln 2 / 2, e^r by its Taylor polynomial of degree 13 (first omitted term 4.6e-18
// relative), times 2^n built from the exponent bits (n + 1023 stays within the normal range):
// within 1 ulp of std::exp (4e6 samples over [-700, 700] and |x| < 1). Integer work on 64-bit
// lanes only (AVX2 has no double <-> int64 conversion): n is read from the low bits of
// n + 1.5 * 2^52.
constexpr double kMaxExpLane = 700.0;
__attribute__((always_inline)) inline double exp_lane(double x) {
  constexpr double kInvLn2 = 1.44269504088896338700e+00, kLn2Hi = 6.93147180369123816490e-01,
                   kLn2Lo = 1.90821492927058770002e-10;
  const double shifted = x * kInvLn2 + kRoundMagic, kd = shifted - kRoundMagic;
  const double r = (x - kd * kLn2Hi) - kd * kLn2Lo;
  double p = kInvFactorial.v[13];
#pragma GCC unroll 13
  for (int k = 12; k >= 0; --k) p = kInvFactorial.v[k] + r * p;
  const uint64_t n_bits = std::bit_cast<uint64_t>(shifted) - std::bit_cast<uint64_t>(kRoundMagic);
  return p * std::bit_cast<double>((n_bits + 1023) << 52);
}

// log(y) lane-wise for a positive normal y (the caller patches other lanes): y = m 2^e with
// m in [sqrt(1/2), sqrt(2)), log m = 2 atanh(s) = 2 (s + s^3/3 + ...), s = (m - 1)/(m + 1)
// (|s| <= 0.172: 12 terms leave < 2e-18 relative; m - 1 is exact), plus e ln 2 in the two parts
// of exp_lane: within 3 ulp of std::log (4e6 samples over [e^-700, e^700] and 1 +- 1e-3; the
// sum e ln 2 + log m cancels where e = -1 and m is near sqrt(2)). e is read as a double from the
// exponent bits OR-ed into 2^52.
__attribute__((always_inline)) inline double log_lane(double y) {
  constexpr double kLn2Hi = 6.93147180369123816490e-01, kLn2Lo = 1.90821492927058770002e-10;
  constexpr double kSqrt2 = 1.41421356237309504880;
  const uint64_t bits = std::bit_cast<uint64_t>(y);
  const double m1 = std::bit_cast<double>((bits & 0x000fffffffffffffull) | 0x3ff0000000000000ull);  // [1, 2)
  const double e1 = std::bit_cast<double>((bits >> 52) | 0x4330000000000000ull) - (4503599627370496.0 + 1023);
  const bool big = m1 >= kSqrt2;
  const double m = big ? 0.5 * m1 : m1, e = big ? e1 + 1 : e1;
  const double s = (m - 1) / (m + 1), z = s * s;
  double P = 0;
#pragma GCC unroll 12
  for (int k = 11; k >= 0; --k) P = kInvOdd[k] + z * P;
  return e * kLn2Hi + (e * kLn2Lo + 2 * s * P);
}

// Four elements at a time between storage and the structure-of-arrays staging buffers of the
// lane bodies (SE3's, groups/se3/se3_blocks.cpp, and the 4 x 4 action, core/action_lanes.h), in
// two sets of the same functions, passed to the bodies as a template parameter: StagingAvx2 (the
// AVX2 and AVX-512 instances) moves them through registers by transposes, one Lane4 per entry
// (lane e = element e), and lets a body keep its arithmetic in Lane4 registers (kTransposes);
// StagingPortable (the baseline instance and other architectures) copies element by element. Lane4 is GCC's generic vector of four doubles, the
// type of __m256d. Either set only moves values: the staged entries are the stored ones (float
// widened exactly), and a body's results are rounded once on the way back.
typedef double Lane4 __attribute__((vector_size(32)));

// The register-transpose set builds these from its primitives (load4, store4, load_tangents4,
// store_tangents4, load_rows4, transpose4, nan_lanes); load_points4 / store_points4 (four
// 3-vectors) exist in it only, for the bodies' kTransposes branches (core/action_lanes.h).
template <class S>
struct StagingByTransposes {
  static constexpr bool kTransposes = true;  // the bodies may stage whole rows through registers
  // four tangents from the staging buffers rows[k][l..l+3] into storage
  template <class T>
  __attribute__((always_inline)) static inline void unstage_tangents4(const double* const* rows, int l, T* v) {
    Lane4 c[6];
    for (int k = 0; k < 6; ++k) c[k] = S::load4(rows[k] + l);
    S::store_tangents4(c, v);
  }
  // four elements of M >= 4 contiguous entries (element e at Y + M e) to and from one Lane4 per
  // entry (lane e = element e): 4 x 4 transposes of entries j .. j + 3, the last group at M - 4
  // (overlapping the one before it where 4 does not divide M; the overlapping entries are loaded /
  // stored twice, with equal values)
  template <int M, class T>
  __attribute__((always_inline)) static inline void load_elements4(const T* Y, Lane4* y) {
    for (int j0 = 0; j0 < M; j0 += 4) {
      const int j = j0 + 4 <= M ? j0 : M - 4;
      const Lane4 in[4] = {S::load4(Y + j), S::load4(Y + M + j), S::load4(Y + 2 * M + j), S::load4(Y + 3 * M + j)};
      S::transpose4(in, y + j);
    }
  }
  template <int M, class T>
  __attribute__((always_inline)) static inline void store_elements4(const Lane4* y, T* Y) {
    for (int j0 = 0; j0 < M; j0 += 4) {
      const int j = j0 + 4 <= M ? j0 : M - 4;
      Lane4 o[4];
      S::transpose4(y + j, o);
      for (int e = 0; e < 4; ++e) S::store4(o[e], Y + M * e + j);
    }
  }
  // element-wise: does any of the given 4-entry rows of one element hold a non-finite value
  __attribute__((always_inline)) static inline bool any_nonfinite(const Lane4* r, int m) {
    Lane4 q = {};
    for (int i = 0; i < m; ++i) q = q + r[i] * 0.0;
    return S::nan_lanes(q) != 0;
  }
  // four tangents from storage into the staging buffers dst[k][l..l+3]; bit l + e of bad: element
  // e has a non-finite entry
  template <class T>
  __attribute__((always_inline)) static inline void stage_tangents4(double (*dst)[kCoeffBlock], int l, const T* v,
                                                                    uint64_t& bad) {
    Lane4 c[6];
    S::load_tangents4(v, c);
    const Lane4 q = (c[0] * 0.0 + c[1] * 0.0) + (c[2] * 0.0 + c[3] * 0.0) + (c[4] * 0.0 + c[5] * 0.0);
    bad |= S::nan_lanes(q) << l;
    for (int k = 0; k < 6; ++k) S::store4(c[k], &dst[k][l]);
  }
  // rows 0..2 of four 4 x 4 matrices -> entries (i, 0..2) into R3x3 and (i, 3) into col3
  template <class T>
  __attribute__((always_inline)) static inline void stage_matrices4(double (*R3)[kCoeffBlock],
                                                                    double (*col3)[kCoeffBlock], int l, const T* X,
                                                                    uint64_t& bad) {
    Lane4 row[4][4];
    S::load_rows4(X, row);
    for (int e = 0; e < 4; ++e)
      if (any_nonfinite(row[e], 4)) bad |= uint64_t{1} << (l + e);
    for (int i = 0; i < 3; ++i) {
      const Lane4 in[4] = {row[0][i], row[1][i], row[2][i], row[3][i]};
      Lane4 o[4];
      S::transpose4(in, o);
      S::store4(o[0], &R3[3 * i][l]);
      S::store4(o[1], &R3[3 * i + 1][l]);
      S::store4(o[2], &R3[3 * i + 2][l]);
      S::store4(o[3], &col3[i][l]);
    }
  }
};

// Element by element (the baseline instance and other architectures): plain copies between
// storage and the staging buffers, which the lane loops then run over (one element per lane).
struct StagingPortable {
  static constexpr bool kTransposes = false;
  template <class T>
  __attribute__((always_inline)) static inline void stage_tangents4(double (*dst)[kCoeffBlock], int l, const T* v,
                                                                    uint64_t& bad) {
    for (int e = 0; e < 4; ++e) {
      double z = 0;
      for (int k = 0; k < 6; ++k) z += static_cast<double>(v[6 * e + k]) * 0, dst[k][l + e] = v[6 * e + k];
      if (z != z) bad |= uint64_t{1} << (l + e);
    }
  }
  template <class T>
  __attribute__((always_inline)) static inline void stage_matrices4(double (*R3)[kCoeffBlock],
                                                                    double (*col3)[kCoeffBlock], int l, const T* X,
                                                                    uint64_t& bad) {
    for (int e = 0; e < 4; ++e) {
      const T* Xe = X + 16 * e;
      double z = 0;
      for (int k = 0; k < 16; ++k) z += static_cast<double>(Xe[k]) * 0;
      if (z != z) bad |= uint64_t{1} << (l + e);
      for (int i = 0; i < 3; ++i) {
        for (int j = 0; j < 3; ++j) R3[3 * i + j][l + e] = Xe[4 * i + j];
        col3[i][l + e] = Xe[4 * i + 3];
      }
    }
  }
  template <class T>
  __attribute__((always_inline)) static inline void unstage_tangents4(const double* const* rows, int l, T* v) {
    for (int e = 0; e < 4; ++e)
      for (int k = 0; k < 6; ++k) v[6 * e + k] = static_cast<T>(rows[k][l + e]);
  }
};

#if TORCHLIE_X86
struct StagingAvx2 : StagingByTransposes<StagingAvx2> {
  TORCHLIE_TARGET_AVX2 static inline Lane4 load4(const double* p) { return _mm256_loadu_pd(p); }
  TORCHLIE_TARGET_AVX2 static inline Lane4 load4(const float* p) { return _mm256_cvtps_pd(_mm_loadu_ps(p)); }
  TORCHLIE_TARGET_AVX2 static inline void store4(const Lane4& r, double* p) { _mm256_storeu_pd(p, r); }
  TORCHLIE_TARGET_AVX2 static inline void store4(const Lane4& r, float* p) { _mm_storeu_ps(p, _mm256_cvtpd_ps(r)); }
  TORCHLIE_TARGET_AVX2 static inline uint64_t nan_lanes(const Lane4& q) {
    return static_cast<uint64_t>(_mm256_movemask_pd(_mm256_cmp_pd(q, q, _CMP_UNORD_Q)));
  }
  TORCHLIE_TARGET_AVX2 static inline void load_tangents4(const double* v, Lane4* c) {
    const __m256d L0 = _mm256_loadu_pd(v), L1 = _mm256_loadu_pd(v + 4), L2 = _mm256_loadu_pd(v + 8),
                  L3 = _mm256_loadu_pd(v + 12), L4 = _mm256_loadu_pd(v + 16), L5 = _mm256_loadu_pd(v + 20);
    const __m256d P0 = _mm256_permute2f128_pd(L0, L3, 0x20), Q0 = _mm256_permute2f128_pd(L1, L4, 0x31);
    const __m256d P1 = _mm256_permute2f128_pd(L0, L3, 0x31), Q1 = _mm256_permute2f128_pd(L2, L5, 0x20);
    const __m256d P2 = _mm256_permute2f128_pd(L1, L4, 0x20), Q2 = _mm256_permute2f128_pd(L2, L5, 0x31);
    c[0] = _mm256_unpacklo_pd(P0, Q0), c[1] = _mm256_unpackhi_pd(P0, Q0);
    c[2] = _mm256_unpacklo_pd(P1, Q1), c[3] = _mm256_unpackhi_pd(P1, Q1);
    c[4] = _mm256_unpacklo_pd(P2, Q2), c[5] = _mm256_unpackhi_pd(P2, Q2);
  }
  TORCHLIE_TARGET_AVX2 static inline void load_tangents4(const float* v, Lane4* c) {
    __m128 a0 = _mm_loadu_ps(v), a1 = _mm_loadu_ps(v + 6), a2 = _mm_loadu_ps(v + 12), a3 = _mm_loadu_ps(v + 18);
    __m128 b0 = _mm_loadu_ps(v + 2), b1 = _mm_loadu_ps(v + 8), b2 = _mm_loadu_ps(v + 14), b3 = _mm_loadu_ps(v + 20);
    _MM_TRANSPOSE4_PS(a0, a1, a2, a3);  // entries 0, 1, 2, 3
    _MM_TRANSPOSE4_PS(b0, b1, b2, b3);  // entries 2, 3, 4, 5
    c[0] = _mm256_cvtps_pd(a0), c[1] = _mm256_cvtps_pd(a1), c[2] = _mm256_cvtps_pd(a2);
    c[3] = _mm256_cvtps_pd(a3), c[4] = _mm256_cvtps_pd(b2), c[5] = _mm256_cvtps_pd(b3);
  }
  TORCHLIE_TARGET_AVX2 static inline void store_tangents4(const Lane4* c, double* v) {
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
  TORCHLIE_TARGET_AVX2 static inline void store_tangents4(const Lane4* c, float* v) {
    __m128 a0 = _mm256_cvtpd_ps(c[0]), a1 = _mm256_cvtpd_ps(c[1]), a2 = _mm256_cvtpd_ps(c[2]),
           a3 = _mm256_cvtpd_ps(c[3]);
    __m128 b0 = _mm256_cvtpd_ps(c[4]), b1 = _mm256_cvtpd_ps(c[5]), b2 = _mm_setzero_ps(), b3 = _mm_setzero_ps();
    _MM_TRANSPOSE4_PS(a0, a1, a2, a3);  // element e: entries 0..3
    _MM_TRANSPOSE4_PS(b0, b1, b2, b3);  // element e: entries 4, 5, -, -
    const __m128 a[4] = {a0, a1, a2, a3}, b[4] = {b0, b1, b2, b3};
    for (int e = 0; e < 4; ++e) {
      _mm_storeu_ps(v + 6 * e, a[e]);
      _mm_storel_pi(reinterpret_cast<__m64*>(v + 6 * e + 4), b[e]);
    }
  }
  // four 3-vectors (12 contiguous entries) to and from one Lane4 per coordinate: three loads /
  // stores and blends, the lanes permuted so that the blends line up (each permutation is its own
  // inverse): a = [x0 y0 z0 x1], b = [y1 z1 x2 y2], c = [z2 x3 y3 z3]
  TORCHLIE_TARGET_AVX2 static inline void load_points4(const float* p, Lane4* c) {
    const __m128 a = _mm_loadu_ps(p), b = _mm_loadu_ps(p + 4), d = _mm_loadu_ps(p + 8);
    const __m128 x = _mm_blend_ps(_mm_blend_ps(a, b, 0b0100), d, 0b0010);  // x0 x3 x2 x1
    const __m128 y = _mm_blend_ps(_mm_blend_ps(a, b, 0b1001), d, 0b0100);  // y1 y0 y3 y2
    const __m128 z = _mm_blend_ps(_mm_blend_ps(a, b, 0b0010), d, 0b1001);  // z2 z1 z0 z3
    c[0] = _mm256_cvtps_pd(_mm_permute_ps(x, _MM_SHUFFLE(1, 2, 3, 0)));
    c[1] = _mm256_cvtps_pd(_mm_permute_ps(y, _MM_SHUFFLE(2, 3, 0, 1)));
    c[2] = _mm256_cvtps_pd(_mm_permute_ps(z, _MM_SHUFFLE(3, 0, 1, 2)));
  }
  TORCHLIE_TARGET_AVX2 static inline void load_points4(const double* p, Lane4* c) {
    const __m256d a = _mm256_loadu_pd(p), b = _mm256_loadu_pd(p + 4), d = _mm256_loadu_pd(p + 8);
    const __m256d x = _mm256_blend_pd(_mm256_blend_pd(a, b, 0b0100), d, 0b0010);
    const __m256d y = _mm256_blend_pd(_mm256_blend_pd(a, b, 0b1001), d, 0b0100);
    const __m256d z = _mm256_blend_pd(_mm256_blend_pd(a, b, 0b0010), d, 0b1001);
    c[0] = _mm256_permute4x64_pd(x, _MM_SHUFFLE(1, 2, 3, 0));
    c[1] = _mm256_permute4x64_pd(y, _MM_SHUFFLE(2, 3, 0, 1));
    c[2] = _mm256_permute4x64_pd(z, _MM_SHUFFLE(3, 0, 1, 2));
  }
  TORCHLIE_TARGET_AVX2 static inline void store_points4(const Lane4* c, float* p) {
    const __m128 x = _mm_permute_ps(_mm256_cvtpd_ps(c[0]), _MM_SHUFFLE(1, 2, 3, 0));
    const __m128 y = _mm_permute_ps(_mm256_cvtpd_ps(c[1]), _MM_SHUFFLE(2, 3, 0, 1));
    const __m128 z = _mm_permute_ps(_mm256_cvtpd_ps(c[2]), _MM_SHUFFLE(3, 0, 1, 2));
    _mm_storeu_ps(p, _mm_blend_ps(_mm_blend_ps(x, y, 0b0010), z, 0b0100));
    _mm_storeu_ps(p + 4, _mm_blend_ps(_mm_blend_ps(y, z, 0b0010), x, 0b0100));
    _mm_storeu_ps(p + 8, _mm_blend_ps(_mm_blend_ps(z, x, 0b0010), y, 0b0100));
  }
  TORCHLIE_TARGET_AVX2 static inline void store_points4(const Lane4* c, double* p) {
    const __m256d x = _mm256_permute4x64_pd(c[0], _MM_SHUFFLE(1, 2, 3, 0));
    const __m256d y = _mm256_permute4x64_pd(c[1], _MM_SHUFFLE(2, 3, 0, 1));
    const __m256d z = _mm256_permute4x64_pd(c[2], _MM_SHUFFLE(3, 0, 1, 2));
    _mm256_storeu_pd(p, _mm256_blend_pd(_mm256_blend_pd(x, y, 0b0010), z, 0b0100));
    _mm256_storeu_pd(p + 4, _mm256_blend_pd(_mm256_blend_pd(y, z, 0b0010), x, 0b0100));
    _mm256_storeu_pd(p + 8, _mm256_blend_pd(_mm256_blend_pd(z, x, 0b0010), y, 0b0100));
  }
  template <class T>
  TORCHLIE_TARGET_AVX2 static inline void load_rows4(const T* X, Lane4 (*row)[4]) {
    for (int e = 0; e < 4; ++e)
      for (int i = 0; i < 4; ++i) row[e][i] = load4(X + e * 16 + 4 * i);
  }
  TORCHLIE_TARGET_AVX2 static inline void transpose4(const Lane4* in, Lane4* out) {
    const __m256d T0 = _mm256_unpacklo_pd(in[0], in[1]), T1 = _mm256_unpackhi_pd(in[0], in[1]);
    const __m256d T2 = _mm256_unpacklo_pd(in[2], in[3]), T3 = _mm256_unpackhi_pd(in[2], in[3]);
    out[0] = _mm256_permute2f128_pd(T0, T2, 0x20), out[1] = _mm256_permute2f128_pd(T1, T3, 0x20);
    out[2] = _mm256_permute2f128_pd(T0, T2, 0x31), out[3] = _mm256_permute2f128_pd(T1, T3, 0x31);
  }
};
#else
using StagingAvx2 = StagingPortable;
#endif

// n <= kCoeffBlock elements of M contiguous entries between storage and the staging buffers
// (entry k of element l: buf[k][l]): with register transposes (Stg::kTransposes) four elements at a
// time through load_elements4 / store_elements4, the last n % 4 element by element; element by
// element throughout in the baseline instance. Into storage only for M a multiple of 4 (2 x 2 and
// 4 x 4 matrices): the four-entry rows of 3 x 3 matrices start at 72-byte steps, and their split
// stores made the transposed path slower than scalar stores (SO3 exp float64 at B = 262144: 1.4 x
// the time); out of storage for every M >= 4, where the same split loads cost less than the
// scalar ones (SO3 exp backward float64: 0.67 x the time). Only values move (float widened
// exactly, rounded once on the way back).
template <class Stg, int M, class T>
__attribute__((always_inline)) inline void unstage_elements(const double (*src)[kCoeffBlock], int n, T* x) {
  int l = 0;
  if constexpr (Stg::kTransposes && M % 4 == 0)
    for (; l + 4 <= n; l += 4) {
      Lane4 y[M];
      for (int k = 0; k < M; ++k) y[k] = Stg::load4(&src[k][l]);
      Stg::template store_elements4<M>(y, x + M * l);
    }
  for (; l < n; ++l)
#pragma GCC unroll 16
    for (int k = 0; k < M; ++k) x[M * l + k] = static_cast<T>(src[k][l]);
}
template <class Stg, int M, class T>
__attribute__((always_inline)) inline void stage_elements(double (*dst)[kCoeffBlock], int n, const T* x) {
  int l = 0;
  if constexpr (Stg::kTransposes && M >= 4)
    for (; l + 4 <= n; l += 4) {
      Lane4 y[M];
      Stg::template load_elements4<M>(x + M * l, y);
      for (int k = 0; k < M; ++k) Stg::store4(y[k], &dst[k][l]);
    }
  for (; l < n; ++l)
#pragma GCC unroll 16
    for (int k = 0; k < M; ++k) dst[k][l] = x[M * l + k];
}

}  // namespace torchlie
