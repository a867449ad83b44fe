// Vectorised rotation coefficients for blocks of elements (structure of arrays).
//
// The scalar kernels spend most of SO3/SE3 exp in libm's sin and cos (and a sqrt and a
// division), one element at a time. rot_coeffs_block computes the coefficients
//   A = sin t / t,  B = (1 - cos t) / t^2,  C = (t - sin t) / t^3   (eq 103, 124, 155-158)
// of n elements from their t^2 at once, branch-free, so that the compiler maps the loop onto
// SIMD registers: the series below t^2 = 1 (the same 12-term Horner as rot_coeffs) and the
// closed form above it are both evaluated and blended per lane; sin and cos come from a
// Cody-Waite reduction by pi/2 (three-part constant, exact for t < 2^20) and the Cephes
// minimax polynomials on [-pi/4, pi/4] (<= 1 ulp). Lanes with t >= 2^20 or non-finite t fall
// back to the scalar rot_coeffs. The functions are compiled for AVX2+FMA and for baseline
// x86-64 and picked at run time by a CPU feature test, so the package runs on any x86-64
// machine.
#pragma once
#include <cstdint>
#include <cstring>

// x86: AVX2+FMA bodies chosen at run time; elsewhere (or with -DTORCHLIE_X86=0) the baseline only
#ifndef TORCHLIE_X86
#if defined(__x86_64__) || defined(__i386__)
#define TORCHLIE_X86 1
#else
#define TORCHLIE_X86 0
#endif
#endif

