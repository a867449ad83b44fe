// The one non-finite test of the library: NaN or +-Inf, by the exponent bits.
#pragma once
#include <cstdint>
#include <cstring>

namespace torchlie {

// The exponent bits of x plus 2^52: bit 63 is set exactly when x is NaN or +-Inf. OR the terms of
// several entries and test bit 63: AND, ADD and OR vectorise (SSE2 has no 64-bit compare) and
// leave no floating-point dependency chain (a running sum of x * 0 costs one add latency per entry).
inline uint64_t nonfinite_bits(double x) {
  uint64_t u;
  std::memcpy(&u, &x, sizeof u);
  return (u & 0x7ff0000000000000ull) + 0x0010000000000000ull;
}

// Does x[0..n) hold a NaN or +-Inf?
inline bool has_nonfinite(const double* x, int64_t n) {
  uint64_t acc = 0;
  for (int64_t e = 0; e < n; ++e) acc |= nonfinite_bits(x[e]);
  return (acc >> 63) != 0;
}

}  // namespace torchlie
