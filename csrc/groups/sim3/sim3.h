// Sim(3), section 10 of the note: tangent (u, omega, lambda), elements [R t; 0 1/s],
// s = e^lambda, alg(u, w, lambda) = [w_x u; 0 -lambda] (eq 151).
#pragma once
#include "groups/so3/so3.h"

namespace torchlie {

// Block functions (groups/sim3/sim3_blocks.cpp): the exp of n <= kCoeffBlock contiguous tangents
// (n x 7 -> n x 4 x 4) and the log of n elements (n x 4 x 4 -> n x 7) lane-wise (SO3's rotation
// coefficients and logarithm, exp_lane / log_lane, sim_coeffs lane-wise, V^-1 in closed form)
void sim3_exp_block(const double* v, double* X, int n);
void sim3_exp_block(const float* v, float* X, int n);
void sim3_log_block(const double* X, double* v, int n);
void sim3_log_block(const float* X, float* v, int n);
// ... and the exp and log backward of n elements (the formulas of Sim3::exp_backward and
// Sim3::log_backward below, lane-wise); the exp backward for double only: float32 runs widened
// through it (run_blocks, batch/blocks.h), in the same time as a float32 instance of its own
void sim3_exp_backward_block(const double* v, const double* X, const double* g, double* gv, int n);
void sim3_log_backward_block(const double* X, const double* v, const double* gv, double* gX, int n);
void sim3_log_backward_block(const float* X, const float* v, const float* gv, float* gX, int n);
// the point action and its backward on Euclidean points (n, 3): SE3's lane body (core/action_lanes.h)
void sim3_act_block(const double* X, const double* p, double* out, int n);
void sim3_act_block(const float* X, const float* p, float* out, int n);
void sim3_act_backward_block(const double* X, const double* p, const double* g, double* gX, double* gp, int n);
void sim3_act_backward_block(const float* X, const float* p, const float* g, float* gX, float* gp, int n);
void sim3_act_jacobian_block(const double* X, const double* p, double* J, int n);
void sim3_act_jacobian_block(const float* X, const float* p, float* J, int n);
void sim3_act_jacobian_backward_block(const double* X, const double* p, const double* gJ, double* gX, double* gp,
                                     int n);
void sim3_act_jacobian_backward_block(const float* X, const float* p, const float* gJ, float* gX, float* gp, int n);

// ---- The backward without 7 x 7 Jacobians. With n = -v = (un, wn, ln), jr(v) = jl(n) =
// [[A, B, c], [0, Jr, 0], [0, 0, 1]] (Sim3::jl_blocks) and jr_inv(v) = jl(n)^-1 =
// [[A^-1, -A^-1 B Jr^-1, -A^-1 c], [0, Jr^-1, 0], [0, 0, 1]] (Sim3::jl_inv_closed) are applied
// transposed to a gradient as 3-vector products:
//   A^T x = s (F1 x - W2 wn x x + W3 wn x (wn x x)),   s = e^ln,
//   B^T x = s (D^T x + Jr^T (x x tv)),   tv = V(wn, ln) un,   Jr^T x = x - rB wn x x + rC wn x (wn x x),
//   D^T x = -W2 (x x un) + W3 ((wn.un) x + un (wn.x) - 2 wn (un.x)) + wn (g.x),
//   g = 2 (W2t (wn x un) + W3t (wn x (wn x un))),   c = s (F1l un + W2l wn x un + W3l wn x (wn x un)),
//   A^-T x = e^-ln (p x - q wn x x + r wn x (wn x x))   (V^-1 = p I + q wn_x + r wn_x^2, v_matrix_inv),
//   Jr^-T x = x + wn x x / 2 + vinv wn x (wn x x)   (SO3::jl_inv).
// The coefficients at n: sim_coeffs_d (F1, W1..W3 and their derivatives), rot_coeffs (rB, rC) and
// vinv_coeff; the block functions compute the same coefficients lane-wise.
struct Sim3JlCoeffs {
  real s, s_inv;                          // e^ln, e^-ln
  real F1, W1, W2, W3, F1l, W2l, W3l, W2t, W3t;
  real rB, rC, vinv;                      // SO3's B, C and V^-1 coefficient of wn
};
struct Sim3Tangent {
  V3 u, w;
  real l;
};
// gX = X^-T vee_star(y) (the log backward's last step), X = [R t; 0 x33]: with X^-1 = [R^T,
// -sig R^T t; 0, sig], sig = 1 / x33, and vee_star(y) = [h_x, y_u; 0, -y_l], h = y_w / 2 (the
// rotation generators' norm^2 is 2): row i < 3 of gX is (r_i x h, r_i . y_u), r_i row i of R, and
// row 3 is -sig (t^T (rows 0..2) + (0, 0, 0, y_l)).
struct Sim3LogGrad {
  V3 r0, r1, r2;     // the rotation block's rows
  double c0, c1, c2;  // the translation column
  V3 b;              // row 3
  double b3;
};
__attribute__((always_inline)) inline Sim3LogGrad sim3_log_grad(const V3 r0, const V3 r1, const V3 r2, const V3 t,
                                                               double x33, const V3 yu, const V3 yw, double yl) {
  const V3 h{0.5 * yw.x, 0.5 * yw.y, 0.5 * yw.z};
  const V3 a0 = cr(r0, h), a1 = cr(r1, h), a2 = cr(r2, h);
  const double c0 = dot(r0, yu), c1 = dot(r1, yu), c2 = dot(r2, yu), sig = 1 / x33;
  return {{a0.x, a0.y, a0.z}, {a1.x, a1.y, a1.z}, {a2.x, a2.y, a2.z}, c0, c1, c2,
          {-sig * (t.x * a0.x + t.y * a1.x + t.z * a2.x), -sig * (t.x * a0.y + t.y * a1.y + t.z * a2.y),
           -sig * (t.x * a0.z + t.y * a1.z + t.z * a2.z)},
          -sig * ((t.x * c0 + t.y * c1 + t.z * c2) + yl)};
}
struct Sim3JlParts {  // tv, c and g above
  V3 tv, c, g;
};
__attribute__((always_inline)) inline Sim3JlParts sim3_jl_parts(const Sim3JlCoeffs k, const V3 un, const V3 wn) {
  const V3 wu = cr(wn, un), wwu = cr(wn, wu);
  return {{k.F1 * un.x + k.W2 * wu.x + k.W3 * wwu.x, k.F1 * un.y + k.W2 * wu.y + k.W3 * wwu.y,
           k.F1 * un.z + k.W2 * wu.z + k.W3 * wwu.z},
          {k.s * (k.F1l * un.x + k.W2l * wu.x + k.W3l * wwu.x), k.s * (k.F1l * un.y + k.W2l * wu.y + k.W3l * wwu.y),
           k.s * (k.F1l * un.z + k.W2l * wu.z + k.W3l * wwu.z)},
          {2 * (k.W2t * wu.x + k.W3t * wwu.x), 2 * (k.W2t * wu.y + k.W3t * wwu.y), 2 * (k.W2t * wu.z + k.W3t * wwu.z)}};
}
// (Structs by value, built in the call, and no lambdas in these: a lane's variable bound to a
// reference, captured by one or copied as a nested aggregate keeps the lane loops from
// vectorising.)
// entry i of D^T x, from x_i, (x x un)_i, un_i, wn_i and the products wn.un, wn.x, un.x, g.x
__attribute__((always_inline)) inline double sim3_d_transpose_entry(double W2, double W3, double xi, double xui,
                                                                   double uni, double wni, double wdu, double wx,
                                                                   double ux, double gx) {
  return -W2 * xui + W3 * (wdu * xi + uni * wx - 2 * wni * ux) + wni * gx;
}
// B^T x
__attribute__((always_inline)) inline V3 sim3_jl_b_transpose_apply(const Sim3JlCoeffs k, const Sim3JlParts P, const V3 un,
                                                                  const V3 wn, const V3 x) {
  const V3 xu = cr(x, un), jt = poly_apply(wn, cr(x, P.tv), -k.rB, k.rC);
  const double wdu = dot(wn, un), wx = dot(wn, x), ux = dot(un, x), gx = dot(P.g, x);
  return {k.s * (sim3_d_transpose_entry(k.W2, k.W3, x.x, xu.x, un.x, wn.x, wdu, wx, ux, gx) + jt.x),
          k.s * (sim3_d_transpose_entry(k.W2, k.W3, x.y, xu.y, un.y, wn.y, wdu, wx, ux, gx) + jt.y),
          k.s * (sim3_d_transpose_entry(k.W2, k.W3, x.z, xu.z, un.z, wn.z, wdu, wx, ux, gx) + jt.z)};
}
// gv = jr(v)^T gamma (the exp backward, Generic::exp_backward)
__attribute__((always_inline)) inline Sim3Tangent sim3_jr_transpose_apply(const Sim3JlCoeffs k, const V3 u, const V3 w,
                                                                         const Sim3Tangent gam) {
  const V3 un{-u.x, -u.y, -u.z}, wn{-w.x, -w.y, -w.z};
  const Sim3JlParts P = sim3_jl_parts(k, un, wn);
  const V3 x = cr(wn, gam.u), xx = cr(wn, x);
  const V3 gu{k.s * (k.F1 * gam.u.x - k.W2 * x.x + k.W3 * xx.x), k.s * (k.F1 * gam.u.y - k.W2 * x.y + k.W3 * xx.y),
              k.s * (k.F1 * gam.u.z - k.W2 * x.z + k.W3 * xx.z)};
  const V3 bt = sim3_jl_b_transpose_apply(k, P, un, wn, gam.u), jw = poly_apply(wn, gam.w, -k.rB, k.rC);
  // (member by member: a copied V3 member would keep the lane loops from vectorising)
  return {{gu.x, gu.y, gu.z}, {bt.x + jw.x, bt.y + jw.y, bt.z + jw.z}, dot(P.c, gam.u) + gam.l};
}
// y = jr_inv(v)^T g (the log backward, Generic::log_backward)
__attribute__((always_inline)) inline Sim3Tangent sim3_jr_inv_transpose_apply(const Sim3JlCoeffs k, const V3 u, const V3 w,
                                                                             const Sim3Tangent g) {
  const V3 un{-u.x, -u.y, -u.z}, wn{-w.x, -w.y, -w.z};
  const Sim3JlParts P = sim3_jl_parts(k, un, wn);
  // V^-1 = p I + q wn_x + r wn_x^2 (Sim3::v_matrix_inv: mu in units of its largest part)
  const double t2 = dot(wn, wn), t = std::sqrt(t2);
  const double m = std::max(std::abs(k.W1), t * std::abs(k.W2));
  const double re = k.W1 / m, w2 = k.W2 / m, w3 = k.W3 / m, n2 = re * re + t2 * w2 * w2;
  const double p = 1 / k.F1, q = -w2 / (n2 * m), r = (w2 * w2 - re * w3) / (k.F1 * n2);
  const V3 x = cr(wn, g.u), xx = cr(wn, x);
  const V3 yu{k.s_inv * (p * g.u.x - q * x.x + r * xx.x), k.s_inv * (p * g.u.y - q * x.y + r * xx.y),
              k.s_inv * (p * g.u.z - q * x.z + r * xx.z)};
  const V3 bt = sim3_jl_b_transpose_apply(k, P, un, wn, yu);
  const V3 yw = poly_apply(wn, V3{g.w.x - bt.x, g.w.y - bt.y, g.w.z - bt.z}, 0.5, k.vinv);
  return {{yu.x, yu.y, yu.z}, {yw.x, yw.y, yw.z}, g.l - dot(P.c, yu)};
}

struct Sim3 {
  static constexpr int K = 7, N = 4, D = 3;
  static constexpr const char* name = "Sim3";
  static constexpr real gens[K][N * N] = {
      {0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0},
      {0, 0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0},
      {0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 0},
      {0, 0, 0, 0, 0, 0, -1, 0, 0, 1, 0, 0, 0, 0, 0, 0},
      {0, 0, 1, 0, 0, 0, 0, 0, -1, 0, 0, 0, 0, 0, 0, 0},
      {0, -1, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0},
      {0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, -1}};

