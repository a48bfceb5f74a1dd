// Internal to the filter library: what the kernels share (a branch-free exp, the spatial term,
// per-pixel shift planes, the test for a channel group with one value over a window).
#pragma once

#include <bit>
#include <cmath>
#include <cstdint>
#include <initializer_list>
#include <limits>
#include <memory>
#include <new>
#include <string>
#include <utility>
#include <vector>

#include "filter/filter.h"

namespace shiftstack::filter::detail {

// An allocator whose value-initialisation leaves the elements as they are: a Scratch vector sized
// with resize(n) or Scratch(n) is not zero-filled (a tile's kernels fill most of their planes
// whole, and zero-filling them cost ~5 % of a sweep's CPU). Scratch(n, v) still fills with v.
template <class T>
struct NoInitAlloc : std::allocator<T> {
  template <class U>
  struct rebind {
    using other = NoInitAlloc<U>;
  };
  NoInitAlloc() = default;
  template <class U>
  NoInitAlloc(const NoInitAlloc<U>&) noexcept {}
  template <class U, class... A>
  void construct(U* p, A&&... a) {
    if constexpr (sizeof...(A) == 0)
      ::new (static_cast<void*>(p)) U;  // default-initialised: left as the memory was
    else
      ::new (static_cast<void*>(p)) U(std::forward<A>(a)...);
  }
};
template <class T>
using Scratch = std::vector<T, NoInitAlloc<T>>;

// The value among `all` whose name is s (the parse_* functions of filter.h).
template <class E>
bool parse_named(const std::string& s, std::initializer_list<E> all, const char* (*name)(E),
                 E* out) {
  for (E e : all)
    if (s == name(e)) {
      *out = e;
      return true;
    }
  return false;
}

// exp(-a) for a in [0, 87]: Cody-Waite reduction and a degree-7 polynomial; relative error
// about 1e-7. Plain arithmetic only, so scalar and vector code give the same bits.
inline float exp_neg(float a) {
  const float x = -a;
  const float t = x * 1.44269504088896341f;
  const int i = int(t - 0.5f);  // t <= 0: truncation of t - 0.5 rounds to nearest
  const float fi = float(i);
  float r = x - fi * 0.693359375f;
  r = r - fi * -2.12194440e-4f;
  float p = 1.98412698e-4f;
  p = p * r + 1.38888889e-3f;
  p = p * r + 8.33333333e-3f;
  p = p * r + 4.16666667e-2f;
  p = p * r + 1.66666667e-1f;
  p = p * r + 0.5f;
  p = p * r + 1.0f;
  p = p * r + 1.0f;
  const float scale = std::bit_cast<float>(uint32_t(i + 127) << 23);
  return p * scale;
}

// log(1 + x) for x >= 0, +inf and NaN as they are: 1 + x split into exponent and mantissa in
// [sqrt(1/2), sqrt(2)), Cephes' degree-9 polynomial for the mantissa's log, and the rounding of
// 1 + x put back to first order ((x - (u - 1)) / u). Relative error at most 1.3e-7 against the
// double log1p over every 7th finite float (libm's log1pf: 8.1e-8). Plain arithmetic and one
// comparison per select, so it vectorises (libm's log1pf does not) and scalar and vector code give
// the same bits.
inline float log1p_pos(float x) {
  const float u = 1.0f + x;
  const uint32_t b = std::bit_cast<uint32_t>(u);
  const float m = std::bit_cast<float>((b & 0x007fffffu) | 0x3f000000u);  // [1/2, 1)
  const float e0 = float(int((b >> 23) & 0xffu) - 126);
  const bool low = m < 0.707106781186547524f;
  const float e = low ? e0 - 1.0f : e0;
  const float f = low ? m + m - 1.0f : m - 1.0f;  // the mantissa's log is log(1 + f)
  const float z = f * f;
  float y = 7.0376836292e-2f;
  y = y * f - 1.1514610310e-1f;
  y = y * f + 1.1676998740e-1f;
  y = y * f - 1.2420140846e-1f;
  y = y * f + 1.4249322787e-1f;
  y = y * f - 1.6668057665e-1f;
  y = y * f + 2.0000714765e-1f;
  y = y * f - 2.4999993993e-1f;
  y = y * f + 3.3333331174e-1f;
  y = y * f * z;
  y = y + e * -2.12194440e-4f;
  y = y - 0.5f * z;
  float r = f + y;
  r = r + e * 0.693359375f;
  r = r + (x - (u - 1.0f)) / u;
  return x < std::numeric_limits<float>::infinity() ? r : x;
}

// o = s / c where c > 0, else `none`, along a row (the division is done everywhere, so it
// vectorises; kernel_common.cpp).
void ratio_row(int n, const float* s, const float* c, float none, float* o);

// Weights below exp(-kMaxArg) ~ 1e-26 are 0: the products of smaller ones with a sample go
// denormal, which costs a microcode assist per operation (kernels run with IEEE denormals).
inline constexpr float kMaxArg = 60.0f;

inline float clamp_arg(float a) {
  return a < 87.0f ? a : 87.0f;
}  // NaN -> 87 as well

// The spatial term for an offset (dx, dy) between a pixel's position and a sample's.
inline double spatial_weight(const FilterParams& p, double dx, double dy) {
  const double s = p.sigma_value();
  const double d2 = dx * dx + dy * dy;
  const double d = p.spatial == Spatial::Linear ? std::sqrt(d2) : d2;
  return std::exp(-d / (2.0 * s * s));
}

// Largest block of per-offset weights one adaptive_tile call keeps (bigger regions are split).
inline constexpr size_t kMaxWeightBytes = size_t(8) << 20;
// Rows of doubles (tile width each) of the selection's per-row scratch (select_blocks: the 3x3
// sums and counts, the row's inputs, the two candidates' terms per channel), of ldr_noise's and
// of feature_noise_self's (a cell's sums, the groups' variances and the mean depth).
inline constexpr size_t kSelectRowScratch = 14, kNoiseRowScratch = 7, kFeatNoiseRowScratch = 6;
// The coarse gate's variance for strata passes (2 or more), per pixel of region g (row-major):
// the variance of the passes' mean of LDR colour (exposure applied, clamped) summed over RGB.
// Between cells strata passes also differ by the pixel's sub-pixel detail (a thin wire one cell
// sees), which is not noise. So where at least half their cells, and two of them or more (every
// cell where there are fewer), hold two passes, it is pooled within the cells of two or more
// (the others in the mean alone), as the selection measures the noise (ldr_noise). Elsewhere
// (the first round, no cell with two yet, or too few pairs) each channel's variance of the LDR
// samples over all passes after the first round's detail rule (first_round_detail_at: where
// the passes' spread continues along a line it is an edge the shifts moved, and the pixel's
// variance is the median of those around; the rule's tests on the samples themselves), over
// its finite samples; that reads kDetailRadius pixels around g (inside image). False, var not
// written, for other passes. Working memory: 6 g.area() floats and kNoiseRowScratch g.width()
// doubles, or 10 floats per pixel of g grown by kDetailRadius and its rows.
bool gate_noise_of_mean(const std::vector<PassView>& passes, float exposure, const Region& image,
                        const Region& g, float* var);
// The detail rule's plain form for one pixel and channel (strata passes, 2 or more): the LDR
// samples' variance after the detail rule (< 0 where under 2 finite samples), in double, every
// statistic from the passes themselves (coarse_reference's).
double detail_ldr_variance_reference(const std::vector<PassView>& passes, double exposure,
                                     const Region& image, int x, int y, Channel ch);
// Rows of floats (tile width each) the plane fit keeps per tile row (PlaneRows in adaptive.cpp).
inline constexpr size_t kPlaneRowScratch = 26;

// True if every channel of group g has one value (the same bits up to the sign of zero) over
// `win` in every pass; false for NaN, and with `finite` for infinities too.
bool group_constant(const std::vector<PassView>& passes, const Region& win, ChannelGroup g,
                    bool finite = false);

// Every pass's shift at every pixel of a window (from the pass's seed and index where it is per
// pixel), for the kernels' spatial terms; empty where all passes have constant shifts.
struct ShiftPlanes {
  Region win;
  size_t area = 0;
  bool per_pixel = false;
  std::vector<float> xy;  // pass j: x plane, then y plane
  ShiftPlanes(const std::vector<PassView>& passes, const Region& window);
  const float* x(int j, int px, int py) const {
    return xy.data() + size_t(j) * 2 * area + size_t(py - win.y0) * win.width() + (px - win.x0);
  }
  const float* y(int j, int px, int py) const { return x(j, px, py) + area; }
};

}  // namespace shiftstack::filter::detail
