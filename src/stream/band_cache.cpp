#include "stream/band_cache.h"

#include <tbb/parallel_for.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdlib>
#include <limits>
#include <memory>

#include "block_pool.h"
#include "core/error.h"
#include "core/fp_mode.h"
#include "core/simd.h"

namespace shiftstack::stream {

namespace {
// Adds the counts of one row's values that are not finite and that are negative (32-bit counts,
// so that the loop vectorises at the clone's full width; a row has at most 2^20 values).
SHIFTSTACK_CLONES void count_bad_row(int n, const float* __restrict p, long* bad, long* neg) {
  int b = 0, g = 0;
  for (int i = 0; i < n; ++i) {
    b += (p[i] - p[i]) == 0.0f ? 0 : 1;  // NaN and infinities give NaN
    g += p[i] < 0.0f ? 1 : 0;
  }
  *bad += b;
  *neg += g;
}

// x times s (a power of two); a finite value that overflows becomes +-FLT_MAX, so that a sample
// the file holds as a number stays one.
inline float scaled(float x, float s) {
  const float v = x * s;
  const bool over = (v - v) != 0.0f && (x - x) == 0.0f;
  return over ? std::copysign(std::numeric_limits<float>::max(), x) : v;
}

// Colour samples into display units: one row's values scaled.
SHIFTSTACK_CLONES void scale_row(int n, float s, float* __restrict p) {
  for (int i = 0; i < n; ++i) p[i] = scaled(p[i], s);
}

// Depth samples into the depth unit: each scaled, but FLT_MAX itself becomes sky (render's sky of
// a scene whose kMissDepth units pass float, kMissDepth in the unit: the same number as any other
// scale's).
SHIFTSTACK_CLONES void depth_row(int n, float s, float sky, float* __restrict p) {
  for (int i = 0; i < n; ++i)
    p[i] = p[i] == std::numeric_limits<float>::max() ? sky : scaled(p[i], s);
}

int round_up(int v, int m) {
  return (v + m - 1) / m * m;
}

// The rows a pass's reads are whole multiples of: its chunks' (BandCache: whole_chunks, or a file
// whose chunks only OpenEXR's own unpacking reads), else 1 (rows alone).
int read_unit(const PassHeader& h, bool whole_chunks) {
  return whole_chunks || !h.chunk_direct ? std::max(1, h.chunk_lines) : 1;
}

int ring_rows(const PassHeader& h, int radius, int band_rows, bool whole_chunks) {
  // two bands (the one filtered and the next, loading) and their halos, and the rest of the last
  // unit read
  const int unit = read_unit(h, whole_chunks);
  const int need = 2 * band_rows + 2 * radius + unit - 1;
  return std::min(round_up(need, unit), round_up(h.data_window.height(), unit));
}

int present(const PassHeader& h, ChannelSet want) {
  int n = 0;
  for (Channel c : want.list()) n += h.channels.has(c);
  return n;
}

size_t ring_bytes(const PassHeader& h, ChannelSet want, int radius, int band_rows,
                  bool whole_chunks) {
  return size_t(ring_rows(h, radius, band_rows, whole_chunks)) * size_t(h.data_window.width()) *
         size_t(present(h, want)) * sizeof(float);
}
}  // namespace

struct BandCache::Ring {
  std::unique_ptr<PassReader> reader;
  PassShift shift;
  int cap = 0, unit = 1, hi = 0;  // unit: read_unit
  // channel-major: [channel slot][ring row][x]; not zero-filled (every row is read from its pass
  // before a view shows it, and zeroing the whole budget up front took 5 % of a sweep, serially)
  BlockPool::Lease data;
  float* plane[kNumChannels] = {};
  long nonfinite = 0, negative = 0;  // this pass's share of the counts (one lane loads a ring)
};

namespace {
int lane_count(size_t passes, int lanes) {
  return std::max(1, std::min(lanes, int(passes)));
}
}  // namespace

size_t BandCache::bytes_for(const std::vector<PassHeader>& passes, ChannelSet want, int radius,
                            int band_rows, int lanes, bool whole_chunks) {
  size_t total = 0, lent = 0;
  for (const auto& h : passes) {
    const size_t w = size_t(h.data_window.width());
    total += block_footprint(ring_bytes(h, want, radius, band_rows, whole_chunks));
    // The decoder's own buffers (no chunk of rows of their own: the ring's reads are whole
    // chunks, or rows a direct file merges straight in), or for the direct files the lanes'.
    total += PassReader::buffer_bytes(int(w), h.file_channels, h.chunk_lines, false, h.chunk_direct,
                                      true);
    if (h.chunk_direct) lent = std::max(lent, ChunkBuffers::bytes_for(h));
  }
  return total + size_t(lane_count(passes.size(), lanes)) * lent;
}

std::vector<size_t> BandCache::block_sizes(const std::vector<PassHeader>& passes, ChannelSet want,
                                           int radius, int band_rows, bool whole_chunks) {
  std::vector<size_t> v;
  for (const auto& h : passes) v.push_back(ring_bytes(h, want, radius, band_rows, whole_chunks));
  return v;
}

BandCache::BandCache(const std::vector<PassHeader>& passes, const std::vector<PassShift>& shifts,
                     ChannelSet want, int radius, int band_rows, int lanes, BlockPool* pool,
                     float colour_scale, bool whole_chunks)
    : rings_(passes.size()),
      lane_buffers_(size_t(lane_count(passes.size(), lanes))),
      radius_(radius),
      band_rows_(band_rows),
      want_(want),
      colour_scale_(colour_scale) {
  if (passes.empty()) throw Error("band cache", "internal: no passes");
  image_ = passes[0].data_window;
  // depth in the passes' unit (check_inputs: they share it); FLT_MAX is the sky where the unit's
  // kMissDepth passes float (miss_depth)
  const int u = passes[0].meta.depth_unit;
  depth_scale_ = std::ldexp(1.0f, -u);
  depth_sky_ = miss_depth(u) == std::numeric_limits<float>::max()
                   ? kMissDepth
                   : std::numeric_limits<float>::max() * depth_scale_;
  bytes_ = bytes_for(passes, want, radius, band_rows, lanes, whole_chunks);
  for (size_t j = 0; j < passes.size(); ++j) {
    Ring& r = rings_[j];
    r.reader = std::make_unique<PassReader>(passes[j]);
    r.shift = shifts[j];
    r.unit = read_unit(passes[j], whole_chunks);
    r.cap = ring_rows(passes[j], radius, band_rows, whole_chunks);
    r.hi = image_.y0;
    const size_t plane = size_t(r.cap) * size_t(image_.width());
    const size_t bytes = ring_bytes(passes[j], want, radius, band_rows, whole_chunks);
    r.data = pool ? pool->take(bytes) : BlockPool::own(bytes);
    float* data = static_cast<float*>(r.data.get());
    size_t slot = 0;
    for (Channel c : want.list())
      if (passes[j].channels.has(c)) r.plane[int(c)] = data + plane * slot++;
  }
}

BandCache::~BandCache() = default;

void BandCache::load(int y0, int y1) {
  if (y1 - y0 > band_rows_) throw Error("band cache", "internal: band larger than planned");
  const int need_hi = std::min(image_.y1, y1 + radius_);
  // Each lane decodes the next pass not yet taken, in its own chunk buffers: at most one read per
  // set at a time, however TBB schedules the lanes.
  std::atomic<size_t> next{0};
  auto lane = [&](size_t l) {
    for (size_t j; (j = next.fetch_add(1)) < rings_.size();)
      load_ring(j, need_hi, &lane_buffers_[l]);
  };
  tbb::parallel_for(size_t(0), lane_buffers_.size(), lane);
}

void BandCache::load_ring(size_t j, int need_hi, ChunkBuffers* buffers) {
  const size_t W = size_t(image_.width());
  Ring& r = rings_[j];
  while (r.hi < need_hi) {
    // whole read units (chunks, or rows alone), as many as are needed and lie together in the
    // ring (its rows from `slot` to its end), in one read: the reader takes an uncompressed
    // file's lines with one call for many
    const int c0 = r.hi, slot_row = (c0 - image_.y0) % r.cap;
    const int c1 =
        std::min({image_.y1, c0 + round_up(need_hi - c0, r.unit), c0 + r.cap - slot_row});
    const size_t slot = size_t(slot_row);
    float* dst[kNumChannels] = {};
    for (int c = 0; c < kNumChannels; ++c)
      if (r.plane[c]) dst[c] = r.plane[c] + slot * W;
    r.reader->read_rows(c0, c1, want_, dst, W, buffers);
    long bad = 0, neg = 0;
    for (Channel c : {Channel::R, Channel::G, Channel::B}) {
      float* p = dst[int(c)];
      if (!p) continue;
      for (int y = c0; y < c1; ++y) {
        count_bad_row(int(W), p + size_t(y - c0) * W, &bad, &neg);
        if (colour_scale_ != 1.0f) scale_row(int(W), colour_scale_, p + size_t(y - c0) * W);
      }
    }
    if (float* p = dst[int(Channel::Z)]; p && depth_scale_ != 1.0f)
      for (int y = c0; y < c1; ++y)
        depth_row(int(W), depth_scale_, depth_sky_, p + size_t(y - c0) * W);
    r.nonfinite += bad;
    r.negative += neg;
    r.hi = c1;
  }
}

long BandCache::nonfinite_samples() const {
  long n = 0;
  for (const Ring& r : rings_) n += r.nonfinite;
  return n;
}

long BandCache::negative_samples() const {
  long n = 0;
  for (const Ring& r : rings_) n += r.negative;
  return n;
}

long BandCache::nonfinite_samples(size_t j) const {
  return rings_[j].nonfinite;
}

long BandCache::negative_samples(size_t j) const {
  return rings_[j].negative;
}

std::vector<filter::PassView> BandCache::views() const {
  std::vector<filter::PassView> v(rings_.size());
  for (size_t j = 0; j < rings_.size(); ++j) {
    const Ring& r = rings_[j];
    for (int c = 0; c < kNumChannels; ++c) v[j].base[c] = r.plane[c];
    v[j].row_stride = size_t(image_.width());
    v[j].ring_rows = r.cap;
    v[j].y_origin = image_.y0;
    v[j].x_origin = image_.x0;
    v[j].rows = {image_.x0, std::max(image_.y0, r.hi - r.cap), image_.x1, r.hi};
    v[j].shift = r.shift;
  }
  return v;
}

float colour_scale_for(float exposure) {
  return std::ldexp(1.0f, nearest_power_of_two_exponent(exposure));
}

}  // namespace shiftstack::stream
