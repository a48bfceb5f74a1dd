// Fuzzes the filter's arithmetic on any sample values: the bytes are the layout of 2 to 4 valid
// passes of at most 10 x 8 pixels (their count, size, shift scheme and channel groups from the
// first four bytes) and then their values, float after float (every bit pattern: NaN, Inf,
// denormals, 3e38, negative), pass by pass, channel by channel; values past the input's end are
// those of a plain scene (colour 0.5, normal +z, depth 2, albedo 0.5, diffuse 1), so that a short
// input is a few extreme values among ordinary ones. The passes, written by PassWriter, are
// filtered in one of four modes (by the fourth byte) with the default parameters, and must give
// previews whose every value is a number in [0, 1] (the previews are LDR), never a crash, a hang or
// a sanitizer report; a shiftstack::Error is a failure too (the passes are valid).

#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <string>

#include "core/error.h"
#include "fuzz_common.h"
#include "stream/eval.h"
#include "stream/pass_io.h"
#include "stream/stream.h"

namespace {

namespace ss = shiftstack;

float plain_value(ss::Channel c) {
  switch (c) {
    case ss::Channel::NZ:
      return 1.0f;
    case ss::Channel::NX:
    case ss::Channel::NY:
      return 0.0f;
    case ss::Channel::Z:
      return 2.0f;
    case ss::Channel::Diffuse:
      return 1.0f;
    default:
      return 0.5f;
  }
}

void check_preview(const std::string& path) {
  const ss::filter::RgbImage img = ss::stream::read_rgb_exr(path);
  for (int c = 0; c < 3; ++c)
    for (size_t i = 0; i < img.c[c].size(); ++i) {
      const float v = img.c[c][i];
      if (!(v >= 0.0f && v <= 1.0f)) {
        std::fprintf(stderr, "%s: channel %d value %g at pixel %zu, not in [0, 1]\n", path.c_str(),
                     c, double(v), i);
        std::abort();
      }
    }
}

}  // namespace

// The harness's files are scratch: their fsyncs (a device flush each, a dozen per input) would be
// most of an input's time, so this process's fsync is a no-op (the executable's definition
// interposes libc's).
extern "C" int fsync(int) {
  return 0;
}

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size < 4) return 0;
  const int K = 2 + data[0] % 3, W = 1 + data[1] % 10, H = 1 + data[2] % 8;
  const ss::ShiftScheme schemes[] = {ss::ShiftScheme::Strata, ss::ShiftScheme::HammersleyCentred,
                                     ss::ShiftScheme::Sobol, ss::ShiftScheme::None};
  const ss::ShiftScheme scheme = schemes[data[3] & 3];
  const int mode = (data[3] >> 2) & 3;
  ss::ChannelSet channels = ss::ChannelSet::of_groups({ss::ChannelGroup::Color});
  if (data[3] & 16) channels.add(ss::ChannelGroup::Depth);
  if (data[3] & 32) channels.add(ss::ChannelGroup::Normal);
  if (data[3] & 64) channels.add(ss::ChannelGroup::Albedo);
  if (data[3] & 128) channels.add(ss::ChannelGroup::Diffuse);
  const uint8_t* values = data + 4;
  size_t left = (size - 4) / 4;

  const std::string in = scratch_dir() + "/in", out = scratch_dir() + "/out";
  std::filesystem::remove_all(in);
  std::filesystem::remove_all(out);
  std::filesystem::create_directories(in);
  try {
    for (int k = 0; k < K; ++k) {
      ss::PassMeta m;
      m.index = k;
      m.passes = K;
      m.scheme = scheme;
      m.shift = ss::pass_shift(scheme, k, K, 7).constant;
      m.seed = 7;
      m.spp = 1;
      m.scene_hash = "fuzz";
      m.channels = channels;
      m.width = W;
      m.height = H;
      ss::PlanarImage img(ss::Region::of_size(W, H), channels);
      for (int c = 0; c < ss::kNumChannels; ++c) {
        const ss::Channel ch = ss::channel_at(c);
        if (!channels.has(ch)) continue;
        for (int i = 0; i < W * H; ++i) {
          float v = plain_value(ch);
          if (left > 0) {
            std::memcpy(&v, values, 4);
            values += 4;
            --left;
          }
          img.plane(ch)[i] = v;
        }
      }
      char name[32];
      std::snprintf(name, sizeof name, "/pass_%04d.exr", k);
      ss::stream::PassWriter w(in + name, m, ss::stream::Compression::None);
      w.write_rows(img);
      w.commit();
    }
    ss::stream::run_filter(fuzz_filter_options(in, out, mode));
  } catch (const ss::Error& e) {
    std::fprintf(stderr, "valid passes refused: %s\n", e.what());
    std::abort();
  }
  check_preview(out + "/preview.exr");
  return 0;
}
