// The tile cache: for a sweep down the image in bands of full-width rows, keeps for every pass
// the rows of the current band plus a halo of `radius` rows, decoded whole EXR chunks at a time
// into a ring of rows, so each chunk is decoded once per sweep. Room for one more band is kept
// so the next band can be prefetched while the current one is filtered. Where memory is too
// short for rings of whole chunks (`whole_chunks` false: tall chunks, a row of 64-line tiles,
// in a tight budget), the rings of the files whose chunks are merged straight into the rows
// (PassHeader::chunk_direct) hold the rows the bands need alone, and a chunk that two bands
// share is decoded for each. The passes are decoded
// by `lanes` tasks side by side, each taking the next pass with its own chunk buffers
// (ChunkBuffers, lent to every ZIP reader), so the decoders' memory is that of `lanes` chunks,
// not of one per pass. Memory is allocated once and accounted exactly.
#pragma once

#include <vector>

#include "filter/filter.h"
#include "stream/pass_io.h"

namespace shiftstack::stream {

class BlockPool;

class BandCache {
 public:
  // The rings come from `pool` where given (and go back to it with the cache), else are owned.
  // colour_scale (a power of two) multiplies every colour sample as it is decoded (a finite one
  // that would overflow becomes +-FLT_MAX), so the views hold colour in the units the filter is
  // given (colour_scale_for); 1 leaves the decoded bits. Every depth sample is multiplied by
  // 2^-u, 2^u the passes' depth unit (PassMeta::depth_unit; the first pass's, the filter's
  // check_inputs refuses passes whose units differ), so that the filter's float arithmetic on
  // depth (squares, variances) works near 1 whatever the scene's units, and a scene times 2^j (its
  // unit 2^j times) gives the filter the same numbers; FLT_MAX in a pass whose unit's kMissDepth
  // passes float (the renderer's sky there: miss_depth) becomes kMissDepth, as any other scale's.
  BandCache(const std::vector<PassHeader>& passes, const std::vector<PassShift>& shifts,
            ChannelSet want, int radius, int band_rows, int lanes, BlockPool* pool = nullptr,
            float colour_scale = 1.0f, bool whole_chunks = true);
  ~BandCache();
  // Bytes the cache will hold for these passes and settings (ring buffers plus an upper bound on
  // the EXR decoders' chunk buffers: the lanes' and those of the readers that keep their own).
  static size_t bytes_for(const std::vector<PassHeader>& passes, ChannelSet want, int radius,
                          int band_rows, int lanes, bool whole_chunks = true);
  // The sizes of the blocks the cache takes from its pool (one ring per pass).
  static std::vector<size_t> block_sizes(const std::vector<PassHeader>& passes, ChannelSet want,
                                         int radius, int band_rows, bool whole_chunks = true);
  // Makes rows [y0 - radius, y1 + radius) (clipped to the image) resident in every pass. Safe to
  // call for band b+1 while views of band b are being read, if both bands have <= band_rows rows.
  void load(int y0, int y1);
  std::vector<filter::PassView> views() const;
  size_t bytes() const { return bytes_; }
  // Colour samples decoded so far that are NaN or +-Inf (treated as missing by the filter) and
  // that are negative (kept as they are), as the files hold them; each chunk is counted once per
  // sweep. Over every pass,
  // and for pass j alone; not to be read while a load runs.
  long nonfinite_samples() const;
  long negative_samples() const;
  long nonfinite_samples(size_t j) const;
  long negative_samples(size_t j) const;

 private:
  struct Ring;
  void load_ring(size_t j, int need_hi, ChunkBuffers* buffers);
  std::vector<Ring> rings_;
  std::vector<ChunkBuffers> lane_buffers_;
  Region image_;
  int radius_, band_rows_;
  ChannelSet want_;
  float colour_scale_ = 1.0f, depth_scale_ = 1.0f, depth_sky_ = 0.0f;
  size_t bytes_ = 0;
};

// The power of two nearest the exposure E (2^k, k = round(log2 E)): the sweep hands the filter
// colour times it and the exposure E / 2^k, in [2^-0.5, 2^0.5], so that the filter's float
// arithmetic works on colour in display units whatever the scene's units, and a scene's colour
// times 2^j with the exposure divided by 2^j gives the filter the same numbers, bit for bit. 1 for
// E in [2^-0.5, 2^0.5) (the default E = 1: the decoded bits as they are).
float colour_scale_for(float exposure);

}  // namespace shiftstack::stream
