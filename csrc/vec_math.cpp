// Vectorised rotation coefficients, SO3/SE3 exp and SE3 log in blocks (vec_math.h); the
// lane-wise loops and AVX2 helpers they share with vec_se3_grad.cpp are in vec_math_impl.h.
#include "vec_math_impl.h"

#include "groups/se2.h"

#include <cstdlib>
#include <cstring>

namespace torchlie {

// Lane loops over padded_lanes(n) lanes, inputs padded (vec_math.h); the output arrays are
// kCoeffBlock long, as vec_math.h requires. The AVX2 staging moves four elements at a time:
// pad4 is its count.
inline int pad4(int n) { return (n + 3) & ~3; }
inline const double* pad_lanes(const double* x, double* buf, int n) {
  if (n == padded_lanes(n)) return x;
  for (int l = 0; l < n; ++l) buf[l] = x[l];
  for (int l = n; l < padded_lanes(n); ++l) buf[l] = 0;
  return buf;
}

// Runtime dispatch on the CPU: the same loop bodies compiled for AVX-512, AVX2+FMA and baseline
// x86-64 (explicit feature tests: GCC's target_clones("arch=...") keys on the CPU model name,
// which virtual machines often hide; __builtin_cpu_supports also checks that the OS saves the
// vector state).
int simd_level() {
#if TORCHLIE_X86
  static const int level = [] {
    if (std::getenv("TORCHLIE_DISABLE_AVX2") || !__builtin_cpu_supports("avx2") || !__builtin_cpu_supports("fma"))
      return int{kSimdBaseline};
    if (std::getenv("TORCHLIE_DISABLE_AVX512") || !__builtin_cpu_supports("avx512f") ||
        !__builtin_cpu_supports("avx512dq") || !__builtin_cpu_supports("avx512vl") ||
        !__builtin_cpu_supports("avx512bw"))
      return int{kSimdAvx2};
    return int{kSimdAvx512};
  }();
  return level;
#else
  return kSimdBaseline;  // other architectures: the baseline bodies (auto-vectorised for their SIMD)
#endif
}

#if TORCHLIE_X86
TORCHLIE_TARGET_AVX512 static void rot_coeffs_block_avx512(const double* t2, double* A, double* B, double* C, int n) {
  rot_coeffs_block_impl<false>(t2, A, B, C, nullptr, nullptr, n);
}
TORCHLIE_TARGET_AVX2 static void rot_coeffs_block_avx2(const double* t2, double* A, double* B, double* C, int n) {
  rot_coeffs_block_impl<false>(t2, A, B, C, nullptr, nullptr, n);
}
#endif
static void rot_coeffs_block_base(const double* t2, double* A, double* B, double* C, int n) {
  rot_coeffs_block_impl<false>(t2, A, B, C, nullptr, nullptr, n);
}
void rot_coeffs_block(const double* t2, double* A, double* B, double* C, int n) {
  alignas(64) double tp[kCoeffBlock];
  t2 = pad_lanes(t2, tp, n), n = padded_lanes(n);
#if TORCHLIE_X86
  if (cpu_has_avx512()) return rot_coeffs_block_avx512(t2, A, B, C, n);
  if (cpu_has_avx2_fma()) return rot_coeffs_block_avx2(t2, A, B, C, n);
#endif
  rot_coeffs_block_base(t2, A, B, C, n);
}

#if TORCHLIE_X86
TORCHLIE_TARGET_AVX512 static void rot_coeffs_block5_avx512(const double* t2, double* A, double* B, double* C,
                                                           double* D, double* E, int n) {
  rot_coeffs_block_impl<true>(t2, A, B, C, D, E, n);
}
TORCHLIE_TARGET_AVX2 static void rot_coeffs_block5_avx2(const double* t2, double* A, double* B, double* C, double* D,
                                                       double* E, int n) {
  rot_coeffs_block_impl<true>(t2, A, B, C, D, E, n);
}
#endif
static void rot_coeffs_block5_base(const double* t2, double* A, double* B, double* C, double* D, double* E, int n) {
  rot_coeffs_block_impl<true>(t2, A, B, C, D, E, n);
}
void rot_coeffs_block5(const double* t2, double* A, double* B, double* C, double* D, double* E, int n) {
  alignas(64) double tp[kCoeffBlock];
  t2 = pad_lanes(t2, tp, n), n = padded_lanes(n);
#if TORCHLIE_X86
  if (cpu_has_avx512()) return rot_coeffs_block5_avx512(t2, A, B, C, D, E, n);
  if (cpu_has_avx2_fma()) return rot_coeffs_block5_avx2(t2, A, B, C, D, E, n);
#endif
  rot_coeffs_block5_base(t2, A, B, C, D, E, n);
}

#if TORCHLIE_X86
TORCHLIE_TARGET_AVX512 static void rot_coeffs_block6_avx512(const double* t2, double* A, double* B, double* C,
                                                           double* D, double* E, double* V, int n) {
  rot_coeffs_block_impl<true, true>(t2, A, B, C, D, E, n, V);
}
TORCHLIE_TARGET_AVX2 static void rot_coeffs_block6_avx2(const double* t2, double* A, double* B, double* C, double* D,
                                                       double* E, double* V, int n) {
  rot_coeffs_block_impl<true, true>(t2, A, B, C, D, E, n, V);
}
#endif
static void rot_coeffs_block6_base(const double* t2, double* A, double* B, double* C, double* D, double* E, double* V,
                                   int n) {
  rot_coeffs_block_impl<true, true>(t2, A, B, C, D, E, n, V);
}
void rot_coeffs_block6(const double* t2, double* A, double* B, double* C, double* D, double* E, double* V, int n) {
  alignas(64) double tp[kCoeffBlock];
  t2 = pad_lanes(t2, tp, n), n = padded_lanes(n);
#if TORCHLIE_X86
  if (cpu_has_avx512()) return rot_coeffs_block6_avx512(t2, A, B, C, D, E, V, n);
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
__attribute__((always_inline)) inline void rot_exp_lanes(const T* v, T* X, int n) {  // n % kLaneStep == 0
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

template <class T, bool kSE3>
__attribute__((always_inline)) inline void rot_exp_block_impl(const T* v, T* X, int n) {
  constexpr int K = kSE3 ? 6 : 3, NN = kSE3 ? 16 : 9;
  const int n8 = n & ~(kLaneStep - 1);
  if (n8) rot_exp_lanes<T, kSE3>(v, X, n8);
  if (n8 < n) {  // the last 1..7 elements through zero-padded copies (see padded_lanes)
    T vp[kLaneStep * K] = {}, Xp[kLaneStep * NN];
    for (int k = 0; k < (n - n8) * K; ++k) vp[k] = v[n8 * K + k];
    rot_exp_lanes<T, kSE3>(vp, Xp, kLaneStep);
    for (int k = 0; k < (n - n8) * NN; ++k) X[n8 * NN + k] = Xp[k];
  }
}

#if TORCHLIE_X86
// SE3 exp, four elements per step in AVX2 registers. The lane-wise loop above is limited by its
// strided accesses (16 scalar stores per element); here the 4 x 6 tangents are transposed into
// registers by shuffles, and each row [R_i0 R_i1 R_i2 t_i] of the four results by a 4 x 4
// transpose, so that every store is a full row. Same formulas as rot_exp_block_impl.
template <class T>
TORCHLIE_TARGET_AVX2 static inline void se3_exp4(const T* v, T* X, const double* A, const double* B,
                                                                const double* C) {
  __m256d c[6];
  load_tangents4(v, c);
  const __m256d u0 = c[0], u1 = c[1], u2 = c[2], w0 = c[3], w1 = c[4], w2 = c[5];
  const __m256d a = _mm256_loadu_pd(A), b = _mm256_loadu_pd(B), cc = _mm256_loadu_pd(C);
  const __m256d one = _mm256_set1_pd(1.0);
  const __m256d s0 = w0 * w0, s1 = w1 * w1, s2 = w2 * w2;
  const __m256d p01 = b * w0 * w1, p02 = b * w0 * w2, p12 = b * w1 * w2;
  const __m256d a0 = a * w0, a1 = a * w1, a2 = a * w2;
  const __m256d x0 = w1 * u2 - w2 * u1, x1 = w2 * u0 - w0 * u2, x2 = w0 * u1 - w1 * u0;  // w x u
  const __m256d y0 = w1 * x2 - w2 * x1, y1 = w2 * x0 - w0 * x2, y2 = w0 * x1 - w1 * x0;  // w x (w x u)
  const __m256d r[3][4] = {{one - b * (s1 + s2), p01 - a2, p02 + a1, u0 + b * x0 + cc * y0},
                           {p01 + a2, one - b * (s0 + s2), p12 - a0, u1 + b * x1 + cc * y1},
                           {p02 - a1, p12 + a0, one - b * (s0 + s1), u2 + b * x2 + cc * y2}};
  for (int i = 0; i < 3; ++i) {  // row i of the four results
    __m256d o[4];
    transpose4(r[i], o);
    for (int e = 0; e < 4; ++e) store_row4(o[e], X + e * 16 + 4 * i);
  }
  const __m256d last = _mm256_set_pd(1, 0, 0, 0);
  for (int e = 0; e < 4; ++e) store_row4(last, X + e * 16 + 12);
  const __m256d z = _mm256_setzero_pd();
  const __m256d q = (c[0] * z + c[1] * z) + (c[2] * z + c[3] * z) + (c[4] * z + c[5] * z);  // 0, or NaN
  if (const int bad = _mm256_movemask_pd(_mm256_cmp_pd(q, q, _CMP_UNORD_Q)))
    for (int e = 0; e < 4; ++e)
      if (bad >> e & 1)
        for (int k = 0; k < 16; ++k) X[e * 16 + k] = std::numeric_limits<T>::quiet_NaN();
}

// (the body of the AVX2 and AVX-512 instances below: inlined into each, so that its lane loops
// are vectorised for the instance's target)
template <class T, bool kSE3>
TORCHLIE_TARGET_AVX2 __attribute__((always_inline)) inline void rot_exp_block_simd(const T* v, T* X, int n) {
  if constexpr (!kSE3) {
    rot_exp_block_impl<T, kSE3>(v, X, n);
  } else {
    alignas(64) double t2[kCoeffBlock], A[kCoeffBlock], B[kCoeffBlock], C[kCoeffBlock];
#pragma omp simd
    for (int l = 0; l < n; ++l) {
      const double w0 = v[l * 6 + 3], w1 = v[l * 6 + 4], w2 = v[l * 6 + 5];
      t2[l] = w0 * w0 + w1 * w1 + w2 * w2;
    }
    for (int l = n; l < padded_lanes(n); ++l) t2[l] = 0;
    rot_coeffs_block_impl<false>(t2, A, B, C, nullptr, nullptr, padded_lanes(n));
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
template <class T, bool kSE3>
TORCHLIE_TARGET_AVX2 void rot_exp_block_avx2(const T* v, T* X, int n) {
  rot_exp_block_simd<T, kSE3>(v, X, n);
}
template <class T, bool kSE3>
TORCHLIE_TARGET_AVX512 void rot_exp_block_avx512(const T* v, T* X, int n) {
  rot_exp_block_simd<T, kSE3>(v, X, n);
}
#endif
template <class T, bool kSE3>
void rot_exp_block_base(const T* v, T* X, int n) {
  rot_exp_block_impl<T, kSE3>(v, X, n);
}
template <class T, bool kSE3>
void rot_exp_block(const T* v, T* X, int n) {
#if TORCHLIE_X86
  if (cpu_has_avx512()) return rot_exp_block_avx512<T, kSE3>(v, X, n);
  if (cpu_has_avx2_fma()) return rot_exp_block_avx2<T, kSE3>(v, X, n);
#endif
  rot_exp_block_base<T, kSE3>(v, X, n);
}
void so3_exp_block(const double* w, double* R, int n) { rot_exp_block<double, false>(w, R, n); }
void so3_exp_block(const float* w, float* R, int n) { rot_exp_block<float, false>(w, R, n); }
void se3_exp_block(const double* v, double* X, int n) { rot_exp_block<double, true>(v, X, n); }
void se3_exp_block(const float* v, float* X, int n) { rot_exp_block<float, true>(v, X, n); }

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

#if TORCHLIE_X86
template <class T, bool kSE2>
TORCHLIE_TARGET_AVX512 void planar_exp_block_avx512(const T* v, T* X, int n) {
  planar_exp_block_impl<T, kSE2>(v, X, n);
}
template <class T, bool kSE2>
TORCHLIE_TARGET_AVX2 void planar_exp_block_avx2(const T* v, T* X, int n) {
  planar_exp_block_impl<T, kSE2>(v, X, n);
}
#endif
template <class T, bool kSE2>
void planar_exp_block_base(const T* v, T* X, int n) {
  planar_exp_block_impl<T, kSE2>(v, X, n);
}
template <class T, bool kSE2>
void planar_exp_block(const T* v, T* X, int n) {
#if TORCHLIE_X86
  if (cpu_has_avx512()) return planar_exp_block_avx512<T, kSE2>(v, X, n);
  if (cpu_has_avx2_fma()) return planar_exp_block_avx2<T, kSE2>(v, X, n);
#endif
  planar_exp_block_base<T, kSE2>(v, X, n);
}
void so2_exp_block(const double* v, double* X, int n) { planar_exp_block<double, false>(v, X, n); }
void so2_exp_block(const float* v, float* X, int n) { planar_exp_block<float, false>(v, X, n); }
void se2_exp_block(const double* v, double* X, int n) { planar_exp_block<double, true>(v, X, n); }
void se2_exp_block(const float* v, float* X, int n) { planar_exp_block<float, true>(v, X, n); }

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
#if TORCHLIE_X86
template <class T>
TORCHLIE_TARGET_AVX512 void so2_log_block_avx512(const T* X, T* v, int n) {
  so2_log_block_impl(X, v, n);
}
template <class T>
TORCHLIE_TARGET_AVX2 void so2_log_block_avx2(const T* X, T* v, int n) {
  so2_log_block_impl(X, v, n);
}
#endif
template <class T>
void so2_log_block_base(const T* X, T* v, int n) {
  so2_log_block_impl(X, v, n);
}
template <class T>
void so2_log_block_dispatch(const T* X, T* v, int n) {
#if TORCHLIE_X86
  if (cpu_has_avx512()) return so2_log_block_avx512(X, v, n);
  if (cpu_has_avx2_fma()) return so2_log_block_avx2(X, v, n);
#endif
  so2_log_block_base(X, v, n);
}
void so2_log_block(const double* X, double* v, int n) { so2_log_block_dispatch(X, v, n); }
void so2_log_block(const float* X, float* v, int n) { so2_log_block_dispatch(X, v, n); }

#if TORCHLIE_X86
TORCHLIE_TARGET_AVX512 static void so3_log_block_avx512(const double (*R)[kCoeffBlock], double (*w)[kCoeffBlock],
                                                       double* theta, double* vinv, int n) {
  so3_log_block_impl(R, w, theta, vinv, n);
}
TORCHLIE_TARGET_AVX2 static void so3_log_block_avx2(const double (*R)[kCoeffBlock], double (*w)[kCoeffBlock],
                                                   double* theta, double* vinv, int n) {
  so3_log_block_impl(R, w, theta, vinv, n);
}
#endif
static void so3_log_block_base(const double (*R)[kCoeffBlock], double (*w)[kCoeffBlock], double* theta, double* vinv,
                               int n) {
  so3_log_block_impl(R, w, theta, vinv, n);
}
void so3_log_block(const double (*R)[kCoeffBlock], double (*w)[kCoeffBlock], double* theta, double* vinv, int n) {
  alignas(64) double Rp[9][kCoeffBlock];
  if (n != padded_lanes(n)) {  // pad with the identity (see padded_lanes)
    for (int i = 0; i < 9; ++i)
      for (int l = 0; l < kCoeffBlock; ++l) Rp[i][l] = l < n ? R[i][l] : (i % 4 == 0 ? 1.0 : 0.0);
    R = Rp, n = padded_lanes(n);
  }
#if TORCHLIE_X86
  if (cpu_has_avx512()) return so3_log_block_avx512(R, w, theta, vinv, n);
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

inline void se3_log_pad(Se3LogStage& S, int n) {  // lanes n .. padded_lanes(n): the identity
  for (int l = n; l < padded_lanes(n); ++l) {
    for (int k = 0; k < 9; ++k) S.R[k][l] = (k % 4 == 0);
    for (int k = 0; k < 3; ++k) S.t[k][l] = 0;
  }
}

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
  se3_log_pad(S, n);
  so3_log_block_impl(S.R, S.w, S.th, S.vi, padded_lanes(n));
  se3_log_finish(S, padded_lanes(n));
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
template <class T>  // (the body of the AVX2 and AVX-512 instances, as rot_exp_block_simd)
TORCHLIE_TARGET_AVX2 __attribute__((always_inline)) inline void se3_log_block_simd(const T* X, T* v, int n) {
  Se3LogStage S;
  const int n4 = n & ~3;
  for (int l = 0; l < n4; l += 4) stage_matrices4(S.R, S.t, l, X + l * 16, S.bad);
  if (n4 < n) {  // last 1..3 matrices, padded with the identity
    T Xp[64] = {};
    for (int k = 0; k < (n - n4) * 16; ++k) Xp[k] = X[n4 * 16 + k];
    for (int e = n - n4; e < 4; ++e) Xp[e * 16] = Xp[e * 16 + 5] = Xp[e * 16 + 10] = Xp[e * 16 + 15] = 1;
    stage_matrices4(S.R, S.t, n4, Xp, S.bad);
  }
  se3_log_pad(S, pad4(n));
  so3_log_block_impl(S.R, S.w, S.th, S.vi, padded_lanes(n));
  se3_log_finish(S, padded_lanes(n));
  for (int l = 0; l < pad4(n); l += 4) {
    const __m256d c[6] = {_mm256_load_pd(&S.u[0][l]), _mm256_load_pd(&S.u[1][l]), _mm256_load_pd(&S.u[2][l]),
                          _mm256_load_pd(&S.w[0][l]), _mm256_load_pd(&S.w[1][l]), _mm256_load_pd(&S.w[2][l])};
    if (l < n4) {
      store_tangents4(c, v + l * 6);
    } else {
      T vp[24];
      store_tangents4(c, vp);
      for (int k = 0; k < (n - n4) * 6; ++k) v[n4 * 6 + k] = vp[k];
    }
  }
  if (S.bad)
    for (int l = 0; l < n; ++l)
      if (S.bad >> l & 1)
        for (int k = 0; k < 6; ++k) v[l * 6 + k] = std::numeric_limits<T>::quiet_NaN();
}
template <class T>
TORCHLIE_TARGET_AVX2 void se3_log_block_avx2(const T* X, T* v, int n) {
  se3_log_block_simd(X, v, n);
}
template <class T>
TORCHLIE_TARGET_AVX512 void se3_log_block_avx512(const T* X, T* v, int n) {
  se3_log_block_simd(X, v, n);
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
  if (cpu_has_avx512()) return se3_log_block_avx512(X, v, n);
  if (cpu_has_avx2_fma()) return se3_log_block_avx2(X, v, n);
#endif
  se3_log_block_base(X, v, n);
}
void se3_log_block(const double* X, double* v, int n) { se3_log_block_dispatch(X, v, n); }
void se3_log_block(const float* X, float* v, int n) { se3_log_block_dispatch(X, v, n); }

// The whole SO3 log of n <= kCoeffBlock contiguous 3 x 3 matrices: staged entry-wise,
// so3_log_block_impl, w stored rounded once; a matrix with a non-finite entry gives NaN.
namespace {
struct So3LogStage {
  alignas(64) double R[9][kCoeffBlock], w[3][kCoeffBlock], th[kCoeffBlock], vi[kCoeffBlock];
};
template <class T>
__attribute__((always_inline)) inline void so3_log_matrices_impl(const T* R, T* w, int n) {
  So3LogStage S;
  uint64_t bad = 0;
  for (int l = 0; l < n; ++l) {
    // non-finite by the exponent bits (nonfinite_bits: a running x * 0 sum cost a quarter of this function)
    uint64_t acc = 0;
#pragma GCC unroll 9
    for (int k = 0; k < 9; ++k) {
      const double x = R[l * 9 + k];
      S.R[k][l] = x;
      acc |= nonfinite_bits(x);
    }
    bad |= (acc >> 63) << l;
  }
  for (int l = n; l < padded_lanes(n); ++l)  // identity padding (see padded_lanes)
    for (int k = 0; k < 9; ++k) S.R[k][l] = (k % 4 == 0);
  so3_log_block_impl(S.R, S.w, S.th, S.vi, padded_lanes(n));
  for (int l = 0; l < n; ++l) {
    const bool b = bad >> l & 1;
    for (int k = 0; k < 3; ++k) w[l * 3 + k] = b ? std::numeric_limits<T>::quiet_NaN() : static_cast<T>(S.w[k][l]);
  }
}
#if TORCHLIE_X86
template <class T>
TORCHLIE_TARGET_AVX512 void so3_log_matrices_avx512(const T* R, T* w, int n) {
  so3_log_matrices_impl(R, w, n);
}
template <class T>
TORCHLIE_TARGET_AVX2 void so3_log_matrices_avx2(const T* R, T* w, int n) {
  so3_log_matrices_impl(R, w, n);
}
#endif
template <class T>
void so3_log_matrices_base(const T* R, T* w, int n) {
  so3_log_matrices_impl(R, w, n);
}
template <class T>
void so3_log_matrices_dispatch(const T* R, T* w, int n) {
#if TORCHLIE_X86
  if (cpu_has_avx512()) return so3_log_matrices_avx512(R, w, n);
  if (cpu_has_avx2_fma()) return so3_log_matrices_avx2(R, w, n);
#endif
  so3_log_matrices_base(R, w, n);
}
}  // namespace
void so3_log_matrices_block(const double* R, double* w, int n) { so3_log_matrices_dispatch(R, w, n); }
void so3_log_matrices_block(const float* R, float* w, int n) { so3_log_matrices_dispatch(R, w, n); }

}  // namespace torchlie
