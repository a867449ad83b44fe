// Small fixed-size matrix helpers and Taylor-series coefficients shared by every group.
//
// All per-element math runs in double (float16/bfloat16/float32 inputs are widened on load
// and rounded on store), so float32 results are correctly rounded to within a few ulps and
// the Taylor thresholds below are those of double. Matrices are row-major arrays.
#pragma once

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>

namespace torchlie {

using real = double;

// ---------------------------------------------------------------- dense helpers
// out = A B for A (R x K), B (K x C); out must not overlap A or B (no caller does). Every entry is
// sum_k A_ik B_kj accumulated from 0 in ascending k in both loop orders below (an entry can still
// differ in the last bit between them, where the compiler fuses a different product into a
// multiply-add: 9 of 176 op/group/dtype outputs, by a few ulp of the largest product). Up to 4
// columns the row accumulates in one vector register (A_ik broadcast, B's rows loaded whole): the
// i-j-k loop let the compiler vectorise across the k-sum with a permute per product, and a 4 x 4
// compose ran 1.5x slower. Wider rows keep the i-j-k loop: accumulating 6-8 columns the compiler
// kept the row in memory (an 8 x 8 product 5x slower, SL3's jr 4x).
// (A_ik at A[i K + k] for matmul, at A[k R + i] for matmul_tn)
template <int R, int K, int C, bool kTransposeA>
inline void matmul_op(const real* __restrict A, const real* __restrict B, real* __restrict out) {
  if constexpr (C <= 4) {
    for (int i = 0; i < R; ++i) {
      real acc[C];
      for (int j = 0; j < C; ++j) acc[j] = 0;
      for (int k = 0; k < K; ++k) {
        const real a = kTransposeA ? A[k * R + i] : A[i * K + k];
        for (int j = 0; j < C; ++j) acc[j] += a * B[k * C + j];
      }
      for (int j = 0; j < C; ++j) out[i * C + j] = acc[j];
    }
  } else {
    for (int i = 0; i < R; ++i)
      for (int j = 0; j < C; ++j) {
        real s = 0;
        for (int k = 0; k < K; ++k) s += (kTransposeA ? A[k * R + i] : A[i * K + k]) * B[k * C + j];
        out[i * C + j] = s;
      }
  }
}

template <int R, int K, int C>
inline void matmul(const real* A, const real* B, real* out) {
  matmul_op<R, K, C, false>(A, B, out);
}

// out = A^T B for A (K x R), B (K x C), likewise
template <int R, int K, int C>
inline void matmul_tn(const real* A, const real* B, real* out) {
  matmul_op<R, K, C, true>(A, B, out);
}

// out = A B^T for A (R x K), B (C x K), likewise: up to 3 columns through a copy of B^T (the same
// products in the same order; a 2 x 2 product 3.7x faster, 3 x 3 1.2x). At 4 columns the
// copy's scalar stores stall the row loads that follow (store forwarding): 2.9x slower, so 4 x 4
// keeps the i-j-k loop.
template <int R, int K, int C>
inline void matmul_nt(const real* __restrict A, const real* __restrict B, real* __restrict out) {
  if constexpr (C <= 3) {
    real Bt[K * C];
    for (int j = 0; j < C; ++j)
      for (int k = 0; k < K; ++k) Bt[k * C + j] = B[j * K + k];
    matmul<R, K, C>(A, Bt, out);
  } else {
    for (int i = 0; i < R; ++i)
      for (int j = 0; j < C; ++j) {
        real s = 0;
        for (int k = 0; k < K; ++k) s += A[i * K + k] * B[j * K + k];
        out[i * C + j] = s;
      }
  }
}

template <int R, int C>
inline void transpose(const real* A, real* out) {
  for (int i = 0; i < R; ++i)
    for (int j = 0; j < C; ++j) out[j * R + i] = A[i * C + j];
}

template <int N>
inline void set_identity(real* A) {
  for (int i = 0; i < N * N; ++i) A[i] = 0;
  for (int i = 0; i < N; ++i) A[i * N + i] = 1;
}

template <int N>
inline real frob_inner(const real* A, const real* B) {
  real s = 0;
  for (int i = 0; i < N; ++i) s += A[i] * B[i];
  return s;
}

template <int N>
inline real norm1(const real* A) {  // max column sum
  real m = 0;
  for (int j = 0; j < N; ++j) {
    real s = 0;
    for (int i = 0; i < N; ++i) s += std::abs(A[i * N + j]);
    m = std::max(m, s);
  }
  return m;
}

// Gauss-Jordan inverse with partial pivoting; returns false if singular.
template <int N>
inline bool invert(const real* A, real* out) {
  real M[N * N];
  for (int i = 0; i < N * N; ++i) M[i] = A[i];
  set_identity<N>(out);
  for (int c = 0; c < N; ++c) {
    int p = c;
    real best = std::abs(M[c * N + c]);
    for (int r = c + 1; r < N; ++r)
      if (std::abs(M[r * N + c]) > best) best = std::abs(M[r * N + c]), p = r;
    if (!(best > 0)) {
      for (int i = 0; i < N * N; ++i) out[i] = std::numeric_limits<real>::quiet_NaN();
      return false;
    }
    if (p != c)
      for (int j = 0; j < N; ++j) std::swap(M[c * N + j], M[p * N + j]), std::swap(out[c * N + j], out[p * N + j]);
    const real inv = 1 / M[c * N + c];
    for (int j = 0; j < N; ++j) M[c * N + j] *= inv, out[c * N + j] *= inv;
    for (int r = 0; r < N; ++r) {
      if (r == c) continue;
      const real f = M[r * N + c];
      if (f == 0) continue;
      for (int j = 0; j < N; ++j) M[r * N + j] -= f * M[c * N + j], out[r * N + j] -= f * out[c * N + j];
    }
  }
  return true;
}

inline real det3(const real* A) {
  return A[0] * (A[4] * A[8] - A[5] * A[7]) - A[1] * (A[3] * A[8] - A[5] * A[6]) +
         A[2] * (A[3] * A[7] - A[4] * A[6]);
}

// adjugate (transpose of the cofactor matrix): A adj(A) = det(A) I
inline void adj3(const real* A, real* out) {
  out[0] = A[4] * A[8] - A[5] * A[7];
  out[1] = A[2] * A[7] - A[1] * A[8];
  out[2] = A[1] * A[5] - A[2] * A[4];
  out[3] = A[5] * A[6] - A[3] * A[8];
  out[4] = A[0] * A[8] - A[2] * A[6];
  out[5] = A[2] * A[3] - A[0] * A[5];
  out[6] = A[3] * A[7] - A[4] * A[6];
  out[7] = A[1] * A[6] - A[0] * A[7];
  out[8] = A[0] * A[4] - A[1] * A[3];
}

inline void inv3(const real* A, real* out) {
  adj3(A, out);
  const real f = 1 / det3(A);
  for (int i = 0; i < 9; ++i) out[i] *= f;
}

// w_x, eq 98
inline void skew(const real* w, real* S) {
  S[0] = 0, S[1] = -w[2], S[2] = w[1];
  S[3] = w[2], S[4] = 0, S[5] = -w[0];
  S[6] = -w[1], S[7] = w[0], S[8] = 0;
}

inline void cross(const real* a, const real* b, real* out) {
  out[0] = a[1] * b[2] - a[2] * b[1];
  out[1] = a[2] * b[0] - a[0] * b[2];
  out[2] = a[0] * b[1] - a[1] * b[0];
}

// out = a I + b w_x + c w_x^2 (3x3), using w_x^2 = w w^T - |w|^2 I.
inline void poly_skew(real a, real b, real c, const real* w, real* out) {
  const real t2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2];
  const real d = a - c * t2;
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) out[i * 3 + j] = c * w[i] * w[j] + (i == j ? d : 0);
  out[1] -= b * w[2], out[2] += b * w[1];
  out[3] += b * w[2], out[5] -= b * w[0];
  out[6] -= b * w[1], out[7] += b * w[0];
}

