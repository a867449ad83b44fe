// Sim3's block functions (declared in groups/sim3/sim3.h): the exp and log of n <= kCoeffBlock
// contiguous elements lane-wise, compiled for every instruction set through simd_dispatch. The
// rotation is SO3's (rot_coeffs_block_impl and so3_log_block_impl, groups/so3/so3_lanes.h), the
// dilation exp_lane's / log_lane's (simd/lanes.h), V's coefficients sim3_v_coeffs_lane's below.
#include "groups/so3/so3_lanes.h"
#include "groups/sim3/sim3.h"

namespace torchlie {

namespace {
// V = F_1 I + W_2 w_x + W_3 w_x^2 (eq 146-150) lane-wise, and W_1 (for V^-1): sim_coeffs
// (core/series.h) with F_1 = expm_rem1(lambda), from t^2, lambda, the rotation coefficients
// A = sin t / t and B = (1 - cos t) / t^2, cos t and el = e^-lambda; both branches evaluated and the
// lane's selected. For t^2 < 1 and |lambda| < 1 the Taylor series W_m = sum_(j<10)
// F_(2j+m)(lambda) (-t^2)^j (first omitted term < 1/21! = 2e-20) of the remainder functions
// F_k(lambda) = sum_n (-lambda)^n / (n + k)!, by the downward recurrence F_k = 1/k! - lambda
// F_(k+1) from F_23's series (13 terms), each F_k entering the Horner sums in the order they
// need. Elsewhere the closed forms, written with A and B so that nothing is divided by t:
// mu = W_1 + i t W_2 = (e^(i t) - el) / (lambda + i t) gives W_1 = (lambda (cos t - el) + t^2 A) /
// d and W_2 = (lambda A - (cos t - el)) / d, d = lambda^2 + t^2, and W_3 = (F_1 - W_1) / t^2 =
// (lambda B + F_1 - A) / d: for |lambda| >= 1 these hold at every t (at t -> 0 too, where
// sim_coeffs switches to its series). Returned by value (see se2_coeffs_lane).
struct Sim3VCoeffs {
  double F1, W1, W2, W3;
};
__attribute__((always_inline)) inline Sim3VCoeffs sim3_v_coeffs_lane(double t2, double lam, double A, double B,
                                                                    double c, double el) {
  constexpr int J = 10, KMAX = 2 * J + 2, NT = 13;
  double f = 0;  // F_(KMAX+1) = sum_(n<NT) (-lambda)^n / (n + KMAX + 1)!
#pragma GCC unroll 13
  for (int n = NT - 1; n >= 0; --n) f = kInvFactorial.v[n + KMAX + 1] - lam * f;
  double d1 = 0, d2 = 0, d3 = 0;
#pragma GCC unroll 22
  for (int k = KMAX; k >= 1; --k) {
    f = kInvFactorial.v[k] - lam * f;
    if (k % 2 == 1 && k >= 3) d3 = f - t2 * d3;
    if (k % 2 == 0 && k <= 2 * J) d2 = f - t2 * d2;
    if (k % 2 == 1 && k <= 2 * J - 1) d1 = f - t2 * d1;
  }
  // (one comparison per select: GCC does not vectorise a select on the AND of two masks here)
  const double al = std::abs(lam);
  const bool series = std::max(al, t2) < 1;  // kExpSeriesX = kTrigSeriesT2 = 1
  // F_1 = expm_rem1(lambda): the recurrence's F_1 below |lambda| = 1, else (1 - e^-lambda) / lambda
  const double F1 = al < kExpSeriesX ? f : (1 - el) / (al < kExpSeriesX ? 1.0 : lam);
  const double id = 1 / (series ? 1.0 : lam * lam + t2), cel = c - el;
  return {F1, series ? d1 : (lam * cel + t2 * A) * id, series ? d2 : (lam * A - cel) * id,
          series ? d3 : (lam * B + F1 - A) * id};
}

// The exp of n contiguous tangents (u, omega, lambda) into 4 x 4 matrices [R V u; 0 e^-lambda]
// (eq 136-151), R = I + A w_x + B w_x^2 from rot_coeffs_block_impl. A non-finite entry gives an
// all-NaN element; |omega| >= 1e6 or |lambda| > 690 (where the closed forms switch to their
// scaled variants, kSimScaledLambda) take the per-element formula (Sim3::exp).
template <class T>
__attribute__((always_inline)) inline void sim3_exp_block_impl(const T* v, T* X, int n) {
  const int np = padded_lanes(n);
  alignas(64) double vs[7][kCoeffBlock], t2[kCoeffBlock], A[kCoeffBlock], B[kCoeffBlock], C[kCoeffBlock],
      out[13][kCoeffBlock];
  uint64_t special = 0;
  for (int l = 0; l < n; ++l) {
    double z = 0;
#pragma GCC unroll 7
    for (int k = 0; k < 7; ++k) vs[k][l] = v[7 * l + k], z += vs[k][l] * 0;
    const double w2 = vs[3][l] * vs[3][l] + vs[4][l] * vs[4][l] + vs[5][l] * vs[5][l];
    const bool ok = z == z && w2 < 1e12 && std::abs(vs[6][l]) <= -kSimScaledLambda;
    special |= static_cast<uint64_t>(!ok) << l;
    if (!ok)
      for (int k = 0; k < 7; ++k) vs[k][l] = 0;  // (the lane computes the identity; patched below)
  }
  for (int l = n; l < np; ++l)
    for (int k = 0; k < 7; ++k) vs[k][l] = 0;
#pragma omp simd
  for (int l = 0; l < np; ++l) t2[l] = vs[3][l] * vs[3][l] + vs[4][l] * vs[4][l] + vs[5][l] * vs[5][l];
  rot_coeffs_block_impl<false>(t2, A, B, C, nullptr, nullptr, np);
#pragma omp simd
  for (int l = 0; l < np; ++l) {
    const double w0 = vs[3][l], w1 = vs[4][l], w2 = vs[5][l], lam = vs[6][l];
    const double u0 = vs[0][l], u1 = vs[1][l], u2 = vs[2][l];
    const double el = exp_lane(-lam), a = A[l], b = B[l];
    const Sim3VCoeffs k = sim3_v_coeffs_lane(t2[l], lam, a, b, 1 - t2[l] * b, el);  // cos t = 1 - t^2 B
    // V u = F_1 u + W_2 (w x u) + W_3 (w x (w x u))
    const double x0 = w1 * u2 - w2 * u1, x1 = w2 * u0 - w0 * u2, x2 = w0 * u1 - w1 * u0;
    const double y0 = w1 * x2 - w2 * x1, y1 = w2 * x0 - w0 * x2, y2 = w0 * x1 - w1 * x0;
    out[3][l] = k.F1 * u0 + k.W2 * x0 + k.W3 * y0;
    out[7][l] = k.F1 * u1 + k.W2 * x1 + k.W3 * y1;
    out[11][l] = k.F1 * u2 + k.W2 * x2 + k.W3 * y2;
    // R = I + A w_x + B w_x^2 (as rot_exp_lanes)
    const double s0 = w0 * w0, s1 = w1 * w1, s2 = w2 * w2;
    const double p01 = b * w0 * w1, p02 = b * w0 * w2, p12 = b * w1 * w2;
    const double a0 = a * w0, a1 = a * w1, a2 = a * w2;
    out[0][l] = 1 - b * (s1 + s2), out[1][l] = p01 - a2, out[2][l] = p02 + a1;
    out[4][l] = p01 + a2, out[5][l] = 1 - b * (s0 + s2), out[6][l] = p12 - a0;
    out[8][l] = p02 - a1, out[9][l] = p12 + a0, out[10][l] = 1 - b * (s0 + s1);
    out[12][l] = el;
  }
  for (int l = 0; l < n; ++l) {
    T* x = X + 16 * l;
#pragma GCC unroll 12
    for (int e = 0; e < 12; ++e) x[e] = static_cast<T>(out[e][l]);
    x[12] = 0, x[13] = 0, x[14] = 0, x[15] = static_cast<T>(out[12][l]);
  }
  if (special)
    for (int l = 0; l < n; ++l)
      if (special >> l & 1) {
        real vb[7], Xb[16];
        bool finite = true;
        for (int k = 0; k < 7; ++k) vb[k] = v[7 * l + k], finite &= vb[k] * 0 == 0;
        Sim3::exp(vb, Xb);
        for (int e = 0; e < 16; ++e)
          X[16 * l + e] = finite ? static_cast<T>(Xb[e]) : std::numeric_limits<T>::quiet_NaN();
      }
}

// The log of n contiguous 4 x 4 matrices into (u, omega, lambda): omega by so3_log_block_impl of
// the rotation block, lambda = -log_lane(X33), u = V^-1 t with V^-1 = p I + q w_x + r w_x^2 in
// closed form (Sim3::v_matrix_inv's: p = 1/F_1, q = -W_2 / |mu|^2, r = (W_2^2 - W_1 W_3) /
// (F_1 |mu|^2), mu = W_1 + i t W_2, in units of max(|W_1|, t |W_2|)). A matrix with a non-finite
// entry gives an all-NaN element; X33 outside [e^-690, e^690] (or not positive) takes the
// per-element formula (Sim3::log).
template <class T>
__attribute__((always_inline)) inline void sim3_log_block_impl(const T* X, T* v, int n) {
  constexpr double kMinScale = 2.171738281389827e-300, kMaxScale = 4.60460640478299e+299;  // e^-+690
  const int np = padded_lanes(n);
  alignas(64) double R[9][kCoeffBlock], w[3][kCoeffBlock], th[kCoeffBlock], vi[kCoeffBlock], tr[3][kCoeffBlock],
      sc[kCoeffBlock], out[7][kCoeffBlock], t2s[kCoeffBlock], A[kCoeffBlock], B[kCoeffBlock], C[kCoeffBlock];
  uint64_t bad = 0, special = 0;
  for (int l = 0; l < n; ++l) {
    const T* x = X + 16 * l;
    double z = 0;
#pragma GCC unroll 16
    for (int e = 0; e < 16; ++e) z += static_cast<double>(x[e]) * 0;
#pragma GCC unroll 3
    for (int i = 0; i < 3; ++i) {
      R[3 * i][l] = x[4 * i], R[3 * i + 1][l] = x[4 * i + 1], R[3 * i + 2][l] = x[4 * i + 2];
      tr[i][l] = x[4 * i + 3];
    }
    sc[l] = x[15];
    bad |= static_cast<uint64_t>(z != z) << l;
    special |= static_cast<uint64_t>(z == z && !(sc[l] >= kMinScale && sc[l] <= kMaxScale)) << l;
  }
  for (int l = n; l < np; ++l) {
    for (int e = 0; e < 9; ++e) R[e][l] = (e % 4 == 0);
    for (int i = 0; i < 3; ++i) tr[i][l] = 0;
    sc[l] = 1;
  }
  so3_log_block_impl(R, w, th, vi, np);
#pragma omp simd
  for (int l = 0; l < np; ++l) t2s[l] = w[0][l] * w[0][l] + w[1][l] * w[1][l] + w[2][l] * w[2][l];
  rot_coeffs_block_impl<false>(t2s, A, B, C, nullptr, nullptr, np);
#pragma omp simd
  for (int l = 0; l < np; ++l) {
    const double w0 = w[0][l], w1 = w[1][l], w2 = w[2][l], t2 = t2s[l], t = std::sqrt(t2);
    const double s33 = sc[l] >= kMinScale && sc[l] <= kMaxScale ? sc[l] : 1.0;  // (NaN compares false)
    const double lam = -log_lane(s33);
    const Sim3VCoeffs k = sim3_v_coeffs_lane(t2, lam, A[l], B[l], 1 - t2 * B[l], s33);
    const double m = std::max(std::abs(k.W1), t * std::abs(k.W2));
    const double im = 1 / m, re = k.W1 * im, q2 = k.W2 * im, q3 = k.W3 * im, n2 = re * re + t2 * q2 * q2;
    const double p = 1 / k.F1, q = -q2 / (n2 * m), r = (q2 * q2 - re * q3) / (k.F1 * n2);
    const double b0 = tr[0][l], b1 = tr[1][l], b2 = tr[2][l];
    const double x0 = w1 * b2 - w2 * b1, x1 = w2 * b0 - w0 * b2, x2 = w0 * b1 - w1 * b0;
    const double y0 = w1 * x2 - w2 * x1, y1 = w2 * x0 - w0 * x2, y2 = w0 * x1 - w1 * x0;
    out[0][l] = p * b0 + q * x0 + r * y0;
    out[1][l] = p * b1 + q * x1 + r * y1;
    out[2][l] = p * b2 + q * x2 + r * y2;
    out[3][l] = w0, out[4][l] = w1, out[5][l] = w2, out[6][l] = lam;
  }
  for (int l = 0; l < n; ++l)
#pragma GCC unroll 7
    for (int e = 0; e < 7; ++e) v[7 * l + e] = bad >> l & 1 ? std::numeric_limits<T>::quiet_NaN() : static_cast<T>(out[e][l]);
  if (special)
    for (int l = 0; l < n; ++l)
      if (special >> l & 1) {
        real Xb[16], vb[7];
        for (int e = 0; e < 16; ++e) Xb[e] = X[16 * l + e];
        Sim3::log(Xb, vb);
        for (int e = 0; e < 7; ++e) v[7 * l + e] = static_cast<T>(vb[e]);
      }
}

template <class T>
TORCHLIE_LANE_BODY(Sim3ExpLanes, (const T* v, T* X, int n), sim3_exp_block_impl<T>(v, X, n));
template <class T>
TORCHLIE_LANE_BODY(Sim3LogLanes, (const T* X, T* v, int n), sim3_log_block_impl<T>(X, v, n));
}  // namespace

void sim3_exp_block(const double* v, double* X, int n) { simd_dispatch<Sim3ExpLanes<double>>(v, X, n); }
void sim3_exp_block(const float* v, float* X, int n) { simd_dispatch<Sim3ExpLanes<float>>(v, X, n); }
void sim3_log_block(const double* X, double* v, int n) { simd_dispatch<Sim3LogLanes<double>>(X, v, n); }
void sim3_log_block(const float* X, float* v, int n) { simd_dispatch<Sim3LogLanes<float>>(X, v, n); }

}  // namespace torchlie
