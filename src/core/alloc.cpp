#include "core/alloc.h"

#include <algorithm>
#include <atomic>
#include <cstdint>
#include <cstdio>
#include <cstdlib>  // defines __GLIBC__ where it is glibc
#include <cstring>
#include <utility>
#include <vector>
#if defined(__GLIBC__)
#include <malloc.h>
#endif
#if defined(__linux__)
#include <sys/mman.h>
#endif

namespace shiftstack {

namespace {
constexpr size_t kLeastKept = kHeapBlockMax;  // the mmap threshold and the least free top kept
constexpr size_t kHugePage = kHugePageBytes;
// Set by tune_allocator where the kernel gives transparent huge pages only to memory advised so
// (and blocks under kLeastKept come from the heap, as advise_thread_heap needs).
std::atomic<bool> g_advise{false};

bool huge_pages_on_advice() {
#if defined(__linux__) && defined(MADV_HUGEPAGE)
  std::FILE* f = std::fopen("/sys/kernel/mm/transparent_hugepage/enabled", "r");
  if (!f) return false;
  char line[128] = {};
  const bool got = std::fgets(line, sizeof line, f) != nullptr;
  std::fclose(f);
  return got && std::strstr(line, "[madvise]") != nullptr;
#else
  return false;
#endif
}
}  // namespace

void advise_thread_heap(size_t bytes) {
#if defined(__GLIBC__) && defined(__linux__) && defined(MADV_HUGEPAGE)
  thread_local size_t advised = 0;
  if (bytes <= advised || !g_advise.load(std::memory_order_relaxed)) return;
  // Pieces under the mmap threshold, so from this thread's arena: carved one after another from
  // its free top (where no free block inside the heap fits them), then given back to it.
  const size_t piece = kLeastKept - kHugePage / 4;
  std::vector<std::pair<char*, size_t>> pieces;
  pieces.reserve((bytes + piece - 1) / piece);
  for (size_t got = 0; got < bytes; got += piece) {
    const size_t n = std::min(piece, bytes - got);
    char* p = static_cast<char*>(std::malloc(n));
    if (!p) break;
    pieces.push_back({p, n});
  }
  // Neighbouring pieces are one range (a block header between them): advise its whole 2 MiB
  // pages. Nothing is touched; a page advised and already mapped in 4 KiB pages stays so.
  std::vector<std::pair<char*, size_t>> ranges(pieces);
  std::sort(ranges.begin(), ranges.end());
  size_t last = 0;
  for (size_t i = 1; i < ranges.size(); ++i) {
    char* end = ranges[last].first + ranges[last].second;
    if (ranges[i].first >= end && ranges[i].first <= end + 64)
      ranges[last].second = size_t(ranges[i].first + ranges[i].second - ranges[last].first);
    else
      ranges[++last] = ranges[i];
  }
  if (!ranges.empty()) ranges.resize(last + 1);
  for (const auto& [p, n] : ranges) {
    const uintptr_t a = reinterpret_cast<uintptr_t>(p), b = a + n;
    const uintptr_t h0 = (a + kHugePage - 1) / kHugePage * kHugePage,
                    h1 = b / kHugePage * kHugePage;
    if (h1 > h0) madvise(reinterpret_cast<void*>(h0), h1 - h0, MADV_HUGEPAGE);  // a hint
  }
  for (auto it = pieces.rbegin(); it != pieces.rend(); ++it) std::free(it->first);
  advised = bytes;
#else
  (void)bytes;
#endif
}

void tune_allocator() {
#if defined(__GLIBC__)
  g_advise = huge_pages_on_advice();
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
