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
// float: the same test on the float's exponent (bit 31), moved to bit 63
inline uint64_t nonfinite_bits(float x) {
  uint32_t u;
  std::memcpy(&u, &x, sizeof u);
  return static_cast<uint64_t>((u & 0x7f800000u) + 0x00800000u) << 32;
}

// Does x[0..n) hold a NaN or +-Inf?
template <class T>
__attribute__((always_inline)) inline bool has_nonfinite(const T* x, int64_t n) {
  uint64_t acc = 0;
  for (int64_t e = 0; e < n; ++e) acc |= nonfinite_bits(x[e]);
  return (acc >> 63) != 0;
}

// Bit l set: element l of x (n <= 64 elements of m contiguous entries) holds a NaN or +-Inf. The
// block is tested as a whole first (one OR over its n m entries, which vectorises), and element by
// element only when that finds one.
template <class T>
__attribute__((always_inline)) inline uint64_t nonfinite_elements(const T* x, int n, int m) {
  if (!has_nonfinite(x, static_cast<int64_t>(n) * m)) return 0;
  uint64_t bad = 0;
  for (int l = 0; l < n; ++l) bad |= static_cast<uint64_t>(has_nonfinite(x + l * m, m)) << l;
  return bad;
}

}  // namespace torchlie
