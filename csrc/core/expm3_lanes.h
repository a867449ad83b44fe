// The lane bodies of SL3 and Aff2 exp, its backward and log (groups/sl3/sl3_blocks.cpp,
// groups/aff2/aff2_blocks.cpp): the matrix exponential of hat(v) for n <= kCoeffBlock elements
// lane-wise, so that the 3 x 3 products vectorise across elements (the log at the end of the
// file). The exponential is the method of core/matrix_functions.h expm<3>: scaling to
// ||A / 2^s||_1 <= 1, the degree-18 Taylor polynomial by Paterson-Stockmeyer in As^4, s squarings.
// The squarings run for the block's largest s with each lane's result kept once its own s is
// reached (a select, so every lane's value is exactly what it would be alone); lanes with
// s > kMaxLaneSquarings (norm > 2^24) take the scalar path, a non-finite entry gives NaN.
#pragma once
// (simd/lanes.h first: its no-trapping-math pragma covers everything the block files include)
#include "simd/lanes.h"

#include <cstdint>

#include "core/generic.h"

namespace torchlie {

namespace {

constexpr int kMaxLaneSquarings = 24;

// hat(v) of lane l from the staged tangents vs[k][l] (the generator table is constexpr: its zeros
// fold away); by value, as M3
template <class G>
__attribute__((always_inline)) inline M3 hat_lane(const double (*vs)[kCoeffBlock], int l) {
  M3 h;
#pragma GCC unroll 9
  for (int e = 0; e < 9; ++e) {
    double acc = 0;
#pragma GCC unroll 8
    for (int i = 0; i < G::K; ++i)
      if (G::gens[i][e] != 0) acc += G::gens[i][e] * vs[i][l];
    h.m[e] = acc;
  }
  return h;
}

// The number of squarings s for a 1-norm: s = ceil(log2(nrm)) for 1 < nrm <= 2^kMaxLaneSquarings,
// counted branch-free from the powers of two below it (exact), and 2^-s alongside; larger or
// non-finite norms give s = kMaxLaneSquarings + 1 (the caller's scalar path)
struct LaneScaling {
  double s, scale;
};
__attribute__((always_inline)) inline LaneScaling lane_scaling(double nrm) {
  double s = 0, scale = 1, p = 1;
#pragma GCC unroll 24
  for (int k = 0; k < kMaxLaneSquarings; ++k, p *= 2) {
    const bool above = nrm > p;
    s += above ? 1.0 : 0.0;
    scale *= above ? 0.5 : 1.0;
  }
  return {nrm <= p ? s : kMaxLaneSquarings + 1.0, scale};
}

// the scalar exponential for one element, out of line (it is rare: norms above 2^24)
template <class G>
__attribute__((noinline)) void exp_scalar(const real* v, real* X) {
  G::exp(v, X);
}

template <class G, class T>
__attribute__((always_inline)) inline void expm3_block_impl(const T* v, T* X, int n) {
  constexpr int K = G::K;
  const int np = padded_lanes(n);  // every lane loop over a multiple of kLaneStep lanes (simd/dispatch.h)
  alignas(64) double vs[K][kCoeffBlock], H[9][kCoeffBlock], E[9][kCoeffBlock];
  alignas(64) double sl[kCoeffBlock];
  const uint64_t bad = nonfinite_elements(v, n, K);
  for (int l = 0; l < n; ++l)
    for (int k = 0; k < K; ++k) vs[k][l] = v[l * K + k];
  for (int l = n; l < np; ++l)
    for (int k = 0; k < K; ++k) vs[k][l] = 0;
  // hat(v) (the generator table is constexpr: its zeros fold away), the 1-norm and s
  double smax = 0;
#pragma omp simd reduction(max : smax)
  for (int l = 0; l < np; ++l) {
    const M3 h = hat_lane<G>(vs, l);
    const double c0 = std::abs(h.m[0]) + std::abs(h.m[3]) + std::abs(h.m[6]);
    const double c1 = std::abs(h.m[1]) + std::abs(h.m[4]) + std::abs(h.m[7]);
    const double c2 = std::abs(h.m[2]) + std::abs(h.m[5]) + std::abs(h.m[8]);
    const LaneScaling sc = lane_scaling(std::max(c0, std::max(c1, c2)));  // (scalar path above 2^24)
    sl[l] = sc.s;
#pragma GCC unroll 9
    for (int e = 0; e < 9; ++e) H[e][l] = h.m[e] * sc.scale;
    smax = std::max(smax, sc.s <= kMaxLaneSquarings ? sc.s : 0.0);
  }
#pragma omp simd
  for (int l = 0; l < np; ++l) {
    M3 As;
#pragma GCC unroll 9
    for (int e = 0; e < 9; ++e) As.m[e] = H[e][l];
    const M3 A2 = mul(As, As), A3 = mul(A2, As), A4 = mul(A2, A2);
    M3 Q;
#pragma GCC unroll 9
    for (int e = 0; e < 9; ++e)
      Q.m[e] = As.m[e] * kInvFactorial.v[17] + A2.m[e] * kInvFactorial.v[18] + (e % 4 == 0 ? kInvFactorial.v[16] : 0.0);
#pragma GCC unroll 4
    for (int j = 3; j >= 0; --j) {
      const M3 P = mul(A4, Q);
      const double k0 = kInvFactorial.v[4 * j], k1 = kInvFactorial.v[4 * j + 1], k2 = kInvFactorial.v[4 * j + 2],
                   k3 = kInvFactorial.v[4 * j + 3];
#pragma GCC unroll 9
      for (int e = 0; e < 9; ++e) Q.m[e] = P.m[e] + k1 * As.m[e] + k2 * A2.m[e] + k3 * A3.m[e] + (e % 4 == 0 ? k0 : 0.0);
    }
#pragma GCC unroll 9
    for (int e = 0; e < 9; ++e) E[e][l] = Q.m[e];
  }
  for (int k = 0; k < smax; ++k) {  // squarings, each lane up to its own s
#pragma omp simd
    for (int l = 0; l < np; ++l) {
      M3 Q;
#pragma GCC unroll 9
      for (int e = 0; e < 9; ++e) Q.m[e] = E[e][l];
      const M3 T2 = mul(Q, Q);
      const bool more = k < sl[l];
#pragma GCC unroll 9
      for (int e = 0; e < 9; ++e) E[e][l] = more ? T2.m[e] : Q.m[e];
    }
  }
  for (int l = 0; l < n; ++l) {
    if (bad >> l & 1) {
      for (int e = 0; e < 9; ++e) X[l * 9 + e] = std::numeric_limits<T>::quiet_NaN();
      continue;
    }
    if (sl[l] > kMaxLaneSquarings) {  // a huge norm: the scalar expm with its own s
      real vb[K], Xb[9];
      for (int k = 0; k < K; ++k) vb[k] = vs[k][l];
      exp_scalar<G>(vb, Xb);
      for (int e = 0; e < 9; ++e) X[l * 9 + e] = static_cast<T>(Xb[e]);
      continue;
    }
    for (int e = 0; e < 9; ++e) X[l * 9 + e] = static_cast<T>(E[e][l]);
    if constexpr (G::kAffine) X[l * 9 + 6] = 0, X[l * 9 + 7] = 0, X[l * 9 + 8] = 1;  // exact row
  }
}

// exp backward: gv_i = <G_i, L(A^T, g)> (d exp(A)[dA] = L(A, dA), whose adjoint in the Frobenius
// product is L(A^T, .)), A = hat(v), with the Frechet derivative L of the same scaled Taylor
// polynomial and squarings, differentiated product by product (Al-Mohy and Higham 2009):
// d(PQ) = dP Q + P dQ, d(Q^2) = Q dQ + dQ Q. The scaling is to ||B / 2^s||_1 <= 1/2 here: the
// derivative of the omitted terms is bounded by sum_{m>=18} r^m / m! (1/18! ~ 1.6e-16 at r = 1,
// 5e-22 at r = 1/2), so one more squaring buys the last digit. Lanes with a huge norm take the
// scalar path (Generic::exp_backward, jr by the series of ad_v), a non-finite input gives NaN.
// the scalar formula for one element, out of line (it is rare)
template <class G>
__attribute__((noinline)) void exp_backward_scalar(const real* v, const real* X, const real* g, real* gv) {
  Generic<G>::exp_backward(v, X, g, gv);
}

template <class G, class T>
__attribute__((always_inline)) inline void expm3_backward_block_impl(const T* v, const T* X, const T* g, T* gv, int n) {
  constexpr int K = G::K;
  const int np = padded_lanes(n);  // as above
  alignas(64) double vs[K][kCoeffBlock], Bm[9][kCoeffBlock], Em[9][kCoeffBlock], sl[kCoeffBlock];
  const uint64_t bad = nonfinite_elements(v, n, K) | nonfinite_elements(g, n, 9);
  for (int l = 0; l < n; ++l) {
    for (int k = 0; k < K; ++k) vs[k][l] = v[l * K + k];
    for (int e = 0; e < 9; ++e) Em[e][l] = g[l * 9 + e];
  }
  for (int l = n; l < np; ++l) {
    for (int k = 0; k < K; ++k) vs[k][l] = 0;
    for (int e = 0; e < 9; ++e) Em[e][l] = 0;
  }
  // B = hat(v)^T, its 1-norm (the largest row sum of hat(v)) and s; E = g / 2^s alongside
  double smax = 0;
#pragma GCC ivdep
  for (int l = 0; l < np; ++l) {
    const M3 h = hat_lane<G>(vs, l);
    const double r0 = std::abs(h.m[0]) + std::abs(h.m[1]) + std::abs(h.m[2]);
    const double r1 = std::abs(h.m[3]) + std::abs(h.m[4]) + std::abs(h.m[5]);
    const double r2 = std::abs(h.m[6]) + std::abs(h.m[7]) + std::abs(h.m[8]);
    const LaneScaling sc = lane_scaling(2 * std::max(r0, std::max(r1, r2)));  // scale 2 ||B|| to <= 1
    sl[l] = sc.s;
#pragma GCC unroll 9
    for (int e = 0; e < 9; ++e) Bm[e][l] = h.m[e % 3 * 3 + e / 3] * sc.scale;  // transposed
#pragma GCC unroll 9
    for (int e = 0; e < 9; ++e) Em[e][l] *= sc.scale;
  }
  for (int l = 0; l < n; ++l) smax = std::max(smax, sl[l] <= kMaxLaneSquarings ? sl[l] : 0.0);
  // the polynomial and its derivative: Bm <- exp(Bs), Em <- L(Bs, Es)
#pragma GCC ivdep
  for (int l = 0; l < np; ++l) {
    M3 Bs, D1;
#pragma GCC unroll 9
    for (int e = 0; e < 9; ++e) Bs.m[e] = Bm[e][l], D1.m[e] = Em[e][l];
    const M3 B2 = mul(Bs, Bs), B3 = mul(B2, Bs), B4 = mul(B2, B2);
    M3 D2 = mul(Bs, D1), D3, D4;
    {
      const M3 t = mul(D1, Bs);
#pragma GCC unroll 9
      for (int e = 0; e < 9; ++e) D2.m[e] += t.m[e];
    }
    {
      const M3 t1 = mul(B2, D1), t2 = mul(D2, Bs);
#pragma GCC unroll 9
      for (int e = 0; e < 9; ++e) D3.m[e] = t1.m[e] + t2.m[e];
    }
    {
      const M3 t1 = mul(B2, D2), t2 = mul(D2, B2);
#pragma GCC unroll 9
      for (int e = 0; e < 9; ++e) D4.m[e] = t1.m[e] + t2.m[e];
    }
    M3 Q, dQ;
#pragma GCC unroll 9
    for (int e = 0; e < 9; ++e) {
      Q.m[e] = Bs.m[e] * kInvFactorial.v[17] + B2.m[e] * kInvFactorial.v[18] + (e % 4 == 0 ? kInvFactorial.v[16] : 0.0);
      dQ.m[e] = D1.m[e] * kInvFactorial.v[17] + D2.m[e] * kInvFactorial.v[18];
    }
#pragma GCC unroll 4
    for (int j = 3; j >= 0; --j) {
      const M3 P = mul(B4, Q), dP1 = mul(D4, Q), dP2 = mul(B4, dQ);
      const double k0 = kInvFactorial.v[4 * j], k1 = kInvFactorial.v[4 * j + 1], k2 = kInvFactorial.v[4 * j + 2],
                   k3 = kInvFactorial.v[4 * j + 3];
#pragma GCC unroll 9
      for (int e = 0; e < 9; ++e) {
        Q.m[e] = P.m[e] + k1 * Bs.m[e] + k2 * B2.m[e] + k3 * B3.m[e] + (e % 4 == 0 ? k0 : 0.0);
        dQ.m[e] = (dP1.m[e] + dP2.m[e]) + k1 * D1.m[e] + k2 * D2.m[e] + k3 * D3.m[e];
      }
    }
#pragma GCC unroll 9
    for (int e = 0; e < 9; ++e) Bm[e][l] = Q.m[e], Em[e][l] = dQ.m[e];
  }
  for (int k = 0; k < smax; ++k) {  // squarings, each lane up to its own s
#pragma GCC ivdep
    for (int l = 0; l < np; ++l) {
      M3 Q, dQ;
#pragma GCC unroll 9
      for (int e = 0; e < 9; ++e) Q.m[e] = Bm[e][l], dQ.m[e] = Em[e][l];
      const M3 Q2 = mul(Q, Q), t1 = mul(Q, dQ), t2 = mul(dQ, Q);
      const bool more = k < sl[l];
#pragma GCC unroll 9
      for (int e = 0; e < 9; ++e) {
        Bm[e][l] = more ? Q2.m[e] : Q.m[e];
        Em[e][l] = more ? t1.m[e] + t2.m[e] : dQ.m[e];
      }
    }
  }
  for (int l = 0; l < n; ++l) {
    if (bad >> l & 1) {
      for (int k = 0; k < K; ++k) gv[l * K + k] = std::numeric_limits<T>::quiet_NaN();
      continue;
    }
    if (sl[l] > kMaxLaneSquarings) {  // a huge norm: the scalar formula
      real vb[K], Xb[9], gb[9], gvb[K];
      for (int k = 0; k < K; ++k) vb[k] = vs[k][l];
      for (int e = 0; e < 9; ++e) Xb[e] = X[l * 9 + e], gb[e] = g[l * 9 + e];
      exp_backward_scalar<G>(vb, Xb, gb, gvb);
      for (int k = 0; k < K; ++k) gv[l * K + k] = static_cast<T>(gvb[k]);
      continue;
    }
    // gv_k = <G_k, L> (hat transposed; the zeros of the constexpr table fold away)
#pragma GCC unroll 8
    for (int k = 0; k < K; ++k) {
      double acc = 0;
#pragma GCC unroll 9
      for (int e = 0; e < 9; ++e)
        if (G::gens[k][e] != 0) acc += G::gens[k][e] * Em[e][l];
      gv[l * K + k] = static_cast<T>(acc);
    }
  }
}

// the 3 x 3 matrix of lane l from lane-major storage A[e][l], by value
__attribute__((always_inline)) inline M3 lane_m3(const double (*A)[kCoeffBlock], int l) {
  M3 a;
#pragma GCC unroll 9
  for (int e = 0; e < 9; ++e) a.m[e] = A[e][l];
  return a;
}

// the scalar logarithm for one element, out of line (the elements outside the series' domain)
template <class G>
__attribute__((noinline)) void log_scalar(const real* X, real* v) {
  G::log(X, v);
}

// log of n <= kCoeffBlock elements (n x 3 x 3 -> n x K): the Gregory series of
// core/matrix_functions.h (gregory_z, gregory_blocks, gregory_powers, gregory_step,
// gregory_finish) lane-wise. The Paterson-Stockmeyer steps run for the block's largest m with the
// steps above each lane's own m skipped (a select: every lane's value is what it would be alone);
// lanes outside the series' domain take the scalar logarithm (the Schur form), a non-finite input
// gives NaN.
template <class G, class T>
__attribute__((always_inline)) inline void logm3_block_impl(const T* X, T* v, int n) {
  constexpr int K = G::K;
  const int np = padded_lanes(n);  // as above
  alignas(64) double Zs[9][kCoeffBlock], Ss[9][kCoeffBlock], W1s[9][kCoeffBlock], W2s[9][kCoeffBlock],
      W3s[9][kCoeffBlock], W4s[9][kCoeffBlock], ml[kCoeffBlock];
  const uint64_t bad = nonfinite_elements(X, n, 9);
  for (int l = 0; l < n; ++l)
    for (int e = 0; e < 9; ++e) Ss[e][l] = X[l * 9 + e];
  for (int l = n; l < np; ++l)  // padding: the identity (Z = 0, m = 0)
    for (int e = 0; e < 9; ++e) Ss[e][l] = e % 4 == 0 ? 1 : 0;
  // Z, its powers and each lane's m (-1 outside the domain); S = 0
  double mmax = 0;
#pragma omp simd reduction(max : mmax)
  for (int l = 0; l < np; ++l) {
    const M3 A = lane_m3(Ss, l);
    double z, cond;
    const M3 Z = gregory_z(A, z, cond);
    M3 W1, W2, W3, W4;
    gregory_powers(Z, W1, W2, W3, W4);
    const double m = gregory_blocks(z, cond, W1, W2);
    ml[l] = m;
    mmax = std::max(mmax, m);
#pragma GCC unroll 9
    for (int e = 0; e < 9; ++e) {
      Zs[e][l] = Z.m[e], Ss[e][l] = 0;
      W1s[e][l] = W1.m[e], W2s[e][l] = W2.m[e], W3s[e][l] = W3.m[e], W4s[e][l] = W4.m[e];
    }
  }
  for (int j = int(mmax); j >= 0; --j) {
#pragma omp simd
    for (int l = 0; l < np; ++l) {
      const M3 S = lane_m3(Ss, l);
      const M3 R = gregory_step(lane_m3(W1s, l), lane_m3(W2s, l), lane_m3(W3s, l), lane_m3(W4s, l), S, j);
      const bool step = j <= ml[l];
#pragma GCC unroll 9
      for (int e = 0; e < 9; ++e) Ss[e][l] = step ? R.m[e] : S.m[e];
    }
  }
#pragma omp simd
  for (int l = 0; l < np; ++l) {
    const M3 L = gregory_finish(lane_m3(Zs, l), lane_m3(Ss, l));
#pragma GCC unroll 9
    for (int e = 0; e < 9; ++e) Zs[e][l] = L.m[e];
  }
  for (int l = 0; l < n; ++l) {
    real Lb[9], vb[K];
    if (bad >> l & 1) {
      for (int k = 0; k < K; ++k) v[l * K + k] = std::numeric_limits<T>::quiet_NaN();
      continue;
    }
    if (ml[l] < 0) {  // outside the series' domain: the scalar logarithm
      for (int e = 0; e < 9; ++e) Lb[e] = X[l * 9 + e];
      log_scalar<G>(Lb, vb);
    } else {
      for (int e = 0; e < 9; ++e) Lb[e] = Zs[e][l];
      Generic<G>::vee(Lb, vb);
    }
    for (int k = 0; k < K; ++k) v[l * K + k] = static_cast<T>(vb[k]);
  }
}

// the scalar log backward for one element, out of line (the elements outside the series' domain)
template <class G>
__attribute__((noinline)) void log_backward_scalar(const real* X, const real* v, const real* g, real* gX) {
  Generic<G>::log_backward(X, v, g, gX);
}

__attribute__((always_inline)) inline M3 add(const M3& A, const M3& B) {
  M3 C;
#pragma GCC unroll 9
  for (int e = 0; e < 9; ++e) C.m[e] = A.m[e] + B.m[e];
  return C;
}
// d(PQ) = dP Q + P dQ
__attribute__((always_inline)) inline M3 mul_derivative(const M3& P, const M3& dP, const M3& Q, const M3& dQ) {
  return add(mul(dP, Q), mul(P, dQ));
}

// log backward of n <= kCoeffBlock elements: gX = X^-T vee_star(w), w = jr_inv(v)^T g, as
// Generic::log_backward, with w from the Frechet derivative L of the logarithm instead of jr_inv:
// log(X exp(hat xi)) = log X + hat(jr_inv(v) xi) + O(xi^2), so jr_inv(v) xi = vee(L(X, X hat xi)),
// and L(X, .)'s adjoint in the Frobenius product is L(X^T, .), hence w = hat^T(X^T M) with
// M = L(X^T, vee_star(g)). M is the Gregory series of A = X^T (core/matrix_functions.h)
// differentiated product by product in the direction E = vee_star(g):
//   dZ = 2 (A + I)^-1 E (A + I)^-1,  d(PQ) = dP Q + P dQ,  dL = 2 (dZ S + Z dS).
// Its omitted terms: with ||W^i|| <= C r^i (C = max(1, ||W|| / r), i >= 0), d(W^k) is below
// k C^2 r^(k-1) ||dW||, so past term n the error of dL is below
// (||dZ|| C r + z C^2 ||dW||) r^n / (1 - r); the block count m is the first that puts it below
// 2^-56 ||E|| e^-Lb, Lb = 2 z (1 + C r / (3 (1 - r))) >= ||L||, a lower bound of ||M||
// (||L(A, E)|| >= ||E|| / ||L_exp(L)|| >= ||E|| e^-||L||). Lanes outside the series' domain (of
// X^T) or past kGregoryDerivativeBlocks take the scalar formula, a non-finite operand gives NaN.
template <class G, class T>
__attribute__((always_inline)) inline void logm3_backward_block_impl(const T* X, const T* v, const T* g, T* gX,
                                                                     int n) {
  constexpr int K = G::K;
  const int np = padded_lanes(n);  // as above
  alignas(64) double Zs[9][kCoeffBlock], dZs[9][kCoeffBlock], Ss[9][kCoeffBlock], dSs[9][kCoeffBlock],
      W1s[9][kCoeffBlock], W2s[9][kCoeffBlock], W3s[9][kCoeffBlock], W4s[9][kCoeffBlock], dW1s[9][kCoeffBlock],
      dW2s[9][kCoeffBlock], dW3s[9][kCoeffBlock], dW4s[9][kCoeffBlock], zl[kCoeffBlock], wl[kCoeffBlock],
      rl[kCoeffBlock], dzl[kCoeffBlock], dwl[kCoeffBlock], el[kCoeffBlock], cl[kCoeffBlock], ml[kCoeffBlock];
  const uint64_t bad = nonfinite_elements(X, n, 9) | nonfinite_elements(v, n, K) | nonfinite_elements(g, n, K);
  // A = X^T in Ss, E = vee_star(g) in dSs
  for (int l = 0; l < n; ++l) {
    real gb[K], Eb[9];
    for (int k = 0; k < K; ++k) gb[k] = g[l * K + k];
    Generic<G>::vee_star(gb, Eb);
    for (int e = 0; e < 9; ++e) Ss[e][l] = X[l * 9 + e % 3 * 3 + e / 3], dSs[e][l] = Eb[e];
  }
  for (int l = n; l < np; ++l)  // padding: A = I, E = 0 (m = 0)
    for (int e = 0; e < 9; ++e) Ss[e][l] = e % 4 == 0 ? 1 : 0, dSs[e][l] = 0;
  // Z, dZ, the powers of W = Z^2 and their derivatives, the norms; S = dS = 0
#pragma omp simd
  for (int l = 0; l < np; ++l) {
    const M3 A = lane_m3(Ss, l), E = lane_m3(dSs, l);
    double z, cond;
    M3 Ai;
    const M3 Z = gregory_z(A, z, cond, Ai);
    M3 dZ = mul(mul(Ai, E), Ai);
#pragma GCC unroll 9
    for (int e = 0; e < 9; ++e) dZ.m[e] *= 2;
    M3 W1, W2, W3, W4;
    gregory_powers(Z, W1, W2, W3, W4);
    const M3 dW1 = mul_derivative(Z, dZ, Z, dZ), dW2 = mul_derivative(W1, dW1, W1, dW1),
             dW3 = mul_derivative(W2, dW2, W1, dW1), dW4 = mul_derivative(W2, dW2, W2, dW2);
    zl[l] = z, wl[l] = norm1(W1), rl[l] = std::sqrt(norm1(W2)), dzl[l] = norm1(dZ), dwl[l] = norm1(dW1);
    el[l] = norm1(E), cl[l] = cond;
#pragma GCC unroll 9
    for (int e = 0; e < 9; ++e) {
      Zs[e][l] = Z.m[e], dZs[e][l] = dZ.m[e], Ss[e][l] = 0, dSs[e][l] = 0;
      W1s[e][l] = W1.m[e], W2s[e][l] = W2.m[e], W3s[e][l] = W3.m[e], W4s[e][l] = W4.m[e];
      dW1s[e][l] = dW1.m[e], dW2s[e][l] = dW2.m[e], dW3s[e][l] = dW3.m[e], dW4s[e][l] = dW4.m[e];
    }
  }
  // each lane's m (-1: the scalar formula), see above
  double mmax = 0;
  for (int l = 0; l < np; ++l) {
    ml[l] = -1;
    if (!gregory_domain(zl[l], rl[l], cl[l])) continue;
    // r raised to 1e-4 where smaller: the bound ||W^i|| <= ||W|| r^(i-1) holds for any larger r,
    // and C stays finite where W^2 = 0
    const double r = std::max(rl[l], 1e-4), z = zl[l], C = std::max(1.0, wl[l] / r), r4 = (r * r) * (r * r);
    const double Lb = 2 * z * (1 + C * r / (3 * (1 - r)));
    const double threshold = 0x1p-56 * el[l] * std::exp(-Lb);
    double t = (dzl[l] * C * r + z * C * C * dwl[l]) / (1 - r) * (r * r * r), m = 0;
    for (int j = 0; j < kGregoryDerivativeBlocks && t > threshold; ++j, t *= r4) m += 1;
    if (m < kGregoryDerivativeBlocks) ml[l] = m, mmax = std::max(mmax, m);
  }
  for (int j = int(mmax); j >= 0; --j) {
#pragma omp simd
    for (int l = 0; l < np; ++l) {
      const M3 S = lane_m3(Ss, l), dS = lane_m3(dSs, l);
      const M3 W1 = lane_m3(W1s, l), W2 = lane_m3(W2s, l), W3 = lane_m3(W3s, l), W4 = lane_m3(W4s, l);
      const M3 R = gregory_step(W1, W2, W3, W4, S, j);
      const M3 T1 = mul_derivative(W4, lane_m3(dW4s, l), S, dS), dW1 = lane_m3(dW1s, l), dW2 = lane_m3(dW2s, l),
               dW3 = lane_m3(dW3s, l);
      const double c1 = kGregory.reciprocal[4 * j + 1], c2 = kGregory.reciprocal[4 * j + 2],
                   c3 = kGregory.reciprocal[4 * j + 3];
      const bool step = j <= ml[l];
#pragma GCC unroll 9
      for (int e = 0; e < 9; ++e) {
        const double dR = T1.m[e] + (dW1.m[e] * c1 + dW2.m[e] * c2 + dW3.m[e] * c3);
        Ss[e][l] = step ? R.m[e] : S.m[e];
        dSs[e][l] = step ? dR : dS.m[e];
      }
    }
  }
  // M = dL = 2 (dZ S + Z dS), in dZs
#pragma omp simd
  for (int l = 0; l < np; ++l) {
    M3 M = mul_derivative(lane_m3(Zs, l), lane_m3(dZs, l), lane_m3(Ss, l), lane_m3(dSs, l));
#pragma GCC unroll 9
    for (int e = 0; e < 9; ++e) dZs[e][l] = 2 * M.m[e];
  }
  for (int l = 0; l < n; ++l) {
    real Xb[9], gXb[9];
    for (int e = 0; e < 9; ++e) Xb[e] = X[l * 9 + e];
    if (bad >> l & 1) {
      for (int e = 0; e < 9; ++e) gX[l * 9 + e] = std::numeric_limits<T>::quiet_NaN();
      continue;
    }
    if (ml[l] < 0) {
      real vb[K], gb[K];
      for (int k = 0; k < K; ++k) vb[k] = v[l * K + k], gb[k] = g[l * K + k];
      log_backward_scalar<G>(Xb, vb, gb, gXb);
    } else {
      // w = hat^T(X^T M), then gX = X^-T vee_star(w) (Generic::log_backward)
      real M[9], P[9], w[K], Wm[9], Y[9];
      for (int e = 0; e < 9; ++e) M[e] = dZs[e][l];
      matmul_tn<3, 3, 3>(Xb, M, P);
      Generic<G>::hat_transpose(P, w);
      Generic<G>::vee_star(w, Wm);
      G::inv(Xb, Y);
      matmul_tn<3, 3, 3>(Y, Wm, gXb);
    }
    for (int e = 0; e < 9; ++e) gX[l * 9 + e] = static_cast<T>(gXb[e]);
  }
}

template <class G, class T>
TORCHLIE_LANE_BODY(Expm3Lanes, (const T* v, T* X, int n), expm3_block_impl<G, T>(v, X, n));
template <class G, class T>
TORCHLIE_LANE_BODY(Expm3BackwardLanes, (const T* v, const T* X, const T* g, T* gv, int n),
                   expm3_backward_block_impl<G, T>(v, X, g, gv, n));
template <class G, class T>
TORCHLIE_LANE_BODY(Logm3Lanes, (const T* X, T* v, int n), logm3_block_impl<G, T>(X, v, n));
template <class G, class T>
TORCHLIE_LANE_BODY(Logm3BackwardLanes, (const T* X, const T* v, const T* g, T* gX, int n),
                   logm3_backward_block_impl<G, T>(X, v, g, gX, n));

}  // namespace

}  // namespace torchlie
