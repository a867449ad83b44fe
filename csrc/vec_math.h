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
// back to the scalar rot_coeffs. The function is compiled for AVX2+FMA and for baseline
// x86-64 and picked at load time by the CPU (GCC target_clones), so the package runs on any
// x86-64 machine.
#pragma once
#include <cstdint>

namespace torchlie {

constexpr int kCoeffBlock = 64;  // elements per block: fits L1 with its inputs and outputs

void rot_coeffs_block(const double* t2, double* A, double* B, double* C, int n);
// also D = (1/2 - B)/t^2 and E = (1/6 - C)/t^2 (trig4, trig5), for the SE3 backward
void rot_coeffs_block5(const double* t2, double* A, double* B, double* C, double* D, double* E, int n);

}  // namespace torchlie
