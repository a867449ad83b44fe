// The out-of-line parts of the batched per-element loop (batch/loop.h): the operands' indexers,
// the non-finite test, the widening of float32 operands and the rounding back, compiled once per
// instruction set for the whole library instead of once per translation unit.
#include "batch/loop.h"

namespace torchlie {

Indexer::Indexer(const at::Tensor& t, int trailing, at::IntArrayRef batch) {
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

// (the rare path, shared by every loop instance)
void fill_nan_where_nonfinite(int nin, const Indexer* idx, const void* const* ip, int nout, void* const* op,
                              const int64_t* out_elem, int64_t s, int64_t n) {
  for (int64_t l = 0; l < n; ++l) {
    bool nonfinite = false;
    for (int i = 0; i < nin; ++i) nonfinite |= has_nonfinite(element_at<real>(ip[i], idx[i], s + l), idx[i].elem);
    if (!nonfinite) continue;
    for (int j = 0; j < nout; ++j) {
      real* o = static_cast<real*>(op[j]) + (s + l) * out_elem[j];
      for (int64_t e = 0; e < out_elem[j]; ++e) o[e] = std::numeric_limits<real>::quiet_NaN();
    }
  }
}

// The formula-independent parts of the loops, written once (LoopPartsImpl) and inlined into the
// members of LoopPartsBaseline and LoopPartsAvx2, so that each is vectorised for its target.
namespace {
struct LoopPartsImpl {
  // do elements [s, s + n) of the nin operands ip (doubles, indexed by idx) hold a NaN or +-Inf?
  __attribute__((always_inline)) static bool any_nonfinite(int nin, const Indexer* idx, const void* const* ip,
                                                           int64_t s, int64_t n) {
    bool nonfinite = false;
    for (int i = 0; i < nin; ++i) {
      if (idx[i].dense) {
        nonfinite |= has_nonfinite(element_at<real>(ip[i], idx[i], s), n * idx[i].elem);
      } else {
        for (int64_t l = 0; l < n; ++l) nonfinite |= has_nonfinite(element_at<real>(ip[i], idx[i], s + l), idx[i].elem);
      }
    }
    return nonfinite;
  }
  // ... of nin contiguous buffers x[i] of count[i] entries each
  __attribute__((always_inline)) static bool any_nonfinite_dense(int nin, const real* const* x, const int64_t* count) {
    bool nonfinite = false;
    for (int i = 0; i < nin; ++i) nonfinite |= has_nonfinite(x[i], count[i]);
    return nonfinite;
  }
  // the n elements from batch element b on of a float32 operand (indexed by idx) as doubles, dense
  __attribute__((always_inline)) static void widen(const void* src, const Indexer& idx, int64_t b, int64_t n,
                                                   real* dst) {
    const int64_t e = idx.elem;
    if (idx.dense) {
      const float* x = element_at<float>(src, idx, b);
      for (int64_t k = 0; k < n * e; ++k) dst[k] = x[k];
    } else {
      for (int64_t l = 0; l < n; ++l) {
        const float* x = element_at<float>(src, idx, b + l);
        for (int64_t k = 0; k < e; ++k) dst[l * e + k] = x[k];
      }
    }
  }
  // count float32 entries widened to double
  __attribute__((always_inline)) static void widen_dense(const float* src, int64_t count, real* dst) {
    for (int64_t k = 0; k < count; ++k) dst[k] = src[k];
  }
  // count doubles rounded to float32
  __attribute__((always_inline)) static void narrow(const real* src, int64_t count, float* dst) {
    for (int64_t k = 0; k < count; ++k) dst[k] = static_cast<float>(src[k]);
  }
};
}  // namespace

// Name's members: LoopPartsImpl's, vectorised for target, or, where wider (a run-time test) holds,
// Wider's. The AVX2 loop instances also serve AVX-512 CPUs (batch/loop.h); their scans and
// conversions (exact operations: the same bits either way) run there at eight doubles a step (the
// non-finite scan of 512 doubles in L1: 0.94 ns per 16 doubles against 1.64 at four a step).
#define TORCHLIE_LOOP_PARTS(Name, target, wider, Wider)                                                      \
  target bool Name::any_nonfinite(int nin, const Indexer* idx, const void* const* ip, int64_t s, int64_t n) { \
    if (wider) return Wider::any_nonfinite(nin, idx, ip, s, n);                                              \
    return LoopPartsImpl::any_nonfinite(nin, idx, ip, s, n);                                                 \
  }                                                                                                          \
  target bool Name::any_nonfinite_dense(int nin, const real* const* x, const int64_t* count) {               \
    if (wider) return Wider::any_nonfinite_dense(nin, x, count);                                             \
    return LoopPartsImpl::any_nonfinite_dense(nin, x, count);                                                \
  }                                                                                                          \
  target void Name::widen(const void* src, const Indexer& idx, int64_t b, int64_t n, real* dst) {            \
    if (wider) return Wider::widen(src, idx, b, n, dst);                                                     \
    LoopPartsImpl::widen(src, idx, b, n, dst);                                                               \
  }                                                                                                          \
  target void Name::widen_dense(const float* src, int64_t count, real* dst) {                                \
    if (wider) return Wider::widen_dense(src, count, dst);                                                   \
    LoopPartsImpl::widen_dense(src, count, dst);                                                             \
  }                                                                                                          \
  target void Name::narrow(const real* src, int64_t count, float* dst) {                                     \
    if (wider) return Wider::narrow(src, count, dst);                                                        \
    LoopPartsImpl::narrow(src, count, dst);                                                                  \
  }
TORCHLIE_LOOP_PARTS(LoopPartsBaseline, , false, LoopPartsBaseline)
#if TORCHLIE_X86
TORCHLIE_LOOP_PARTS(LoopPartsAvx512, TORCHLIE_TARGET_AVX512, false, LoopPartsAvx512)
TORCHLIE_LOOP_PARTS(LoopPartsAvx2, TORCHLIE_TARGET_AVX2, cpu_has_avx512(), LoopPartsAvx512)
#endif
#undef TORCHLIE_LOOP_PARTS

}  // namespace torchlie
