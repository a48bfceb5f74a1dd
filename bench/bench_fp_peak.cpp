// The machine's float peak on one core, for the kernels' taps per second to be read against
// (docs/RESULTS.md, "bench_filter_kernel and the allocator; taps per cycle"): 16 independent
// chains of v = v * a + b on vectors of 16 floats, multiplies and adds apart (the kernels are
// compiled with contraction off, so they issue no fused multiply-adds either). AVX-512 where the
// CPU has it, else AVX2 (8 floats), else the benchmark says so and skips.
#include <benchmark/benchmark.h>

namespace {

typedef float V16 __attribute__((vector_size(64)));
typedef float V8 __attribute__((vector_size(32)));

// inlined into the two target functions below, so that each is compiled for its vector width
template <class Vec, int kLanes>
__attribute__((always_inline)) inline float chains(long iters) {
  Vec v[16];
  for (int i = 0; i < 16; ++i)
    for (int l = 0; l < kLanes; ++l) v[i][l] = 1.0f + 1e-3f * float(i);
  Vec a, b;
  for (int l = 0; l < kLanes; ++l) a[l] = 0.999999f, b[l] = 1e-7f;
  for (long k = 0; k < iters; ++k)
    for (int i = 0; i < 16; ++i) v[i] = v[i] * a + b;
  float sink = 0.0f;
  for (int i = 0; i < 16; ++i)
    for (int l = 0; l < kLanes; ++l) sink += v[i][l];
  return sink;
}
__attribute__((target("avx512f"))) float chains512(long iters) {
  return chains<V16, 16>(iters);
}
__attribute__((target("avx2"))) float chains256(long iters) {
  return chains<V8, 8>(iters);
}

void BM_FloatPeak(benchmark::State& state) {
  const bool avx512 = __builtin_cpu_supports("avx512f"), avx2 = __builtin_cpu_supports("avx2");
  if (!avx512 && !avx2) {
    state.SkipWithError("neither AVX-512 nor AVX2");
    return;
  }
  const long iters = 10000000;
  for (auto _ : state) {
    long n = iters;
    benchmark::DoNotOptimize(n);  // not a constant: each iteration runs the chains again
    benchmark::DoNotOptimize(avx512 ? chains512(n) : chains256(n));
  }
  // chains x (multiply + add) x lanes per iteration
  const double ops = double(iters) * 16 * 2 * (avx512 ? 16 : 8);
  state.counters["float_ops/s"] =
      benchmark::Counter(ops, benchmark::Counter::kIsIterationInvariantRate);
  state.SetLabel(avx512 ? "AVX-512" : "AVX2");
}

}  // namespace

BENCHMARK(BM_FloatPeak)->Unit(benchmark::kMillisecond);
BENCHMARK_MAIN();
