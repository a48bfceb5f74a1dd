// Shared by the filter tests: PassViews over whole in-memory images (no ring wrap).
#pragma once

#include <vector>

#include "core/image.h"
#include "filter/filter.h"

namespace testutil {

inline std::vector<shiftstack::filter::PassView> views_of(
    const std::vector<shiftstack::PlanarImage>& imgs, const std::vector<shiftstack::Shift>& s) {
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

}  // namespace testutil
