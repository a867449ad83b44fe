// Estimation for every batch element at once, the functions of library/functions.def:
//   hartley_normalize  the similarity T that moves a point set to zero mean and mean distance
//                      sqrt(d) from the origin, and T p (Hartley's normalisation),
//   homography_dlt     the normalised DLT homography of weighted 2D correspondences (det 1),
//   solve_spd          x = (A + diag(damping))^-1 b for small symmetric positive definite systems
//                      by Cholesky (the step of a Gauss-Newton / Levenberg-Marquardt solver).
// Every problem is computed in double (float32 operands are widened on load and the results
// rounded on store); a non-finite operand entry makes only its own problem's outputs NaN. The
// Python functions (torchlie/_estimation.py) and their reference (torchlie/reference/estimation.py)
// document the conventions; this file implements exactly those formulas.
#include <ATen/core/Tensor.h>
#include <ATen/Dispatch.h>
#include <ATen/Parallel.h>

#include <array>
#include <cmath>
#include <cstring>
#include <limits>
#include <utility>

#include "batch/checks.h"
#include "core/small_matrix.h"
#include "library/kernel_sink.h"
#include "memory/output_cache.h"
#include "simd/dispatch.h"
#include "simd/lanes.h"
#include "simd/nonfinite.h"

namespace torchlie {
namespace {

constexpr int kMaxPointDim = 8;   // hartley_normalize: points of dimension 1 ... 8
constexpr int kMaxSystem = 16;    // solve_spd: systems of size 1 ... 16
constexpr real kNaN = std::numeric_limits<real>::quiet_NaN();

inline void check_float(const char* fn, const at::Tensor& t, const char* what) {
  const auto st = t.scalar_type();
  TORCH_CHECK_TYPE(st == at::kFloat || st == at::kDouble, "torchlie.", fn, ": expected float32 or float64 ", what,
                   ", got ", st);
}

inline void check_same(const char* fn, const at::Tensor& a, const at::Tensor& b) {
  TORCH_CHECK_TYPE(a.scalar_type() == b.scalar_type(), "torchlie.", fn, ": arguments must have the same dtype, got ",
                   a.scalar_type(), " and ", b.scalar_type());
  TORCH_CHECK_VALUE(a.device() == b.device(), "torchlie.", fn, ": arguments must be on the same device, got ",
                    a.device(), " and ", b.device());
}

// Elements per parallel task: about 8192 points' (or entries') work.
inline int64_t grain_for(int64_t work_per_problem) { return std::max<int64_t>(1, 8192 / std::max<int64_t>(work_per_problem, 1)); }

// ------------------------------------------------------------------ Hartley normalisation
// The centroid m and scale s = sqrt(d) / mean_i |p_i - m| of P points of dimension d (p[i * d + a],
// any scalar type, read in double). The scale is NaN where the points coincide (no spread fixes it).
// Planar points (d = 2, the DLT's) have loops of their own that the compiler vectorises (the sums
// as SIMD reductions).
template <class T>
__attribute__((always_inline)) inline real hartley_scale(const T* p, int64_t P, int d, real* m) {
  real dist = 0;
  if (d == 2) {
    real mx = 0, my = 0;
#pragma omp simd reduction(+ : mx, my)
    for (int64_t i = 0; i < P; ++i) mx += static_cast<real>(p[2 * i]), my += static_cast<real>(p[2 * i + 1]);
    mx /= static_cast<real>(P), my /= static_cast<real>(P);
#pragma omp simd reduction(+ : dist)
    for (int64_t i = 0; i < P; ++i) {
      const real cx = static_cast<real>(p[2 * i]) - mx, cy = static_cast<real>(p[2 * i + 1]) - my;
      dist += std::sqrt(cx * cx + cy * cy);
    }
    m[0] = mx, m[1] = my;
  } else {
    for (int a = 0; a < d; ++a) m[a] = 0;
    for (int64_t i = 0; i < P; ++i)
      for (int a = 0; a < d; ++a) m[a] += static_cast<real>(p[i * d + a]);
    for (int a = 0; a < d; ++a) m[a] /= static_cast<real>(P);
    for (int64_t i = 0; i < P; ++i) {
      real r2 = 0;
      for (int a = 0; a < d; ++a) {
        const real c = static_cast<real>(p[i * d + a]) - m[a];
        r2 += c * c;
      }
      dist += std::sqrt(r2);
    }
  }
  dist /= static_cast<real>(P);
  return dist > 0 ? std::sqrt(static_cast<real>(d)) / dist : kNaN;
}

// (nonfinite_bits written out: a helper of the default target is not inlined into the AVX2 body)
template <class T>
__attribute__((always_inline)) inline bool any_nonfinite(const T* x, int64_t n) {
  uint64_t acc = 0;
  for (int64_t e = 0; e < n; ++e) {
    const real v = static_cast<real>(x[e]);
    uint64_t u;
    std::memcpy(&u, &v, sizeof u);
    acc |= (u & 0x7ff0000000000000ull) + 0x0010000000000000ull;
  }
  return (acc >> 63) != 0;
}

std::tuple<at::Tensor, at::Tensor> hartley_normalize(const at::Tensor& p_) {
  const char* fn = "hartley_normalize";
  check_float(fn, p_, "points");
  TORCH_CHECK_VALUE(p_.dim() >= 2 && p_.size(-1) >= 1 && p_.size(-1) <= kMaxPointDim && p_.size(-2) >= 1, "torchlie.",
                    fn, ": expected points of shape (..., P, d) with P >= 1 and 1 <= d <= ", kMaxPointDim, ", got ",
                    shape_str(p_.sizes()));
  const auto p = p_.contiguous();
  const int d = static_cast<int>(p.size(-1));
  const int64_t P = p.size(-2);
  const auto batch = batch_of(p, 2);
  const int64_t B = numel_of(batch);
  auto T = new_output(concat(batch, {d + 1, d + 1}), p.options());
  auto pn = new_output(p.sizes(), p.options());
  if (B == 0) return {T, pn};
  AT_DISPATCH_FLOATING_TYPES(p.scalar_type(), "hartley_normalize", [&] {
    const scalar_t* pp = p.const_data_ptr<scalar_t>();
    scalar_t* Tp = T.mutable_data_ptr<scalar_t>();
    scalar_t* np = pn.mutable_data_ptr<scalar_t>();
    const int n = d + 1;
    at::parallel_for(0, B, grain_for(P * d), [&](int64_t b0, int64_t b1) {
      for (int64_t b = b0; b < b1; ++b) {
        const scalar_t* x = pp + b * P * d;
        real m[kMaxPointDim];
        real s = any_nonfinite(x, P * d) ? kNaN : hartley_scale(x, P, d, m);
        if (std::isnan(s))
          for (int a = 0; a < d; ++a) m[a] = kNaN;
        scalar_t* Te = Tp + b * n * n;
        for (int i = 0; i < n * n; ++i) Te[i] = 0;
        for (int a = 0; a < d; ++a) {
          Te[a * n + a] = static_cast<scalar_t>(s);
          Te[a * n + d] = static_cast<scalar_t>(-s * m[a]);
        }
        Te[d * n + d] = 1;
        if (std::isnan(s))
          for (int i = 0; i < n * n; ++i) Te[i] = static_cast<scalar_t>(kNaN);
        scalar_t* y = np + b * P * d;
        for (int64_t i = 0; i < P; ++i)
          for (int a = 0; a < d; ++a) y[i * d + a] = static_cast<scalar_t>(s * (static_cast<real>(x[i * d + a]) - m[a]));
      }
    });
  });
  return {T, pn};
}

// ------------------------------------------------------------------ Cholesky solve
// L L^T = A (A row-major K x K, its lower triangle read); returns 0, or the 1-based order of the
// first leading minor that is not positive definite (LAPACK's info). d_inv: the reciprocals of
// L's diagonal, for the substitutions (dependency chains through x, where a multiply is shorter
// than a division). Unrolled for each K (the loop bounds are then constants).
template <int K>
__attribute__((always_inline)) inline int cholesky(const real* A, real* L, real* d_inv) {
#pragma GCC unroll 16
  for (int j = 0; j < K; ++j) {
    real djj = A[j * K + j];
#pragma GCC unroll 16
    for (int c = 0; c < j; ++c) djj -= L[j * K + c] * L[j * K + c];
    if (!(djj > 0)) return j + 1;  // also NaN
    const real ljj = std::sqrt(djj);
    L[j * K + j] = ljj;
    const real inv = 1 / ljj;
    d_inv[j] = inv;
#pragma GCC unroll 16
    for (int i = j + 1; i < K; ++i) {
      real s = A[i * K + j];
#pragma GCC unroll 16
      for (int c = 0; c < j; ++c) s -= L[i * K + c] * L[j * K + c];
      L[i * K + j] = s * inv;
    }
  }
  return 0;
}

// x = (L L^T)^-1 b in place
template <int K>
__attribute__((always_inline)) inline void cholesky_solve(const real* L, const real* d_inv, real* x) {
#pragma GCC unroll 16
  for (int i = 0; i < K; ++i) {
    real s = x[i];
#pragma GCC unroll 16
    for (int c = 0; c < i; ++c) s -= L[i * K + c] * x[c];
    x[i] = s * d_inv[i];
  }
#pragma GCC unroll 16
  for (int i = K - 1; i >= 0; --i) {
    real s = x[i];
#pragma GCC unroll 16
    for (int c = i + 1; c < K; ++c) s -= L[c * K + i] * x[c];
    x[i] = s * d_inv[i];
  }
}

// One problem of size K in double: A (K x K, row-major, its diagonal overwritten with A +
// diag(damping)) and the right-hand side x, overwritten with the solution; returns solve_spd's
// info, or -1 where A + diag(damping) is finite and positive definite but b or the damping is not
// finite (the solution is then NaN, the info 0). Compiled once per size, for either dtype.
template <int K>
__attribute__((noinline)) int solve_spd_one(real* A, const real* damping, real* x) {
  real L[K * K], d_inv[K];
  for (int i = 0; i < K; ++i) A[i * K + i] += damping[i];
  int fail = cholesky<K>(A, L, d_inv);
  if (fail == 0 && (has_nonfinite(x, K) || has_nonfinite(damping, K))) fail = -1;
  if (fail == 0) cholesky_solve<K>(L, d_inv, x);
  return fail;
}

using SolveOne = int (*)(real*, const real*, real*);
template <int... Ks>
constexpr std::array<SolveOne, sizeof...(Ks)> solvers(std::integer_sequence<int, Ks...>) {
  return {&solve_spd_one<Ks + 1>...};
}
constexpr auto kSolvers = solvers(std::make_integer_sequence<int, kMaxSystem>{});

// solve_spd over problems [e0, e1) for systems of size k: each widened to double, solved, rounded
template <class T>
void solve_spd_range(int k, const T* Ap, const T* bp, const T* dp, T* xp, int32_t* ip, int64_t e0, int64_t e1) {
  const SolveOne solve = kSolvers[k - 1];
  real Ae[kMaxSystem * kMaxSystem], xe[kMaxSystem], damping[kMaxSystem];
  for (int64_t e = e0; e < e1; ++e) {
    for (int i = 0; i < k * k; ++i) Ae[i] = static_cast<real>(Ap[e * k * k + i]);
    for (int i = 0; i < k; ++i) {
      xe[i] = static_cast<real>(bp[e * k + i]);
      damping[i] = static_cast<real>(dp[e * k + i]);
    }
    const int fail = solve(Ae, damping, xe);
    for (int i = 0; i < k; ++i) xp[e * k + i] = static_cast<T>(fail == 0 ? xe[i] : kNaN);
    ip[e] = fail > 0 ? fail : 0;
  }
}

std::tuple<at::Tensor, at::Tensor> solve_spd(const at::Tensor& A_, const at::Tensor& b_, const at::Tensor& d_) {
  const char* fn = "solve_spd";
  check_float(fn, A_, "matrix");
  check_same(fn, A_, b_);
  check_same(fn, A_, d_);
  TORCH_CHECK_VALUE(A_.dim() >= 2 && A_.size(-1) == A_.size(-2) && A_.size(-1) >= 1 && A_.size(-1) <= kMaxSystem,
                    "torchlie.", fn, ": expected square matrices of shape (..., k, k) with 1 <= k <= ", kMaxSystem,
                    ", got ", shape_str(A_.sizes()));
  const int k = static_cast<int>(A_.size(-1));
  const auto batch = batch_of(A_, 2);
  TORCH_CHECK_VALUE(b_.dim() == A_.dim() - 1 && b_.size(-1) == k && batch_of(b_, 1).equals(batch), "torchlie.", fn,
                    ": expected right-hand sides of shape ", shape_str(concat(batch, {k})), ", got ",
                    shape_str(b_.sizes()));
  TORCH_CHECK_VALUE(d_.sizes().equals(b_.sizes()), "torchlie.", fn, ": expected damping of shape ",
                    shape_str(b_.sizes()), ", got ", shape_str(d_.sizes()));
  const auto A = A_.contiguous(), b = b_.contiguous(), d = d_.contiguous();
  const int64_t B = numel_of(batch);
  auto x = new_output(b.sizes(), b.options());
  auto info = new_output(batch, b.options().dtype(at::kInt));
  if (B == 0) return {x, info};
  AT_DISPATCH_FLOATING_TYPES(A.scalar_type(), "solve_spd", [&] {
    const scalar_t *Ap = A.const_data_ptr<scalar_t>(), *bp = b.const_data_ptr<scalar_t>(),
                   *dp = d.const_data_ptr<scalar_t>();
    scalar_t* xp = x.mutable_data_ptr<scalar_t>();
    int32_t* ip = info.mutable_data_ptr<int32_t>();
    at::parallel_for(0, B, grain_for(k * k * k / 4), [&](int64_t b0, int64_t b1) {
      solve_spd_range<scalar_t>(k, Ap, bp, dp, xp, ip, b0, b1);
    });
  });
  return {x, info};
}

// solve_spd's backward over problems [e0, e1): with M = A + diag(damping), x = M^-1 b and g the
// gradient of x, gb = M^-1 g (one more solve), and the gradient of M is -gb x^T: gA is its
// symmetric part (the gradient of a symmetric A, as torch.linalg.cholesky's, which reads one
// triangle) and gd its diagonal. Where M is not positive definite or the damping is not finite the
// forward's x is NaN whatever the operands and every gradient is 0; a non-finite g gives NaN ones.
template <class T>
void solve_spd_backward_range(int k, const T* Ap, const T* dp, const T* xp, const T* gp, T* gAp, T* gbp, T* gdp,
                              int64_t e0, int64_t e1) {
  const SolveOne solve = kSolvers[k - 1];
  real Ae[kMaxSystem * kMaxSystem], ge[kMaxSystem], damping[kMaxSystem], x[kMaxSystem];
  for (int64_t e = e0; e < e1; ++e) {
    for (int i = 0; i < k * k; ++i) Ae[i] = static_cast<real>(Ap[e * k * k + i]);
    for (int i = 0; i < k; ++i) {
      ge[i] = static_cast<real>(gp[e * k + i]);
      damping[i] = static_cast<real>(dp[e * k + i]);
      x[i] = static_cast<real>(xp[e * k + i]);
    }
    const int fail = solve(Ae, damping, ge);
    if (fail > 0 || has_nonfinite(damping, k)) {  // (x is NaN: no gradient reaches the operands)
      for (int i = 0; i < k; ++i) gbp[e * k + i] = gdp[e * k + i] = 0;
      for (int i = 0; i < k * k; ++i) gAp[e * k * k + i] = 0;
      continue;
    }
    if (fail != 0)  // a non-finite gradient g
      for (int i = 0; i < k; ++i) ge[i] = kNaN;
    for (int i = 0; i < k; ++i) {
      gbp[e * k + i] = static_cast<T>(ge[i]);
      gdp[e * k + i] = static_cast<T>(-(ge[i] * x[i]));
      for (int j = 0; j < k; ++j) gAp[(e * k + i) * k + j] = static_cast<T>(-0.5 * (ge[i] * x[j] + ge[j] * x[i]));
    }
  }
}

std::tuple<at::Tensor, at::Tensor, at::Tensor> solve_spd_backward(const at::Tensor& A_, const at::Tensor& d_,
                                                                  const at::Tensor& x_, const at::Tensor& g_) {
  const char* fn = "solve_spd_backward";
  check_float(fn, A_, "matrix");
  check_same(fn, A_, d_);
  check_same(fn, A_, x_);
  check_same(fn, A_, g_);
  TORCH_CHECK_VALUE(A_.dim() >= 2 && A_.size(-1) == A_.size(-2) && A_.size(-1) >= 1 && A_.size(-1) <= kMaxSystem,
                    "torchlie.", fn, ": expected square matrices of shape (..., k, k) with 1 <= k <= ", kMaxSystem,
                    ", got ", shape_str(A_.sizes()));
  const int k = static_cast<int>(A_.size(-1));
  const auto vector = concat(batch_of(A_, 2), {k});
  const std::pair<const at::Tensor*, const char*> vectors[] = {{&d_, "damping"}, {&x_, "solution"}, {&g_, "gradient"}};
  for (const auto& [t, what] : vectors)
    TORCH_CHECK_VALUE(t->sizes().equals(vector), "torchlie.", fn, ": expected a ", what, " of shape ",
                      shape_str(vector), ", got ", shape_str(t->sizes()));
  const auto A = A_.contiguous(), d = d_.contiguous(), x = x_.contiguous(), g = g_.contiguous();
  const int64_t B = numel_of(batch_of(A_, 2));
  auto gA = new_output(A.sizes(), A.options()), gb = new_output(g.sizes(), g.options()),
       gd = new_output(g.sizes(), g.options());
  if (B == 0) return {gA, gb, gd};
  AT_DISPATCH_FLOATING_TYPES(A.scalar_type(), "solve_spd_backward", [&] {
    const scalar_t *Ap = A.const_data_ptr<scalar_t>(), *dp = d.const_data_ptr<scalar_t>(),
                   *xp = x.const_data_ptr<scalar_t>(), *gp = g.const_data_ptr<scalar_t>();
    scalar_t *gAp = gA.mutable_data_ptr<scalar_t>(), *gbp = gb.mutable_data_ptr<scalar_t>(),
             *gdp = gd.mutable_data_ptr<scalar_t>();
    at::parallel_for(0, B, grain_for(k * k * k / 4), [&](int64_t b0, int64_t b1) {
      solve_spd_backward_range<scalar_t>(k, Ap, dp, xp, gp, gAp, gbp, gdp, b0, b1);
    });
  });
  return {gA, gb, gd};
}

// ------------------------------------------------------------------ normalised DLT
// The weighted normalised DLT: with both point sets Hartley-normalised (x = T1 src, u = T2 dst),
// h = vec(Hn) (row-major) is the unit vector minimising sum_i w_i |A_i h|^2, A_i the two DLT rows
// [p^T, 0, -u p^T], [0, p^T, -v p^T] of p = (x, y, 1): the eigenvector of the smallest eigenvalue
// of M = sum_i w_i A_i^T A_i, found by inverse iteration on M + sigma I (a shift of 64 eps trace(M)
// keeps the Cholesky factorisation of the positive semi-definite M positive; the iteration
// converges at the rate (lambda_1 + sigma) / (lambda_2 + sigma) to the same eigenvector) and two
// correction steps with residuals from the equations themselves (below). Then H = T2^-1 Hn T1, of
// positive determinant (h and -h are both minimisers) scaled to det 1.
//
// M's 9 x 9 blocks come from four weighted second-moment matrices of p, sum_i c_i w_i p p^T for
// c in {1, u, v, u^2 + v^2}: M = [[S_1, 0, -S_u], [0, S_1, -S_v], [-S_u, -S_v, S_uu]].
// g = sum_i w_i A_i^T (A_i h) over the normalised correspondences (the two DLT rows A_i), in one
// pass vectorised across points: M h from the equations rather than from the stored M.
template <class T>
__attribute__((always_inline)) inline void dlt_equation_residual(const T* src, const T* dst, const T* w, int64_t P,
                                                                 real s1, const real* m1, real s2, const real* m2,
                                                                 const real* h, real* g) {
  real g0 = 0, g1 = 0, g2 = 0, g3 = 0, g4 = 0, g5 = 0, g6 = 0, g7 = 0, g8 = 0;
#pragma omp simd reduction(+ : g0, g1, g2, g3, g4, g5, g6, g7, g8)
  for (int64_t i = 0; i < P; ++i) {
    const real x = s1 * (static_cast<real>(src[2 * i]) - m1[0]), y = s1 * (static_cast<real>(src[2 * i + 1]) - m1[1]);
    const real u = s2 * (static_cast<real>(dst[2 * i]) - m2[0]), v = s2 * (static_cast<real>(dst[2 * i + 1]) - m2[1]);
    const real wi = static_cast<real>(w[i]);
    const real a = h[0] * x + h[1] * y + h[2], b = h[3] * x + h[4] * y + h[5], c = h[6] * x + h[7] * y + h[8];
    const real r1 = wi * (a - u * c), r2 = wi * (b - v * c);  // w (A_i h), row by row
    const real r3 = -(u * r1 + v * r2);
    g0 += x * r1, g1 += y * r1, g2 += r1;
    g3 += x * r2, g4 += y * r2, g5 += r2;
    g6 += x * r3, g7 += y * r3, g8 += r3;
  }
  g[0] = g0, g[1] = g1, g[2] = g2, g[3] = g3, g[4] = g4, g[5] = g5, g[6] = g6, g[7] = g7, g[8] = g8;
}

template <class T>
__attribute__((always_inline)) inline void dlt_one(const T* src, const T* dst, const T* w, int64_t P, real* H) {
  if (any_nonfinite(src, 2 * P) || any_nonfinite(dst, 2 * P) || any_nonfinite(w, P)) {
    for (int i = 0; i < 9; ++i) H[i] = kNaN;
    return;
  }
  real m1[2], m2[2];
  const real s1 = hartley_scale(src, P, 2, m1), s2 = hartley_scale(dst, P, 2, m2);
  // moments: S[c][e] over the packed upper triangle (xx, xy, x, yy, y, 1) of p p^T
  // (two passes of twelve sums each: one pass of 24 vector accumulators would spill)
  real S[4][6];
  for (int half = 0; half < 2; ++half) {
    real a0 = 0, a1 = 0, a2 = 0, a3 = 0, a4 = 0, a5 = 0, b0 = 0, b1 = 0, b2 = 0, b3 = 0, b4 = 0, b5 = 0;
#pragma omp simd reduction(+ : a0, a1, a2, a3, a4, a5, b0, b1, b2, b3, b4, b5)
    for (int64_t i = 0; i < P; ++i) {
      const real x = s1 * (static_cast<real>(src[2 * i]) - m1[0]), y = s1 * (static_cast<real>(src[2 * i + 1]) - m1[1]);
      const real u = s2 * (static_cast<real>(dst[2 * i]) - m2[0]), v = s2 * (static_cast<real>(dst[2 * i + 1]) - m2[1]);
      const real wi = static_cast<real>(w[i]);
      const real ca = half == 0 ? wi : wi * v, cb = half == 0 ? wi * u : wi * (u * u + v * v);
      const real xx = x * x, xy = x * y, yy = y * y;
      a0 += ca * xx, a1 += ca * xy, a2 += ca * x, a3 += ca * yy, a4 += ca * y, a5 += ca;
      b0 += cb * xx, b1 += cb * xy, b2 += cb * x, b3 += cb * yy, b4 += cb * y, b5 += cb;
    }
    real* Sa = S[2 * half];
    real* Sb = S[2 * half + 1];
    Sa[0] = a0, Sa[1] = a1, Sa[2] = a2, Sa[3] = a3, Sa[4] = a4, Sa[5] = a5;
    Sb[0] = b0, Sb[1] = b1, Sb[2] = b2, Sb[3] = b3, Sb[4] = b4, Sb[5] = b5;
  }
  constexpr int kSym[3][3] = {{0, 1, 2}, {1, 3, 4}, {2, 4, 5}};
  // block (bi, bj) of M: moment index and sign
  constexpr int kBlock[3][3] = {{0, -1, 1}, {-1, 0, 2}, {1, 2, 3}};
  constexpr real kSign[3][3] = {{1, 0, -1}, {0, 1, -1}, {-1, -1, 1}};
  real M[81];
  for (int bi = 0; bi < 3; ++bi)
    for (int bj = 0; bj < 3; ++bj)
      for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j)
          M[(3 * bi + i) * 9 + 3 * bj + j] = kBlock[bi][bj] < 0 ? 0 : kSign[bi][bj] * S[kBlock[bi][bj]][kSym[i][j]];
  real trace = 0;
  for (int i = 0; i < 9; ++i) trace += M[i * 9 + i];
  real L[81], d_inv[9];
  bool factored = false;
  if (trace > 0 && std::isfinite(trace)) {
    real sigma = 64 * std::numeric_limits<real>::epsilon() * trace;
    for (int attempt = 0; attempt < 4 && !factored; ++attempt, sigma *= 16) {
      real Ms[81];
      for (int i = 0; i < 81; ++i) Ms[i] = M[i];
      for (int i = 0; i < 9; ++i) Ms[i * 9 + i] += sigma;
      factored = cholesky<9>(Ms, L, d_inv) == 0;
    }
  }
  if (!factored || std::isnan(s1) || std::isnan(s2)) {
    for (int i = 0; i < 9; ++i) H[i] = kNaN;
    return;
  }
  // inverse iteration from a vector with every component nonzero
  real h[9];
  for (int i = 0; i < 9; ++i) h[i] = i == 8 ? 2 : 1;
  for (int it = 0; it < 64; ++it) {
    real y[9];
    for (int i = 0; i < 9; ++i) y[i] = h[i];
    cholesky_solve<9>(L, d_inv, y);
    real nrm = 0, dot = 0;
    for (int i = 0; i < 9; ++i) nrm += y[i] * y[i], dot += y[i] * h[i];
    const real f = (dot < 0 ? -1 : 1) / std::sqrt(nrm);
    real change = 0;
    for (int i = 0; i < 9; ++i) {
      y[i] *= f;
      const real dy = std::abs(y[i] - h[i]);
      change = dy > change ? dy : change;
      h[i] = y[i];
    }
    if (change <= 4 * std::numeric_limits<real>::epsilon()) break;
  }
  // The rounding of M moves its eigenvector by about eps kappa^2 (kappa = sigma_1 / sigma_8 of the
  // stacked equations). Two correction steps with the residual rho = M h - (h^T M h) h formed from
  // the equations themselves, g = sum_i w_i A_i^T (A_i h) (accurate to eps |A| |A h|, where the
  // stored M is accurate to eps |A|^2), and delta = -(M + sigma I)^-1 rho projected off h, bring it
  // to the accuracy of an SVD of the stacked equations (about eps kappa).
  for (int step = 0; step < 2; ++step) {
    real g[9];
    dlt_equation_residual(src, dst, w, P, s1, m1, s2, m2, h, g);
    real mu = 0;
    for (int i = 0; i < 9; ++i) mu += h[i] * g[i];
    real delta[9];
    for (int i = 0; i < 9; ++i) delta[i] = -(g[i] - mu * h[i]);
    cholesky_solve<9>(L, d_inv, delta);
    real along = 0;
    for (int i = 0; i < 9; ++i) along += h[i] * delta[i];
    real nrm = 0;
    for (int i = 0; i < 9; ++i) {
      h[i] += delta[i] - along * h[i];
      nrm += h[i] * h[i];
    }
    const real f = 1 / std::sqrt(nrm);
    for (int i = 0; i < 9; ++i) h[i] *= f;
  }
  // H = T2^-1 Hn T1, T = [[s, 0, -s m_x], [0, s, -s m_y], [0, 0, 1]], T^-1 = [[1/s, 0, m_x], [0, 1/s, m_y], [0, 0, 1]]
  real HT[9];  // Hn T1
  for (int r = 0; r < 3; ++r) {
    HT[r * 3 + 0] = h[r * 3 + 0] * s1;
    HT[r * 3 + 1] = h[r * 3 + 1] * s1;
    HT[r * 3 + 2] = h[r * 3 + 2] - s1 * (h[r * 3 + 0] * m1[0] + h[r * 3 + 1] * m1[1]);
  }
  for (int j = 0; j < 3; ++j) {
    H[0 * 3 + j] = HT[0 * 3 + j] / s2 + m2[0] * HT[2 * 3 + j];
    H[1 * 3 + j] = HT[1 * 3 + j] / s2 + m2[1] * HT[2 * 3 + j];
    H[2 * 3 + j] = HT[2 * 3 + j];
  }
  const real det = det3(H);
  if (!(det != 0) || !std::isfinite(det)) {
    for (int i = 0; i < 9; ++i) H[i] = kNaN;
    return;
  }
  const real f = (det < 0 ? -1 : 1) / std::cbrt(std::abs(det));
  for (int i = 0; i < 9; ++i) H[i] *= f;
}

// problems [b0, b1), compiled per instruction set (simd/dispatch.h): the point loops vectorise
template <class T>
__attribute__((always_inline)) inline void dlt_range(const T* sp, const T* dp, const T* wp, int64_t P, T* Hp,
                                                     int64_t b0, int64_t b1) {
  for (int64_t b = b0; b < b1; ++b) {
    real He[9];
    dlt_one(sp + b * P * 2, dp + b * P * 2, wp + b * P, P, He);
    for (int i = 0; i < 9; ++i) Hp[b * 9 + i] = static_cast<T>(He[i]);
  }
}
template <class T>
TORCHLIE_LANE_BODY(DltBody, (const T* sp, const T* dp, const T* wp, int64_t P, T* Hp, int64_t b0, int64_t b1),
                   dlt_range<T>(sp, dp, wp, P, Hp, b0, b1));

at::Tensor homography_dlt(const at::Tensor& src_, const at::Tensor& dst_, const at::Tensor& w_) {
  const char* fn = "homography_dlt";
  check_float(fn, src_, "points");
  check_same(fn, src_, dst_);
  check_same(fn, src_, w_);
  TORCH_CHECK_VALUE(src_.dim() >= 2 && src_.size(-1) == 2 && src_.size(-2) >= 4, "torchlie.", fn,
                    ": expected source points of shape (..., P, 2) with P >= 4, got ", shape_str(src_.sizes()));
  TORCH_CHECK_VALUE(dst_.sizes().equals(src_.sizes()), "torchlie.", fn,
                    ": expected destination points of the source points' shape ", shape_str(src_.sizes()), ", got ",
                    shape_str(dst_.sizes()));
  TORCH_CHECK_VALUE(w_.sizes().equals(batch_of(src_, 1)), "torchlie.", fn, ": expected weights of shape ",
                    shape_str(batch_of(src_, 1)), ", got ", shape_str(w_.sizes()));
  const auto src = src_.contiguous(), dst = dst_.contiguous(), w = w_.contiguous();
  const int64_t P = src.size(-2);
  const auto batch = batch_of(src, 2);
  const int64_t B = numel_of(batch);
  auto H = new_output(concat(batch, {3, 3}), src.options());
  if (B == 0) return H;
  AT_DISPATCH_FLOATING_TYPES(src.scalar_type(), "homography_dlt", [&] {
    const scalar_t *sp = src.const_data_ptr<scalar_t>(), *dp = dst.const_data_ptr<scalar_t>(),
                   *wp = w.const_data_ptr<scalar_t>();
    scalar_t* Hp = H.mutable_data_ptr<scalar_t>();
    at::parallel_for(0, B, grain_for(4 * P), [&](int64_t b0, int64_t b1) {
      simd_dispatch<DltBody<scalar_t>>(sp, dp, wp, P, Hp, b0, b1);
    });
  });
  return H;
}

}  // namespace
}  // namespace torchlie

// the CPU kernels of library/functions.def, each torchlie::<name> above
void torchlie::add_function_kernels(KernelSink& sink) {
#define TORCHLIE_FUNCTION(name, schema) sink.add(#name, &torchlie::name);
#include "library/functions.def"
#undef TORCHLIE_FUNCTION
}
