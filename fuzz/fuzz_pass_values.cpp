// Fuzzes the filter's arithmetic on any sample values: the bytes are the layout of 2 to 4 valid
// passes of at most 10 x 8 pixels (their count, size, shift scheme and channel groups from the
// first four bytes) and then their values, float after float (every bit pattern: NaN, Inf,
// denormals, 3e38, negative), pass by pass, channel by channel; values past the input's end are
// those of a plain scene (colour 0.5, normal +z, depth 2, albedo 0.5, diffuse 1), so that a short
// input is a few extreme values among ordinary ones. The passes, written by PassWriter, are
// filtered in one of four modes (by the fourth byte) with the default parameters, and must give
// previews whose every value is a number in [0, 1] (the previews are LDR), never a crash, a hang or
// a sanitizer report; a shiftstack::Error is a failure too (the passes are valid).
// Then, where every finite colour value is 0 or of a magnitude in [2^-60, 2^60] (and every depth
// in [2^-40, 2^40]), the same passes with their colour times 2^k (k in [-20, 20] but 0, from the
// first byte) and their depth times 2^(m + u) (m in [-10, 10], from the second: every depth term
// is relative) with depth unit 2^u (u in [-70, 70], from the third) filtered with exposure 2^-k
// must give the same preview, bit for bit (and average.exr 2^k times the other): the sweep hands
// the filter colour in display units (stream::colour_scale_for: the colour times the power of two
// nearest the exposure) and depth in the passes' depth unit (PassMeta::depth_unit), so both runs
// must give every kernel the same numbers but for depth times 2^m, and a stage that read colour or
// depth past those normalisations, or a sweep output left in display units, would differ. (Before
// the normalisation this found the
// filter's own loss of bits where a pass's weights sum to near float's smallest normal: seed
// regression_scale_weight_floor, FilterJob.PowerOfTwoColourScalesGiveTheSameBits. A range check
// alone passed the no-shift mode's black pixels at colour 1e-10.)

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

ss::filter::RgbImage check_preview(const std::string& path) {
  ss::filter::RgbImage img = ss::stream::read_rgb_exr(path);
  for (int c = 0; c < 3; ++c)
    for (size_t i = 0; i < img.c[c].size(); ++i) {
      const float v = img.c[c][i];
      if (!(v >= 0.0f && v <= 1.0f)) {
        std::fprintf(stderr, "%s: channel %d value %g at pixel %zu, not in [0, 1]\n", path.c_str(),
                     c, double(v), i);
        std::abort();
      }
    }
  return img;
}

