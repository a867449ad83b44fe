// SE3's block functions (declared in groups/se3/se3.h): exp, log and their backward for blocks of
// n <= kCoeffBlock contiguous elements, one body per op for every instruction set, over a staging
// set (simd/lanes.h): StagingAvx2 moves four elements at a time between storage and registers by
// register transposes, StagingPortable element by element; the lane loops run over
// structure-of-arrays buffers. The rotation lanes are SO3's (groups/so3/so3_lanes.h).
//
// The backward: gv = jr(v)^T gamma and gX = X^-T vee_star(jr_inv(v)^T gv) (the generic formulas,
// core/generic.h) with jr(v) = [[J(-w), Q(-u, -w)], [0, J(-w)]], written lane-wise as
// matrix-vector products; the coefficients A..E (and V^-1's) come from rot_coeffs_block_impl,
// the products are formed per lane, and the results are rounded once on the store. An element with
// a non-finite entry in any input gets an all-NaN result.
#include "groups/so3/so3_lanes.h"
#include "core/action_lanes.h"

#include "groups/se3/se3.h"

namespace torchlie {

namespace {

// ------------------------------------------------------------------ exp
// The rows [R_i0 R_i1 R_i2 t_i], i < 3, of exp(v) from the tangent c = (u, w) and A, B, C:
// R = I + A w_x + B w_x^2 (eq 103), t = V u = u + B (w x u) + C (w x (w x u)) (eq 124); for one
// lane (V = double) or four (V = Lane4).
template <class V>
__attribute__((always_inline)) inline void se3_exp_rows(const V* c, const V& a, const V& b, const V& cc,
                                                        V (*r)[4]) {
  const V u0 = c[0], u1 = c[1], u2 = c[2], w0 = c[3], w1 = c[4], w2 = c[5];
  const V s0 = w0 * w0, s1 = w1 * w1, s2 = w2 * w2;
  const V p01 = b * w0 * w1, p02 = b * w0 * w2, p12 = b * w1 * w2;
  const V a0 = a * w0, a1 = a * w1, a2 = a * w2;
  const V x0 = w1 * u2 - w2 * u1, x1 = w2 * u0 - w0 * u2, x2 = w0 * u1 - w1 * u0;  // w x u
  const V y0 = w1 * x2 - w2 * x1, y1 = w2 * x0 - w0 * x2, y2 = w0 * x1 - w1 * x0;  // w x (w x u)
  r[0][0] = 1.0 - b * (s1 + s2), r[0][1] = p01 - a2, r[0][2] = p02 + a1, r[0][3] = u0 + b * x0 + cc * y0;
  r[1][0] = p01 + a2, r[1][1] = 1.0 - b * (s0 + s2), r[1][2] = p12 - a0, r[1][3] = u1 + b * x1 + cc * y1;
  r[2][0] = p02 - a1, r[2][1] = p12 + a0, r[2][2] = 1.0 - b * (s0 + s1), r[2][3] = u2 + b * x2 + cc * y2;
}

// Four elements per step with register transposes (Stg::kTransposes): the 4 x 6 tangents are
// transposed into vectors by shuffles, and each row of the four results by a 4 x 4 transpose, so
// that every store is a full row (strided scalar stores would take half the time).
template <class T, class Stg>
__attribute__((always_inline)) inline void se3_exp4(const T* v, T* X, const double* A, const double* B,
                                                    const double* C) {
  Lane4 c[6];
  Stg::load_tangents4(v, c);
  Lane4 r[3][4];
  se3_exp_rows(c, Stg::load4(A), Stg::load4(B), Stg::load4(C), r);
  for (int i = 0; i < 3; ++i) {  // row i of the four results
    Lane4 o[4];
    Stg::transpose4(r[i], o);
    for (int e = 0; e < 4; ++e) Stg::store4(o[e], X + e * 16 + 4 * i);
  }
  const Lane4 last = {0, 0, 0, 1};
  for (int e = 0; e < 4; ++e) Stg::store4(last, X + e * 16 + 12);
  const Lane4 q = (c[0] * 0.0 + c[1] * 0.0) + (c[2] * 0.0 + c[3] * 0.0) + (c[4] * 0.0 + c[5] * 0.0);  // 0, or NaN
  if (const uint64_t bad = Stg::nan_lanes(q))
    for (int e = 0; e < 4; ++e)
      if (bad >> e & 1)
        for (int k = 0; k < 16; ++k) X[e * 16 + k] = std::numeric_limits<T>::quiet_NaN();
}

// One element per lane otherwise (n % kLaneStep == 0): the tangents widened to double, the
// entries formed lane-wise and rounded once on the store. A non-finite tangent entry makes every
// entry of that element NaN: bad = sum(v_k * 0) is 0 for finite v and NaN otherwise, and is added
// to each stored entry.
template <class T>
__attribute__((always_inline)) inline void se3_exp_lanes(const T* v, T* X, const double* A, const double* B,
                                                         const double* C, int n) {
#pragma omp simd
  for (int l = 0; l < n; ++l) {
    double c[6], r[3][4];
#pragma GCC unroll 6
    for (int k = 0; k < 6; ++k) c[k] = v[l * 6 + k];
    const double bad = (c[3] * 0 + c[4] * 0 + c[5] * 0) + (c[0] * 0 + c[1] * 0 + c[2] * 0);
    se3_exp_rows(c, A[l], B[l], C[l], r);
    T* Xl = X + l * 16;
#pragma GCC unroll 3
    for (int i = 0; i < 3; ++i)
#pragma GCC unroll 4
      for (int j = 0; j < 4; ++j) Xl[4 * i + j] = static_cast<T>(r[i][j] + bad);
    Xl[12] = static_cast<T>(0 + bad), Xl[13] = static_cast<T>(0 + bad), Xl[14] = static_cast<T>(0 + bad);
    Xl[15] = static_cast<T>(1 + bad);
  }
}

template <class T, class Stg>
__attribute__((always_inline)) inline void se3_exp_block_lanes(const T* v, T* X, int n) {
  alignas(64) double t2[kCoeffBlock], A[kCoeffBlock], B[kCoeffBlock], C[kCoeffBlock];
#pragma omp simd
  for (int l = 0; l < n; ++l) {
    const double w0 = v[l * 6 + 3], w1 = v[l * 6 + 4], w2 = v[l * 6 + 5];
    t2[l] = w0 * w0 + w1 * w1 + w2 * w2;
  }
  for (int l = n; l < padded_lanes(n); ++l) t2[l] = 0;
  rot_coeffs_block_impl<false>(t2, A, B, C, nullptr, nullptr, padded_lanes(n));
  if constexpr (Stg::kTransposes) {
    int l = 0;
    for (; l + 4 <= n; l += 4) se3_exp4<T, Stg>(v + l * 6, X + l * 16, A + l, B + l, C + l);
    if (l < n) {  // the last 1..3 elements through zero-padded copies (the same arithmetic per lane)
      T vp[24] = {}, Xp[64];
      double Ap[4] = {1, 1, 1, 1}, Bp[4] = {}, Cp[4] = {};
      const int m = n - l;
      for (int k = 0; k < m * 6; ++k) vp[k] = v[l * 6 + k];
      for (int e = 0; e < m; ++e) Ap[e] = A[l + e], Bp[e] = B[l + e], Cp[e] = C[l + e];
      se3_exp4<T, Stg>(vp, Xp, Ap, Bp, Cp);
      for (int k = 0; k < m * 16; ++k) X[l * 16 + k] = Xp[k];
    }
  } else {
    const int n8 = n & ~(kLaneStep - 1);
    if (n8) se3_exp_lanes(v, X, A, B, C, n8);
    if (n8 < n) {  // the last 1..7 elements through zero-padded copies (see padded_lanes)
      T vp[kLaneStep * 6] = {}, Xp[kLaneStep * 16];
      for (int k = 0; k < (n - n8) * 6; ++k) vp[k] = v[n8 * 6 + k];
      se3_exp_lanes(vp, Xp, A + n8, B + n8, C + n8, kLaneStep);
      for (int k = 0; k < (n - n8) * 16; ++k) X[n8 * 16 + k] = Xp[k];
    }
  }
}
template <class T>
TORCHLIE_LANE_BODY(Se3ExpLanes, (const T* v, T* X, int n), se3_exp_block_lanes<T, Staging>(v, X, n));

// ------------------------------------------------------------------ log
// The whole SE3 log of n <= kCoeffBlock contiguous 4 x 4 matrices: the rotation and
// translation entries are staged into structure-of-arrays buffers, so3_log_block_impl gives w
// and the V^-1 coefficient, and u = V^-1 t = t - (w x t)/2 + vinv w x (w x t) (eq 125) is
// formed lane-wise. A matrix with a non-finite entry (any of the 16) gives an all-NaN tangent.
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

template <class T, class Stg>
__attribute__((always_inline)) inline void se3_log_block_lanes(const T* X, T* v, int n) {
  Se3LogStage S;
  const int n4 = n & ~3;
  for (int l = 0; l < n4; l += 4) Stg::stage_matrices4(S.R, S.t, l, X + l * 16, S.bad);
  if (n4 < n) {  // last 1..3 matrices, padded with the identity
    T Xp[64] = {};
    for (int k = 0; k < (n - n4) * 16; ++k) Xp[k] = X[n4 * 16 + k];
    for (int e = n - n4; e < 4; ++e) Xp[e * 16] = Xp[e * 16 + 5] = Xp[e * 16 + 10] = Xp[e * 16 + 15] = 1;
    Stg::stage_matrices4(S.R, S.t, n4, Xp, S.bad);
  }
  se3_log_pad(S, pad4(n));
  so3_log_block_impl(S.R, S.w, S.th, S.vi, padded_lanes(n));
  se3_log_finish(S, padded_lanes(n));
  const double* const rows[6] = {S.u[0], S.u[1], S.u[2], S.w[0], S.w[1], S.w[2]};
  for (int l = 0; l < n4; l += 4) Stg::unstage_tangents4(rows, l, v + l * 6);
  for (int l = n4; l < n; ++l)
    for (int k = 0; k < 6; ++k) v[l * 6 + k] = static_cast<T>(rows[k][l]);
  nan_fill(S.bad, v, n, 6);
}
template <class T>
TORCHLIE_LANE_BODY(Se3LogLanes, (const T* X, T* v, int n), se3_log_block_lanes<T, Staging>(X, v, n));

// ------------------------------------------------------------------ backward
// Q(-u, -w)^T y (Q as SE3::q_block, C1 = C, C2 = D, C3 = (D - 3E)/2) by cross products, lane-wise:
// Q^T = -U/2 + C1 (UW + WU - WUW) + C2 (3 WUW - UWW - WWU) + C3 (WWUW + WUWW), U = u_x, W = w_x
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

// ------------------------------------------------------------------ exp backward
// in: v (u, w), R and g_R, g_t of X and dL/dX; out: gv = jr(v)^T gamma, gamma_u = R^T g_t,
// gamma_w = the skew part of R^T g_R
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


// lanes n .. padded_lanes(n) get the identity and zero gradients: every lane loop runs over a
// multiple of kLaneStep lanes, so an element's result does not depend on its position
// (simd/dispatch.h)
inline void exp_bwd_pad(ExpBwdStage& S, int n) {
  for (int l = n; l < padded_lanes(n); ++l) {
    for (int k = 0; k < 6; ++k) S.v[k][l] = 0;
    for (int k = 0; k < 9; ++k) S.R[k][l] = (k % 4 == 0), S.gR[k][l] = 0;
    for (int k = 0; k < 3; ++k) S.gt[k][l] = 0;
  }
}


// ------------------------------------------------------------------ log backward
// in: X (R, t), v = log X (u, w), gv; out: gX = X^-T vee_star(jr_inv(v)^T gv) (Generic::log_backward)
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


template <class T, class Stg>
__attribute__((always_inline)) inline void exp_bwd_block_lanes(const T* v, const T* X, const T* g, T* gv, int n) {
  ExpBwdStage S;
  const int n4 = n & ~3;
  for (int l = 0; l < n4; l += 4) {
    Stg::stage_tangents4(S.v, l, v + 6 * l, S.bad);
    Stg::stage_matrices4(S.R, S.gt, l, X + 16 * l, S.bad);  // (X's t column: not needed, overwritten next)
    Stg::stage_matrices4(S.gR, S.gt, l, g + 16 * l, S.bad);
  }
  for (int l = n4; l < n; ++l) exp_bwd_stage_scalar(S, l, v + 6 * l, X + 16 * l, g + 16 * l);
  exp_bwd_pad(S, n);
  const int np = padded_lanes(n);
  exp_bwd_math(S, np);
  const double* const rows[6] = {S.out[0], S.out[1], S.out[2], S.out[3], S.out[4], S.out[5]};
  for (int l = 0; l < n4; l += 4) Stg::unstage_tangents4(rows, l, gv + 6 * l);
  for (int l = n4; l < n; ++l)
    for (int k = 0; k < 6; ++k) gv[6 * l + k] = static_cast<T>(S.out[k][l]);
  nan_fill(S.bad, gv, n, 6);
}

template <class T, class Stg>
__attribute__((always_inline)) inline void log_bwd_block_lanes(const T* X, const T* v, const T* gv, T* gX, int n) {
  LogBwdStage S;
  const int n4 = n & ~3;
  for (int l = 0; l < n4; l += 4) {
    Stg::stage_matrices4(S.R, S.t, l, X + 16 * l, S.bad);
    Stg::stage_tangents4(S.v, l, v + 6 * l, S.bad);
    Stg::stage_tangents4(S.gv, l, gv + 6 * l, S.bad);
  }
  for (int l = n4; l < n; ++l) log_bwd_stage_scalar(S, l, X + 16 * l, v + 6 * l, gv + 6 * l);
  log_bwd_pad(S, n);
  const int np = padded_lanes(n);
  log_bwd_math(S, np);
  unstage_elements<Stg, 16>(S.out, n, gX);
  nan_fill(S.bad, gX, n, 16);
}
template <class T>
TORCHLIE_LANE_BODY(Se3ExpBackwardLanes, (const T* v, const T* X, const T* g, T* gv, int n),
                   exp_bwd_block_lanes<T, Staging>(v, X, g, gv, n));
template <class T>
TORCHLIE_LANE_BODY(Se3LogBackwardLanes, (const T* X, const T* v, const T* gv, T* gX, int n),
                   log_bwd_block_lanes<T, Staging>(X, v, gv, gX, n));
template <class T>
TORCHLIE_LANE_BODY(Se3ActLanes, (const T* X, const T* p, T* out, int n), act4_block_impl<T, Staging>(X, p, out, n));
template <class T>
TORCHLIE_LANE_BODY(Se3ActBackwardLanes, (const T* X, const T* p, const T* g, T* gX, T* gp, int n),
                   act4_backward_block_impl<T, Staging>(X, p, g, gX, gp, n));
template <class T>
TORCHLIE_LANE_BODY(Se3ActJacobianLanes, (const T* X, const T* p, T* J, int n),
                   act4_jacobian_block_impl<SE3, T, Staging>(X, p, J, n));
template <class T>
TORCHLIE_LANE_BODY(Se3ActJacobianBackwardLanes, (const T* X, const T* p, const T* gJ, T* gX, T* gp, int n),
                   act4_jacobian_backward_block_impl<SE3, T, Staging>(X, p, gJ, gX, gp, n));

}  // namespace

void se3_exp_block(const double* v, double* X, int n) { simd_dispatch<Se3ExpLanes<double>>(v, X, n); }
void se3_exp_block(const float* v, float* X, int n) { simd_dispatch_float32<Se3ExpLanes<float>>(v, X, n); }
void se3_log_block(const double* X, double* v, int n) { simd_dispatch<Se3LogLanes<double>>(X, v, n); }
void se3_log_block(const float* X, float* v, int n) { simd_dispatch_float32<Se3LogLanes<float>>(X, v, n); }
void se3_exp_backward_block(const double* v, const double* X, const double* g, double* gv, int n) {
  simd_dispatch<Se3ExpBackwardLanes<double>>(v, X, g, gv, n);
}
void se3_exp_backward_block(const float* v, const float* X, const float* g, float* gv, int n) {
  simd_dispatch_float32<Se3ExpBackwardLanes<float>>(v, X, g, gv, n);
}
void se3_log_backward_block(const double* X, const double* v, const double* gv, double* gX, int n) {
  simd_dispatch<Se3LogBackwardLanes<double>>(X, v, gv, gX, n);
}
void se3_log_backward_block(const float* X, const float* v, const float* gv, float* gX, int n) {
  simd_dispatch_float32<Se3LogBackwardLanes<float>>(X, v, gv, gX, n);
}

void se3_act_block(const double* X, const double* p, double* out, int n) {
  simd_dispatch<Se3ActLanes<double>>(X, p, out, n);
}
void se3_act_block(const float* X, const float* p, float* out, int n) {
  simd_dispatch_float32<Se3ActLanes<float>>(X, p, out, n);
}
void se3_act_backward_block(const double* X, const double* p, const double* g, double* gX, double* gp, int n) {
  simd_dispatch<Se3ActBackwardLanes<double>>(X, p, g, gX, gp, n);
}
void se3_act_backward_block(const float* X, const float* p, const float* g, float* gX, float* gp, int n) {
  simd_dispatch_float32<Se3ActBackwardLanes<float>>(X, p, g, gX, gp, n);
}

void se3_act_jacobian_block(const double* X, const double* p, double* J, int n) {
  simd_dispatch<Se3ActJacobianLanes<double>>(X, p, J, n);
}
void se3_act_jacobian_block(const float* X, const float* p, float* J, int n) {
  simd_dispatch_float32<Se3ActJacobianLanes<float>>(X, p, J, n);
}
void se3_act_jacobian_backward_block(const double* X, const double* p, const double* gJ, double* gX, double* gp,
                                     int n) {
  simd_dispatch<Se3ActJacobianBackwardLanes<double>>(X, p, gJ, gX, gp, n);
}
void se3_act_jacobian_backward_block(const float* X, const float* p, const float* gJ, float* gX, float* gp, int n) {
  simd_dispatch_float32<Se3ActJacobianBackwardLanes<float>>(X, p, gJ, gX, gp, n);
}

}  // namespace torchlie
