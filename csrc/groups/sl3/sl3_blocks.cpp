// SL3's block functions (declared in groups/sl3/sl3.h): the lane-wise 3 x 3 exponential of
// core/expm3_lanes.h and its backward, compiled for every instruction set through simd_dispatch.
#include "core/expm3_lanes.h"

#include "groups/sl3/sl3.h"

namespace torchlie {

void sl3_exp_block(const double* v, double* X, int n) { simd_dispatch<Expm3Lanes<SL3, double>>(v, X, n); }
void sl3_exp_backward_block(const double* v, const double* X, const double* g, double* gv, int n) {
  simd_dispatch<Expm3BackwardLanes<SL3, double>>(v, X, g, gv, n);
}
void sl3_exp_backward_block(const float* v, const float* X, const float* g, float* gv, int n) {
  simd_dispatch_float32<Expm3BackwardLanes<SL3, float>>(v, X, g, gv, n);
}
void sl3_log_block(const double* X, double* v, int n) { simd_dispatch<Logm3Lanes<SL3, double>>(X, v, n); }
void sl3_log_backward_block(const double* X, const double* v, const double* gv, double* gX, int n) {
  simd_dispatch<Logm3BackwardLanes<SL3, double>>(X, v, gv, gX, n);
}

}  // namespace torchlie
