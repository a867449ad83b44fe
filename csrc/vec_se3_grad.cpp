// SE3 (and SO3) exp and log backward for blocks of n <= kCoeffBlock contiguous elements (vec_math.h).
//
// Same formulas as SE3::exp_backward_with_coeffs / log_backward_with_coeffs (groups/se3.h),
// written lane-wise over structure-of-arrays staging buffers so that the loop vectorises:
// the inputs are staged (AVX2: four elements per step by register transposes; baseline:
// scalar copies), the coefficients A..E (and V^-1's) come from rot_coeffs_block_impl, the
// products are formed per lane, and the results are transposed back and rounded once on the
// store. An element with a non-finite entry in any input gets an all-NaN gradient.
#include "vec_math_impl.h"

namespace torchlie {

namespace {

// Q(-u, -w)^T y (SE3::q_transpose_apply with C1 = C, C2 = D, C3 = (D - 3E)/2), lane-wise:
// Q^T = -U/2 + C1 (UW + WU - WUW) + C2 (3 WUW - UWW - WWU) + C3 (WWUW + WUWW), U = u_x, W = w_x
struct V3 {
  double x, y, z;
};
__attribute__((always_inline)) inline V3 cr(const V3& a, const V3& b) {
  return {a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x};
}
__attribute__((always_inline)) inline V3 q_neg_transpose_apply(const V3& u, const V3& w, const V3& y, double c1,
                                                              double c2, double c3) {
  const V3 mu{-u.x, -u.y, -u.z}, mw{-w.x, -w.y, -w.z};
  const V3 Uy = cr(mu, y), Wy = cr(mw, y);
  const V3 UWy = cr(mu, Wy), WUy = cr(mw, Uy);
  const V3 WUWy = cr(mw, UWy), WWy = cr(mw, Wy);
  const V3 UWWy = cr(mu, WWy), WWUy = cr(mw, WUy);
  const V3 WWUWy = cr(mw, WUWy), WUWWy = cr(mw, UWWy);
  auto f = [&](double uy, double uwy, double wuy, double wuwy, double uwwy, double wwuy, double wwuwy, double wuwwy) {
    return -0.5 * uy + c1 * (uwy + wuy - wuwy) + c2 * (3 * wuwy - uwwy - wwuy) + c3 * (wwuwy + wuwwy);
  };
  return {f(Uy.x, UWy.x, WUy.x, WUWy.x, UWWy.x, WWUy.x, WWUWy.x, WUWWy.x),
          f(Uy.y, UWy.y, WUy.y, WUWy.y, UWWy.y, WWUy.y, WWUWy.y, WUWWy.y),
          f(Uy.z, UWy.z, WUy.z, WUWy.z, UWWy.z, WWUy.z, WWUWy.z, WUWWy.z)};
}
// (I + b W + c W^2) y = y + b (w x y) + c (w x (w x y))
__attribute__((always_inline)) inline V3 poly_apply(const V3& w, const V3& y, double b, double c) {
  const V3 x = cr(w, y), z = cr(w, x);
  return {y.x + b * x.x + c * z.x, y.y + b * x.y + c * z.y, y.z + b * x.z + c * z.z};
}

// ------------------------------------------------------------------ exp backward
// in: v (u, w), R and g_R, g_t of X and dL/dX; out: gv = jr(v)^T gamma (SE3::exp_backward)
struct ExpBwdStage {
  alignas(64) double v[6][kCoeffBlock], R[9][kCoeffBlock], gR[9][kCoeffBlock], gt[3][kCoeffBlock];
  alignas(64) double out[6][kCoeffBlock];
  alignas(64) double t2[kCoeffBlock], A[kCoeffBlock], B[kCoeffBlock], C[kCoeffBlock], D[kCoeffBlock], E[kCoeffBlock];
  uint64_t bad = 0;
};

__attribute__((always_inline)) inline void exp_bwd_math(ExpBwdStage& S, int n) {
#pragma omp simd
  for (int l = 0; l < n; ++l) S.t2[l] = S.v[3][l] * S.v[3][l] + S.v[4][l] * S.v[4][l] + S.v[5][l] * S.v[5][l];
  rot_coeffs_block_impl<true>(S.t2, S.A, S.B, S.C, S.D, S.E, n);
#pragma omp simd
  for (int l = 0; l < n; ++l) {
    double R[9], g[9];
#pragma GCC unroll 9
    for (int k = 0; k < 9; ++k) R[k] = S.R[k][l], g[k] = S.gR[k][l];
    const double gt0 = S.gt[0][l], gt1 = S.gt[1][l], gt2 = S.gt[2][l];
    // gamma_u = R^T g_t, gamma_w = skew part of M = R^T g_R (vee of M - M^T)
    const V3 gu{R[0] * gt0 + R[3] * gt1 + R[6] * gt2, R[1] * gt0 + R[4] * gt1 + R[7] * gt2,
                R[2] * gt0 + R[5] * gt1 + R[8] * gt2};
    auto M = [&](int i, int j) { return R[i] * g[j] + R[3 + i] * g[3 + j] + R[6 + i] * g[6 + j]; };
    const V3 gw{M(2, 1) - M(1, 2), M(0, 2) - M(2, 0), M(1, 0) - M(0, 1)};
    const V3 u{S.v[0][l], S.v[1][l], S.v[2][l]}, w{S.v[3][l], S.v[4][l], S.v[5][l]};
    const double b = S.B[l], c = S.C[l], d = S.D[l], e = S.E[l];
    const V3 Ju = poly_apply(w, gu, b, c), Jw = poly_apply(w, gw, b, c);  // J = jl(w) (SO3::jl)
    const V3 q = q_neg_transpose_apply(u, w, gu, c, d, 0.5 * (d - 3 * e));
    S.out[0][l] = Ju.x, S.out[1][l] = Ju.y, S.out[2][l] = Ju.z;
    S.out[3][l] = q.x + Jw.x, S.out[4][l] = q.y + Jw.y, S.out[5][l] = q.z + Jw.z;
  }
}

template <class T>
__attribute__((always_inline)) inline void exp_bwd_stage_scalar(ExpBwdStage& S, int l, const T* v, const T* X,
                                                                const T* g) {
  double z = 0;
  for (int k = 0; k < 6; ++k) z += static_cast<double>(v[k]) * 0, S.v[k][l] = v[k];
  for (int k = 0; k < 16; ++k) z += static_cast<double>(X[k]) * 0 + static_cast<double>(g[k]) * 0;
  if (z != z) S.bad |= uint64_t{1} << l;
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 3; ++j) S.R[3 * i + j][l] = X[4 * i + j], S.gR[3 * i + j][l] = g[4 * i + j];
    S.gt[i][l] = g[4 * i + 3];
  }
}

