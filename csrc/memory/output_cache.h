// Output buffers of the CPU kernels: a bounded cache of large, already-faulted blocks.
//
// Why: glibc serves large allocations with fresh mmap pages (above a threshold that starts at
// 128 KiB and rises with what the process frees, up to 32 MiB; posix_memalign's over-request
// also keeps a freed heap block from fitting the next request of the same size), and every
// fresh 4 KiB page is zero-filled on first touch. On the CI VM that costs ~0.8 us per page
// (~5 GB/s): a float64 SE3 exp at B = 262144 writes a 32 MiB output, 8192 faults, ~6.5 ms, for a
// kernel that takes ~1.5 ms. A training loop allocates the same output sizes every iteration,
// so a freed output block kept (resident) and handed to the next same-sized request removes
// that cost: the pattern of PyTorch's CUDA caching allocator, for the blocks of this library's
// own outputs only (>= kMinCachedBytes, the rest goes to c10's CPU allocator unchanged).
//
// The cache holds at most `limit` bytes of free blocks (default 1 GiB, environment variable
// TORCHLIE_OUTPUT_CACHE_MB, torchlie.set_output_cache_limit; 0 disables it), evicting the least
// recently freed first. Live outputs are ordinary CPU tensors (resizable through the same
// allocator) and are reported to the profiler's memory tracking as allocations and frees, like
// c10's CPU allocator does.
#pragma once
#include <ATen/core/Tensor.h>

#include <cstddef>
#include <cstdint>

namespace torchlie {

// at::empty(sizes, options) for a CPU output or temporary of the kernels, contiguous.
at::Tensor new_output(at::IntArrayRef sizes, const at::TensorOptions& options);

struct OutputCacheInfo {
  std::size_t limit_bytes;    // most bytes of free blocks kept
  std::size_t cached_bytes;   // free blocks held now
  std::size_t cached_blocks;
  std::size_t live_bytes;     // blocks of this cache held by live tensors
  std::uint64_t hits;         // requests served by a cached block
  std::uint64_t misses;       // requests that allocated a new block
};

OutputCacheInfo output_cache_info();
// Sets the limit (bytes; 0 disables caching) and evicts down to it; returns the previous limit.
std::size_t set_output_cache_limit(std::size_t bytes);
// Frees every cached free block (live outputs are unaffected).
void empty_output_cache();

}  // namespace torchlie
