// Google Benchmark of pass file compression: encode (write) and decode (read) speed and file size
// for one rendered builtin:cornell pass, to choose the default compression by measurement.
// BM_ReadImf is the peer of BM_Read: the same file read whole through Imf::InputFile, which
// PassReader used for every file before it decoded scanline FLOAT files with OpenEXRCore.
// BM_ReadHalf reads the same pass written with every channel HALF (as Blender's "Float (Half)"
// writes them), in scanlines or in 64x64 tiles (the second argument, as many renderers write),
// with PassReader, BM_ReadHalfImf with Imf::InputFile, which PassReader used for HALF and tiled
// files before they took its direct path.
// BM_PngWrite writes the pass's colour as an 8-bit preview PNG with PngWriter, in bands of 64
// rows as a sweep does; BM_PngWriteLibpng, its peer, with libpng and zlib at the settings
// PngWriter used before it had its own compressor (Average filter, level 3, Z_RLE).
#include <ImfChannelList.h>
#include <ImfFrameBuffer.h>
#include <ImfHeader.h>
#include <ImfInputFile.h>
#include <ImfOutputFile.h>
#include <ImfTiledOutputFile.h>
#include <benchmark/benchmark.h>
#include <half.h>
#include <png.h>
#include <unistd.h>
#include <zlib.h>

#include <cmath>
#include <cstdio>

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

std::string half_path_for(Compression c, bool tiled) {
  return "/tmp/shiftstack_bench_half_" + std::string(compression_name(c)) +
         (tiled ? "_tiled_" : "_") + std::to_string(getpid()) + ".exr";
}

// The pass with every channel HALF, by Imf::OutputFile or Imf::TiledOutputFile (64x64 tiles):
// another tool's file; returns the names.
std::vector<std::string> write_half(Compression c, bool tiled) {
  const PlanarImage& img = pass_pixels();
  Imf::Header h(W, H);
  h.compression() = Imf::Compression(c == Compression::None   ? Imf::NO_COMPRESSION
                                     : c == Compression::Rle  ? Imf::RLE_COMPRESSION
                                     : c == Compression::Zips ? Imf::ZIPS_COMPRESSION
                                     : c == Compression::Zip  ? Imf::ZIP_COMPRESSION
                                                              : Imf::PIZ_COMPRESSION);
  std::vector<std::vector<half>> planes;
  std::vector<std::string> names;
  Imf::FrameBuffer fb;
  for (int i = 0; i < kNumChannels; ++i) {
    const Channel ch = channel_at(i);
    names.emplace_back(channel_name(ch));
    planes.emplace_back(img.plane(ch), img.plane(ch) + size_t(W) * H);
  }
  for (size_t i = 0; i < names.size(); ++i) {
    h.channels().insert(names[i], Imf::Channel(Imf::HALF));
    fb.insert(names[i], Imf::Slice(Imf::HALF, reinterpret_cast<char*>(planes[i].data()),
                                   sizeof(half), sizeof(half) * size_t(W)));
  }
  if (tiled) {
    h.setTileDescription(Imf::TileDescription(64, 64, Imf::ONE_LEVEL));
    Imf::TiledOutputFile out(half_path_for(c, true).c_str(), h);
    out.setFrameBuffer(fb);
    out.writeTiles(0, out.numXTiles() - 1, 0, out.numYTiles() - 1);
  } else {
    Imf::OutputFile out(half_path_for(c, false).c_str(), h);
    out.setFrameBuffer(fb);
    out.writePixels(H);
  }
  return names;
}

void half_counters(benchmark::State& state, Compression c, bool tiled) {
  const double bytes = double(W) * H * kNumChannels * sizeof(half);
  state.counters["raw_MB/s"] =
      benchmark::Counter(bytes / 1e6, benchmark::Counter::kIsIterationInvariantRate);
  state.counters["file_MB"] = double(std::filesystem::file_size(half_path_for(c, tiled))) / 1e6;
  std::filesystem::remove(half_path_for(c, tiled));
}

void BM_ReadHalf(benchmark::State& state) {
  const auto c = Compression(state.range(0));
  const bool tiled = state.range(1) != 0;
  const std::vector<std::string> names = write_half(c, tiled);
  std::vector<float> back(size_t(W) * H * names.size());
  std::vector<float*> dst;
  for (size_t i = 0; i < names.size(); ++i) dst.push_back(back.data() + i * size_t(W) * H);
  for (auto _ : state) {
    PassReader r(read_pass_header(half_path_for(c, tiled)));
    r.read_named_rows(0, H, names, dst.data(), W);
  }
  state.SetLabel(std::string(compression_name(c)) + (tiled ? ", HALF, tiled" : ", HALF"));
  half_counters(state, c, tiled);
}

