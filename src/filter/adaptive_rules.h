// Internal to the filter library: the adaptive weights' per-pixel rules, shared by the fast
// kernel (adaptive.cpp, row by row in float) and its plain reference (adaptive_reference.cpp,
// pixel by pixel in double): the feature channels and their groups, the strata cells
// (CellGroups), the fold's caps, the first round's detail rule, the bright-structure and
// normal-slope tests, the plane fit's solution, the candidates' blend and the selection's blocks.
// Each is stated here once, per pixel; the reference calls every one, the kernel calls those it
// applies per pixel and mirrors the rest in its row loops (the loops' comments name the rule they
// follow). The rows themselves (SHIFTSTACK_CLONES loops) stay in adaptive.cpp.
#pragma once

#include <algorithm>
#include <cmath>
#include <limits>
#include <vector>

#include "filter/filter.h"
#include "kernel_common.h"

namespace shiftstack::filter::rules {

constexpr float kEps = 1e-10f;  // keeps a colour distance finite where both variances are 0
// A pass's estimate in exposure units, negative and NaN values as 0: to_ldr before its clamp to 1.
inline float exposed(float v, float E) {
  const float x = v * E;
  return x > 0.0f ? x : 0.0f;
}
// Candidate A from a sum of capped estimates (HalfSums::ldr) over `used` > 0 passes.
inline float capped_mean(float sum, float used) {
  return std::min(1.0f, sum / used);
}
// Candidate B leaves out a (pass, offset) whose Gaussian weight is under this fraction of the
// largest of its half: it adds under 1e-4 of any LDR value, and kept, a sample 1e4 times
// brighter than the pixel's own (a small light next to it) would swamp the mean, in both halves
// alike, so that their errors could not tell (builtin:stiff, RESULTS "B as a plane").
constexpr float kResampleSkip = 1e-4f;
constexpr int kNumFeat = 7;  // feature channels: albedo R, G, B, normal x, y, z, depth
using detail::kMaxArg;

// Feature group g (0 albedo, 1 normal, 2 depth) holds feature channels [first, end).
constexpr int group_of(int i) {
  return i < 3 ? 0 : (i < 6 ? 1 : 2);
}
constexpr int group_first(int g) {
  return g * 3;
}
constexpr int group_end(int g) {
  return g == 2 ? kNumFeat : g * 3 + 3;
}

inline Channel feature_channel(int i) {
  return channel_at(int(i < 3 ? Channel::AlbedoR : (i < 6 ? Channel::NX : Channel::Z)) +
                    (i < 6 ? i % 3 : 0));
}

// The passes by strata cell (filter.h: cell_groups): each group's pass indices in pass order, and
// the degrees of freedom their pooled variance has, sum (|g| - 1). strata: some pass has a cell
// (then no candidate B, whatever the degrees of freedom). weight: each pass's weight in the fold,
// C / (n_c H) for a pass of a cell of n_c passes (C cells, H = sum_c 1 / n_c) and 1 for a pass
// of the whole pixel, so that every cell weighs the same in the mean (and with that the least
// variance); empty (all 1) where every cell has as many passes. mix: where some cells have one
// pass (a preview of the second round), what those passes show is in no pooled variance (a
// firefly in one of them would not lower its weight): the colour variance is then
// (1 - mix) pooled + mix over all passes, mix = kSingleCellMix * (cells of one pass) / cells; 0
// where every cell has two (the final image) or none has (then all passes' spread alone). apart:
// the passes sample different parts of the pixel (per-pixel shifts, or constant shifts that
// differ: their spread holds the pixel's detail, which the depth fit takes out).
struct CellGroups {
  std::vector<std::vector<int>> members;
  std::vector<float> weight;
  int dof = 0;
  float mix = 0.0f;
  bool strata = false, apart = false;
  bool on() const { return dof > 0; }
  // the first round: strata passes, no cell with two yet (the detail rule's and the cap's)
  bool first_round() const { return strata && !on(); }
  float weight_of(int j) const { return weight.empty() ? 1.0f : weight[size_t(j)]; }
  // strata passes alone in their cell so far (the caps' own_reach is theirs)
  bool some_alone() const {
    if (!strata) return false;
    for (const std::vector<int>& m : members)
      if (m.size() == 1) return true;
    return false;
  }
};
CellGroups cell_groups_of(const std::vector<PassView>& passes);

// The median cap where passes share cells (filter.h: cell_groups): the largest value that both
// passes of some cell reach, max over the cells of two or more estimates of their smallest, at
// least 1: one pass's outlier is above it, a bright detail that covers a cell is not (the median
// would cap it, seen by the passes of that cell alone). In the second round, where some cells
// have one pass so far, also the second largest of those cells' estimates: a value two cells
// reach is not one pass's outlier either (a detail that four single cells of nine passes saw was
// capped at the one full cell's dark value), where each pass's own samples reach it too
// (own_reach). e[j * stride] is pass j's estimate, < 0 where none; own[j] its own_reach; `none`
// where no cell has two.
template <class T>
T fold_cap_cells(const CellGroups& groups, const T* e, size_t stride, const T* own, T none) {
  T best = T(-1), one[2] = {T(-1), T(-1)};  // one: the two largest of the cells of one estimate
  for (const std::vector<int>& g : groups.members) {
    int k = 0, last = -1;
    T lo = T(0);
    for (int j : g) {
      const T v = e[size_t(j) * stride];
      if (!(v >= T(0))) continue;
      lo = k++ ? std::min(lo, v) : v;
      last = j;
    }
    if (k >= 2) best = std::max(best, lo);
    if (k == 1) {
      lo = std::min(lo, own[last]);  // a cell of one: what its own samples reach too
      if (lo > one[0]) {
        one[1] = one[0];
        one[0] = lo;
      } else if (lo > one[1]) {
        one[1] = lo;
      }
    }
  }
  // and, in the second round, a value that two cells of one pass each reach (as the first
  // round's cap: "The second round's cap: two cells of one pass")
  if (best >= T(0)) best = std::max(best, one[1]);
  return best >= T(0) ? std::max(T(1), best) : none;
}

// What a pass's own samples reach at a pixel, for the caps that rest on one pass per cell (the
// first round's, and the second round's single cells in fold_cap_cells): the largest of its
// finite samples over the 3x3 pixels around (x, y) inside the image, in exposure units, 0 where
// none. A value counts as reached by a pass where its estimate and this both reach it. Why: an
// estimate is a window's weighted mean, so a firefly nearby lifts it, and where fireflies are
// dense (builtin:stiff's caustic under the glass sphere, 640x480, 16 spp: 14 of 3125-31250 in 31x15
// pixels of 9 passes) two passes' estimates each reach a value no pass saw at the pixel: a blotch
// at 1 where the reference is 0.015. A detail two cells see is in their samples at the pixel or
// one beside it (docs/RESULTS.md, "The caps: what a pass's own samples reach").
template <class T>
T own_reach(const PassView& v, Channel c, int x, int y, const Region& image, T exposure) {
  T top = T(0);
  for (int dy = -1; dy <= 1; ++dy)
    for (int dx = -1; dx <= 1; ++dx)
      if (image.contains(x + dx, y + dy)) {
        const T s = T(v.at(c, x + dx, y + dy)) * exposure;
        if (std::isfinite(s) && s > top) top = s;
      }
  return top;
}

// own_reach of every pass alone in its cell (own[j]); the others' are left as they are (+inf).
template <class T>
void own_reaches(const CellGroups& groups, const std::vector<PassView>& passes, Channel c, int x,
                 int y, const Region& image, T exposure, T* own) {
  for (const std::vector<int>& g : groups.members)
    if (g.size() == 1) own[g[0]] = own_reach(passes[size_t(g[0])], c, x, y, image, exposure);
}

// The median cap in the first round of strata passes (one pass per cell, none with two): the
// largest value that two passes reach, the second largest of the m values v[0..m) (reordered:
// each pass's estimate, at most its own_reach), at least 1; v[0] where m = 1. A bright detail that
// two cells see is then kept (a light smaller than the pixel, seen by 2 of 6 cells, was capped at 1
// by the median of the six), one pass's outlier is capped at the next value as before; for m <= 3
// it is the median (docs/RESULTS.md, "The first round's cap: a value two passes reach").
template <class T>
T fold_cap_two(T* v, int m) {
  if (m >= 2) std::nth_element(v, v + (m - 2), v + m);
  const T c = m >= 2 ? v[m - 2] : v[0];
  return c > T(1) ? c : T(1);
}

// distinct[j] = 1 for each of the K passes whose first hit at (x, y) differs from every other
// pass's (adaptive.cpp: first_hits_differ), else 0.
void distinct_first_hits(const std::vector<PassView>& passes, Features f, int x, int y,
                         unsigned char* distinct);

// Colour differences are compared on a compressed range, log(1 + E |c|) with the sign of c (E the
// tone mapping's exposure), and variances carried over by the delta method (times the slope
// squared): a pixel a million times brighter than its neighbour is then far from it whatever its
// noise, as it must be for the clamped LDR output, while differences below 1 / E stay as they are.
template <class T>
T compress(T c, T exposure) {
  return std::copysign(std::log1p(exposure * std::abs(c)), c);
}
template <class T>
T compress_slope(T c, T exposure) {
  return exposure / (T(1) + exposure * std::abs(c));
}

// What the passes' depth explains of the spread between strata cells (filter.h: the depth
// regression): a first-order fit of each pixel's colour over its K passes on their depths, whose
// residual is the noise where what differs between the cells is the geometry they see (a wire in
// some cells, the wall behind in others). A pass's depth is its samples' mean, so linear in how
// much of its cell a wire covers, even against the sky's 1e30; it is taken relative to the mean
// (the fit does not change, and the sums stay in float's range). The rows: the depths summed with
// their finite count (depth_sum_row), then per pass the sums of dz^2 and dc dz (depth_moment_row:
// dz = (z - zbar) / |zbar|, or z - zbar where zbar is 0; dc the slope-scaled colour deviation, 0
// where the colour is not finite), then the residual (residual_row): where every colour and depth
// is finite and the depths vary (szz > depth_fit_least_szz(K)), ss - scz^2 / szz (at least 0) with
// K - 2 degrees of freedom, else ss with cnt - 1.
constexpr int kDepthFitMinPasses = 3;
// How much the depths must vary for the fit (szz, the sum of the squared relative deviations). From
// 4 passes on, any variation (2 degrees of freedom and more are left). With 3 the fit leaves one,
// and a line through three points takes much of a lone outlier's deviation wherever the depths
// differ at all: a firefly on a flat wall, whose cells' depths differ by the perspective's 0.1 %
// (builtin:cornell's previews after 3 passes 1.7-2.1x their error with any variation). So with 3
// the depths must differ by about 2 % rms, as where the cells see a wire and the wall behind it
// (docs/RESULTS.md, "The depth fit from three passes").
// kDepthsApart is also where first_round_detail takes the cells for seeing different geometry.
constexpr float kDepthFitLeastSzz = 1e-8f, kDepthsApart = 1e-3f;
inline float depth_fit_least_szz(int K) {
  return K == 3 ? kDepthsApart : kDepthFitLeastSzz;
}
// Whether the depth fit is made for these K passes (depth: they have it): passes that sample
// different parts of the pixel where no pooled variance stands alone (not strata; the first round
// of strata, or the mix of the second).
inline bool depth_fit_on(const CellGroups& groups, int K, bool depth) {
  return depth && K >= kDepthFitMinPasses && groups.apart && (!groups.on() || groups.mix > 0.0f);
}

// The first round's detail (strata passes, no cell with two: the passes' spread at a pixel is its
// noise and the detail between the cells at once). Where a pixel's spread continues along a line
// (the pass farthest from the mean is off it by the same sign and at least kDetailAlong of that
// on both sides of the pixel along a row, a column or a diagonal, or on one side at the next two
// pixels: where a line ends, at a wire's tip or a bar's end), is over kDetailRatio times
// the median of the known variances over the (2 kDetailRadius + 1)^2 pixels around (inside the
// image), and every pass is within the display range there (exposure x value <= kDetailRange:
// a light's edge must keep its energy), the spread is an edge the shifts moved, not noise: the
// pixel's variance is that median (docs/RESULTS.md, "The first round: detail that continues along a
// line", and "... where a line ends"). A lone outlier (a firefly) continues along no line and
// keeps its variance. Where the spread continues along a line (and is in the display range) but
// the pixels around are as spread (a fence of wires, each seen by one cell), the median is no
// measure of the noise; there, where the passes' depths are apart (szz, the depth fit's sum of
// squared relative deviations, over kDepthsApart, or some depths infinite, a sky written as inf,
// and the others finite: the cells see different geometry), the variance
// is at most the lower quartile of the known variances of the pixels around whose depths are not
// apart (a quartile, not the median: the wall beside a wire holds its shadow, detail the depths do
// not show; docs/RESULTS.md, "The first round: a fence of lines, by the depths").
constexpr int kDetailRadius = FilterParams::kDetailRadius;
static_assert(kDetailRadius >= 2, "first_round_detail's rows reach two pixels on");
constexpr double kDetailRatio = 4.0, kDetailAlong = 0.5;
// The display range's top for that test, in exposure units: a white a little over 1 (builtin:wires'
// wall is (1, 1, 1.05)) is in it, where the clamp takes little; a light's edge (passes of 10 and
// 0.4) is not (docs/RESULTS.md, "The first round: the display range's top").
constexpr double kDetailRange = 1.1;
inline bool first_round_detail_on(const CellGroups& groups, int K) {
  return groups.first_round() && K >= 2;
}
// The rule for one pixel (x, y) of channel c: the new variance, or v(x, y) unchanged. value(j,
// x, y): pass j's sample; mean(x, y) and var(x, y) (< 0: unknown) the statistics' (both known
// within kDetailRadius of the pixel inside the image); szz(x, y) the passes' depths' spread
// (depth_spread_reference's: < 0 where a depth is not a number or there are none, +inf where some
// are infinite and the others finite).
template <class Value, class Mean, class Var, class Szz>
double first_round_detail_at(int x, int y, int K, double exposure, const Region& image,
                             const Value& value, const Mean& mean, const Var& var, const Szz& szz) {
  const double vp = var(x, y);
  if (!(vp > 0.0)) return vp;
  int jb = -1;
  double eb = -1.0;
  for (int j = 0; j < K; ++j) {
    const double a = value(j, x, y);
    if (!(a * exposure <= kDetailRange)) return vp;  // outside the display range, or not finite
    const double e = std::fabs(a - mean(x, y));
    if (e > eb) {
      eb = e;
      jb = j;
    }
  }
  const double ep = value(jb, x, y) - mean(x, y);
  // pass jb at i steps of u from the pixel: inside the image, off its mean by the same sign and
  // at least kDetailAlong |ep|
  auto side = [&](int ux, int uy, int i) {
    const int xi = x + i * ux, yi = y + i * uy;
    if (!image.contains(xi, yi)) return false;
    const double e = value(jb, xi, yi) - mean(xi, yi);
    return e * ep > 0.0 && std::fabs(e) >= kDetailAlong * std::fabs(ep);
  };
  bool along = false;
  const int U[4][2] = {{1, 0}, {0, 1}, {1, 1}, {1, -1}};
  for (const auto& u : U) {
    const bool s1 = side(u[0], u[1], 1), s2 = side(-u[0], -u[1], 1);
    along = along || (s1 && s2) || (s1 && side(u[0], u[1], 2)) || (s2 && side(-u[0], -u[1], 2));
  }
  if (!along) return vp;
  double nb[(2 * kDetailRadius + 1) * (2 * kDetailRadius + 1)];
  int k = 0;
  for (int dy = -kDetailRadius; dy <= kDetailRadius; ++dy)
    for (int dx = -kDetailRadius; dx <= kDetailRadius; ++dx)
      if (image.contains(x + dx, y + dy)) {
        const double q = var(x + dx, y + dy);
        if (q >= 0.0) nb[k++] = q;
      }
  std::nth_element(nb, nb + k / 2, nb + k);
  const double med = nb[k / 2];  // k >= 1: the pixel itself
  const double out = vp > kDetailRatio * med ? med : vp;
  if (!(szz(x, y) > double(kDepthsApart))) return out;
  k = 0;  // the pixels around whose depths are not apart
  for (int dy = -kDetailRadius; dy <= kDetailRadius; ++dy)
    for (int dx = -kDetailRadius; dx <= kDetailRadius; ++dx)
      if (image.contains(x + dx, y + dy)) {
        const double q = var(x + dx, y + dy), z = szz(x + dx, y + dy);
        if (q >= 0.0 && z >= 0.0 && z <= double(kDepthsApart)) nb[k++] = q;
      }
  if (k == 0) return out;
  std::nth_element(nb, nb + k / 4, nb + k);
  return std::min(out, nb[k / 4]);
}

// With two or three passes (kBrightMatchMaxPasses), a neighbour in a bright structure beside a
// centre that is not in one must match the centre at the pixel itself, not only over the patch:
// its colour term is at least the pixel pair's own (weights_row, reference_sums). A pixel is in a
// bright structure where its mean is over the display range (its largest channel, in exposure
// units, over kDetailRange) and, in one of the passes, it and at least kBrightAround of its 8
// neighbours (inside the image) are over it. Why: the patch's mean takes a pixel that straddles a
// light's edge (in builtin:stiff's mirror, one pass of 5.5, the other 0.07: its spread is the
// edge's move between the cells, with one degree of freedom) for a match of a dark pixel beside
// it, since the patch's other pairs agree along the edge; its HDR mean then leaks into the dark
// pixel (0.55 where the reference is 0.09). A lone bright sample (a firefly) is in no structure:
// it keeps the patch's test, and its energy stays the region's. From four passes on the
// variances tell the edge from the noise well enough (there the rule cost 1-3 %; docs/RESULTS.md,
// "The first passes: a light's edge must match at the pixel").
constexpr int kBrightMatchMaxPasses = 3, kBrightAround = 3;
inline bool bright_match_on(int K) {
  return K >= 2 && K <= kBrightMatchMaxPasses;
}
// Whether a pixel is in a bright structure (adaptive.cpp: bright_structure, the rows), for one
// pixel, in double, for the reference (value(j, c, x, y): pass j's channel c;
// mean(c): the pixel's mean).
template <class Value, class Mean>
bool bright_structure_at(int x, int y, int K, double exposure, const Region& image,
                         const Value& value, const Mean& mean) {
  auto over = [&](double a, double b, double c) {
    return std::max({a, b, c}) * exposure > kDetailRange;
  };
  if (!over(mean(0), mean(1), mean(2))) return false;
  for (int j = 0; j < K; ++j) {
    auto at = [&](int xx, int yy) {
      return image.contains(xx, yy) &&
             over(value(j, 0, xx, yy), value(j, 1, xx, yy), value(j, 2, xx, yy));
    };
    if (!at(x, y)) continue;
    int around = 0;
    for (int dy = -1; dy <= 1; ++dy)
      for (int dx = -1; dx <= 1; ++dx) around += (dx != 0 || dy != 0) && at(x + dx, y + dy);
    if (around >= kBrightAround) return true;
  }
  return false;
}

// The squared slope of a feature across a pixel from its one-sided differences a (from the
// previous pixel) and b (to the next): the mean of the squares of the central difference and of
// minmod(a, b) (the smaller of the two where they have the same sign, else 0). On a ramp both are
// the ramp's slope. At a step the central difference is half the step, and as the feature term's
// scale it lets the pixels across the step in (term 4 at the step's full height); minmod is 0 on
// the step's flat side. Their mean halves that scale there (term 8) and keeps the ramps'
// (docs/RESULTS.md, "The feature scale at a step").
inline double slope2(double a, double b) {
  const double c = 0.5 * (a + b);
  const double m2 = a * b > 0.0 ? std::min(a * a, b * b) : 0.0;  // minmod(a, b)^2
  return 0.5 * (c * c + m2);
}
// Squared gradient magnitude of a feature mean at (x, y): slope2 along x and y, the one
// difference there is at the image border, 0 where not finite.
template <class Get>
double gradient2(Get get, int x, int y, const Region& image) {
  auto axis = [&](bool prev, bool next, auto at) {  // at(-1), at(0), at(1) along the axis
    if (prev && next) return slope2(at(0) - at(-1), at(1) - at(0));
    const double e = prev ? at(0) - at(-1) : (next ? at(1) - at(0) : 0.0);
    return e * e;
  };
  double g = 0;
  if (image.width() > 1)
    g += axis(x - 1 >= image.x0, x + 1 < image.x1, [&](int d) { return double(get(x + d, y)); });
  if (image.height() > 1)
    g += axis(y - 1 >= image.y0, y + 1 < image.y1, [&](int d) { return double(get(x, y + d)); });
  return std::isfinite(g) ? g : 0.0;
}

// The first-order normals term (FilterParams::normal_slopes): a neighbour's normal is compared
// with the centre's extrapolated along the normals' slopes, n_p + s_x dx + s_y dy, so that on a
// smooth curved surface the window is not held to the pixel or two that the gradient-scaled
// denominator lets in (docs/RESULTS.md, "Normal slopes"). A slope is the minmod of the four
// one-sided differences from x - 2 to x + 2 (the one of least magnitude where all have the same
// sign, else 0): 0 within two pixels of a step (an antialiased edge is not extrapolated across),
// at the image border (a difference missing) and where a feature is not finite.
inline double minmod4(double a, double b, double c, double d) {
  if (a > 0.0 && b > 0.0 && c > 0.0 && d > 0.0) return std::min(std::min(a, b), std::min(c, d));
  if (a < 0.0 && b < 0.0 && c < 0.0 && d < 0.0) return std::max(std::max(a, b), std::max(c, d));
  return 0.0;  // mixed signs, a zero or a NaN
}
// The slopes of a feature mean at (x, y) along x (*sx) and y (*sy); get(xx, yy) its value.
template <class Get>
void wide_slopes(Get get, int x, int y, const Region& image, float* sx, float* sy) {
  auto axis = [&](bool inside, auto at) {  // at(d), d in [-2, 2] along the axis
    if (!inside) return 0.0f;
    const double f0 = at(-2), f1 = at(-1), f2 = at(0), f3 = at(1), f4 = at(2);
    const double s = minmod4(f1 - f0, f2 - f1, f3 - f2, f4 - f3);
    return std::isfinite(s) ? float(s) : 0.0f;
  };
  *sx = axis(x - 2 >= image.x0 && x + 2 < image.x1, [&](int d) { return double(get(x + d, y)); });
  *sy = axis(y - 2 >= image.y0 && y + 2 < image.y1, [&](int d) { return double(get(x, y + d)); });
}
// Where the slopes are used: where the radiance can follow the first hit's normals, which the
// diffuse channel tells (channels.h): at pixels where every sample of every pass saw a diffuse
// surface or the environment first (diffuse 1 in every pass). At glass, a mirror or a glossy
// metal what is seen in or through the surface changes faster than its normals do (a reflected
// checker, a highlight), and there the strict term is what holds the window; passes without the
// channel (other renderers') keep the strict term everywhere.
inline bool slopes_gate(const std::vector<PassView>& passes, int x, int y) {
  for (const PassView& v : passes)
    if (!(v.at(Channel::Diffuse, x, y) >= 1.0f)) return false;
  return true;
}
// Whether a tile takes the slopes at all: on, the normals' term evaluated, a window to follow and
// the diffuse channel in every pass (one rule for the fast path and the reference).
inline bool slopes_on(const FilterParams& p, Features f, const std::vector<PassView>& passes) {
  if (!p.normal_slopes || !f.normal || p.radius <= 0) return false;
  for (const PassView& v : passes)
    if (!v.base[int(Channel::Diffuse)]) return false;
  return true;
}

// The value at the centre of the weighted plane fit d ~ c0 + cx ex + cy ey is k0 n0 + k1 nx +
// k2 ny, n0 = sum w d, nx = sum w ex d, ny = sum w ey d, with k the first row of the inverse of
// the moments' matrix (Cramer's rule on the normal equations). Where the sample positions hardly
// fix a plane (det(M) under 1e-3 m0 m3 m5: their weighted spread nearly collinear), the weighted
// mean n0 / m0. m0 > 0 is the caller's.
inline void plane_coefficients(const double m[6], double k[3]) {
  const double c00 = m[3] * m[5] - m[4] * m[4], c01 = m[4] * m[2] - m[1] * m[5],
               c02 = m[1] * m[4] - m[3] * m[2];
  const double det = m[0] * c00 + m[1] * c01 + m[2] * c02;
  if (!(det > 1e-3 * m[0] * m[3] * m[5])) {
    k[0] = 1.0 / m[0];
    k[1] = k[2] = 0.0;
    return;
  }
  k[0] = c00 / det;
  k[1] = c01 / det;
  k[2] = c02 / det;
}
inline double plane_intercept(const double m[6], double n0, double nx, double ny) {
  double k[3];
  plane_coefficients(m, k);
  return k[0] * n0 + k[1] * nx + k[2] * ny;
}

// The plane fit at one pixel, from its sums in double: the shift g D per channel (0 where
// undefined), g = max(0, 1 - lambda X s2 / (K D^2)) the James-Stein factor, from the
// pass-independent weights' moments mo and their squares' u, the mean image's numerators img (d =
// mean_p - mean_q, times 1, dx, dy) and the passes' spread s2: k the intercept's row of the inverse
// moments, X = sum (k . x_q - 1 / sum w)^2 w_q^2 the variance the correction adds per unit of a
// sample's, D the correction on the mean image (the plane's intercept less the weighted mean, of
// d = mean_p - mean_q). Every pass's estimate moves by the shift.
inline void plane_gate_at(double lambda, int K, const double mo[6], const double u[6],
                          const double img[9], const double s2[3], double shift[3]) {
  shift[0] = shift[1] = shift[2] = 0.0;
  if (!(mo[0] > 0.0)) return;
  double k[3];
  plane_coefficients(mo, k);
  if (k[1] == 0.0 && k[2] == 0.0) return;  // no plane: the weighted mean
  const double a = k[0] - 1.0 / mo[0];
  const double X = a * a * u[0] + 2.0 * a * k[1] * u[1] + 2.0 * a * k[2] * u[2] +
                   k[1] * k[1] * u[3] + 2.0 * k[1] * k[2] * u[4] + k[2] * k[2] * u[5];
  for (int c = 0; c < 3; ++c) {
    const double* n = img + 3 * c;
    const double d = k[0] * n[0] + k[1] * n[1] + k[2] * n[2] - n[0] / mo[0];
    if (!(s2[c] >= 0.0) || !(d * d > 0.0)) continue;
    const double t = 1.0 - lambda * X * s2[c] / (double(K) * d * d);
    shift[c] = t > 0.0 ? std::min(t, 1.0) * d : 0.0;
  }
}

// A pixel's spread over the passes' finite colours (finite_row's test) about their mean m (the
// statistics' mean): the sample variance per channel, -1 where fewer than two passes are finite.
inline void plane_spread_at(const std::vector<PassView>& passes, int x, int y, const double m[3],
                            double out[3]) {
  double ss[3] = {0, 0, 0};
  int cnt = 0;
  for (const PassView& v : passes) {
    const float c[3] = {v.at(Channel::R, x, y), v.at(Channel::G, x, y), v.at(Channel::B, x, y)};
    const float t = c[0] + c[1] + c[2];
    if (!((t - t) == 0.0f)) continue;
    ++cnt;
    for (int k = 0; k < 3; ++k) ss[k] += (double(c[k]) - m[k]) * (double(c[k]) - m[k]);
  }
  for (int k = 0; k < 3; ++k) out[k] = cnt >= 2 ? ss[k] / (cnt - 1) : -1.0;
}

// The relative squared difference the blends' errors sum.
template <class T>
T rel_err2(T a, T b) {
  return (a - b) * (a - b) / (b * b + T(0.01));
}

// The blend of candidate B into A (filter.h): the estimated errors e_A, e_B of a pixel (summed
// over its 5x5 neighbours) give beta.
template <class T>
T blend_beta(const FilterParams& p, T ea, T eb) {
  const T g = T(p.blend_gamma), s = g * ea + eb;
  T beta = s > T(0) ? T(0.5) + T(p.blend_slope) * (g * ea - eb) / s : T(0);
  beta = beta > T(0) ? beta : T(0);  // NaN gives 0
  return beta < T(1) ? beta : T(1);
}

// The groups the selection pools the passes' noise over: the strata cells (the whole-pixel pass
// of an odd N, in none, goes to `rest`), or all passes as one where there are no cells.
struct NoiseCells {
  std::vector<std::vector<int>> cells;
  std::vector<int> rest;
};
inline NoiseCells noise_cells_of(const CellGroups& groups, const std::vector<PassView>& passes) {
  NoiseCells nc;
  if (!groups.strata) {
    nc.cells.emplace_back();
    for (int j = 0; j < int(passes.size()); ++j) nc.cells.back().push_back(j);
    return nc;
  }
  for (const std::vector<int>& m : groups.members) {
    if (passes[size_t(m[0])].shift.cell >= 0)
      nc.cells.push_back(m);
    else
      nc.rest.insert(nc.rest.end(), m.begin(), m.end());
  }
  return nc;
}
// Whether the passes' spread at a pixel is its noise alone, not its sub-pixel detail too (the
// selection's SURE needs that variance): strata passes whose every cell has two or more (the
// whole-pixel pass of an odd N aside), or unshifted passes.
inline bool select_noise_known(const CellGroups& groups, const std::vector<PassView>& passes) {
  if (!groups.strata) return !groups.apart;
  const NoiseCells nc = noise_cells_of(groups, passes);
  for (const std::vector<int>& m : nc.cells)
    if (m.size() < 2) return false;
  return !nc.cells.empty();
}

// ldr_noise over region r in planes of its own, for select_blocks.
struct LdrNoise {
  std::vector<float> planes;
  const float* mean[3] = {};
  const float* var[3] = {};
  LdrNoise(const std::vector<PassView>& passes, const CellGroups& groups, float exposure,
           const Region& r);
};

// Whether every pass holds depth (the gate's detail rule then tests it).
inline bool have_depth(const std::vector<PassView>& passes) {
  for (const PassView& v : passes)
    if (!v.base[int(Channel::Z)]) return false;
  return !passes.empty();
}

// The selection (FilterParams::select) over the blocks of region ob (a union of whole blocks of
// the image's kSelectRows x kSelectCols grid), given per pixel of ob the default's output a and
// its weight on the pixel's own samples sa, the feature-led candidate's fo and sf, and the LDR
// mean and variance of the mean (all planes of ob, row-major). Per pixel and channel the SURE
// term ((X - mean)^2 + (2 s_X - 1) var) / (abar^2 + 0.01), abar the default's output averaged
// over the 3x3 pixels around inside its block, var the pixel's own (a 3x3 mean of it would move a
// firefly's variance onto its neighbours, whose relative weights differ: docs/RESULTS.md, "The
// selection's variance: the pixel's own"); summed over each block in double (pixels in row-major
// order, the channels of each in turn). use[k] (blocks in row-major order) is the block's share of
// the feature-led candidate: select_share of its sum over the default's.
template <class T>
void select_blocks(const FilterParams& p, const Region& ob, const T* const a[3], const T* sa,
                   const T* const fo[3], const T* sf, const float* const mean[3],
                   const float* const var[3], std::vector<float>& use);

// out's pixels: a + t (f - a), t the share of f of each pixel's block (use, in select_blocks'
// order; a and f over ob; exactly a or f where t is 0 or 1); feature_led where t >= 1/2.
void write_blocks(const Region& ob, const std::vector<float>& use, const TileOut& a,
                  const TileOut& f, const TileOut& out);

// The region of whole selection blocks that covers o.
Region select_region(const Region& o, const Region& image);

}  // namespace shiftstack::filter::rules