// ---------------------------------------------------------------- Taylor coefficients
// Remainder functions of the exponential series (Section 11 of the note generalised):
//   trig_m(t2) = sum_j (-t2)^j / (2j+m)!        so  trig_1 = sin t / t       (eq 154)
//                                                   trig_2 = (1-cos t)/t^2   (eq 156)
//                                                   trig_3 = (t-sin t)/t^3   (eq 158)
//                                                   trig_4 = (1/2-trig_2)/t^2 (eq 160)
//   expm_m(x)  = sum_j (-x)^j / (j+m)!          so  expm_1 = (1-e^-x)/x      (eq 164)
//                                                   expm_2 = (e^-x-1+x)/x^2  (eq 166)
//                                                   expm_3 = (1/2-expm_2)/x  (eq 168)
// Below the switch point the series (Horner, enough terms for double precision over the
// whole range: the first omitted term is below 1e-17 relative) is used; above it the closed
// form, whose cancellation error there is a few ulps. The switch points were chosen from
// the measured error of both branches (benchmarks/accuracy.py, docs/accuracy.md).
constexpr real kTrigSeriesT2 = 1.0;   // theta^2 < 1
constexpr real kExpSeriesX = 1.0;     // |lambda| < 1
constexpr int kSeriesTerms = 12;

