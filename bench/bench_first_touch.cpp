// What a first touch of fresh anonymous memory costs on this machine, per 4 KiB of it, for the
// filter's allocator settings to be read against (docs/RESULTS.md, "First touch in small runs"):
// 32 MiB mapped, one byte written in every 4 KiB page, unmapped; in 4 KiB pages (one page fault
// each), advised for transparent huge pages (one fault per 2 MiB, where the kernel grants them),
// and mapped in whole by MADV_POPULATE_WRITE before the writes (the call timed too). Counter:
// microseconds per 4 KiB page.
#include <benchmark/benchmark.h>
#include <sys/mman.h>

#include <chrono>
#include <cstddef>
#include <cstdint>

#ifndef MADV_POPULATE_WRITE
#define MADV_POPULATE_WRITE 23
#endif

namespace {

constexpr size_t kBytes = size_t(32) << 20, kPage = 4096, kHuge = size_t(2) << 20;

enum class How { Pages4K, Huge, Populate };

void touch(benchmark::State& state, How how) {
  double total = 0;
  for (auto _ : state) {
    // 2 MiB more, so that an aligned 32 MiB lies inside
    char* m = static_cast<char*>(
        mmap(nullptr, kBytes + kHuge, PROT_READ | PROT_WRITE, MAP_PRIVATE | MAP_ANONYMOUS, -1, 0));
    if (m == MAP_FAILED) {
      state.SkipWithError("mmap failed");
      return;
    }
    char* p = reinterpret_cast<char*>((reinterpret_cast<uintptr_t>(m) + kHuge - 1) / kHuge * kHuge);
    if (how == How::Huge && madvise(p, kBytes, MADV_HUGEPAGE) != 0) {
      state.SkipWithError("MADV_HUGEPAGE refused");
      munmap(m, kBytes + kHuge);
      return;
    }
    const auto t0 = std::chrono::steady_clock::now();  // the mapping in and the writes
    if (how == How::Populate && madvise(p, kBytes, MADV_POPULATE_WRITE) != 0) {
      state.SkipWithError("MADV_POPULATE_WRITE refused (Linux before 5.14)");
      munmap(m, kBytes + kHuge);
      return;
    }
    for (size_t i = 0; i < kBytes; i += kPage) p[i] = 1;
    benchmark::DoNotOptimize(p);
    const double t = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    state.SetIterationTime(t);
    total += t;
    munmap(m, kBytes + kHuge);
  }
  state.counters["us_per_4KiB"] =
      total * 1e6 / (double(kBytes / kPage) * double(state.iterations()));
}

void BM_FirstTouch4KiBPages(benchmark::State& s) {
  touch(s, How::Pages4K);
}
void BM_FirstTouchHugePages(benchmark::State& s) {
  touch(s, How::Huge);
}
void BM_FirstTouchPopulated(benchmark::State& s) {
  touch(s, How::Populate);
}

}  // namespace

BENCHMARK(BM_FirstTouch4KiBPages)->Unit(benchmark::kMillisecond)->UseManualTime();
BENCHMARK(BM_FirstTouchHugePages)->Unit(benchmark::kMillisecond)->UseManualTime();
BENCHMARK(BM_FirstTouchPopulated)->Unit(benchmark::kMillisecond)->UseManualTime();
BENCHMARK_MAIN();
