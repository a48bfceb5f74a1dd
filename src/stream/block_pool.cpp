#include "block_pool.h"

#include <cstdlib>
#include <new>

#include "core/alloc.h"
#if defined(__linux__)
#include <sys/mman.h>
#endif

namespace shiftstack::stream {

namespace {
constexpr size_t kHugePage = kHugePageBytes, kHugeMin = kHeapBlockMax;  // core/alloc.h

void* allocate(size_t bytes) {
  const size_t n = block_footprint(bytes);
  void* p = n == bytes ? std::malloc(n) : std::aligned_alloc(kHugePage, n);
  if (!p) throw std::bad_alloc();
#if defined(__linux__) && defined(MADV_HUGEPAGE)
  if (n != bytes) madvise(p, n, MADV_HUGEPAGE);  // a hint: where refused, 4 KiB pages
#endif
  return p;
}
}  // namespace

size_t block_footprint(size_t bytes) {
  bytes = std::max<size_t>(bytes, 1);
  return bytes >= kHugeMin ? (bytes + kHugePage - 1) / kHugePage * kHugePage : bytes;
}

bool block_from_heap(size_t bytes) {
  return std::max<size_t>(bytes, 1) < kHugeMin;
}

BlockPool::Lease& BlockPool::Lease::operator=(Lease&& o) noexcept {
  if (this != &o) {
    reset();
    pool_ = o.pool_;
    p_ = o.p_;
    bytes_ = o.bytes_;
    o.pool_ = nullptr;
    o.p_ = nullptr;
    o.bytes_ = 0;
  }
  return *this;
}

void BlockPool::Lease::reset() {
  if (p_) {
    if (pool_)
      pool_->give(p_, bytes_);
    else
      std::free(p_);
  }
  pool_ = nullptr;
  p_ = nullptr;
  bytes_ = 0;
}

BlockPool::~BlockPool() {
  release();
}

void BlockPool::reserve(const std::vector<size_t>& sizes) {
  std::lock_guard<std::mutex> lock(mu_);
  std::vector<size_t> want(sizes);
  for (size_t& s : want) s = std::max<size_t>(s, 1);
  std::vector<Block> keep;
  for (const Block& b : kept_) {
    const auto it = std::find(want.begin(), want.end(), b.bytes);
    if (it != want.end()) {
      want.erase(it);
      keep.push_back(b);
    } else
      std::free(b.p);
  }
  kept_.swap(keep);
}

BlockPool::Lease BlockPool::take(size_t bytes) {
  bytes = std::max<size_t>(bytes, 1);
  Lease l;
  l.pool_ = this;
  l.bytes_ = bytes;
  {
    std::lock_guard<std::mutex> lock(mu_);
    for (size_t i = 0; i < kept_.size(); ++i)
      if (kept_[i].bytes == bytes) {
        l.p_ = kept_[i].p;
        kept_.erase(kept_.begin() + long(i));
        return l;
      }
    ++allocations_;
  }
  l.p_ = allocate(bytes);
  return l;
}

BlockPool::Lease BlockPool::own(size_t bytes) {
  Lease l;
  l.bytes_ = std::max<size_t>(bytes, 1);
  l.p_ = allocate(l.bytes_);
  return l;
}

void BlockPool::release() {
  std::lock_guard<std::mutex> lock(mu_);
  for (const Block& b : kept_) std::free(b.p);
  kept_.clear();
}

size_t BlockPool::kept_bytes() const {
  std::lock_guard<std::mutex> lock(mu_);
  size_t n = 0;
  for (const Block& b : kept_) n += block_footprint(b.bytes);
  return n;
}

long BlockPool::allocations() const {
  std::lock_guard<std::mutex> lock(mu_);
  return allocations_;
}

void BlockPool::give(void* p, size_t bytes) {
  std::lock_guard<std::mutex> lock(mu_);
  kept_.push_back({p, bytes});
}

}  // namespace shiftstack::stream
