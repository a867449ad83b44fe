// SO3's block functions (declared in groups/so3/so3.h): the rotation coefficients, exp, log and
// their backward for blocks of n <= kCoeffBlock contiguous elements, lane-wise (the lane bodies in
// groups/so3/so3_lanes.h, shared with SE3), each compiled for every instruction set through
// simd_dispatch.
#include "groups/so3/so3_lanes.h"

namespace torchlie {

namespace {
template <class T>
TORCHLIE_LANE_BODY(So3ExpLanes, (const T* w, T* R, int n), rot_exp_block_impl<T, Staging>(w, R, n));
}  // namespace



void so3_exp_block(const double* w, double* R, int n) { simd_dispatch<So3ExpLanes<double>>(w, R, n); }
void so3_exp_block(const float* w, float* R, int n) { simd_dispatch_float32<So3ExpLanes<float>>(w, R, n); }

// The whole SO3 log of n <= kCoeffBlock contiguous 3 x 3 matrices: staged entry-wise,
// so3_log_block_impl, w stored rounded once; a matrix with a non-finite entry gives NaN.
namespace {
struct So3LogStage {
  alignas(64) double R[9][kCoeffBlock], w[3][kCoeffBlock], th[kCoeffBlock];
};
template <class T, class Stg>
__attribute__((always_inline)) inline void so3_log_matrices_impl(const T* R, T* w, int n) {
  So3LogStage S;
  const uint64_t bad = nonfinite_elements(R, n, 9);
  stage_elements<Stg, 9>(S.R, n, R);
  for (int l = n; l < padded_lanes(n); ++l)  // identity padding (see padded_lanes)
    for (int k = 0; k < 9; ++k) S.R[k][l] = (k % 4 == 0);
  so3_log_block_impl<false>(S.R, S.w, S.th, nullptr, padded_lanes(n));
  for (int l = 0; l < n; ++l)
    for (int k = 0; k < 3; ++k) w[l * 3 + k] = static_cast<T>(S.w[k][l]);
  nan_fill(bad, w, n, 3);
}
template <class T>
TORCHLIE_LANE_BODY(So3LogMatricesLanes, (const T* R, T* w, int n), so3_log_matrices_impl<T, Staging>(R, w, n));
}  // namespace
void so3_log_matrices_block(const double* R, double* w, int n) { simd_dispatch<So3LogMatricesLanes<double>>(R, w, n); }
void so3_log_matrices_block(const float* R, float* w, int n) { simd_dispatch_float32<So3LogMatricesLanes<float>>(R, w, n); }

namespace {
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
template <class Stg, class T>
__attribute__((always_inline)) inline int so3_stage(So3BwdStage& S, const T* w, const T* R, const T* g, int gsize,
                                                   int n) {
  S.bad = nonfinite_elements(w, n, 3) | nonfinite_elements(R, n, 9) | nonfinite_elements(g, n, gsize);
  for (int l = 0; l < n; ++l)
    for (int k = 0; k < 3; ++k) S.w[k][l] = w[3 * l + k];
  stage_elements<Stg, 9>(S.R, n, R);
  if (gsize == 9)
    stage_elements<Stg, 9>(S.g, n, g);
  else
    stage_elements<Stg, 3>(S.g, n, g);
  const int np = padded_lanes(n);
  for (int l = n; l < np; ++l) {
    for (int k = 0; k < 3; ++k) S.w[k][l] = 0;
    for (int k = 0; k < 9; ++k) S.R[k][l] = (k % 4 == 0), S.g[k][l] = 0;
  }
#pragma omp simd
  for (int l = 0; l < np; ++l) S.t2[l] = S.w[0][l] * S.w[0][l] + S.w[1][l] * S.w[1][l] + S.w[2][l] * S.w[2][l];
  return np;
}

template <class T, class Stg>
__attribute__((always_inline)) inline void so3_exp_bwd_impl(const T* w, const T* R, const T* g, T* gw, int n) {
  So3BwdStage S;
  const int np = so3_stage<Stg>(S, w, R, g, 9, n);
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

template <class T, class Stg>
__attribute__((always_inline)) inline void so3_log_bwd_impl(const T* R, const T* w, const T* gv, T* gR, int n) {
  So3BwdStage S;
  const int np = so3_stage<Stg>(S, w, R, gv, 3, n);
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


template <class T>
TORCHLIE_LANE_BODY(So3ExpBackwardLanes, (const T* w, const T* R, const T* g, T* gw, int n),
                   so3_exp_bwd_impl<T, Staging>(w, R, g, gw, n));
template <class T>
TORCHLIE_LANE_BODY(So3LogBackwardLanes, (const T* R, const T* w, const T* gv, T* gR, int n),
                   so3_log_bwd_impl<T, Staging>(R, w, gv, gR, n));
}  // namespace

void so3_exp_backward_block(const double* w, const double* R, const double* g, double* gw, int n) {
  simd_dispatch<So3ExpBackwardLanes<double>>(w, R, g, gw, n);
}
void so3_exp_backward_block(const float* w, const float* R, const float* g, float* gw, int n) {
  simd_dispatch_float32<So3ExpBackwardLanes<float>>(w, R, g, gw, n);
}
void so3_log_backward_block(const double* R, const double* w, const double* gv, double* gR, int n) {
  simd_dispatch<So3LogBackwardLanes<double>>(R, w, gv, gR, n);
}
void so3_log_backward_block(const float* R, const float* w, const float* gv, float* gR, int n) {
  simd_dispatch_float32<So3LogBackwardLanes<float>>(R, w, gv, gR, n);
}

}  // namespace torchlie