template <class T>
__attribute__((always_inline)) inline void nan_fill(uint64_t bad, T* out, int n, int m) {
  if (bad)
    for (int l = 0; l < n; ++l)
      if (bad >> l & 1)
        for (int k = 0; k < m; ++k) out[l * m + k] = std::numeric_limits<T>::quiet_NaN();
}

// lanes n .. padded_lanes(n) get the identity and zero gradients: every lane loop runs over a
// multiple of kLaneStep lanes, so an element's result does not depend on its position (vec_math.h)
inline void exp_bwd_pad(ExpBwdStage& S, int n) {
  for (int l = n; l < padded_lanes(n); ++l) {
    for (int k = 0; k < 6; ++k) S.v[k][l] = 0;
    for (int k = 0; k < 9; ++k) S.R[k][l] = (k % 4 == 0), S.gR[k][l] = 0;
    for (int k = 0; k < 3; ++k) S.gt[k][l] = 0;
  }
}

template <class T>
void exp_bwd_block_base(const T* v, const T* X, const T* g, T* gv, int n) {
  ExpBwdStage S;
  for (int l = 0; l < n; ++l) exp_bwd_stage_scalar(S, l, v + 6 * l, X + 16 * l, g + 16 * l);
  exp_bwd_pad(S, n);
  exp_bwd_math(S, padded_lanes(n));
  for (int l = 0; l < n; ++l)
    for (int k = 0; k < 6; ++k) gv[6 * l + k] = static_cast<T>(S.out[k][l]);
  nan_fill(S.bad, gv, n, 6);
}

