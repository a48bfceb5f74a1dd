// Large blocks of memory kept from one sweep to the next (internal to the stream library).
//
// A sweep's rings and band buffers are some hundred MB at the widths the product is for. Freed
// at the end of every sweep (glibc hands blocks of 8 MiB and more back to the kernel), they were
// faulted in again by the next one: on the 2-core dev VM that first touch took 0.2-0.3 s of each
// 2 s sweep over 4 passes of 2048^2 (docs/RESULTS.md, "First touch"). A PreviewBuilder keeps
// them in a BlockPool instead. Before a sweep allocates, reserve() frees every kept block that
// the sweep will not take (it is told the sizes), so what the pool holds never exceeds what the
// sweep accounts for; take() then hands out a kept block of exactly the size asked for, or a new
// one. A Lease gives its block back when it goes.
#pragma once

#include <algorithm>
#include <cstddef>
#include <mutex>
#include <vector>

namespace shiftstack::stream {

// Bytes a block of `bytes` occupies: one of 8 MiB or more is held in whole 2 MiB pages (Linux
// transparent huge pages, asked for with madvise: 512x fewer page faults on first touch, fewer
// TLB misses), so its size is rounded up to whole pages; smaller ones come from the heap.
size_t block_footprint(size_t bytes);
// Whether a block of `bytes` comes from the heap (under 8 MiB) rather than huge pages of its own.
bool block_from_heap(size_t bytes);

class BlockPool {
 public:
  class Lease {
   public:
    Lease() = default;
    Lease(Lease&& o) noexcept { *this = static_cast<Lease&&>(o); }
    Lease& operator=(Lease&& o) noexcept;
    Lease(const Lease&) = delete;
    Lease& operator=(const Lease&) = delete;
    ~Lease() { reset(); }
    void* get() const { return p_; }
    size_t bytes() const { return bytes_; }
    void reset();  // gives the block back (to its pool, or frees it where it has none)

   private:
    friend class BlockPool;
    BlockPool* pool_ = nullptr;
    void* p_ = nullptr;
    size_t bytes_ = 0;
  };

  BlockPool() = default;
  BlockPool(const BlockPool&) = delete;
  BlockPool& operator=(const BlockPool&) = delete;
  ~BlockPool();  // frees the kept blocks (every lease must have been given back)

  // Frees every kept block not matched by one of `sizes` (a multiset: each size matches one
  // block of exactly that many bytes).
  void reserve(const std::vector<size_t>& sizes);
  // A block of `bytes` (at least 1), uninitialised: a kept one of exactly that size, or new.
  Lease take(size_t bytes);
  // A block that no pool keeps: freed when the lease goes.
  static Lease own(size_t bytes);
  // Frees every kept block.
  void release();
  size_t kept_bytes() const;
  long allocations() const;  // blocks allocated by take() since the pool was made

 private:
  struct Block {
    void* p;
    size_t bytes;
  };
  void give(void* p, size_t bytes);
  mutable std::mutex mu_;
  std::vector<Block> kept_;
  long allocations_ = 0;
};

// An array of T in a leased block.
template <class T>
class PooledArray {
 public:
  // n elements, each set to `fill`, from `pool` (or owned where pool is null).
  void assign(BlockPool* pool, size_t n, T fill) {
    lease_.reset();
    lease_ = pool ? pool->take(n * sizeof(T)) : BlockPool::own(n * sizeof(T));
    n_ = n;
    std::fill(data(), data() + n, fill);
  }
  T* data() { return static_cast<T*>(lease_.get()); }
  const T* data() const { return static_cast<const T*>(lease_.get()); }
  size_t size() const { return n_; }
  T& operator[](size_t i) { return data()[i]; }

 private:
  BlockPool::Lease lease_;
  size_t n_ = 0;
};

}  // namespace shiftstack::stream
