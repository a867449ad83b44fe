// The point action of the 4 x 4 groups (SE3, Sim3) on Euclidean points lane-wise: out =
// q_0..2 / q_3 with q = X [p; 1] (Generic<G>::act, core/generic.h), its Jacobian
// (Generic<G>::act_jacobian) and their backward, for blocks of n <= kCoeffBlock contiguous
// elements X (n, 4, 4), p (n, 3). The AVX2 / AVX-512 instances move four elements at a
// time through registers (StagingAvx2: the matrices by 4 x 4 transposes, one Lane4 per entry), the
// baseline one element at a time; both form every product and sum in the order of the generic
// formulas (matmul<4, 4, 1>'s accumulation; the same roundings and fused multiply-adds as the
// per-element loop's instance for the same instruction set: the results are bit-identical to it). An element with a non-finite entry in any operand gets an
// all-NaN result. The four-element steps are functions, not lambdas: a lambda's body does not
// inherit the instance's target attribute, and the staging intrinsics would be called out of line
// (2-3x slower).
#pragma once
#include "simd/lanes.h"

namespace torchlie {

// q = X [p; 1] for one lane (V = double) or four (V = Lane4): the entries x[4 i + j], the sum
// 0 + x_i0 p0 + x_i1 p1 + x_i2 p2 + x_i3 of matmul's accumulation (its last product is by 1)
template <class V>
__attribute__((always_inline)) inline void act4_q(const V* x, const V* p, V* q) {
  for (int i = 0; i < 4; ++i) {
    V acc = V{} + x[4 * i] * p[0];
    acc = acc + x[4 * i + 1] * p[1];
    acc = acc + x[4 * i + 2] * p[2];
    q[i] = acc + x[4 * i + 3];
  }
}

// From the gradient gq w.r.t. q to gX = gq [p; 1]^T and gp = (X^T gq)_0..2 (Generic<G>::q_backward)
template <class V>
__attribute__((always_inline)) inline void act4_q_backward(const V* x, const V* p, const V* gq, V* gX, V* gp) {
  for (int i = 0; i < 4; ++i) {
    for (int j = 0; j < 3; ++j) gX[4 * i + j] = gq[i] * p[j];
    gX[4 * i + 3] = gq[i];
  }
  for (int i = 0; i < 3; ++i) {
    V acc = V{} + x[i] * gq[0];
    acc = acc + x[4 + i] * gq[1];
    acc = acc + x[8 + i] * gq[2];
    gp[i] = acc + x[12 + i] * gq[3];
  }
}

// Generic<G>::act_backward for the same elements and a gradient g (n, 3): with iw = 1 / q_3,
// gq = (g iw, -(g . q_0..2) iw^2), then act4_q_backward
template <class V>
__attribute__((always_inline)) inline void act4_backward(const V* x, const V* p, const V* g, V* gX, V* gp) {
  V q[4], gq[4];
  act4_q(x, p, q);
  const V iw = 1.0 / q[3];
  V s = V{} + g[0] * q[0];
  s = s + g[1] * q[1];
  s = s + g[2] * q[2];
  for (int i = 0; i < 3; ++i) gq[i] = g[i] * iw;
  gq[3] = -s * iw * iw;
  act4_q_backward(x, p, gq, gX, gp);
}

// r = G_k q and r = G_k^T q (matmul<4, 4, 1> / matmul_tn of the generator; its entries are 0 and
// +-1, so every product is exact and the sums are those of the per-element formula)
template <class G, class V>
__attribute__((always_inline)) inline void gen_apply(int k, const V* q, V* r) {
  for (int i = 0; i < 4; ++i) {
    V acc = V{} + G::gens[k][4 * i] * q[0];
    for (int j = 1; j < 4; ++j) acc = acc + G::gens[k][4 * i + j] * q[j];
    r[i] = acc;
  }
}
template <class G, class V>
__attribute__((always_inline)) inline void gen_transpose_apply(int k, const V* q, V* r) {
  for (int i = 0; i < 4; ++i) {
    V acc = V{} + G::gens[k][i] * q[0];
    for (int j = 1; j < 4; ++j) acc = acc + G::gens[k][4 * j + i] * q[j];
    r[i] = acc;
  }
}

// Generic<G>::act_jacobian: J[a K + k] = (r_k[a] - q_a iw r_k[3]) iw, r_k = G_k q, iw = 1 / q_3
template <class G, class V>
__attribute__((always_inline)) inline void act4_jacobian(const V* x, const V* p, V* J) {
  constexpr int K = G::K;
  V q[4], r[K][4];
  act4_q(x, p, q);
#pragma GCC unroll 8
  for (int k = 0; k < K; ++k) gen_apply<G>(k, q, r[k]);
  const V iw = 1.0 / q[3];
  for (int a = 0; a < 3; ++a)
#pragma GCC unroll 8
    for (int k = 0; k < K; ++k) J[a * K + k] = (r[k][a] - q[a] * iw * r[k][3]) * iw;
}

// Generic<G>::act_jacobian_backward: the gradient gJ (3 x K) back to gq, then act4_q_backward
template <class G, class V>
__attribute__((always_inline)) inline void act4_jacobian_backward(const V* x, const V* p, const V* gJ, V* gX, V* gp) {
  constexpr int K = G::K;
  V q[4], r[K][4], gq[4] = {V{}, V{}, V{}, V{}};
  act4_q(x, p, q);
#pragma GCC unroll 8
  for (int k = 0; k < K; ++k) gen_apply<G>(k, q, r[k]);
  const V iw = 1.0 / q[3], iw2 = iw * iw;
#pragma GCC unroll 8
  for (int k = 0; k < K; ++k) {
    V s = V{}, gr[4] = {V{}, V{}, V{}, V{}}, t[4];
    for (int a = 0; a < 3; ++a) {
      const V G_ak = gJ[a * K + k];
      gr[a] = G_ak * iw;
      s = s + G_ak * q[a];
      gq[a] = gq[a] - G_ak * r[k][3] * iw2;
      gq[3] = gq[3] + G_ak * (-r[k][a] * iw2 + 2.0 * q[a] * r[k][3] * iw2 * iw);
    }
    gr[3] = -s * iw2;
    gen_transpose_apply<G>(k, gr, t);
    for (int i = 0; i < 4; ++i) gq[i] = gq[i] + t[i];
  }
  act4_q_backward(x, p, gq, gX, gp);
}

// z + sum_k x_k * 0: zero, or NaN in the lanes where one of the m entries is not finite; 1 plus
// it is the factor that keeps a lane's results (x 1) or makes them NaN
template <class V>
__attribute__((always_inline)) inline V nonfinite_sum(const V* x, int m, V z) {
  for (int k = 0; k < m; ++k) z = z + x[k] * 0.0;
  return z;
}

// Padded copies of the last 1..3 of n elements: m = n - l elements from src (e entries each) into
// dst, which holds four; the padding is identity matrices (matrix: e = 16) or zeros
template <class T>
__attribute__((always_inline)) inline void pad_copy4(const T* src, int e, int m, T* dst, bool matrix = false) {
  for (int k = 0; k < 4 * e; ++k) dst[k] = matrix ? T(k % 5 == 0) : T(0);
  for (int k = 0; k < m * e; ++k) dst[k] = src[k];
}

// The act and act backward of four elements through registers (the instances with Stg::kTransposes)
template <class T, class Stg>
__attribute__((always_inline)) inline void act4_four(const T* X, const T* p, T* out) {
  Lane4 x[16], pv[3], q[4];
  Stg::template load_elements4<16>(X, x);
  Stg::load_points4(p, pv);
  const Lane4 keep = 1.0 + nonfinite_sum(x, 16, nonfinite_sum(pv, 3, Lane4{}));
  act4_q(x, pv, q);
  const Lane4 iw = 1.0 / q[3];
  Lane4 r[3];
  for (int i = 0; i < 3; ++i) r[i] = q[i] * iw * keep;
  Stg::store_points4(r, out);
}
template <class T, class Stg>
__attribute__((always_inline)) inline void act4_backward_four(const T* X, const T* p, const T* g, T* gX, T* gp) {
  Lane4 x[16], pv[3], gv[3], gx[16], gpv[3];
  Stg::template load_elements4<16>(X, x);
  Stg::load_points4(p, pv);
  Stg::load_points4(g, gv);
  const Lane4 keep = 1.0 + nonfinite_sum(x, 16, nonfinite_sum(gv, 3, nonfinite_sum(pv, 3, Lane4{})));
  act4_backward(x, pv, gv, gx, gpv);
  for (int k = 0; k < 16; ++k) gx[k] = gx[k] * keep;
  for (int k = 0; k < 3; ++k) gpv[k] = gpv[k] * keep;
  Stg::template store_elements4<16>(gx, gX);
  Stg::store_points4(gpv, gp);
}

template <class T, class Stg>
__attribute__((always_inline)) inline void act4_block_impl(const T* X, const T* p, T* out, int n) {
  if constexpr (Stg::kTransposes) {
    int l = 0;
    for (; l + 4 <= n; l += 4) act4_four<T, Stg>(X + 16 * l, p + 3 * l, out + 3 * l);
    if (l < n) {
      T Xp[64], pp[12], op[12];
      pad_copy4(X + 16 * l, 16, n - l, Xp, true), pad_copy4(p + 3 * l, 3, n - l, pp);
      act4_four<T, Stg>(Xp, pp, op);
      for (int k = 0; k < (n - l) * 3; ++k) out[3 * l + k] = op[k];
    }
  } else {
    for (int l = 0; l < n; ++l) {
      double x[16], pv[3], q[4];
      for (int k = 0; k < 16; ++k) x[k] = X[16 * l + k];
      for (int k = 0; k < 3; ++k) pv[k] = p[3 * l + k];
      const double keep = 1.0 + nonfinite_sum(x, 16, nonfinite_sum(pv, 3, 0.0));
      act4_q(x, pv, q);
      const double iw = 1.0 / q[3];
      for (int i = 0; i < 3; ++i) out[3 * l + i] = static_cast<T>(q[i] * iw * keep);
    }
  }
}

template <class T, class Stg>
__attribute__((always_inline)) inline void act4_backward_block_impl(const T* X, const T* p, const T* g, T* gX, T* gp,
                                                                    int n) {
  if constexpr (Stg::kTransposes) {
    int l = 0;
    for (; l + 4 <= n; l += 4) act4_backward_four<T, Stg>(X + 16 * l, p + 3 * l, g + 3 * l, gX + 16 * l, gp + 3 * l);
    if (l < n) {
      T Xp[64], pp[12], gg[12], gXp[64], gpp[12];
      pad_copy4(X + 16 * l, 16, n - l, Xp, true), pad_copy4(p + 3 * l, 3, n - l, pp), pad_copy4(g + 3 * l, 3, n - l, gg);
      act4_backward_four<T, Stg>(Xp, pp, gg, gXp, gpp);
      for (int k = 0; k < (n - l) * 16; ++k) gX[16 * l + k] = gXp[k];
      for (int k = 0; k < (n - l) * 3; ++k) gp[3 * l + k] = gpp[k];
    }
  } else {
    for (int l = 0; l < n; ++l) {
      double x[16], pv[3], gv[3], gx[16], gpv[3];
      for (int k = 0; k < 16; ++k) x[k] = X[16 * l + k];
      for (int k = 0; k < 3; ++k) pv[k] = p[3 * l + k], gv[k] = g[3 * l + k];
      const double keep = 1.0 + nonfinite_sum(x, 16, nonfinite_sum(gv, 3, nonfinite_sum(pv, 3, 0.0)));
      act4_backward(x, pv, gv, gx, gpv);
      for (int k = 0; k < 16; ++k) gX[16 * l + k] = static_cast<T>(gx[k] * keep);
      for (int k = 0; k < 3; ++k) gp[3 * l + k] = static_cast<T>(gpv[k] * keep);
    }
  }
}

template <class G, class T, class Stg>
__attribute__((always_inline)) inline void act4_jacobian_four(const T* X, const T* p, T* J) {
  constexpr int M = 3 * G::K;
  Lane4 x[16], pv[3], jv[M];
  Stg::template load_elements4<16>(X, x);
  Stg::load_points4(p, pv);
  const Lane4 keep = 1.0 + nonfinite_sum(x, 16, nonfinite_sum(pv, 3, Lane4{}));
  act4_jacobian<G>(x, pv, jv);
  for (int k = 0; k < M; ++k) jv[k] = jv[k] * keep;
  Stg::template store_elements4<M>(jv, J);
}
template <class G, class T, class Stg>
__attribute__((always_inline)) inline void act4_jacobian_backward_four(const T* X, const T* p, const T* gJ, T* gX,
                                                                       T* gp) {
  constexpr int M = 3 * G::K;
  Lane4 x[16], pv[3], gj[M], gx[16], gpv[3];
  Stg::template load_elements4<16>(X, x);
  Stg::load_points4(p, pv);
  Stg::template load_elements4<M>(gJ, gj);
  const Lane4 keep = 1.0 + nonfinite_sum(x, 16, nonfinite_sum(gj, M, nonfinite_sum(pv, 3, Lane4{})));
  act4_jacobian_backward<G>(x, pv, gj, gx, gpv);
  for (int k = 0; k < 16; ++k) gx[k] = gx[k] * keep;
  for (int k = 0; k < 3; ++k) gpv[k] = gpv[k] * keep;
  Stg::template store_elements4<16>(gx, gX);
  Stg::store_points4(gpv, gp);
}

// act_jacobian (J (n, 3, K)) and its backward of n elements of a 4 x 4 group G
template <class G, class T, class Stg>
__attribute__((always_inline)) inline void act4_jacobian_block_impl(const T* X, const T* p, T* J, int n) {
  constexpr int M = 3 * G::K;
  if constexpr (Stg::kTransposes) {
    int l = 0;
    for (; l + 4 <= n; l += 4) act4_jacobian_four<G, T, Stg>(X + 16 * l, p + 3 * l, J + M * l);
    if (l < n) {
      T Xp[64], pp[12], Jp[4 * M];
      pad_copy4(X + 16 * l, 16, n - l, Xp, true), pad_copy4(p + 3 * l, 3, n - l, pp);
      act4_jacobian_four<G, T, Stg>(Xp, pp, Jp);
      for (int k = 0; k < (n - l) * M; ++k) J[M * l + k] = Jp[k];
    }
  } else {
    for (int l = 0; l < n; ++l) {
      double x[16], pv[3], jv[M];
      for (int k = 0; k < 16; ++k) x[k] = X[16 * l + k];
      for (int k = 0; k < 3; ++k) pv[k] = p[3 * l + k];
      const double keep = 1.0 + nonfinite_sum(x, 16, nonfinite_sum(pv, 3, 0.0));
      act4_jacobian<G>(x, pv, jv);
      for (int k = 0; k < M; ++k) J[M * l + k] = static_cast<T>(jv[k] * keep);
    }
  }
}

template <class G, class T, class Stg>
__attribute__((always_inline)) inline void act4_jacobian_backward_block_impl(const T* X, const T* p, const T* gJ,
                                                                             T* gX, T* gp, int n) {
  constexpr int M = 3 * G::K;
  if constexpr (Stg::kTransposes) {
    int l = 0;
    for (; l + 4 <= n; l += 4)
      act4_jacobian_backward_four<G, T, Stg>(X + 16 * l, p + 3 * l, gJ + M * l, gX + 16 * l, gp + 3 * l);
    if (l < n) {
      T Xp[64], pp[12], gg[4 * M], gXp[64], gpp[12];
      pad_copy4(X + 16 * l, 16, n - l, Xp, true), pad_copy4(p + 3 * l, 3, n - l, pp);
      pad_copy4(gJ + M * l, M, n - l, gg);
      act4_jacobian_backward_four<G, T, Stg>(Xp, pp, gg, gXp, gpp);
      for (int k = 0; k < (n - l) * 16; ++k) gX[16 * l + k] = gXp[k];
      for (int k = 0; k < (n - l) * 3; ++k) gp[3 * l + k] = gpp[k];
    }
  } else {
    for (int l = 0; l < n; ++l) {
      double x[16], pv[3], gj[M], gx[16], gpv[3];
      for (int k = 0; k < 16; ++k) x[k] = X[16 * l + k];
      for (int k = 0; k < 3; ++k) pv[k] = p[3 * l + k];
      for (int k = 0; k < M; ++k) gj[k] = gJ[M * l + k];
      const double keep = 1.0 + nonfinite_sum(x, 16, nonfinite_sum(gj, M, nonfinite_sum(pv, 3, 0.0)));
      act4_jacobian_backward<G>(x, pv, gj, gx, gpv);
      for (int k = 0; k < 16; ++k) gX[16 * l + k] = static_cast<T>(gx[k] * keep);
      for (int k = 0; k < 3; ++k) gp[3 * l + k] = static_cast<T>(gpv[k] * keep);
    }
  }
}

}  // namespace torchlie
