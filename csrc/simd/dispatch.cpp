// The run-time SIMD level (simd/dispatch.h).
#include "simd/dispatch.h"

#include <cstdlib>

namespace torchlie {

// Runtime dispatch on the CPU: the same loop bodies compiled for AVX-512, AVX2+FMA and baseline
// x86-64 (explicit feature tests: GCC's target_clones("arch=...") keys on the CPU model name,
// which virtual machines often hide; __builtin_cpu_supports also checks that the OS saves the
// vector state).
int simd_level() {
#if TORCHLIE_X86
  static const int level = [] {
    if (std::getenv("TORCHLIE_DISABLE_AVX2") || !__builtin_cpu_supports("avx2") || !__builtin_cpu_supports("fma"))
      return int{kSimdBaseline};
    if (std::getenv("TORCHLIE_DISABLE_AVX512") || !__builtin_cpu_supports("avx512f") ||
        !__builtin_cpu_supports("avx512dq") || !__builtin_cpu_supports("avx512vl") ||
        !__builtin_cpu_supports("avx512bw"))
      return int{kSimdAvx2};
    return int{kSimdAvx512};
  }();
  return level;
#else
  return kSimdBaseline;  // other architectures: the baseline bodies (auto-vectorised for their SIMD)
#endif
}

}  // namespace torchlie
