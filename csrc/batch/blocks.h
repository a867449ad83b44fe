// The groups' whole-element block functions (groups/<group>/*_blocks.cpp: kCoeffBlock elements
// at a time, in double) over the batch split across the threads, and the concepts that
// ask what a group provides beyond its per-element formulas.
#pragma once
#include <ATen/core/Tensor.h>
#include <ATen/Dispatch.h>
#include <ATen/Parallel.h>

#include <array>
#include <type_traits>

#include "batch/loop.h"
#include "core/small_matrix.h"

namespace torchlie {

// What a group provides beyond its per-element formulas, asked one way (these concepts):
// whole-element block functions (groups/<group>/*_blocks.cpp) ...
template <class G>
concept HasExpBlock = requires(const double* a, double* b) { G::exp_block(a, b, 1); };
template <class G>
concept HasLogBlock = requires(const double* a, double* b) { G::log_block(a, b, 1); };
template <class G>
concept HasExpBackwardBlock =
    requires(const double* a, double* b) { G::exp_backward_block(a, a, a, b, 1); };
template <class G>
concept HasLogBackwardBlock =
    requires(const double* a, double* b) { G::log_backward_block(a, a, a, b, 1); };
template <class G>
concept HasActBlock = requires(const double* a, double* b) { G::act_block(a, a, b, 1); };
template <class G>
concept HasActBackwardBlock =
    requires(const double* a, double* b) { G::act_backward_block(a, a, a, b, b, 1); };
template <class G>
concept HasActJacobianBlock = requires(const double* a, double* b) { G::act_jacobian_block(a, a, b, 1); };
template <class G>
concept HasActJacobianBackwardBlock =
    requires(const double* a, double* b) { G::act_jacobian_backward_block(a, a, a, b, b, 1); };
// The largest operand of a block function, in entries an element: Sim3's 3 x 7 action Jacobian
// (the widened float32 path below holds a block of each operand in a stack buffer of this size)
constexpr int kMaxBlockElem = 21;

// Whether a block function's operands (in_elem / out_elem entries an element) fit those buffers
template <int NIN, int NOUT>
void check_widened_block_operands(const std::array<int64_t, NIN>& in_elem, const std::array<int64_t, NOUT>& out_elem) {
  for (int i = 0; i < NIN; ++i) TORCH_INTERNAL_ASSERT(in_elem[i] <= kMaxBlockElem);
  for (int j = 0; j < NOUT; ++j) TORCH_INTERNAL_ASSERT(out_elem[j] <= kMaxBlockElem);
}

// run(double operand pointers, double output pointers, n) on one block of n float32 elements (p,
// o): the operands widened into stack buffers, the outputs rounded back (run_blocks, after
// check_widened_block_operands)
template <int NIN, int NOUT, class Run>
void run_block_widened(const std::array<const float*, NIN>& p, const std::array<int64_t, NIN>& in_elem,
                       const std::array<float*, NOUT>& o, const std::array<int64_t, NOUT>& out_elem, int n, const Run& run) {
  alignas(64) double inb[NIN][kCoeffBlock * kMaxBlockElem];
  alignas(64) double outb[NOUT][kCoeffBlock * kMaxBlockElem];
  std::array<const double*, NIN> pd;
  std::array<double*, NOUT> od;
  const bool avx2 = cpu_has_avx2_fma();
  for (int i = 0; i < NIN; ++i) {
    widen_dense(avx2, p[i], n * in_elem[i], inb[i]);
    pd[i] = inb[i];
  }
  for (int j = 0; j < NOUT; ++j) od[j] = outb[j];
  run(pd, od, n);
  for (int j = 0; j < NOUT; ++j) narrow_dense(avx2, outb[j], n * out_elem[j], o[j]);
}

// One op's block function as plain function pointers, by dtype: float64(operand pointers, output
// pointers, n) over one block of n elements, and float32 the same for float32 operands (null
// where the block function has no float32 overload). run_blocks is then compiled once per operand
// count, not once per op.
template <int NIN, int NOUT>
struct BlockFunctions {
  void (*float64)(const std::array<const double*, NIN>&, const std::array<double*, NOUT>&, int);
  void (*float32)(const std::array<const float*, NIN>&, const std::array<float*, NOUT>&, int);
};

// ... of run, a TORCHLIE_BLOCK_CALL (batch/ops.h): a lambda without captures, whose return type
// fails to form for operand types the block function does not take
template <int NIN, int NOUT, class Run>
BlockFunctions<NIN, NOUT> block_functions(Run run) {
  BlockFunctions<NIN, NOUT> fns{run, nullptr};
  if constexpr (std::is_invocable_v<Run&, const std::array<const float*, NIN>&, const std::array<float*, NOUT>&, int>)
    fns.float32 = run;
  return fns;
}

// A block function over the batch (float / double operands, contiguous, of one batch shape),
// split across the threads, kCoeffBlock elements a call; operand i advances by in_elem[i] entries
// an element and output j by out_elem[j]. float32 blocks run through the float64 function where
// there is no float32 one (the heavy SL3 / Aff2 bodies, whose time the widening does not change)
// and, on x86, on a CPU without AVX2+FMA (the block functions have no float32 baseline instance
// there, simd/dispatch.h): each block is widened into stack buffers, run, and its outputs rounded
// back. The lane bodies compute in double for either dtype, so the results are those of a float32
// instance (the widening is exact, the rounding the one its store applies).
template <int NIN, int NOUT>
void run_blocks(int64_t grain, const std::array<at::Tensor, NIN>& ins, const std::array<int64_t, NIN>& in_elem,
                std::array<at::Tensor, NOUT>& outs, const std::array<int64_t, NOUT>& out_elem,
                const BlockFunctions<NIN, NOUT>& fns) {
  const int64_t B = outs[0].numel() / out_elem[0];
  AT_DISPATCH_FLOATING_TYPES(ins[0].scalar_type(), "block", [&] {
    std::array<const scalar_t*, NIN> ip;
    std::array<scalar_t*, NOUT> op;
    for (int i = 0; i < NIN; ++i) ip[i] = ins[i].template const_data_ptr<scalar_t>();
    for (int j = 0; j < NOUT; ++j) op[j] = outs[j].template mutable_data_ptr<scalar_t>();
    constexpr bool kFloat32 = std::is_same_v<scalar_t, float>;
    const bool widened = kFloat32 && (!fns.float32 || (TORCHLIE_X86 && !cpu_has_avx2_fma()));
    if (widened) check_widened_block_operands<NIN, NOUT>(in_elem, out_elem);
    at::parallel_for(0, B, grain, [&](int64_t b0, int64_t b1) {
      for (int64_t s = b0; s < b1; s += kCoeffBlock) {
        const int n = static_cast<int>(std::min<int64_t>(kCoeffBlock, b1 - s));
        std::array<const scalar_t*, NIN> p;
        std::array<scalar_t*, NOUT> o;
        for (int i = 0; i < NIN; ++i) p[i] = ip[i] + s * in_elem[i];
        for (int j = 0; j < NOUT; ++j) o[j] = op[j] + s * out_elem[j];
        if constexpr (kFloat32) {
          if (widened)
            run_block_widened<NIN, NOUT>(p, in_elem, o, out_elem, n, fns.float64);
          else
            fns.float32(p, o, n);
        } else {
          fns.float64(p, o, n);
        }
      }
    });
  });
}

}  // namespace torchlie