struct InvFactorialTable {
  real v[64];
  constexpr InvFactorialTable() : v() {
    real f = 1;
    v[0] = 1;
    for (int i = 1; i < 64; ++i) f *= i, v[i] = 1 / f;
  }
};
inline constexpr InvFactorialTable kInvFactorial{};
inline real inv_factorial(int n) { return kInvFactorial.v[n]; }

// sum_{j<terms} (-x)^j c_j with c_j = 1/(step*j+m)!; for |x| < 1 the first omitted term is
// below 1/(2*12+m)! (step 2) or 1/(20+m)! (step 1), i.e. under 1e-19 relative.
inline real remainder_series(real x, int m, int step) {
  real acc = 0;
  const int terms = step == 1 ? 20 : kSeriesTerms;
  for (int j = terms - 1; j >= 0; --j) acc = inv_factorial(step * j + m) - x * acc;
  return acc;
}

inline real trig1(real t2, real t) { return t2 < kTrigSeriesT2 ? remainder_series(t2, 1, 2) : std::sin(t) / t; }
inline real trig2(real t2, real t) {
  // 1 - cos t = 2 sin^2(t/2): no cancellation
  if (t2 < kTrigSeriesT2) return remainder_series(t2, 2, 2);
  const real s = std::sin(0.5 * t);
  return 2 * s * s / t2;
}
inline real trig3(real t2, real t) { return t2 < kTrigSeriesT2 ? remainder_series(t2, 3, 2) : (t - std::sin(t)) / (t2 * t); }
inline real trig4(real t2, real t) { return t2 < kTrigSeriesT2 ? remainder_series(t2, 4, 2) : (0.5 - trig2(t2, t)) / t2; }
inline real trig5(real t2, real t) { return t2 < kTrigSeriesT2 ? remainder_series(t2, 5, 2) : (1.0 / 6 - trig3(t2, t)) / t2; }

inline real expm1f_(real x) { return std::abs(x) < kExpSeriesX ? remainder_series(x, 1, 1) : -std::expm1(-x) / x; }
inline real expm2f_(real x) { return std::abs(x) < kExpSeriesX ? remainder_series(x, 2, 1) : (std::expm1(-x) + x) / (x * x); }
inline real expm3f_(real x) { return std::abs(x) < kExpSeriesX ? remainder_series(x, 3, 1) : (0.5 - expm2f_(x)) / x; }