// ------------------------------------------------------------------ log backward
// in: X (R, t), v = log X (u, w), gv; out: gX = X^-T vee_star(jr_inv(v)^T gv) (SE3::log_backward)
struct LogBwdStage {
  alignas(64) double v[6][kCoeffBlock], gv[6][kCoeffBlock], R[9][kCoeffBlock], t[3][kCoeffBlock];
  alignas(64) double out[16][kCoeffBlock];
  alignas(64) double t2[kCoeffBlock], A[kCoeffBlock], B[kCoeffBlock], C[kCoeffBlock], D[kCoeffBlock], E[kCoeffBlock],
      Vi[kCoeffBlock];
  uint64_t bad = 0;
};

__attribute__((always_inline)) inline void log_bwd_math(LogBwdStage& S, int n) {
#pragma omp simd
  for (int l = 0; l < n; ++l) S.t2[l] = S.v[3][l] * S.v[3][l] + S.v[4][l] * S.v[4][l] + S.v[5][l] * S.v[5][l];
  rot_coeffs_block_impl<true, true>(S.t2, S.A, S.B, S.C, S.D, S.E, n, S.Vi);
#pragma omp simd
  for (int l = 0; l < n; ++l) {
    const V3 u{S.v[0][l], S.v[1][l], S.v[2][l]}, w{S.v[3][l], S.v[4][l], S.v[5][l]};
    const V3 gu{S.gv[0][l], S.gv[1][l], S.gv[2][l]}, gw{S.gv[3][l], S.gv[4][l], S.gv[5][l]};
    const double c = S.C[l], d = S.D[l], e = S.E[l], vi = S.Vi[l];
    const V3 wu = poly_apply(w, gu, -0.5, vi);  // jl_inv(w) gu (SO3::jl_inv)
    const V3 q = q_neg_transpose_apply(u, w, wu, c, d, 0.5 * (d - 3 * e));
    const V3 ww = poly_apply(w, V3{gw.x - q.x, gw.y - q.y, gw.z - q.z}, -0.5, vi);
    const V3 h{0.5 * ww.x, 0.5 * ww.y, 0.5 * ww.z};
    // gX = [R S, R wu; -t^T R S, -t^T R wu], S = h_x: row i of R S = (row i of R) x h
    double RS[9], Rw[3];
#pragma GCC unroll 3
    for (int i = 0; i < 3; ++i) {
      const V3 r{S.R[3 * i][l], S.R[3 * i + 1][l], S.R[3 * i + 2][l]};
      const V3 rs = cr(r, h);
      RS[3 * i] = rs.x, RS[3 * i + 1] = rs.y, RS[3 * i + 2] = rs.z;
      Rw[i] = r.x * wu.x + r.y * wu.y + r.z * wu.z;
    }
    const double t0 = S.t[0][l], t1 = S.t[1][l], t2 = S.t[2][l];
#pragma GCC unroll 3
    for (int i = 0; i < 3; ++i) {
      S.out[4 * i][l] = RS[3 * i], S.out[4 * i + 1][l] = RS[3 * i + 1], S.out[4 * i + 2][l] = RS[3 * i + 2];
      S.out[4 * i + 3][l] = Rw[i];
    }
#pragma GCC unroll 3
    for (int j = 0; j < 3; ++j) S.out[12 + j][l] = -(t0 * RS[j] + t1 * RS[3 + j] + t2 * RS[6 + j]);
    S.out[15][l] = -(t0 * Rw[0] + t1 * Rw[1] + t2 * Rw[2]);
  }
}

