#include "core/alloc.h"

#include <algorithm>
#include <cstdlib>  // defines __GLIBC__ where it is glibc
#if defined(__GLIBC__)
#include <malloc.h>
#endif

namespace shiftstack {

namespace {
constexpr size_t kMiB = size_t(1) << 20;
constexpr size_t kLeastKept = 8 * kMiB;
}  // namespace

void tune_allocator() {
#if defined(__GLIBC__)
  mallopt(M_MMAP_THRESHOLD, int(kLeastKept));
  mallopt(M_TRIM_THRESHOLD, int(kLeastKept));
#endif
}

void keep_free_heap(size_t bytes) {
#if defined(__GLIBC__)
  // a quarter more than asked: the arena's own headers and the blocks' rounding
  const size_t keep = std::max(kLeastKept, bytes + bytes / 4);
  mallopt(M_TRIM_THRESHOLD, int(std::min(keep, size_t(1) << 30)));
#else
  (void)bytes;
#endif
}

}  // namespace shiftstack
