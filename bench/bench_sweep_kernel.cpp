// The in-memory kernel time of the work of one `shiftstack filter DIR --mode full` sweep: every
// pass of DIR is decoded whole into memory once (not timed), then the sweep's kernels (the
// default adaptive weights over all passes, and the plain average) run over the same tile grid
// (kTileRows x kTileCols) on all threads, writing into an image in memory, then the coarse
// level (FilterParams::coarse), and then the energy put back (FilterParams::restore_sigma: the
// excess over the passes' mean of LDR values, spread along rows, then columns, and shared) over the
// whole image. With the wall time of the filter command on the same folder this gives the
// end-to-end / in-memory ratio (scripts/bench_e2e.sh). Usage: bench_sweep_kernel PASS_DIR [Google
// Benchmark flags]
#include <benchmark/benchmark.h>
#include <tbb/parallel_for.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <string>
#include <vector>

#include "core/alloc.h"
#include "core/fp_mode.h"
#include "filter/filter.h"
#include "stream/pass_io.h"
#include "stream/stream.h"

namespace ss = shiftstack;

namespace {

struct Loaded {
  ss::Region image;
  ss::ChannelSet want;
  std::vector<std::vector<float>> data;  // per pass: channel-major planes of the whole image
  std::vector<ss::filter::PassView> views;
};

Loaded load(const std::string& dir) {
  const std::vector<ss::stream::PassInput> passes = ss::stream::collect_inputs(dir);
  Loaded L;
  L.image = passes[0].header.data_window;
  L.want = ss::stream::common_channels(passes, ss::filter::FilterParams{});
  const size_t W = size_t(L.image.width()), H = size_t(L.image.height());
  const std::vector<ss::Channel> chans = L.want.list();
  L.data.resize(passes.size());
  for (size_t j = 0; j < passes.size(); ++j) {
    L.data[j].assign(chans.size() * W * H, 0.0f);
    float* dst[ss::kNumChannels] = {};
    ss::filter::PassView v;
    for (size_t i = 0; i < chans.size(); ++i) {
      dst[int(chans[i])] = L.data[j].data() + i * W * H;
      v.base[int(chans[i])] = dst[int(chans[i])];
    }
    ss::stream::PassReader(passes[j].header).read_rows(L.image.y0, L.image.y1, L.want, dst, W);
    v.row_stride = W;
    v.ring_rows = int(H);
    v.y_origin = L.image.y0;
    v.x_origin = L.image.x0;
    v.rows = L.image;
    v.shift = passes[j].shift;
    L.views.push_back(v);
  }
  return L;
}

// The restore stage's work over the whole image in memory: per pixel the excess of the passes'
// mean of LDR values over the output and the output's level (each summed over RGB), both spread
// along x per row, then along y, and each pixel's share of `fin_in` (the output after the coarse
// level: the excess is measured against the kernels' own, `pre`); the sweep does the same band by
// band.
void restore(const Loaded& L, const ss::filter::FilterParams& params, const std::vector<float>& pre,
             const std::vector<float>& fin_in, const std::vector<unsigned char>& feature_led,
             const std::vector<float>& g, const std::vector<float>& norms,
             std::vector<float>& excess, std::vector<float>& level, std::vector<float>& ex_x,
             std::vector<float>& lv_x, std::vector<float>& fin) {
  const ss::Region& image = L.image;
  const int W = image.width(), H = image.height(), R = params.restore_radius();
  const size_t plane = size_t(W) * H;
  tbb::parallel_for(0, H, [&](int y) {
    std::vector<float> sum(static_cast<size_t>(W)), cnt(static_cast<size_t>(W));
    float* ex = excess.data() + size_t(y) * W;
    float* lv = level.data() + size_t(y) * W;
    const float* o[3] = {pre.data() + size_t(y) * W, pre.data() + plane + size_t(y) * W,
                         pre.data() + 2 * plane + size_t(y) * W};
    ss::filter::restore_inputs_row(L.views, params.exposure, image.x0, image.y0 + y, W, o,
                                   feature_led.data() + size_t(y) * W, ex, lv, sum.data(),
                                   cnt.data());
    if (!ss::filter::restore_row(g, norms.data(), ex, W, ex_x.data() + size_t(y) * W))
      std::fill_n(ex_x.data() + size_t(y) * W, W, 0.0f);
    if (!ss::filter::restore_row(g, norms.data(), lv, W, lv_x.data() + size_t(y) * W))
      std::fill_n(lv_x.data() + size_t(y) * W, W, 0.0f);
  });
  tbb::parallel_for(0, H, [&](int y) {
    std::vector<const float*> er(size_t(2 * R + 1)), lr(size_t(2 * R + 1));
    for (int i = 0; i <= 2 * R; ++i) {
      const int q = y + i - R;
      const bool in = q >= 0 && q < H;
      er[size_t(i)] = in ? ex_x.data() + size_t(q) * W : nullptr;
      lr[size_t(i)] = in ? lv_x.data() + size_t(q) * W : nullptr;
    }
    std::vector<float> se(static_cast<size_t>(W)), so(static_cast<size_t>(W));
    const float* p3[3];
    float* o3[3];
    for (int c = 0; c < 3; ++c) {
      p3[c] = fin_in.data() + size_t(c) * plane + size_t(y) * W;
      o3[c] = fin.data() + size_t(c) * plane + size_t(y) * W;
    }
    ss::filter::restore_finish_row(g, ss::filter::restore_norm(g, y, H), er.data(), lr.data(), p3,
                                   W, o3, se.data(), so.data());
  });
}

// The coarse level's work over the whole image in memory, from pre into out: coarse_tile for
// the coarse pixels of every other tile column's pair of tiles (as the sweep's tiles do), then
// coarse_delta_row per coarse row and coarse_compose_row per row; the sweep does the same band by
// band.
void coarse(const Loaded& L, const ss::filter::FilterParams& params, ss::filter::Features feat,
            const std::vector<float>& pre, std::vector<float>& out, std::vector<float>& planes) {
  const ss::Region& image = L.image;
  const int W = image.width(), H = image.height();
  const ss::Region ci = ss::filter::coarse_image(image);
  const size_t cn = size_t(ci.area()), plane = size_t(W) * H;
  auto row = [&](int k, int Y) { return planes.data() + size_t(k) * cn + size_t(Y) * ci.width(); };
  const int tiles = ss::stream::band_tiles(image, image.y0, image.y1);
  const int across = (W + ss::stream::kTileCols - 1) / ss::stream::kTileCols;
  tbb::parallel_for(0, tiles, [&](int t) {
    if (t % across % 2) return;
    const ss::ScopedFpMode ieee(ss::ScopedFpMode::Ieee);
    const ss::Region tile = ss::stream::band_tile(image, image.y0, image.y1, t);
    const ss::Region fr{tile.x0, tile.y0, std::min(image.x1, tile.x0 + 2 * ss::stream::kTileCols),
                        tile.y1};
    const ss::Region c = ss::filter::coarse_of(image, fr);
    ss::filter::CoarseOut o;
    for (int k = 0; k < 3; ++k) o.rgb[k] = row(k, c.y0) + c.x0;
    o.var = row(9, c.y0) + c.x0;
    o.stride = size_t(ci.width());
    ss::filter::coarse_tile(params, L.views, feat, image, fr, o);
  });
  auto fine = [&](int c, int y) { return pre.data() + size_t(c) * plane + size_t(y) * W; };
  auto dst = [&](int c, int y) { return out.data() + size_t(c) * plane + size_t(y) * W; };
  tbb::parallel_for(0, ci.height(), [&](int Y) {
    const bool two = 2 * Y + 1 < H;
    const float* f0[3] = {fine(0, 2 * Y), fine(1, 2 * Y), fine(2, 2 * Y)};
    const float* f1[3] = {two ? fine(0, 2 * Y + 1) : nullptr, two ? fine(1, 2 * Y + 1) : nullptr,
                          two ? fine(2, 2 * Y + 1) : nullptr};
    const float* cc[3] = {row(0, Y), row(1, Y), row(2, Y)};
    float* d[3] = {row(3, Y), row(4, Y), row(5, Y)};
    float* l[3] = {row(6, Y), row(7, Y), row(8, Y)};
    ss::filter::coarse_delta_row(params, W, f0, two ? f1 : nullptr, cc, row(9, Y), d, l);
  });
  tbb::parallel_for(0, H, [&](int y) {
    int ys[2];
    ss::filter::coarse_around(y, H, ys);
    const float *dr[2][3], *lr[2][3];
    for (int r = 0; r < 2; ++r)
      for (int k = 0; k < 3; ++k) {
        dr[r][k] = row(3 + k, ys[r]);
        lr[r][k] = row(6 + k, ys[r]);
      }
    const float* p3[3] = {fine(0, y), fine(1, y), fine(2, y)};
    float* o3[3] = {dst(0, y), dst(1, y), dst(2, y)};
    ss::filter::coarse_compose_row(W, y, p3, dr, lr, o3);
  });
}

void sweep_kernels(benchmark::State& state, const Loaded* L) {
  const ss::filter::FilterParams params = [] {  // the defaults of `shiftstack filter --mode full`
    ss::filter::FilterParams p;
    p.radius = ss::filter::default_radius(p.weights, ss::filter::Mode::Full);
    return p;
  }();
  const ss::filter::Features feat = ss::filter::Features::from(L->want);
  const ss::Region& image = L->image;
  const int W = image.width(), H = image.height();
  std::vector<float> pre(3 * size_t(W) * H), avg(3 * size_t(W) * H);
  const int tiles = ss::stream::band_tiles(image, image.y0, image.y1);
  const int R = params.restore_radius();
  const std::vector<float> g = R > 0 ? ss::filter::restore_taps(params) : std::vector<float>();
  const std::vector<float> norms = R > 0 ? ss::filter::restore_norms(g, W) : std::vector<float>();
  std::vector<float> excess(size_t(W) * H), level(size_t(W) * H), ex_x(size_t(W) * H),
      lv_x(size_t(W) * H), fin(3 * size_t(W) * H);
  std::vector<unsigned char> feature_led(size_t(W) * H);  // as the sweep's tiles mark them
  const bool coarse_on = params.coarse > 0.0f;
  // the sweep's allocator settings for its tiles' scratch (core/alloc.h: the free heap top kept,
  // its huge pages advised on each thread before its first tile), so both sides of the
  // end-to-end ratio allocate alike
  const size_t kernel_bytes = ss::stream::tile_kernel_bytes(
      params, ss::filter::Mode::Full, int(L->views.size()), int(L->want.list().size()), W, H);
  ss::keep_free_heap(kernel_bytes);
  std::vector<float> coarse_planes(coarse_on ? 10 * size_t(ss::filter::coarse_image(image).area())
                                             : 0),
      composed(coarse_on ? 3 * size_t(W) * H : 0);
  for (auto _ : state) {
    std::fill(feature_led.begin(), feature_led.end(), 0);
    tbb::parallel_for(0, tiles, [&](int t) {
      ss::advise_thread_heap(kernel_bytes);
      const ss::ScopedFpMode ieee(ss::ScopedFpMode::Ieee);
      const ss::Region tile = ss::stream::band_tile(image, image.y0, image.y1, t);
      auto out = [&](std::vector<float>& v) {
        ss::filter::TileOut o;
        o.region = tile;
        o.stride = size_t(W);
        for (int c = 0; c < 3; ++c)
          o.rgb[c] = v.data() + size_t(c) * W * H + size_t(tile.y0 - image.y0) * W +
                     size_t(tile.x0 - image.x0);
        return o;
      };
      ss::filter::average_tile(L->views, out(avg));
      ss::filter::TileOut o = out(pre);
      o.feature_led =
          feature_led.data() + size_t(tile.y0 - image.y0) * W + size_t(tile.x0 - image.x0);
      o.feature_led_stride = size_t(W);
      ss::filter::adaptive_tile(params, L->views, feat, image, o);
    });
    if (coarse_on) coarse(*L, params, feat, pre, composed, coarse_planes);
    const std::vector<float>& out = coarse_on ? composed : pre;
    if (R > 0) restore(*L, params, pre, out, feature_led, g, norms, excess, level, ex_x, lv_x, fin);
    benchmark::DoNotOptimize(pre.data());
    benchmark::DoNotOptimize(fin.data());
  }
  double sum = 0;  // of the final LDR values: the same as the filter command's preview.exr
  for (float v : R > 0 ? fin : coarse_on ? composed : pre) sum += v;
  state.counters["preview_sum"] = sum;
  const double px = double(W) * H * double(L->views.size());
  state.counters["Mpixel-passes/s"] =
      benchmark::Counter(px / 1e6, benchmark::Counter::kIsIterationInvariantRate);
}

}  // namespace

int main(int argc, char** argv) {
  shiftstack::tune_allocator();  // as the CLI does: the same allocator for both sides of the ratio
  benchmark::Initialize(&argc, argv);
  if (argc != 2) {
    std::fprintf(stderr, "usage: bench_sweep_kernel PASS_DIR [benchmark flags]\n");
    return 2;
  }
  try {
    static const Loaded L = load(argv[1]);
    benchmark::RegisterBenchmark("BM_SweepKernels/full", sweep_kernels, &L)
        ->Unit(benchmark::kSecond)
        ->UseRealTime()
        ->Iterations(3);
    benchmark::RunSpecifiedBenchmarks();
  } catch (const std::exception& e) {
    std::fprintf(stderr, "%s\n", e.what());
    return 1;
  }
  benchmark::Shutdown();
  return 0;
}
