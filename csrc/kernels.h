// The batched loops: written once per operation, templated on the group.
//
// Each op validates its inputs (ValueError for shapes, TypeError for dtypes), broadcasts the
// leading (batch) dimensions of its operands without materialising copies, and runs one
// at::parallel_for over the flattened batch. Every element is computed in double: float64
// operands in place, float32 ones widened into stack buffers a run of elements at a time and
// rounded back on store, float16 / bfloat16 through float32 tensors; no per-element
// allocation, data pointers only inside the loop. Outputs come from new_output (output_cache.h:
// large blocks are reused instead of page-faulted afresh on every call).
#pragma once
#include <cstring>

#include <ATen/ATen.h>
#include <ATen/Dispatch.h>
#include <ATen/ExpandUtils.h>
#include <ATen/Parallel.h>

#include <array>
#include <type_traits>
#include <sstream>
#include <string>
#include <vector>

#include "group_generic.h"
#include "output_cache.h"
#include "vec_math.h"

namespace torchlie {

constexpr int kMaxElem = 64;   // largest per-element operand: an 8 x 8 Jacobian
constexpr int kMaxBatchDims = 16;

inline std::string shape_str(at::IntArrayRef s) {
  std::ostringstream os;
  os << "(";
  for (size_t i = 0; i < s.size(); ++i) os << (i ? ", " : "") << s[i];
  if (s.size() == 1) os << ",";
  os << ")";
  return os.str();
}

inline void check_dtype(const char* g, const char* op, const at::Tensor& t, const char* what) {
  const auto st = t.scalar_type();
  TORCH_CHECK_TYPE(st == at::kFloat || st == at::kDouble || st == at::kHalf || st == at::kBFloat16, g, ".", op,
                   ": expected a floating-point ", what, " (float16, bfloat16, float32 or float64), got ", st);
}

inline void check_same_dtype(const char* g, const char* op, const at::Tensor& a, const at::Tensor& b) {
  TORCH_CHECK_TYPE(a.scalar_type() == b.scalar_type(), g, ".", op, ": arguments must have the same dtype, got ",
                   a.scalar_type(), " and ", b.scalar_type());
  TORCH_CHECK_VALUE(a.device() == b.device(), g, ".", op, ": arguments must be on the same device, got ", a.device(),
                    " and ", b.device());
}

template <class G>
void check_tangent(const char* op, const at::Tensor& v, const char* what = "tangent") {
  check_dtype(G::name, op, v, what);
  TORCH_CHECK_VALUE(v.dim() >= 1 && v.size(-1) == G::K, G::name, ".", op, ": expected a ", what, " of shape (..., ",
                    G::K, "), got ", shape_str(v.sizes()));
}

template <class G>
void check_matrix(const char* op, const at::Tensor& X, const char* what = "group element") {
  check_dtype(G::name, op, X, what);
  TORCH_CHECK_VALUE(X.dim() >= 2 && X.size(-1) == G::N && X.size(-2) == G::N, G::name, ".", op, ": expected a ", what,
                    " of shape (..., ", G::N, ", ", G::N, "), got ", shape_str(X.sizes()));
}

template <class G>
void check_square(const char* op, const at::Tensor& A, int n, const char* what) {
  check_dtype(G::name, op, A, what);
  TORCH_CHECK_VALUE(A.dim() >= 2 && A.size(-1) == n && A.size(-2) == n, G::name, ".", op, ": expected a ", what,
                    " of shape (..., ", n, ", ", n, "), got ", shape_str(A.sizes()));
}

template <class G>
int check_points(const char* op, const at::Tensor& p) {
  check_dtype(G::name, op, p, "point");
  const bool ok = p.dim() >= 1 && (p.size(-1) == G::D || p.size(-1) == G::N);
  if (G::D == G::N) {
    TORCH_CHECK_VALUE(ok, G::name, ".", op, ": expected points of shape (..., ", G::D, "), got ", shape_str(p.sizes()));
  } else {
    TORCH_CHECK_VALUE(ok, G::name, ".", op, ": expected Euclidean points of shape (..., ", G::D,
                      ") or homogeneous points of shape (..., ", G::N, "), got ", shape_str(p.sizes()));
  }
  return static_cast<int>(p.size(-1));
}

// batch shape = all but the trailing `trailing` dims
inline at::IntArrayRef batch_of(const at::Tensor& t, int trailing) { return t.sizes().slice(0, t.dim() - trailing); }

inline std::vector<int64_t> broadcast_batch(const char* g, const char* op, at::IntArrayRef a, at::IntArrayRef b,
                                            const at::Tensor& ta, const at::Tensor& tb) {
  const size_t n = std::max(a.size(), b.size());
  std::vector<int64_t> out(n);
  for (size_t i = 0; i < n; ++i) {
    const int64_t da = i < n - a.size() ? 1 : a[i - (n - a.size())];
    const int64_t db = i < n - b.size() ? 1 : b[i - (n - b.size())];
    TORCH_CHECK_VALUE(da == db || da == 1 || db == 1, g, ".", op, ": batch shapes do not broadcast: ",
                      shape_str(ta.sizes()), " and ", shape_str(tb.sizes()));
    out[i] = da == 1 ? db : da;
  }
  return out;
}

inline std::vector<int64_t> concat(at::IntArrayRef a, std::initializer_list<int64_t> b) {
  std::vector<int64_t> out(a.begin(), a.end());
  out.insert(out.end(), b.begin(), b.end());
  return out;
}

// How one operand is indexed from the flattened broadcast batch index.
struct Indexer {
  int64_t elem = 0;
  bool dense = true;
  int nd = 0;
  int64_t sizes[kMaxBatchDims] = {};
  int64_t strides[kMaxBatchDims] = {};

