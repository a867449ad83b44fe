// The groups' whole-element block functions (groups/<group>/*_blocks.cpp: kCoeffBlock elements
// at a time, in double) over the batch split across the threads, and the concepts that
// ask what a group provides beyond its per-element formulas.
#pragma once
#include <ATen/core/Tensor.h>
#include <ATen/Parallel.h>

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
// (the float32 path widens a block of each operand into a stack buffer of this size, batch/ops.h)
constexpr int kMaxBlockElem = 21;

// The block functions run over the batch split across the threads: f(first element, count).
template <class F>
void for_each_block(int64_t B, int64_t grain, F f) {
  at::parallel_for(0, B, grain, [&](int64_t b0, int64_t b1) {
    for (int64_t s = b0; s < b1; s += kCoeffBlock) f(s, static_cast<int>(std::min<int64_t>(kCoeffBlock, b1 - s)));
  });
}

}  // namespace torchlie