namespace torchlie {

// The exponent bits of x plus 2^52: bit 63 is set exactly when x is NaN or +-Inf. OR the terms of
// several entries and test bit 63: AND, ADD and OR vectorise (SSE2 has no 64-bit compare) and
// leave no floating-point dependency chain (a running sum of x * 0 costs one add latency per entry).
inline uint64_t nonfinite_bits(double x) {
  uint64_t u;
  std::memcpy(&u, &x, sizeof u);
  return (u & 0x7ff0000000000000ull) + 0x0010000000000000ull;
}

constexpr int kCoeffBlock = 64;  // elements per block: fits L1 with its inputs and outputs
// Every lane loop runs over a multiple of kLaneStep lanes (the AVX-512 width in doubles; a
// multiple of the AVX2 and SSE2 widths too), its inputs padded with harmless values, so that every
// element goes through the same vector code: an epilogue (scalar, or narrower vectors) may contract
// multiply-adds differently, and an element's result would then depend on its position in the batch.
constexpr int kLaneStep = 8;
inline int padded_lanes(int n) { return (n + kLaneStep - 1) & ~(kLaneStep - 1); }

// The SIMD level the block functions (and kernels.h's generic loop) run at, picked once at run
// time from the CPU: each is compiled for baseline x86-64, for AVX2+FMA and for AVX-512
// (F/DQ/VL/BW, 512-bit vectors preferred: the lane loops run eight doubles a step). The same
// arithmetic in every body (the lane loops are written once; multiply-add contraction is the
// only difference, and AVX2 and AVX-512 contract alike). TORCHLIE_DISABLE_AVX512=1 caps the
// level at AVX2, TORCHLIE_DISABLE_AVX2=1 forces the baseline (the tests compare all three).
enum SimdLevel : int { kSimdBaseline = 0, kSimdAvx2 = 1, kSimdAvx512 = 2 };
int simd_level();
inline bool cpu_has_avx2_fma() { return simd_level() >= kSimdAvx2; }
inline bool cpu_has_avx512() { return simd_level() >= kSimdAvx512; }
#define TORCHLIE_TARGET_AVX2 __attribute__((target("avx2,fma")))
#define TORCHLIE_TARGET_AVX512 \
  __attribute__((target("avx512f,avx512dq,avx512vl,avx512bw,avx2,fma,prefer-vector-width=512")))

// (n <= kCoeffBlock; the output arrays must hold kCoeffBlock values: lanes up to padded_lanes(n)
// are written, so that every element runs through the same vector code)
void rot_coeffs_block(const double* t2, double* A, double* B, double* C, int n);
// also D = (1/2 - B)/t^2 and E = (1/6 - C)/t^2 (trig4, trig5), for the SE3 backward
void rot_coeffs_block5(const double* t2, double* A, double* B, double* C, double* D, double* E, int n);
// and the V^-1 coefficient vinv = (1 - (t/2) cot(t/2)) / t^2 (eq 125), for the SE3 log backward
void rot_coeffs_block6(const double* t2, double* A, double* B, double* C, double* D, double* E, double* V, int n);

// The whole exp of n <= kCoeffBlock contiguous SO3 / SE3 tangents (n x 3 / n x 6) into n
// matrices (n x 3 x 3 / n x 4 x 4), computed in double and rounded once on the store; an
// element with a non-finite tangent entry is all-NaN.
void so3_exp_block(const double* w, double* R, int n);
void so3_exp_block(const float* w, float* R, int n);
void se3_exp_block(const double* v, double* X, int n);
void se3_exp_block(const float* v, float* X, int n);

// The exp of n <= kCoeffBlock contiguous SO2 / SE2 tangents (n x 1 / n x 3) into n x 2 x 2 /
// n x 3 x 3 matrices, likewise (lane-wise sin and cos)
void so2_exp_block(const double* v, double* X, int n);
void so2_exp_block(const float* v, float* X, int n);
void se2_exp_block(const double* v, double* X, int n);
void se2_exp_block(const float* v, float* X, int n);
// and the SO2 log of n <= kCoeffBlock contiguous 2 x 2 matrices into angles (lane-wise atan2)
void so2_log_block(const double* X, double* v, int n);
void so2_log_block(const float* X, float* v, int n);

// The whole log of n <= kCoeffBlock contiguous SE3 matrices (n x 4 x 4) into tangents
// (n x 6), in double, rounded once on the store; a matrix with a non-finite entry gives NaN.
void se3_log_block(const double* X, double* v, int n);
void se3_log_block(const float* X, float* v, int n);
// and the SO3 log of n <= kCoeffBlock contiguous 3 x 3 matrices into n x 3 tangents, likewise
void so3_log_matrices_block(const double* R, double* w, int n);
void so3_log_matrices_block(const float* R, float* w, int n);

// SE3 exp and log backward of n <= kCoeffBlock contiguous elements (vec_se3_grad.cpp):
// gv = dL/dv from v, X = exp(v), g = dL/dX; gX = dL/dX from X, v = log(X), gv = dL/dv.
// In double, rounded once on the store; a non-finite entry in any input gives an all-NaN result.
void se3_exp_backward_block(const double* v, const double* X, const double* g, double* gv, int n);
void se3_exp_backward_block(const float* v, const float* X, const float* g, float* gv, int n);
void se3_log_backward_block(const double* X, const double* v, const double* gv, double* gX, int n);
void se3_log_backward_block(const float* X, const float* v, const float* gv, float* gX, int n);

// SL3 / Aff2 exp of n <= kCoeffBlock contiguous tangents (n x 8 / n x 6) into n x 3 x 3
// matrices (vec_expm3.cpp): the 3 x 3 scaling-and-squaring Taylor exponential lane-wise.
void sl3_exp_block(const double* v, double* X, int n);
void sl3_exp_block(const float* v, float* X, int n);
void aff2_exp_block(const double* v, double* X, int n);
void aff2_exp_block(const float* v, float* X, int n);
// and their backward: gv = dL/dv from v, X = exp(v), g = dL/dX, by the Frechet derivative of the
// same Taylor polynomial and squarings (X is read only by the scalar fallback for huge norms)
void sl3_exp_backward_block(const double* v, const double* X, const double* g, double* gv, int n);
void sl3_exp_backward_block(const float* v, const float* X, const float* g, float* gv, int n);
void aff2_exp_backward_block(const double* v, const double* X, const double* g, double* gv, int n);
void aff2_exp_backward_block(const float* v, const float* X, const float* g, float* gv, int n);

// The same for SO3 (vec_se3_grad.cpp): gw from w, R = exp(w), g = dL/dR; gR from R, w = log(R), gv.
void so3_exp_backward_block(const double* w, const double* R, const double* g, double* gw, int n);
void so3_exp_backward_block(const float* w, const float* R, const float* g, float* gw, int n);
void so3_log_backward_block(const double* R, const double* w, const double* gv, double* gR, int n);
void so3_log_backward_block(const float* R, const float* w, const float* gv, float* gR, int n);

// Rotation logarithm of n rotation matrices given entry-wise (R[3 i + j][l] = R_ij of element l):
// w = theta * axis, theta, and the SE3 coefficient vinv = (1 - (theta/2) cot(theta/2)) / theta^2
// (eq 125, series below theta^2 = 1). Branch-free Shepperd quaternion (the largest of
// trace, R00, R11, R22 picks the stable formula, by blends), kept unnormalised (scaled by
// 2 sqrt(d): no sqrt or division, the rest is scale-invariant), then theta/2 = atan2(|q_v|, q0)
// with atan on [0, tan(pi/8)] by its Taylor series (21 terms, truncation < 3e-18) after the
// reductions atan(y) = pi/4 + atan((y-1)/(y+1)) and atan2(n, q0) = pi/2 - atan(q0/n);
// theta/|q_v| is formed without dividing by |q_v| near 0. One sqrt and three divisions a lane.
void so3_log_block(const double (*R)[kCoeffBlock], double (*w)[kCoeffBlock], double* theta, double* vinv, int n);

}  // namespace torchlie