  Indexer() = default;
  // t must be contiguous; its batch dims are aligned to `batch` from the right (numpy rules).
  Indexer(const at::Tensor& t, int trailing, at::IntArrayRef batch) {
    elem = 1;
    for (int64_t i = t.dim() - trailing; i < t.dim(); ++i) elem *= t.size(i);
    const auto bs = batch_of(t, trailing);
    dense = bs.equals(batch);
    if (dense) return;
    TORCH_CHECK_VALUE(batch.size() <= kMaxBatchDims, "torchlie: at most ", kMaxBatchDims, " batch dimensions");
    nd = static_cast<int>(batch.size());
    int64_t stride = elem;
    for (int d = nd - 1; d >= 0; --d) {
      const int od = d - (nd - static_cast<int>(bs.size()));
      sizes[d] = batch[d];
      if (od < 0) {
        strides[d] = 0;
        continue;
      }
      strides[d] = bs[od] == 1 ? 0 : stride;
      stride *= bs[od];
    }
  }
  inline int64_t offset(int64_t b) const {
    if (dense) return b * elem;
    int64_t o = 0;
    for (int d = nd - 1; d >= 0; --d) {
      const int64_t i = b % sizes[d];
      b /= sizes[d];
      o += i * strides[d];
    }
    return o;
  }
};

inline int64_t numel_of(at::IntArrayRef batch) {
  int64_t n = 1;
  for (auto s : batch) n *= s;
  return n;
}

// Does x[0..n) hold a NaN or +-Inf? By the exponent bits (nonfinite_bits, vec_math.h; the former
// running sum of x * 0 was half the time of a 4 x 4 compose).
inline bool has_nonfinite(const real* x, int64_t n) {
  uint64_t acc = 0;
  for (int64_t e = 0; e < n; ++e) acc |= nonfinite_bits(x[e]);
  return (acc >> 63) != 0;
}

// A non-finite input element gives an all-NaN output element (never a finite answer such as
// q / inf = 0), and leaves the rest of the batch alone. The loops below run f over a run of
// elements first and test the run's inputs afterwards, as one contiguous pass per dense operand
// (a per-element test of runtime length cost more than a 4 x 4 compose: its loop set-up, the
// vector tail and the horizontal OR were paid for every element); only a run that holds a
// non-finite entry is tested element by element.
template <int NIN>
inline bool element_nonfinite(const real* const (&in)[NIN], const std::array<Indexer, NIN>& idx) {
  bool nonfinite = false;
  for (int i = 0; i < NIN; ++i) nonfinite |= has_nonfinite(in[i], idx[i].elem);
  return nonfinite;
}
template <int NOUT>
inline void fill_nan(real* const (&out)[NOUT], const std::array<int64_t, NOUT>& out_elem) {
  for (int j = 0; j < NOUT; ++j)
    for (int64_t e = 0; e < out_elem[j]; ++e) out[j][e] = std::numeric_limits<real>::quiet_NaN();
}

// Elements per run of the float64 loop: its inputs (at most 3 x 64 doubles an element) stay in L1
// between f and the non-finite test.
constexpr int kCheckRun = 32;

// f over the n elements of a run (point_at(l, in, out) sets element l's operand pointers), then
// the run's non-finite test run_nonfinite() and, only where it fires, the per-element test and
// NaN fill.
template <int NIN, int NOUT, class PointAt, class RunNonfinite, class F>
__attribute__((always_inline)) inline void run_elements(int64_t n, const std::array<Indexer, NIN>& idx,
                                                        const std::array<int64_t, NOUT>& out_elem,
                                                        const PointAt& point_at, const RunNonfinite& run_nonfinite,
                                                        F& f) {
  const real* in[NIN];
  real* out[NOUT];
  for (int64_t l = 0; l < n; ++l) {
    point_at(l, in, out);
    f(in, out);
  }
  if (!run_nonfinite()) return;
  for (int64_t l = 0; l < n; ++l) {
    point_at(l, in, out);
    if (element_nonfinite<NIN>(in, idx)) fill_nan<NOUT>(out, out_elem);
  }
}

// Elements per run of the widening loop (float32): the inputs of kWidenRun
// elements are widened to double in one pass and the outputs rounded back in one pass, so the
// conversions run as long vectorisable loops and an element's double outputs are not reloaded
// right after being stored (the per-element version was 2-3x slower than float64).
constexpr int kWidenRun = 8;

// The per-element loop over [b0, b1), compiled twice (below): for AVX2+FMA, so that the
// per-element functions inlined into it (matrix products, adjoints, the act and jacobian
// formulas) use 256-bit registers and fused multiply-adds, and for baseline x86-64; picked at
// run time like the block functions (vec_math.h). float64 operands are used in place, float32
// ones widened to double kWidenRun elements at a time.
template <class T, int NIN, int NOUT, class F>
__attribute__((always_inline)) inline void run_chunk(const std::array<Indexer, NIN>& idx,
                                                     const std::array<const void*, NIN>& ip,
                                                     const std::array<void*, NOUT>& op,
                                                     const std::array<int64_t, NOUT>& out_elem, int64_t b0, int64_t b1,
                                                     F& f) {
  if constexpr (std::is_same_v<T, real>) {
    for (int64_t s = b0; s < b1; s += kCheckRun) {
      const int64_t n = std::min<int64_t>(b1 - s, kCheckRun);
      const auto point_at = [&](int64_t l, const real* (&in)[NIN], real* (&out)[NOUT]) {
        for (int i = 0; i < NIN; ++i) in[i] = static_cast<const real*>(ip[i]) + idx[i].offset(s + l);
        for (int j = 0; j < NOUT; ++j) out[j] = static_cast<real*>(op[j]) + (s + l) * out_elem[j];
      };
      const auto run_nonfinite = [&] {
        bool nonfinite = false;
        for (int i = 0; i < NIN; ++i) {
          const real* x = static_cast<const real*>(ip[i]);
          if (idx[i].dense) {
            nonfinite |= has_nonfinite(x + s * idx[i].elem, n * idx[i].elem);
          } else {
            for (int64_t l = 0; l < n; ++l) nonfinite |= has_nonfinite(x + idx[i].offset(s + l), idx[i].elem);
          }
        }
        return nonfinite;
      };
      run_elements<NIN, NOUT>(n, idx, out_elem, point_at, run_nonfinite, f);
    }
  } else {
    static_assert(std::is_same_v<T, float>, "float16 / bfloat16 reach run_chunk as float32 (run_batched)");
    alignas(64) real inb[NIN][kWidenRun * kMaxElem];
    alignas(64) real outb[NOUT][kWidenRun * kMaxElem];
    for (int64_t b = b0; b < b1; b += kWidenRun) {
      const int64_t n = std::min<int64_t>(kWidenRun, b1 - b);
      for (int i = 0; i < NIN; ++i) {
        const T* src = static_cast<const T*>(ip[i]);
        const int64_t e = idx[i].elem;
        if (idx[i].dense) {
          src += b * e;
          for (int64_t k = 0; k < n * e; ++k) inb[i][k] = src[k];
        } else {
          for (int64_t l = 0; l < n; ++l) {
            const T* s = src + idx[i].offset(b + l);
            for (int64_t k = 0; k < e; ++k) inb[i][l * e + k] = s[k];
          }
        }
      }
      const auto point_at = [&](int64_t l, const real* (&in)[NIN], real* (&out)[NOUT]) {
        for (int i = 0; i < NIN; ++i) in[i] = inb[i] + l * idx[i].elem;
        for (int j = 0; j < NOUT; ++j) out[j] = outb[j] + l * out_elem[j];
      };
      const auto run_nonfinite = [&] {
        bool nonfinite = false;
        for (int i = 0; i < NIN; ++i) nonfinite |= has_nonfinite(inb[i], n * idx[i].elem);
        return nonfinite;
      };
      run_elements<NIN, NOUT>(n, idx, out_elem, point_at, run_nonfinite, f);
      for (int j = 0; j < NOUT; ++j) {
        T* dst = static_cast<T*>(op[j]) + b * out_elem[j];
        for (int64_t k = 0; k < n * out_elem[j]; ++k) dst[k] = static_cast<float>(outb[j][k]);
      }
    }
  }
}
// flatten: GCC inlines everything called in the chunk (the per-element formulas and their
// helpers) whatever its translation-unit growth limits say; without it, how much of f64's loop
// was inlined depended on how large the other dtypes' instances in the same file were.
#if TORCHLIE_X86
template <class T, int NIN, int NOUT, class F>
__attribute__((target("avx2,fma"), noinline, flatten)) void run_chunk_avx2(const std::array<Indexer, NIN>& idx,
                                                                  const std::array<const void*, NIN>& ip,
                                                                  const std::array<void*, NOUT>& op,
                                                                  const std::array<int64_t, NOUT>& out_elem,
                                                                  int64_t b0, int64_t b1, F& f) {
  run_chunk<T, NIN, NOUT>(idx, ip, op, out_elem, b0, b1, f);
}
#endif
template <class T, int NIN, int NOUT, class F>
__attribute__((noinline, flatten)) void run_chunk_base(const std::array<Indexer, NIN>& idx,
                                                      const std::array<const void*, NIN>& ip,
                                                      const std::array<void*, NOUT>& op,
                                                      const std::array<int64_t, NOUT>& out_elem, int64_t b0,
                                                      int64_t b1, F& f) {
  run_chunk<T, NIN, NOUT>(idx, ip, op, out_elem, b0, b1, f);
}

// Run f(in, out) over the broadcast batch: in[i] / out[j] point to the operand's trailing
// elements as doubles. Inputs must be contiguous (their batch dims may be broadcast) and of one
// dtype; outputs are fresh contiguous tensors of shape batch + trailing. For float64 the
// pointers go straight into the tensors (no copies); float32 is widened into stack buffers
// and rounded back on store.
template <class T, int NIN, int NOUT, class F>
void run_typed(const std::array<Indexer, NIN>& idx, const std::array<const void*, NIN>& ip,
               const std::array<void*, NOUT>& op, const std::array<int64_t, NOUT>& out_elem, int64_t B,
               int64_t grain, F& f) {
#if TORCHLIE_X86
  const bool avx2 = cpu_has_avx2_fma();
#endif
  at::parallel_for(0, B, grain, [&](int64_t b0, int64_t b1) {
#if TORCHLIE_X86
    if (avx2) return run_chunk_avx2<T, NIN, NOUT>(idx, ip, op, out_elem, b0, b1, f);
#endif
    run_chunk_base<T, NIN, NOUT>(idx, ip, op, out_elem, b0, b1, f);
  });
}

template <int NIN, int NOUT, class F>
void run_batched(const char* name, const std::array<at::Tensor, NIN>& ins, const std::array<int, NIN>& in_trailing,
                 at::IntArrayRef batch, std::array<at::Tensor, NOUT>& outs, int64_t grain, F f) {
  const int64_t B = numel_of(batch);
  if (B == 0) return;
  const auto dtype = ins[0].scalar_type();
  if (dtype != at::kDouble && dtype != at::kFloat) {
    // float16 / bfloat16: through float32 tensors (exact widening; the float32 loop rounds the
    // double results to float and copy_ rounds those to the dtype, the rounding the loop did
    // per element before), so the per-element loop is compiled for two dtypes, not four
    std::array<at::Tensor, NIN> fin;
    std::array<at::Tensor, NOUT> fout;
    for (int i = 0; i < NIN; ++i) fin[i] = ins[i].to(at::kFloat);
    for (int j = 0; j < NOUT; ++j) fout[j] = new_output(outs[j].sizes(), outs[j].options().dtype(at::kFloat));
    run_batched<NIN, NOUT>(name, fin, in_trailing, batch, fout, grain, f);
    for (int j = 0; j < NOUT; ++j) outs[j].copy_(fout[j]);
    return;
  }
  std::array<Indexer, NIN> idx;
  for (int i = 0; i < NIN; ++i) idx[i] = Indexer(ins[i], in_trailing[i], batch);
  std::array<int64_t, NOUT> out_elem;
  for (int j = 0; j < NOUT; ++j) out_elem[j] = outs[j].numel() / B;
  std::array<const void*, NIN> ip;
  std::array<void*, NOUT> op;
  for (int i = 0; i < NIN; ++i) ip[i] = ins[i].const_data_ptr();
  for (int j = 0; j < NOUT; ++j) op[j] = outs[j].mutable_data_ptr();
  if (dtype == at::kDouble)
    run_typed<double, NIN, NOUT>(idx, ip, op, out_elem, B, grain, f);
  else
    run_typed<float, NIN, NOUT>(idx, ip, op, out_elem, B, grain, f);
}

// grain sizes: elements per task, so that a task is tens of microseconds
constexpr int64_t kGrainLight = 2048;
constexpr int64_t kGrainHeavy = 64;

// The block functions (vec_math.h: whole elements, float and double, kCoeffBlock at a time) run
// over the batch split across the threads: f(first element, count). Groups that have them
// (SO3, SE3: exp, exp/log backward; SE3: log; SL3, Aff2: exp) declare G::exp_block etc.; the
// loops below serve float16/bfloat16 for SO3/SE3.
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
// (vec_math.h), the rest of each element (Rodrigues, V u) is a few dozen multiply-adds.
template <class G, class = void>
struct has_blocked_exp : std::false_type {};
template <class G>
struct has_blocked_exp<G, std::void_t<decltype(G::kRotOffset)>> : std::true_type {};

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
        real nonfinite = 0;
        for (int k = 0; k < K; ++k) {
          if constexpr (std::is_same_v<T, real>)
            ve[k] = vb[l * K + k];
          else
            ve[k] = static_cast<real>(static_cast<float>(vb[l * K + k]));
          nonfinite += ve[k] * 0;
        }
        real* out = Xb;
        if constexpr (std::is_same_v<T, real>) out = X + (s + l) * NN;
        G::exp_with_coeffs(ve, out, RotCoeffs{A[l], Bc[l], Cc[l], 0, 0});
        if (nonfinite != 0 || nonfinite != nonfinite)
          for (int e = 0; e < NN; ++e) out[e] = std::numeric_limits<real>::quiet_NaN();
        if constexpr (!std::is_same_v<T, real>)
          for (int e = 0; e < NN; ++e) X[(s + l) * NN + e] = static_cast<T>(static_cast<float>(Xb[e]));
      }
    }
  });
}

