// The point loop of the planar groups' fused normal equations (batch/normal_equations.h), compiled
// for each instruction set.
#include <cstdint>

#include "core/small_matrix.h"
#include "simd/dispatch.h"
#include "simd/lanes.h"

namespace torchlie {
namespace {

// NormalMoments<3, 2>::add over the P points of one problem (x^ = (x, 1), S has 4 distinct
// entries) with its 34 sums as scalar reductions over the points, so that the loop vectorises
// across points (compiled per instruction set through simd_dispatch).
template <class T>
__attribute__((always_inline)) inline void planar_moments_impl(const real* X, const T* p, const T* tg, const T* wt,
                                                               int64_t P, real* m, real* gm, real* cost_out) {
  real m0 = 0, m1 = 0, m2 = 0, m3 = 0, m4 = 0, m5 = 0, n0 = 0, n1 = 0, n2 = 0, n3 = 0, n4 = 0, n5 = 0;
  real o0 = 0, o1 = 0, o2 = 0, o3 = 0, o4 = 0, o5 = 0, u0 = 0, u1 = 0, u2 = 0, u3 = 0, u4 = 0, u5 = 0;
  real g00 = 0, g01 = 0, g02 = 0, g10 = 0, g11 = 0, g12 = 0, g20 = 0, g21 = 0, g22 = 0, cost = 0;
  const real X0 = X[0], X1 = X[1], X2 = X[2], X3 = X[3], X4 = X[4], X5 = X[5], X6 = X[6], X7 = X[7], X8 = X[8];
#pragma omp simd reduction(+ : m0, m1, m2, m3, m4, m5, n0, n1, n2, n3, n4, n5, o0, o1, o2, o3, o4, o5, u0, u1, u2, \
                               u3, u4, u5, g00, g01, g02, g10, g11, g12, g20, g21, g22, cost)
  for (int64_t i = 0; i < P; ++i) {
    const real px = static_cast<real>(p[2 * i]), py = static_cast<real>(p[2 * i + 1]);
    const real w = static_cast<real>(wt[i]);
    const real q0 = X0 * px + X1 * py + X2, q1 = X3 * px + X4 * py + X5, q2 = X6 * px + X7 * py + X8;
    const real iw = 1 / q2;
    const real x0 = q0 * iw, x1 = q1 * iw;
    const real r0 = x0 - static_cast<real>(tg[2 * i]), r1 = x1 - static_cast<real>(tg[2 * i + 1]);
    const real s0 = w * r0, s1 = w * r1, s2 = -w * (x0 * r0 + x1 * r1);
    cost += w * (r0 * r0 + r1 * r1);
    const real v0 = w, v1 = -w * x0, v2 = -w * x1, v3 = w * (x0 * x0 + x1 * x1);
    const real p0 = x0 * x0, p1 = x0 * x1, p2 = x0, p3 = x1 * x1, p4 = x1;  // (p5 = 1)
    m0 += v0 * p0, m1 += v0 * p1, m2 += v0 * p2, m3 += v0 * p3, m4 += v0 * p4, m5 += v0;
    n0 += v1 * p0, n1 += v1 * p1, n2 += v1 * p2, n3 += v1 * p3, n4 += v1 * p4, n5 += v1;
    o0 += v2 * p0, o1 += v2 * p1, o2 += v2 * p2, o3 += v2 * p3, o4 += v2 * p4, o5 += v2;
    u0 += v3 * p0, u1 += v3 * p1, u2 += v3 * p2, u3 += v3 * p3, u4 += v3 * p4, u5 += v3;
    g00 += s0 * x0, g01 += s0 * x1, g02 += s0, g10 += s1 * x0, g11 += s1 * x1, g12 += s1;
    g20 += s2 * x0, g21 += s2 * x1, g22 += s2;
  }
  const real sums[4][6] = {{m0, m1, m2, m3, m4, m5}, {n0, n1, n2, n3, n4, n5}, {o0, o1, o2, o3, o4, o5},
                           {u0, u1, u2, u3, u4, u5}};
  for (int a = 0; a < 4; ++a)
    for (int e = 0; e < 6; ++e) m[a * 6 + e] = sums[a][e];
  const real gs[3][3] = {{g00, g01, g02}, {g10, g11, g12}, {g20, g21, g22}};
  for (int a = 0; a < 3; ++a)
    for (int j = 0; j < 3; ++j) gm[a * 3 + j] = gs[a][j];
  *cost_out = cost;
}

template <class T>
TORCHLIE_LANE_BODY(PlanarMomentsBody,
                   (const real* X, const T* p, const T* tg, const T* wt, int64_t P, real* m, real* gm, real* cost),
                   planar_moments_impl<T>(X, p, tg, wt, P, m, gm, cost));

}  // namespace

void planar_moments(const real* X, const float* p, const float* target, const float* weight, int64_t P, real* m,
                    real* gm, real* cost) {
  simd_dispatch<PlanarMomentsBody<float>>(X, p, target, weight, P, m, gm, cost);
}
void planar_moments(const real* X, const double* p, const double* target, const double* weight, int64_t P, real* m,
                    real* gm, real* cost) {
  simd_dispatch<PlanarMomentsBody<double>>(X, p, target, weight, P, m, gm, cost);
}

}  // namespace torchlie
