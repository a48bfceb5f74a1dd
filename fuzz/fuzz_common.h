// Shared by the harnesses: a per-process scratch folder, writing the input into it, the filter's
// options.
#pragma once

#include <unistd.h>

#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <string>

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
