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
