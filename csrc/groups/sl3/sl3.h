// SL(3), section 7 of the note: unit-determinant 3x3 matrices (homographies).
#pragma once
#include "core/generic.h"
#include "core/matrix_functions.h"
#include "simd/dispatch.h"

namespace torchlie {

// Block functions (groups/sl3/sl3_blocks.cpp, the lane body in core/expm3_lanes.h): exp of
// n <= kCoeffBlock contiguous tangents (n x 8 -> n x 3 x 3), the 3 x 3 scaling-and-squaring Taylor
// exponential lane-wise; its backward gv = dL/dv from v, X = exp(v), g = dL/dX by the Frechet
// derivative of the same polynomial and squarings (X is read only by the scalar fallback); log of
// n elements (n x 3 x 3 -> n x 8) by the Gregory series lane-wise near the identity, the scalar
// logm3 elsewhere; its backward gX from X, v = log(X), gv by the Frechet derivative of the same
// series (v is read only by the scalar fallback).
void sl3_exp_block(const double* v, double* X, int n);
void sl3_exp_backward_block(const double* v, const double* X, const double* g, double* gv, int n);
void sl3_exp_backward_block(const float* v, const float* X, const float* g, float* gv, int n);
void sl3_log_block(const double* X, double* v, int n);
void sl3_log_backward_block(const double* X, const double* v, const double* gv, double* gX, int n);

struct SL3 {
  // the last row of every element is the structural [0 0 1] (written exactly by exp)
  static constexpr bool kAffine = false;
  static constexpr int K = 8, N = 3, D = 2;
  static constexpr const char* name = "SL3";
  static constexpr real gens[K][N * N] = {  // eq 85-87
      {0, 0, 1, 0, 0, 0, 0, 0, 0},
      {0, 0, 0, 0, 0, 1, 0, 0, 0},
      {0, -1, 0, 1, 0, 0, 0, 0, 0},
      {1, 0, 0, 0, 1, 0, 0, 0, -2},
      {1, 0, 0, 0, -1, 0, 0, 0, 0},
      {0, 1, 0, 1, 0, 0, 0, 0, 0},
      {0, 0, 0, 0, 0, 0, 1, 0, 0},
      {0, 0, 0, 0, 0, 0, 0, 1, 0}};

  static void exp(const real* v, real* X) {
    real H[9];
    Generic<SL3>::hat(v, H);
    expm<3>(H, X);  // exp alone (core/matrix_functions.h)
  }
  // n <= kCoeffBlock elements at once (declared above); float32 widened for them by run_blocks
  // (batch/blocks.h), except in the exp backward
  static void exp_block(const double* v, double* X, int n) { sl3_exp_block(v, X, n); }
  // elements per parallel chunk of the exp / exp backward blocks: the Taylor exponential is heavy
  static constexpr int64_t kExpBlockGrain = 256;
  template <class T>
  static void exp_backward_block(const T* v, const T* X, const T* g, T* gv, int n) {
    sl3_exp_backward_block(v, X, g, gv, n);
  }
  static void log_block(const double* X, double* v, int n) { sl3_log_block(X, v, n); }
  static void log_backward_block(const double* X, const double* v, const double* gv, double* gX, int n) {
    sl3_log_backward_block(X, v, gv, gX, n);
  }
  static void log(const real* X, real* v) {
    real L[9];
    if (!logm3(X, L)) {  // no real principal logarithm
      for (int i = 0; i < K; ++i) v[i] = std::numeric_limits<real>::quiet_NaN();
      return;
    }
    Generic<SL3>::vee(L, v);
  }
  static void inv(const real* X, real* Y) { inv3(X, Y); }  // adjugate / det (det = 1 on the group)
  // eq 88-91: alg^-1 . C_H . alg, i.e. conjugation
  static void adjoint(const real* X, real* A) { Generic<SL3>::adjoint_by_conjugation(X, A); }
  static void jl(const real* v, real* J) { Generic<SL3>::jl_series(v, J); }
  static void jl_inv(const real* v, real* J) { Generic<SL3>::jl_inv_by_inversion(v, J); }
};

}  // namespace torchlie