// exp_backward of SE3 in blocks, the same way (its J and Q need A..E of each element).
// a whole-element block exp (SO2, SE2, SO3, SE3: vec_math.cpp; SL3, Aff2: vec_expm3.cpp)
template <class G, class = void>
struct has_exp_block : std::false_type {};
template <class G>
struct has_exp_block<G, std::void_t<decltype(&G::template exp_block<double>)>> : std::true_type {};

// whole-element block backward functions (exp: SO3, SE3, SL3, Aff2; log: SO3, SE3)
template <class G, class = void>
struct has_exp_backward_block : std::false_type {};
template <class G>
struct has_exp_backward_block<G, std::void_t<decltype(&G::template exp_backward_block<double>)>> : std::true_type {};
template <class G, class = void>
struct has_log_backward_block : std::false_type {};
template <class G>
struct has_log_backward_block<G, std::void_t<decltype(&G::template log_backward_block<double>)>> : std::true_type {};

template <class G, class = void>
struct has_blocked_exp_backward : std::false_type {};
template <class G>
struct has_blocked_exp_backward<G, std::void_t<decltype(&G::exp_backward_with_coeffs)>> : std::true_type {};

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
        real nonfinite = 0;
        if constexpr (std::is_same_v<T, real>) {
          vp = v + b * K, Xp = X + b * NN, gp = g + b * NN, op = gv + b * K;
        } else {
          for (int e = 0; e < K; ++e) vb[e] = static_cast<real>(static_cast<float>(v[b * K + e]));
          for (int e = 0; e < NN; ++e) Xb[e] = static_cast<real>(static_cast<float>(X[b * NN + e]));
          for (int e = 0; e < NN; ++e) gb[e] = static_cast<real>(static_cast<float>(g[b * NN + e]));
        }
        for (int e = 0; e < K; ++e) nonfinite += vp[e] * 0;
        for (int e = 0; e < NN; ++e) nonfinite += Xp[e] * 0 + gp[e] * 0;
        G::exp_backward_with_coeffs(vp, Xp, gp, op, RotCoeffs{A[l], Bc[l], Cc[l], Dc[l], Ec[l]});
        if (nonfinite != 0 || nonfinite != nonfinite)
          for (int e = 0; e < K; ++e) op[e] = std::numeric_limits<real>::quiet_NaN();
        if constexpr (!std::is_same_v<T, real>)
          for (int e = 0; e < K; ++e) gv[b * K + e] = static_cast<T>(static_cast<float>(ob[e]));
      }
    }
  });
}

