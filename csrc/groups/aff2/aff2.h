// Aff(2), section 6 of the note: elements [A t; 0 1]; exp and log have no closed form and use
// the 3x3 matrix exponential / logarithm of core/matrix_functions.h.
#pragma once
#include "core/generic.h"
#include "core/matrix_functions.h"
#include "simd/dispatch.h"

namespace torchlie {

// Block functions (groups/aff2/aff2_blocks.cpp, the lane body in core/expm3_lanes.h): exp of
// n <= kCoeffBlock contiguous tangents (n x 6 -> n x 3 x 3), the 3 x 3 scaling-and-squaring Taylor
// exponential lane-wise; its backward gv = dL/dv from v, X = exp(v), g = dL/dX by the Frechet
// derivative of the same polynomial and squarings (X is read only by the scalar fallback); log of
// n elements (n x 3 x 3 -> n x 6) by the Gregory series lane-wise near the identity, the scalar
// logm3 elsewhere; its backward gX from X, v = log(X), gv by the Frechet derivative of the same
// series (v is read only by the scalar fallback).
void aff2_exp_block(const double* v, double* X, int n);
void aff2_exp_backward_block(const double* v, const double* X, const double* g, double* gv, int n);
void aff2_exp_backward_block(const float* v, const float* X, const float* g, float* gv, int n);
void aff2_log_block(const double* X, double* v, int n);
void aff2_log_backward_block(const double* X, const double* v, const double* gv, double* gX, int n);

struct Aff2 {
  // the last row of every element is the structural [0 0 1] (written exactly by exp)
  static constexpr bool kAffine = true;
  static constexpr int K = 6, N = 3, D = 2;
  static constexpr const char* name = "Aff2";
  static constexpr real gens[K][N * N] = {  // eq 73-74
      {0, 0, 1, 0, 0, 0, 0, 0, 0},
      {0, 0, 0, 0, 0, 1, 0, 0, 0},
      {0, -1, 0, 1, 0, 0, 0, 0, 0},
      {1, 0, 0, 0, 1, 0, 0, 0, 0},
      {1, 0, 0, 0, -1, 0, 0, 0, 0},
      {0, 1, 0, 1, 0, 0, 0, 0, 0}};

  static void exp(const real* v, real* X) {
    real H[9];
    Generic<Aff2>::hat(v, H);
    expm<3>(H, X);  // exp alone (core/matrix_functions.h)
    X[6] = 0, X[7] = 0, X[8] = 1;  // exact structural row
  }
  // n <= kCoeffBlock elements at once (declared above); float32 widened for them by run_blocks
  // (batch/blocks.h), except in the exp backward
  static void exp_block(const double* v, double* X, int n) { aff2_exp_block(v, X, n); }
  // elements per parallel chunk of the exp / exp backward blocks: the Taylor exponential is heavy
  static constexpr int64_t kExpBlockGrain = 256;
  template <class T>
  static void exp_backward_block(const T* v, const T* X, const T* g, T* gv, int n) {
    aff2_exp_backward_block(v, X, g, gv, n);
  }
  static void log_block(const double* X, double* v, int n) { aff2_log_block(X, v, n); }
  static void log_backward_block(const double* X, const double* v, const double* gv, double* gX, int n) {
    aff2_log_backward_block(X, v, gv, gX, n);
  }
  static void log(const real* X, real* v) {
    real L[9];
    if (!logm3(X, L)) {  // no real principal logarithm
      for (int i = 0; i < K; ++i) v[i] = std::numeric_limits<real>::quiet_NaN();
      return;
    }
    Generic<Aff2>::vee(L, v);
  }
  static void inv(const real* X, real* Y) {  // eq 72
    const real det = X[0] * X[4] - X[1] * X[3], f = 1 / det;
    Y[0] = f * X[4], Y[1] = -f * X[1], Y[3] = -f * X[3], Y[4] = f * X[0];
    Y[2] = -(Y[0] * X[2] + Y[1] * X[5]);
    Y[5] = -(Y[3] * X[2] + Y[4] * X[5]);
    Y[6] = 0, Y[7] = 0, Y[8] = 1;
  }
  // eq 81-82 written out is conjugation in the note's basis; we use conjugation directly.
  static void adjoint(const real* X, real* A) { Generic<Aff2>::adjoint_by_conjugation(X, A); }
  static void jl(const real* v, real* J) { Generic<Aff2>::jl_series(v, J); }
  static void jl_inv(const real* v, real* J) { Generic<Aff2>::jl_inv_by_inversion(v, J); }
};

}  // namespace torchlie
