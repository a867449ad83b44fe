// Argument validation of the registered ops, with the public API's messages: ValueError for shapes
// ("expected a tangent of shape (..., 6), got ..."), TypeError for dtypes; and the shape helpers
// (batch shapes, broadcasting) the kernels use. Every check runs before a kernel reads memory.
#pragma once
#include <ATen/core/Tensor.h>
#include <c10/util/Exception.h>

#include <algorithm>
#include <sstream>
#include <string>
#include <vector>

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

// An operand whose batch shape must be exactly `batch` (a backward op's saved tensors)
inline void check_batch(const char* g, const char* op, const at::Tensor& t, int trailing, at::IntArrayRef batch,
                        const char* what) {
  TORCH_CHECK_VALUE(batch_of(t, trailing).equals(batch), g, ".", op, ": expected a ", what, " with the batch shape ",
                    shape_str(batch), ", got ", shape_str(t.sizes()));
}

// A backward op's incoming gradient: floating point, on the device of the op's first operand, and
// exactly the shape of the forward output (its dtype may differ: the kernels convert it).
inline void check_gradient(const char* g, const char* op, const at::Tensor& first, const at::Tensor& grad,
                           at::IntArrayRef shape) {
  check_dtype(g, op, grad, "gradient");
  TORCH_CHECK_VALUE(grad.device() == first.device(), g, ".", op, ": arguments must be on the same device, got ",
                    first.device(), " and ", grad.device());
  TORCH_CHECK_VALUE(grad.sizes().equals(shape), g, ".", op, ": expected a gradient of shape ", shape_str(shape),
                    ", got ", shape_str(grad.sizes()));
}

inline int64_t numel_of(at::IntArrayRef batch) {
  int64_t n = 1;
  for (auto s : batch) n *= s;
  return n;
}

}  // namespace torchlie
