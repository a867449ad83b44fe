// Matrix functions of small real matrices: exp (and phi) by scaling and squaring, the 3 x 3
// principal logarithm by inverse scaling and squaring, and the test for its existence.
#pragma once

#include "core/series.h"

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