template <class T>
__attribute__((always_inline)) inline void log_bwd_stage_scalar(LogBwdStage& S, int l, const T* X, const T* v,
                                                                const T* gv) {
  double z = 0;
  for (int k = 0; k < 16; ++k) z += static_cast<double>(X[k]) * 0;
  for (int k = 0; k < 6; ++k) {
    z += static_cast<double>(v[k]) * 0 + static_cast<double>(gv[k]) * 0;
    S.v[k][l] = v[k], S.gv[k][l] = gv[k];
  }
  if (z != z) S.bad |= uint64_t{1} << l;
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 3; ++j) S.R[3 * i + j][l] = X[4 * i + j];
    S.t[i][l] = X[4 * i + 3];
  }
}

inline void log_bwd_pad(LogBwdStage& S, int n) {
  for (int l = n; l < padded_lanes(n); ++l) {
    for (int k = 0; k < 6; ++k) S.v[k][l] = 0, S.gv[k][l] = 0;
    for (int k = 0; k < 9; ++k) S.R[k][l] = (k % 4 == 0);
    for (int k = 0; k < 3; ++k) S.t[k][l] = 0;
  }
}

template <class T>
void log_bwd_block_base(const T* X, const T* v, const T* gv, T* gX, int n) {
  LogBwdStage S;
  for (int l = 0; l < n; ++l) log_bwd_stage_scalar(S, l, X + 16 * l, v + 6 * l, gv + 6 * l);
  log_bwd_pad(S, n);
  log_bwd_math(S, padded_lanes(n));
  for (int l = 0; l < n; ++l)
    for (int k = 0; k < 16; ++k) gX[16 * l + k] = static_cast<T>(S.out[k][l]);
  nan_fill(S.bad, gX, n, 16);
}

#if TORCHLIE_X86
// (exp_bwd_block_simd, log_bwd_block_simd: the bodies of the AVX2 and AVX-512 instances, inlined
// into each so that the lane loops are vectorised for its target)
template <class T>
TORCHLIE_TARGET_AVX2 __attribute__((always_inline)) inline void exp_bwd_block_simd(const T* v, const T* X, const T* g,
                                                                                   T* gv, int n) {
  ExpBwdStage S;
  const int n4 = n & ~3;
  for (int l = 0; l < n4; l += 4) {
    stage_tangents4(S.v, l, v + 6 * l, S.bad);
    stage_matrices4(S.R, S.gt, l, X + 16 * l, S.bad);  // (X's t column: not needed, overwritten next)
    stage_matrices4(S.gR, S.gt, l, g + 16 * l, S.bad);
  }
  for (int l = n4; l < n; ++l) exp_bwd_stage_scalar(S, l, v + 6 * l, X + 16 * l, g + 16 * l);
  exp_bwd_pad(S, n);
  const int np = padded_lanes(n);
  exp_bwd_math(S, np);
  for (int l = 0; l < n4; l += 4) {
    __m256d c[6];
    for (int k = 0; k < 6; ++k) c[k] = _mm256_load_pd(&S.out[k][l]);
    store_tangents4(c, gv + 6 * l);
  }
  for (int l = n4; l < n; ++l)
    for (int k = 0; k < 6; ++k) gv[6 * l + k] = static_cast<T>(S.out[k][l]);
  nan_fill(S.bad, gv, n, 6);
}

