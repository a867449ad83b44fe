#include "vec_math.h"

#include <cmath>

#include "common.h"

namespace torchlie {

namespace {
// pi/2 in three parts of 33 + 33 + 53 bits (fdlibm's pio2_1, pio2_2, pio2_2t): k * P1 and
// k * P2 are exact for k < 2^20, so the reduced argument is accurate to ~1e-30 absolute.
constexpr double kTwoOverPi = 6.36619772367581382433e-01;
constexpr double kP1 = 1.57079632673412561417e+00;
constexpr double kP2 = 6.07710050630396597660e-11;
constexpr double kP3 = 2.02226624879595063154e-21;
constexpr double kRoundMagic = 6755399441055744.0;  // 1.5 * 2^52: x + M - M rounds to an integer
constexpr double kMaxReduce = 1048576.0;            // 2^20
// Cephes sin.c coefficients, |r| <= pi/4
constexpr double S0 = 1.58962301576546568060e-10, S1 = -2.50507477628578072866e-8,
                 S2 = 2.75573136213857245213e-6, S3 = -1.98412698295895385996e-4,
                 S4 = 8.33333333332211858878e-3, S5 = -1.66666666666666307295e-1;
constexpr double C0 = -1.13585365213876817300e-11, C1 = 2.08757008419747316778e-9,
                 C2 = -2.75573141792967388112e-7, C3 = 2.48015872888517045348e-5,
                 C4 = -1.38888888888730564116e-3, C5 = 4.16666666666665929218e-2;
}  // namespace

template <bool kHigher>
inline void rot_coeffs_block_impl(const double* t2v, double* Av, double* Bv, double* Cv, double* Dv, double* Ev,
                                  int n) {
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
    nbad += (t2 < kMaxReduce * kMaxReduce) ? 0 : 1;
  }
  if (nbad)
    for (int l = 0; l < n; ++l)
      if (!(t2v[l] < kMaxReduce * kMaxReduce)) {
        const RotCoeffs k = rot_coeffs(t2v[l], kHigher);
        Av[l] = k.A, Bv[l] = k.B, Cv[l] = k.C;
        if constexpr (kHigher) Dv[l] = k.D, Ev[l] = k.E;
      }
}

__attribute__((target_clones("arch=haswell", "default")))
void rot_coeffs_block(const double* t2, double* A, double* B, double* C, int n) {
  rot_coeffs_block_impl<false>(t2, A, B, C, nullptr, nullptr, n);
}

__attribute__((target_clones("arch=haswell", "default")))
void rot_coeffs_block5(const double* t2, double* A, double* B, double* C, double* D, double* E, int n) {
  rot_coeffs_block_impl<true>(t2, A, B, C, D, E, n);
}

}  // namespace torchlie
