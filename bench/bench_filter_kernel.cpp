// Google Benchmark of the filter kernels on in-memory passes: taps per second of the fast kernels
// (the paper's weights and the adaptive ones) against their plain references, single thread,
// for several radii and pass counts.
#include <benchmark/benchmark.h>

#include <random>
#include <vector>

#include "core/alloc.h"
#include "core/image.h"
#include "filter/filter.h"

using namespace shiftstack;
using namespace shiftstack::filter;

namespace {

struct Fixture {
  std::vector<PlanarImage> imgs;
  std::vector<PassView> views;
  std::vector<float> out[3];
  TileOut tile;
  Fixture(int K, int W, int H, bool sobol) {
    std::mt19937 rng(1);
    std::uniform_real_distribution<float> u(0.f, 1.f);
    for (int j = 0; j < K; ++j) {
      PlanarImage img(Region::of_size(W, H), ChannelSet::all());
      for (int c = 0; c < kNumChannels; ++c)
        for (int i = 0; i < W * H; ++i) img.plane(channel_at(c))[i] = 0.5f + 0.05f * u(rng);
      imgs.push_back(std::move(img));
    }
    for (int j = 0; j < K; ++j) {
      PassView v;
      for (int c = 0; c < kNumChannels; ++c) v.base[c] = imgs[j].plane(channel_at(c));
      v.row_stride = size_t(W);
      v.ring_rows = H;
      v.rows = Region::of_size(W, H);
      v.shift = sobol ? PassShift::sobol(7, j) : PassShift(hammersley_shift(j, K));
      views.push_back(v);
    }
    tile.region = Region::of_size(W, H);
    tile.stride = size_t(W);
    for (int c = 0; c < 3; ++c) {
      out[c].assign(size_t(W) * H, 0.f);
      tile.rgb[c] = out[c].data();
    }
  }
};

// Times one kernel over a W x H image of K passes: `tile` per 16x128 tile as `shiftstack filter`
// calls it (per-pixel Sobol shifts are then derived per tile), or `whole` once for the image.
// Taps: pixels x passes x window.
template <class Tile, class Whole>
void time_kernel(benchmark::State& state, int W, int H, bool sobol, bool whole_image, Tile tile,
                 Whole whole, float resample = FilterParams{}.resample) {
  const int R = int(state.range(0)), K = int(state.range(1));
  Fixture f(K, W, H, sobol);
  FilterParams p;
  p.radius = R;
  p.resample = resample;
  const Region image = Region::of_size(W, H);
  for (auto _ : state) {
    if (whole_image)
      whole(p, f.views, image, f.tile);
    else
      for (int y = 0; y < H; y += 16)
        for (int x = 0; x < W; x += 128) {
          TileOut t = f.tile;
          t.region = {x, y, x + 128, y + 16};
          for (int c = 0; c < 3; ++c) t.rgb[c] = f.out[c].data() + size_t(y) * W + x;
          tile(p, f.views, image, t);
        }
    benchmark::DoNotOptimize(f.out[0].data());
  }
  const double taps = double(W) * H * K * (2 * R + 1) * (2 * R + 1);
  state.counters["taps/s"] =
      benchmark::Counter(taps, benchmark::Counter::kIsIterationInvariantRate);
}

// The paper's weights: pass K - 1 against all K.
void run(benchmark::State& state, bool reference, bool sobol = false, Features feat = {}) {
  const int target = int(state.range(1)) - 1;
  auto fast = [&](const FilterParams& p, const std::vector<PassView>& v, const Region& image,
                  const TileOut& t) { filter_tile(p, v, target, feat, image, t); };
  auto ref = [&](const FilterParams& p, const std::vector<PassView>& v, const Region& image,
                 const TileOut& t) { filter_tile_reference(p, v, target, feat, image, t); };
  time_kernel(state, 256, 64, sobol, reference, fast, ref);
}

// The adaptive kernel (the default weights): one weight per pixel pair and offset, then every
// pass accumulated with it. The reference runs on a smaller image (it is slow).
// resample: the shift-aware resampling blend (default on; 0: candidate A alone).
void run_adaptive(benchmark::State& state, bool reference,
                  float resample = FilterParams{}.resample) {
  auto fast = [](const FilterParams& p, const std::vector<PassView>& v, const Region& image,
                 const TileOut& t) { adaptive_tile(p, v, Features{}, image, t); };
  auto ref = [](const FilterParams& p, const std::vector<PassView>& v, const Region& image,
                const TileOut& t) { adaptive_tile_reference(p, v, Features{}, image, t); };
  time_kernel(state, reference ? 128 : 256, reference ? 16 : 64, false, reference, fast, ref,
              resample);
}

void BM_Fast(benchmark::State& s) {
  run(s, false);
}
void BM_Adaptive(benchmark::State& s) {
  run_adaptive(s, false);
}
void BM_AdaptiveReference(benchmark::State& s) {
  run_adaptive(s, true);
}
void BM_AdaptiveNoResample(benchmark::State& s) {
  run_adaptive(s, false, 0.0f);
}
// Features: 4 * albedo + 2 * normal + depth (range(2)).
void BM_FastFeatures(benchmark::State& s) {
  const int m = int(s.range(2));
  run(s, false, false, Features{bool(m & 4), bool(m & 2), bool(m & 1)});
}
void BM_FastSobol(benchmark::State& s) {
  run(s, false, true);
}
void BM_Reference(benchmark::State& s) {
  run(s, true);
}

// Deriving per-pixel Sobol shifts (what the filter does per tile instead of reading them).
void BM_SobolShiftRow(benchmark::State& state) {
  std::vector<float> x(4096), y(4096);
  int row = 0;
  for (auto _ : state) {
    sobol_shift_row(7, row++, 3, 0, 4096, x.data(), y.data());
    benchmark::DoNotOptimize(x.data());
    benchmark::DoNotOptimize(y.data());
  }
  state.counters["shifts/s"] =
      benchmark::Counter(4096, benchmark::Counter::kIsIterationInvariantRate);
}

}  // namespace