  // inv3 of a matrix whose entries may be too large for its determinant (above 1e100: V and
  // the Jacobian block s V at a large dilation, of order e^|lambda| / |lambda|):
  // inv(A) = inv(A / m) / m with m its largest entry; otherwise exactly inv3.
  static void inv3_scaled(const real* A, real* out) {
    real m = 0;
    for (int i = 0; i < 9; ++i) m = std::max(m, std::abs(A[i]));
    if (!(m > 1e100)) return inv3(A, out);
    real As[9];
    for (int i = 0; i < 9; ++i) As[i] = A[i] / m;
    inv3(As, out);
    for (int i = 0; i < 9; ++i) out[i] /= m;
  }

  // V = X I + Y w_x + Z w_x^2 (eq 146-150)
  static void v_matrix(const real* w, real lam, real* V) {
    const real t2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2], t = std::sqrt(t2);
    real W1, W2, W3;
    sim_coeffs(t2, t, lam, W1, W2, W3);
    poly_skew(expm_rem1(lam), W2, W3, w, V);
  }

  // V^-1 in closed form. V acts on the eigenvectors of w_x (eigenvalues 0, +-i theta) by F_1
  // and mu = F_1 + i theta W_2 - theta^2 W_3 = W_1 + i theta W_2 (sim_coeffs' W_1 is Re mu,
  // computed without cancellation), so V^-1 = p I + q w_x + r w_x^2 with p = 1/F_1 and
  // p + i theta q - theta^2 r = 1/mu:
  //   q = -W_2 / |mu|^2,   r = (W_2^2 - W_1 W_3) / (F_1 |mu|^2),
  // free of cancellation at small theta; evaluated with mu scaled by its largest part, so it
  // neither overflows at large dilations nor loses the tiny |mu| near the pole theta = 2 pi k,
  // lambda = 0 (where V is singular: at the rounded float(2 pi) it is the large finite value
  // of the rounded input, as SO3's closed-form jl^-1 is).
  static void v_matrix_inv(const real* w, real lam, real* Vi) {
    const real t2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2], t = std::sqrt(t2);
    real W1, W2, W3;
    sim_coeffs(t2, t, lam, W1, W2, W3);
    const real F1 = expm_rem1(lam);
    const real m = std::max(std::abs(W1), t * std::abs(W2));
    const real re = W1 / m, w2 = W2 / m, w3 = W3 / m, n2 = re * re + t2 * w2 * w2;
    poly_skew(1 / F1, -w2 / (n2 * m), (w2 * w2 - re * w3) / (F1 * n2), w, Vi);
  }

  // float / double batches: the vectorised blocks (declared above)
  template <class T>
  static void exp_block(const T* v, T* X, int n) { sim3_exp_block(v, X, n); }
  template <class T>
  static void log_block(const T* X, T* v, int n) { sim3_log_block(X, v, n); }
  static void exp_backward_block(const double* v, const double* X, const double* g, double* gv, int n) {
    sim3_exp_backward_block(v, X, g, gv, n);
  }
  template <class T>
  static void log_backward_block(const T* X, const T* v, const T* gv, T* gX, int n) {
    sim3_log_backward_block(X, v, gv, gX, n);
  }
  template <class T>  // Euclidean points (n, 3)
  static void act_block(const T* X, const T* p, T* out, int n) { sim3_act_block(X, p, out, n); }
  template <class T>
  static void act_backward_block(const T* X, const T* p, const T* g, T* gX, T* gp, int n) {
    sim3_act_backward_block(X, p, g, gX, gp, n);
  }
  template <class T>
  static void act_jacobian_block(const T* X, const T* p, T* J, int n) { sim3_act_jacobian_block(X, p, J, n); }
  template <class T>
  static void act_jacobian_backward_block(const T* X, const T* p, const T* gJ, T* gX, T* gp, int n) {
    sim3_act_jacobian_backward_block(X, p, gJ, gX, gp, n);
  }
  static void exp(const real* v, real* X) {  // eq 136-151
    const real* u = v;
    const real* w = v + 3;
    const real lam = v[6];
    const real t2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2], t = std::sqrt(t2);
    real R[9], V[9];
    poly_skew(1, trig1(t2, t), trig2(t2, t), w, R);
    v_matrix(w, lam, V);
    for (int i = 0; i < 3; ++i) {
      X[i * 4 + 0] = R[i * 3 + 0], X[i * 4 + 1] = R[i * 3 + 1], X[i * 4 + 2] = R[i * 3 + 2];
      X[i * 4 + 3] = V[i * 3 + 0] * u[0] + V[i * 3 + 1] * u[1] + V[i * 3 + 2] * u[2];
    }
    X[12] = 0, X[13] = 0, X[14] = 0, X[15] = std::exp(-lam);
  }
  static void log(const real* X, real* v) {
    const real R[9] = {X[0], X[1], X[2], X[4], X[5], X[6], X[8], X[9], X[10]};
    SO3::log(R, v + 3);
    const real lam = -std::log(X[15]);
    v[6] = lam;
    real V[9], Vi[9];
    v_matrix(v + 3, lam, V);
    inv3_scaled(V, Vi);
    const real tr[3] = {X[3], X[7], X[11]};
    matmul<3, 3, 1>(Vi, tr, v);
  }
  static void inv(const real* X, real* Y) {  // eq 132: [R^T, -s R^T t; 0, s]
    const real s = 1 / X[15];
    for (int i = 0; i < 3; ++i) {
      for (int j = 0; j < 3; ++j) Y[i * 4 + j] = X[j * 4 + i];
      Y[i * 4 + 3] = -s * (X[0 * 4 + i] * X[3] + X[1 * 4 + i] * X[7] + X[2 * 4 + i] * X[11]);
    }
    Y[12] = 0, Y[13] = 0, Y[14] = 0, Y[15] = s;
  }
  static void adjoint(const real* X, real* A) {  // eq 153: [[sR, s t_x R, -s t], [0, R, 0], [0, 0, 1]]
    const real s = 1 / X[15];
    const real R[9] = {X[0], X[1], X[2], X[4], X[5], X[6], X[8], X[9], X[10]};
    const real tv[3] = {X[3], X[7], X[11]};
    real T[9], TR[9];
    skew(tv, T);
    matmul<3, 3, 3>(T, R, TR);
    for (int i = 0; i < 49; ++i) A[i] = 0;
    for (int i = 0; i < 3; ++i) {
      for (int j = 0; j < 3; ++j) {
        A[i * 7 + j] = s * R[i * 3 + j];
        A[i * 7 + j + 3] = s * TR[i * 3 + j];
        A[(i + 3) * 7 + j + 3] = R[i * 3 + j];
      }
      A[i * 7 + 6] = -s * tv[i];
    }
    A[48] = 1;
  }
  static void jl(const real* v, real* J) { jl_closed(v, J); }

  // ---- exp and log backward per element (the block functions' formulas, for the lanes the blocks
  // leave to the scalar coefficients): Sim3JlCoeffs at n = -v, then sim3_jr_transpose_apply /
  // sim3_jr_inv_transpose_apply (above)
  static Sim3JlCoeffs jl_coeffs_at_negative(const real* v) {
    const real* w = v + 3;
    const real t2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2], t = std::sqrt(t2), ln = -v[6];
    const SimCoeffsD k = sim_coeffs_d(t2, t, ln);
    const RotCoeffs r = rot_coeffs(t2);
    return {std::exp(ln), std::exp(-ln), k.F1, k.W1, k.W2, k.W3, k.F1l, k.W2l, k.W3l, k.W2t, k.W3t,
            r.B, r.C, vinv_coeff(t2, t)};
  }
  // gv = jr(v)^T gamma, gamma_i = <G_i, X^T gX> (Generic::exp_backward)
  static void exp_backward(const real* v, const real* X, const real* gX, real* gv) {
    real M[16];
    matmul_tn<4, 4, 4>(X, gX, M);
    const Sim3Tangent gam{{M[3], M[7], M[11]}, {M[9] - M[6], M[2] - M[8], M[4] - M[1]}, -M[15]};
    const Sim3Tangent o = sim3_jr_transpose_apply(jl_coeffs_at_negative(v), V3{v[0], v[1], v[2]},
                                                  V3{v[3], v[4], v[5]}, gam);
    gv[0] = o.u.x, gv[1] = o.u.y, gv[2] = o.u.z, gv[3] = o.w.x, gv[4] = o.w.y, gv[5] = o.w.z, gv[6] = o.l;
  }
  // gX = X^-T vee_star(y), y = jr_inv(v)^T gv (Generic::log_backward; sim3_log_grad)
  static void log_backward(const real* X, const real* v, const real* gv, real* gX) {
    const Sim3Tangent y =
        sim3_jr_inv_transpose_apply(jl_coeffs_at_negative(v), V3{v[0], v[1], v[2]}, V3{v[3], v[4], v[5]},
                                    Sim3Tangent{{gv[0], gv[1], gv[2]}, {gv[3], gv[4], gv[5]}, gv[6]});
    const Sim3LogGrad o = sim3_log_grad(V3{X[0], X[1], X[2]}, V3{X[4], X[5], X[6]}, V3{X[8], X[9], X[10]},
                                        V3{X[3], X[7], X[11]}, X[15], y.u, y.w, y.l);
    gX[0] = o.r0.x, gX[1] = o.r0.y, gX[2] = o.r0.z, gX[3] = o.c0;
    gX[4] = o.r1.x, gX[5] = o.r1.y, gX[6] = o.r1.z, gX[7] = o.c1;
    gX[8] = o.r2.x, gX[9] = o.r2.y, gX[10] = o.r2.z, gX[11] = o.c2;
    gX[12] = o.b.x, gX[13] = o.b.y, gX[14] = o.b.z, gX[15] = o.b3;
  }

  // ---- jl in closed form. From the definition exp(v + d) ~ exp(jl d) exp(v) with
  // X = [R t; 0 1/s], t = V(w, lambda) u, s = e^lambda (eq 136-151):
  //   exp(v + d) X^-1 = [R' R^T, s (t' - R' R^T t); 0, s/s'], so reading off the tangent
  //   jl = [[s V, s (d(V u)/dw + t_x J_so3(w)), s (dV/dlambda) u], [0, J_so3(w), 0], [0, 0, 1]]
  // (J_so3 the SO(3) left Jacobian, eq 122). With V = F_1 I + W_2 w_x + W_3 w_x^2:
  //   d(V u)/dw = -W_2 u_x + W_3 ((w.u) I + w u^T - 2 u w^T)
  //               + 2 (W_2' (w x u) + W_3' (w x (w x u))) w^T        (' = d/d(theta^2)),
  //   (dV/dlambda) u = F_1,l u + W_2,l (w x u) + W_3,l (w x (w x u)).
  // The eight coefficients come from sim_coeffs_d (series below theta^2 = 1, closed form
  // above), finite and cancellation-free for every (theta, lambda): no 0/0 at the identity
  // and no band limit (lambda of any size).
  static void jl_blocks(const real* v, real* A, real* B, real* c, real* Jr) {
    const real* u = v;
    const real* w = v + 3;
    const real lam = v[6];
    const real t2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2], t = std::sqrt(t2);
    const SimCoeffsD k = sim_coeffs_d(t2, t, lam);
    const real s = std::exp(lam);
    real wu[3], wwu[3], tv[3];
    cross(w, u, wu);
    cross(w, wu, wwu);
    for (int i = 0; i < 3; ++i) {
      tv[i] = k.F1 * u[i] + k.W2 * wu[i] + k.W3 * wwu[i];
      c[i] = s * (k.F1l * u[i] + k.W2l * wu[i] + k.W3l * wwu[i]);
    }
    poly_skew(s * k.F1, s * k.W2, s * k.W3, w, A);
    const RotCoeffs r = rot_coeffs(t2);
    poly_skew(1, r.B, r.C, w, Jr);
    real T[9], TJ[9], U[9];
    skew(tv, T);
    matmul<3, 3, 3>(T, Jr, TJ);
    skew(u, U);
    const real wdu = w[0] * u[0] + w[1] * u[1] + w[2] * u[2];
    real g[3];  // 2 (W_2' (w x u) + W_3' (w x (w x u)))
    for (int i = 0; i < 3; ++i) g[i] = 2 * (k.W2t * wu[i] + k.W3t * wwu[i]);
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) {
        const real D = -k.W2 * U[i * 3 + j] +
                       k.W3 * ((i == j ? wdu : 0) + w[i] * u[j] - 2 * u[i] * w[j]) + g[i] * w[j];
        B[i * 3 + j] = s * (D + TJ[i * 3 + j]);
      }
  }

  static void jl_closed(const real* v, real* J) {
    real A[9], B[9], c[3], Jr[9];
    jl_blocks(v, A, B, c, Jr);
    for (int i = 0; i < 49; ++i) J[i] = 0;
    for (int i = 0; i < 3; ++i) {
      for (int j = 0; j < 3; ++j) {
        J[i * 7 + j] = A[i * 3 + j];
        J[i * 7 + j + 3] = B[i * 3 + j];
        J[(i + 3) * 7 + j + 3] = Jr[i * 3 + j];
      }
      J[i * 7 + 6] = c[i];
    }
    J[48] = 1;
  }

  // jl^-1 = [[A^-1, -A^-1 B Jr^-1, -A^-1 c], [0, Jr^-1, 0], [0, 0, 1]], A^-1 = V^-1 / s
  // (v_matrix_inv): finite up to the pole of V^-1 and Jr^-1.
  static void jl_inv_closed(const real* v, real* J) {
    real A[9], B[9], c[3], Jr[9];
    jl_blocks(v, A, B, c, Jr);
    real Ai[9], Ji[9], T[9], X[9], y[3];
    v_matrix_inv(v + 3, v[6], Ai);
    const real s_inv = std::exp(-v[6]);
    for (int i = 0; i < 9; ++i) Ai[i] *= s_inv;
    SO3::jl_inv(v + 3, Ji);
    matmul<3, 3, 3>(Ai, B, T);
    matmul<3, 3, 3>(T, Ji, X);
    matmul<3, 3, 1>(Ai, c, y);
    for (int i = 0; i < 49; ++i) J[i] = 0;
    for (int i = 0; i < 3; ++i) {
      for (int j = 0; j < 3; ++j) {
        J[i * 7 + j] = Ai[i * 3 + j];
        J[i * 7 + j + 3] = -X[i * 3 + j];
        J[(i + 3) * 7 + j + 3] = Ji[i * 3 + j];
      }
      J[i * 7 + 6] = -y[i];
    }
    J[48] = 1;
  }
  static void jl_inv(const real* v, real* J) { jl_inv_closed(v, J); }
};

}  // namespace torchlie
