// SO3's lane bodies, shared with SE3 and Sim3's block functions: the rotation coefficients
// A..E (and V^-1's) and the rotation logarithm, lane-wise over structure-of-arrays buffers.
#pragma once
// (simd/lanes.h first: its no-trapping-math pragma covers everything the block files include)
#include "simd/lanes.h"

#include "groups/so3/so3.h"

namespace torchlie {

// Rotation coefficients A = sin t / t, B = (1 - cos t) / t^2, C = (t - sin t) / t^3 (eq 103,
// 124, 155-158) of n lanes from their t^2 (n a multiple of kLaneStep; the output arrays hold
// kCoeffBlock values); with kHigher also D = (1/2 - B)/t^2 and E = (1/6 - C)/t^2 (trig4, trig5,
// for the SE3 backward), with kVinvOut the V^-1 coefficient vinv = (1 - (t/2) cot(t/2)) / t^2
// (eq 125, for the SE3 log backward). The series below t^2 = 1 (the Horner of rot_coeffs) and the
// closed form above, blended per lane; sin and cos from a Cody-Waite reduction by pi/2
// (three-part constant, exact for t < 2^20) and the Cephes minimax polynomials on [-pi/4, pi/4]
// (<= 1 ulp); lanes with t >= 2^20 or non-finite t take the scalar rot_coeffs.
template <bool kHigher, bool kVinvOut = false>
__attribute__((always_inline)) inline void rot_coeffs_block_impl(const double* t2v, double* Av, double* Bv, double* Cv,
                                                                 double* Dv, double* Ev, int n, double* Vv = nullptr) {
  int nbad = 0;
#pragma omp simd reduction(+ : nbad)
  for (int l = 0; l < n; ++l) {
    const double t2 = t2v[l];
    // series (t^2 < 1): sum_j (-t^2)^j / (2j + m)!, m = 1, 2, 3 (the remainder_series terms)
    double a = 0, b = 0, c = 0, d = 0, e = 0;
    for (int j = kSeriesTerms - 1; j >= 0; --j) {
      a = kInvFactorial.v[2 * j + 1] - t2 * a;
      b = kInvFactorial.v[2 * j + 2] - t2 * b;
      c = kInvFactorial.v[2 * j + 3] - t2 * c;
      if constexpr (kHigher) {
        d = kInvFactorial.v[2 * j + 4] - t2 * d;
        e = kInvFactorial.v[2 * j + 5] - t2 * e;
      }
    }
    // closed form (t^2 >= 1); the argument is clamped so that every lane computes finite
    // numbers (the series lanes discard it)
    const double t = std::sqrt(t2 < 1 ? 1.0 : (t2 < kMaxReduce * kMaxReduce ? t2 : 1.0));
    // sin and cos of the half angle h = t/2: sin t = 2 sh ch and 1 - cos t = 2 sh^2 without
    // the cancellation of 1 - cos t near t = 2 pi k
    const double h = 0.5 * t;
    const double kd = (h * kTwoOverPi + kRoundMagic) - kRoundMagic;
    // r = h - kd pi/2 as r + tail (double-double): r1 and w are exact, the rounding error of
    // r1 - w is recovered exactly (Fast2Sum), so sin stays accurate near its zeros
    const double r1 = h - kd * kP1, w = kd * kP2;
    const double r = r1 - w;
    const double tail = ((r1 - r) - w) - kd * kP3;
    const double z = r * r;
    const double sr = r + (r * z * (((((S0 * z + S1) * z + S2) * z + S3) * z + S4) * z + S5) + tail);
    const double cr = 1 - 0.5 * z + (z * z * (((((C0 * z + C1) * z + C2) * z + C3) * z + C4) * z + C5) - tail * r);
    const int q = static_cast<int>(kd) & 3;
    const double sw = (q & 1) ? cr : sr, cw = (q & 1) ? sr : cr;
    const double sh = (q & 2) ? -sw : sw;
    const double ch = ((q + 1) & 2) ? -cw : cw;
    const double s = 2 * sh * ch;
    const double it = 1 / t, it2 = it * it;
    const double ca = s * it, cb = 2 * sh * sh * it2, cc = (t - s) * it2 * it;
    const bool series = t2 < 1;
    Av[l] = series ? a : ca;
    Bv[l] = series ? b : cb;
    Cv[l] = series ? c : cc;
    if constexpr (kHigher) {  // D = (1/2 - B)/t^2, E = (1/6 - C)/t^2 (trig4, trig5; t^2 >= 1 here)
      Dv[l] = series ? d : (0.5 - cb) * it2;
      Ev[l] = series ? e : (1.0 / 6 - cc) * it2;
    }
    if constexpr (kVinvOut) {  // (1 - h cot h) / t^2, h = t/2 (eq 125; series eq 162-163)
      double vs = 0;
#pragma GCC unroll 11
      for (int j = 10; j >= 0; --j) vs = kVinv[j] + t2 * vs;
      const double ish = 1 / sh;  // sh = 0 only at t = 2 pi k, where jl_inv is singular
      Vv[l] = series ? vs : (1 - h * ch * ish) * it2;
    }
    nbad += (t2 < kMaxReduce * kMaxReduce) ? 0 : 1;
  }
  if (nbad)
    for (int l = 0; l < n; ++l)
      if (!(t2v[l] < kMaxReduce * kMaxReduce)) {
        const RotCoeffs k = rot_coeffs(t2v[l], kHigher);
        Av[l] = k.A, Bv[l] = k.B, Cv[l] = k.C;
        if constexpr (kHigher) Dv[l] = k.D, Ev[l] = k.E;
        if constexpr (kVinvOut) Vv[l] = vinv_coeff(t2v[l], std::sqrt(t2v[l]));
      }
}

// Rotation logarithm of n lanes (n a multiple of kLaneStep) of rotation matrices given entry-wise
// (R[3 i + j][l] = R_ij of element l): w = theta * axis, theta, and the SE3 coefficient
// vinv = (1 - (theta/2) cot(theta/2)) / theta^2 (eq 125, series below theta^2 = 1). Branch-free
// Shepperd quaternion (the largest of trace, R00, R11, R22 picks the stable formula, by blends),
// kept unnormalised (scaled by 2 sqrt(d): no sqrt or division, the rest is scale-invariant), then
// theta/2 = atan2(|q_v|, q0) with atan on [0, tan(pi/8)] by its minimax polynomial (atan_poly,
// simd/lanes.h: 13 terms, within 1.8e-18 of atan(z)/z) after the reductions
// atan(y) = pi/4 + atan((y-1)/(y+1)) and atan2(n, q0) = pi/2 - atan(q0/n); theta/|q_v| is formed without dividing by |q_v| near 0. One
// sqrt and three divisions a lane (two without vinv: kWithVinv = false, vinv unused).
template <bool kWithVinv = true>
__attribute__((always_inline)) inline void so3_log_block_impl(const double (*R)[kCoeffBlock], double (*w)[kCoeffBlock],
                                                              double* theta, double* vinv, int n) {
#pragma omp simd
  for (int l = 0; l < n; ++l) {
    const double r00 = R[0][l], r01 = R[1][l], r02 = R[2][l], r10 = R[3][l], r11 = R[4][l], r12 = R[5][l],
                 r20 = R[6][l], r21 = R[7][l], r22 = R[8][l];
    const double tr = r00 + r11 + r22;
    // (bitwise & on the comparisons: no short-circuit control flow, so the loop vectorises)
    const bool c0 = (tr >= r00) & (tr >= r11) & (tr >= r22);
    const bool c1 = !c0 & (r00 >= r11) & (r00 >= r22);
    const bool c2 = !c0 & !c1 & (r11 >= r22);
    // case selection by single-level blends (nested conditionals would not if-convert)
    double d = 1 + r22 - r00 - r11;
    d = c2 ? 1 + r11 - r00 - r22 : d;
    d = c1 ? 1 + r00 - r11 - r22 : d;
    d = c0 ? 1 + tr : d;
    // Shepperd's quaternion times its scale s = 2 sqrt(d) > 0: the big component is s^2/4 = d
    // and the others are the plain sums/differences (no sqrt, no division). Everything below
    // (atan2(|q_v|, q0), w = theta q_v/|q_v|, (theta/2) cot(theta/2)) is invariant under a
    // positive scale of q, so the unit quaternion is never formed.
    const double big = d;
    const double a = r21 - r12, b = r02 - r20, c = r10 - r01;
    const double s01 = r01 + r10, s02 = r02 + r20, s12 = r12 + r21;
    double q0 = c, q1 = s02, q2 = s12, q3 = big;            // case 3
    q0 = c2 ? b : q0, q1 = c2 ? s01 : q1, q2 = c2 ? big : q2, q3 = c2 ? s12 : q3;
    q0 = c1 ? a : q0, q1 = c1 ? big : q1, q2 = c1 ? s01 : q2, q3 = c1 ? s02 : q3;
    q0 = c0 ? big : q0, q1 = c0 ? a : q1, q2 = c0 ? b : q2, q3 = c0 ? c : q3;
    const double sg = q0 < 0 ? -1.0 : 1.0;
    q0 *= sg, q1 *= sg, q2 *= sg, q3 *= sg;
    const double nv = std::sqrt(q1 * q1 + q2 * q2 + q3 * q3);
    // theta/2 = atan2(nv, q0), q0 >= 0, nv >= 0, max(nv, q0) >= s/sqrt(2) > 0
    const bool lo = nv <= q0;
    const double mn = std::min(nv, q0), mx = std::max(nv, q0);
    // atan(mn/mx) directly on [0, tan(pi/8)], or as pi/4 + atan((mn - mx)/(mn + mx)) above it:
    // one division either way (every division is evaluated unconditionally on a nonzero
    // denominator and the operands are selected before it, so the loop stays vectorised)
    const bool red = mn > kTanPi8 * mx;
    const double z = (red ? mn - mx : mn) / (red ? mn + mx : mx);
    const double P = atan_poly(z * z);  // atan(z) = z P(z^2)
    const double at = (red ? kPi4 : 0.0) + z * P;
    const double half = lo ? at : kPi2 - at;
    const double th = 2 * half;
    // f = theta / nv: 2 P(z^2) / q0 when theta/2 = atan(z) with z = nv/q0 (no division by a
    // small nv), else theta / nv (nv > 0 there); again one division on selected operands
    const bool direct = lo & !red;
    const double f = (direct ? 2 * P : th) / (direct ? (q0 > 0 ? q0 : 1.0) : (nv > 0 ? nv : 1.0));
    w[0][l] = f * q1, w[1][l] = f * q2, w[2][l] = f * q3;
    theta[l] = th;
    if constexpr (kWithVinv) {
      const double t2 = th * th, hc = 0.5 * f * q0;  // (theta/2) cot(theta/2) = (theta/nv) q0 / 2
      const double t4 = t2 * t2;  // the series in even and odd powers of t2, as above
      double ve = 0, vo = 0;
#pragma GCC unroll 6
      for (int j = 5; j >= 0; --j) ve = kVinv[2 * j] + t4 * ve;
#pragma GCC unroll 5
      for (int j = 4; j >= 0; --j) vo = kVinv[2 * j + 1] + t4 * vo;
      const double vs = ve + t2 * vo;
      const double it2 = 1 / (t2 < kTrigSeriesT2 ? 1.0 : t2);
      vinv[l] = t2 < kTrigSeriesT2 ? vs : (1 - hc) * it2;
    }
  }
}

// Whole exp of SO3 for a block of n <= kCoeffBlock contiguous elements, in the input's storage
// type: the tangents are widened to double into structure-of-arrays buffers, the coefficients come
// from the blocked A, B above, and the matrix entries R = I + A w_x + B w_x^2 (eq 103) are formed
// lane-wise into per-entry buffers (a loop that reads and writes the storage directly, with
// strides 3 and 9, is not vectorised by GCC) and rounded once on the store. (SE3's exp,
// se3_blocks.cpp, forms the same entries four elements at a time.) A non-finite tangent entry
// makes every entry of that element NaN: bad = sum(w_k * 0) is 0 for finite w and NaN otherwise,
// and is added to each stored entry.
template <class T, class Stg>
__attribute__((always_inline)) inline void rot_exp_block_impl(const T* w, T* R, int n) {
  const int np = padded_lanes(n);  // (every lane through the same vector code, see padded_lanes)
  alignas(64) double ws[3][kCoeffBlock], t2[kCoeffBlock], A[kCoeffBlock], B[kCoeffBlock], C[kCoeffBlock],
      out[9][kCoeffBlock];
  for (int l = 0; l < n; ++l) ws[0][l] = w[l * 3], ws[1][l] = w[l * 3 + 1], ws[2][l] = w[l * 3 + 2];
  for (int l = n; l < np; ++l) ws[0][l] = ws[1][l] = ws[2][l] = 0;
#pragma omp simd
  for (int l = 0; l < np; ++l) t2[l] = ws[0][l] * ws[0][l] + ws[1][l] * ws[1][l] + ws[2][l] * ws[2][l];
  rot_coeffs_block_impl<false>(t2, A, B, C, nullptr, nullptr, np);
#pragma omp simd
  for (int l = 0; l < np; ++l) {
    const double w0 = ws[0][l], w1 = ws[1][l], w2 = ws[2][l];
    const double bad = w0 * 0 + w1 * 0 + w2 * 0;
    const double a = A[l], b = B[l];
    const double s0 = w0 * w0, s1 = w1 * w1, s2 = w2 * w2;
    const double p01 = b * w0 * w1, p02 = b * w0 * w2, p12 = b * w1 * w2;
    const double a0 = a * w0, a1 = a * w1, a2 = a * w2;
    out[0][l] = 1 - b * (s1 + s2) + bad;
    out[1][l] = p01 - a2 + bad;
    out[2][l] = p02 + a1 + bad;
    out[3][l] = p01 + a2 + bad;
    out[4][l] = 1 - b * (s0 + s2) + bad;
    out[5][l] = p12 - a0 + bad;
    out[6][l] = p02 - a1 + bad;
    out[7][l] = p12 + a0 + bad;
    out[8][l] = 1 - b * (s0 + s1) + bad;
  }
  unstage_elements<Stg, 9>(out, n, R);
}

}  // namespace torchlie
