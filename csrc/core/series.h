// Taylor-series coefficients of the exponential maps: the remainder functions trig_m / expm_rem_m,
// the rotation coefficients A..E, the Sim(2)/Sim(3) translation coefficients and V^-1's.
//
// All per-element math runs in double (float16/bfloat16/float32 inputs are widened on load
// and rounded on store), so the Taylor thresholds below are those of double.
#pragma once

#include <cmath>

#include "core/small_matrix.h"

namespace torchlie {
// ---------------------------------------------------------------- Taylor coefficients
// Remainder functions of the exponential series (Section 11 of the note generalised):
//   trig_m(t2) = sum_j (-t2)^j / (2j+m)!        so  trig_1 = sin t / t       (eq 154)
//                                                   trig_2 = (1-cos t)/t^2   (eq 156)
//                                                   trig_3 = (t-sin t)/t^3   (eq 158)
//                                                   trig_4 = (1/2-trig_2)/t^2 (eq 160)
//   expm_rem_m(x) = sum_j (-x)^j / (j+m)!       so  expm_rem_1 = (1-e^-x)/x      (eq 164)
//                                                   expm_rem_2 = (e^-x-1+x)/x^2  (eq 166)
//                                                   expm_rem_3 = (1/2-expm_rem_2)/x  (eq 168)
// (torchlie/reference/_series.py: trig(m, t2) and expm_rem(m, x), the same functions)
// Below the switch point the series (Horner, enough terms for double precision over the
// whole range: the first omitted term is below 1e-17 relative) is used; above it the closed
// form, whose cancellation error there is a few ulps. The switch points were chosen from
// the measured error of both branches (benchmarks/accuracy.py, docs/accuracy.md).
constexpr real kTrigSeriesT2 = 1.0;   // theta^2 < 1
constexpr real kExpSeriesX = 1.0;     // |lambda| < 1
constexpr int kSeriesTerms = 12;
// Below this lambda, e^-lambda exceeds 1e299 and lambda (cos theta - e^-lambda) overflows
// although (e^{i theta} - e^-lambda) / (lambda + i theta) is finite up to lambda = -709.78 (where
// e^-lambda itself overflows): the closed forms of sim_coeffs / sim_coeffs_d / sim_g1 divide by
// the denominator before multiplying there. Above it they keep the unscaled expressions.
constexpr real kSimScaledLambda = -690.0;

struct InvFactorialTable {
  real v[64];
  constexpr InvFactorialTable() : v() {
    real f = 1;
    v[0] = 1;
    for (int i = 1; i < 64; ++i) f *= i, v[i] = 1 / f;
  }
};
inline constexpr InvFactorialTable kInvFactorial{};
inline real inv_factorial(int n) { return kInvFactorial.v[n]; }

// sum_{j<terms} (-x)^j c_j with c_j = 1/(step*j+m)!; for |x| < 1 the first omitted term is
// below 1/(2*12+m)! (step 2) or 1/(20+m)! (step 1), i.e. under 1e-19 relative.
inline real remainder_series(real x, int m, int step) {
  real acc = 0;
  const int terms = step == 1 ? 20 : kSeriesTerms;
  for (int j = terms - 1; j >= 0; --j) acc = inv_factorial(step * j + m) - x * acc;
  return acc;
}

inline real trig1(real t2, real t) { return t2 < kTrigSeriesT2 ? remainder_series(t2, 1, 2) : std::sin(t) / t; }
inline real trig2(real t2, real t) {
  // 1 - cos t = 2 sin^2(t/2): no cancellation
  if (t2 < kTrigSeriesT2) return remainder_series(t2, 2, 2);
  const real s = std::sin(0.5 * t);
  return 2 * s * s / t2;
}
inline real trig3(real t2, real t) { return t2 < kTrigSeriesT2 ? remainder_series(t2, 3, 2) : (t - std::sin(t)) / (t2 * t); }
inline real trig4(real t2, real t) { return t2 < kTrigSeriesT2 ? remainder_series(t2, 4, 2) : (0.5 - trig2(t2, t)) / t2; }
inline real trig5(real t2, real t) { return t2 < kTrigSeriesT2 ? remainder_series(t2, 5, 2) : (1.0 / 6 - trig3(t2, t)) / t2; }

inline real expm_rem1(real x) { return std::abs(x) < kExpSeriesX ? remainder_series(x, 1, 1) : -std::expm1(-x) / x; }

// A = trig1, B = trig2, C = trig3 (and optionally D = trig4, E = trig5) sharing one sin/cos.
struct RotCoeffs {
  real A, B, C, D, E;
};
inline RotCoeffs rot_coeffs(real t2, bool higher = false) {
  RotCoeffs k;
  if (t2 < kTrigSeriesT2) {
    k.A = remainder_series(t2, 1, 2);
    k.B = remainder_series(t2, 2, 2);
    k.C = remainder_series(t2, 3, 2);
    if (higher) k.D = remainder_series(t2, 4, 2), k.E = remainder_series(t2, 5, 2);
    return k;
  }
  const real t = std::sqrt(t2), s = std::sin(t), c = std::cos(t);
  k.A = s / t;
  k.B = (1 - c) / t2;  // t >= 1: no cancellation
  k.C = (t - s) / (t2 * t);
  if (higher) k.D = (0.5 - k.B) / t2, k.E = (1.0 / 6 - k.C) / t2;
  return k;
}

// Coefficients of the Sim(2)/Sim(3) translation map V = int_0^1 e^{-lambda(1-s)} exp(s w_x) ds
// (eq 59-68, 136-151): with F_k(lambda) = expm_rem_k(lambda),
//   W_a(theta, lambda) = sum_{j,m>=0} (-lambda)^m (-theta^2)^j / (2j+m+a)!
//                      = sum_j (-theta^2)^j F_{2j+a}(lambda),
// Sim3: V = F_1 I + W_2 w_x + W_3 w_x^2 (the note's X, Y, Z of eq 146-148);
// Sim2: V = W_1 I + theta W_2 J (the note's X and Y of eq 65-67).
// Eade's alpha-blend (eq 147-148) equals these exactly; this form has no 0/0 at the origin
// and no cancellation: for theta^2 < 1 the series in theta^2 with F_k from a stable
// recurrence (downward for |lambda| < 1, upward otherwise); for theta^2 >= 1 the closed form
// (e^{i theta} - e^{-lambda}) / (lambda + i theta) = W_1 + i theta W_2.
inline void sim_coeffs(real t2, real t, real lam, real& W1, real& W2, real& W3) {
  if (t2 < kTrigSeriesT2) {
    constexpr int J = 12, KMAX = 2 * J + 2;  // need F_1 .. F_{2(J-1)+3}
    real F[KMAX + 2];
    if (std::abs(lam) < kExpSeriesX) {
      F[KMAX + 1] = remainder_series(lam, KMAX + 1, 1);
      for (int k = KMAX; k >= 1; --k) F[k] = inv_factorial(k) - lam * F[k + 1];
    } else {
      F[1] = -std::expm1(-lam) / lam;
      for (int k = 1; k <= KMAX; ++k) F[k + 1] = (inv_factorial(k) - F[k]) / lam;
    }
    real a1 = 0, a2 = 0, a3 = 0;
    for (int j = J - 1; j >= 0; --j) {
      a1 = F[2 * j + 1] - t2 * a1;
      a2 = F[2 * j + 2] - t2 * a2;
      a3 = F[2 * j + 3] - t2 * a3;
    }
    W1 = a1, W2 = a2, W3 = a3;
    return;
  }
  const real el = std::exp(-lam), c = std::cos(t), s = std::sin(t);
  const real den = lam * lam + t2;
  real re, im;
  if (lam < kSimScaledLambda) {
    const real ql = lam / den, qt = t / den;
    re = ql * (c - el) + qt * s;
    im = ql * s - qt * (c - el);
  } else {
    re = (lam * (c - el) + t * s) / den;
    im = (lam * s - t * (c - el)) / den;
  }
  W1 = re;
  W2 = im / t;
  W3 = (expm_rem1(lam) - re) / t2;
}

// sim_coeffs together with the partial derivatives the closed-form Sim(3) Jacobian needs
// (d/dlambda and d/d(theta^2) of F_1, W_2, W_3). With G_k = -dF_k/dlambda
//   = sum_m (m+1) (-lambda)^m / (m+k+1)! = int_0^1 (1-s)^(k-1)/(k-1)! s e^{-lambda s} ds > 0,
//   dW_a/dlambda = -sum_j (-theta^2)^j G_{2j+a},
//   dW_a/d(theta^2) = -sum_j (j+1) (-theta^2)^j F_{2j+a+2}.
// theta^2 < 1: these series, with F_k and G_k from recurrences that need no subtraction of
// nearly equal terms (G_k = 1/(k+1)! - lambda (G_{k+1} + F_{k+2}) downward for |lambda| < 1;
// upward from the closed forms F_1 = (1-e^-lambda)/lambda, G_1 = (1-e^-lambda (1+lambda))/lambda^2
// otherwise). theta^2 >= 1: f = W_1 + i theta W_2 = (e^{i theta} - e^-lambda)/z, z = lambda + i theta,
// differentiated in closed form: f_lambda = (e^-lambda - f)/z, f_theta = i (e^{i theta} - f)/z.
struct SimCoeffsD {
  real F1, W2, W3;     // V = F1 I + W2 w_x + W3 w_x^2
  real W1;             // Re mu = F1 - theta^2 W3 without cancellation (V^-1, Sim3::v_matrix_inv)
  real F1l, W2l, W3l;  // d/dlambda
  real W2t, W3t;       // d/d(theta^2)
};
inline real sim_g1(real lam) {  // G_1 = -dF_1/dlambda
  if (std::abs(lam) < kExpSeriesX) {
    real acc = 0;
    for (int m = 19; m >= 0; --m) acc = (m + 1) * inv_factorial(m + 2) - lam * acc;
    return acc;
  }
  if (lam < kSimScaledLambda) return 1 / (lam * lam) - std::exp(-lam) * ((1 + lam) / (lam * lam));
  return (1 - std::exp(-lam) * (1 + lam)) / (lam * lam);
}
inline SimCoeffsD sim_coeffs_d(real t2, real t, real lam) {
  SimCoeffsD r;
  if (t2 < kTrigSeriesT2) {
    constexpr int J = 12, KF = 2 * J + 3, KG = 2 * J + 1;
    real F[KF + 2], G[KG + 2];
    if (std::abs(lam) < kExpSeriesX) {
      F[KF + 1] = remainder_series(lam, KF + 1, 1);
      for (int k = KF; k >= 1; --k) F[k] = inv_factorial(k) - lam * F[k + 1];
      real acc = 0;
      for (int m = 19; m >= 0; --m) acc = (m + 1) * inv_factorial(m + KG + 1) - lam * acc;
      G[KG] = acc;
      for (int k = KG - 1; k >= 1; --k) G[k] = inv_factorial(k + 1) - lam * (G[k + 1] + F[k + 2]);
    } else {
      F[1] = -std::expm1(-lam) / lam;
      for (int k = 1; k <= KF; ++k) F[k + 1] = (inv_factorial(k) - F[k]) / lam;
      G[1] = sim_g1(lam);
      for (int k = 1; k < KG; ++k) G[k + 1] = (inv_factorial(k + 1) - G[k]) / lam - F[k + 2];
    }
    real w1 = 0, w2 = 0, w3 = 0, w2l = 0, w3l = 0, w2t = 0, w3t = 0;
    for (int j = J - 1; j >= 0; --j) {
      w1 = F[2 * j + 1] - t2 * w1;
      w2 = F[2 * j + 2] - t2 * w2;
      w3 = F[2 * j + 3] - t2 * w3;
      w2l = G[2 * j + 2] - t2 * w2l;
      w3l = G[2 * j + 3] - t2 * w3l;
      w2t = (j + 1) * F[2 * j + 4] - t2 * w2t;
      w3t = (j + 1) * F[2 * j + 5] - t2 * w3t;
    }
    r.F1 = F[1], r.W2 = w2, r.W3 = w3, r.W1 = w1;
    r.F1l = -G[1], r.W2l = -w2l, r.W3l = -w3l;
    r.W2t = -w2t, r.W3t = -w3t;
    return r;
  }
  const real el = std::exp(-lam), c = std::cos(t), s = std::sin(t);
  const real den = lam * lam + t2;
  const bool scaled = lam < kSimScaledLambda;
  const real ql = scaled ? lam / den : 0, qt = scaled ? t / den : 0;  // only the scaled form uses them
  const auto div_z = [&](real a, real b, real& re, real& im) {  // (a + i b) / z
    if (scaled)
      re = a * ql + b * qt, im = b * ql - a * qt;
    else
      re = (a * lam + b * t) / den, im = (b * lam - a * t) / den;
  };
  real fr, fi, flr, fli, ftr, fti;
  div_z(c - el, s, fr, fi);
  div_z(el - fr, -fi, flr, fli);
  div_z(fi - s, c - fr, ftr, fti);  // i (e^{i theta} - f)
  r.F1 = expm_rem1(lam);
  r.W1 = fr;
  r.F1l = -sim_g1(lam);
  r.W2 = fi / t;
  r.W3 = (r.F1 - fr) / t2;
  r.W2l = fli / t;
  r.W3l = (r.F1l - flr) / t2;
  r.W2t = (fti - r.W2) / (2 * t2);
  r.W3t = -(ftr / (2 * t) + r.W3) / t2;
  return r;
}

// (1 - (t/2) cot(t/2)) / t^2 (eq 125, 162), from the half-angle cosine c = cos(t/2) and
// sine s = sin(t/2) so that it stays finite (= 1/pi^2) at t = pi.
inline real vinv_coeff(real t2, real t) {
  if (t2 < kTrigSeriesT2) {
    // 1/12 + t^2/720 + t^4/30240 + t^6/1209600 + ... (eq 162-163), extended: the
    // coefficient of t^(2n-2) is 2^(2n) |B_2n| / ((2n)! 4^n) (Bernoulli numbers B_2n).
    static const real c[] = {1.0 / 12, 1.0 / 720, 1.0 / 30240, 1.0 / 1209600, 1.0 / 47900160,
                             5.284190138687493e-10, 1.3382536530684679e-11, 3.3896802963225827e-13,
                             8.586062056277845e-15, 2.174868698558062e-16, 5.5090028283602295e-18};
    real acc = 0;
    for (int j = 10; j >= 0; --j) acc = c[j] + t2 * acc;
    return acc;
  }
  const real h = 0.5 * t;
  return (1 - h * std::cos(h) / std::sin(h)) / t2;
}

}  // namespace torchlie
