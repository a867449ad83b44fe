// The output cache (output_cache.h): why it exists and its contract are there.
#include "memory/output_cache.h"

#include <ATen/EmptyTensor.h>
#include <c10/core/Allocator.h>
#include <c10/core/CPUAllocator.h>
#include <c10/core/impl/alloc_cpu.h>

#include <pthread.h>

#include <cstdint>
#include <cstdlib>
#if defined(__GLIBC__)
#include <malloc.h>
#endif
#include <list>
#include <map>
#include <unordered_map>
#include <mutex>

namespace torchlie {
namespace {

// Below this, glibc serves requests from its heap (no fresh pages once the process runs) and
// the bookkeeping would cost more than it saves: c10's CPU allocator as before.
constexpr std::size_t kMinCachedBytes = 128 * 1024;
constexpr std::size_t kPage = 4096;
// a cached block serves a request it exceeds by at most 1/kSlackDivisor of the request, i.e. one
// of at least 8/9 of its size (rounded-up batches of a
// varying size reuse their block; a much larger block is left for a request of its size)
constexpr std::size_t kSlackDivisor = 8;

struct Block {
  void* ptr;
  std::size_t capacity;  // bytes allocated (a page multiple)
  std::size_t nbytes;    // bytes of the request it serves while live
};

class OutputCache final : public c10::Allocator {
 public:
  OutputCache() {
    limit_ = limit_from_environment();
    // a fork while another thread holds the lock (a DataLoader worker forked mid-free) must
    // not leave the child's copy locked
    pthread_atfork([] { instance().mutex_.lock(); }, [] { instance().mutex_.unlock(); },
                   [] { instance().mutex_.unlock(); });
  }

  // TORCHLIE_OUTPUT_CACHE_MB: a non-negative whole number of MiB (digits only); anything else
  // (a sign, an exponent, a hexadecimal prefix, a value whose bytes overflow) is reported and the
  // default of 1 GiB kept
  static std::size_t limit_from_environment() {
    constexpr std::size_t kDefaultMb = 1024;
    const char* s = std::getenv("TORCHLIE_OUTPUT_CACHE_MB");
    if (!s) return kDefaultMb << 20;
    std::size_t mb = 0;
    bool ok = *s != 0;
    for (const char* c = s; ok && *c; ++c) {
      ok = *c >= '0' && *c <= '9' && mb <= ((SIZE_MAX >> 20) - static_cast<std::size_t>(*c - '0')) / 10;
      if (ok) mb = mb * 10 + static_cast<std::size_t>(*c - '0');
    }
    if (ok) return mb << 20;
    TORCH_WARN("torchlie: TORCHLIE_OUTPUT_CACHE_MB=", s,
               " is not a non-negative whole number of MiB; the output cache keeps its default limit of ",
               kDefaultMb, " MiB");
    return kDefaultMb << 20;
  }

  // never destroyed: tensors can be freed after static destructors have run
  static OutputCache& instance() {
    static OutputCache* cache = new OutputCache();
    return *cache;
  }

  c10::DataPtr allocate(std::size_t n) override {
    if (n < kMinCachedBytes) return c10::GetCPUAllocator()->allocate(n);
    const std::size_t cap = (n + kPage - 1) / kPage * kPage;
    Block block{nullptr, 0, 0};
    {
      std::lock_guard<std::mutex> lock(mutex_);
      auto it = by_size_.lower_bound(cap);
      if (it != by_size_.end() && it->first - cap <= cap / kSlackDivisor) {
        block = *it->second;
        cached_bytes_ -= block.capacity;
        lru_.erase(it->second);
        by_size_.erase(it);
        ++hits_;
      } else {
        ++misses_;
      }
    }
    if (!block.ptr) {
      void* p = nullptr;
      try {
        p = c10::alloc_cpu(cap);
      } catch (const c10::Error&) {
        empty_cache();  // the cached blocks may be what stands in the way
        p = c10::alloc_cpu(cap);
      }
      block = Block{p, cap, 0};
    }
    block.nbytes = n;
    std::size_t live, reserved;
    {
      std::lock_guard<std::mutex> lock(mutex_);
      live_bytes_ += block.capacity;
      live_.emplace(block.ptr, block);
      live = live_bytes_;
      reserved = live_bytes_ + cached_bytes_;
    }
    if (c10::memoryProfilingEnabled())
      c10::reportMemoryUsageToProfiler(block.ptr, static_cast<int64_t>(n), live, reserved, c10::Device(c10::kCPU));
    // the context is the data pointer itself (a "simple" DataPtr, which copy-on-write clones,
    // torch._lazy_clone, require); release finds the block by it
    return {block.ptr, block.ptr, &OutputCache::release, c10::Device(c10::kCPU)};
  }