// log of the rotation groups in blocks: the rotation logarithm (and V^-1's coefficient) of
// kCoeffBlock elements from one vectorised so3_log_block call, then G::log_from_rotation.
template <class G, class = void>
struct has_blocked_log : std::false_type {};
template <class G>
struct has_blocked_log<G, std::void_t<decltype(&G::log_from_rotation)>> : std::true_type {};

template <class G, class = void>
struct has_log_block : std::false_type {};
template <class G>
struct has_log_block<G, std::void_t<decltype(&G::template log_block<double>)>> : std::true_type {};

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
        real nonfinite = 0;
        for (int e = 0; e < NN; ++e) nonfinite += Xp[e] * 0;
        const real we[3] = {w[0][l], w[1][l], w[2][l]};
        G::log_from_rotation(Xp, we, vi[l], op);
        if (nonfinite != 0 || nonfinite != nonfinite)
          for (int e = 0; e < K; ++e) op[e] = std::numeric_limits<real>::quiet_NaN();
        if constexpr (!std::is_same_v<T, real>)
          for (int e = 0; e < K; ++e) v[b * K + e] = static_cast<T>(static_cast<float>(ob[e]));
      }
    }
  });
}

// log_backward of SE3 in blocks (coefficients A..E and vinv of w = log(X)'s rotation part).
template <class G, class = void>
struct has_blocked_log_backward : std::false_type {};
template <class G>
struct has_blocked_log_backward<G, std::void_t<decltype(&G::log_backward_with_coeffs)>> : std::true_type {};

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
        real nonfinite = 0;
        for (int e = 0; e < NN; ++e) nonfinite += Xp[e] * 0;
        for (int e = 0; e < K; ++e) nonfinite += vp[e] * 0 + gp[e] * 0;
        G::log_backward_with_coeffs(Xp, vp, gp, op, RotCoeffs{A[l], Bc[l], Cc[l], Dc[l], Ec[l]}, Vc[l]);
        if (nonfinite != 0 || nonfinite != nonfinite)
          for (int e = 0; e < NN; ++e) op[e] = std::numeric_limits<real>::quiet_NaN();
        if constexpr (!std::is_same_v<T, real>)
          for (int e = 0; e < NN; ++e) gX[b * NN + e] = static_cast<T>(static_cast<float>(ob[e]));
      }
    }
  });
}

// ============================================================== the operations
template <class G>
struct Ops {
  using Gen = Generic<G>;
  static constexpr int K = G::K, N = G::N;
  // elements per parallel chunk for the exp / exp_backward block functions: the 3 x 3 Taylor
  // exponential of SL3 / Aff2 is worth splitting into smaller chunks than the rotation groups' exp
  static constexpr int64_t kExpBlockGrain = has_blocked_exp<G>::value || K <= 3 ? kGrainLight : kGrainHeavy * 4;

