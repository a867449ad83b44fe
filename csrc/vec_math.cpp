// FP operations never trap here (default environment), so the compiler may evaluate both sides
// of a select: this is what lets the branch-free loops below if-convert and vectorise. It does not
// change any result.
#pragma GCC optimize("no-trapping-math")
#include "vec_math.h"

#include <algorithm>
#include <cmath>
#include <limits>

// x86: AVX2+FMA bodies chosen at run time; elsewhere (or with -DTORCHLIE_X86=0) the baseline only
#ifndef TORCHLIE_X86
#if defined(__x86_64__) || defined(__i386__)
#define TORCHLIE_X86 1
#else
#define TORCHLIE_X86 0
#endif
#endif
#if TORCHLIE_X86
#include <immintrin.h>
#endif

#include "common.h"

namespace torchlie {

namespace {
// pi/2 in three parts of 33 + 33 + 53 bits (fdlibm's pio2_1, pio2_2, pio2_2t): k * P1 and
// k * P2 are exact for k < 2^20, so the reduced argument is accurate to ~1e-30 absolute.
constexpr double kTwoOverPi = 6.36619772367581382433e-01;
constexpr double kP1 = 1.57079632673412561417e+00;
constexpr double kP2 = 6.07710050630396597660e-11;
constexpr double kP3 = 2.02226624879595063154e-21;
// vinv series: (1 - (t/2) cot(t/2)) / t^2 = sum_j c_j t^(2j) (Bernoulli numbers, common.h)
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

template <bool kHigher, bool kVinvOut = false>
__attribute__((always_inline)) inline void rot_coeffs_block_impl(const double* t2v, double* Av, double* Bv, double* Cv,
                                                                 double* Dv, double* Ev, int n, double* Vv = nullptr) {
  int nbad = 0;
#pragma omp simd reduction(+ : nbad)
  for (int l = 0; l < n; ++l) {
    const double t2 = t2v[l];
    // series (t^2 < 1): sum_j (-t^2)^j / (2j + m)!, m = 1, 2, 3 (the remainder_series terms)
    double a = 0, b = 0, c = 0, d = 0, e = 0;
    for (int j = kSeriesTerms - 1; j >= 0; --j) {
      a = kInvFactorial.v[2 * j + 1] - t2 * a;
      b = kInvFactorial.v[2 * j + 2] - t2 * b;
      c = kInvFactorial.v[2 * j + 3] - t2 * c;
      if constexpr (kHigher) {
        d = kInvFactorial.v[2 * j + 4] - t2 * d;
        e = kInvFactorial.v[2 * j + 5] - t2 * e;
      }
    }
    // closed form (t^2 >= 1); the argument is clamped so that every lane computes finite
    // numbers (the series lanes discard it)
    const double t = std::sqrt(t2 < 1 ? 1.0 : (t2 < kMaxReduce * kMaxReduce ? t2 : 1.0));
    // sin and cos of the half angle h = t/2: sin t = 2 sh ch and 1 - cos t = 2 sh^2 without
    // the cancellation of 1 - cos t near t = 2 pi k
    const double h = 0.5 * t;
    const double kd = (h * kTwoOverPi + kRoundMagic) - kRoundMagic;
    // r = h - kd pi/2 as r + tail (double-double): r1 and w are exact, the rounding error of
    // r1 - w is recovered exactly (Fast2Sum), so sin stays accurate near its zeros
    const double r1 = h - kd * kP1, w = kd * kP2;
    const double r = r1 - w;
    const double tail = ((r1 - r) - w) - kd * kP3;
    const double z = r * r;
    const double sr = r + (r * z * (((((S0 * z + S1) * z + S2) * z + S3) * z + S4) * z + S5) + tail);
    const double cr = 1 - 0.5 * z + (z * z * (((((C0 * z + C1) * z + C2) * z + C3) * z + C4) * z + C5) - tail * r);
    const int q = static_cast<int>(kd) & 3;
    const double sw = (q & 1) ? cr : sr, cw = (q & 1) ? sr : cr;
    const double sh = (q & 2) ? -sw : sw;
    const double ch = ((q + 1) & 2) ? -cw : cw;
    const double s = 2 * sh * ch;
    const double it = 1 / t, it2 = it * it;
    const double ca = s * it, cb = 2 * sh * sh * it2, cc = (t - s) * it2 * it;
    const bool series = t2 < 1;
    Av[l] = series ? a : ca;
    Bv[l] = series ? b : cb;
    Cv[l] = series ? c : cc;
    if constexpr (kHigher) {  // D = (1/2 - B)/t^2, E = (1/6 - C)/t^2 (trig4, trig5; t^2 >= 1 here)
      Dv[l] = series ? d : (0.5 - cb) * it2;
      Ev[l] = series ? e : (1.0 / 6 - cc) * it2;
    }
    if constexpr (kVinvOut) {  // (1 - h cot h) / t^2, h = t/2 (eq 125; series eq 162-163)
      double vs = 0;
#pragma GCC unroll 11
      for (int j = 10; j >= 0; --j) vs = kVinv[j] + t2 * vs;
      const double ish = 1 / sh;  // sh = 0 only at t = 2 pi k, where jl_inv is singular
      Vv[l] = series ? vs : (1 - h * ch * ish) * it2;
    }
    nbad += (t2 < kMaxReduce * kMaxReduce) ? 0 : 1;
  }
  if (nbad)
    for (int l = 0; l < n; ++l)
      if (!(t2v[l] < kMaxReduce * kMaxReduce)) {
        const RotCoeffs k = rot_coeffs(t2v[l], kHigher);
        Av[l] = k.A, Bv[l] = k.B, Cv[l] = k.C;
        if constexpr (kHigher) Dv[l] = k.D, Ev[l] = k.E;
        if constexpr (kVinvOut) Vv[l] = vinv_coeff(t2v[l], std::sqrt(t2v[l]));
      }
}

// Runtime dispatch on the CPU: the same loop bodies compiled for AVX2+FMA and for baseline
// x86-64 (explicit feature test: GCC's target_clones("arch=...") keys on the CPU model name,
// which virtual machines often hide).
bool cpu_has_avx2_fma() {
#if TORCHLIE_X86
  static const bool ok = __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma");
  return ok;
#else
  return false;  // other architectures: the baseline bodies (auto-vectorised for their SIMD)
#endif
}

#if TORCHLIE_X86
__attribute__((target("avx2,fma"))) static void rot_coeffs_block_avx2(const double* t2, double* A, double* B,
                                                                       double* C, int n) {
  rot_coeffs_block_impl<false>(t2, A, B, C, nullptr, nullptr, n);
}
#endif
static void rot_coeffs_block_base(const double* t2, double* A, double* B, double* C, int n) {
  rot_coeffs_block_impl<false>(t2, A, B, C, nullptr, nullptr, n);
}
void rot_coeffs_block(const double* t2, double* A, double* B, double* C, int n) {
#if TORCHLIE_X86
  if (cpu_has_avx2_fma()) return rot_coeffs_block_avx2(t2, A, B, C, n);
#endif
  rot_coeffs_block_base(t2, A, B, C, n);
}

#if TORCHLIE_X86
__attribute__((target("avx2,fma"))) static void rot_coeffs_block5_avx2(const double* t2, double* A, double* B,
                                                                        double* C, double* D, double* E, int n) {
  rot_coeffs_block_impl<true>(t2, A, B, C, D, E, n);
}
#endif
static void rot_coeffs_block5_base(const double* t2, double* A, double* B, double* C, double* D, double* E, int n) {
  rot_coeffs_block_impl<true>(t2, A, B, C, D, E, n);
}
void rot_coeffs_block5(const double* t2, double* A, double* B, double* C, double* D, double* E, int n) {
#if TORCHLIE_X86
  if (cpu_has_avx2_fma()) return rot_coeffs_block5_avx2(t2, A, B, C, D, E, n);
#endif
  rot_coeffs_block5_base(t2, A, B, C, D, E, n);
}

#if TORCHLIE_X86
__attribute__((target("avx2,fma"))) static void rot_coeffs_block6_avx2(const double* t2, double* A, double* B,
                                                                        double* C, double* D, double* E, double* V,
                                                                        int n) {
  rot_coeffs_block_impl<true, true>(t2, A, B, C, D, E, n, V);
}
#endif
static void rot_coeffs_block6_base(const double* t2, double* A, double* B, double* C, double* D, double* E, double* V,
                                   int n) {
  rot_coeffs_block_impl<true, true>(t2, A, B, C, D, E, n, V);
}
void rot_coeffs_block6(const double* t2, double* A, double* B, double* C, double* D, double* E, double* V, int n) {
#if TORCHLIE_X86
  if (cpu_has_avx2_fma()) return rot_coeffs_block6_avx2(t2, A, B, C, D, E, V, n);
#endif
  rot_coeffs_block6_base(t2, A, B, C, D, E, V, n);
}

// Whole exp of SO3 / SE3 for a block of n <= kCoeffBlock contiguous elements, in the input's
// storage type: the tangents are widened to double, the coefficients come from the blocked
// A, B, C above, and the matrix entries are formed lane-wise (structure of arrays, so this
// loop vectorises too) and rounded once on the store:
//   R = I + A w_x + B w_x^2 (eq 103),  t = V u = u + B (w x u) + C (w x (w x u)) (eq 124).
// A non-finite tangent entry makes every entry of that element NaN: bad = sum(v_k * 0) is 0
// for finite v and NaN otherwise, and is added to each stored entry.
template <class T, bool kSE3>
__attribute__((always_inline)) inline void rot_exp_block_impl(const T* v, T* X, int n) {
  constexpr int K = kSE3 ? 6 : 3, W0 = kSE3 ? 3 : 0, N = kSE3 ? 4 : 3, NN = N * N;
  alignas(64) double t2[kCoeffBlock], A[kCoeffBlock], B[kCoeffBlock], C[kCoeffBlock];
#pragma omp simd
  for (int l = 0; l < n; ++l) {
    const double w0 = v[l * K + W0], w1 = v[l * K + W0 + 1], w2 = v[l * K + W0 + 2];
    t2[l] = w0 * w0 + w1 * w1 + w2 * w2;
  }
  rot_coeffs_block_impl<false>(t2, A, B, C, nullptr, nullptr, n);
#pragma omp simd
  for (int l = 0; l < n; ++l) {
    const T* vl = v + l * K;
    T* Xl = X + l * NN;
    const double w0 = vl[W0], w1 = vl[W0 + 1], w2 = vl[W0 + 2];
    double bad = w0 * 0 + w1 * 0 + w2 * 0;
    const double a = A[l], b = B[l];
    const double s0 = w0 * w0, s1 = w1 * w1, s2 = w2 * w2;
    const double p01 = b * w0 * w1, p02 = b * w0 * w2, p12 = b * w1 * w2;
    const double a0 = a * w0, a1 = a * w1, a2 = a * w2;
    double u0 = 0, u1 = 0, u2 = 0;
    if constexpr (kSE3) {
      u0 = vl[0], u1 = vl[1], u2 = vl[2];
      bad += u0 * 0 + u1 * 0 + u2 * 0;
    }
    Xl[0 * N + 0] = static_cast<T>(1 - b * (s1 + s2) + bad);
    Xl[0 * N + 1] = static_cast<T>(p01 - a2 + bad);
    Xl[0 * N + 2] = static_cast<T>(p02 + a1 + bad);
    Xl[1 * N + 0] = static_cast<T>(p01 + a2 + bad);
    Xl[1 * N + 1] = static_cast<T>(1 - b * (s0 + s2) + bad);
    Xl[1 * N + 2] = static_cast<T>(p12 - a0 + bad);
    Xl[2 * N + 0] = static_cast<T>(p02 - a1 + bad);
    Xl[2 * N + 1] = static_cast<T>(p12 + a0 + bad);
    Xl[2 * N + 2] = static_cast<T>(1 - b * (s0 + s1) + bad);
    if constexpr (kSE3) {
      const double c = C[l];
      const double x0 = w1 * u2 - w2 * u1, x1 = w2 * u0 - w0 * u2, x2 = w0 * u1 - w1 * u0;  // w x u
      const double y0 = w1 * x2 - w2 * x1, y1 = w2 * x0 - w0 * x2, y2 = w0 * x1 - w1 * x0;  // w x (w x u)
      Xl[3] = static_cast<T>(u0 + b * x0 + c * y0 + bad);
      Xl[7] = static_cast<T>(u1 + b * x1 + c * y1 + bad);
      Xl[11] = static_cast<T>(u2 + b * x2 + c * y2 + bad);
      Xl[12] = static_cast<T>(0 + bad), Xl[13] = static_cast<T>(0 + bad), Xl[14] = static_cast<T>(0 + bad);
      Xl[15] = static_cast<T>(1 + bad);
    }
  }
}

#if TORCHLIE_X86
// SE3 exp, four elements per step in AVX2 registers. The lane-wise loop above is limited by its
// strided accesses (16 scalar stores per element); here the 4 x 6 tangents are transposed into
// registers by shuffles, and each row [R_i0 R_i1 R_i2 t_i] of the four results by a 4 x 4
// transpose, so that every store is a full row. Same formulas as rot_exp_block_impl.
struct Se3Rows4 {
  __m256d r[3][4];  // r[i][j]: entry (i, j) of the 3 x 4 top block, one lane per element
};
__attribute__((target("avx2,fma"))) static inline Se3Rows4 se3_exp4_math(__m256d u0, __m256d u1, __m256d u2,
                                                                       __m256d w0, __m256d w1, __m256d w2,
                                                                       __m256d a, __m256d b, __m256d c) {
  const __m256d one = _mm256_set1_pd(1.0);
  const __m256d s0 = w0 * w0, s1 = w1 * w1, s2 = w2 * w2;
  const __m256d p01 = b * w0 * w1, p02 = b * w0 * w2, p12 = b * w1 * w2;
  const __m256d a0 = a * w0, a1 = a * w1, a2 = a * w2;
  const __m256d x0 = w1 * u2 - w2 * u1, x1 = w2 * u0 - w0 * u2, x2 = w0 * u1 - w1 * u0;  // w x u
  const __m256d y0 = w1 * x2 - w2 * x1, y1 = w2 * x0 - w0 * x2, y2 = w0 * x1 - w1 * x0;  // w x (w x u)
  Se3Rows4 o;
  o.r[0][0] = one - b * (s1 + s2), o.r[0][1] = p01 - a2, o.r[0][2] = p02 + a1, o.r[0][3] = u0 + b * x0 + c * y0;
  o.r[1][0] = p01 + a2, o.r[1][1] = one - b * (s0 + s2), o.r[1][2] = p12 - a0, o.r[1][3] = u1 + b * x1 + c * y1;
  o.r[2][0] = p02 - a1, o.r[2][1] = p12 + a0, o.r[2][2] = one - b * (s0 + s1), o.r[2][3] = u2 + b * x2 + c * y2;
  return o;
}
// lanes whose tangent has a non-finite entry (bit e set for element e)
__attribute__((target("avx2,fma"))) static inline int nonfinite_lanes(__m256d u0, __m256d u1, __m256d u2,
                                                                      __m256d w0, __m256d w1, __m256d w2) {
  const __m256d z = _mm256_setzero_pd();
  const __m256d bad = (u0 * z + u1 * z) + (u2 * z + w0 * z) + (w1 * z + w2 * z);  // 0, or NaN
  return _mm256_movemask_pd(_mm256_cmp_pd(bad, bad, _CMP_UNORD_Q));
}

__attribute__((target("avx2,fma"))) static inline void se3_exp4(const double* v, double* X, const double* A,
                                                                const double* B, const double* C) {
  // 6 x 4 transpose of the 24 contiguous tangent entries (a, b, c, d = the four elements)
  const __m256d L0 = _mm256_loadu_pd(v), L1 = _mm256_loadu_pd(v + 4), L2 = _mm256_loadu_pd(v + 8),
                L3 = _mm256_loadu_pd(v + 12), L4 = _mm256_loadu_pd(v + 16), L5 = _mm256_loadu_pd(v + 20);
  const __m256d P0 = _mm256_permute2f128_pd(L0, L3, 0x20), Q0 = _mm256_permute2f128_pd(L1, L4, 0x31);
  const __m256d P1 = _mm256_permute2f128_pd(L0, L3, 0x31), Q1 = _mm256_permute2f128_pd(L2, L5, 0x20);
  const __m256d P2 = _mm256_permute2f128_pd(L1, L4, 0x20), Q2 = _mm256_permute2f128_pd(L2, L5, 0x31);
  const __m256d u0 = _mm256_unpacklo_pd(P0, Q0), u1 = _mm256_unpackhi_pd(P0, Q0);
  const __m256d u2 = _mm256_unpacklo_pd(P1, Q1), w0 = _mm256_unpackhi_pd(P1, Q1);
  const __m256d w1 = _mm256_unpacklo_pd(P2, Q2), w2 = _mm256_unpackhi_pd(P2, Q2);
  const Se3Rows4 o = se3_exp4_math(u0, u1, u2, w0, w1, w2, _mm256_loadu_pd(A), _mm256_loadu_pd(B), _mm256_loadu_pd(C));
  const __m256d last = _mm256_set_pd(1, 0, 0, 0);
  for (int i = 0; i < 3; ++i) {  // 4 x 4 transpose of (r_i0, r_i1, r_i2, t_i)
    const __m256d T0 = _mm256_unpacklo_pd(o.r[i][0], o.r[i][1]), T1 = _mm256_unpackhi_pd(o.r[i][0], o.r[i][1]);
    const __m256d T2 = _mm256_unpacklo_pd(o.r[i][2], o.r[i][3]), T3 = _mm256_unpackhi_pd(o.r[i][2], o.r[i][3]);
    _mm256_storeu_pd(X + 0 * 16 + 4 * i, _mm256_permute2f128_pd(T0, T2, 0x20));
    _mm256_storeu_pd(X + 1 * 16 + 4 * i, _mm256_permute2f128_pd(T1, T3, 0x20));
    _mm256_storeu_pd(X + 2 * 16 + 4 * i, _mm256_permute2f128_pd(T0, T2, 0x31));
    _mm256_storeu_pd(X + 3 * 16 + 4 * i, _mm256_permute2f128_pd(T1, T3, 0x31));
  }
  for (int e = 0; e < 4; ++e) _mm256_storeu_pd(X + e * 16 + 12, last);
  if (const int bad = nonfinite_lanes(u0, u1, u2, w0, w1, w2))
    for (int e = 0; e < 4; ++e)
      if (bad >> e & 1)
        for (int k = 0; k < 16; ++k) X[e * 16 + k] = std::numeric_limits<double>::quiet_NaN();
}

__attribute__((target("avx2,fma"))) static inline void se3_exp4(const float* v, float* X, const double* A,
                                                                const double* B, const double* C) {
  // element e's entries 0..3 and 2..5 as two 4-float rows; two 4 x 4 transposes give the columns
  __m128 a0 = _mm_loadu_ps(v), a1 = _mm_loadu_ps(v + 6), a2 = _mm_loadu_ps(v + 12), a3 = _mm_loadu_ps(v + 18);
  __m128 b0 = _mm_loadu_ps(v + 2), b1 = _mm_loadu_ps(v + 8), b2 = _mm_loadu_ps(v + 14), b3 = _mm_loadu_ps(v + 20);
  _MM_TRANSPOSE4_PS(a0, a1, a2, a3);  // u0, u1, u2, w0
  _MM_TRANSPOSE4_PS(b0, b1, b2, b3);  // u2, w0, w1, w2
  const __m256d u0 = _mm256_cvtps_pd(a0), u1 = _mm256_cvtps_pd(a1), u2 = _mm256_cvtps_pd(a2),
                w0 = _mm256_cvtps_pd(a3), w1 = _mm256_cvtps_pd(b2), w2 = _mm256_cvtps_pd(b3);
  const Se3Rows4 o = se3_exp4_math(u0, u1, u2, w0, w1, w2, _mm256_loadu_pd(A), _mm256_loadu_pd(B), _mm256_loadu_pd(C));
  const __m128 last = _mm_set_ps(1, 0, 0, 0);
  for (int i = 0; i < 3; ++i) {
    __m128 c0 = _mm256_cvtpd_ps(o.r[i][0]), c1 = _mm256_cvtpd_ps(o.r[i][1]), c2 = _mm256_cvtpd_ps(o.r[i][2]),
           c3 = _mm256_cvtpd_ps(o.r[i][3]);
    _MM_TRANSPOSE4_PS(c0, c1, c2, c3);
    _mm_storeu_ps(X + 0 * 16 + 4 * i, c0);
    _mm_storeu_ps(X + 1 * 16 + 4 * i, c1);
    _mm_storeu_ps(X + 2 * 16 + 4 * i, c2);
    _mm_storeu_ps(X + 3 * 16 + 4 * i, c3);
  }
  for (int e = 0; e < 4; ++e) _mm_storeu_ps(X + e * 16 + 12, last);
  if (const int bad = nonfinite_lanes(u0, u1, u2, w0, w1, w2))
    for (int e = 0; e < 4; ++e)
      if (bad >> e & 1)
        for (int k = 0; k < 16; ++k) X[e * 16 + k] = std::numeric_limits<float>::quiet_NaN();
}

template <class T, bool kSE3>
__attribute__((target("avx2,fma"))) void rot_exp_block_avx2(const T* v, T* X, int n) {
  if constexpr (!kSE3) {
    rot_exp_block_impl<T, kSE3>(v, X, n);
  } else {
    alignas(64) double t2[kCoeffBlock], A[kCoeffBlock], B[kCoeffBlock], C[kCoeffBlock];
#pragma omp simd
    for (int l = 0; l < n; ++l) {
      const double w0 = v[l * 6 + 3], w1 = v[l * 6 + 4], w2 = v[l * 6 + 5];
      t2[l] = w0 * w0 + w1 * w1 + w2 * w2;
    }
    rot_coeffs_block_impl<false>(t2, A, B, C, nullptr, nullptr, n);
    int l = 0;
    for (; l + 4 <= n; l += 4) se3_exp4(v + l * 6, X + l * 16, A + l, B + l, C + l);
    if (l < n) {  // the last 1..3 elements through zero-padded copies (the same arithmetic per lane)
      T vp[24] = {}, Xp[64];
      double Ap[4] = {1, 1, 1, 1}, Bp[4] = {}, Cp[4] = {};
      const int m = n - l;
      for (int k = 0; k < m * 6; ++k) vp[k] = v[l * 6 + k];
      for (int e = 0; e < m; ++e) Ap[e] = A[l + e], Bp[e] = B[l + e], Cp[e] = C[l + e];
      se3_exp4(vp, Xp, Ap, Bp, Cp);
      for (int k = 0; k < m * 16; ++k) X[l * 16 + k] = Xp[k];
    }
  }
}
#endif
template <class T, bool kSE3>
void rot_exp_block_base(const T* v, T* X, int n) {
  rot_exp_block_impl<T, kSE3>(v, X, n);
}
template <class T, bool kSE3>
void rot_exp_block(const T* v, T* X, int n) {
#if TORCHLIE_X86
  if (cpu_has_avx2_fma()) return rot_exp_block_avx2<T, kSE3>(v, X, n);
#endif
  rot_exp_block_base<T, kSE3>(v, X, n);
}
void so3_exp_block(const double* w, double* R, int n) { rot_exp_block<double, false>(w, R, n); }
void so3_exp_block(const float* w, float* R, int n) { rot_exp_block<float, false>(w, R, n); }
void se3_exp_block(const double* v, double* X, int n) { rot_exp_block<double, true>(v, X, n); }
void se3_exp_block(const float* v, float* X, int n) { rot_exp_block<float, true>(v, X, n); }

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

__attribute__((always_inline)) inline void so3_log_block_impl(const double (*R)[kCoeffBlock], double (*w)[kCoeffBlock],
                                                              double* theta, double* vinv, int n) {
#pragma omp simd
  for (int l = 0; l < n; ++l) {
    const double r00 = R[0][l], r01 = R[1][l], r02 = R[2][l], r10 = R[3][l], r11 = R[4][l], r12 = R[5][l],
                 r20 = R[6][l], r21 = R[7][l], r22 = R[8][l];
    const double tr = r00 + r11 + r22;
    // (bitwise & on the comparisons: no short-circuit control flow, so the loop vectorises)
    const bool c0 = (tr >= r00) & (tr >= r11) & (tr >= r22);
    const bool c1 = !c0 & (r00 >= r11) & (r00 >= r22);
    const bool c2 = !c0 & !c1 & (r11 >= r22);
    // case selection by single-level blends (nested conditionals would not if-convert)
    double d = 1 + r22 - r00 - r11;
    d = c2 ? 1 + r11 - r00 - r22 : d;
    d = c1 ? 1 + r00 - r11 - r22 : d;
    d = c0 ? 1 + tr : d;
    const double sq = 2 * std::sqrt(d), iv = 1 / sq, big = 0.25 * sq;  // d >= 1 for the chosen case
    const double a = (r21 - r12) * iv, b = (r02 - r20) * iv, c = (r10 - r01) * iv;
    const double s01 = (r01 + r10) * iv, s02 = (r02 + r20) * iv, s12 = (r12 + r21) * iv;
    double q0 = c, q1 = s02, q2 = s12, q3 = big;            // case 3
    q0 = c2 ? b : q0, q1 = c2 ? s01 : q1, q2 = c2 ? big : q2, q3 = c2 ? s12 : q3;
    q0 = c1 ? a : q0, q1 = c1 ? big : q1, q2 = c1 ? s01 : q2, q3 = c1 ? s02 : q3;
    q0 = c0 ? big : q0, q1 = c0 ? a : q1, q2 = c0 ? b : q2, q3 = c0 ? c : q3;
    const double sg = q0 < 0 ? -1.0 : 1.0;
    q0 *= sg, q1 *= sg, q2 *= sg, q3 *= sg;
    const double nv = std::sqrt(q1 * q1 + q2 * q2 + q3 * q3);
    // theta/2 = atan2(nv, q0), q0 >= 0, nv >= 0
    const bool lo = nv <= q0;
    // every division is evaluated unconditionally on a nonzero denominator and the results are
    // selected afterwards (conditional divisions would keep the loop scalar)
    const double y = std::min(nv, q0) / std::max(nv, q0);  // in [0, 1]; q0^2 + nv^2 = 1
    const bool red = y > kTanPi8;
    const double zr = (y - 1) / (y + 1);
    const double z = red ? zr : y;
    const double u = z * z;
    double P = 0;
#pragma GCC unroll 21
    for (int k = 20; k >= 0; --k) P = kInvOdd[k] - u * P;  // atan(z) = z P(z^2)
    const double at = (red ? kPi4 : 0.0) + z * P;
    const double half = lo ? at : kPi2 - at;
    const double th = 2 * half;
    // theta / nv: 2 P(y^2) / q0 when theta/2 = atan(y) with y = nv/q0 small, else a division
    const double iq0 = 1 / (q0 > 0 ? q0 : 1.0), inv_nv = 1 / (nv > 0 ? nv : 1.0);
    const double f = (lo & !red) ? 2 * P * iq0 : th * inv_nv;
    w[0][l] = f * q1, w[1][l] = f * q2, w[2][l] = f * q3;
    theta[l] = th;
    const double t2 = th * th, hc = 0.5 * f * q0;  // (theta/2) cot(theta/2) = (theta/nv) q0 / 2
    double vs = 0;
#pragma GCC unroll 11
    for (int j = 10; j >= 0; --j) vs = kVinv[j] + t2 * vs;
    const double it2 = 1 / (t2 < kTrigSeriesT2 ? 1.0 : t2);
    vinv[l] = t2 < kTrigSeriesT2 ? vs : (1 - hc) * it2;
  }
}

#if TORCHLIE_X86
__attribute__((target("avx2,fma"))) static void so3_log_block_avx2(const double (*R)[kCoeffBlock],
                                                                    double (*w)[kCoeffBlock], double* theta,
                                                                    double* vinv, int n) {
  so3_log_block_impl(R, w, theta, vinv, n);
}
#endif
static void so3_log_block_base(const double (*R)[kCoeffBlock], double (*w)[kCoeffBlock], double* theta, double* vinv,
                               int n) {
  so3_log_block_impl(R, w, theta, vinv, n);
}
void so3_log_block(const double (*R)[kCoeffBlock], double (*w)[kCoeffBlock], double* theta, double* vinv, int n) {
#if TORCHLIE_X86
  if (cpu_has_avx2_fma()) return so3_log_block_avx2(R, w, theta, vinv, n);
#endif
  so3_log_block_base(R, w, theta, vinv, n);
}

// The whole SE3 log of n <= kCoeffBlock contiguous 4 x 4 matrices: the rotation and
// translation entries are staged into structure-of-arrays buffers, so3_log_block_impl gives w
// and the V^-1 coefficient, and u = V^-1 t = t - (w x t)/2 + vinv w x (w x t) (eq 125) is
// formed lane-wise. A matrix with a non-finite entry (any of the 16) gives an all-NaN tangent.
namespace {
struct Se3LogStage {
  alignas(64) double R[9][kCoeffBlock], t[3][kCoeffBlock], w[3][kCoeffBlock], th[kCoeffBlock], vi[kCoeffBlock];
  alignas(64) double u[3][kCoeffBlock];
  uint64_t bad = 0;  // bit l: element l has a non-finite entry
};

__attribute__((always_inline)) inline void se3_log_finish(Se3LogStage& S, int n) {
#pragma omp simd
  for (int l = 0; l < n; ++l) {
    const double w0 = S.w[0][l], w1 = S.w[1][l], w2 = S.w[2][l], c = S.vi[l];
    const double t0 = S.t[0][l], t1 = S.t[1][l], t2 = S.t[2][l];
    const double x0 = w1 * t2 - w2 * t1, x1 = w2 * t0 - w0 * t2, x2 = w0 * t1 - w1 * t0;  // w x t
    const double y0 = w1 * x2 - w2 * x1, y1 = w2 * x0 - w0 * x2, y2 = w0 * x1 - w1 * x0;  // w x (w x t)
    S.u[0][l] = t0 - 0.5 * x0 + c * y0;
    S.u[1][l] = t1 - 0.5 * x1 + c * y1;
    S.u[2][l] = t2 - 0.5 * x2 + c * y2;
  }
}

template <class T>
__attribute__((always_inline)) inline void se3_log_block_generic(const T* X, T* v, int n) {
  Se3LogStage S;
  for (int l = 0; l < n; ++l) {
    double z = 0;
    for (int k = 0; k < 16; ++k) z += static_cast<double>(X[l * 16 + k]) * 0;
    if (z != z) S.bad |= uint64_t{1} << l;
    for (int i = 0; i < 3; ++i) {
      for (int j = 0; j < 3; ++j) S.R[3 * i + j][l] = X[l * 16 + 4 * i + j];
      S.t[i][l] = X[l * 16 + 4 * i + 3];
    }
  }
  so3_log_block_impl(S.R, S.w, S.th, S.vi, n);
  se3_log_finish(S, n);
  for (int l = 0; l < n; ++l) {
    const bool bad = S.bad >> l & 1;
    for (int k = 0; k < 3; ++k) {
      v[l * 6 + k] = bad ? std::numeric_limits<T>::quiet_NaN() : static_cast<T>(S.u[k][l]);
      v[l * 6 + 3 + k] = bad ? std::numeric_limits<T>::quiet_NaN() : static_cast<T>(S.w[k][l]);
    }
  }
}
}  // namespace

#if TORCHLIE_X86
namespace {
// rows i = 0..3 of four matrices (one __m256d per row and element, as double) -> staging
__attribute__((target("avx2,fma"))) inline void se3_log_stage4(Se3LogStage& S, int l, const __m256d (*row)[4]) {
  for (int e = 0; e < 4; ++e) {  // non-finite check of all 16 entries of element e
    const __m256d z = _mm256_setzero_pd();
    const __m256d q = (row[e][0] * z + row[e][1] * z) + (row[e][2] * z + row[e][3] * z);
    if (_mm256_movemask_pd(_mm256_cmp_pd(q, q, _CMP_UNORD_Q))) S.bad |= uint64_t{1} << (l + e);
  }
  for (int i = 0; i < 3; ++i) {  // 4 x 4 transpose of row i of the four elements
    const __m256d T0 = _mm256_unpacklo_pd(row[0][i], row[1][i]), T1 = _mm256_unpackhi_pd(row[0][i], row[1][i]);
    const __m256d T2 = _mm256_unpacklo_pd(row[2][i], row[3][i]), T3 = _mm256_unpackhi_pd(row[2][i], row[3][i]);
    _mm256_store_pd(&S.R[3 * i + 0][l], _mm256_permute2f128_pd(T0, T2, 0x20));
    _mm256_store_pd(&S.R[3 * i + 1][l], _mm256_permute2f128_pd(T1, T3, 0x20));
    _mm256_store_pd(&S.R[3 * i + 2][l], _mm256_permute2f128_pd(T0, T2, 0x31));
    _mm256_store_pd(&S.t[i][l], _mm256_permute2f128_pd(T1, T3, 0x31));
  }
}
__attribute__((target("avx2,fma"))) inline void se3_log_load4(const double* X, __m256d (*row)[4]) {
  for (int e = 0; e < 4; ++e)
    for (int i = 0; i < 4; ++i) row[e][i] = _mm256_loadu_pd(X + e * 16 + 4 * i);
}
__attribute__((target("avx2,fma"))) inline void se3_log_load4(const float* X, __m256d (*row)[4]) {
  for (int e = 0; e < 4; ++e)
    for (int i = 0; i < 4; ++i) row[e][i] = _mm256_cvtps_pd(_mm_loadu_ps(X + e * 16 + 4 * i));
}
// staging -> four tangents (u, w): the inverse of the 6 x 4 transpose in se3_exp4
__attribute__((target("avx2,fma"))) inline void se3_log_store4(const Se3LogStage& S, int l, double* v) {
  const __m256d u0 = _mm256_load_pd(&S.u[0][l]), u1 = _mm256_load_pd(&S.u[1][l]), u2 = _mm256_load_pd(&S.u[2][l]);
  const __m256d w0 = _mm256_load_pd(&S.w[0][l]), w1 = _mm256_load_pd(&S.w[1][l]), w2 = _mm256_load_pd(&S.w[2][l]);
  const __m256d P0 = _mm256_unpacklo_pd(u0, u1), Q0 = _mm256_unpackhi_pd(u0, u1);
  const __m256d P1 = _mm256_unpacklo_pd(u2, w0), Q1 = _mm256_unpackhi_pd(u2, w0);
  const __m256d P2 = _mm256_unpacklo_pd(w1, w2), Q2 = _mm256_unpackhi_pd(w1, w2);
  _mm256_storeu_pd(v + 0, _mm256_permute2f128_pd(P0, P1, 0x20));
  _mm256_storeu_pd(v + 4, _mm256_permute2f128_pd(P2, Q0, 0x20));
  _mm256_storeu_pd(v + 8, _mm256_permute2f128_pd(Q1, Q2, 0x20));
  _mm256_storeu_pd(v + 12, _mm256_permute2f128_pd(P0, P1, 0x31));
  _mm256_storeu_pd(v + 16, _mm256_permute2f128_pd(P2, Q0, 0x31));
  _mm256_storeu_pd(v + 20, _mm256_permute2f128_pd(Q1, Q2, 0x31));
}
__attribute__((target("avx2,fma"))) inline void se3_log_store4(const Se3LogStage& S, int l, float* v) {
  __m128 a0 = _mm256_cvtpd_ps(_mm256_load_pd(&S.u[0][l])), a1 = _mm256_cvtpd_ps(_mm256_load_pd(&S.u[1][l])),
         a2 = _mm256_cvtpd_ps(_mm256_load_pd(&S.u[2][l])), a3 = _mm256_cvtpd_ps(_mm256_load_pd(&S.w[0][l]));
  __m128 b0 = _mm256_cvtpd_ps(_mm256_load_pd(&S.w[1][l])), b1 = _mm256_cvtpd_ps(_mm256_load_pd(&S.w[2][l])),
         b2 = _mm_setzero_ps(), b3 = _mm_setzero_ps();
  _MM_TRANSPOSE4_PS(a0, a1, a2, a3);  // element e: (u0, u1, u2, w0)
  _MM_TRANSPOSE4_PS(b0, b1, b2, b3);  // element e: (w1, w2, 0, 0)
  const __m128 a[4] = {a0, a1, a2, a3}, b[4] = {b0, b1, b2, b3};
  for (int e = 0; e < 4; ++e) {
    _mm_storeu_ps(v + 6 * e, a[e]);
    _mm_storel_pi(reinterpret_cast<__m64*>(v + 6 * e + 4), b[e]);
  }
}

template <class T>
__attribute__((target("avx2,fma"))) void se3_log_block_avx2(const T* X, T* v, int n) {
  Se3LogStage S;
  const int n4 = n & ~3;
  __m256d row[4][4];
  for (int l = 0; l < n4; l += 4) {
    se3_log_load4(X + l * 16, row);
    se3_log_stage4(S, l, row);
  }
  if (n4 < n) {  // last 1..3 matrices, padded with the identity
    T Xp[64] = {};
    for (int k = 0; k < (n - n4) * 16; ++k) Xp[k] = X[n4 * 16 + k];
    for (int e = n - n4; e < 4; ++e) Xp[e * 16] = Xp[e * 16 + 5] = Xp[e * 16 + 10] = Xp[e * 16 + 15] = 1;
    se3_log_load4(Xp, row);
    se3_log_stage4(S, n4, row);
  }
  const int np = (n + 3) & ~3;
  so3_log_block_impl(S.R, S.w, S.th, S.vi, np);
  se3_log_finish(S, np);
  for (int l = 0; l < n4; l += 4) se3_log_store4(S, l, v + l * 6);
  if (n4 < n) {
    T vp[24];
    se3_log_store4(S, n4, vp);
    for (int k = 0; k < (n - n4) * 6; ++k) v[n4 * 6 + k] = vp[k];
  }
  if (S.bad)
    for (int l = 0; l < n; ++l)
      if (S.bad >> l & 1)
        for (int k = 0; k < 6; ++k) v[l * 6 + k] = std::numeric_limits<T>::quiet_NaN();
}
}  // namespace
#endif

template <class T>
void se3_log_block_base(const T* X, T* v, int n) {
  se3_log_block_generic(X, v, n);
}
template <class T>
void se3_log_block_dispatch(const T* X, T* v, int n) {
#if TORCHLIE_X86
  if (cpu_has_avx2_fma()) return se3_log_block_avx2(X, v, n);
#endif
  se3_log_block_base(X, v, n);
}
void se3_log_block(const double* X, double* v, int n) { se3_log_block_dispatch(X, v, n); }
void se3_log_block(const float* X, float* v, int n) { se3_log_block_dispatch(X, v, n); }

}  // namespace torchlie
