// How the kernel translation units hand their kernels to the one registration unit
// (library/registration.cpp, the only one that includes <torch/library.h>, whose parsing and
// boxing templates cost seconds per translation unit): each passes plain function pointers, by
// op name, to a KernelSink, whose implementation there calls torch::Library::impl. The dispatcher
// wraps a function pointer per signature (not per function, as TORCH_FN does), so the boxing code
// is compiled once for the whole library.
#pragma once
#include <ATen/core/Tensor.h>

#include <cstdint>
#include <optional>
#include <tuple>

namespace torchlie {

using at::Tensor;
using Tensor2 = std::tuple<Tensor, Tensor>;
using Tensor3 = std::tuple<Tensor, Tensor, Tensor>;
using Tensor4 = std::tuple<Tensor, Tensor, Tensor, Tensor>;
using Tensor5 = std::tuple<Tensor, Tensor, Tensor, Tensor, Tensor>;

// X(return type, parameter types...): every kernel signature of the library (a kernel of a new
// signature is a compile error in its translation unit until the signature is listed here)
#define TORCHLIE_KERNEL_SIGNATURES(X)                                             \
  X(Tensor, const Tensor&)                                                        \
  X(Tensor, const Tensor&, const Tensor&)                                         \
  X(Tensor, const Tensor&, const Tensor&, const Tensor&)                          \
  X(Tensor, const Tensor&, int64_t)                                               \
  X(Tensor, const Tensor&, const Tensor&, int64_t)                                \
  X(Tensor2, const Tensor&)                                                       \
  X(Tensor2, const Tensor&, const Tensor&, const Tensor&)                         \
  X(Tensor3, const Tensor&, const Tensor&, const Tensor&, const Tensor&)          \
  X(Tensor4, const Tensor&, const Tensor&, const Tensor&, const Tensor&, const Tensor&)           \
  X(Tensor4, const Tensor&, const Tensor&, const Tensor&, const Tensor&, const Tensor&, const Tensor&, \
    const Tensor&)                                                                                \
  X(Tensor5, const Tensor&, const Tensor&, const Tensor&, const Tensor&, const Tensor&, const Tensor&, \
    const Tensor&, const Tensor&)

class KernelSink {
 public:
  virtual ~KernelSink() = default;
#define TORCHLIE_SINK_ADD(R, ...) virtual void add(const char* name, R (*kernel)(__VA_ARGS__)) = 0;
  TORCHLIE_KERNEL_SIGNATURES(TORCHLIE_SINK_ADD)
#undef TORCHLIE_SINK_ADD
};

// The kernel units' entry points: add_cpu_kernels_<key> (library/cpu_<key>.cpp, one per group of
// library/groups.def), add_function_kernels (estimation/estimation.cpp, library/functions.def)
// and add_autograd_kernels (library/autograd.cpp).
#define TORCHLIE_GROUP(Type, key) void add_cpu_kernels_##key(KernelSink& sink);
#include "library/groups.def"
#undef TORCHLIE_GROUP
void add_function_kernels(KernelSink& sink);
void add_autograd_kernels(KernelSink& sink);

}  // namespace torchlie