// A = trig1, B = trig2, C = trig3 (and optionally D = trig4, E = trig5) sharing one sin/cos.
struct RotCoeffs {
  real A, B, C, D, E;
};
inline RotCoeffs rot_coeffs(real t2, bool higher = false) {
  RotCoeffs k;
  if (t2 < kTrigSeriesT2) {
    k.A = remainder_series(t2, 1, 2);
    k.B = remainder_series(t2, 2, 2);
    k.C = remainder_series(t2, 3, 2);
    if (higher) k.D = remainder_series(t2, 4, 2), k.E = remainder_series(t2, 5, 2);
    return k;
  }
  const real t = std::sqrt(t2), s = std::sin(t), c = std::cos(t);
  k.A = s / t;
  k.B = (1 - c) / t2;  // t >= 1: no cancellation
  k.C = (t - s) / (t2 * t);
  if (higher) k.D = (0.5 - k.B) / t2, k.E = (1.0 / 6 - k.C) / t2;
  return k;
}

// Coefficients of the Sim(2)/Sim(3) translation map V = int_0^1 e^{-lambda(1-s)} exp(s w_x) ds
// (eq 59-68, 136-151): with F_k(lambda) = expm_k(lambda),
//   W_a(theta, lambda) = sum_{j,m>=0} (-lambda)^m (-theta^2)^j / (2j+m+a)!
//                      = sum_j (-theta^2)^j F_{2j+a}(lambda),
// Sim3: V = F_1 I + W_2 w_x + W_3 w_x^2 (the note's X, Y, Z of eq 146-148);
// Sim2: V = W_1 I + theta W_2 J (the note's X and Y of eq 65-67).
// Eade's alpha-blend (eq 147-148) equals these exactly; this form has no 0/0 at the origin
// and no cancellation: for theta^2 < 1 the series in theta^2 with F_k from a stable
// recurrence (downward for |lambda| < 1, upward otherwise); for theta^2 >= 1 the closed form
// (e^{i theta} - e^{-lambda}) / (lambda + i theta) = W_1 + i theta W_2.
inline void sim_coeffs(real t2, real t, real lam, real& W1, real& W2, real& W3) {
  if (t2 < kTrigSeriesT2) {
    constexpr int J = 12, KMAX = 2 * J + 2;  // need F_1 .. F_{2(J-1)+3}
    real F[KMAX + 2];
    if (std::abs(lam) < kExpSeriesX) {
      F[KMAX + 1] = remainder_series(lam, KMAX + 1, 1);
      for (int k = KMAX; k >= 1; --k) F[k] = inv_factorial(k) - lam * F[k + 1];
    } else {
      F[1] = -std::expm1(-lam) / lam;
      for (int k = 1; k <= KMAX; ++k) F[k + 1] = (inv_factorial(k) - F[k]) / lam;
    }
    real a1 = 0, a2 = 0, a3 = 0;
    for (int j = J - 1; j >= 0; --j) {
      a1 = F[2 * j + 1] - t2 * a1;
      a2 = F[2 * j + 2] - t2 * a2;
      a3 = F[2 * j + 3] - t2 * a3;
    }
    W1 = a1, W2 = a2, W3 = a3;
    return;
  }
  const real el = std::exp(-lam), c = std::cos(t), s = std::sin(t);
  const real den = lam * lam + t2;
  const real re = (lam * (c - el) + t * s) / den;
  const real im = (lam * s - t * (c - el)) / den;
  W1 = re;
  W2 = im / t;
  W3 = (expm1f_(lam) - re) / t2;
}

