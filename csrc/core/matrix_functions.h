// Matrix functions of small real matrices: exp (and phi) by scaling and squaring, and the 3 x 3
// principal logarithm by the complex Schur form (NaN where no real principal logarithm exists).
#pragma once

#include "core/series.h"

#include <complex>
#include <limits>
#include <type_traits>

namespace torchlie {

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

// ---------------------------------------------------------------- 3 x 3 principal logarithm
// log of a real 3 x 3 matrix A by its complex Schur form A = Q T Q^H (T upper triangular, Q
// unitary: a Givens reduction to Hessenberg form, then shifted QR steps), and the exact formula
// for a function of a 3 x 3 triangular matrix:
//   log(T)_ii = log t_ii,  log(T)_i,i+1 = t_i,i+1 f[t_ii, t_i+1,i+1],
//   log(T)_13 = t13 f[t11, t33] + t12 t23 f[t11, t22, t33],
// with f[.,.] and f[.,.,.] the divided differences of the principal log computed without
// cancellation: close arguments by log1p of their ratio (plus the unwinding term 2 pi i U
// when the two lie on either side of the negative real axis), the second one by the Taylor
// series about the mean when all three are within 10 % of it and otherwise from the two
// first-order differences over the most distant pair. Backward stable like the Schur form
// itself (no square roots of ill-conditioned full matrices): accurate for large dilations
// (entries 1e+-150), ill-conditioned non-normal matrices and eigenvalue pairs near the
// negative real axis. Returns false where no real principal logarithm exists: an eigenvalue
// with real part <= 0 and |imaginary part| <= kLogmRealAxisTol |eigenvalue|. Rounding moves a
// negative eigenvalue off the axis by about eps |lambda|, and a defective one (a Jordan block)
// by about sqrt(eps) |lambda| = 1.5e-8 |lambda|: within the tolerance the sign of the computed
// imaginary part is noise, so no logarithm is returned rather than one of a neighbour.
constexpr real kLogmRealAxisTol = 1e-7;

// The steps below in the working type R (logm3 picks it).
template <class R>
struct Logm3 {
  using cplx = std::complex<R>;
  static constexpr R kEps = std::numeric_limits<R>::epsilon();
  static constexpr R kPi = R(3.141592653589793238462643383279502884L);

  // |z| without hypot's cost where the squares cannot overflow or underflow
  static R modulus(cplx z) {
    const R m = std::max(std::abs(z.real()), std::abs(z.imag()));
    return (m < 1e150 && m > 1e-150) ? std::sqrt(z.real() * z.real() + z.imag() * z.imag()) : std::abs(z);
  }
  // a b and a conj(b) by the plain formula, for extended precision: without the NaN test after
  // every product and the call to libgcc's __mulxc3 behind it (C's recovery of an infinite product
  // that came out NaN: the logarithm of a matrix with such entries fails anyway), with the same
  // roundings, as x87 arithmetic has no fused multiply-add (13 % of the time of an SL3 log). In
  // double the code below keeps the complex operators: the compiler contracts their products into
  // fused multiply-adds, and the way an expression is written decides which.
  static constexpr bool kExtended = !std::is_same_v<R, real>;
  static cplx mul(cplx a, cplx b) {
    return {a.real() * b.real() - a.imag() * b.imag(), a.real() * b.imag() + a.imag() * b.real()};
  }
  static cplx mul_conj(cplx a, cplx b) {
    return {a.real() * b.real() + a.imag() * b.imag(), a.imag() * b.real() - a.real() * b.imag()};
  }
  // |re| + |im|: within a factor sqrt(2) of |z|, enough for the deflation test and the shift choice
  // (LAPACK's cabs1)
  static R cabs1(cplx z) { return std::abs(z.real()) + std::abs(z.imag()); }

