// The tile cache: for a sweep down the image in bands of full-width rows, keeps for every pass
// the rows of the current band plus a halo of `radius` rows, decoded whole EXR chunks at a time
// into a ring of rows, so each chunk is decoded once per sweep. Room for one more band is kept
// so the next band can be prefetched while the current one is filtered. Memory is allocated once
// and accounted exactly.
#pragma once

#include <atomic>
#include <vector>

#include "filter/filter.h"
#include "stream/pass_io.h"

namespace shiftstack::stream {

class BandCache {
 public:
  BandCache(const std::vector<PassHeader>& passes, const std::vector<PassShift>& shifts,
            ChannelSet want, int radius, int band_rows);
  ~BandCache();
  // Bytes the cache will hold for these passes and settings (ring buffers plus an upper bound on
  // the EXR decoder's own chunk buffers).
  static size_t bytes_for(const std::vector<PassHeader>& passes, ChannelSet want, int radius,
                          int band_rows);
  // Makes rows [y0 - radius, y1 + radius) (clipped to the image) resident in every pass. Safe to
  // call for band b+1 while views of band b are being read, if both bands have <= band_rows rows.
  void load(int y0, int y1);
  std::vector<filter::PassView> views() const;
  size_t bytes() const { return bytes_; }
  // Colour samples decoded so far that are NaN or +-Inf (treated as missing by the filter) and
  // that are negative (kept as they are); each chunk is counted once per sweep.
  long nonfinite_samples() const { return nonfinite_; }
  long negative_samples() const { return negative_; }

 private:
  struct Ring;
  std::vector<Ring> rings_;
  Region image_;
  int radius_, band_rows_;
  ChannelSet want_;
  size_t bytes_ = 0;
  std::atomic<long> nonfinite_{0}, negative_{0};
};

}  // namespace shiftstack::stream