template <class T>
TORCHLIE_TARGET_AVX2 __attribute__((always_inline)) inline void log_bwd_block_simd(const T* X, const T* v, const T* gv,
                                                                                   T* gX, int n) {
  LogBwdStage S;
  const int n4 = n & ~3;
  for (int l = 0; l < n4; l += 4) {
    stage_matrices4(S.R, S.t, l, X + 16 * l, S.bad);
    stage_tangents4(S.v, l, v + 6 * l, S.bad);
    stage_tangents4(S.gv, l, gv + 6 * l, S.bad);
  }
  for (int l = n4; l < n; ++l) log_bwd_stage_scalar(S, l, X + 16 * l, v + 6 * l, gv + 6 * l);
  log_bwd_pad(S, n);
  const int np = padded_lanes(n);
  log_bwd_math(S, np);
  for (int l = 0; l < n4; l += 4)
    for (int i = 0; i < 4; ++i) {  // row i of the four gradients
      const __m256d in[4] = {_mm256_load_pd(&S.out[4 * i][l]), _mm256_load_pd(&S.out[4 * i + 1][l]),
                             _mm256_load_pd(&S.out[4 * i + 2][l]), _mm256_load_pd(&S.out[4 * i + 3][l])};
      __m256d o[4];
      transpose4(in, o);
      for (int e = 0; e < 4; ++e) store_row4(o[e], gX + 16 * (l + e) + 4 * i);
    }
  for (int l = n4; l < n; ++l)
    for (int k = 0; k < 16; ++k) gX[16 * l + k] = static_cast<T>(S.out[k][l]);
  nan_fill(S.bad, gX, n, 16);
}
template <class T>
TORCHLIE_TARGET_AVX2 void exp_bwd_block_avx2(const T* v, const T* X, const T* g, T* gv, int n) {
  exp_bwd_block_simd(v, X, g, gv, n);
}
template <class T>
TORCHLIE_TARGET_AVX512 void exp_bwd_block_avx512(const T* v, const T* X, const T* g, T* gv, int n) {
  exp_bwd_block_simd(v, X, g, gv, n);
}
template <class T>
TORCHLIE_TARGET_AVX2 void log_bwd_block_avx2(const T* X, const T* v, const T* gv, T* gX, int n) {
  log_bwd_block_simd(X, v, gv, gX, n);
}
template <class T>
TORCHLIE_TARGET_AVX512 void log_bwd_block_avx512(const T* X, const T* v, const T* gv, T* gX, int n) {
  log_bwd_block_simd(X, v, gv, gX, n);
}
#endif

template <class T>
void exp_bwd_dispatch(const T* v, const T* X, const T* g, T* gv, int n) {
#if TORCHLIE_X86
  if (cpu_has_avx512()) return exp_bwd_block_avx512(v, X, g, gv, n);
  if (cpu_has_avx2_fma()) return exp_bwd_block_avx2(v, X, g, gv, n);
#endif
  exp_bwd_block_base(v, X, g, gv, n);
}
template <class T>
void log_bwd_dispatch(const T* X, const T* v, const T* gv, T* gX, int n) {
#if TORCHLIE_X86
  if (cpu_has_avx512()) return log_bwd_block_avx512(X, v, gv, gX, n);
  if (cpu_has_avx2_fma()) return log_bwd_block_avx2(X, v, gv, gX, n);
#endif
  log_bwd_block_base(X, v, gv, gX, n);
}

// ------------------------------------------------------------------ SO3
// exp: gw = jr(w)^T gamma, gamma = <G_i, R^T gR> (Generic::exp_backward; jr^T = I + B W + C W^2);
// log: gR = R vee_star(jr_inv(w)^T gv) = R (h_x), h = (I - W/2 + vinv W^2) gv / 2
struct So3BwdStage {
  alignas(64) double w[3][kCoeffBlock], R[9][kCoeffBlock], g[9][kCoeffBlock], out[9][kCoeffBlock];
  alignas(64) double t2[kCoeffBlock], A[kCoeffBlock], B[kCoeffBlock], C[kCoeffBlock], D[kCoeffBlock], E[kCoeffBlock],
      Vi[kCoeffBlock];
  uint64_t bad = 0;
};