  static at::Tensor exp(const at::Tensor& v_) {
    check_tangent<G>("exp", v_);
    const auto v = v_.contiguous();
    const auto batch = batch_of(v, 1);
    std::array<at::Tensor, 1> out{new_output(concat(batch, {N, N}), v.options())};
    if constexpr (has_exp_block<G>::value) {  // SO2, SE2, SO3, SE3, SL3, Aff2
      const int64_t B = numel_of(batch);
      if (B == 0) return out[0];
      // SO2, SE2, SL3 / Aff2 float16 / bfloat16 through float (exact widening; double -> float -> half on the
      // way out is the rounding every kernel uses for them), so every dtype runs the same
      // arithmetic -- also where the exponential overflows and inf or NaN depends on the order of
      // operations. (SO3 / SE3 float16 / bfloat16: exp_blocked below.)
      const bool via_float = !float_or_double(v) && !has_blocked_exp<G>::value;
      if (float_or_double(v) || via_float) {
        const at::Tensor vv = via_float ? v.to(at::kFloat) : v;
        at::Tensor Xo = via_float ? new_output(concat(batch, {N, N}), vv.options()) : out[0];
        AT_DISPATCH_FLOATING_TYPES(vv.scalar_type(), "exp", [&] {
          const scalar_t* vp = vv.const_data_ptr<scalar_t>();
          scalar_t* Xp = Xo.mutable_data_ptr<scalar_t>();
          for_each_block(B, kExpBlockGrain, [&](int64_t s, int n) { G::exp_block(vp + s * K, Xp + s * N * N, n); });
        });
        if (via_float) out[0].copy_(Xo);
        return out[0];
      }
    }
    if constexpr (has_blocked_exp<G>::value) {
      const int64_t B = numel_of(batch);
      AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, v.scalar_type(), "exp", [&] {
        exp_blocked<G, scalar_t>(v.const_data_ptr<scalar_t>(), out[0].mutable_data_ptr<scalar_t>(), B,
                                 kGrainLight);
      });
      return out[0];
    }
    run_batched<1, 1>("exp", {v}, {1}, batch, out, kGrainLight,
                      [](const real* const* in, real* const* o) { G::exp(in[0], o[0]); });
    return out[0];
  }

  static at::Tensor exp_backward(const at::Tensor& v_, const at::Tensor& X_, const at::Tensor& g_) {
    check_tangent<G>("exp_backward", v_);
    check_matrix<G>("exp_backward", X_);
    check_matrix<G>("exp_backward", g_, "gradient");
    const auto v = v_.contiguous(), X = X_.contiguous(), g = g_.to(v.scalar_type()).contiguous();
    const auto batch = batch_of(v, 1);
    TORCH_CHECK_VALUE(batch_of(X, 2).equals(batch) && batch_of(g, 2).equals(batch), G::name,
                      ".exp_backward: batch shapes differ");
    std::array<at::Tensor, 1> out{new_output(concat(batch, {K}), v.options())};
    if constexpr (has_exp_backward_block<G>::value) {  // SO3, SE3, SL3, Aff2
      const int64_t B = numel_of(batch);
      if (B == 0) return out[0];
      if constexpr (has_blocked_exp_backward<G>::value) check_same_dtype(G::name, "exp_backward", v, X);
      // SL3 / Aff2 float16 / bfloat16 through float, as in exp
      const bool via_float = !float_or_double(v) && !has_blocked_exp<G>::value;
      if (v.scalar_type() == X.scalar_type() && (float_or_double(v) || via_float)) {
        const at::Tensor vv = via_float ? v.to(at::kFloat) : v, Xv = via_float ? X.to(at::kFloat) : X,
                         gg = via_float ? g.to(at::kFloat) : g;
        at::Tensor go = via_float ? new_output(concat(batch, {K}), vv.options()) : out[0];
        AT_DISPATCH_FLOATING_TYPES(vv.scalar_type(), "exp_backward", [&] {
          const scalar_t *vp = vv.const_data_ptr<scalar_t>(), *Xp = Xv.const_data_ptr<scalar_t>(),
                         *gp = gg.const_data_ptr<scalar_t>();
          scalar_t* op = go.mutable_data_ptr<scalar_t>();
          for_each_block(B, kExpBlockGrain, [&](int64_t s, int n) {
            G::exp_backward_block(vp + s * K, Xp + s * N * N, gp + s * N * N, op + s * K, n);
          });
        });
        if (via_float) out[0].copy_(go);
        return out[0];
      }
    }
    if constexpr (has_blocked_exp_backward<G>::value) {  // SE3 float16 / bfloat16
      const int64_t B = numel_of(batch);
      AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, v.scalar_type(), "exp_backward", [&] {
        exp_backward_blocked<G, scalar_t>(v.const_data_ptr<scalar_t>(), X.const_data_ptr<scalar_t>(),
                                          g.const_data_ptr<scalar_t>(), out[0].mutable_data_ptr<scalar_t>(), B,
                                          kGrainLight);
      });
      return out[0];
    }
    run_batched<3, 1>("exp_backward", {v, X, g}, {1, 2, 2}, batch, out, kGrainLight,
                      [](const real* const* in, real* const* o) {
                        if constexpr (requires { G::exp_backward(in[0], in[1], in[2], o[0]); })
                          G::exp_backward(in[0], in[1], in[2], o[0]);  // group's fast path
                        else
                          Gen::exp_backward(in[0], in[1], in[2], o[0]);
                      });
    return out[0];
  }

  static at::Tensor log(const at::Tensor& X_) {
    check_matrix<G>("log", X_);
    const auto X = X_.contiguous();
    const auto batch = batch_of(X, 2);
    std::array<at::Tensor, 1> out{new_output(concat(batch, {K}), X.options())};
    if constexpr (has_log_block<G>::value) {  // SO2, SO3, SE3 float / double
      const int64_t B = numel_of(batch);
      if (B == 0) return out[0];
      if (float_or_double(X)) {
        AT_DISPATCH_FLOATING_TYPES(X.scalar_type(), "log", [&] {
          const scalar_t* Xp = X.const_data_ptr<scalar_t>();
          scalar_t* vp = out[0].mutable_data_ptr<scalar_t>();
          for_each_block(B, kGrainLight, [&](int64_t s, int n) { G::log_block(Xp + s * N * N, vp + s * K, n); });
        });
        return out[0];
      }
    }
    if constexpr (has_blocked_log<G>::value) {
      const int64_t B = numel_of(batch);
      if (B == 0) return out[0];
      AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, X.scalar_type(), "log", [&] {
        log_blocked<G, scalar_t>(X.const_data_ptr<scalar_t>(), out[0].mutable_data_ptr<scalar_t>(), B, kGrainLight);
      });
      return out[0];
    }
    run_batched<1, 1>("log", {X}, {2}, batch, out, (K >= 6 && N == 3) ? kGrainHeavy : kGrainLight,
                      [](const real* const* in, real* const* o) { G::log(in[0], o[0]); });
    return out[0];
  }

  static at::Tensor log_backward(const at::Tensor& X_, const at::Tensor& v_, const at::Tensor& g_) {
    check_matrix<G>("log_backward", X_);
    check_tangent<G>("log_backward", v_);
    check_tangent<G>("log_backward", g_, "gradient");
    const auto X = X_.contiguous(), v = v_.contiguous(), g = g_.to(X.scalar_type()).contiguous();
    const auto batch = batch_of(X, 2);
    std::array<at::Tensor, 1> out{new_output(concat(batch, {N, N}), X.options())};
    // the block loops need dense, same-dtype operands (no broadcasting of v / g)
    const bool dense = batch_of(v, 1).equals(batch) && batch_of(g, 1).equals(batch) && v.scalar_type() == X.scalar_type();
    if constexpr (has_log_backward_block<G>::value) {  // SO3, SE3
      const int64_t B = numel_of(batch);
      if (B == 0) return out[0];
      if (dense && float_or_double(X)) {
        AT_DISPATCH_FLOATING_TYPES(X.scalar_type(), "log_backward", [&] {
          const scalar_t *Xp = X.const_data_ptr<scalar_t>(), *vp = v.const_data_ptr<scalar_t>(),
                         *gp = g.const_data_ptr<scalar_t>();
          scalar_t* op = out[0].mutable_data_ptr<scalar_t>();
          for_each_block(B, kGrainLight, [&](int64_t s, int n) {
            G::log_backward_block(Xp + s * N * N, vp + s * K, gp + s * K, op + s * N * N, n);
          });
        });
        return out[0];
      }
    }
    if constexpr (has_blocked_log_backward<G>::value) {  // SE3 float16 / bfloat16
      const int64_t B = numel_of(batch);
      if (B == 0) return out[0];
      if (dense) {
        AT_DISPATCH_FLOATING_TYPES_AND2(at::kHalf, at::kBFloat16, X.scalar_type(), "log_backward", [&] {
          log_backward_blocked<G, scalar_t>(X.const_data_ptr<scalar_t>(), v.const_data_ptr<scalar_t>(),
                                            g.const_data_ptr<scalar_t>(), out[0].mutable_data_ptr<scalar_t>(), B,
                                            kGrainLight);
        });
        return out[0];
      }
    }
    run_batched<3, 1>("log_backward", {X, v, g}, {2, 1, 1}, batch, out, kGrainLight,
                      [](const real* const* in, real* const* o) {
                        if constexpr (requires { G::log_backward(in[0], in[1], in[2], o[0]); })
                          G::log_backward(in[0], in[1], in[2], o[0]);  // group's fast path
                        else
                          Gen::log_backward(in[0], in[1], in[2], o[0]);
                      });
    return out[0];
  }

  static at::Tensor inv(const at::Tensor& X_) {
    check_matrix<G>("inv", X_);
    const auto X = X_.contiguous();
    const auto batch = batch_of(X, 2);
    std::array<at::Tensor, 1> out{new_output(X.sizes(), X.options())};
    run_batched<1, 1>("inv", {X}, {2}, batch, out, kGrainLight,
                      [](const real* const* in, real* const* o) { G::inv(in[0], o[0]); });
    return out[0];
  }

  static at::Tensor inv_backward(const at::Tensor& Y_, const at::Tensor& g_) {
    check_matrix<G>("inv_backward", Y_);
    check_matrix<G>("inv_backward", g_, "gradient");
    const auto Y = Y_.contiguous(), g = g_.to(Y.scalar_type()).contiguous();
    const auto batch = batch_of(Y, 2);
    std::array<at::Tensor, 1> out{new_output(Y.sizes(), Y.options())};
    run_batched<2, 1>("inv_backward", {Y, g}, {2, 2}, batch, out, kGrainLight,
                      [](const real* const* in, real* const* o) { Gen::inv_backward(in[0], in[1], o[0]); });
    return out[0];
  }

  static at::Tensor compose(const at::Tensor& X_, const at::Tensor& Y_) {
    check_matrix<G>("compose", X_);
    check_matrix<G>("compose", Y_);
    check_same_dtype(G::name, "compose", X_, Y_);
    const auto X = X_.contiguous(), Y = Y_.contiguous();
    const auto batch = broadcast_batch(G::name, "compose", batch_of(X, 2), batch_of(Y, 2), X_, Y_);
    std::array<at::Tensor, 1> out{new_output(concat(batch, {N, N}), X.options())};
    run_batched<2, 1>("compose", {X, Y}, {2, 2}, batch, out, kGrainLight,
                      [](const real* const* in, real* const* o) { matmul<N, N, N>(in[0], in[1], o[0]); });
    return out[0];
  }

  static std::tuple<at::Tensor, at::Tensor> compose_backward(const at::Tensor& X_, const at::Tensor& Y_,
                                                             const at::Tensor& g_) {
    check_matrix<G>("compose_backward", X_);
    check_matrix<G>("compose_backward", Y_);
    check_matrix<G>("compose_backward", g_, "gradient");
    const auto X = X_.contiguous(), Y = Y_.contiguous(), g = g_.to(X.scalar_type()).contiguous();
    const auto batch = batch_of(g, 2);
    std::array<at::Tensor, 2> out{new_output(g.sizes(), X.options()), new_output(g.sizes(), X.options())};
    run_batched<3, 2>("compose_backward", {X, Y, g}, {2, 2, 2}, batch, out, kGrainLight,
                      [](const real* const* in, real* const* o) {
                        matmul_nt<N, N, N>(in[2], in[1], o[0]);  // gZ Y^T
                        matmul_tn<N, N, N>(in[0], in[2], o[1]);  // X^T gZ
                      });
    return {at::sum_to(out[0], X_.sizes()), at::sum_to(out[1], Y_.sizes())};
  }

  static at::Tensor act(const at::Tensor& X_, const at::Tensor& p_) {
    check_matrix<G>("act", X_);
    const int pd = check_points<G>("act", p_);
    check_same_dtype(G::name, "act", X_, p_);
    const auto X = X_.contiguous(), p = p_.contiguous();
    const auto batch = broadcast_batch(G::name, "act", batch_of(X, 2), batch_of(p, 1), X_, p_);
    std::array<at::Tensor, 1> out{new_output(concat(batch, {pd}), X.options())};
    run_batched<2, 1>("act", {X, p}, {2, 1}, batch, out, kGrainLight,
                      [pd](const real* const* in, real* const* o) {
                        // pd as a constant of each branch: the point's lift then lives in registers
                        // (a run-time pd left it on the stack, and the AVX2 body's vector loads of
                        // it stalled on store forwarding)
                        if (pd == G::D)
                          Gen::act(in[0], in[1], G::D, o[0]);
                        else
                          Gen::act(in[0], in[1], N, o[0]);
                      });
    return out[0];
  }

  static std::tuple<at::Tensor, at::Tensor> act_backward(const at::Tensor& X_, const at::Tensor& p_,
                                                         const at::Tensor& g_) {
    check_matrix<G>("act_backward", X_);
    const int pd = check_points<G>("act_backward", p_);
    const auto X = X_.contiguous(), p = p_.contiguous(), g = g_.to(X.scalar_type()).contiguous();
    const auto batch = batch_of(g, 1);
    std::array<at::Tensor, 2> out{new_output(concat(batch, {N, N}), X.options()),
                                  new_output(concat(batch, {pd}), X.options())};
    run_batched<3, 2>("act_backward", {X, p, g}, {2, 1, 1}, batch, out, kGrainLight,
                      [pd](const real* const* in, real* const* o) {
                        if (pd == G::D)  // (pd constant in each branch, as in act)
                          Gen::act_backward(in[0], in[1], in[2], G::D, o[0], o[1]);
                        else
                          Gen::act_backward(in[0], in[1], in[2], N, o[0], o[1]);
                      });
    return {at::sum_to(out[0], X_.sizes()), at::sum_to(out[1], p_.sizes())};
  }

  static at::Tensor act_jacobian(const at::Tensor& X_, const at::Tensor& p_) {
    check_matrix<G>("act_jacobian", X_);
    const int pd = check_points<G>("act_jacobian", p_);
    check_same_dtype(G::name, "act_jacobian", X_, p_);
    const auto X = X_.contiguous(), p = p_.contiguous();
    const auto batch = broadcast_batch(G::name, "act_jacobian", batch_of(X, 2), batch_of(p, 1), X_, p_);
    std::array<at::Tensor, 1> out{new_output(concat(batch, {pd, K}), X.options())};
    run_batched<2, 1>("act_jacobian", {X, p}, {2, 1}, batch, out, kGrainLight,
                      [pd](const real* const* in, real* const* o) {
                        if (pd == G::D)  // (pd constant in each branch, as in act)
                          Gen::act_jacobian(in[0], in[1], G::D, o[0]);
                        else
                          Gen::act_jacobian(in[0], in[1], N, o[0]);
                      });
    return out[0];
  }

  static std::tuple<at::Tensor, at::Tensor> act_jacobian_backward(const at::Tensor& X_, const at::Tensor& p_,
                                                                  const at::Tensor& g_) {
    check_matrix<G>("act_jacobian_backward", X_);
    const int pd = check_points<G>("act_jacobian_backward", p_);
    const auto X = X_.contiguous(), p = p_.contiguous(), g = g_.to(X.scalar_type()).contiguous();
    const auto batch = batch_of(g, 2);
    std::array<at::Tensor, 2> out{new_output(concat(batch, {N, N}), X.options()),
                                  new_output(concat(batch, {pd}), X.options())};
    run_batched<3, 2>("act_jacobian_backward", {X, p, g}, {2, 1, 2}, batch, out, kGrainLight,
                      [pd](const real* const* in, real* const* o) {
                        if (pd == G::D)  // (pd constant in each branch, as in act)
                          Gen::act_jacobian_backward(in[0], in[1], in[2], G::D, o[0], o[1]);
                        else
                          Gen::act_jacobian_backward(in[0], in[1], in[2], N, o[0], o[1]);
                      });
    return {at::sum_to(out[0], X_.sizes()), at::sum_to(out[1], p_.sizes())};
  }

  static at::Tensor adjoint(const at::Tensor& X_) {
    check_matrix<G>("adjoint", X_);
    const auto X = X_.contiguous();
    const auto batch = batch_of(X, 2);
    std::array<at::Tensor, 1> out{new_output(concat(batch, {K, K}), X.options())};
    run_batched<1, 1>("adjoint", {X}, {2}, batch, out, kGrainLight,
                      [](const real* const* in, real* const* o) { G::adjoint(in[0], o[0]); });
    return out[0];
  }

  static at::Tensor adjoint_backward(const at::Tensor& X_, const at::Tensor& g_) {
    check_matrix<G>("adjoint_backward", X_);
    check_square<G>("adjoint_backward", g_, K, "gradient");
    const auto X = X_.contiguous(), g = g_.to(X.scalar_type()).contiguous();
    const auto batch = batch_of(X, 2);
    std::array<at::Tensor, 1> out{new_output(X.sizes(), X.options())};
    run_batched<2, 1>("adjoint_backward", {X, g}, {2, 2}, batch, out, kGrainLight,
                      [](const real* const* in, real* const* o) {
                        Gen::adjoint_backward(in[0], in[1], o[0]);
                      });
    return out[0];
  }

  template <bool Transpose>
  static at::Tensor adjoint_apply_impl(const char* op, const at::Tensor& X_, const at::Tensor& a_) {
    check_matrix<G>(op, X_);
    check_tangent<G>(op, a_);
    check_same_dtype(G::name, op, X_, a_);
    const auto X = X_.contiguous(), a = a_.contiguous();
    const auto batch = broadcast_batch(G::name, op, batch_of(X, 2), batch_of(a, 1), X_, a_);
    std::array<at::Tensor, 1> out{new_output(concat(batch, {K}), X.options())};
    run_batched<2, 1>(op, {X, a}, {2, 1}, batch, out, kGrainLight,
                      [](const real* const* in, real* const* o) {
                        if constexpr (Transpose)
                          Gen::adjoint_transpose_apply(in[0], in[1], o[0]);
                        else
                          Gen::adjoint_apply(in[0], in[1], o[0]);
                      });
    return out[0];
  }
  template <bool Transpose>
  static std::tuple<at::Tensor, at::Tensor> adjoint_apply_backward_impl(const char* op, const at::Tensor& X_,
                                                                        const at::Tensor& a_, const at::Tensor& g_) {
    check_matrix<G>(op, X_);
    check_tangent<G>(op, a_);
    check_tangent<G>(op, g_, "gradient");
    const auto X = X_.contiguous(), a = a_.contiguous(), g = g_.to(X.scalar_type()).contiguous();
    const auto batch = batch_of(g, 1);
    std::array<at::Tensor, 2> out{new_output(concat(batch, {N, N}), X.options()),
                                  new_output(concat(batch, {K}), X.options())};
    run_batched<3, 2>(op, {X, a, g}, {2, 1, 1}, batch, out, kGrainLight,
                      [](const real* const* in, real* const* o) {
                        if constexpr (Transpose)
                          Gen::adjoint_transpose_apply_backward(in[0], in[1], in[2], o[0], o[1]);
                        else
                          Gen::adjoint_apply_backward(in[0], in[1], in[2], o[0], o[1]);
                      });
    return {at::sum_to(out[0], X_.sizes()), at::sum_to(out[1], a_.sizes())};
  }
  static at::Tensor adjoint_apply(const at::Tensor& X, const at::Tensor& a) {
    return adjoint_apply_impl<false>("adjoint_apply", X, a);
  }
  static std::tuple<at::Tensor, at::Tensor> adjoint_apply_backward(const at::Tensor& X, const at::Tensor& a,
                                                                   const at::Tensor& g) {
    return adjoint_apply_backward_impl<false>("adjoint_apply_backward", X, a, g);
  }
  static at::Tensor adjoint_transpose_apply(const at::Tensor& X, const at::Tensor& w) {
    return adjoint_apply_impl<true>("adjoint_transpose_apply", X, w);
  }
  static std::tuple<at::Tensor, at::Tensor> adjoint_transpose_apply_backward(const at::Tensor& X, const at::Tensor& w,
                                                                             const at::Tensor& g) {
    return adjoint_apply_backward_impl<true>("adjoint_transpose_apply_backward", X, w, g);
  }

  // kind: 0 jl, 1 jr, 2 jl_inv, 3 jr_inv
  static at::Tensor jacobian(const at::Tensor& v_, int64_t kind) {
    TORCH_CHECK_VALUE(kind >= 0 && kind <= 3, G::name, ".jacobian: kind must be 0 (jl), 1 (jr), 2 (jl_inv) or 3 (jr_inv)");
    static const char* const names[] = {"jl", "jr", "jl_inv", "jr_inv"};
    check_tangent<G>(names[kind], v_);
    const auto v = v_.contiguous();
    const auto batch = batch_of(v, 1);
    std::array<at::Tensor, 1> out{new_output(concat(batch, {K, K}), v.options())};
    const int k = static_cast<int>(kind);
    run_batched<1, 1>("jacobian", {v}, {1}, batch, out, kGrainHeavy,
                      [k](const real* const* in, real* const* o) {
                        switch (k) {
                          case 0: G::jl(in[0], o[0]); break;
                          case 1: Gen::jr(in[0], o[0]); break;
                          case 2: G::jl_inv(in[0], o[0]); break;
                          default: Gen::jr_inv(in[0], o[0]); break;
                        }
                      });
    return out[0];
  }

  static at::Tensor jacobian_backward(const at::Tensor& v_, const at::Tensor& g_, int64_t kind) {
    check_tangent<G>("jacobian_backward", v_);
    check_square<G>("jacobian_backward", g_, K, "gradient");
    TORCH_CHECK_VALUE(kind >= 0 && kind <= 3, G::name, ".jacobian_backward: kind must be 0..3");
    const auto v = v_.contiguous(), g = g_.to(v.scalar_type()).contiguous();
    const auto batch = batch_of(v, 1);
    std::array<at::Tensor, 1> out{new_output(v.sizes(), v.options())};
    const int k = static_cast<int>(kind);
    run_batched<2, 1>("jacobian_backward", {v, g}, {1, 2}, batch, out, kGrainHeavy,
                      [k](const real* const* in, real* const* o) {
                        Gen::jacobian_backward(in[0], in[1], k, o[0]);
                      });
    return out[0];
  }
};

