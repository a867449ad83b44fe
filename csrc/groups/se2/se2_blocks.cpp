// SE2's block functions (declared in groups/se2/se2.h): the exp and log lanes of SO2
// (groups/so2/so2_lanes.h) with the translation, compiled for every instruction set through simd_dispatch.
#include "groups/so2/so2_lanes.h"

namespace torchlie {

namespace {
template <class T>
TORCHLIE_LANE_BODY(Se2ExpLanes, (const T* v, T* X, int n), planar_exp_block_impl<T, true>(v, X, n));
template <class T>
TORCHLIE_LANE_BODY(Se2LogLanes, (const T* X, T* v, int n), planar_log_block_impl<T, true>(X, v, n));
}  // namespace

void se2_exp_block(const double* v, double* X, int n) { simd_dispatch<Se2ExpLanes<double>>(v, X, n); }
void se2_exp_block(const float* v, float* X, int n) { simd_dispatch<Se2ExpLanes<float>>(v, X, n); }
void se2_log_block(const double* X, double* v, int n) { simd_dispatch<Se2LogLanes<double>>(X, v, n); }
void se2_log_block(const float* X, float* v, int n) { simd_dispatch<Se2LogLanes<float>>(X, v, n); }

}  // namespace torchlie
