// Small EXR inputs written by the tests: an RGB file of one plane, and the passes.json that lists
// such files (shifts in x only); a pass read whole.
#pragma once

#include <fstream>
#include <string>
#include <vector>

#include "stream/pass_io.h"

namespace testutil {

// `path`: a ZIP EXR with channels R, G and B, each `plane` (W x H, row-major).
inline void write_grey_exr(const std::string& path, int W, int H, const std::vector<float>& plane) {
  const float* planes[3] = {plane.data(), plane.data(), plane.data()};
  shiftstack::stream::ExrWriter w(path, W, H, {"R", "G", "B"}, shiftstack::stream::Compression::Zip,
                                  {});
  w.write_rows(0, H, planes, size_t(W));
  w.commit();
}

// Pass `h` read whole: the channels of `want` (constant ones filled with their value).
inline shiftstack::PlanarImage read_pass(const shiftstack::stream::PassHeader& h,
                                         shiftstack::ChannelSet want) {
  shiftstack::PlanarImage img(h.data_window, want);
  float* dst[shiftstack::kNumChannels] = {};
  for (int c = 0; c < shiftstack::kNumChannels; ++c)
    if (want.has(shiftstack::channel_at(c))) dst[c] = img.plane(shiftstack::channel_at(c));
  shiftstack::stream::PassReader(h).read_rows(h.data_window.y0, h.data_window.y1, want, dst,
                                              size_t(h.data_window.width()));
  return img;
}

// `path`: a passes.json listing `files` (relative to it), file i shifted by (shift_x[i], 0), or
// unshifted where shift_x is empty.
inline void write_passes_json(const std::string& path, const std::vector<std::string>& files,
                              const std::vector<double>& shift_x = {}) {
  std::string json = "{\"passes\": [";
  for (size_t i = 0; i < files.size(); ++i)
    json += std::string(i ? ", " : "") + "{\"file\": \"" + files[i] + "\", \"shift\": [" +
            std::to_string(shift_x.empty() ? 0.0 : shift_x[i]) + ", 0]}";
  std::ofstream(path) << json << "]}";
}

}  // namespace testutil