void BM_ReadHalfImf(benchmark::State& state) {
  const auto c = Compression(state.range(0));
  const bool tiled = state.range(1) != 0;
  const std::vector<std::string> names = write_half(c, tiled);
  std::vector<float> back(size_t(W) * H * names.size());
  for (auto _ : state) {
    Imf::InputFile in(half_path_for(c, tiled).c_str(), 0);
    Imf::FrameBuffer fb;
    for (size_t i = 0; i < names.size(); ++i)
      fb.insert(names[i],
                Imf::Slice::Make(Imf::FLOAT, back.data() + i * size_t(W) * H, Imath::V2i(0, 0), W,
                                 H, sizeof(float), sizeof(float) * size_t(W)));
    in.setFrameBuffer(fb);
    in.readPixels(0, H - 1);
  }
  state.SetLabel(std::string(compression_name(c)) + (tiled ? ", HALF, tiled" : ", HALF") +
                 ", Imf::InputFile");
  half_counters(state, c, tiled);
}

const std::vector<unsigned char>& preview_rgb() {
  static std::vector<unsigned char> rgb;
  if (rgb.empty()) {
    const PlanarImage& img = pass_pixels();
    rgb.resize(size_t(W) * H * 3);
    const Channel ch[3] = {Channel::R, Channel::G, Channel::B};
    for (int y = 0; y < H; ++y)
      for (int x = 0; x < W; ++x)
        for (int c = 0; c < 3; ++c) {
          const float v = std::min(1.0f, std::max(0.0f, img.at(ch[c], x, y)));
          const float s = v <= 0.0031308f ? 12.92f * v : 1.055f * std::pow(v, 1 / 2.4f) - 0.055f;
          rgb[(size_t(y) * W + x) * 3 + c] = (unsigned char)std::lround(s * 255);
        }
  }
  return rgb;
}

std::string png_path() {
  return "/tmp/shiftstack_bench_png_" + std::to_string(getpid()) + ".png";
}

void png_counters(benchmark::State& state) {
  state.counters["Mpixel/s"] =
      benchmark::Counter(double(W) * H / 1e6, benchmark::Counter::kIsIterationInvariantRate);
  state.counters["file_MB"] = double(std::filesystem::file_size(png_path())) / 1e6;
  std::filesystem::remove(png_path());
}

void BM_PngWrite(benchmark::State& state) {
  const auto& rgb = preview_rgb();
  for (auto _ : state) {
    PngWriter w(png_path(), W, H, {{"Software", "shiftstack"}});
    for (int y = 0; y < H; y += 64)
      w.write_rows(y, std::min(H, y + 64), rgb.data() + size_t(y) * W * 3);
    w.commit();
  }
  png_counters(state);
}

void BM_PngWriteLibpng(benchmark::State& state) {
  const auto& rgb = preview_rgb();
  for (auto _ : state) {
    FILE* f = std::fopen(png_path().c_str(), "wb");
    png_structp png = png_create_write_struct(PNG_LIBPNG_VER_STRING, nullptr, nullptr, nullptr);
    png_infop info = png_create_info_struct(png);
    if (!f || !png || !info || setjmp(png_jmpbuf(png))) {
      state.SkipWithError("libpng failed");
      break;
    }
    png_init_io(png, f);
    png_set_IHDR(png, info, W, H, 8, PNG_COLOR_TYPE_RGB, PNG_INTERLACE_NONE,
                 PNG_COMPRESSION_TYPE_DEFAULT, PNG_FILTER_TYPE_DEFAULT);
    png_set_compression_level(png, 3);
    png_set_filter(png, PNG_FILTER_TYPE_BASE, PNG_FILTER_AVG);
    png_set_compression_strategy(png, Z_RLE);
    png_write_info(png, info);
    for (int y = 0; y < H; ++y)
      png_write_row(png, const_cast<png_bytep>(rgb.data() + size_t(y) * W * 3));
    png_write_end(png, info);
    png_destroy_write_struct(&png, &info);
    std::fclose(f);
  }
  png_counters(state);
}

}  // namespace

BENCHMARK(BM_Write)->DenseRange(0, 4)->Unit(benchmark::kMillisecond);
BENCHMARK(BM_Read)->DenseRange(0, 4)->Unit(benchmark::kMillisecond);
BENCHMARK(BM_ReadImf)->DenseRange(0, 4)->Unit(benchmark::kMillisecond);
BENCHMARK(BM_ReadHalf)->ArgsProduct({{0, 1, 2, 3, 4}, {0, 1}})->Unit(benchmark::kMillisecond);
BENCHMARK(BM_ReadHalfImf)->ArgsProduct({{0, 1, 2, 3, 4}, {0, 1}})->Unit(benchmark::kMillisecond);
BENCHMARK(BM_PngWrite)->Unit(benchmark::kMillisecond);
BENCHMARK(BM_PngWriteLibpng)->Unit(benchmark::kMillisecond);
BENCHMARK_MAIN();
