#include "kernel_common.h"

#include <algorithm>

#include "core/simd.h"

namespace shiftstack::filter::detail {

namespace {
// Whether all n values equal v. An int accumulation GCC vectorises (a bool `&=` it did not, and
// these checks, over every tile's window of every pass, were 5 % of a sweep of uncompressed
// passes).
SHIFTSTACK_CLONES bool all_equal(const float* __restrict row, int n, float v) {
  int diff = 0;
  for (int x = 0; x < n; ++x) diff |= row[x] != v;
  return diff == 0;
}

bool constant_over(const std::vector<PassView>& passes, const Region& win, Channel c, bool finite) {
  const float v0 = passes[0].at(c, win.x0, win.y0);
  if (!(v0 == v0) || (finite && !std::isfinite(v0))) return false;
  for (const PassView& v : passes)
    for (int y = win.y0; y < win.y1; ++y)
      if (!all_equal(v.row(c, y) - v.x_origin + win.x0, win.width(), v0)) return false;
  return true;
}
}  // namespace

bool group_constant(const std::vector<PassView>& passes, const Region& win, ChannelGroup g,
                    bool finite) {
  for (Channel c : ChannelSet::of_groups({g}).list())
    if (!constant_over(passes, win, c, finite)) return false;
  return true;
}

SHIFTSTACK_CLONES void ratio_row(int n, const float* __restrict s, const float* __restrict c,
                                 float none, float* __restrict o) {
  for (int x = 0; x < n; ++x) {  // [vectorised]
    const float q = s[x] / c[x];
    o[x] = c[x] > 0.0f ? q : none;
  }
}

ShiftPlanes::ShiftPlanes(const std::vector<PassView>& passes, const Region& window) : win(window) {
  for (const PassView& v : passes) per_pixel |= v.shift.per_pixel;
  if (!per_pixel) return;
  area = size_t(win.area());
  xy.resize(passes.size() * 2 * area);
  for (size_t j = 0; j < passes.size(); ++j)
    for (int py = win.y0; py < win.y1; ++py) {
      const PassShift& ps = passes[j].shift;
      float* px = xy.data() + j * 2 * area + size_t(py - win.y0) * win.width();
      if (ps.per_pixel) {
        sobol_shift_row(ps.seed, py, ps.index, win.x0, win.width(), px, px + area);
      } else {
        std::fill(px, px + win.width(), ps.constant.x);
        std::fill(px + area, px + area + win.width(), ps.constant.y);
      }
    }
}

}  // namespace shiftstack::filter::detail

