// SO2's block functions (declared in groups/so2/so2.h), compiled for every instruction set
// through simd_dispatch; the lane bodies are in groups/so2/so2_lanes.h.
#include "groups/so2/so2_lanes.h"

namespace torchlie {

namespace {
template <class T>
TORCHLIE_LANE_BODY(So2ExpLanes, (const T* v, T* X, int n), planar_exp_block_impl<T, false>(v, X, n));
template <class T>
TORCHLIE_LANE_BODY(So2LogLanes, (const T* X, T* v, int n), planar_log_block_impl<T, false>(X, v, n));
}  // namespace

void so2_exp_block(const double* v, double* X, int n) { simd_dispatch<So2ExpLanes<double>>(v, X, n); }
void so2_exp_block(const float* v, float* X, int n) { simd_dispatch<So2ExpLanes<float>>(v, X, n); }
void so2_log_block(const double* X, double* v, int n) { simd_dispatch<So2LogLanes<double>>(X, v, n); }
void so2_log_block(const float* X, float* v, int n) { simd_dispatch<So2LogLanes<float>>(X, v, n); }

}  // namespace torchlie
