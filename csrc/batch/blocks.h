// The groups' whole-element block functions (groups/<group>/*_blocks.cpp: kCoeffBlock elements
// at a time, in double) over the batch split across the threads, and the concepts that
// ask what a group provides beyond its per-element formulas.
#pragma once
#include <ATen/core/Tensor.h>
#include <ATen/Parallel.h>

#include <array>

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
// o): the operands widened into stack buffers, the outputs rounded back (Ops::over_blocks, after
// check_widened_block_operands)
template <int NIN, int NOUT, class Run>
void run_block_widened(const std::array<const float*, NIN>& p, const std::array<int64_t, NIN>& in_elem,
                       const std::array<float*, NOUT>& o, const std::array<int64_t, NOUT>& out_elem, int n, Run& run) {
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

// The block functions run over the batch split across the threads: f(first element, count).
template <class F>
void for_each_block(int64_t B, int64_t grain, F f) {
  at::parallel_for(0, B, grain, [&](int64_t b0, int64_t b1) {
    for (int64_t s = b0; s < b1; s += kCoeffBlock) f(s, static_cast<int>(std::min<int64_t>(kCoeffBlock, b1 - s)));
  });
}

}  // namespace torchlie