namespace shiftstack::filter {

namespace {
size_t scratch_without_selection(const FilterParams& p, Mode m, int passes, int w, int h);
}

size_t kernel_scratch_bytes(const FilterParams& p, Mode m, int passes, int w, int h) {
  size_t b = scratch_without_selection(p, m, passes, w, h);
  if (p.weights == Weights::Adaptive && p.select > 0.0f &&
      (m == Mode::Progressive || m == Mode::Full)) {
    // the selection: both candidates' planes and weights on themselves, the LDR mean and variance
    // over the tile, the default as the restore stage will leave it, the feature-led candidate's
    // means over its window and rows, the rows of select_blocks, ldr_noise and feature_noise_self
    // (doubles) and the blocks' sums and gains
    const size_t tn = size_t(w) * size_t(h),
                 win = size_t(w + 2 * p.radius) * size_t(h + 2 * p.radius);
    const size_t blocks =
        size_t(w / FilterParams::kSelectCols + 1) * size_t(h / FilterParams::kSelectRows + 1);
    b += (8 * tn + 6 * tn + 3 * tn + 10 * win + 7 * size_t(w)) * sizeof(float) +
         ((detail::kSelectRowScratch + detail::kNoiseRowScratch + detail::kFeatNoiseRowScratch) *
              size_t(w) +
          3 * blocks) *
             sizeof(double);
  }
  return b;
}

namespace {
size_t scratch_without_selection(const FilterParams& p, Mode m, int passes, int w, int h) {
  if (p.wide() && p.weights == Weights::Adaptive && (m == Mode::Progressive || m == Mode::Full)) {
    // the two radii one after the other, the wider one the larger; beside it the weights of the
    // wide window and its output, and the noise level's planes
    const FilterParams pw = p.wide_window();
    const size_t nw = size_t(w + 2 * FilterParams::kNoiseRadius),
                 nh = size_t(h + 2 * FilterParams::kNoiseRadius);
    return scratch_without_selection(pw, m, passes, w, h) +
           (4 * size_t(w) * size_t(h) + 2 * nw * nh + size_t(passes)) * sizeof(float);
  }
  const size_t K = size_t(std::max(1, passes)), R = size_t(p.radius), F = size_t(p.patch);
  const size_t D = 2 * R + 1, tn = size_t(w) * size_t(h);
  const size_t win = (w + 2 * R) * (h + 2 * R);  // the window: per-pixel shift planes
  size_t floats = 0;
  if (p.weights == Weights::Adaptive && (m == Mode::Progressive || m == Mode::Full)) {
    // With the resampling candidate, candidate A is formed over the tile grown by the error
    // sums' reach, and per half; beside it B's planes, the errors and their sums.
    const size_t S = p.resample > 0.0f ? size_t(FilterParams::kSelectRadius) : 0;
    const size_t wa = size_t(w) + 2 * S, ha = size_t(h) + 2 * S, ta = wa * ha;
    // adaptive_tile splits its region until the weights of all offsets (and with the median cap
    // every pass's estimate) take at most this
    const size_t per_pixel = D * D + (p.fold_cap == FoldCap::Median ? 3 * K : 0);
    const size_t wall =
        std::min(per_pixel * ta, std::max(per_pixel, detail::kMaxWeightBytes / sizeof(float)));
    // (the statistics' window grown by the first round's detail rule's reach; the rule's rows:
    // 5 of tests and counts, kDetailRadius + 1 of new variances not yet written)
    const size_t G = R + F + 1 + size_t(FilterParams::kDetailRadius);
    const size_t grown = (wa + 2 * G) * (ha + 2 * G);
    const size_t awin = (wa + 2 * R) * (ha + 2 * R);
    floats = (6 + size_t(FilterParams::kDetailRadius)) * (wa + 2 * G) + 24 * grown + 2 * K * awin +
             wall + 4 * (wa + 2 * F) * (ha + 2 * F) + 28 * ta + K * D * D;
    // B's sums, fits and their errors over the tile grown by twice the reach (order 2; the others
    // over the grown tile: 33 + 21 + 3 + 2 planes), and over the grown tile both halves' sums,
    // beta1, B's values and the error sums (15 + 1 + 12 + 2 + 2).
    const size_t tb = (wa + 2 * S) * (ha + 2 * S);
    if (S > 0) floats += 24 * ta + 2 * K * awin + 59 * tb + 32 * ta;
    // the plane fit's rows (PlaneRows)
    if (p.plane > 0.0f) floats += detail::kPlaneRowScratch * wa;
    // the normals' slopes (6 planes), their rows' flags and the extrapolated normals' rows
    if (p.normal_slopes) floats += 6 * ta + ha + 3 * wa;
    // the strata cap's first-hit flags, K bytes a pixel
    if (p.fold_cap == FoldCap::Median) floats += (K * ta + sizeof(float) - 1) / sizeof(float);
  } else if (m != Mode::Average) {
    // filter_tile: shift planes, spatial table, accumulators (the full mode's tile copy);
    // noshift_tile: its statistics planes
    floats = 2 * K * win + K * D * D + 8 * size_t(w) + 3 * tn + 14 * win;
  }
  return floats * sizeof(float) + 64 * 1024;  // and the vectors' own bookkeeping, with margin
}
}  // namespace

}  // namespace shiftstack::filter