// Whether a colour value keeps the scaled run exact: a non-number or 0 (the same after scaling),
// or a magnitude in [2^-60, 2^60] (2^-80 .. 2^80 scaled, far from float's under- and overflow).
// A depth the same way within [2^-40, 2^40] (its squares and their sums stay far from both).
bool scales_exactly(float v, float lo = 0x1p-60f, float hi = 0x1p60f) {
  const float a = std::fabs(v);
  return !std::isfinite(v) || a == 0.0f || (a >= lo && a <= hi);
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
  const size_t left = (size - 4) / 4;

  const std::string in = scratch_dir() + "/in", out = scratch_dir() + "/out";
  // Writes the K passes into `dir`, colour times `scale` and depth times `zscale` (depth unit
  // 2^unit); whether every colour and depth value scales exactly.
  const auto write_passes = [&](const std::string& dir, float scale, float zscale, int unit) {
    std::filesystem::remove_all(dir);
    std::filesystem::create_directories(dir);
    const uint8_t* next = values;
    size_t rest = left;
    bool exact = true;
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
      m.depth_unit = unit;
      ss::PlanarImage img(ss::Region::of_size(W, H), channels);
      for (int c = 0; c < ss::kNumChannels; ++c) {
        const ss::Channel ch = ss::channel_at(c);
        if (!channels.has(ch)) continue;
        const bool colour = ch == ss::Channel::R || ch == ss::Channel::G || ch == ss::Channel::B;
        for (int i = 0; i < W * H; ++i) {
          float v = plain_value(ch);
          if (rest > 0) {
            std::memcpy(&v, next, 4);
            next += 4;
            --rest;
          }
          if (colour) {
            exact = exact && scales_exactly(v);
            v *= scale;
          } else if (ch == ss::Channel::Z) {
            exact = exact && scales_exactly(v, 0x1p-40f, 0x1p40f);
            v *= zscale;
          }
          img.plane(ch)[i] = v;
        }
      }
      char name[32];
      std::snprintf(name, sizeof name, "/pass_%04d.exr", k);
      ss::stream::PassWriter w(dir + name, m, ss::stream::Compression::None);
      w.write_rows(img);
      w.commit();
    }
    return exact;
  };
  const int e = int(data[0] / 3) % 40 - 20, scale_exp = e >= 0 ? e + 1 : e;  // [-20, 20] but 0
  const int depth_exp = int(data[1] / 10) % 21 - 10;                         // [-10, 10]
  const int unit_exp = int(data[2] >> 3) * 9 % 141 - 70;                     // [-70, 70]
  bool exact = false;
  try {
    std::filesystem::remove_all(out);
    exact = write_passes(in, 1.0f, 1.0f, 0);
    ss::stream::run_filter(fuzz_filter_options(in, out, mode));
  } catch (const ss::Error& e) {
    std::fprintf(stderr, "valid passes refused: %s\n", e.what());
    std::abort();
  }
  const ss::filter::RgbImage base = check_preview(out + "/preview.exr");
  if (!exact) return 0;
  const std::string in2 = scratch_dir() + "/in_scaled", out2 = scratch_dir() + "/out_scaled";
  try {
    std::filesystem::remove_all(out2);
    write_passes(in2, std::ldexp(1.0f, scale_exp), std::ldexp(1.0f, depth_exp + unit_exp),
                 unit_exp);
    ss::stream::FilterJobOptions o = fuzz_filter_options(in2, out2, mode);
    o.params.exposure = std::ldexp(1.0f, -scale_exp);
    ss::stream::run_filter(o);
  } catch (const ss::Error& e) {
    std::fprintf(stderr, "valid passes refused (colour x 2^%d, depth x 2^%d, unit 2^%d): %s\n",
                 scale_exp, depth_exp + unit_exp, unit_exp, e.what());
    std::abort();
  }
  const ss::filter::RgbImage scaled = check_preview(out2 + "/preview.exr");
  for (int c = 0; c < 3; ++c)
    for (size_t i = 0; i < base.c[c].size(); ++i)
      if (!(scaled.c[c][i] == base.c[c][i])) {
        std::fprintf(stderr,
                     "colour x 2^%d, exposure 2^%d, depth x 2^%d, unit 2^%d: channel %d at "
                     "pixel %zu is %.9g, unscaled %.9g (mode %d)\n",
                     scale_exp, -scale_exp, depth_exp + unit_exp, unit_exp, c, i,
                     double(scaled.c[c][i]), double(base.c[c][i]), mode);
        std::abort();
      }
  // average.exr (HDR, in the files' units): the scaled run's exactly 2^k times the other's
  const ss::filter::RgbImage avg = ss::stream::read_rgb_exr(out + "/average.exr"),
                             avg2 = ss::stream::read_rgb_exr(out2 + "/average.exr");
  for (int c = 0; c < 3; ++c)
    for (size_t i = 0; i < avg.c[c].size(); ++i) {
      const float a = avg.c[c][i], b = std::ldexp(avg2.c[c][i], -scale_exp);
      if (!(a == b || (std::isnan(a) && std::isnan(b)))) {
        std::fprintf(stderr,
                     "colour x 2^%d: average channel %d at pixel %zu is %.9g, unscaled %.9g\n",
                     scale_exp, c, i, double(b), double(a));
        std::abort();
      }
    }
  return 0;
}
