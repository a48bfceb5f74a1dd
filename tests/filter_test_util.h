// Shared by the filter tests: PassViews over whole in-memory images (no ring wrap).
#pragma once

#include <vector>

#include "core/image.h"
#include "filter/filter.h"

namespace testutil {

inline std::vector<shiftstack::filter::PassView> views_of(
    const std::vector<shiftstack::PlanarImage>& imgs, const std::vector<shiftstack::PassShift>& s) {
  std::vector<shiftstack::filter::PassView> v(imgs.size());
  for (size_t j = 0; j < imgs.size(); ++j) {
    for (int c = 0; c < shiftstack::kNumChannels; ++c)
      v[j].base[c] = imgs[j].plane(shiftstack::channel_at(c));
    v[j].row_stride = size_t(imgs[j].width());
    v[j].ring_rows = imgs[j].height();
    v[j].rows = imgs[j].region();
    v[j].shift = s[j];
  }
  return v;
}

inline std::vector<shiftstack::filter::PassView> views_of(
    const std::vector<shiftstack::PlanarImage>& imgs, const std::vector<shiftstack::Shift>& s) {
  return views_of(imgs, std::vector<shiftstack::PassShift>(s.begin(), s.end()));
}

// Per-pixel Sobol shifts of passes 0..k of a run with this seed.
inline std::vector<shiftstack::PassShift> sobol_shifts(int k, uint64_t seed) {
  std::vector<shiftstack::PassShift> s;
  for (int j = 0; j < k; ++j) s.push_back(shiftstack::PassShift::sobol(seed, j));
  return s;
}

}  // namespace testutil
