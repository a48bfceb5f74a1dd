// Process-wide allocator settings, called first thing by the programs (the CLI, the kernel
// benchmarks). The filter's kernels allocate and free some megabytes of scratch per tile; with
// glibc's defaults each of those blocks goes back to the kernel (mmap above a threshold that
// slides with the sizes freed, the heap top trimmed above 128 KiB) and the next tile faults the
// pages in again: a third of a sweep's system time, and TLB shootdowns across the threads.
// Blocks under 8 MiB now come from the heap, and at most 8 MiB of free heap top stays resident per
// arena (docs/RESULTS.md, "Allocator settings"). No-op where the C library is not glibc.
#pragma once

namespace shiftstack {
void tune_allocator();
}