  // unitary c real, s complex with [c s; -conj(s) c] [a; b] = [r; 0]
  static void givens(cplx a, cplx b, R& c, cplx& s) {
    if (b == cplx(0)) { c = 1, s = 0; return; }
    if (a == cplx(0)) { c = 0, s = std::conj(b) / modulus(b); return; }
    const R na = modulus(a), nr = modulus(cplx(na, modulus(b)));
    c = na / nr;
    if constexpr (kExtended)
      s = mul_conj(a / na, b) / nr;
    else
      s = (a / na) * std::conj(b) / nr;
  }
  static void rotate_rows(cplx (*H)[3], int i, R c, cplx s) {
    for (int j = 0; j < 3; ++j) {
      const cplx x = H[i][j], y = H[i + 1][j];
      if constexpr (kExtended) {
        H[i][j] = c * x + mul(s, y);
        H[i + 1][j] = c * y - mul_conj(x, s);
      } else {
        H[i][j] = c * x + s * y;
        H[i + 1][j] = -std::conj(s) * x + c * y;
      }
    }
  }
  static void rotate_cols(cplx (*H)[3], int i, R c, cplx s) {  // H <- H G^H
    for (int k = 0; k < 3; ++k) {
      const cplx x = H[k][i], y = H[k][i + 1];
      if constexpr (kExtended) {
        H[k][i] = c * x + mul_conj(y, s);
        H[k][i + 1] = c * y - mul(s, x);
      } else {
        H[k][i] = c * x + std::conj(s) * y;
        H[k][i + 1] = -s * x + c * y;
      }
    }
  }

  // A - shift I = Q T Q^H, shift 0 or 1: the eigenvalues of A are shift + t_ii (near the identity,
  // with shift 1, they keep their small part exactly; far from it, with shift 0, eigenvalues much
  // smaller than 1 keep their digits); false if the QR steps did not converge (not seen in
  // practice). The deflation test compares a subdiagonal entry with eps times the eigenvalues.
  static bool schur3_shifted(const R* A, R shift, cplx (*T)[3], cplx (*Q)[3]) {
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) T[i][j] = A[i * 3 + j] - (i == j ? shift : 0), Q[i][j] = (i == j) ? 1 : 0;
    if (A[6] != 0) {  // Hessenberg form: rotate rows / columns 1, 2 to zero T[2][0]
      R c;
      cplx s;
      givens(T[1][0], T[2][0], c, s);
      rotate_rows(T, 1, c, s);
      rotate_cols(T, 1, c, s);
      rotate_cols(Q, 1, c, s);
      T[2][0] = 0;
    }
    const auto negligible = [&](int i) {  // T[i][i-1] against eps (|lambda_i| + |lambda_i-1|)
      return cabs1(T[i][i - 1]) <= kEps * (cabs1(shift + T[i][i]) + cabs1(shift + T[i - 1][i - 1]));
    };
    int hi = 2;
    for (int it = 0; hi > 0; ++it) {
      if (it >= 100) return false;
      if (negligible(hi)) {
        T[hi][hi - 1] = 0;
        --hi;
        continue;
      }
      int lo = 0;
      if (hi == 2 && negligible(1)) T[1][0] = 0, lo = 1;
      // Wilkinson shift: the eigenvalue of the trailing 2 x 2 block nearer its last entry
      const cplx a = T[hi - 1][hi - 1], b = T[hi - 1][hi], c2 = T[hi][hi - 1], d = T[hi][hi];
      const cplx m = R(0.5) * (a + d), disc = std::sqrt(R(0.25) * (a - d) * (a - d) + b * c2);
      cplx mu = (cabs1(m + disc - d) < cabs1(m - disc - d)) ? m + disc : m - disc;
      if (it % 11 == 10) mu = d + cabs1(T[hi][hi - 1]);  // exceptional shift against cycling
      cplx x = T[lo][lo] - mu, y = T[lo + 1][lo];
      for (int k = lo; k < hi; ++k) {
        if (k > lo) x = T[k][k - 1], y = T[k + 1][k - 1];
        R c;
        cplx s;
        givens(x, y, c, s);
        rotate_rows(T, k, c, s);
        rotate_cols(T, k, c, s);
        rotate_cols(Q, k, c, s);
        if (k > lo) T[k + 1][k - 1] = 0;
      }
    }
    return true;
  }