  c10::DeleterFnPtr raw_deleter() const override { return nullptr; }

  void copy_data(void* dest, const void* src, std::size_t count) const override {
    default_copy_data(dest, src, count);
  }

  OutputCacheInfo info() {
    std::lock_guard<std::mutex> lock(mutex_);
    return {limit_, cached_bytes_, lru_.size(), live_bytes_, hits_, misses_};
  }

  std::size_t set_limit(std::size_t bytes) {
    std::list<Block> evicted;
    std::size_t previous;
    {
      std::lock_guard<std::mutex> lock(mutex_);
      previous = limit_;
      limit_ = bytes;
      evict_locked(0, evicted);
    }
    free_blocks(evicted);
    return previous;
  }

  void empty_cache() {
    std::list<Block> evicted;
    {
      std::lock_guard<std::mutex> lock(mutex_);
      evicted.splice(evicted.end(), lru_);
      by_size_.clear();
      cached_bytes_ = 0;
    }
    free_blocks(evicted);
  }

 private:
  static void release(void* ptr) {
    OutputCache& cache = instance();
    Block b{nullptr, 0, 0};
    {
      std::lock_guard<std::mutex> lock(cache.mutex_);
      auto it = cache.live_.find(ptr);
      b = it->second;
      cache.live_.erase(it);
    }
    cache.give_back(b);
  }

  void give_back(const Block& b) {
    std::list<Block> evicted;
    std::size_t live, reserved;
    bool keep;
    {
      std::lock_guard<std::mutex> lock(mutex_);
      live_bytes_ -= b.capacity;
      keep = b.capacity <= limit_;
      if (keep) {
        evict_locked(b.capacity, evicted);
        lru_.push_back(b);
        by_size_.emplace(b.capacity, std::prev(lru_.end()));
        cached_bytes_ += b.capacity;
      }
      live = live_bytes_;
      reserved = live_bytes_ + cached_bytes_;
    }
    if (c10::memoryProfilingEnabled())
      c10::reportMemoryUsageToProfiler(b.ptr, -static_cast<int64_t>(b.nbytes), live, reserved, c10::Device(c10::kCPU));
    if (!keep) c10::free_cpu(b.ptr);
    free_blocks(evicted);
  }

  // removes the least recently freed blocks until `incoming` more bytes fit under the limit
  void evict_locked(std::size_t incoming, std::list<Block>& evicted) {
    while (!lru_.empty() && cached_bytes_ + incoming > limit_) {
      const Block& oldest = lru_.front();
      auto range = by_size_.equal_range(oldest.capacity);
      for (auto it = range.first; it != range.second; ++it)
        if (it->second == lru_.begin()) {
          by_size_.erase(it);
          break;
        }
      cached_bytes_ -= oldest.capacity;
      evicted.splice(evicted.end(), lru_, lru_.begin());
    }
  }

  static void free_blocks(const std::list<Block>& blocks) {
    for (const Block& b : blocks) c10::free_cpu(b.ptr);
  }

  std::mutex mutex_;
  std::size_t limit_ = 0;
  std::size_t cached_bytes_ = 0;
  std::size_t live_bytes_ = 0;
  std::uint64_t hits_ = 0, misses_ = 0;
  std::unordered_map<void*, Block> live_;                   // blocks held by tensors, by data pointer
  std::list<Block> lru_;                                     // free blocks, least recently freed first
  std::multimap<std::size_t, std::list<Block>::iterator> by_size_;  // the same, by capacity
};

}  // namespace

at::Tensor new_output(at::IntArrayRef sizes, const at::TensorOptions& options) {
  return at::detail::empty_generic(sizes, &OutputCache::instance(), c10::DispatchKeySet(c10::DispatchKey::CPU),
                                   c10::typeMetaToScalarType(options.dtype()), c10::MemoryFormat::Contiguous);
}

OutputCacheInfo output_cache_info() { return OutputCache::instance().info(); }

std::size_t set_output_cache_limit(std::size_t bytes) { return OutputCache::instance().set_limit(bytes); }

void empty_output_cache() {
  OutputCache::instance().empty_cache();
#if defined(__GLIBC__)
  malloc_trim(0);  // give the freed blocks' memory back to the system (glibc keeps heap pages)
#endif
}

}  // namespace torchlie
