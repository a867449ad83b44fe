// Sim3's block functions (declared in groups/sim3/sim3.h): the exp and log of n <= kCoeffBlock
// contiguous elements lane-wise, compiled for every instruction set through simd_dispatch. The
// rotation is SO3's (rot_coeffs_block_impl and so3_log_block_impl, groups/so3/so3_lanes.h), the
// dilation exp_lane's / log_lane's (simd/lanes.h), V's coefficients sim3_v_coeffs_lane's below.
#include "groups/so3/so3_lanes.h"
#include "core/action_lanes.h"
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
template <class T, class Stg>
__attribute__((always_inline)) inline void sim3_exp_block_impl(const T* v, T* X, int n) {
  const int np = padded_lanes(n);
  alignas(64) double vs[7][kCoeffBlock], t2[kCoeffBlock], A[kCoeffBlock], B[kCoeffBlock], C[kCoeffBlock],
      out[16][kCoeffBlock];
  uint64_t special = nonfinite_elements(v, n, 7);
  for (int l = 0; l < n; ++l) {
#pragma GCC unroll 7
    for (int k = 0; k < 7; ++k) vs[k][l] = v[7 * l + k];
    const double w2 = vs[3][l] * vs[3][l] + vs[4][l] * vs[4][l] + vs[5][l] * vs[5][l];
    const bool ok = !(special >> l & 1) && w2 < 1e12 && std::abs(vs[6][l]) <= -kSimScaledLambda;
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
    out[12][l] = 0, out[13][l] = 0, out[14][l] = 0, out[15][l] = el;
  }
  // the matrices four at a time (register transposes in the AVX2 / AVX-512 instances: full-row
  // stores instead of 16 scalar ones an element), the tail element by element
  unstage_elements<Stg, 16>(out, n, X);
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
  const uint64_t bad = nonfinite_elements(X, n, 16);
  uint64_t special = 0;
  for (int l = 0; l < n; ++l) {
    const T* x = X + 16 * l;
#pragma GCC unroll 3
    for (int i = 0; i < 3; ++i) {
      R[3 * i][l] = x[4 * i], R[3 * i + 1][l] = x[4 * i + 1], R[3 * i + 2][l] = x[4 * i + 2];
      tr[i][l] = x[4 * i + 3];
    }
    sc[l] = x[15];
    special |= static_cast<uint64_t>(!(sc[l] >= kMinScale && sc[l] <= kMaxScale)) << l;
  }
  special &= ~bad;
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

// ------------------------------------------------------------------ backward
// Sim3JlCoeffs (groups/sim3/sim3.h) lane-wise at ln = -lambda, from t^2 and SO3's rB, rC, vinv
// (rot_coeffs_block_impl): for t^2 < 1 (where the caller guarantees |ln| < 1) sim_coeffs_d's
// series, with its recurrences run in one downward pass that feeds each Horner sum the F_k /
// G_k it needs in turn (the same operations as sim_coeffs_d's arrays); for t^2 >= 1 its closed
// form f = W_1 + i t W_2 = (e^(i t) - e^-ln) / (ln + i t), differentiated in closed form, with
// sin t and cos t from sincos_lane, e^-+ln from exp_lane (|ln| <= 690 here) and F_1, G_1 from the
// recurrences where |ln| < 1, else (1 - e^-ln) / ln and (1 - e^-ln (1 + ln)) / ln^2. Both are
// evaluated and the lane's selected. Returned by value (see se2_coeffs_lane).
struct Complex {
  double re, im;
};
// (a + i b) / (ln + i t), id = 1 / (ln^2 + t^2)
__attribute__((always_inline)) inline Complex div_z(double a, double b, double ln, double t, double id) {
  return {(a * ln + b * t) * id, (b * ln - a * t) * id};
}
__attribute__((always_inline)) inline Sim3JlCoeffs sim3_jl_coeffs_lane(double t2, double ln, double rB, double rC,
                                                                      double vinv) {
  constexpr int KF = 27, KG = 25;  // sim_coeffs_d's 2J + 3 and 2J + 1, J = 12
  const double al = std::abs(ln);
  const double ls = al < kExpSeriesX ? ln : 0.0;  // the recurrences' argument
  double f = 0;  // F_(KF+1) = remainder_series(ls, KF + 1, 1)
#pragma GCC unroll 20
  for (int j = 19; j >= 0; --j) f = kInvFactorial.v[j + KF + 1] - ls * f;
  double g = 0;  // G_KG
#pragma GCC unroll 20
  for (int m = 19; m >= 0; --m) g = (m + 1) * kInvFactorial.v[m + KG + 1] - ls * g;
  double w1 = 0, w2 = 0, w3 = 0, w2t = 0, w3t = 0, w2l = 0, w3l = g;  // (w3l: its first term, G_25)
  double fk1 = f, fk = 0;  // F_(k+1), F_k
#pragma GCC unroll 27
  for (int k = KF; k >= 1; --k) {
    fk = kInvFactorial.v[k] - ls * fk1;
    if (k % 2 == 1 && k <= 23) w1 = fk - t2 * w1;
    if (k % 2 == 0 && k <= 24) w2 = fk - t2 * w2;
    if (k % 2 == 1 && k >= 3 && k <= 25) w3 = fk - t2 * w3;
    if (k % 2 == 0 && k >= 4) w2t = ((k - 2) / 2) * fk - t2 * w2t;
    if (k % 2 == 1 && k >= 5) w3t = ((k - 3) / 2) * fk - t2 * w3t;
    if (k >= 3 && k <= KG + 1) {  // G_(k-2) = 1/(k-1)! - ls (G_(k-1) + F_k)
      const int m = k - 2;
      g = kInvFactorial.v[m + 1] - ls * (g + fk);
      if (m % 2 == 0 && m >= 2) w2l = g - t2 * w2l;
      if (m % 2 == 1 && m >= 3) w3l = g - t2 * w3l;
    }
    fk1 = fk;
  }
  // (fk = F_1, g = G_1)
  const bool series = t2 < kTrigSeriesT2;
  const double tt = series ? 1.0 : t2, t = std::sqrt(tt), it = 1 / t, it2 = 1 / tt;
  const SinCosLane sc = sincos_lane(t);
  const double el = exp_lane(-ln), s = exp_lane(ln);
  const double id = 1 / (ln * ln + tt);
  const Complex fz = div_z(sc.c - el, sc.s, ln, t, id), fl = div_z(el - fz.re, -fz.im, ln, t, id),
                ft = div_z(fz.im - sc.s, sc.c - fz.re, ln, t, id);
  const double fr = fz.re, fi = fz.im, flr = fl.re, fli = fl.im, ftr = ft.re, fti = ft.im;
  const double lc = al < kExpSeriesX ? 1.0 : ln;
  const double F1 = al < kExpSeriesX ? fk : (1 - el) / lc;
  const double F1l = al < kExpSeriesX ? -g : -(1 - el * (1 + ln)) / (lc * lc);
  const double W2 = fi * it, W3 = (F1 - fr) * it2;
  Sim3JlCoeffs r;
  r.s = s, r.s_inv = el, r.rB = rB, r.rC = rC, r.vinv = vinv;
  r.F1 = F1, r.F1l = F1l;
  r.W1 = series ? w1 : fr;
  r.W2 = series ? w2 : W2;
  r.W3 = series ? w3 : W3;
  r.W2l = series ? -w2l : fli * it;
  r.W3l = series ? -w3l : (F1l - flr) * it2;
  r.W2t = series ? -w2t : (fti - W2) * (0.5 * it2);
  r.W3t = series ? -w3t : -(ftr * (0.5 * it) + W3) * it2;
  return r;
}

// The lanes the blocks compute (the others take Sim3's per-element formula): finite entries,
// |omega| < 1e6 (sincos_lane's range), |lambda| <= 690 (exp_lane's, and the unscaled closed
// form's), and not (theta^2 < 1 and |lambda| >= 1), where sim_coeffs_d's series runs its
// recurrences upwards.
inline bool sim3_backward_lane_ok(double t2, double lam) {
  const double al = std::abs(lam);
  return t2 < 1e12 && al <= -kSimScaledLambda && (t2 >= kTrigSeriesT2 || al < kExpSeriesX);
}

struct Sim3BwdStage {
  alignas(64) double v[7][kCoeffBlock], X[16][kCoeffBlock], g[16][kCoeffBlock], out[16][kCoeffBlock];
  alignas(64) double t2[kCoeffBlock], A[kCoeffBlock], B[kCoeffBlock], C[kCoeffBlock], Vi[kCoeffBlock];
  alignas(64) double k[14][kCoeffBlock];  // Sim3JlCoeffs, in its order
};

// Sim3JlCoeffs of every lane into S.k, in a loop of its own (one loop with the products after it
// is too large for GCC to vectorise)
__attribute__((always_inline)) inline void sim3_bwd_coeffs(Sim3BwdStage& S, int np) {
#pragma omp simd
  for (int l = 0; l < np; ++l) {
    const Sim3JlCoeffs k = sim3_jl_coeffs_lane(S.t2[l], -S.v[6][l], S.B[l], S.C[l], S.Vi[l]);
    S.k[0][l] = k.s, S.k[1][l] = k.s_inv, S.k[2][l] = k.F1, S.k[3][l] = k.W1, S.k[4][l] = k.W2;
    S.k[5][l] = k.W3, S.k[6][l] = k.F1l, S.k[7][l] = k.W2l, S.k[8][l] = k.W3l, S.k[9][l] = k.W2t;
    S.k[10][l] = k.W3t, S.k[11][l] = k.rB, S.k[12][l] = k.rC, S.k[13][l] = k.vinv;
  }
}
__attribute__((always_inline)) inline Sim3JlCoeffs sim3_bwd_coeffs_of(const Sim3BwdStage& S, int l) {
  return {S.k[0][l], S.k[1][l], S.k[2][l],  S.k[3][l],  S.k[4][l],  S.k[5][l],  S.k[6][l],
          S.k[7][l], S.k[8][l], S.k[9][l], S.k[10][l], S.k[11][l], S.k[12][l], S.k[13][l]};
}

// Stage n elements (v: 7 entries, X: 16, g: gsize), padding to padded_lanes(n) lanes; an element
// outside sim3_backward_lane_ok gets v = 0 (its lane computes harmless numbers, replaced by the
// caller). bad: non-finite elements, special: the others the lanes leave.
template <int kGSize, class Stg, class T>
__attribute__((always_inline)) inline int sim3_bwd_stage(Sim3BwdStage& S, const T* v, const T* X, const T* g, int n,
                                                        uint64_t& bad, uint64_t& special) {
  bad = nonfinite_elements(v, n, 7) | nonfinite_elements(X, n, 16) | nonfinite_elements(g, n, kGSize);
  special = 0;
  stage_elements<Stg, 16>(S.X, n, X);
  stage_elements<Stg, kGSize>(S.g, n, g);
  for (int l = 0; l < n; ++l) {
    for (int k = 0; k < 7; ++k) S.v[k][l] = v[7 * l + k];
    const double t2 = S.v[3][l] * S.v[3][l] + S.v[4][l] * S.v[4][l] + S.v[5][l] * S.v[5][l];
    const bool nonfinite = (bad >> l & 1) != 0, ok = !nonfinite && sim3_backward_lane_ok(t2, S.v[6][l]);
    special |= static_cast<uint64_t>(!nonfinite && !ok) << l;
    if (!ok)
      for (int k = 0; k < 7; ++k) S.v[k][l] = 0;
  }
  const int np = padded_lanes(n);
  for (int l = n; l < np; ++l) {
    for (int k = 0; k < 7; ++k) S.v[k][l] = 0;
    for (int k = 0; k < 16; ++k) S.X[k][l] = (k % 5 == 0), S.g[k][l] = 0;
  }
#pragma omp simd
  for (int l = 0; l < np; ++l) S.t2[l] = S.v[3][l] * S.v[3][l] + S.v[4][l] * S.v[4][l] + S.v[5][l] * S.v[5][l];
  return np;
}

__attribute__((always_inline)) inline double xtg(const Sim3BwdStage& S, int l, int i, int j) {  // (X^T g)_ij
  return S.X[i][l] * S.g[j][l] + S.X[4 + i][l] * S.g[4 + j][l] + S.X[8 + i][l] * S.g[8 + j][l] +
         S.X[12 + i][l] * S.g[12 + j][l];
}

// gv = jr(v)^T gamma, gamma from M = X^T g (Sim3::exp_backward)
template <class T, class Stg>
__attribute__((always_inline)) inline void sim3_exp_bwd_impl(const T* v, const T* X, const T* g, T* gv, int n) {
  Sim3BwdStage S;
  uint64_t bad, special;
  const int np = sim3_bwd_stage<16, Stg>(S, v, X, g, n, bad, special);
  rot_coeffs_block_impl<false>(S.t2, S.A, S.B, S.C, nullptr, nullptr, np);
  for (int l = 0; l < np; ++l) S.Vi[l] = 0;
  sim3_bwd_coeffs(S, np);
#pragma omp simd
  for (int l = 0; l < np; ++l) {
    // (X^T g)_ij (a function, not a lambda: a closure inside the loop would keep it from vectorising)
    const double g0 = xtg(S, l, 0, 3), g1 = xtg(S, l, 1, 3), g2 = xtg(S, l, 2, 3);
    const double g3 = xtg(S, l, 2, 1) - xtg(S, l, 1, 2), g4 = xtg(S, l, 0, 2) - xtg(S, l, 2, 0);
    const double g5 = xtg(S, l, 1, 0) - xtg(S, l, 0, 1), g6 = -xtg(S, l, 3, 3);
    const Sim3Tangent o = sim3_jr_transpose_apply(sim3_bwd_coeffs_of(S, l), V3{S.v[0][l], S.v[1][l], S.v[2][l]},
                                                  V3{S.v[3][l], S.v[4][l], S.v[5][l]},
                                                  Sim3Tangent{{g0, g1, g2}, {g3, g4, g5}, g6});
    S.out[0][l] = o.u.x, S.out[1][l] = o.u.y, S.out[2][l] = o.u.z;
    S.out[3][l] = o.w.x, S.out[4][l] = o.w.y, S.out[5][l] = o.w.z, S.out[6][l] = o.l;
  }
  for (int l = 0; l < n; ++l)
#pragma GCC unroll 7
    for (int k = 0; k < 7; ++k) gv[7 * l + k] = static_cast<T>(S.out[k][l]);
  nan_fill(bad, gv, n, 7);
  for (int l = 0; l < n; ++l)
    if (special >> l & 1) {
      real vb[7], Xb[16], gb[16], ob[7];
      for (int k = 0; k < 7; ++k) vb[k] = v[7 * l + k];
      for (int k = 0; k < 16; ++k) Xb[k] = X[16 * l + k], gb[k] = g[16 * l + k];
      Sim3::exp_backward(vb, Xb, gb, ob);
      for (int k = 0; k < 7; ++k) gv[7 * l + k] = static_cast<T>(ob[k]);
    }
}

// gX = X^-T vee_star(jr_inv(v)^T gv) (Sim3::log_backward)
template <class T, class Stg>
__attribute__((always_inline)) inline void sim3_log_bwd_impl(const T* X, const T* v, const T* gv, T* gX, int n) {
  Sim3BwdStage S;
  uint64_t bad, special;
  const int np = sim3_bwd_stage<7, Stg>(S, v, X, gv, n, bad, special);
  rot_coeffs_block_impl<false, true>(S.t2, S.A, S.B, S.C, nullptr, nullptr, np, S.Vi);
  sim3_bwd_coeffs(S, np);
#pragma omp simd
  for (int l = 0; l < np; ++l) {
    const Sim3Tangent y = sim3_jr_inv_transpose_apply(
        sim3_bwd_coeffs_of(S, l), V3{S.v[0][l], S.v[1][l], S.v[2][l]}, V3{S.v[3][l], S.v[4][l], S.v[5][l]},
        Sim3Tangent{{S.g[0][l], S.g[1][l], S.g[2][l]}, {S.g[3][l], S.g[4][l], S.g[5][l]}, S.g[6][l]});
    const Sim3LogGrad o = sim3_log_grad(V3{S.X[0][l], S.X[1][l], S.X[2][l]}, V3{S.X[4][l], S.X[5][l], S.X[6][l]},
                                        V3{S.X[8][l], S.X[9][l], S.X[10][l]}, V3{S.X[3][l], S.X[7][l], S.X[11][l]},
                                        S.X[15][l], V3{y.u.x, y.u.y, y.u.z}, V3{y.w.x, y.w.y, y.w.z}, y.l);
    S.out[0][l] = o.r0.x, S.out[1][l] = o.r0.y, S.out[2][l] = o.r0.z, S.out[3][l] = o.c0;
    S.out[4][l] = o.r1.x, S.out[5][l] = o.r1.y, S.out[6][l] = o.r1.z, S.out[7][l] = o.c1;
    S.out[8][l] = o.r2.x, S.out[9][l] = o.r2.y, S.out[10][l] = o.r2.z, S.out[11][l] = o.c2;
    S.out[12][l] = o.b.x, S.out[13][l] = o.b.y, S.out[14][l] = o.b.z, S.out[15][l] = o.b3;
  }
  unstage_elements<Stg, 16>(S.out, n, gX);
  nan_fill(bad, gX, n, 16);
  for (int l = 0; l < n; ++l)
    if (special >> l & 1) {
      real Xb[16], vb[7], gb[7], ob[16];
      for (int k = 0; k < 16; ++k) Xb[k] = X[16 * l + k];
      for (int k = 0; k < 7; ++k) vb[k] = v[7 * l + k], gb[k] = gv[7 * l + k];
      Sim3::log_backward(Xb, vb, gb, ob);
      for (int k = 0; k < 16; ++k) gX[16 * l + k] = static_cast<T>(ob[k]);
    }
}

template <class T>
TORCHLIE_LANE_BODY(Sim3ExpBackwardLanes, (const T* v, const T* X, const T* g, T* gv, int n),
                   sim3_exp_bwd_impl<T, Staging>(v, X, g, gv, n));
template <class T>
TORCHLIE_LANE_BODY(Sim3LogBackwardLanes, (const T* X, const T* v, const T* gv, T* gX, int n),
                   sim3_log_bwd_impl<T, Staging>(X, v, gv, gX, n));
template <class T>
TORCHLIE_LANE_BODY(Sim3ExpLanes, (const T* v, T* X, int n), sim3_exp_block_impl<T, Staging>(v, X, n));
template <class T>
TORCHLIE_LANE_BODY(Sim3LogLanes, (const T* X, T* v, int n), sim3_log_block_impl<T>(X, v, n));
template <class T>
TORCHLIE_LANE_BODY(Sim3ActLanes, (const T* X, const T* p, T* out, int n), act4_block_impl<T, Staging>(X, p, out, n));
template <class T>
TORCHLIE_LANE_BODY(Sim3ActBackwardLanes, (const T* X, const T* p, const T* g, T* gX, T* gp, int n),
                   act4_backward_block_impl<T, Staging>(X, p, g, gX, gp, n));
template <class T>
TORCHLIE_LANE_BODY(Sim3ActJacobianLanes, (const T* X, const T* p, T* J, int n),
                   act4_jacobian_block_impl<Sim3, T, Staging>(X, p, J, n));
template <class T>
TORCHLIE_LANE_BODY(Sim3ActJacobianBackwardLanes, (const T* X, const T* p, const T* gJ, T* gX, T* gp, int n),
                   act4_jacobian_backward_block_impl<Sim3, T, Staging>(X, p, gJ, gX, gp, n));
}  // namespace

