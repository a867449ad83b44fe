// The batched per-element loop, written once: every op without a block function (batch/blocks.h)
// runs its per-element formula f(in, out) through run_batched.
//
// run_batched broadcasts the leading (batch) dimensions of the operands without materialising
// copies and runs one at::parallel_for over the flattened batch. Every element is computed in
// double: float64 operands in place, float32 ones widened into stack buffers a run of elements at
// a time and rounded back on store, float16 / bfloat16 through float32 tensors; no per-element
// allocation, data pointers only inside the loop. A non-finite input element gives an all-NaN
// output element and leaves the rest of the batch alone.
#pragma once
#include <ATen/core/Tensor.h>
#include <ATen/Parallel.h>
#include <c10/util/FunctionRef.h>

#include <array>
#include <limits>
#include <type_traits>

#include "batch/checks.h"
#include "core/small_matrix.h"
#include "memory/output_cache.h"
#include "simd/dispatch.h"
#include "simd/nonfinite.h"

namespace torchlie {

// How one operand is indexed from the flattened broadcast batch index.
struct Indexer {
  int64_t elem = 0;
  bool dense = true;
  int nd = 0;
  int64_t sizes[kMaxBatchDims] = {};
  int64_t strides[kMaxBatchDims] = {};

  Indexer() = default;
  // t must be contiguous; its batch dims are aligned to `batch` from the right (numpy rules).
  Indexer(const at::Tensor& t, int trailing, at::IntArrayRef batch);  // (batch/loop.cpp)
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

// A non-finite input element gives an all-NaN output element (never a finite answer such as
// q / inf = 0), and leaves the rest of the batch alone. The loops below run f over a run of
// elements first and test the run's inputs afterwards (or its outputs, for the formulas of
// NonFiniteFromOutputs below), as one contiguous pass per dense operand (a per-element test of
// runtime length costs more than a 4 x 4 compose: its loop set-up, the vector tail and the
// horizontal OR are paid for every element); only a run that holds a non-finite entry is tested
// element by element, on its inputs.
//
// The parts of the loops that do not depend on the formula (that test, the widening of float32
// operands and the rounding back) are out-of-line functions, compiled once per instruction set for
// the whole library (LoopParts, batch/loop.cpp) instead of inlined into the loop instance of every
// op, dtype and instruction set: their runtime-length vectorised loops made up about a fifth of
// the build time of the kernel units, and a call per run of elements costs nothing measurable.

// Elements per run of the float64 loop: its inputs (at most 3 x 64 doubles an element) stay in L1
// between f and the non-finite test.
constexpr int kCheckRun = 32;

// Batch element b of an operand (data pointer base, indexer idx), as entries of type T.
template <class T>
inline const T* element_at(const void* base, const Indexer& idx, int64_t b) {
  return static_cast<const T*>(base) + idx.offset(b);
}

// Each of the elements [s, s + n) whose operands ip (doubles, indexed by idx) hold a NaN or +-Inf
// gets all-NaN outputs op (out_elem entries an element). The rare path, shared by every loop
// instance.
__attribute__((cold)) void fill_nan_where_nonfinite(int nin, const Indexer* idx, const void* const* ip, int nout,
                                                   void* const* op, const int64_t* out_elem, int64_t s, int64_t n);

// The formula-independent parts, one out-of-line instance per instruction set for the whole
// library (batch/loop.cpp):
//   any_nonfinite(nin, idx, ip, s, n)  do elements [s, s + n) of the nin operands ip (doubles,
//                                      indexed by idx) hold a NaN or +-Inf?
//   any_nonfinite_dense(nin, x, count) ... of nin contiguous buffers x[i] of count[i] entries each
//   widen(src, idx, b, n, dst)         the n elements from batch element b on of a float32 operand
//                                      (indexed by idx) as doubles, dense
//   widen_dense(src, count, dst)       count float32 entries widened to double
//   narrow(src, count, dst)            count doubles rounded to float32
#define TORCHLIE_LOOP_PARTS(Name, target)                                                                     \
  struct Name {                                                                                               \
    target static bool any_nonfinite(int nin, const Indexer* idx, const void* const* ip, int64_t s, int64_t n); \
    target static bool any_nonfinite_dense(int nin, const real* const* x, const int64_t* count);               \
    target static void widen(const void* src, const Indexer& idx, int64_t b, int64_t n, real* dst);           \
    target static void widen_dense(const float* src, int64_t count, real* dst);                               \
    target static void narrow(const real* src, int64_t count, float* dst);                                    \
  }
TORCHLIE_LOOP_PARTS(LoopPartsBaseline, );
#if TORCHLIE_X86
TORCHLIE_LOOP_PARTS(LoopPartsAvx2, TORCHLIE_TARGET_AVX2);
// (the AVX2 parts forward to these on a CPU with AVX-512, which runs the AVX2 loop instances: the
// same exact operations, eight doubles a step)
TORCHLIE_LOOP_PARTS(LoopPartsAvx512, TORCHLIE_TARGET_AVX512);
#endif
#undef TORCHLIE_LOOP_PARTS

// count float32 entries widened to double, count doubles rounded to float32, by the LoopParts of
// the running CPU's level (avx2: cpu_has_avx2_fma())
inline void widen_dense(bool avx2, const float* src, int64_t count, real* dst) {
#if TORCHLIE_X86
  if (avx2) return LoopPartsAvx2::widen_dense(src, count, dst);
#endif
  LoopPartsBaseline::widen_dense(src, count, dst);
}
inline void narrow_dense(bool avx2, const real* src, int64_t count, float* dst) {
#if TORCHLIE_X86
  if (avx2) return LoopPartsAvx2::narrow(src, count, dst);
#endif
  LoopPartsBaseline::narrow(src, count, dst);
}

// f over the n elements of a run (point_at(l, in, out) sets element l's operand pointers)
template <int NIN, int NOUT, class PointAt, class F>
__attribute__((always_inline)) inline void run_elements(int64_t n, const PointAt& point_at, F& f) {
  const real* in[NIN];
  real* out[NOUT];
  for (int64_t l = 0; l < n; ++l) {
    point_at(l, in, out);
    f(in, out);
  }
}

// A formula whose outputs are products and sums of every input entry (full matrix products:
// compose, its backward, the inverse's backward -Y^T g Y^T): a non-finite input entry always
// makes an output entry of its element non-finite (Inf x 0 and Inf - Inf are NaN, Inf times
// anything else is +-Inf), so the loops below test its outputs instead of its inputs, fewer
// entries, just written (compose's 16 doubles an element against 32): only a run whose outputs
// hold a NaN or +-Inf (a non-finite input, or an overflow of finite ones, which keeps its Inf) is
// tested element by element on its inputs.
template <class F>
struct NonFiniteFromOutputs : F {
  static constexpr bool kTestOutputs = true;
};
template <class F>
NonFiniteFromOutputs<F> nonfinite_from_outputs(F f) {
  return {f};
}
template <class F>
constexpr bool kTestsOutputs = requires { F::kTestOutputs; };

// The per-element loop over [b0, b1) of float64 operands (used in place; the float32 path below
// runs its widened runs through it too), compiled twice (below): for AVX2+FMA, so that the
// per-element functions inlined into it (matrix products, adjoints, the act and jacobian
// formulas) use 256-bit registers and fused multiply-adds, and for baseline x86-64. Parts: the
// instance's LoopParts.
template <class Parts, int NIN, int NOUT, class F>
__attribute__((always_inline)) inline void run_chunk(const std::array<Indexer, NIN>& idx,
                                                     const std::array<const void*, NIN>& ip,
                                                     const std::array<void*, NOUT>& op,
                                                     const std::array<int64_t, NOUT>& out_elem, int64_t b0, int64_t b1,
                                                     F& f) {
  for (int64_t s = b0; s < b1; s += kCheckRun) {
    const int64_t n = std::min<int64_t>(b1 - s, kCheckRun);
    const auto point_at = [&](int64_t l, const real* (&in)[NIN], real* (&out)[NOUT]) {
      for (int i = 0; i < NIN; ++i) in[i] = element_at<real>(ip[i], idx[i], s + l);
      for (int j = 0; j < NOUT; ++j) out[j] = static_cast<real*>(op[j]) + (s + l) * out_elem[j];
    };
    run_elements<NIN, NOUT>(n, point_at, f);
    bool suspect;
    if constexpr (kTestsOutputs<F>) {
      const real* o[NOUT];
      int64_t count[NOUT];
      for (int j = 0; j < NOUT; ++j) o[j] = static_cast<const real*>(op[j]) + s * out_elem[j], count[j] = n * out_elem[j];
      suspect = Parts::any_nonfinite_dense(NOUT, o, count);
    } else {
      suspect = Parts::any_nonfinite(NIN, idx.data(), ip.data(), s, n);
    }
    if (suspect) fill_nan_where_nonfinite(NIN, idx.data(), ip.data(), NOUT, op.data(), out_elem.data(), s, n);
  }
}

// The two instances, picked at run time from simd_level() (simd/dispatch.h; AVX-512 CPUs run the
// AVX2 instance). flatten: GCC inlines everything called in the chunk (the per-element formulas
// and their helpers) whatever its translation-unit growth limits say; without it, how much of a
// loop was inlined depended on how large the other instances in the same file were.
// On x86 the baseline instance serves only CPUs without AVX2+FMA: it is compiled without flatten,
// and float32 runs through it widened (kFloat32ViaFloat64 below), which halves the baseline code
// of every translation unit; elsewhere it is the only instance and is compiled like the AVX2 one.
#if TORCHLIE_X86
#define TORCHLIE_BASELINE_LOOP __attribute__((noinline))
#else
#define TORCHLIE_BASELINE_LOOP __attribute__((noinline, flatten))
#endif
#if TORCHLIE_X86
template <int NIN, int NOUT, class F>
__attribute__((target("avx2,fma"), noinline, flatten)) void run_chunk_avx2(const std::array<Indexer, NIN>& idx,
                                                                  const std::array<const void*, NIN>& ip,
                                                                  const std::array<void*, NOUT>& op,
                                                                  const std::array<int64_t, NOUT>& out_elem,
                                                                  int64_t b0, int64_t b1, F& f) {
  run_chunk<LoopPartsAvx2, NIN, NOUT>(idx, ip, op, out_elem, b0, b1, f);
}
#endif
template <int NIN, int NOUT, class F>
TORCHLIE_BASELINE_LOOP void run_chunk_base(const std::array<Indexer, NIN>& idx,
                                                      const std::array<const void*, NIN>& ip,
                                                      const std::array<void*, NOUT>& op,
                                                      const std::array<int64_t, NOUT>& out_elem, int64_t b0,
                                                      int64_t b1, F& f) {
  run_chunk<LoopPartsBaseline, NIN, NOUT>(idx, ip, op, out_elem, b0, b1, f);
}
// How a formula runs float32 operands. Both widen a run of elements at a time into double stack
// buffers and round the outputs back; they differ in where the formula is compiled:
//   kFloat32Inline     the formula inlined into the widening loop: an instance of its own for
//                      float32 (the cheap formulas: products, inverses, the action, adjoint
//                      products, for which running through the float64 instance below costs
//                      1.1-1.7x at B = 4096),
//   kFloat32ViaFloat64 the widened runs go through the float64 loop's instance, so the formula is
//                      compiled once per instruction set, not once per dtype (the heavy formulas:
//                      logarithms, series, Jacobians and their backward, whose time the extra call
//                      does not change).
enum Float32Path { kFloat32Inline, kFloat32ViaFloat64 };

// Elements per run of the widening loops, either path: one float64 run (kCheckRun), so a run's
// double operands and outputs stay in L1 (at most 3 x 64 doubles an element) and the float64
// instance is called once per run.
constexpr int kWidenRun = kCheckRun;

// The float32 loop over [b0, b1) by Path (above): kWidenRun elements at a time widened into
// stack buffers, computed, rounded back; instance64(indexers, inputs, outputs, out_elem, b0, b1,
// f) is the float64 instance of the same instruction set, Parts its LoopParts.
template <class Parts, Float32Path Path, int NIN, int NOUT, class F, class Instance64>
__attribute__((always_inline)) inline void run_float32(const std::array<Indexer, NIN>& idx,
                                                       const std::array<const void*, NIN>& ip,
                                                       const std::array<void*, NOUT>& op,
                                                       const std::array<int64_t, NOUT>& out_elem, int64_t b0,
                                                       int64_t b1, F& f, const Instance64& instance64) {
  constexpr int run = kWidenRun;
  alignas(64) real inb[NIN][run * kMaxElem];
  alignas(64) real outb[NOUT][run * kMaxElem];
  for (int64_t b = b0; b < b1; b += run) {
    const int64_t n = std::min<int64_t>(run, b1 - b);
    for (int i = 0; i < NIN; ++i) Parts::widen(ip[i], idx[i], b, n, inb[i]);
    // the buffers, as dense operands
    std::array<const void*, NIN> bin;
    std::array<void*, NOUT> bout;
    for (int i = 0; i < NIN; ++i) bin[i] = inb[i];
    for (int j = 0; j < NOUT; ++j) bout[j] = outb[j];
    const auto dense = [&] {
      std::array<Indexer, NIN> d;
      for (int i = 0; i < NIN; ++i) d[i].elem = idx[i].elem;
      return d;
    };
    if constexpr (Path == kFloat32ViaFloat64) {
      instance64(dense(), bin, bout, out_elem, 0, n, f);
    } else {
      // the buffers addressed directly: the compiler sees that outputs and inputs do not overlap
      const auto point_at = [&](int64_t l, const real* (&in)[NIN], real* (&out)[NOUT]) {
        for (int i = 0; i < NIN; ++i) in[i] = inb[i] + l * idx[i].elem;
        for (int j = 0; j < NOUT; ++j) out[j] = outb[j] + l * out_elem[j];
      };
      run_elements<NIN, NOUT>(n, point_at, f);
      // (the outputs of a NonFiniteFromOutputs formula, else the inputs)
      constexpr int kTested = kTestsOutputs<F> ? NOUT : NIN;
      const real* bufs[kTested];
      int64_t count[kTested];
      for (int i = 0; i < kTested; ++i) {
        if constexpr (kTestsOutputs<F>)
          bufs[i] = outb[i], count[i] = n * out_elem[i];
        else
          bufs[i] = inb[i], count[i] = n * idx[i].elem;
      }
      if (Parts::any_nonfinite_dense(kTested, bufs, count)) {
        const auto d = dense();
        fill_nan_where_nonfinite(NIN, d.data(), bin.data(), NOUT, bout.data(), out_elem.data(), 0, n);
      }
    }
    for (int j = 0; j < NOUT; ++j)
      Parts::narrow(outb[j], n * out_elem[j], static_cast<float*>(op[j]) + b * out_elem[j]);
  }
}
// ... for AVX2+FMA and baseline (flatten: kFloat32Inline inlines the formula here; the float64
// instance that kFloat32ViaFloat64 calls is noinline, so it stays one function)
#if TORCHLIE_X86
template <Float32Path Path, int NIN, int NOUT, class F>
__attribute__((target("avx2,fma"), noinline, flatten)) void run_float32_avx2(
    const std::array<Indexer, NIN>& idx, const std::array<const void*, NIN>& ip, const std::array<void*, NOUT>& op,
    const std::array<int64_t, NOUT>& out_elem, int64_t b0, int64_t b1, F& f) {
  run_float32<LoopPartsAvx2, Path, NIN, NOUT>(idx, ip, op, out_elem, b0, b1, f,
                                              [](auto&&... a) { run_chunk_avx2<NIN, NOUT>(a...); });
}
#endif
template <Float32Path Path, int NIN, int NOUT, class F>
TORCHLIE_BASELINE_LOOP void run_float32_base(const std::array<Indexer, NIN>& idx,
                                                         const std::array<const void*, NIN>& ip,
                                                         const std::array<void*, NOUT>& op,
                                                         const std::array<int64_t, NOUT>& out_elem, int64_t b0,
                                                         int64_t b1, F& f) {
  run_float32<LoopPartsBaseline, Path, NIN, NOUT>(idx, ip, op, out_elem, b0, b1, f,
                                                  [](auto&&... a) { run_chunk_base<NIN, NOUT>(a...); });
}
// The formula-dependent part of a batched loop: the chunk loops of one formula f (its float64
// and its float32 instance for the running CPU's level) as plain function pointers, and f. The
// rest of the loop (operand set-up, the float16 path, the threads: run_loops below) is compiled
// once per operand count, not once per formula.
template <int NIN, int NOUT>
struct ChunkLoops {
  using Loop = void (*)(const std::array<Indexer, NIN>&, const std::array<const void*, NIN>&,
                        const std::array<void*, NOUT>&, const std::array<int64_t, NOUT>&, int64_t, int64_t,
                        const void*);
  Loop float64, float32;
  const void* f;
};

// Instance(..., formula) called with the formula as const void* (a ChunkLoops::Loop): the
// instances keep their own signature (the formula by reference), so that each is compiled as a
// function of its own, whatever calls it.
template <auto Instance, int NIN, int NOUT, class F>
void call_with_formula(const std::array<Indexer, NIN>& idx, const std::array<const void*, NIN>& ip,
                       const std::array<void*, NOUT>& op, const std::array<int64_t, NOUT>& out_elem, int64_t b0,
                       int64_t b1, const void* f) {
  Instance(idx, ip, op, out_elem, b0, b1, *const_cast<F*>(static_cast<const F*>(f)));
}

template <Float32Path Path, int NIN, int NOUT, class F>
ChunkLoops<NIN, NOUT> chunk_loops(const F& f) {
#if TORCHLIE_X86
  if (cpu_has_avx2_fma())
    return {&call_with_formula<&run_chunk_avx2<NIN, NOUT, F>, NIN, NOUT, F>,
            &call_with_formula<&run_float32_avx2<Path, NIN, NOUT, F>, NIN, NOUT, F>, &f};
#endif
  // (x86: the baseline's float32 always through its float64 instance, see run_chunk_base)
  constexpr Float32Path kBaselinePath = TORCHLIE_X86 ? kFloat32ViaFloat64 : Path;
  return {&call_with_formula<&run_chunk_base<NIN, NOUT, F>, NIN, NOUT, F>,
          &call_with_formula<&run_float32_base<kBaselinePath, NIN, NOUT, F>, NIN, NOUT, F>, &f};
}

inline bool float_or_double(const at::Tensor& t) {
  return t.scalar_type() == at::kDouble || t.scalar_type() == at::kFloat;
}

// The float16 / bfloat16 path of every kernel, written once: run(float operands, float outputs)
// is the float32 kernel on exact float32 widenings of the operands, and its results are rounded
// to the outputs' dtype (double -> float -> half, the rounding every kernel applies to them), so
// the per-element and block loops are compiled for two dtypes, not four.
template <int NIN, int NOUT>
void through_float32(const std::array<at::Tensor, NIN>& ins, std::array<at::Tensor, NOUT>& outs,
                     c10::function_ref<void(const std::array<at::Tensor, NIN>&, std::array<at::Tensor, NOUT>&)> run) {
  std::array<at::Tensor, NIN> fin;
  std::array<at::Tensor, NOUT> fout;
  for (int i = 0; i < NIN; ++i) fin[i] = ins[i].to(at::kFloat);
  for (int j = 0; j < NOUT; ++j) fout[j] = new_output(outs[j].sizes(), outs[j].options().dtype(at::kFloat));
  run(fin, fout);
  for (int j = 0; j < NOUT; ++j) outs[j].copy_(fout[j]);
}

// The part of run_batched (below) that does not depend on the formula: the operands' indexers
// and pointers, the float16 path, and the formula's chunk loop (loops) over the broadcast batch
// split across the threads.
template <int NIN, int NOUT>
void run_loops(const std::array<at::Tensor, NIN>& ins, const std::array<int, NIN>& in_trailing, at::IntArrayRef batch,
               std::array<at::Tensor, NOUT>& outs, int64_t grain, const ChunkLoops<NIN, NOUT>& loops) {
  const int64_t B = numel_of(batch);
  if (B == 0) return;
  const auto dtype = ins[0].scalar_type();
  if (dtype != at::kDouble && dtype != at::kFloat)
    return through_float32<NIN, NOUT>(ins, outs, [&](const auto& fin, auto& fout) {
      run_loops<NIN, NOUT>(fin, in_trailing, batch, fout, grain, loops);
    });
  std::array<Indexer, NIN> idx;
  for (int i = 0; i < NIN; ++i) idx[i] = Indexer(ins[i], in_trailing[i], batch);
  std::array<int64_t, NOUT> out_elem;
  for (int j = 0; j < NOUT; ++j) out_elem[j] = outs[j].numel() / B;
  std::array<const void*, NIN> ip;
  std::array<void*, NOUT> op;
  for (int i = 0; i < NIN; ++i) ip[i] = ins[i].const_data_ptr();
  for (int j = 0; j < NOUT; ++j) op[j] = outs[j].mutable_data_ptr();
  const auto loop = dtype == at::kDouble ? loops.float64 : loops.float32;
  at::parallel_for(0, B, grain, [&](int64_t b0, int64_t b1) { loop(idx, ip, op, out_elem, b0, b1, loops.f); });
}

// Run f(in, out) over the broadcast batch: in[i] / out[j] point to the operand's trailing
// elements as doubles. Inputs must be contiguous (their batch dims may be broadcast) and of one
// dtype; outputs are fresh contiguous tensors of shape batch + trailing. For float64 the
// pointers go straight into the tensors (no copies); float32 is widened into stack buffers
// and rounded back on store (Path), float16 / bfloat16 go through float32.
template <int NIN, int NOUT, Float32Path Path = kFloat32Inline, class F>
void run_batched(const std::array<at::Tensor, NIN>& ins, const std::array<int, NIN>& in_trailing,
                 at::IntArrayRef batch, std::array<at::Tensor, NOUT>& outs, int64_t grain, F f) {
  run_loops<NIN, NOUT>(ins, in_trailing, batch, outs, grain, chunk_loops<Path, NIN, NOUT>(f));
}

// grain sizes: elements per task, so that a task is tens of microseconds
constexpr int64_t kGrainLight = 2048;
constexpr int64_t kGrainHeavy = 64;

}  // namespace torchlie
