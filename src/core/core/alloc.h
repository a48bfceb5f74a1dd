// Process-wide allocator settings, called first thing by the programs (the CLI, the kernel
// benchmarks). The filter's kernels allocate and free some megabytes of scratch per tile; with
// glibc's defaults each of those blocks goes back to the kernel (mmap above a threshold that
// slides with the sizes freed, the heap top trimmed above 128 KiB) and the next tile faults the
// pages in again: a third of a sweep's system time, and TLB shootdowns across the threads.
// Blocks under 8 MiB now come from the heap, and at most 8 MiB of free heap top stays resident per
// arena (docs/RESULTS.md, "Allocator settings"). No-op where the C library is not glibc.
#pragma once

#include <cstddef>

namespace shiftstack {
// Blocks under kHeapBlockMax come from the heap once tune_allocator has run (its mmap threshold);
// larger ones from mmap, held in whole kHugePageBytes pages where they are the stream's pool's.
inline constexpr size_t kHeapBlockMax = size_t(8) << 20, kHugePageBytes = size_t(2) << 20;

void tune_allocator();

// Lets each arena keep up to `bytes` of free heap top resident (never less than tune_allocator's
// 8 MiB; blocks of 8 MiB or more still come from mmap and go back when freed). A sweep passes one
// worker's planned kernel scratch (and, until its blocks are allocated, those too: see
// advise_thread_heap): where a tile's scratch is more than the 8 MiB, the
// heap top freed at the tile's end was returned to the kernel and the next tile faulted it in
// again (16 passes of 1024^2: 131 k page faults against 9 k, 1.4x the sweep's time;
// docs/RESULTS.md, "Allocator settings"). That memory is within the sweep's budget, which counts
// the scratch of every worker. No-op where the C library is not glibc.
void keep_free_heap(size_t bytes);

// Advises the next `bytes` of this thread's malloc arena (the free space at its top, where a
// sweep's first blocks and a tile's scratch are carved from) to be mapped in 2 MiB transparent
// huge pages when first touched, instead of one 4 KiB page fault at a time. Nothing is touched or
// kept: the memory is the heap's, free, as before. On the 2-core dev VM a 4 KiB fault costs ~8
// us (build/bench_first_touch), and the first sweep of a small run faulted some thousand pages in
// (docs/RESULTS.md, "First touch in small runs"). Once per thread for a size (a thread-local
// high-water mark); a no-op unless the kernel gives huge pages on advice only ("madvise" mode:
// "always" needs no advice, "never" takes none) and tune_allocator has run (blocks under 8 MiB from
// the heap). Callers keep the advised bytes within what keep_free_heap lets the arena keep.
void advise_thread_heap(size_t bytes);
}  // namespace shiftstack
