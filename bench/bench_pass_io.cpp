// Google Benchmark of pass file compression: encode (write) and decode (read) speed and file size
// for one rendered builtin:cornell pass, to choose the default compression by measurement.
// BM_ReadImf is the peer of BM_Read: the same file read whole through Imf::InputFile, which
// PassReader used for every file before it decoded scanline FLOAT files with OpenEXRCore.
#include <ImfFrameBuffer.h>
#include <ImfHeader.h>
#include <ImfInputFile.h>
#include <benchmark/benchmark.h>
#include <unistd.h>

#include <filesystem>
#include <memory>

#include "render/render.h"
#include "stream/pass_io.h"

using namespace shiftstack;
using namespace shiftstack::stream;

namespace {

constexpr int W = 1024, H = 768;

const PlanarImage& pass_pixels() {
  static std::unique_ptr<PlanarImage> img;
  if (!img) {
    render::Renderer r(render::load_scene("builtin:cornell"), {W, H, 4, 8, 1});
    img = std::make_unique<PlanarImage>(Region::of_size(W, H), ChannelSet::all());
    r.render_rows(0, hammersley_shift(0, 8), *img);
  }
  return *img;
}

PassMeta meta() {
  PassMeta m;
  m.width = W;
  m.height = H;
  m.scene_hash = "bench";
  return m;
}

std::string path_for(Compression c) {
  return "/tmp/shiftstack_bench_pass_" + std::string(compression_name(c)) + "_" +
         std::to_string(getpid()) + ".exr";
}

void write_once(Compression c) {
  PassWriter w(path_for(c), meta(), c);
  w.write_rows(pass_pixels());
  w.commit();
}

void BM_Write(benchmark::State& state) {
  const auto c = Compression(state.range(0));
  pass_pixels();
  for (auto _ : state) write_once(c);
  const double bytes = double(W) * H * kNumChannels * sizeof(float);
  state.counters["raw_MB/s"] =
      benchmark::Counter(bytes / 1e6, benchmark::Counter::kIsIterationInvariantRate);
  state.counters["file_MB"] = double(std::filesystem::file_size(path_for(c))) / 1e6;
  state.counters["ratio"] = bytes / double(std::filesystem::file_size(path_for(c)));
  state.SetLabel(compression_name(c));
}

void BM_Read(benchmark::State& state) {
  const auto c = Compression(state.range(0));
  write_once(c);
  PlanarImage back(Region::of_size(W, H), ChannelSet::all());
  float* dst[kNumChannels];
  for (int i = 0; i < kNumChannels; ++i) dst[i] = back.plane(channel_at(i));
  for (auto _ : state) {
    PassReader r(read_pass_header(path_for(c)));
    r.read_rows(0, H, ChannelSet::all(), dst, W);
  }
  const double bytes = double(W) * H * kNumChannels * sizeof(float);
  state.counters["raw_MB/s"] =
      benchmark::Counter(bytes / 1e6, benchmark::Counter::kIsIterationInvariantRate);
  state.SetLabel(compression_name(c));
  std::filesystem::remove(path_for(c));
}

void BM_ReadImf(benchmark::State& state) {
  const auto c = Compression(state.range(0));
  write_once(c);
  const PassHeader h = read_pass_header(path_for(c));
  PlanarImage back(Region::of_size(W, H), ChannelSet::all());
  for (auto _ : state) {
    Imf::InputFile in(path_for(c).c_str(), 0);
    Imf::FrameBuffer fb;
    for (Channel ch : h.channels.list())
      if (!h.constant.has(ch))
        fb.insert(h.names[int(ch)],
                  Imf::Slice::Make(Imf::FLOAT, back.plane(ch), Imath::V2i(0, 0), W, H,
                                   sizeof(float), sizeof(float) * size_t(W)));
    in.setFrameBuffer(fb);
    in.readPixels(0, H - 1);
  }
  const double bytes = double(W) * H * kNumChannels * sizeof(float);
  state.counters["raw_MB/s"] =
      benchmark::Counter(bytes / 1e6, benchmark::Counter::kIsIterationInvariantRate);
  state.SetLabel(std::string(compression_name(c)) + ", Imf::InputFile");
  std::filesystem::remove(path_for(c));
}

}  // namespace

BENCHMARK(BM_Write)->DenseRange(0, 4)->Unit(benchmark::kMillisecond);
BENCHMARK(BM_Read)->DenseRange(0, 4)->Unit(benchmark::kMillisecond);
BENCHMARK(BM_ReadImf)->DenseRange(0, 4)->Unit(benchmark::kMillisecond);
BENCHMARK_MAIN();