// stage n elements (w: 3, R: 9, g: 3 or 9 entries each), padding to padded_lanes(n) lanes
template <class T>
__attribute__((always_inline)) inline int so3_stage(So3BwdStage& S, const T* w, const T* R, const T* g, int gsize,
                                                   int n) {
  for (int l = 0; l < n; ++l) {
    double z = 0;
    for (int k = 0; k < 3; ++k) S.w[k][l] = w[3 * l + k], z += S.w[k][l] * 0;
    for (int k = 0; k < 9; ++k) S.R[k][l] = R[9 * l + k], z += S.R[k][l] * 0;
    for (int k = 0; k < gsize; ++k) S.g[k][l] = g[gsize * l + k], z += S.g[k][l] * 0;
    if (z != z) S.bad |= uint64_t{1} << l;
  }
  const int np = padded_lanes(n);
  for (int l = n; l < np; ++l) {
    for (int k = 0; k < 3; ++k) S.w[k][l] = 0;
    for (int k = 0; k < 9; ++k) S.R[k][l] = (k % 4 == 0), S.g[k][l] = 0;
  }
#pragma omp simd
  for (int l = 0; l < np; ++l) S.t2[l] = S.w[0][l] * S.w[0][l] + S.w[1][l] * S.w[1][l] + S.w[2][l] * S.w[2][l];
  return np;
}

template <class T>
__attribute__((always_inline)) inline void so3_exp_bwd_impl(const T* w, const T* R, const T* g, T* gw, int n) {
  So3BwdStage S;
  const int np = so3_stage(S, w, R, g, 9, n);
  rot_coeffs_block_impl<false>(S.t2, S.A, S.B, S.C, nullptr, nullptr, np);
#pragma omp simd
  for (int l = 0; l < np; ++l) {
    double r[9], q[9];
#pragma GCC unroll 9
    for (int k = 0; k < 9; ++k) r[k] = S.R[k][l], q[k] = S.g[k][l];
    auto M = [&](int i, int j) { return r[i] * q[j] + r[3 + i] * q[3 + j] + r[6 + i] * q[6 + j]; };  // (R^T g)_ij
    const V3 gam{M(2, 1) - M(1, 2), M(0, 2) - M(2, 0), M(1, 0) - M(0, 1)};
    const V3 o = poly_apply(V3{S.w[0][l], S.w[1][l], S.w[2][l]}, gam, S.B[l], S.C[l]);
    S.out[0][l] = o.x, S.out[1][l] = o.y, S.out[2][l] = o.z;
  }
  for (int l = 0; l < n; ++l)
    for (int k = 0; k < 3; ++k) gw[3 * l + k] = static_cast<T>(S.out[k][l]);
  nan_fill(S.bad, gw, n, 3);
}

template <class T>
__attribute__((always_inline)) inline void so3_log_bwd_impl(const T* R, const T* w, const T* gv, T* gR, int n) {
  So3BwdStage S;
  const int np = so3_stage(S, w, R, gv, 3, n);
  rot_coeffs_block_impl<true, true>(S.t2, S.A, S.B, S.C, S.D, S.E, np, S.Vi);
#pragma omp simd
  for (int l = 0; l < np; ++l) {
    const V3 wv = poly_apply(V3{S.w[0][l], S.w[1][l], S.w[2][l]}, V3{S.g[0][l], S.g[1][l], S.g[2][l]}, -0.5, S.Vi[l]);
    const V3 h{0.5 * wv.x, 0.5 * wv.y, 0.5 * wv.z};
#pragma GCC unroll 3
    for (int i = 0; i < 3; ++i) {  // row i of R h_x = (row i of R) x h
      const V3 rs = cr(V3{S.R[3 * i][l], S.R[3 * i + 1][l], S.R[3 * i + 2][l]}, h);
      S.out[3 * i][l] = rs.x, S.out[3 * i + 1][l] = rs.y, S.out[3 * i + 2][l] = rs.z;
    }
  }
  for (int l = 0; l < n; ++l)
    for (int k = 0; k < 9; ++k) gR[9 * l + k] = static_cast<T>(S.out[k][l]);
  nan_fill(S.bad, gR, n, 9);
}