  static cplx log1p(cplx w) {  // log(1 + w), accurate for small w
    const R x = w.real(), y = w.imag();
    return {R(0.5) * std::log1p(x * (2 + x) + y * y), std::atan2(y, 1 + x)};
  }

  // The arguments below are eigenvalues s + d given by the shift s and d (so that differences of
  // eigenvalues are exact) and their logarithms l.

  // f[s + da, s + db] of the principal log
  static cplx divided_difference(R s, cplx da, cplx db, cplx la, cplx lb) {
    const cplx diff = db - da;
    if (diff == cplx(0)) return R(1) / (s + da);
    const cplx w = diff / (s + da);
    if (modulus(w) < 0.5) {
      const cplx l = log1p(w);
      const R U = std::nearbyint(((lb - la).imag() - l.imag()) / (2 * kPi));
      return (l + cplx(0, 2 * kPi * U)) / diff;
    }
    return (lb - la) / diff;
  }

  // f[s + da, s + db, s + dc] of the principal log
  static cplx divided_difference(R s, cplx da, cplx db, cplx dc, cplx la, cplx lb, cplx lc) {
    const cplx dm = (da + db + dc) / R(3), m = s + dm;
    const R dab = modulus(da - db), dac = modulus(da - dc), dbc = modulus(db - dc);
    if (std::max(dab, std::max(dac, dbc)) < 0.1 * modulus(m)) {
      // sum_k (-1)^(k+1) h_k(x, y, z) / ((k + 2) m^2), x = (a - m) / m, ..., h_k the complete
      // homogeneous symmetric polynomials (h_k(y, z) = y h_(k-1)(y, z) + z^k,
      // h_k(x, y, z) = h_k(y, z) + x h_(k-1)(x, y, z)): |x|, |y|, |z| < 0.1, so 20 terms leave
      // < 1e-18 relative
      constexpr int kTerms = 20;
      const cplx x = (da - dm) / m, y = (db - dm) / m, z = (dc - dm) / m;
      cplx hyz = 1, h = 1, zk = 1, sum = R(-0.5);
      for (int k = 1; k < kTerms; ++k) {
        zk *= z;
        hyz = y * hyz + zk;
        h = hyz + x * h;
        sum += ((k % 2) ? R(1) : R(-1)) * h / R(k + 2);
      }
      return sum / (m * m);
    }
    // f[p, q, r] = (f[q, r] - f[p, q]) / (r - p) with the most distant pair (p, r)
    if (dab >= dac && dab >= dbc)
      return (divided_difference(s, dc, db, lc, lb) - divided_difference(s, da, dc, la, lc)) / (db - da);
    if (dac >= dbc)
      return (divided_difference(s, db, dc, lb, lc) - divided_difference(s, da, db, la, lb)) / (dc - da);
    return (divided_difference(s, da, dc, la, lc) - divided_difference(s, db, da, lb, la)) / (dc - db);
  }

