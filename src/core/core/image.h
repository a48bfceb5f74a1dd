// A planar (structure-of-arrays) float image over a Region, one plane per present channel.
// Render fills strips of it, stream moves it to and from EXR, filter reads windows of it.
#pragma once

#include <cstddef>
#include <stdexcept>
#include <vector>

#include "core/channels.h"
#include "core/region.h"

namespace shiftstack {

class PlanarImage {
 public:
  PlanarImage() = default;
  PlanarImage(Region region, ChannelSet channels) { reset(region, channels); }

  void reset(Region region, ChannelSet channels) {
    region_ = region;
    channels_ = channels;
    const size_t n = size_t(region.area());
    for (int c = 0; c < kNumChannels; ++c) {
      if (channels.has(channel_at(c)))
        planes_[c].assign(n, 0.0f);
      else
        planes_[c].clear();
    }
  }

  const Region& region() const { return region_; }
  ChannelSet channels() const { return channels_; }
  int width() const { return region_.width(); }
  int height() const { return region_.height(); }

  float* plane(Channel c) { return planes_[int(c)].empty() ? nullptr : planes_[int(c)].data(); }
  const float* plane(Channel c) const {
    return planes_[int(c)].empty() ? nullptr : planes_[int(c)].data();
  }
  // Pointer to the first pixel of image row y (absolute coordinates) of channel c.
  float* row(Channel c, int y) { return plane(c) + size_t(y - region_.y0) * size_t(width()); }
  const float* row(Channel c, int y) const {
    return plane(c) + size_t(y - region_.y0) * size_t(width());
  }
  float& at(Channel c, int x, int y) { return row(c, y)[x - region_.x0]; }
  float at(Channel c, int x, int y) const { return row(c, y)[x - region_.x0]; }

  size_t bytes() const {
    size_t b = 0;
    for (auto& p : planes_) b += p.size() * sizeof(float);
    return b;
  }

 private:
  Region region_;
  ChannelSet channels_;
  std::vector<float> planes_[kNumChannels];
};

}  // namespace shiftstack