// sim_coeffs together with the partial derivatives the closed-form Sim(3) Jacobian needs
// (d/dlambda and d/d(theta^2) of F_1, W_2, W_3). With G_k = -dF_k/dlambda
//   = sum_m (m+1) (-lambda)^m / (m+k+1)! = int_0^1 (1-s)^(k-1)/(k-1)! s e^{-lambda s} ds > 0,
//   dW_a/dlambda = -sum_j (-theta^2)^j G_{2j+a},
//   dW_a/d(theta^2) = -sum_j (j+1) (-theta^2)^j F_{2j+a+2}.
// theta^2 < 1: these series, with F_k and G_k from recurrences that need no subtraction of
// nearly equal terms (G_k = 1/(k+1)! - lambda (G_{k+1} + F_{k+2}) downward for |lambda| < 1;
// upward from the closed forms F_1 = (1-e^-lambda)/lambda, G_1 = (1-e^-lambda (1+lambda))/lambda^2
// otherwise). theta^2 >= 1: f = W_1 + i theta W_2 = (e^{i theta} - e^-lambda)/z, z = lambda + i theta,
// differentiated in closed form: f_lambda = (e^-lambda - f)/z, f_theta = i (e^{i theta} - f)/z.
struct SimCoeffsD {
  real F1, W2, W3;     // V = F1 I + W2 w_x + W3 w_x^2
  real F1l, W2l, W3l;  // d/dlambda
  real W2t, W3t;       // d/d(theta^2)
};
inline real sim_g1(real lam) {  // G_1 = -dF_1/dlambda
  if (std::abs(lam) < kExpSeriesX) {
    real acc = 0;
    for (int m = 19; m >= 0; --m) acc = (m + 1) * inv_factorial(m + 2) - lam * acc;
    return acc;
  }
  return (1 - std::exp(-lam) * (1 + lam)) / (lam * lam);
}
inline SimCoeffsD sim_coeffs_d(real t2, real t, real lam) {
  SimCoeffsD r;
  if (t2 < kTrigSeriesT2) {
    constexpr int J = 12, KF = 2 * J + 3, KG = 2 * J + 1;
    real F[KF + 2], G[KG + 2];
    if (std::abs(lam) < kExpSeriesX) {
      F[KF + 1] = remainder_series(lam, KF + 1, 1);
      for (int k = KF; k >= 1; --k) F[k] = inv_factorial(k) - lam * F[k + 1];
      real acc = 0;
      for (int m = 19; m >= 0; --m) acc = (m + 1) * inv_factorial(m + KG + 1) - lam * acc;
      G[KG] = acc;
      for (int k = KG - 1; k >= 1; --k) G[k] = inv_factorial(k + 1) - lam * (G[k + 1] + F[k + 2]);
    } else {
      F[1] = -std::expm1(-lam) / lam;
      for (int k = 1; k <= KF; ++k) F[k + 1] = (inv_factorial(k) - F[k]) / lam;
      G[1] = sim_g1(lam);
      for (int k = 1; k < KG; ++k) G[k + 1] = (inv_factorial(k + 1) - G[k]) / lam - F[k + 2];
    }
    real w2 = 0, w3 = 0, w2l = 0, w3l = 0, w2t = 0, w3t = 0;
    for (int j = J - 1; j >= 0; --j) {
      w2 = F[2 * j + 2] - t2 * w2;
      w3 = F[2 * j + 3] - t2 * w3;
      w2l = G[2 * j + 2] - t2 * w2l;
      w3l = G[2 * j + 3] - t2 * w3l;
      w2t = (j + 1) * F[2 * j + 4] - t2 * w2t;
      w3t = (j + 1) * F[2 * j + 5] - t2 * w3t;
    }
    r.F1 = F[1], r.W2 = w2, r.W3 = w3;
    r.F1l = -G[1], r.W2l = -w2l, r.W3l = -w3l;
    r.W2t = -w2t, r.W3t = -w3t;
    return r;
  }
  const real el = std::exp(-lam), c = std::cos(t), s = std::sin(t);
  const real den = lam * lam + t2;
  const auto div_z = [&](real a, real b, real& re, real& im) {  // (a + i b) / z
    re = (a * lam + b * t) / den, im = (b * lam - a * t) / den;
  };
  real fr, fi, flr, fli, ftr, fti;
  div_z(c - el, s, fr, fi);
  div_z(el - fr, -fi, flr, fli);
  div_z(fi - s, c - fr, ftr, fti);  // i (e^{i theta} - f)
  r.F1 = expm1f_(lam);
  r.F1l = -sim_g1(lam);
  r.W2 = fi / t;
  r.W3 = (r.F1 - fr) / t2;
  r.W2l = fli / t;
  r.W3l = (r.F1l - flr) / t2;
  r.W2t = (fti - r.W2) / (2 * t2);
  r.W3t = -(ftr / (2 * t) + r.W3) / t2;
  return r;
}

