// The block functions' batched loops: the groups' whole-element block functions
// (groups/<group>/*_blocks.cpp: kCoeffBlock elements at a time, float and double) over the batch
// split across the threads, and the float16 / bfloat16 loops of the rotation groups, which compute
// the coefficients of kCoeffBlock elements at once and finish each element with the group's
// scalar formula.
#pragma once
#include <ATen/core/Tensor.h>
#include <ATen/Parallel.h>

#include <limits>
#include <type_traits>

#include "batch/loop.h"
#include "core/series.h"
#include "groups/so3/so3.h"

namespace torchlie {

// What a group provides beyond its per-element formulas, asked one way (these concepts):
// whole-element block functions for float and double (groups/<group>/*_blocks.cpp) ...
template <class G>
concept HasExpBlock = requires(const double* a, double* b) { G::template exp_block<double>(a, b, 1); };
template <class G>
concept HasLogBlock = requires(const double* a, double* b) { G::template log_block<double>(a, b, 1); };
template <class G>
concept HasExpBackwardBlock =
    requires(const double* a, double* b) { G::template exp_backward_block<double>(a, a, a, b, 1); };
template <class G>
concept HasLogBackwardBlock =
    requires(const double* a, double* b) { G::template log_backward_block<double>(a, a, a, b, 1); };
// ... the rotation groups' finishing formulas, which take the rotation coefficients of a whole
// block at once (the float16 / bfloat16 loops below) ...
template <class G>
concept HasCoeffBlockedExp = requires { G::kRotOffset; };
template <class G>
concept HasCoeffBlockedExpBackward = requires { &G::exp_backward_with_coeffs; };
template <class G>
concept HasCoeffBlockedLog = requires { &G::log_from_rotation; };
template <class G>
concept HasCoeffBlockedLogBackward = requires { &G::log_backward_with_coeffs; };
// ... and per-element closed forms of a backward (otherwise Generic<G>'s formula from the generators)
template <class G>
concept HasExpBackward = requires(const real* a, real* o) { G::exp_backward(a, a, a, o); };
template <class G>
concept HasLogBackward = requires(const real* a, real* o) { G::log_backward(a, a, a, o); };

// The block functions run over the batch split across the threads: f(first element, count).
template <class F>
void for_each_block(int64_t B, int64_t grain, F f) {
  at::parallel_for(0, B, grain, [&](int64_t b0, int64_t b1) {
    for (int64_t s = b0; s < b1; s += kCoeffBlock) f(s, static_cast<int>(std::min<int64_t>(kCoeffBlock, b1 - s)));
  });
}
inline bool float_or_double(const at::Tensor& t) {
  return t.scalar_type() == at::kDouble || t.scalar_type() == at::kFloat;
}

// (float16 / bfloat16) exp of the rotation groups (SO3, SE3: G::kRotOffset, G::exp_with_coeffs) in blocks: the
// coefficients A, B, C of kCoeffBlock elements come from one vectorised rot_coeffs_block call
// (groups/so3/so3.h), the rest of each element (Rodrigues, V u) is a few dozen multiply-adds.

template <class G, class T>
void exp_blocked(const T* v, T* X, int64_t B, int64_t grain) {
  constexpr int K = G::K, NN = G::N * G::N, W0 = G::kRotOffset;
  at::parallel_for(0, B, grain, [&](int64_t b0, int64_t b1) {
    real t2[kCoeffBlock], A[kCoeffBlock], Bc[kCoeffBlock], Cc[kCoeffBlock];
    for (int64_t s = b0; s < b1; s += kCoeffBlock) {
      const int n = static_cast<int>(std::min<int64_t>(kCoeffBlock, b1 - s));
      const T* vb = v + s * K;
      for (int l = 0; l < n; ++l) {
        real w[3];
        for (int a = 0; a < 3; ++a) {
          if constexpr (std::is_same_v<T, real>)
            w[a] = vb[l * K + W0 + a];
          else
            w[a] = static_cast<real>(static_cast<float>(vb[l * K + W0 + a]));
        }
        t2[l] = w[0] * w[0] + w[1] * w[1] + w[2] * w[2];
      }
      rot_coeffs_block(t2, A, Bc, Cc, n);
      for (int l = 0; l < n; ++l) {
        real ve[K], Xb[NN];
        for (int k = 0; k < K; ++k) {
          if constexpr (std::is_same_v<T, real>)
            ve[k] = vb[l * K + k];
          else
            ve[k] = static_cast<real>(static_cast<float>(vb[l * K + k]));
        }
        const bool nonfinite = has_nonfinite(ve, K);
        real* out = Xb;
        if constexpr (std::is_same_v<T, real>) out = X + (s + l) * NN;
        G::exp_with_coeffs(ve, out, RotCoeffs{A[l], Bc[l], Cc[l], 0, 0});
        if (nonfinite)
          for (int e = 0; e < NN; ++e) out[e] = std::numeric_limits<real>::quiet_NaN();
        if constexpr (!std::is_same_v<T, real>)
          for (int e = 0; e < NN; ++e) X[(s + l) * NN + e] = static_cast<T>(static_cast<float>(Xb[e]));
      }
    }
  });
}

// exp_backward of SE3 in blocks, the same way (its J and Q need A..E of each element).

// whole-element block backward functions (exp: SO3, SE3, SL3, Aff2; log: SO3, SE3)


template <class G, class T>
void exp_backward_blocked(const T* v, const T* X, const T* g, T* gv, int64_t B, int64_t grain) {
  constexpr int K = G::K, NN = G::N * G::N, W0 = G::kRotOffset;
  at::parallel_for(0, B, grain, [&](int64_t b0, int64_t b1) {
    real t2[kCoeffBlock], A[kCoeffBlock], Bc[kCoeffBlock], Cc[kCoeffBlock], Dc[kCoeffBlock], Ec[kCoeffBlock];
    for (int64_t s = b0; s < b1; s += kCoeffBlock) {
      const int n = static_cast<int>(std::min<int64_t>(kCoeffBlock, b1 - s));
      for (int l = 0; l < n; ++l) {
        real w[3];
        for (int a = 0; a < 3; ++a) {
          if constexpr (std::is_same_v<T, real>)
            w[a] = v[(s + l) * K + W0 + a];
          else
            w[a] = static_cast<real>(static_cast<float>(v[(s + l) * K + W0 + a]));
        }
        t2[l] = w[0] * w[0] + w[1] * w[1] + w[2] * w[2];
      }
      rot_coeffs_block5(t2, A, Bc, Cc, Dc, Ec, n);
      for (int l = 0; l < n; ++l) {
        const int64_t b = s + l;
        real vb[K], Xb[NN], gb[NN], ob[K];
        const real *vp = vb, *Xp = Xb, *gp = gb;
        real* op = ob;
        if constexpr (std::is_same_v<T, real>) {
          vp = v + b * K, Xp = X + b * NN, gp = g + b * NN, op = gv + b * K;
        } else {
          for (int e = 0; e < K; ++e) vb[e] = static_cast<real>(static_cast<float>(v[b * K + e]));
          for (int e = 0; e < NN; ++e) Xb[e] = static_cast<real>(static_cast<float>(X[b * NN + e]));
          for (int e = 0; e < NN; ++e) gb[e] = static_cast<real>(static_cast<float>(g[b * NN + e]));
        }
        const bool nonfinite = has_nonfinite(vp, K) || has_nonfinite(Xp, NN) || has_nonfinite(gp, NN);
        G::exp_backward_with_coeffs(vp, Xp, gp, op, RotCoeffs{A[l], Bc[l], Cc[l], Dc[l], Ec[l]});
        if (nonfinite)
          for (int e = 0; e < K; ++e) op[e] = std::numeric_limits<real>::quiet_NaN();
        if constexpr (!std::is_same_v<T, real>)
          for (int e = 0; e < K; ++e) gv[b * K + e] = static_cast<T>(static_cast<float>(ob[e]));
      }
    }
  });
}

// log of the rotation groups in blocks: the rotation logarithm (and V^-1's coefficient) of
// kCoeffBlock elements from one vectorised so3_log_block call, then G::log_from_rotation.


template <class G, class T>
void log_blocked(const T* X, T* v, int64_t B, int64_t grain) {
  constexpr int K = G::K, N = G::N, NN = N * N;
  at::parallel_for(0, B, grain, [&](int64_t b0, int64_t b1) {
    real R[9][kCoeffBlock], w[3][kCoeffBlock], th[kCoeffBlock], vi[kCoeffBlock];
    for (int64_t s = b0; s < b1; s += kCoeffBlock) {
      const int n = static_cast<int>(std::min<int64_t>(kCoeffBlock, b1 - s));
      for (int l = 0; l < n; ++l)
        for (int i = 0; i < 9; ++i) {
          if constexpr (std::is_same_v<T, real>)
            R[i][l] = X[(s + l) * NN + (i / 3) * N + i % 3];
          else
            R[i][l] = static_cast<real>(static_cast<float>(X[(s + l) * NN + (i / 3) * N + i % 3]));
        }
      so3_log_block(R, w, th, vi, n);
      for (int l = 0; l < n; ++l) {
        const int64_t b = s + l;
        real Xb[NN], ob[K];
        const real* Xp = Xb;
        real* op = ob;
        if constexpr (std::is_same_v<T, real>) {
          Xp = X + b * NN, op = v + b * K;
        } else {
          for (int e = 0; e < NN; ++e) Xb[e] = static_cast<real>(static_cast<float>(X[b * NN + e]));
        }
        const bool nonfinite = has_nonfinite(Xp, NN);
        const real we[3] = {w[0][l], w[1][l], w[2][l]};
        G::log_from_rotation(Xp, we, vi[l], op);
        if (nonfinite)
          for (int e = 0; e < K; ++e) op[e] = std::numeric_limits<real>::quiet_NaN();
        if constexpr (!std::is_same_v<T, real>)
          for (int e = 0; e < K; ++e) v[b * K + e] = static_cast<T>(static_cast<float>(ob[e]));
      }
    }
  });
}

// log_backward of SE3 in blocks (coefficients A..E and vinv of w = log(X)'s rotation part).

template <class G, class T>
void log_backward_blocked(const T* X, const T* v, const T* g, T* gX, int64_t B, int64_t grain) {
  constexpr int K = G::K, NN = G::N * G::N, W0 = G::kRotOffset;
  at::parallel_for(0, B, grain, [&](int64_t b0, int64_t b1) {
    real t2[kCoeffBlock], A[kCoeffBlock], Bc[kCoeffBlock], Cc[kCoeffBlock], Dc[kCoeffBlock], Ec[kCoeffBlock],
        Vc[kCoeffBlock];
    for (int64_t s = b0; s < b1; s += kCoeffBlock) {
      const int n = static_cast<int>(std::min<int64_t>(kCoeffBlock, b1 - s));
      for (int l = 0; l < n; ++l) {
        real w[3];
        for (int a = 0; a < 3; ++a) {
          if constexpr (std::is_same_v<T, real>)
            w[a] = v[(s + l) * K + W0 + a];
          else
            w[a] = static_cast<real>(static_cast<float>(v[(s + l) * K + W0 + a]));
        }
        t2[l] = w[0] * w[0] + w[1] * w[1] + w[2] * w[2];
      }
      rot_coeffs_block6(t2, A, Bc, Cc, Dc, Ec, Vc, n);
      for (int l = 0; l < n; ++l) {
        const int64_t b = s + l;
        real Xb[NN], vb[K], gb[K], ob[NN];
        const real *Xp = Xb, *vp = vb, *gp = gb;
        real* op = ob;
        if constexpr (std::is_same_v<T, real>) {
          Xp = X + b * NN, vp = v + b * K, gp = g + b * K, op = gX + b * NN;
        } else {
          for (int e = 0; e < NN; ++e) Xb[e] = static_cast<real>(static_cast<float>(X[b * NN + e]));
          for (int e = 0; e < K; ++e) vb[e] = static_cast<real>(static_cast<float>(v[b * K + e]));
          for (int e = 0; e < K; ++e) gb[e] = static_cast<real>(static_cast<float>(g[b * K + e]));
        }
        const bool nonfinite = has_nonfinite(Xp, NN) || has_nonfinite(vp, K) || has_nonfinite(gp, K);
        G::log_backward_with_coeffs(Xp, vp, gp, op, RotCoeffs{A[l], Bc[l], Cc[l], Dc[l], Ec[l]}, Vc[l]);
        if (nonfinite)
          for (int e = 0; e < NN; ++e) op[e] = std::numeric_limits<real>::quiet_NaN();
        if constexpr (!std::is_same_v<T, real>)
          for (int e = 0; e < NN; ++e) gX[b * NN + e] = static_cast<T>(static_cast<float>(ob[e]));
      }
    }
  });
}

}  // namespace torchlie