  // The principal logarithm L of A in R arithmetic (see above); false where none exists.
  static bool logm(const R* A, R* L) {
    R dist = 0;  // max |A - I|
    for (int i = 0; i < 9; ++i) dist = std::max(dist, std::abs(A[i] - (i % 4 == 0 ? 1 : 0)));
    const R s = dist < 0.5 ? 1 : 0;
    cplx T[3][3], Q[3][3];
    if (!schur3_shifted(A, s, T, Q)) return false;
    cplx d[3], l[3];
    for (int i = 0; i < 3; ++i) {
      d[i] = T[i][i];
      const cplx lambda = s + d[i];
      const R r = modulus(lambda);
      if (!(lambda.real() > 0) && std::abs(lambda.imag()) <= kLogmRealAxisTol * r) return false;
      l[i] = s == 1 ? log1p(d[i]) : cplx(std::log(r), std::atan2(lambda.imag(), lambda.real()));
    }
    cplx F[3][3] = {};
    for (int i = 0; i < 3; ++i) F[i][i] = l[i];
    F[0][1] = T[0][1] * divided_difference(s, d[0], d[1], l[0], l[1]);
    F[1][2] = T[1][2] * divided_difference(s, d[1], d[2], l[1], l[2]);
    F[0][2] = T[0][2] * divided_difference(s, d[0], d[2], l[0], l[2]) +
              T[0][1] * T[1][2] * divided_difference(s, d[0], d[1], d[2], l[0], l[1], l[2]);
    // L = Re(Q F Q^H), F upper triangular
    cplx QF[3][3];
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) {
        cplx acc = 0;
        for (int k = 0; k <= j; ++k)
          if constexpr (kExtended)
            acc += mul(Q[i][k], F[k][j]);
          else
            acc += Q[i][k] * F[k][j];
        QF[i][j] = acc;
      }
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) {
        cplx acc = 0;
        for (int k = 0; k < 3; ++k)
          if constexpr (kExtended)
            acc += mul_conj(QF[i][k], Q[j][k]);
          else
            acc += QF[i][k] * std::conj(Q[j][k]);
        L[i * 3 + j] = acc.real();
      }
    for (int i = 0; i < 9; ++i)
      if (!std::isfinite(L[i])) return false;
    return true;
  }
};

// The working precision of the 3 x 3 logarithm: x87 extended precision where long double has it
// (a 64-bit significand, x86-64), double elsewhere (quad-precision long double, as on AArch64
// Linux, is emulated in software). The Schur form and the divided differences in extended
// precision leave the rounding of the result to double as the main error on well-conditioned
// inputs, and shrink the error on ill-conditioned ones by ~2^11 (docs/accuracy-log-sl3-aff2.md).
using LogmWorking = std::conditional_t<std::numeric_limits<long double>::digits == 64, long double, real>;

// ---------------------------------------------------------------- the Gregory series
// The principal logarithm of A near the identity by the Gregory series
//   log A = 2 atanh(Z) = 2 Z sum_k W^k / (2k + 1),  Z = (A - I)(A + I)^-1,  W = Z^2,
// in double, where z = ||Z||_1 <= 2, r = ||W^2||_1^(1/2) <= 0.6 and the computed condition number
// of A + I is at most 128 (elsewhere the Schur form below). The rate r bounds the spectral radius
// of W (rho(W)^2 = rho(W^2) <= ||W^2||), so the eigenvalues of A are (1 + s) / (1 - s) with
// |s| <= 0.78: in the right half-plane, where the series converges to the principal logarithm. It is the series' actual rate far more closely
// than ||Z||_1, which overestimates it on non-normal elements (of SL3.exp(0.4 randn) elements,
// 29 % have ||Z||_1 > 0.9, 2.5 % lie outside the two bounds). Within them A + I has condition
// number at most 100 ((A + I)^-1 = (I - Z) / 2 and ||(I - Z)^-1|| <= (1 + z) sum ||W^k||), and
// the truncation bound holds for any A, normal or not: ||W^k|| <= ||W|| r^(k-1) for k >= 1
// (||W^2j|| <= ||W^2||^j, r <= ||W||), and ||L|| >= 2 atan(z) >= 2 z / (1 + z) (Z = tanh(L / 2)
// and tanh's series is dominated by tan's), so the omitted terms k >= n + 1 of 2 Z S are below
// 2^-59 ||L|| once ||W|| (1 + z) r^n / ((2n + 3)(1 - r)) <= 2^-59. The sum runs in blocks of
// four terms, B_j = sum_{i < 4} W^i / (8j + 2i + 1), by Paterson-Stockmeyer in W^4:
// sum = B_0 + W^4 (B_1 + ... + W^4 B_m), m the first j that meets that bound with n = 4j + 3
// (at most 19 within the domain; on a normal element 18 at r = 0.6, 6 at r = 0.25, 2 at
// r = 0.01). The measured error stays within 4 eps of ||L|| on normal and strongly non-normal
// elements alike (it grows with r, which the rate bound keeps there; accuracy-log-sl3-aff2.md),
// at a fraction of the Schur form's cost (docs/performance-notes.md). Written once for one
// element by value (M3), so that the scalar path (logm3_gregory) and the lane body of the SL3 /
// Aff2 log blocks (core/expm3_lanes.h) run the same arithmetic.
constexpr real kGregoryMaxNorm = 2;     // ||Z||_1
constexpr real kGregoryMaxRate = 0.6;   // ||W^2||_1^(1/2)
// the computed condition number of A + I: at most 100 within the two bounds (above); where the
// computed one is larger, Z is not accurate enough for the bounds to decide the domain
constexpr real kGregoryMaxCondition = 128;
constexpr int kGregoryBlocks = 20;      // m <= 19 within the two bounds
// blocks of the differentiated series (the log backward block, core/expm3_lanes.h)
constexpr int kGregoryDerivativeBlocks = 32;
struct GregoryTable {
  real reciprocal[4 * kGregoryDerivativeBlocks];  // 1 / (2k + 1), k <= 4m + 3 for every m counted
  real bound[kGregoryBlocks];                     // 2^-60 (8j + 9)
  constexpr GregoryTable() : reciprocal(), bound() {
    for (int k = 0; k < 4 * kGregoryDerivativeBlocks; ++k) reciprocal[k] = 1.0 / (2 * k + 1);
    for (int j = 0; j < kGregoryBlocks; ++j) bound[j] = (8 * j + 9) * 0x1p-60;
  }
};
inline constexpr GregoryTable kGregory{};