// Moments from which the Gauss-Newton normal equations of the point action follow for any
// group: with q = X p~ (p~ = (p, 1)), x^ = q / q_n = (x, 1) and the left perturbation
// d act(exp(d) X, p) / dd_k = Dh(q) G_k q (eq 35), Dh(q) = [I, -x] / q_n,
//   J_ak = sum_{m,j} Dh_am q_j (G_k)_mj,   so
//   (J^T W J)_kl = sum_{(m,j),(m',j')} (G_k)_mj (G_l)_m'j' M_{mj,m'j'},
//   M_{mj,m'j'} = sum_i w_i S_mm'(x_i) x^_j x^_j',   S = [I, -x]^T [I, -x] = [[I, -x], [-x^T, |x|^2]],
//   (J^T W r)_k = sum_{m,j} (G_k)_mj sum_i w_i sigma_m x^_j,   sigma = (r, -x . r).
// Per point this accumulates (d + 2) x n(n+1)/2 moments (S has d + 2 distinct entries: 1, -x_a,
// |x|^2; x^ x^^T is symmetric) and n x n gradient moments instead of forming the d x k Jacobian
// and its k(k+1)/2 products: 24 + 9 multiply-adds per point for SL3 instead of ~150. The
// generators are sparse (<= 3 nonzeros), so the contraction with them per problem is cheap.
template <int N, int D>
struct NormalMoments {
  static constexpr int NS = D + 2, NQ = N * (N + 1) / 2;
  real m[NS][NQ] = {};
  real gm[N][N] = {};
  real cost = 0;

