// SO2's block functions (declared in groups/so2/so2.h), compiled for every instruction set
// through simd_dispatch; the exp and log lane bodies are in groups/so2/so2_lanes.h (shared with
// SE2), the backward ones below.
#include "groups/so2/so2_lanes.h"

namespace torchlie {

namespace {
// The exp and log backward of n <= kCoeffBlock contiguous elements, Generic<SO2>'s formulas
// (jr = jr_inv = 1): gv = <G, X^T g> = (X^T g)_10 - (X^T g)_01 and gX = X^-T vee_star(gv) =
// X [0 -gv/2; gv/2 0]. A non-finite entry of any operand gives an all-NaN element.
template <class T, class Stg>
__attribute__((always_inline)) inline void so2_exp_backward_impl(const T* v, const T* X, const T* g, T* gv, int n) {
  const int np = padded_lanes(n);
  alignas(64) double xs[4][kCoeffBlock], gs[4][kCoeffBlock], out[kCoeffBlock];
  const uint64_t bad = nonfinite_elements(v, n, 1) | nonfinite_elements(X, n, 4) | nonfinite_elements(g, n, 4);
  stage_elements<Stg, 4>(xs, n, X);
  stage_elements<Stg, 4>(gs, n, g);
  for (int l = n; l < np; ++l)
    for (int e = 0; e < 4; ++e) xs[e][l] = gs[e][l] = 0;
#pragma omp simd
  for (int l = 0; l < np; ++l)
    out[l] = (xs[1][l] * gs[0][l] + xs[3][l] * gs[2][l]) - (xs[0][l] * gs[1][l] + xs[2][l] * gs[3][l]);
  for (int l = 0; l < n; ++l) gv[l] = static_cast<T>(out[l]);
  nan_fill(bad, gv, n, 1);
}

template <class T, class Stg>
__attribute__((always_inline)) inline void so2_log_backward_impl(const T* X, const T* v, const T* gv, T* gX, int n) {
  const int np = padded_lanes(n);
  alignas(64) double xs[4][kCoeffBlock], hs[kCoeffBlock], out[4][kCoeffBlock];
  const uint64_t bad = nonfinite_elements(X, n, 4) | nonfinite_elements(v, n, 1) | nonfinite_elements(gv, n, 1);
  for (int l = 0; l < n; ++l) hs[l] = gv[l];
  stage_elements<Stg, 4>(xs, n, X);
  for (int l = n; l < np; ++l) {
    hs[l] = 0;
    for (int e = 0; e < 4; ++e) xs[e][l] = 0;
  }
#pragma omp simd
  for (int l = 0; l < np; ++l) {
    const double h = 0.5 * hs[l];
    out[0][l] = xs[1][l] * h, out[1][l] = -xs[0][l] * h;
    out[2][l] = xs[3][l] * h, out[3][l] = -xs[2][l] * h;
  }
  unstage_elements<Stg, 4>(out, n, gX);
  nan_fill(bad, gX, n, 4);
}

template <class T>
TORCHLIE_LANE_BODY(So2ExpBackwardLanes, (const T* v, const T* X, const T* g, T* gv, int n),
                   so2_exp_backward_impl<T, Staging>(v, X, g, gv, n));
template <class T>
TORCHLIE_LANE_BODY(So2LogBackwardLanes, (const T* X, const T* v, const T* gv, T* gX, int n),
                   so2_log_backward_impl<T, Staging>(X, v, gv, gX, n));
template <class T>
TORCHLIE_LANE_BODY(So2ExpLanes, (const T* v, T* X, int n), planar_exp_block_impl<T, false, Staging>(v, X, n));
template <class T>
TORCHLIE_LANE_BODY(So2LogLanes, (const T* X, T* v, int n), planar_log_block_impl<T, false>(X, v, n));
}  // namespace

void so2_exp_block(const double* v, double* X, int n) { simd_dispatch<So2ExpLanes<double>>(v, X, n); }
void so2_exp_block(const float* v, float* X, int n) { simd_dispatch_float32<So2ExpLanes<float>>(v, X, n); }
void so2_exp_backward_block(const double* v, const double* X, const double* g, double* gv, int n) {
  simd_dispatch<So2ExpBackwardLanes<double>>(v, X, g, gv, n);
}
void so2_exp_backward_block(const float* v, const float* X, const float* g, float* gv, int n) {
  simd_dispatch_float32<So2ExpBackwardLanes<float>>(v, X, g, gv, n);
}
void so2_log_backward_block(const double* X, const double* v, const double* gv, double* gX, int n) {
  simd_dispatch<So2LogBackwardLanes<double>>(X, v, gv, gX, n);
}
void so2_log_backward_block(const float* X, const float* v, const float* gv, float* gX, int n) {
  simd_dispatch_float32<So2LogBackwardLanes<float>>(X, v, gv, gX, n);
}
void so2_log_block(const double* X, double* v, int n) { simd_dispatch<So2LogLanes<double>>(X, v, n); }
void so2_log_block(const float* X, float* v, int n) { simd_dispatch_float32<So2LogLanes<float>>(X, v, n); }

}  // namespace torchlie
