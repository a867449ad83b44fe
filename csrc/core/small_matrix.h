// Small fixed-size matrix helpers shared by every group: products, transposes, inverses, skew
// matrices. Matrices are row-major arrays of `real` (double: every element is computed in double,
// float32 / float16 / bfloat16 inputs are widened on load and rounded on store).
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

// 3-vectors by value, for the lane loops (a pointer into a lane-private array would keep a loop
// from vectorising) and the per-element formulas that share their code
struct V3 {
  double x, y, z;
};
__attribute__((always_inline)) inline V3 cr(const V3& a, const V3& b) {
  return {a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x};
}
__attribute__((always_inline)) inline double dot(const V3& a, const V3& b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
// (I + b W + c W^2) y = y + b (w x y) + c (w x (w x y)), W = w_x
__attribute__((always_inline)) inline V3 poly_apply(const V3& w, const V3& y, double b, double c) {
  const V3 x = cr(w, y), z = cr(w, x);
  return {y.x + b * x.x + c * z.x, y.y + b * x.y + c * z.y, y.z + b * x.z + c * z.z};
}

}  // namespace torchlie