// (1 - (t/2) cot(t/2)) / t^2 (eq 125, 162), from the half-angle cosine c = cos(t/2) and
// sine s = sin(t/2) so that it stays finite (= 1/pi^2) at t = pi.
inline real vinv_coeff(real t2, real t) {
  if (t2 < kTrigSeriesT2) {
    // 1/12 + t^2/720 + t^4/30240 + t^6/1209600 + ... (eq 162-163), extended: the
    // coefficient of t^(2n-2) is 2^(2n) |B_2n| / ((2n)! 4^n) (Bernoulli numbers B_2n).
    static const real c[] = {1.0 / 12, 1.0 / 720, 1.0 / 30240, 1.0 / 1209600, 1.0 / 47900160,
                             5.284190138687493e-10, 1.3382536530684679e-11, 3.3896802963225827e-13,
                             8.586062056277845e-15, 2.174868698558062e-16, 5.5090028283602295e-18};
    real acc = 0;
    for (int j = 10; j >= 0; --j) acc = c[j] + t2 * acc;
    return acc;
  }
  const real h = 0.5 * t;
  return (1 - h * std::cos(h) / std::sin(h)) / t2;
}

// ---------------------------------------------------------------- matrix functions
// exp(A) and phi(A) = sum A^n/(n+1)! together, by scaling and squaring of Taylor series:
// exp(2A) = exp(A)^2, phi(2A) = phi(A) (exp(A) + I) / 2.
template <int N>
inline void expm_phi(const real* A, real* E, real* P /* nullable */) {
  const real nrm = norm1<N>(A);
  int s = 0;
  // (an infinite norm keeps s = 0: the caller turns a non-finite input into NaN anyway, and
  // int(inf) would be undefined)
  if (nrm > 0.5 && nrm <= std::numeric_limits<real>::max()) s = std::max(0, int(std::ceil(std::log2(nrm / 0.5))));
  const real scale = std::ldexp(1.0, -s);
  real As[N * N];
  for (int i = 0; i < N * N; ++i) As[i] = A[i] * scale;
  // phi(As) = sum_{k<=17} As^k / (k+1)!  (||As|| <= 1/2: first omitted term 0.5^18/19! ~ 3e-23)
  // by Paterson-Stockmeyer in As^4: phi = B0 + As^4 (B1 + As^4 (B2 + As^4 (B3 + As^4 B4))),
  // B_j = sum_{i<4} As^i / (4j+i+1)!, B4 = I/17! + As/18!: 7 matrix products instead of the 16
  // of Horner's rule, the same rounding behaviour for a matrix of norm <= 1/2.
  real A2[N * N], A3[N * N], A4[N * N], T[N * N], tmp[N * N];
  matmul<N, N, N>(As, As, A2);
  matmul<N, N, N>(A2, As, A3);
  matmul<N, N, N>(A2, A2, A4);
  for (int i = 0; i < N * N; ++i) T[i] = As[i] * inv_factorial(18);
  for (int i = 0; i < N; ++i) T[i * N + i] += inv_factorial(17);
  for (int j = 3; j >= 0; --j) {
    matmul<N, N, N>(A4, T, tmp);
    const real c1 = inv_factorial(4 * j + 2), c2 = inv_factorial(4 * j + 3), c3 = inv_factorial(4 * j + 4);
    for (int i = 0; i < N * N; ++i) T[i] = tmp[i] + c1 * As[i] + c2 * A2[i] + c3 * A3[i];
    for (int i = 0; i < N; ++i) T[i * N + i] += inv_factorial(4 * j + 1);
  }
  // now T = phi(As)
  matmul<N, N, N>(As, T, E);
  for (int i = 0; i < N; ++i) E[i * N + i] += 1;
  real Pc[N * N];
  if (P) for (int i = 0; i < N * N; ++i) Pc[i] = T[i];
  for (int k = 0; k < s; ++k) {
    if (P) {
      for (int i = 0; i < N; ++i) E[i * N + i] += 1;
      matmul<N, N, N>(Pc, E, tmp);
      for (int i = 0; i < N; ++i) E[i * N + i] -= 1;
      for (int i = 0; i < N * N; ++i) Pc[i] = 0.5 * tmp[i];
    }
    matmul<N, N, N>(E, E, tmp);
    for (int i = 0; i < N * N; ++i) E[i] = tmp[i];
  }
  if (P) for (int i = 0; i < N * N; ++i) P[i] = Pc[i];
}