#if TORCHLIE_X86
template <class T>
TORCHLIE_TARGET_AVX512 void so3_exp_bwd_avx512(const T* w, const T* R, const T* g, T* gw, int n) {
  so3_exp_bwd_impl(w, R, g, gw, n);
}
template <class T>
TORCHLIE_TARGET_AVX2 void so3_exp_bwd_avx2(const T* w, const T* R, const T* g, T* gw, int n) {
  so3_exp_bwd_impl(w, R, g, gw, n);
}
template <class T>
TORCHLIE_TARGET_AVX512 void so3_log_bwd_avx512(const T* R, const T* w, const T* gv, T* gR, int n) {
  so3_log_bwd_impl(R, w, gv, gR, n);
}
template <class T>
TORCHLIE_TARGET_AVX2 void so3_log_bwd_avx2(const T* R, const T* w, const T* gv, T* gR, int n) {
  so3_log_bwd_impl(R, w, gv, gR, n);
}
#endif
template <class T>
void so3_exp_bwd_base(const T* w, const T* R, const T* g, T* gw, int n) {
  so3_exp_bwd_impl(w, R, g, gw, n);
}
template <class T>
void so3_log_bwd_base(const T* R, const T* w, const T* gv, T* gR, int n) {
  so3_log_bwd_impl(R, w, gv, gR, n);
}
template <class T>
void so3_exp_bwd_dispatch(const T* w, const T* R, const T* g, T* gw, int n) {
#if TORCHLIE_X86
  if (cpu_has_avx512()) return so3_exp_bwd_avx512(w, R, g, gw, n);
  if (cpu_has_avx2_fma()) return so3_exp_bwd_avx2(w, R, g, gw, n);
#endif
  so3_exp_bwd_base(w, R, g, gw, n);
}
template <class T>
void so3_log_bwd_dispatch(const T* R, const T* w, const T* gv, T* gR, int n) {
#if TORCHLIE_X86
  if (cpu_has_avx512()) return so3_log_bwd_avx512(R, w, gv, gR, n);
  if (cpu_has_avx2_fma()) return so3_log_bwd_avx2(R, w, gv, gR, n);
#endif
  so3_log_bwd_base(R, w, gv, gR, n);
}

}  // namespace

void so3_exp_backward_block(const double* w, const double* R, const double* g, double* gw, int n) {
  so3_exp_bwd_dispatch(w, R, g, gw, n);
}
void so3_exp_backward_block(const float* w, const float* R, const float* g, float* gw, int n) {
  so3_exp_bwd_dispatch(w, R, g, gw, n);
}
void so3_log_backward_block(const double* R, const double* w, const double* gv, double* gR, int n) {
  so3_log_bwd_dispatch(R, w, gv, gR, n);
}
void so3_log_backward_block(const float* R, const float* w, const float* gv, float* gR, int n) {
  so3_log_bwd_dispatch(R, w, gv, gR, n);
}

void se3_exp_backward_block(const double* v, const double* X, const double* g, double* gv, int n) {
  exp_bwd_dispatch(v, X, g, gv, n);
}
void se3_exp_backward_block(const float* v, const float* X, const float* g, float* gv, int n) {
  exp_bwd_dispatch(v, X, g, gv, n);
}
void se3_log_backward_block(const double* X, const double* v, const double* gv, double* gX, int n) {
  log_bwd_dispatch(X, v, gv, gX, n);
}
void se3_log_backward_block(const float* X, const float* v, const float* gv, float* gX, int n) {
  log_bwd_dispatch(X, v, gv, gX, n);
}

}  // namespace torchlie