  inline void add(const real* X, const real* ph, const real* tg, real w) {
    real q[N];
    matmul<N, N, 1>(X, ph, q);
    if constexpr (D == N) {  // linear action (SO2): J_ak = (G_k q)_a, S = I, x^ = q
      real pr[NQ];
      int e = 0;
      for (int j = 0; j < N; ++j)
        for (int jj = j; jj < N; ++jj) pr[e++] = q[j] * q[jj];
      for (int e2 = 0; e2 < NQ; ++e2) m[0][e2] += w * pr[e2];
      for (int a = 0; a < N; ++a) {
        const real r = q[a] - tg[a];
        cost += w * r * r;
        for (int j = 0; j < N; ++j) gm[a][j] += w * r * q[j];
      }
      return;
    }
    const real iw = 1 / q[D];
    real xh[N + 1], sv[NS], sig[N + 1];  // N + 1: keeps the (discarded at run time) D == N path in bounds
    real xx = 0, xr = 0, rr = 0;
    for (int a = 0; a < D; ++a) {
      xh[a] = q[a] * iw;
      const real r = xh[a] - tg[a];
      sig[a] = w * r;
      xx += xh[a] * xh[a], xr += xh[a] * r, rr += r * r;
    }
    xh[D] = 1;
    sig[D] = -w * xr;
    cost += w * rr;
    sv[0] = w;
    for (int a = 0; a < D; ++a) sv[1 + a] = -w * xh[a];
    sv[D + 1] = w * xx;
    real pr[NQ];
    int e = 0;
    for (int j = 0; j < N; ++j)
      for (int jj = j; jj < N; ++jj) pr[e++] = xh[j] * xh[jj];
    for (int s = 0; s < NS; ++s)
      for (int e2 = 0; e2 < NQ; ++e2) m[s][e2] += sv[s] * pr[e2];
    for (int mm = 0; mm < N; ++mm)
      for (int j = 0; j < N; ++j) gm[mm][j] += sig[mm] * xh[j];
  }

  static constexpr int pair_index(int j, int jj) {  // index of (min, max) in the packed upper triangle
    const int a = j < jj ? j : jj, b = j < jj ? jj : j;
    return a * N - a * (a - 1) / 2 + (b - a);
  }
  // M_{mj,m'j'} from the moments
  inline real M(int mm, int j, int mm2, int j2) const {
    int s;
    if (D == N || (mm < D && mm2 < D)) {
      if (mm != mm2) return 0;
      s = 0;
    } else if (mm < D) {
      s = 1 + mm;
    } else if (mm2 < D) {
      s = 1 + mm2;
    } else {
      s = D + 1;
    }
    return m[s][pair_index(j, j2)];
  }

