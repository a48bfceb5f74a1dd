// A half-open rectangle of pixels, [x0, x1) x [y0, y1), in image coordinates (x right, y down).
// The one region type that render, stream and filter all speak.
#pragma once

#include <algorithm>
#include <cstdint>
#include <string>

namespace shiftstack {

struct Region {
  int x0 = 0, y0 = 0, x1 = 0, y1 = 0;

  static Region of_size(int w, int h) { return {0, 0, w, h}; }
  int width() const { return std::max(0, x1 - x0); }
  int height() const { return std::max(0, y1 - y0); }
  int64_t area() const { return int64_t(width()) * int64_t(height()); }
  bool empty() const { return x1 <= x0 || y1 <= y0; }
  bool contains(int x, int y) const { return x >= x0 && x < x1 && y >= y0 && y < y1; }
  bool contains(const Region& r) const {
    return r.empty() || (r.x0 >= x0 && r.x1 <= x1 && r.y0 >= y0 && r.y1 <= y1);
  }
  Region intersect(const Region& o) const {
    return {std::max(x0, o.x0), std::max(y0, o.y0), std::min(x1, o.x1), std::min(y1, o.y1)};
  }
  Region expand(int r) const { return {x0 - r, y0 - r, x1 + r, y1 + r}; }
  bool operator==(const Region&) const = default;
  std::string str() const {
    return "[" + std::to_string(x0) + "," + std::to_string(x1) + ")x[" + std::to_string(y0) + "," +
           std::to_string(y1) + ")";
  }
};

}  // namespace shiftstack
