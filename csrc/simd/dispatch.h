// The one SIMD dispatch mechanism: the instruction-set level picked once at run time, the target
// attributes, and simd_dispatch<Body>, which compiles a body for AVX-512, AVX2+FMA and baseline
// x86-64 and calls the instance for the running CPU. Every vectorised kernel of the library (the
// groups' block functions, groups/<group>/*_blocks.cpp, and the generic loop, batch/loop.h) goes
// through it.
#pragma once
#include <cstdint>

// x86: AVX2+FMA bodies chosen at run time; elsewhere (or with -DTORCHLIE_X86=0) the baseline only
#ifndef TORCHLIE_X86
#if defined(__x86_64__) || defined(__i386__)
#define TORCHLIE_X86 1
#else
#define TORCHLIE_X86 0
#endif
#endif

namespace torchlie {

constexpr int kCoeffBlock = 64;  // elements per block: fits L1 with its inputs and outputs
// Every lane loop runs over a multiple of kLaneStep lanes (the AVX-512 width in doubles; a
// multiple of the AVX2 and SSE2 widths too), its inputs padded with harmless values, so that every
// element goes through the same vector code: an epilogue (scalar, or narrower vectors) may contract
// multiply-adds differently, and an element's result would then depend on its position in the batch.
constexpr int kLaneStep = 8;
inline int padded_lanes(int n) { return (n + kLaneStep - 1) & ~(kLaneStep - 1); }

// The SIMD level the block functions (and the generic per-element loop, batch/loop.h) run at,
// picked once at run time from the CPU: each is compiled for baseline x86-64, for AVX2+FMA and for AVX-512
// (F/DQ/VL/BW, 512-bit vectors preferred: the lane loops run eight doubles a step). The same
// arithmetic in every body (the lane loops are written once; multiply-add contraction is the
// only difference, and AVX2 and AVX-512 contract alike). TORCHLIE_DISABLE_AVX512=1 caps the
// level at AVX2, TORCHLIE_DISABLE_AVX2=1 forces the baseline (the tests compare all three).
enum SimdLevel : int { kSimdBaseline = 0, kSimdAvx2 = 1, kSimdAvx512 = 2 };
int simd_level();
inline bool cpu_has_avx2_fma() { return simd_level() >= kSimdAvx2; }
inline bool cpu_has_avx512() { return simd_level() >= kSimdAvx512; }
#if TORCHLIE_X86
#define TORCHLIE_TARGET_AVX2 __attribute__((target("avx2,fma")))
#define TORCHLIE_TARGET_AVX512 \
  __attribute__((target("avx512f,avx512dq,avx512vl,avx512bw,avx2,fma,prefer-vector-width=512")))
#else
#define TORCHLIE_TARGET_AVX2
#define TORCHLIE_TARGET_AVX512
#endif


// A Body is a struct with two static, always_inline functions of the same arguments:
//   simd(args...)      the body of the AVX2 and AVX-512 instances,
//   baseline(args...)  the body of the baseline instance (no intrinsics).
// Each instance below is a separate out-of-line function with its target attribute, so the
// inlined body's loops are vectorised for that target.
#if TORCHLIE_X86
template <class Body, class... A>
TORCHLIE_TARGET_AVX512 __attribute__((noinline)) void run_avx512(A... a) {
  Body::simd(a...);
}
template <class Body, class... A>
TORCHLIE_TARGET_AVX2 __attribute__((noinline)) void run_avx2(A... a) {
  Body::simd(a...);
}
#endif
template <class Body, class... A>
__attribute__((noinline)) void run_baseline(A... a) {
  Body::baseline(a...);
}
// The instances a Body is compiled for on x86, and the one dispatch over them: the running
// CPU's level picks the widest instance it can run.
//   kAllInstances     AVX-512, AVX2+FMA and baseline (simd_dispatch),
//   kNoAvx512         AVX2+FMA and baseline; AVX-512 CPUs run the AVX2 one (simd_dispatch_avx2:
//                     bodies the compiler vectorises within one element only, such as
//                     project_normal_equations' backward, a point at a time, for which 512-bit
//                     registers buy nothing; both instances gave the same bits in the same time),
//   kNoBaseline       AVX-512 and AVX2+FMA (simd_dispatch_float32: the groups' float32 block
//                     bodies; a CPU without AVX2+FMA runs float32 blocks widened to double through
//                     the float64 baseline instance, run_blocks in batch/blocks.h, as the
//                     per-element loop does at that level, batch/loop.h, so the baseline code of
//                     a block function is compiled once, not once per dtype).
// Elsewhere the baseline instance is the only one, whatever the set.
enum SimdInstances { kAllInstances, kNoAvx512, kNoBaseline };
template <class Body, SimdInstances I, class... A>
inline void dispatch_instances(A... a) {
#if TORCHLIE_X86
  const int level = simd_level();
  if constexpr (I != kNoAvx512)
    if (level >= kSimdAvx512) return run_avx512<Body>(a...);
  if (level >= kSimdAvx2) return run_avx2<Body>(a...);
  if constexpr (I == kNoBaseline)
    __builtin_trap();  // (never reached: run_blocks widens float32 at the baseline level)
  else
    run_baseline<Body>(a...);
#else
  run_baseline<Body>(a...);
#endif
}
template <class Body, class... A>
inline void simd_dispatch(A... a) {
  dispatch_instances<Body, kAllInstances>(a...);
}
template <class Body, class... A>
inline void simd_dispatch_avx2(A... a) {
  dispatch_instances<Body, kNoAvx512>(a...);
}
template <class Body, class... A>
inline void simd_dispatch_float32(A... a) {
  dispatch_instances<Body, kNoBaseline>(a...);
}

// The Body of every block function: one expression, the same code in every instance; in it,
// Staging names the four-element staging primitives of the instance (simd/lanes.h: StagingAvx2
// in simd, StagingPortable in baseline) for the lane bodies that take them as a parameter:
//   template <class T> TORCHLIE_LANE_BODY(ExpBody, (const T* v, T* X, int n), exp_lanes<T, Staging>(v, X, n));
#define TORCHLIE_LANE_BODY(Name, params, ...)                                      \
  struct Name {                                                                    \
    TORCHLIE_TARGET_AVX2 __attribute__((always_inline)) static void simd params {  \
      using Staging [[maybe_unused]] = StagingAvx2;                               \
      __VA_ARGS__;                                                                 \
    }                                                                              \
    __attribute__((always_inline)) static void baseline params {                  \
      using Staging [[maybe_unused]] = StagingPortable;                           \
      __VA_ARGS__;                                                                 \
    }                                                                              \
  }

}  // namespace torchlie