  template <class G>
  inline void finish(real* A, real* g) const {
    constexpr int K = G::K;
    // nonzeros of each generator (a handful)
    int nnz[K], idx[K][N * N];
    for (int k = 0; k < K; ++k) {
      nnz[k] = 0;
      for (int e = 0; e < N * N; ++e)
        if (G::gens[k][e] != 0) idx[k][nnz[k]++] = e;
    }
    for (int k = 0; k < K; ++k) {
      real gk = 0;
      for (int a = 0; a < nnz[k]; ++a) gk += G::gens[k][idx[k][a]] * gm[idx[k][a] / N][idx[k][a] % N];
      g[k] = gk;
      for (int l = k; l < K; ++l) {
        real akl = 0;
        for (int a = 0; a < nnz[k]; ++a) {
          const int e = idx[k][a];
          for (int c = 0; c < nnz[l]; ++c) {
            const int f = idx[l][c];
            akl += G::gens[k][e] * G::gens[l][f] * M(e / N, e % N, f / N, f % N);
          }
        }
        A[k * K + l] = akl, A[l * K + k] = akl;
      }
    }
  }
};

// Fused Gauss-Newton normal equations of the point action, one problem per batch element:
// r_i = act(X, p_i) - target_i, J_i = act_jacobian(X, p_i) (d x k),
//   JtWJ = sum_i w_i J_i^T J_i,  JtWr = sum_i w_i J_i^T r_i,  wrss = sum_i w_i |r_i|^2.
// X (..., n, n), p and target (..., P, d), weight (..., P). Forward only (a solver's inner
// loop); the Python wrapper composes differentiable ops when gradients are required.
template <class G>
std::tuple<at::Tensor, at::Tensor, at::Tensor> act_normal_equations(const at::Tensor& X_, const at::Tensor& p_,
                                                                    const at::Tensor& t_, const at::Tensor& w_) {
  constexpr int K = G::K, N = G::N, D = G::D;
  const char* op = "act_normal_equations";
  check_matrix<G>(op, X_);
  TORCH_CHECK_TYPE(X_.scalar_type() == at::kFloat || X_.scalar_type() == at::kDouble, G::name, ".", op,
                   ": expected float32 or float64, got ", X_.scalar_type());
  for (const at::Tensor* t : {&p_, &t_, &w_}) check_same_dtype(G::name, op, X_, *t);
  const auto batch = batch_of(X_, 2);
  TORCH_CHECK_VALUE(p_.dim() == X_.dim() && p_.size(-1) == D && batch_of(p_, 2).equals(batch), G::name, ".", op,
                    ": expected points of shape (..., P, ", D, ") with the batch shape of X ", shape_str(X_.sizes()),
                    ", got ", shape_str(p_.sizes()));
  TORCH_CHECK_VALUE(t_.sizes().equals(p_.sizes()), G::name, ".", op, ": targets must have the shape of the points ",
                    shape_str(p_.sizes()), ", got ", shape_str(t_.sizes()));
  TORCH_CHECK_VALUE(w_.sizes().equals(p_.sizes().slice(0, p_.dim() - 1)), G::name, ".", op,
                    ": weights must have shape ", shape_str(p_.sizes().slice(0, p_.dim() - 1)), ", got ",
                    shape_str(w_.sizes()));
  const auto X = X_.contiguous(), p = p_.contiguous(), t = t_.contiguous(), w = w_.contiguous();
  const int64_t B = numel_of(batch), P = p.size(-2);
  auto A = new_output(concat(batch, {K, K}), X.options());
  auto g = new_output(concat(batch, {K}), X.options());
  auto c = new_output(batch, X.options());
  if (B == 0) return {A, g, c};
  AT_DISPATCH_FLOATING_TYPES(X.scalar_type(), "act_normal_equations", [&] {
    const scalar_t *Xp = X.const_data_ptr<scalar_t>(), *pp = p.const_data_ptr<scalar_t>(),
                   *tp = t.const_data_ptr<scalar_t>(), *wp = w.const_data_ptr<scalar_t>();
    scalar_t *Ap = A.mutable_data_ptr<scalar_t>(), *gp = g.mutable_data_ptr<scalar_t>(),
             *cp = c.mutable_data_ptr<scalar_t>();
    at::parallel_for(0, B, std::max<int64_t>(1, 8192 / std::max<int64_t>(P, 1)), [&](int64_t b0, int64_t b1) {
      for (int64_t b = b0; b < b1; ++b) {
        real Xe[N * N];
        for (int e = 0; e < N * N; ++e) Xe[e] = Xp[b * N * N + e];
        NormalMoments<N, D> mom;
        for (int64_t i = 0; i < P; ++i) {
          const int64_t pi = b * P + i;
          real ph[N], tg[D];
          for (int a = 0; a < D; ++a) ph[a] = pp[pi * D + a], tg[a] = tp[pi * D + a];
          if constexpr (D < N) ph[D] = 1;
          mom.add(Xe, ph, tg, wp[pi]);
        }
        real acc[K * K], gacc[K];
        mom.template finish<G>(acc, gacc);
        for (int e = 0; e < K * K; ++e) Ap[b * K * K + e] = static_cast<scalar_t>(acc[e]);
        for (int k = 0; k < K; ++k) gp[b * K + k] = static_cast<scalar_t>(gacc[k]);
        cp[b] = static_cast<scalar_t>(mom.cost);
      }
    });
  });
  return {A, g, c};
}

// Register the CPU kernels of group G under the op names "<key>_<op>".
template <class G>
void register_cpu_kernels(torch::Library& m, const std::string& key) {
  using O = Ops<G>;
  auto n = [&](const char* op) { return key + "_" + op; };
  m.impl(n("exp").c_str(), TORCH_FN(O::exp));
  m.impl(n("exp_backward").c_str(), TORCH_FN(O::exp_backward));
  m.impl(n("log").c_str(), TORCH_FN(O::log));
  m.impl(n("log_backward").c_str(), TORCH_FN(O::log_backward));
  m.impl(n("inv").c_str(), TORCH_FN(O::inv));
  m.impl(n("inv_backward").c_str(), TORCH_FN(O::inv_backward));
  m.impl(n("compose").c_str(), TORCH_FN(O::compose));
  m.impl(n("compose_backward").c_str(), TORCH_FN(O::compose_backward));
  m.impl(n("act").c_str(), TORCH_FN(O::act));
  m.impl(n("act_backward").c_str(), TORCH_FN(O::act_backward));
  m.impl(n("act_jacobian").c_str(), TORCH_FN(O::act_jacobian));
  m.impl(n("act_jacobian_backward").c_str(), TORCH_FN(O::act_jacobian_backward));
  m.impl(n("adjoint").c_str(), TORCH_FN(O::adjoint));
  m.impl(n("adjoint_backward").c_str(), TORCH_FN(O::adjoint_backward));
  m.impl(n("adjoint_apply").c_str(), TORCH_FN(O::adjoint_apply));
  m.impl(n("adjoint_apply_backward").c_str(), TORCH_FN(O::adjoint_apply_backward));
  m.impl(n("adjoint_transpose_apply").c_str(), TORCH_FN(O::adjoint_transpose_apply));
  m.impl(n("adjoint_transpose_apply_backward").c_str(), TORCH_FN(O::adjoint_transpose_apply_backward));
  m.impl(n("jacobian").c_str(), TORCH_FN(O::jacobian));
  m.impl(n("jacobian_backward").c_str(), TORCH_FN(O::jacobian_backward));
  m.impl(n("act_normal_equations").c_str(), TORCH_FN(act_normal_equations<G>));
}

}  // namespace torchlie