// exp(A) alone (SL3 and Aff2 exp, where phi is not needed): scaling to ||A / 2^s||_1 <= 1 and
// the degree-18 Taylor polynomial, whose first omitted terms sum to < 1/19! (8.2e-18) in norm,
// below a quarter ulp of ||exp(As)|| >= e^-1. Paterson-Stockmeyer in As^4:
// exp = C0 + As^4 (C1 + As^4 (C2 + As^4 (C3 + As^4 C4))), C_j = sum_{i<4} As^i / (4j+i)!,
// C4 = I/16! + As/17! + As^2/18!: 3 products for the powers, 4 for the Horner steps, then s
// squarings -- two products fewer than expm_phi (larger scaling threshold, no As phi product).
template <int N>
inline void expm(const real* A, real* E) {
  const real nrm = norm1<N>(A);
  int s = 0;
  if (nrm > 1 && nrm <= std::numeric_limits<real>::max()) s = int(std::ceil(std::log2(nrm)));
  const real scale = std::ldexp(1.0, -s);
  real As[N * N], A2[N * N], A3[N * N], A4[N * N], T[N * N], tmp[N * N];
  for (int i = 0; i < N * N; ++i) As[i] = A[i] * scale;
  matmul<N, N, N>(As, As, A2);
  matmul<N, N, N>(A2, As, A3);
  matmul<N, N, N>(A2, A2, A4);
  for (int i = 0; i < N * N; ++i) T[i] = As[i] * inv_factorial(17) + A2[i] * inv_factorial(18);
  for (int i = 0; i < N; ++i) T[i * N + i] += inv_factorial(16);
  for (int j = 3; j >= 0; --j) {
    matmul<N, N, N>(A4, T, tmp);
    const real c1 = inv_factorial(4 * j + 1), c2 = inv_factorial(4 * j + 2), c3 = inv_factorial(4 * j + 3);
    for (int i = 0; i < N * N; ++i) T[i] = tmp[i] + c1 * As[i] + c2 * A2[i] + c3 * A3[i];
    for (int i = 0; i < N; ++i) T[i * N + i] += inv_factorial(4 * j);
  }
  for (int k = 0; k < s; ++k) {
    matmul<N, N, N>(T, T, tmp);
    for (int i = 0; i < N * N; ++i) T[i] = tmp[i];
  }
  for (int i = 0; i < N * N; ++i) E[i] = T[i];
}

// Does the real 3x3 matrix A have an eigenvalue on the closed negative real axis?
// Then no real principal logarithm exists. Decided from the characteristic cubic
// x^3 - c2 x^2 + c1 x - c0 (c2 = tr, c1 = sum of principal 2x2 minors, c0 = det):
// det <= 0 always gives a real root <= 0; otherwise look at the real roots.
inline bool has_nonpositive_real_eigenvalue3(const real* A) {
  const real c2 = A[0] + A[4] + A[8];
  const real c1 = A[0] * A[4] - A[1] * A[3] + A[0] * A[8] - A[2] * A[6] + A[4] * A[8] - A[5] * A[7];
  const real c0 = det3(A);
  if (!(c0 > 0)) return true;
  // depressed cubic x = y + c2/3: y^3 + p y + q
  const real a = -c2, b = c1, c = -c0;
  const real p = b - a * a / 3, q = 2 * a * a * a / 27 - a * b / 3 + c;
  const real disc = q * q / 4 + p * p * p / 27;
  if (disc > 0) {
    // one real root (positive: det > 0 and |pair|^2 > 0) and a complex pair
    // re +- i im. A repeated negative eigenvalue (e.g. a rotation by pi) is split by rounding
    // into such a pair with |im| ~ sqrt(eps) |re|: treat a pair that close to the negative
    // real axis as on it (its arg is within 1e-7 of pi; the logarithm would be
    // ill-conditioned anyway).
    const real sd = std::sqrt(disc);
    const real u = std::cbrt(-q / 2 + sd), w = std::cbrt(-q / 2 - sd);
    const real re = -(u + w) / 2 - a / 3, im = 0.8660254037844386 * std::abs(u - w);
    return re <= 0 && im <= 1e-7 * std::abs(re);
  }
  // three real roots (trigonometric form); det > 0 -> zero or two of them are negative
  const real r = std::sqrt(std::max(real(0), -p / 3));
  if (r == 0) return (-a / 3) <= 0;
  const real arg = std::clamp(3 * q / (2 * p * r), real(-1), real(1));
  const real phi = std::acos(arg) / 3;
  real mn = std::numeric_limits<real>::infinity();
  for (int k = 0; k < 3; ++k) mn = std::min(mn, 2 * r * std::cos(phi - 2 * M_PI * k / 3) - a / 3);
  return mn <= 0;
}