void sim3_exp_block(const double* v, double* X, int n) { simd_dispatch<Sim3ExpLanes<double>>(v, X, n); }
void sim3_exp_block(const float* v, float* X, int n) { simd_dispatch_float32<Sim3ExpLanes<float>>(v, X, n); }
void sim3_log_block(const double* X, double* v, int n) { simd_dispatch<Sim3LogLanes<double>>(X, v, n); }
void sim3_log_block(const float* X, float* v, int n) { simd_dispatch_float32<Sim3LogLanes<float>>(X, v, n); }
void sim3_exp_backward_block(const double* v, const double* X, const double* g, double* gv, int n) {
  simd_dispatch<Sim3ExpBackwardLanes<double>>(v, X, g, gv, n);
}
void sim3_log_backward_block(const double* X, const double* v, const double* gv, double* gX, int n) {
  simd_dispatch<Sim3LogBackwardLanes<double>>(X, v, gv, gX, n);
}
void sim3_log_backward_block(const float* X, const float* v, const float* gv, float* gX, int n) {
  simd_dispatch_float32<Sim3LogBackwardLanes<float>>(X, v, gv, gX, n);
}

void sim3_act_block(const double* X, const double* p, double* out, int n) {
  simd_dispatch<Sim3ActLanes<double>>(X, p, out, n);
}
void sim3_act_block(const float* X, const float* p, float* out, int n) {
  simd_dispatch_float32<Sim3ActLanes<float>>(X, p, out, n);
}
void sim3_act_backward_block(const double* X, const double* p, const double* g, double* gX, double* gp, int n) {
  simd_dispatch<Sim3ActBackwardLanes<double>>(X, p, g, gX, gp, n);
}
void sim3_act_backward_block(const float* X, const float* p, const float* g, float* gX, float* gp, int n) {
  simd_dispatch_float32<Sim3ActBackwardLanes<float>>(X, p, g, gX, gp, n);
}

void sim3_act_jacobian_block(const double* X, const double* p, double* J, int n) {
  simd_dispatch<Sim3ActJacobianLanes<double>>(X, p, J, n);
}
void sim3_act_jacobian_block(const float* X, const float* p, float* J, int n) {
  simd_dispatch_float32<Sim3ActJacobianLanes<float>>(X, p, J, n);
}
void sim3_act_jacobian_backward_block(const double* X, const double* p, const double* gJ, double* gX, double* gp,
                                     int n) {
  simd_dispatch<Sim3ActJacobianBackwardLanes<double>>(X, p, gJ, gX, gp, n);
}
void sim3_act_jacobian_backward_block(const float* X, const float* p, const float* gJ, float* gX, float* gp, int n) {
  simd_dispatch_float32<Sim3ActJacobianBackwardLanes<float>>(X, p, gJ, gX, gp, n);
}

}  // namespace torchlie