struct M3 {  // a 3 x 3 matrix by value (no pointers into lane-private arrays: the lane loops vectorise)
  real m[9];
};
__attribute__((always_inline)) inline M3 mul(const M3& A, const M3& B) {
  M3 C;
#pragma GCC unroll 3
  for (int i = 0; i < 3; ++i)
#pragma GCC unroll 3
    for (int j = 0; j < 3; ++j) C.m[i * 3 + j] = A.m[i * 3] * B.m[j] + A.m[i * 3 + 1] * B.m[3 + j] + A.m[i * 3 + 2] * B.m[6 + j];
  return C;
}

// ||A||_1, the largest column sum
__attribute__((always_inline)) inline real norm1(const M3& A) {
  const real c0 = std::abs(A.m[0]) + std::abs(A.m[3]) + std::abs(A.m[6]);
  const real c1 = std::abs(A.m[1]) + std::abs(A.m[4]) + std::abs(A.m[7]);
  const real c2 = std::abs(A.m[2]) + std::abs(A.m[5]) + std::abs(A.m[8]);
  return std::max(c0, std::max(c1, c2));
}

// Z = (A - I)(A + I)^-1 (the two factors commute; the inverse by the adjugate), ||Z||_1, the
// condition number ||A + I||_1 ||(A + I)^-1||_1 and (A + I)^-1
__attribute__((always_inline)) inline M3 gregory_z(const M3& A, real& norm, real& cond, M3& inverse) {
  M3 X, M, adj;
#pragma GCC unroll 9
  for (int e = 0; e < 9; ++e) X.m[e] = A.m[e] - (e % 4 == 0 ? 1 : 0), M.m[e] = A.m[e] + (e % 4 == 0 ? 1 : 0);
  adj3(M.m, adj.m);
  const real f = 1 / (M.m[0] * adj.m[0] + M.m[1] * adj.m[3] + M.m[2] * adj.m[6]);
#pragma GCC unroll 9
  for (int e = 0; e < 9; ++e) adj.m[e] *= f;
  const M3 Z = mul(X, adj);
  norm = norm1(Z);
  cond = norm1(M) * norm1(adj);
  inverse = adj;
  return Z;
}
__attribute__((always_inline)) inline M3 gregory_z(const M3& A, real& norm, real& cond) {
  M3 inverse;
  return gregory_z(A, norm, cond, inverse);
}

// W = Z^2 and its powers W^2, W^3, W^4 (separate values, not an array: the lane loops keep
// each in registers)
__attribute__((always_inline)) inline void gregory_powers(const M3& Z, M3& W1, M3& W2, M3& W3, M3& W4) {
  W1 = mul(Z, Z);
  W2 = mul(W1, W1);
  W3 = mul(W2, W1);
  W4 = mul(W2, W2);
}