BENCHMARK(BM_SobolShiftRow);
BENCHMARK(BM_Fast)->Args({3, 8})->Args({1, 8})->Args({8, 4})->Unit(benchmark::kMillisecond);
BENCHMARK(BM_FastFeatures)
    ->Apply([](auto* b) {
      for (int m = 0; m < 8; ++m) b->Args({3, 8, m});
    }) -> Unit(benchmark::kMillisecond);
BENCHMARK(BM_FastSobol)->Args({3, 8})->Args({1, 8})->Args({8, 4})->Unit(benchmark::kMillisecond);
BENCHMARK(BM_Reference)->Args({3, 8})->Unit(benchmark::kMillisecond);
// radius, passes: the same cases with and without the resampling blend
void adaptive_cases(benchmark::internal::Benchmark* b) {
  b->Args({3, 8})->Args({3, 2})->Args({3, 32})->Args({8, 4})->Unit(benchmark::kMillisecond);
}
BENCHMARK(BM_Adaptive)->Apply(adaptive_cases);
BENCHMARK(BM_AdaptiveNoResample)->Apply(adaptive_cases);
BENCHMARK(BM_AdaptiveReference)->Args({3, 8})->Unit(benchmark::kMillisecond);
int main(int argc, char** argv) {
  // as the CLI does: without it each tile's scratch is mapped and faulted in again per call once
  // glibc's mmap threshold sits below it, and a case's figure depended on which cases ran before
  // (BM_AdaptiveNoResample/3/8 alone 367 M taps/s, after BM_Adaptive 880 M)
  shiftstack::tune_allocator();
  benchmark::Initialize(&argc, argv);
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  return 0;
}