// Principal logarithm of a real 3x3 matrix by inverse scaling and squaring: Denman-Beavers
// square roots until ||X - I||_1 <= 0.25, then log(I+A) = 2 atanh(A (2I + A)^-1) (Gregory
// series), times 2^k. Caller checks has_nonpositive_real_eigenvalue3 first.
inline void logm3(const real* A, real* L) {
  real X[9];
  for (int i = 0; i < 9; ++i) X[i] = A[i];
  int k = 0;
  auto dist_to_identity = [](const real* M) {
    real D[9];
    for (int i = 0; i < 9; ++i) D[i] = M[i] - (i % 4 == 0 ? 1 : 0);
    return norm1<3>(D);
  };
  while (dist_to_identity(X) > 0.25 && k < 64) {
    // Denman-Beavers (product form would also do): Y -> sqrt(X), Z -> sqrt(X)^-1
    real Y[9], Z[9], Yi[9], Zi[9];
    for (int i = 0; i < 9; ++i) Y[i] = X[i];
    set_identity<3>(Z);
    for (int it = 0; it < 100; ++it) {
      inv3(Y, Yi);
      inv3(Z, Zi);
      real delta = 0, nrm = 0;
      for (int i = 0; i < 9; ++i) {
        const real yn = 0.5 * (Y[i] + Zi[i]);
        const real zn = 0.5 * (Z[i] + Yi[i]);
        delta = std::max(delta, std::abs(yn - Y[i]));
        nrm = std::max(nrm, std::abs(yn));
        Y[i] = yn, Z[i] = zn;
      }
      if (delta <= 1e-15 * nrm) break;
    }
    for (int i = 0; i < 9; ++i) X[i] = Y[i];
    ++k;
  }
  real Am[9], B[9], Bi[9], Zm[9], Z2[9], acc[9], tmp[9];
  for (int i = 0; i < 9; ++i) Am[i] = X[i] - (i % 4 == 0 ? 1 : 0), B[i] = Am[i] + (i % 4 == 0 ? 2 : 0);
  inv3(B, Bi);
  matmul<3, 3, 3>(Am, Bi, Zm);  // A and (2I+A)^-1 commute
  matmul<3, 3, 3>(Zm, Zm, Z2);
  // atanh(Z) = Z (1 + Z^2/3 + Z^4/5 + ...), ||Z|| <= 0.25/1.75 -> 0.143^(2*12) ~ 1e-20
  constexpr int kTerms = 13;
  for (int i = 0; i < 9; ++i) acc[i] = (i % 4 == 0) ? 1.0 / (2 * kTerms - 1) : 0;
  for (int j = kTerms - 2; j >= 0; --j) {
    matmul<3, 3, 3>(Z2, acc, tmp);
    for (int i = 0; i < 9; ++i) acc[i] = tmp[i] + (i % 4 == 0 ? 1.0 / (2 * j + 1) : 0);
  }
  matmul<3, 3, 3>(Zm, acc, L);
  const real f = std::ldexp(2.0, k);
  for (int i = 0; i < 9; ++i) L[i] *= f;
}

}  // namespace torchlie