// Whether z = ||Z||_1, r = ||W^2||_1^(1/2) and the condition number of A + I put A in the series'
// domain (false where Z is not finite)
__attribute__((always_inline)) inline bool gregory_domain(real z, real r, real cond) {
  return z <= kGregoryMaxNorm && r <= kGregoryMaxRate && cond <= kGregoryMaxCondition;
}

// m for Z (z = ||Z||_1, cond that of A + I), W = Z^2 and W^2 (see above), counted branch-free; -1
// outside the series' domain
__attribute__((always_inline)) inline real gregory_blocks(real z, real cond, const M3& W1, const M3& W2) {
  const real r = std::sqrt(norm1(W2)), r4 = (r * r) * (r * r), slack = 1 - r;
  real m = 0, t = norm1(W1) * (1 + z) * 0.5 * (r * r * r);  // ||W|| (1 + z) r^(4j + 3) / 2
#pragma GCC unroll 20
  for (int j = 0; j < kGregoryBlocks; ++j, t *= r4) m += t > kGregory.bound[j] * slack ? 1.0 : 0.0;
  return gregory_domain(z, r, cond) && m < kGregoryBlocks ? m : -1.0;
}

// one Paterson-Stockmeyer step: W^4 S + B_j
__attribute__((always_inline)) inline M3 gregory_step(const M3& W1, const M3& W2, const M3& W3, const M3& W4,
                                                      const M3& S, int j) {
  const M3 T = mul(W4, S);
  const real c1 = kGregory.reciprocal[4 * j + 1], c2 = kGregory.reciprocal[4 * j + 2], c3 = kGregory.reciprocal[4 * j + 3];
  M3 R;
#pragma GCC unroll 9
  for (int e = 0; e < 9; ++e)
    R.m[e] = T.m[e] + (W1.m[e] * c1 + W2.m[e] * c2 + W3.m[e] * c3) + (e % 4 == 0 ? kGregory.reciprocal[4 * j] : 0.0);
  return R;
}

// L = 2 Z S
__attribute__((always_inline)) inline M3 gregory_finish(const M3& Z, const M3& S) {
  M3 L = mul(Z, S);
#pragma GCC unroll 9
  for (int e = 0; e < 9; ++e) L.m[e] *= 2;
  return L;
}

// The series for one element; false (L untouched) outside its domain or where Z is not finite.
inline bool logm3_gregory(const real* A, real* L) {
  M3 Am;
  for (int e = 0; e < 9; ++e) Am.m[e] = A[e];
  real z, cond;
  const M3 Z = gregory_z(Am, z, cond);
  M3 W1, W2, W3, W4, S = {};
  gregory_powers(Z, W1, W2, W3, W4);
  const real mb = gregory_blocks(z, cond, W1, W2);
  if (mb < 0) return false;
  const int m = int(mb);
  for (int j = m; j >= 0; --j) S = gregory_step(W1, W2, W3, W4, S, j);
  const M3 Lm = gregory_finish(Z, S);
  for (int e = 0; e < 9; ++e) L[e] = Lm.m[e];
  return true;
}

// The principal logarithm L of the real 3 x 3 matrix A (see above); false where none exists.
// Near the identity by the Gregory series in double (logm3_gregory); elsewhere the Schur form in
// LogmWorking.
inline bool logm3(const real* A, real* L) {
  if (logm3_gregory(A, L)) return true;
  if (std::is_same_v<LogmWorking, real>) return Logm3<real>::logm(A, L);
  LogmWorking a[9], l[9];
  for (int i = 0; i < 9; ++i) a[i] = A[i];
  if (!Logm3<LogmWorking>::logm(a, l)) return false;
  for (int i = 0; i < 9; ++i) {
    L[i] = real(l[i]);
    if (!std::isfinite(L[i])) return false;
  }
  return true;
}

}  // namespace torchlie
