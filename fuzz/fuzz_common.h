// Shared by the harnesses: a per-process scratch folder, writing the input into it, the filter's
// options, the check of a rendered pass's values.
#pragma once

#include <unistd.h>

#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <string>

#include "core/image.h"
#include "stream/stream.h"

inline const std::string& scratch_dir() {
  static const std::string dir = [] {
    const std::string d = "/tmp/shiftstack_fuzz_" + std::to_string(getpid());
    std::filesystem::create_directories(d);
    return d;
  }();
  return dir;
}

// `name` may be in a folder of the scratch folder (made if need be).
inline std::string write_input(const std::string& name, const uint8_t* data, size_t size) {
  const std::string path = scratch_dir() + "/" + name;
  std::filesystem::create_directories(std::filesystem::path(path).parent_path());
  FILE* f = std::fopen(path.c_str(), "wb");
  if (f) {
    std::fwrite(data, 1, size, f);
    std::fclose(f);
  }
  return path;
}

// The filter's options the filter harnesses run with (`in` into `out`, one thread, --mem-mb 64,
// quiet), in one of four modes: 0 the default (progressive, adaptive), 1 full, 2 noshift, 3 the
// paper's weights.
inline shiftstack::stream::FilterJobOptions fuzz_filter_options(const std::string& in,
                                                                const std::string& out, int mode) {
  shiftstack::stream::FilterJobOptions o;
  o.input = in;
  o.out_dir = out;
  o.mem_mb = 64;
  o.threads = 1;
  o.quiet = true;
  if (mode == 1) o.mode = shiftstack::filter::Mode::Full;
  if (mode == 2) o.mode = shiftstack::filter::Mode::NoShift;
  if (mode == 3) o.params.weights = shiftstack::filter::Weights::Paper;
  return o;
}

// Aborts (a finding) unless every value of a rendered pass is what a pass may hold: colour finite
// and >= 0, depth finite and >= 0 (miss_depth of its unit where nothing was hit), normal
// components in [-1, 1], albedo and diffuse in [0, 1]. `where` names the input in the message.
inline void check_pass_values(const std::string& where, const shiftstack::PlanarImage& img) {
  namespace ss = shiftstack;
  for (int c = 0; c < ss::kNumChannels; ++c) {
    const ss::Channel ch = ss::channel_at(c);
    const bool colour = ch == ss::Channel::R || ch == ss::Channel::G || ch == ss::Channel::B;
    const bool normal = ch == ss::Channel::NX || ch == ss::Channel::NY || ch == ss::Channel::NZ;
    for (int i = 0; i < img.width() * img.height(); ++i) {
      const float v = img.plane(ch)[i];
      const bool ok = colour                 ? std::isfinite(v) && v >= 0.0f
                      : ch == ss::Channel::Z ? std::isfinite(v) && v >= 0.0f
                      : normal               ? v >= -1.0f && v <= 1.0f
                                             : v >= 0.0f && v <= 1.0f;  // albedo, diffuse
      if (!ok) {
        std::fprintf(stderr, "%s: channel %d is %g at pixel %d\n", where.c_str(), c, double(v), i);
        std::abort();
      }
    }
  }
}
