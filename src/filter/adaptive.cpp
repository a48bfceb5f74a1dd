// Adaptive weights (Weights::Adaptive, see filter.h): every weight is scaled by the noise the
// passes measure at the pixels it compares, so one set of constants fits every noise level.
//
// Fast path layout, per tile: the passes' per-pixel statistics over the tile's window once;
// then per tap offset (dy, dx), in a fixed order, a map of the colour distance of every pixel
// pair (x, x + offset), summed over the patch by a separable box, and one weight per pixel pair
// (kept for all offsets); then per pass the samples accumulated with those weights, tone-mapped,
// and averaged over the passes. Each pixel's values and sums are formed in the same order
// whatever the tile, so results do not depend on the tiling.
// The per-pixel rules the kernel shares with its plain reference (adaptive_reference.cpp) are in
// adaptive_rules.h.
#include <algorithm>
#include <array>
#include <cassert>
#include <cmath>
#include <cstdlib>
#include <limits>
#include <vector>

#include "adaptive_rules.h"
#include "core/error.h"
#include "core/fp_mode.h"
#include "core/simd.h"
#include "filter/filter.h"
#include "kernel_common.h"

namespace shiftstack::filter {

using detail::clamp_arg;
using detail::exp_neg;
using detail::group_constant;
using detail::kFeatNoiseRowScratch;
using detail::kMaxWeightBytes;
using detail::kNoiseRowScratch;
using detail::kSelectRowScratch;
using detail::ratio_row;
using detail::Scratch;
using detail::spatial_weight;
using namespace rules;

const char* weights_name(Weights w) {
  return w == Weights::Paper ? "paper" : "adaptive";
}

bool parse_weights(const std::string& s, Weights* out) {
  return detail::parse_named(s, {Weights::Paper, Weights::Adaptive}, weights_name, out);
}

const char* fold_cap_name(FoldCap c) {
  return c == FoldCap::One ? "one" : "median";
}

bool parse_fold_cap(const std::string& s, FoldCap* out) {
  return detail::parse_named(s, {FoldCap::One, FoldCap::Median}, fold_cap_name, out);
}

float fold_cap_median(float* v, int m) {
  float med;
  if (m <= 2) {
    med = m == 2 ? std::min(v[0], v[1]) : v[0];
  } else {
    const int h = m / 2;
    std::nth_element(v, v + h, v + m);
    med = v[h];
    if (m % 2 == 0) med = 0.5f * (med + *std::max_element(v, v + h));  // the two middle values
  }
  return med > 1.0f ? med : 1.0f;
}

namespace {
// Each present position's share of n slots [0, n): a slot goes to the nearest present position,
// split evenly where two are as near.
std::vector<double> slot_shares(const std::vector<int>& pos, int n) {
  std::vector<char> present(size_t(n), 0);
  for (int q : pos) present[size_t(q)] = 1;
  std::vector<double> share(size_t(n), 0.0);
  for (int s = 0; s < n; ++s) {
    int d = 0;
    while (!(s - d >= 0 && present[size_t(s - d)]) && !(s + d < n && present[size_t(s + d)])) ++d;
    const bool lo = s - d >= 0 && present[size_t(s - d)],
               hi = d > 0 && s + d < n && present[size_t(s + d)];
    const double part = 1.0 / double(n) / double(int(lo) + int(hi));
    if (lo) share[size_t(s - d)] += part;
    if (hi) share[size_t(s + d)] += part;
  }
  return share;
}
}  // namespace

std::vector<double> strata_cell_weights(const std::vector<int>& grid_x,
                                        const std::vector<int>& grid_y, int nx, int ny) {
  const size_t M = grid_x.size();
  if (M == 0 || grid_y.size() != M || nx < 1 || ny < 1)
    throw Error("strata_cell_weights", "no cells, or a grid of no cells");
  std::vector<double> W(M, 1.0 / double(M));
  std::vector<char> seen(size_t(nx) * size_t(ny), 0);
  size_t distinct = 0;
  for (size_t i = 0; i < M; ++i) {
    if (grid_x[i] < 0 || grid_x[i] >= nx || grid_y[i] < 0 || grid_y[i] >= ny)
      throw Error("strata_cell_weights", "a cell outside the grid");
    char& c = seen[size_t(grid_y[i]) * size_t(nx) + size_t(grid_x[i])];
    distinct += c == 0;
    c = 1;
  }
  if (distinct == size_t(nx) * size_t(ny) || M == 1) return W;  // the pixel covered: equal
  const std::vector<double> tx = slot_shares(grid_x, nx), ty = slot_shares(grid_y, ny);
  // The quadratic problem by coordinate descent, the columns' and rows' sums kept as it goes
  // (strictly convex: it converges to the one minimum from any start; a few sweeps for the
  // cell counts of a run).
  std::vector<double> col(size_t(nx), 0.0), row(size_t(ny), 0.0);
  for (size_t i = 0; i < M; ++i) {
    col[size_t(grid_x[i])] += W[i];
    row[size_t(grid_y[i])] += W[i];
  }
  const double u = 1.0 / double(M), ax = nx > 1 ? 1.0 : 0.0, ay = ny > 1 ? 1.0 : 0.0;
  for (int sweep = 0; sweep < 10000; ++sweep) {
    double moved = 0;
    for (size_t i = 0; i < M; ++i) {
      double& cs = col[size_t(grid_x[i])];
      double& rs = row[size_t(grid_y[i])];
      // the objective's gradient along W_i and its curvature (the column and the row each hold W_i)
      const double g = ax * (cs - tx[size_t(grid_x[i])]) + ay * (rs - ty[size_t(grid_y[i])]) +
                       kFootprintRidge * (W[i] - u);
      const double w = std::max(0.0, W[i] - g / (ax + ay + kFootprintRidge));
      cs += w - W[i];
      rs += w - W[i];
      moved = std::max(moved, std::abs(w - W[i]));
      W[i] = w;
    }
    if (moved < 1e-12) break;
  }
  double sum = 0;
  for (double w : W) sum += w;
  for (double& w : W) w /= sum;
  return W;
}

std::vector<double> strata_footprint_weights(const std::vector<PassShift>& cells) {
  if (cells.empty()) return {};
  std::vector<int> gx, gy;
  long nx = 0, ny = 0;
  for (const PassShift& s : cells) {
    if (s.cell < 0 || s.per_pixel) return {};
    const long cx = std::lround(1.0 / double(s.footprint.x)),
               cy = std::lround(1.0 / double(s.footprint.y));
    if (cx < 1 || cy < 1 || cx > 4096 || cy > 4096 ||
        std::abs(double(cx) * s.footprint.x - 1.0) > 1e-4 ||
        std::abs(double(cy) * s.footprint.y - 1.0) > 1e-4 || (nx && (cx != nx || cy != ny)))
      return {};  // not one grid of cells that divides the pixel
    nx = cx;
    ny = cy;
    const long x = std::lround((double(s.constant.x) + 0.5) * double(nx) - 0.5),
               y = std::lround((double(s.constant.y) + 0.5) * double(ny) - 0.5);
    if (x < 0 || x >= nx || y < 0 || y >= ny) return {};
    gx.push_back(int(x));
    gy.push_back(int(y));
  }
  if (gx.size() >= size_t(nx * ny)) return {};  // every cell present: equal
  return strata_cell_weights(gx, gy, int(nx), int(ny));
}

namespace {

// Per-pixel statistics of the passes over a region, one plane per quantity.
struct Stats {
  Region win;
  int w = 0;
  std::vector<float> cnt;           // passes whose colour is finite
  Scratch<float> m[3];              // mean colour over those (0 where none)
  Scratch<float> t[3];              // that mean range-compressed: compress(m, exposure)
  Scratch<float> v[3];              // variance of t (delta method); -1 where unknown (< 2 samples)
  std::vector<float> fm[kNumFeat];  // feature means over all passes
  std::vector<float> fv[3];         // variance of the mean, summed over the feature's channels
  void reset(const Region& r, Features f) {
    win = r;
    w = r.width();
    const size_t n = size_t(r.area());
    cnt.assign(n, 0.0f);
    for (int c = 0; c < 3; ++c) {  // compute_stats writes these whole
      m[c].resize(n);
      t[c].resize(n);
      v[c].resize(n);
    }
    const bool on[3] = {f.albedo, f.normal, f.depth};
    for (int i = 0; i < kNumFeat; ++i) fm[i].assign(on[group_of(i)] ? n : 0, 0.0f);
    for (int g = 0; g < 3; ++g) fv[g].assign(on[g] ? n : 0, 0.0f);
  }
  size_t idx(int x, int y) const { return size_t(y - win.y0) * w + size_t(x - win.x0); }
};

constexpr float kSingleCellMix = 0.5f;

// strata_footprint_weights of the cells (cells[k] >= 0, in order; members[k][0] a pass of each)
// of `passes`, kept per thread for the last cells asked (every tile of a sweep asks for the same).
const std::vector<double>& footprint_weights(const std::vector<PassView>& passes,
                                             const std::vector<int>& cells,
                                             const std::vector<std::vector<int>>& members) {
  std::vector<PassShift> key;
  for (size_t k = 0; k < cells.size(); ++k)
    if (cells[k] >= 0) key.push_back(passes[size_t(members[k][0])].shift);
  thread_local std::vector<PassShift> last_key;
  thread_local std::vector<double> last;
  if (key != last_key) {
    last = strata_footprint_weights(key);
    last_key = std::move(key);
  }
  return last;
}

}  // namespace

namespace rules {
CellGroups cell_groups_of(const std::vector<PassView>& passes) {
  CellGroups g;
  std::vector<int> cells;
  for (int j = 0; j < int(passes.size()); ++j) {
    const PassShift& s = passes[size_t(j)].shift;
    const PassShift& s0 = passes[0].shift;
    g.apart =
        g.apart || s.per_pixel || s.constant.x != s0.constant.x || s.constant.y != s0.constant.y;
    const int c = s.cell;
    g.strata = g.strata || c >= 0;
    size_t k = 0;
    while (c >= 0 && k < cells.size() && cells[k] != c) ++k;
    if (c < 0 || k == cells.size()) {
      cells.push_back(c);
      g.members.push_back({j});
    } else {
      g.members[k].push_back(j);
      ++g.dof;
    }
  }
  if (!g.strata) {
    g.members.clear();
    return g;
  }
  size_t lo = passes.size(), hi = 0, C = 0, singles = 0;
  double H = 0;
  for (size_t k = 0; k < cells.size(); ++k)
    if (cells[k] >= 0) {
      lo = std::min(lo, g.members[k].size());
      hi = std::max(hi, g.members[k].size());
      H += 1.0 / double(g.members[k].size());
      ++C;
      singles += g.members[k].size() == 1;
    }
  if (g.on() && singles > 0) g.mix = kSingleCellMix * float(singles) / float(C);
  if (C == 0) return g;
  // Cells that do not cover the pixel's grid (the first round at a count no power of 2): each
  // cell's weight from strata_cell_weights, shared by its passes.
  const std::vector<double>& fw = footprint_weights(passes, cells, g.members);
  if (!fw.empty()) {
    g.weight.assign(passes.size(), 1.0f);
    for (size_t k = 0, i = 0; k < cells.size(); ++k)
      if (cells[k] >= 0) {
        for (int j : g.members[k])
          g.weight[size_t(j)] = float(double(C) * fw[i] / double(g.members[k].size()));
        ++i;
      }
    return g;
  }
  if (lo == hi) return g;
  g.weight.assign(passes.size(), 1.0f);
  for (size_t k = 0; k < cells.size(); ++k)
    if (cells[k] >= 0)
      for (int j : g.members[k])
        g.weight[size_t(j)] = float(double(C) / (double(g.members[k].size()) * H));
  return g;
}
}  // namespace rules

namespace {

// With strata passes a pass's estimate over the cap (the first round's or the cells') is one
// pass's outlier or a detail that it alone sees (its cell, in the first round or where the cell
// has one pass so far); which one, the passes' first hits tell. An outlier is a rare path beyond
// the same first hit as the other passes' (the same surface); a detail is other geometry or
// another material (a light smaller than the pixel against the sky, a sphere's edge over the
// floor, a checker's white square). So a pass whose features at the pixel differ from those of
// every other pass there is not capped (docs/RESULTS.md, "The strata cap: what the first hits
// tell"). Not with the other shifts: there the median cap is what keeps fireflies out, and the
// rule let them in at edges (Hammersley passes of builtin:stiff, 3 of 3 at 16 spp: 1.46x).
// Differ: the depths by more than kDistinctDepth of the larger (one of them infinite and the other
// not), an albedo channel by more than kDistinctAlbedo of the larger plus kDistinctAlbedoFloor, or
// the normals' directions by more than kDistinctNormal in 1 - cos (one of them zero, a miss, and
// the other not). NaN features tell nothing. One decision for both paths (float, as the passes
// hold them), like the caps above.
constexpr float kDistinctDepth = 0.02f, kDistinctAlbedo = 0.6f, kDistinctAlbedoFloor = 0.02f,
                kDistinctNormal = 0.05f;

bool first_hits_differ(const PassView& a, const PassView& b, Features f, int x, int y) {
  if (f.depth && a.base[int(Channel::Z)] && b.base[int(Channel::Z)]) {
    const float za = a.at(Channel::Z, x, y), zb = b.at(Channel::Z, x, y);
    if (!std::isnan(za) && !std::isnan(zb)) {
      if (std::isinf(za) || std::isinf(zb)) {
        if (za != zb) return true;
      } else if (std::fabs(za - zb) > kDistinctDepth * std::max(std::fabs(za), std::fabs(zb))) {
        return true;
      }
    }
  }
  if (f.albedo && a.base[int(Channel::AlbedoR)] && b.base[int(Channel::AlbedoR)])
    for (Channel c : {Channel::AlbedoR, Channel::AlbedoG, Channel::AlbedoB}) {
      const float u = a.at(c, x, y), w = b.at(c, x, y);
      if (std::fabs(u - w) >
          kDistinctAlbedo * std::max(std::fabs(u), std::fabs(w)) + kDistinctAlbedoFloor)
        return true;  // false where either is NaN
    }
  if (f.normal && a.base[int(Channel::NX)] && b.base[int(Channel::NX)]) {
    float d = 0.0f, la = 0.0f, lb = 0.0f;
    for (Channel c : {Channel::NX, Channel::NY, Channel::NZ}) {
      const float u = a.at(c, x, y), w = b.at(c, x, y);
      d += u * w;
      la += u * u;
      lb += w * w;
    }
    if (std::isfinite(d) && std::isfinite(la) && std::isfinite(lb)) {
      if ((la > 0.0f) != (lb > 0.0f)) return true;
      if (la > 0.0f && 1.0f - d / std::sqrt(la * lb) > kDistinctNormal) return true;
    }
  }
  return false;
}

}  // namespace

namespace rules {
// distinct[j] = 1 for each of the K passes whose first hit at (x, y) differs from every other
// pass's (first_hits_differ), else 0.
void distinct_first_hits(const std::vector<PassView>& passes, Features f, int x, int y,
                         unsigned char* distinct) {
  const int K = int(passes.size());
  std::fill(distinct, distinct + K, static_cast<unsigned char>(K >= 2));
  for (int a = 0; a < K; ++a)
    for (int b = a + 1; b < K; ++b)
      if ((distinct[a] || distinct[b]) && !first_hits_differ(passes[a], passes[b], f, x, y))
        distinct[a] = distinct[b] = 0;
}
}  // namespace rules

namespace {

// compress and compress_slope along a row in float, with log1p_pos for libm's log1p (so it
// vectorises; the plain reference keeps the double formula).
SHIFTSTACK_CLONES void compress_row(int n, const float* __restrict m, float exposure,
                                    float* __restrict t, float* __restrict slope) {
  for (int x = 0; x < n; ++x) {  // [vectorised]
    const float a = exposure * std::abs(m[x]);
    t[x] = std::copysign(detail::log1p_pos(a), m[x]);
    slope[x] = exposure / (1.0f + a);
  }
}

// The row loops of compute_stats, one condition per select and restrict-qualified (so they
// vectorise). Marks a pass's finite colour samples (o = 1, else 0) and counts them.
SHIFTSTACK_CLONES void finite_row(int n, const float* __restrict r, const float* __restrict g,
                                  const float* __restrict b, float* __restrict o,
                                  float* __restrict cnt) {
  for (int x = 0; x < n; ++x) {  // [vectorised]
    const float t = r[x] + g[x] + b[x];
    o[x] = (t - t) == 0.0f ? 1.0f : 0.0f;
    cnt[x] += o[x];
  }
}
// Sums a channel's finite samples relative to each pixel's first one (ref, 0 until it is set).
SHIFTSTACK_CLONES void mean_row(int n, const float* __restrict pc, const float* __restrict o,
                                float* __restrict ref, float* __restrict have,
                                float* __restrict sum) {
  for (int x = 0; x < n; ++x) {  // [vectorised]
    const float v = o[x] != 0.0f ? pc[x] : 0.0f;
    const float first = o[x] * (1.0f - have[x]);  // 1 at the first finite sample, else 0
    ref[x] = first != 0.0f ? v : ref[x];
    have[x] = std::max(have[x], o[x]);
    sum[x] += o[x] != 0.0f ? v - ref[x] : 0.0f;
  }
}
// Adds the squared deviations of a channel's finite samples from the mean m, scaled by slope.
SHIFTSTACK_CLONES void deviation_row(int n, const float* __restrict pc, const float* __restrict o,
                                     const float* __restrict m, const float* __restrict slope,
                                     float* __restrict ss) {
  for (int x = 0; x < n; ++x) {  // [vectorised]
    const float d0 = (pc[x] - m[x]) * slope[x];
    const float d = o[x] != 0.0f ? d0 : 0.0f;
    ss[x] += d * d;
  }
}
// The variance of the mean from the sum of squares; -1 where under 2 samples.
SHIFTSTACK_CLONES void variance_row(int n, const float* __restrict ss, const float* __restrict cnt,
                                    float* __restrict v) {
  for (int x = 0; x < n; ++x) {  // [vectorised]
    const float q = ss[x] / ((cnt[x] - 1.0f) * cnt[x]);
    v[x] = cnt[x] >= 2.0f ? q : -1.0f;
  }
}

// o[x] += a[x] along a row (vectorised).
SHIFTSTACK_CLONES void add_row(int n, const float* __restrict a, float* __restrict o) {
  for (int x = 0; x < n; ++x) o[x] += a[x];  // [vectorised]
}
// The feature rows of compute_stats (their sums: add_row): the mean, the squared deviations from
// it, and the variance of the mean added where finite.
SHIFTSTACK_CLONES void feature_mean_row(int n, const float* __restrict sum, float k,
                                        float* __restrict m) {
  for (int x = 0; x < n; ++x) m[x] = sum[x] / k;  // [vectorised]
}
SHIFTSTACK_CLONES void feature_dev_row(int n, const float* __restrict pc, const float* __restrict m,
                                       float* __restrict ss) {
  for (int x = 0; x < n; ++x) ss[x] += (pc[x] - m[x]) * (pc[x] - m[x]);  // [vectorised]
}
SHIFTSTACK_CLONES void feature_var_row(int n, const float* __restrict ss, float scale,
                                       float* __restrict fv) {
  for (int x = 0; x < n; ++x) {  // [vectorised]
    const float v = ss[x] * scale;
    fv[x] += (v - v) == 0.0f ? v : 0.0f;
  }
}

// Marks every pass's finite colour samples along row y from column x0 (ok: n floats per pass)
// and adds their count to cnt.
void finite_rows(const std::vector<PassView>& passes, int x0, int n, int y, float* ok, float* cnt) {
  for (size_t j = 0; j < passes.size(); ++j) {
    const PassView& pv = passes[j];
    const int off = x0 - pv.x_origin;
    finite_row(n, pv.row(Channel::R, y) + off, pv.row(Channel::G, y) + off,
               pv.row(Channel::B, y) + off, ok + j * size_t(n), cnt);
  }
}
// The mean of channel ch's finite samples along row y from column x0, relative to each pixel's
// first one (so equal samples give that value exactly), into m; 0 where there is none. ok and
// cnt as finite_rows leaves them; ref, have, sum: n floats of scratch each.
void mean_rows(const std::vector<PassView>& passes, int x0, int n, int y, Channel ch,
               const float* ok, const float* cnt, float* ref, float* have, float* sum, float* m) {
  std::fill_n(ref, n, 0.0f);
  std::fill_n(have, n, 0.0f);
  std::fill_n(sum, n, 0.0f);
  for (size_t j = 0; j < passes.size(); ++j)
    mean_row(n, passes[j].row(ch, y) + (x0 - passes[j].x_origin), ok + j * size_t(n), ref, have,
             sum);
  for (int x = 0; x < n; ++x) m[x] = cnt[x] > 0.0f ? ref[x] + sum[x] / cnt[x] : 0.0f;
}

// A group's finite samples summed (group_sum_row), their mean, and what they add to the pooled
// variance's degrees of freedom (dof_row: count - 1 where at least 1).
SHIFTSTACK_CLONES void group_sum_row(int n, const float* __restrict pc, const float* __restrict o,
                                     float* __restrict sum, float* __restrict cnt) {
  for (int x = 0; x < n; ++x) {  // [vectorised]
    sum[x] += o[x] != 0.0f ? pc[x] : 0.0f;
    cnt[x] += o[x];
  }
}
SHIFTSTACK_CLONES void dof_row(int n, const float* __restrict cnt, float* __restrict dof) {
  for (int x = 0; x < n; ++x) dof[x] += cnt[x] >= 1.0f ? cnt[x] - 1.0f : 0.0f;  // [vectorised]
}
// A row's sums within the strata cells, for a pooled variance: for each cell, its passes' finite
// samples (row(j), flags at ok + j * n) averaged into mean, dev(j, mean) then adding each pass's
// squared deviations from it, and the cell's degrees of freedom added to dof (zeroed first).
// gsum, gcnt, mean: n floats of scratch each.
template <class Row, class Dev>
void cell_deviations(const CellGroups& groups, int n, Row row, const float* ok, Dev dev,
                     float* gsum, float* gcnt, float* mean, float* dof) {
  std::fill_n(dof, n, 0.0f);
  for (const std::vector<int>& g : groups.members) {
    std::fill_n(gsum, n, 0.0f);
    std::fill_n(gcnt, n, 0.0f);
    for (int j : g) group_sum_row(n, row(j), ok + size_t(j) * n, gsum, gcnt);
    ratio_row(n, gsum, gcnt, 0.0f, mean);
    for (int j : g) dev(j, mean);
    dof_row(n, gcnt, dof);
  }
}
SHIFTSTACK_CLONES void depth_sum_row(int n, const float* __restrict z, float* __restrict zsum,
                                     float* __restrict zfin) {
  for (int x = 0; x < n; ++x) {  // [vectorised]
    const bool f = (z[x] - z[x]) == 0.0f;
    zsum[x] += f ? z[x] : 0.0f;
    zfin[x] += f ? 1.0f : 0.0f;
  }
}
// A pass's depth relative to the passes' mean zbar: (z - zbar) / |zbar| (z - zbar where zbar is
// 0), 0 where z is not finite. depth_moment_row's and depth_spread_row's, inlined into their loops.
inline float relative_depth_dev(float z, float zbar) {
  const float fz = (z - z) == 0.0f ? z : zbar;
  const float a = std::abs(zbar), k = a > 0.0f ? 1.0f / a : 1.0f;
  return (fz - zbar) * k;
}
SHIFTSTACK_CLONES void depth_moment_row(int n, const float* __restrict z,
                                        const float* __restrict zbar, const float* __restrict pc,
                                        const float* __restrict o, const float* __restrict m,
                                        const float* __restrict slope, float* __restrict szz,
                                        float* __restrict scz) {
  for (int x = 0; x < n; ++x) {  // [vectorised]
    const float dz = relative_depth_dev(z[x], zbar[x]);
    const float d0 = (pc[x] - m[x]) * slope[x];
    const float dc = o[x] != 0.0f ? d0 : 0.0f;
    szz[x] += dz * dz;
    scz[x] += dc * dz;
  }
}
SHIFTSTACK_CLONES void residual_row(int n, float K, float least, const float* __restrict ss,
                                    const float* __restrict szz, const float* __restrict scz,
                                    const float* __restrict zfin, const float* __restrict cnt,
                                    float* __restrict res, float* __restrict rdof) {
  for (int x = 0; x < n; ++x) {  // [vectorised]
    const bool fit = (zfin[x] == K) & (cnt[x] == K) & (szz[x] > least);
    const float r0 = ss[x] - scz[x] * scz[x] / szz[x];
    const float r = r0 > 0.0f ? r0 : 0.0f;
    res[x] = fit ? r : ss[x];
    rdof[x] = fit ? K - 2.0f : cnt[x] - 1.0f;
  }
}
// (1 - mix) ss / dof + mix sa / sdof in ss, 1 in dof, where dof >= 1 (so cnt >= 2;
// CellGroups::mix: sa the squared deviations of all passes, from their mean or what the depth
// fit leaves, with sdof degrees of freedom).
SHIFTSTACK_CLONES void mix_deviations_row(int n, float mix, const float* __restrict sa,
                                          const float* __restrict sdof, float* __restrict ss,
                                          float* __restrict dof) {
  for (int x = 0; x < n; ++x) {  // [vectorised]
    const bool in = dof[x] >= 1.0f;
    const float m = (1.0f - mix) * (ss[x] / dof[x]) + mix * (sa[x] / sdof[x]);
    ss[x] = in ? m : ss[x];
    dof[x] = in ? 1.0f : dof[x];
  }
}
// The variance of the mean from squared deviations within the cells: ss / (dof cnt); -1 where
// the cells give no degree of freedom.
SHIFTSTACK_CLONES void pooled_variance_row(int n, const float* __restrict ss,
                                           const float* __restrict dof, const float* __restrict cnt,
                                           float* __restrict v) {
  for (int x = 0; x < n; ++x) {  // [vectorised]
    const float q = ss[x] / (dof[x] * cnt[x]);
    v[x] = dof[x] >= 1.0f ? q : -1.0f;
  }
}

// Means (mean_rows), then the sum of squared deviations: from the mean, or where passes share
// strata cells (groups.on()) from their cell's mean, pooled (filter.h: cell_groups).
void compute_stats(const std::vector<PassView>& passes, const CellGroups& groups, float exposure,
                   bool depth, Stats& s) {
  const int K = int(passes.size());
  const Region r = s.win;
  const int n = r.width();
  const bool fit = depth_fit_on(groups, K, depth);
  std::vector<float> ref(n), have(n), sum(n), ss(n), ok(size_t(K) * n);
  std::vector<float> gsum(groups.on() ? n : 0), gcnt(gsum.size()), gmean(gsum.size()),
      dof(gsum.size()), sa(groups.mix > 0.0f || fit ? n : 0), sdof(sa.size());
  std::vector<float> zbar(fit ? n : 0), zsum(zbar.size()), zfin(zbar.size()), szz(zbar.size()),
      scz(zbar.size()), sall(zbar.size());
  auto prow = [&](int j, Channel ch, int y) {
    return passes[j].row(ch, y) + (r.x0 - passes[j].x_origin);
  };
  // sa, sdof: the squared deviations of every pass from the mean m (slope-scaled), less what the
  // depth fit explains where it is made
  auto all_pass = [&](int y, Channel ch, const float* m, const float* cnt) {
    std::vector<float>& d = fit ? sall : sa;  // (residual_row's input and output are apart)
    std::fill(d.begin(), d.end(), 0.0f);
    for (int j = 0; j < K; ++j)
      deviation_row(n, prow(j, ch, y), ok.data() + size_t(j) * n, m, ref.data(), d.data());
    if (!fit) {
      for (int x = 0; x < n; ++x) sdof[size_t(x)] = cnt[x] - 1.0f;  // [vectorised]
      return;
    }
    std::fill(szz.begin(), szz.end(), 0.0f);
    std::fill(scz.begin(), scz.end(), 0.0f);
    for (int j = 0; j < K; ++j)
      depth_moment_row(n, prow(j, Channel::Z, y), zbar.data(), prow(j, ch, y),
                       ok.data() + size_t(j) * n, m, ref.data(), szz.data(), scz.data());
    residual_row(n, float(K), depth_fit_least_szz(K), sall.data(), szz.data(), scz.data(),
                 zfin.data(), cnt, sa.data(), sdof.data());
  };
  for (int y = r.y0; y < r.y1; ++y) {
    const size_t row0 = s.idx(r.x0, y);
    float* cnt = s.cnt.data() + row0;
    finite_rows(passes, r.x0, n, y, ok.data(), cnt);
    if (fit) {
      std::fill(zsum.begin(), zsum.end(), 0.0f);
      std::fill(zfin.begin(), zfin.end(), 0.0f);
      for (int j = 0; j < K; ++j)
        depth_sum_row(n, prow(j, Channel::Z, y), zsum.data(), zfin.data());
      ratio_row(n, zsum.data(), zfin.data(), 0.0f, zbar.data());
    }
    for (int c = 0; c < 3; ++c) {
      const Channel ch = channel_at(c);
      float* m = s.m[c].data() + row0;
      mean_rows(passes, r.x0, n, y, ch, ok.data(), cnt, ref.data(), have.data(), sum.data(), m);
      std::fill(ss.begin(), ss.end(), 0.0f);
      float* t = s.t[c].data() + row0;
      compress_row(n, m, exposure, t, ref.data());  // ref now holds the slope at the mean
      // deviations scaled by the slope before squaring, so huge HDR values cannot overflow
      if (groups.on()) {
        auto row = [&](int j) { return passes[j].row(ch, y) + (r.x0 - passes[j].x_origin); };
        cell_deviations(
            groups, n, row, ok.data(),
            [&](int j, const float* mean) {
              deviation_row(n, row(j), ok.data() + size_t(j) * n, mean, ref.data(), ss.data());
            },
            gsum.data(), gcnt.data(), gmean.data(), dof.data());
        if (groups.mix > 0.0f) {
          all_pass(y, ch, m, cnt);
          mix_deviations_row(n, groups.mix, sa.data(), sdof.data(), ss.data(), dof.data());
        }
        pooled_variance_row(n, ss.data(), dof.data(), cnt, s.v[c].data() + row0);
      } else if (fit) {  // passes apart, nothing pooled: what the depth fit leaves of their spread
        all_pass(y, ch, m, cnt);
        pooled_variance_row(n, sa.data(), sdof.data(), cnt, s.v[c].data() + row0);
      } else {
        for (int j = 0; j < K; ++j) {
          const float* pc = passes[j].row(ch, y) + (r.x0 - passes[j].x_origin);
          deviation_row(n, pc, ok.data() + size_t(j) * n, m, ref.data(), ss.data());
        }
        variance_row(n, ss.data(), cnt, s.v[c].data() + row0);
      }
    }
    // Features: over all passes (a non-finite feature makes the mean non-finite, compared below
    // only for equality).
    for (int i = 0; i < kNumFeat; ++i) {
      if (s.fm[i].empty()) continue;
      const Channel ch = feature_channel(i);
      // A plain sum: equal samples give equal means (what the comparison needs), and a sample of
      // +inf (sky) makes the mean +inf.
      std::fill(sum.begin(), sum.end(), 0.0f);
      for (int j = 0; j < K; ++j)
        add_row(n, passes[j].row(ch, y) + (r.x0 - passes[j].x_origin), sum.data());
      float* m = s.fm[i].data() + row0;
      feature_mean_row(n, sum.data(), float(K), m);
      std::fill(ss.begin(), ss.end(), 0.0f);
      if (groups.on()) {
        for (const std::vector<int>& g : groups.members) {
          std::fill(gsum.begin(), gsum.end(), 0.0f);
          for (int j : g)
            add_row(n, passes[j].row(ch, y) + (r.x0 - passes[j].x_origin), gsum.data());
          feature_mean_row(n, gsum.data(), float(g.size()), gmean.data());
          for (int j : g)
            feature_dev_row(n, passes[j].row(ch, y) + (r.x0 - passes[j].x_origin), gmean.data(),
                            ss.data());
        }
      } else {
        for (int j = 0; j < K; ++j)
          feature_dev_row(n, passes[j].row(ch, y) + (r.x0 - passes[j].x_origin), m, ss.data());
      }
      const int fdof = groups.on() ? groups.dof : K - 1;
      const float scale = fdof >= 1 ? 1.0f / (float(fdof) * float(K)) : 0.0f;
      feature_var_row(n, ss.data(), scale, s.fv[group_of(i)].data() + row0);
    }
  }
}

// Adds to sum, n the variances vq of the neighbours along a row that shares_variance lets into
// the pixels' (tp, vp; tq: compressed means), where known (>= 0). Branch-free, so it vectorises.
SHIFTSTACK_CLONES void share_row(int n, const float* __restrict tp, const float* __restrict vp,
                                 const float* __restrict tq, const float* __restrict vq,
                                 float* __restrict sum, float* __restrict cnt) {
  for (int x = 0; x < n; ++x) {  // [vectorised]
    const float v = vq[x], known = v >= 0.0f ? 1.0f : 0.0f;
    const float in = known * shares_variance(tp[x], vp[x], tq[x], v);
    sum[x] += in * (v > 0.0f ? v : 0.0f);
    cnt[x] += in;
  }
}

// first_round_detail's tests along a row for one pass (r[i], mr[i]: rows y - 2 + i of its
// samples and of the mean, each at the row's first pixel, with two pixels on either side): every
// pass within the display range (ok), and of the passes so far the one farthest from the mean
// (best: its distance) continues along a line (along).
SHIFTSTACK_CLONES void detail_pass_row(int n, float exposure, const float* const* r,
                                       const float* const* mr, float* __restrict ok,
                                       float* __restrict best, float* __restrict along) {
  const float h = float(kDetailAlong);
  const float dr = float(kDetailRange);
  // rows y - 2 .. y + 2 of the pass (uu, ru, r0, rd, dd) and of the mean (muu ... mdd)
  const float* __restrict uu = r[0];
  const float* __restrict ru = r[1];
  const float* __restrict r0 = r[2];
  const float* __restrict rd = r[3];
  const float* __restrict dd = r[4];
  const float* __restrict muu = mr[0];
  const float* __restrict mu = mr[1];
  const float* __restrict m0 = mr[2];
  const float* __restrict md = mr[3];
  const float* __restrict mdd = mr[4];
  for (int x = 0; x < n; ++x) {  // [vectorised]
    const float a = r0[x];
    const float ep = a - m0[x], ae = std::fabs(ep), lim = h * ae;
    // the deviations on both sides along a row, a column and the two diagonals (one and two
    // pixels on), each side's test as a 0/1 factor (bitwise, so the loop has no branch)
    auto side = [&](float e) { return (e * ep > 0.0f) & (std::fabs(e) >= lim); };
    // a line through the pixel, or one that ends at it: both sides, or one side twice
    auto line = [](bool s1, bool t1, bool s2, bool t2) {
      return (s1 & s2) | (s1 & t1) | (s2 & t2);
    };
    const bool l1 = line(side(r0[x + 1] - m0[x + 1]), side(r0[x + 2] - m0[x + 2]),
                         side(r0[x - 1] - m0[x - 1]), side(r0[x - 2] - m0[x - 2]));
    const bool l2 =
        line(side(rd[x] - md[x]), side(dd[x] - mdd[x]), side(ru[x] - mu[x]), side(uu[x] - muu[x]));
    const bool l3 = line(side(rd[x + 1] - md[x + 1]), side(dd[x + 2] - mdd[x + 2]),
                         side(ru[x - 1] - mu[x - 1]), side(uu[x - 2] - muu[x - 2]));
    const bool l4 = line(side(ru[x + 1] - mu[x + 1]), side(uu[x + 2] - muu[x + 2]),
                         side(rd[x - 1] - md[x - 1]), side(dd[x - 2] - mdd[x - 2]));
    const float l = (l1 | l2 | l3 | l4) ? 1.0f : 0.0f;
    const bool farther = ae > best[x];
    ok[x] = a * exposure <= dr ? ok[x] : 0.0f;  // NaN: not ok
    along[x] = farther ? l : along[x];
    best[x] = farther ? ae : best[x];
  }
}
// Counts along a row the known variances of one neighbour row (vq, at the offset) and those of
// them under a quarter of the pixel's (vp): first_round_detail's median test.
SHIFTSTACK_CLONES void detail_count_row(int n, const float* __restrict vp,
                                        const float* __restrict vq, float* __restrict known,
                                        float* __restrict below) {
  const float r = float(1.0 / kDetailRatio);
  for (int x = 0; x < n; ++x) {  // [vectorised]
    const float q = vq[x];
    known[x] += q >= 0.0f ? 1.0f : 0.0f;
    below[x] += ((q >= 0.0f) & (q < vp[x] * r)) ? 1.0f : 0.0f;
  }
}
// The passes' depths' spread along a row (zbar the mean of the finite ones, from depth_sum_row's
// sums): the depth fit's szz summed over the passes, with the count of depths that are not a
// number (depth_spread_row); then depth_spread_reference's cases for the depths not finite.
SHIFTSTACK_CLONES void depth_spread_row(int n, const float* __restrict z,
                                        const float* __restrict zbar, float* __restrict q,
                                        float* __restrict znan) {
  for (int x = 0; x < n; ++x) {  // [vectorised]
    const float dz = relative_depth_dev(z[x], zbar[x]);
    q[x] += dz * dz;
    znan[x] += z[x] != z[x] ? 1.0f : 0.0f;
  }
}
SHIFTSTACK_CLONES void depth_spread_finish_row(int n, float K, const float* __restrict zfin,
                                               const float* __restrict znan, float* __restrict q) {
  for (int x = 0; x < n; ++x) {                           // [vectorised]
    const float some = zfin[x] > 0.0f ? INFINITY : 0.0f;  // some finite, the rest infinite
    const float v = zfin[x] == K ? q[x] : some;
    q[x] = znan[x] > 0.0f ? -1.0f : v;
  }
}
// The pixels whose depths are apart where the spread is along a line in the display range (1,
// else 0, into apart; before detail_take_row overwrites ok): first_round_detail's depth test.
SHIFTSTACK_CLONES void detail_apart_row(int n, const float* __restrict vp,
                                        const float* __restrict along, const float* __restrict ok,
                                        const float* __restrict zz, float* __restrict apart) {
  for (int x = 0; x < n; ++x)  // [vectorised]
    apart[x] = ((vp[x] > 0.0f) & (ok[x] > 0.0f) & (along[x] > 0.0f) & (zz[x] > kDepthsApart))
                   ? 1.0f
                   : 0.0f;
}
// The pixels that take the median (1, else 0, into ok): a known variance, every pass within the
// display range, the spread along a line, and more than half of the known variances around
// under vp / kDetailRatio (then their median, nb[k / 2] of k, is under it).
SHIFTSTACK_CLONES void detail_take_row(int n, const float* __restrict vp,
                                       const float* __restrict along, const float* __restrict known,
                                       const float* __restrict below, float* __restrict ok) {
  for (int x = 0; x < n; ++x)  // [vectorised]
    ok[x] = ((vp[x] > 0.0f) & (ok[x] > 0.0f) & (along[x] > 0.0f) & (2.0f * below[x] > known[x]))
                ? 1.0f
                : 0.0f;
}

// first_round_detail_at over the pixels of `inner` (s.win holds them grown by kDetailRadius,
// where the image goes on), every channel, from the variances compute_stats wrote: the pixels
// kDetailRadius or more inside the image by row loops in float (the tests for every pixel, the
// median and the quartile only where they pass: vp > 4 med where more than half of the known
// variances around are under vp / 4; the depths apart), the rest one by one. depth: the passes'
// depths are used (without them the depth test never passes).
void first_round_detail(const std::vector<PassView>& passes, float exposure, const Region& inner,
                        const Region& image, bool depth, Stats& s) {
  const int K = int(passes.size()), D = kDetailRadius, iw = inner.width();
  const Region core{std::max(inner.x0, image.x0 + D), std::max(inner.y0, image.y0 + D),
                    std::min(inner.x1, image.x1 - D), std::min(inner.y1, image.y1 - D)};
  const int n = std::max(0, core.width());
  std::vector<float> rows(6 * size_t(n));
  float *ok = rows.data(), *best = ok + n, *along = best + n, *known = along + n,
        *below = known + n, *apart = below + n;
  // the depths' spread over inner grown by D (inside the image), -1 where unknown, +inf where
  // some depths are infinite and the others not
  const Region zw = inner.expand(D).intersect(image);
  const int zn = zw.width();
  std::vector<float> zz(depth ? size_t(zw.area()) : 0);
  if (depth) {
    std::vector<float> zsum(static_cast<size_t>(zn)), zfin(zsum.size()), zbar(zsum.size()),
        znan(zsum.size());
    for (int y = zw.y0; y < zw.y1; ++y) {
      std::fill(zsum.begin(), zsum.end(), 0.0f);
      std::fill(zfin.begin(), zfin.end(), 0.0f);
      std::fill(znan.begin(), znan.end(), 0.0f);
      for (const PassView& pv : passes)
        depth_sum_row(zn, pv.row(Channel::Z, y) + (zw.x0 - pv.x_origin), zsum.data(), zfin.data());
      ratio_row(zn, zsum.data(), zfin.data(), 0.0f, zbar.data());
      float* q = zz.data() + size_t(y - zw.y0) * zn;
      for (const PassView& pv : passes)
        depth_spread_row(zn, pv.row(Channel::Z, y) + (zw.x0 - pv.x_origin), zbar.data(), q,
                         znan.data());
      depth_spread_finish_row(zn, float(K), zfin.data(), znan.data(), q);
    }
  }
  auto szz = [&](int x, int y) {
    return depth ? double(zz[size_t(y - zw.y0) * zn + size_t(x - zw.x0)]) : -1.0;
  };
  // the new variances of the last D + 1 rows: row y is written once no row reads it (y + D)
  std::vector<float> pend(size_t(D + 1) * size_t(std::max(0, iw)));
  for (int c = 0; c < 3; ++c) {
    const Channel ch = channel_at(c);
    const Scratch<float>& m = s.m[c];
    Scratch<float>& v = s.v[c];  // the rule's input for every row not yet written back
    auto value = [&](int j, int x, int y) { return double(passes[size_t(j)].at(ch, x, y)); };
    auto mean = [&](int x, int y) { return double(m[s.idx(x, y)]); };
    auto var = [&](int x, int y) { return double(v[s.idx(x, y)]); };
    auto slot = [&](int y) { return pend.data() + size_t((y - inner.y0) % (D + 1)) * iw; };
    auto write_back = [&](int y) { std::copy_n(slot(y), iw, v.data() + s.idx(inner.x0, y)); };
    for (int y = inner.y0; y < inner.y1; ++y) {
      float* out = slot(y);
      std::copy_n(v.data() + s.idx(inner.x0, y), iw, out);
      const bool rowed = n > 0 && y >= core.y0 && y < core.y1;
      for (int x = inner.x0; x < inner.x1; ++x) {
        if (rowed && x == core.x0) x = core.x1;  // the core's pixels: below
        if (x >= inner.x1) break;
        out[x - inner.x0] =
            float(first_round_detail_at(x, y, K, double(exposure), image, value, mean, var, szz));
      }
      if (rowed) {
        std::fill(ok, ok + n, 1.0f);
        std::fill(best, best + 2 * size_t(n), -1.0f);  // best, along (along: -1 until a pass)
        const float* mr[5];  // rows y - 2 .. y + 2 (the core is D = 2 inside the image)
        for (int i = 0; i < 5; ++i) mr[i] = m.data() + s.idx(core.x0, y - 2 + i);
        for (int j = 0; j < K; ++j) {
          const PassView& pv = passes[size_t(j)];
          const float* r[5];
          for (int i = 0; i < 5; ++i) r[i] = pv.row(ch, y - 2 + i) + (core.x0 - pv.x_origin);
          detail_pass_row(n, exposure, r, mr, ok, best, along);
        }
        std::fill(known, known + 2 * size_t(n), 0.0f);
        const float* vp = v.data() + s.idx(core.x0, y);
        for (int dy = -D; dy <= D; ++dy)
          for (int dx = -D; dx <= D; ++dx)
            detail_count_row(n, vp, v.data() + s.idx(core.x0 + dx, y + dy), known, below);
        if (depth)
          detail_apart_row(n, vp, along, ok,
                           zz.data() + size_t(y - zw.y0) * zn + size_t(core.x0 - zw.x0), apart);
        else
          std::fill(apart, apart + n, 0.0f);
        detail_take_row(n, vp, along, known, below, ok);
        for (int i = 0; i < n; ++i) {
          if (ok[i] == 0.0f && apart[i] == 0.0f) continue;
          float nb[(2 * kDetailRadius + 1) * (2 * kDetailRadius + 1)];
          int k = 0;
          if (ok[i] != 0.0f) {
            for (int dy = -D; dy <= D; ++dy) {
              const float* q = v.data() + s.idx(core.x0 + i - D, y + dy);
              for (int dx = 0; dx <= 2 * D; ++dx)
                if (q[dx] >= 0.0f) nb[k++] = q[dx];
            }
            std::nth_element(nb, nb + k / 2, nb + k);
            out[core.x0 + i - inner.x0] = nb[k / 2];
          }
          if (apart[i] == 0.0f) continue;
          k = 0;  // the pixels around whose depths are not apart
          for (int dy = -D; dy <= D; ++dy) {
            const float* q = v.data() + s.idx(core.x0 + i - D, y + dy);
            const float* z =
                zz.data() + size_t(y + dy - zw.y0) * zn + size_t(core.x0 + i - D - zw.x0);
            for (int dx = 0; dx <= 2 * D; ++dx)
              if (q[dx] >= 0.0f && z[dx] >= 0.0f && z[dx] <= kDepthsApart) nb[k++] = q[dx];
          }
          if (k == 0) continue;
          std::nth_element(nb, nb + k / 4, nb + k);
          float& o = out[core.x0 + i - inner.x0];
          o = std::min(o, nb[k / 4]);
        }
      }
      if (y - D >= inner.y0) write_back(y - D);
    }
    for (int y = std::max(inner.y0, inner.y1 - D); y < inner.y1; ++y) write_back(y);
  }
}

// Colour variances averaged over the 3x3 pixels (inside `image`) where they are known and
// shares_variance lets them in, for the pixels of `inner` (inside s.win shrunk by 1 where the
// image goes on); -1 where none is known. Each pixel's neighbours are summed in the same order
// (rows, then columns, ascending).
void smooth_variance(const Stats& s, const Region& inner, const Region& image,
                     std::vector<float> (&sv)[3]) {
  const int n = inner.width();
  std::vector<float> sum(static_cast<size_t>(std::max(n, 0))), cnt(sum.size());
  for (int c = 0; c < 3; ++c) {
    sv[c].assign(s.cnt.size(), -1.0f);
    if (n <= 0) continue;
    for (int y = inner.y0; y < inner.y1; ++y) {
      std::fill(sum.begin(), sum.end(), 0.0f);
      std::fill(cnt.begin(), cnt.end(), 0.0f);
      const size_t ip = s.idx(inner.x0, y);
      for (int ty = -1; ty <= 1; ++ty) {
        if (y + ty < image.y0 || y + ty >= image.y1) continue;
        for (int tx = -1; tx <= 1; ++tx) {
          const int xa = std::max(inner.x0, image.x0 - tx), xb = std::min(inner.x1, image.x1 - tx);
          if (xa >= xb) continue;
          const size_t a = ip + size_t(xa - inner.x0), q = s.idx(xa + tx, y + ty);
          share_row(xb - xa, s.t[c].data() + a, s.v[c].data() + a, s.t[c].data() + q,
                    s.v[c].data() + q, sum.data() + (xa - inner.x0), cnt.data() + (xa - inner.x0));
        }
      }
      ratio_row(n, sum.data(), cnt.data(), -1.0f, sv[c].data() + ip);
    }
  }
}

// Whether a colour is over the display range: its largest channel in exposure units over
// kDetailRange (1, else 0; NaN in the first channel: 0).
inline float over_range(float r, float g, float b, float exposure) {
  return std::max(std::max(r, g), b) * exposure > float(kDetailRange) ? 1.0f : 0.0f;
}
// over_range of a pass's samples along a row.
SHIFTSTACK_CLONES void over_range_row(int n, float exposure, const float* __restrict r,
                                      const float* __restrict g, const float* __restrict b,
                                      float* __restrict o) {
  for (int x = 0; x < n; ++x) o[x] = over_range(r[x], g[x], b[x], exposure);  // [vectorised]
}
// The bright structure's test along a row from one pass's over_range rows (u, c, d: rows y - 1,
// y, y + 1, each at the row's first pixel with one pixel on either side, 0 outside the image):
// lit = 1 where the pixel and at least kBrightAround of its neighbours are over (else lit stays).
SHIFTSTACK_CLONES void bright_pass_row(int n, const float* __restrict u, const float* __restrict c,
                                       const float* __restrict d, float* __restrict lit) {
  const float least = float(kBrightAround);
  for (int x = 0; x < n; ++x) {  // [vectorised]
    const float around =
        u[x - 1] + u[x] + u[x + 1] + c[x - 1] + c[x + 1] + d[x - 1] + d[x] + d[x + 1];
    lit[x] = ((c[x] > 0.0f) & (around >= least)) ? 1.0f : lit[x];
  }
}
// lit = 0 along a row where the mean (m0, m1, m2) is not over the display range.
SHIFTSTACK_CLONES void bright_mean_row(int n, float exposure, const float* __restrict m0,
                                       const float* __restrict m1, const float* __restrict m2,
                                       float* __restrict lit) {
  for (int x = 0; x < n; ++x) lit[x] *= over_range(m0[x], m1[x], m2[x], exposure);  // [vectorised]
}
// The bright structures over `inner` (inside s.win shrunk by 1 where the image goes on) into lit
// (s.win's layout, 1 or 0; 0 outside inner); whether there is one (where none is, the rule changes
// no weight, and the weights leave it out).
bool bright_structures(const std::vector<PassView>& passes, float exposure, const Region& inner,
                       const Region& image, const Stats& s, std::vector<float>& lit) {
  lit.assign(s.cnt.size(), 0.0f);
  const int n = inner.width();
  if (n <= 0 || inner.height() <= 0) return false;
  // each pass's over_range over inner grown by 1 (rows inner.y0 - 1 .. inner.y1, rw floats
  // each), every row once; 0 outside the image
  const int rw = n + 2;
  std::vector<float> over(size_t(inner.height() + 2) * rw);
  const int xa = std::max(inner.x0 - 1, image.x0), xb = std::min(inner.x1 + 1, image.x1);
  auto row = [&](int y) { return over.data() + size_t(y - (inner.y0 - 1)) * rw; };
  for (const PassView& pv : passes) {
    std::fill(over.begin(), over.end(), 0.0f);
    const int off = xa - pv.x_origin;
    for (int y = std::max(inner.y0 - 1, image.y0); y < std::min(inner.y1 + 1, image.y1); ++y)
      over_range_row(xb - xa, exposure, pv.row(Channel::R, y) + off, pv.row(Channel::G, y) + off,
                     pv.row(Channel::B, y) + off, row(y) + (xa - (inner.x0 - 1)));
    for (int y = inner.y0; y < inner.y1; ++y)
      bright_pass_row(n, row(y - 1) + 1, row(y) + 1, row(y + 1) + 1,
                      lit.data() + s.idx(inner.x0, y));
  }
  for (int y = inner.y0; y < inner.y1; ++y) {
    const size_t i = s.idx(inner.x0, y);
    bright_mean_row(n, exposure, s.m[0].data() + i, s.m[1].data() + i, s.m[2].data() + i,
                    lit.data() + i);
  }
  return std::any_of(lit.begin(), lit.end(), [](float v) { return v > 0.0f; });
}

// gradient2 along a row of pixels whose left and right neighbours are in the image (l, c, r: the
// feature at x - 1, x and x + 1; u, d: at the rows above and below, either one c where that row
// is outside the image (up, down false: the one difference there is); vertical: the image is more
// than one row tall), added to g2; the same double arithmetic.
SHIFTSTACK_CLONES void gradient_row(int n, const float* __restrict l, const float* __restrict c,
                                    const float* __restrict r, const float* __restrict u,
                                    const float* __restrict d, bool up, bool down, bool vertical,
                                    double* __restrict g2) {
  // the vertical term's cases as factors 1 or 0 (a select on a bool does not vectorise): both
  // rows, slope2; one, its difference squared (the other difference is 0); none, 0
  const double both = vertical && up && down ? 1.0 : 0.0;
  const double one = vertical && (up != down) ? 1.0 : 0.0;
  for (int x = 0; x < n; ++x) {  // [vectorised]
    const double f0 = double(c[x]);
    const double gx = slope2(f0 - double(l[x]), double(r[x]) - f0);
    const double a = f0 - double(u[x]), b = double(d[x]) - f0;
    const double g = gx + both * slope2(a, b) + one * (a * a + b * b);
    g2[x] += (g - g) == 0.0 ? g : 0.0;  // 0 where not finite
  }
}
// The feature term's inverse denominator along a row: 1 / (k_f^2 max(tau, V_p, |grad_p|^2)), tau
// scaled by the squared depth (z; 0 where it is not finite) for the depth group (z not null).
// tau, V and the gradient are >= +0 and never NaN, so the order of the maxima does not matter.
SHIFTSTACK_CLONES void denominator_row(int n, double tau0, double kf2, const float* __restrict z,
                                       const float* __restrict fv, const double* __restrict g2,
                                       float* __restrict inv) {
  for (int x = 0; x < n; ++x) {  // [vectorised]
    double tau = tau0;
    if (z) {
      const double zz = double(z[x]);
      const double s = (zz - zz) == 0.0 ? zz * zz : 0.0;
      tau = tau0 * s;
    }
    const double v = double(fv[x]);
    const double m0 = tau < v ? v : tau;
    const double m = m0 < g2[x] ? g2[x] : m0;
    inv[x] = float(1.0 / (kf2 * m));
  }
}

// Feature term of a pixel pair: the normalised distance (0 if the means are equal, 87 if one is
// not finite), clamped below at 0 by the caller. inv: 1 / the centre's denominator, taken once
// per centre pixel (a multiplication per pair instead of a division; a 0 denominator gives the
// same infinities and NaN).
inline float feature_term(float d2, bool equal, bool finite, float vp, float vq, float inv) {
  const float t = (d2 - (vp + std::min(vp, vq))) * inv;
  return equal ? 0.0f : (finite ? t : 87.0f);
}

struct Acc {
  Scratch<float> nr, ng, nb, den;
  void resize(size_t n) {
    nr.resize(n);
    ng.resize(n);
    nb.resize(n);
    den.resize(n);
  }
  void reset(size_t n) {
    resize(n);
    std::fill_n(nr.data(), n, 0.0f);
    std::fill_n(ng.data(), n, 0.0f);
    std::fill_n(nb.data(), n, 0.0f);
    std::fill_n(den.data(), n, 0.0f);
  }
};

// The colour distance of the pixel pairs (p, q) along a row (cp, cq: finite samples at each;
// mp, mq: compressed means; vp, vq: smoothed variances), and whether each is defined.
SHIFTSTACK_CLONES void colour_distance_row(int n, const float* __restrict cp,
                                           const float* __restrict cq, const float* __restrict mp0,
                                           const float* __restrict mp1, const float* __restrict mp2,
                                           const float* __restrict mq0, const float* __restrict mq1,
                                           const float* __restrict mq2, const float* __restrict vp0,
                                           const float* __restrict vp1, const float* __restrict vp2,
                                           const float* __restrict vq0, const float* __restrict vq1,
                                           const float* __restrict vq2, float kc2,
                                           float* __restrict d, float* __restrict valid) {
  // One channel's term; no short-circuit anywhere, so the loop vectorises.
  auto term = [kc2](float dm, float a, float b) {
    return (dm * dm - (a + std::min(a, b))) / (kEps + kc2 * (a + b));
  };
  for (int x = 0; x < n; ++x) {  // [vectorised]
    const float a0 = vp0[x], b0 = vq0[x], a1 = vp1[x], b1 = vq1[x], a2 = vp2[x], b2 = vq2[x];
    const bool ok = (cp[x] > 0.0f) & (cq[x] > 0.0f) & (a0 >= 0.0f) & (b0 >= 0.0f) & (a1 >= 0.0f) &
                    (b1 >= 0.0f) & (a2 >= 0.0f) & (b2 >= 0.0f);
    float sum = 0.0f;
    sum += term(mp0[x] - mq0[x], a0, b0);
    sum += term(mp1[x] - mq1[x], a1, b1);
    sum += term(mp2[x] - mq2[x], a2, b2);
    d[x] = ok ? sum * (1.0f / 3.0f) : 0.0f;
    valid[x] = ok ? 1.0f : 0.0f;
  }
}

// Horizontal patch sums of one row of the distance map and of its validity map (added to hd,
// hv, which start at 0; the taps in ascending order for every pixel).
SHIFTSTACK_CLONES void box_row(int n, int taps, const float* __restrict d,
                               const float* __restrict v, float* __restrict hd,
                               float* __restrict hv) {
  for (int x = 0; x < n; ++x) {  // [vectorised] the first tap onto 0, as a sum from 0 would
    hd[x] = 0.0f + d[x];
    hv[x] = 0.0f + v[x];
  }
  for (int t = 1; t < taps; ++t)
    for (int x = 0; x < n; ++x) {  // [vectorised]
      hd[x] += d[x + t];
      hv[x] += v[x + t];
    }
}

// What one row of weights reads: patch sums (rows hstride apart), the features at the centres
// and at the neighbours, their variances and the centres' denominators, the neighbours' counts and
// variances, the centres' smoothed variances; where the bright structures' rule is on (dc not
// null: bright_match_on), the pixel pairs' own colour terms and the structures at the centres and
// at the neighbours.
struct WeightRow {
  const float *hd = nullptr, *hv = nullptr;
  size_t hstride = 0;
  int taps = 1;
  bool on[3] = {false, false, false};
  const float *fp[kNumFeat] = {}, *fq[kNumFeat] = {};
  const float *fvp[3] = {}, *fvq[3] = {}, *fden[3] = {};
  const float *cntq = nullptr, *vbar = nullptr, *vrawq = nullptr;
  float kvar = 0.0f;
  const float *dc = nullptr, *litp = nullptr, *litq = nullptr;
  // the normals' slopes at the centres (normal_slopes; null: off) and the offset (dx, dy)
  const float *nsx[3] = {}, *nsy[3] = {};
  float odx = 0.0f, ody = 0.0f;
};

// arg = max(arg, feature term) over a row for a group of C channels (feature means at the centres
// fp and at the neighbours fq); no short-circuit, so it vectorises.
template <int C>
[[gnu::always_inline]] inline void feature_row(int n, const float* const* fp,
                                               const float* const* fq, const float* __restrict vp,
                                               const float* __restrict vq,
                                               const float* __restrict den, float* __restrict arg) {
  const float* __restrict p0 = fp[0];
  const float* __restrict q0 = fq[0];
  const float* __restrict p1 = fp[C > 1 ? 1 : 0];
  const float* __restrict q1 = fq[C > 1 ? 1 : 0];
  const float* __restrict p2 = fp[C > 2 ? 2 : 0];
  const float* __restrict q2 = fq[C > 2 ? 2 : 0];
  for (int x = 0; x < n; ++x) {  // [vectorised]
    float d2 = 0.0f;
    bool equal = true;
    auto add = [&](float a, float b) {
      equal &= a == b;
      d2 += (a - b) * (a - b);
    };
    add(p0[x], q0[x]);
    if constexpr (C > 1) add(p1[x], q1[x]);
    if constexpr (C > 2) add(p2[x], q2[x]);
    const bool finite = (d2 - d2) == 0.0f;
    arg[x] = std::max(arg[x], feature_term(d2, equal, finite, vp[x], vq[x], den[x]));
  }
}

// The centres' values of one normal channel extrapolated to the neighbour at (dx, dy) along a
// row, p + (sx dx + sy dy) (normal_slopes), for feature_row.
[[gnu::always_inline]] inline void extrapolate_row(int n, const float* __restrict p,
                                                   const float* __restrict sx,
                                                   const float* __restrict sy, float dx, float dy,
                                                   float* __restrict e) {
  for (int x = 0; x < n; ++x) e[x] = p[x] + (sx[x] * dx + sy[x] * dy);  // [vectorised]
}

// w = exp(-max(0, arg)) times the noise factor, 0 where the neighbour has no finite sample or the
// weight would be under exp(-kMaxArg); branch-free.
[[gnu::always_inline]] inline void finish_weights(int n, const float* __restrict arg,
                                                  const float* __restrict vbar,
                                                  const float* __restrict vrawq,
                                                  const float* __restrict cntq, float kvar,
                                                  float* __restrict w) {
  // Written with one condition per select and masks as factors: GCC 12 does not vectorise a
  // select on a combination of comparisons (`c1 & c2 ? e : 0`) when e comes from exp_neg.
  for (int x = 0; x < n; ++x) {  // [vectorised]
    float a = arg[x];
    a = a > 0.0f ? a : 0.0f;  // NaN (0/0 where a denominator is 0) gives 0 here
    const float vb = vbar[x], vq = vrawq[x];
    const float d = vb + kvar * vq;
    float noise = vb / d;  // vb / d where both variances are known and d > 0, else 1
    noise = vb >= 0.0f ? noise : 1.0f;
    noise = vq >= 0.0f ? noise : 1.0f;
    noise = d > 0.0f ? noise : 1.0f;
    noise = kvar > 0.0f ? noise : 1.0f;
    const float in_range = a < kMaxArg ? 1.0f : 0.0f, has_q = cntq[x] > 0.0f ? 1.0f : 0.0f;
    const float e = exp_neg(a < kMaxArg ? a : 0.0f) * noise;  // exp_neg only sees [0, 60)
    w[x] = e * (in_range * has_q);                            // e is finite: the product is e or +0
  }
}

// One weight per pixel pair along a row (see adaptive_tile); scratch holds 5n floats.
SHIFTSTACK_CLONES void weights_row(int n, const WeightRow& r, float* __restrict scratch,
                                   float* __restrict w) {
  float* __restrict sd = scratch;
  float* __restrict sv = scratch + n;
  for (int x = 0; x < n; ++x) {  // [vectorised] the first tap onto 0, as a sum from 0 would
    sd[x] = 0.0f + r.hd[x];
    sv[x] = 0.0f + r.hv[x];
  }
  for (int t = 1; t < r.taps; ++t) {
    const float* __restrict a = r.hd + size_t(t) * r.hstride;
    const float* __restrict b = r.hv + size_t(t) * r.hstride;
    for (int x = 0; x < n; ++x) {  // [vectorised]
      sd[x] += a[x];
      sv[x] += b[x];
    }
  }
  float* __restrict arg = sd;  // the colour term, then the maximum with every feature term
  for (int x = 0; x < n; ++x) arg[x] = sv[x] > 0.0f ? sd[x] / sv[x] : 0.0f;  // [vectorised]
  if (r.dc) {  // a neighbour in a bright structure, a centre not in one: at least the pair's own
    const float* __restrict dc = r.dc;
    const float* __restrict lp = r.litp;
    const float* __restrict lq = r.litq;
    for (int x = 0; x < n; ++x)  // [vectorised]
      arg[x] = lq[x] > lp[x] ? std::max(arg[x], dc[x]) : arg[x];
  }
  for (int g = 0; g < 3; ++g) {
    if (!r.on[g]) continue;
    const int c0 = group_first(g);
    if (g == 1 && r.nsx[0]) {  // the centres' normals extrapolated to the neighbours
      const float* e[3];
      for (int c = 0; c < 3; ++c) {
        float* ec = scratch + size_t(2 + c) * n;
        extrapolate_row(n, r.fp[c0 + c], r.nsx[c], r.nsy[c], r.odx, r.ody, ec);
        e[c] = ec;
      }
      feature_row<3>(n, e, r.fq + c0, r.fvp[g], r.fvq[g], r.fden[g], arg);
    } else if (group_end(g) - c0 == 3)
      feature_row<3>(n, r.fp + c0, r.fq + c0, r.fvp[g], r.fvq[g], r.fden[g], arg);
    else
      feature_row<1>(n, r.fp + c0, r.fq + c0, r.fvp[g], r.fvq[g], r.fden[g], arg);
  }
  finish_weights(n, arg, r.vbar, r.vrawq, r.cntq, r.kvar, w);
}

// One pass's filtered estimate folded into its half's sums (step B of adaptive_core), per pixel
// where the pass had a finite sample in the window (den > 0): used + 1, the estimate in exposure
// units capped at 1 added to ldr, each times the pass's fold weight pw (CellGroups::weight), and
// the estimate itself into est (-1 where none). As selects and 0/1 factors (the estimate is >= 0
// and never NaN, so 0 times it is +0, and ldr, a sum from +0 of values >= 0, is unchanged by adding
// +0): the same bits as skipping the pixel, and it vectorises.
SHIFTSTACK_CLONES void fold_pass(int n, float E, float pw, const float* __restrict m0,
                                 const float* __restrict m1, const float* __restrict m2,
                                 const float* __restrict nr, const float* __restrict ng,
                                 const float* __restrict nb, const float* __restrict den,
                                 float* __restrict used, float* __restrict l0, float* __restrict l1,
                                 float* __restrict l2, float* __restrict s0, float* __restrict s1,
                                 float* __restrict s2) {
  for (int x = 0; x < n; ++x) {  // [vectorised]
    const float d = den[x];
    const bool in = d > 0.0f;
    const float has = in ? pw : 0.0f;
    const float e0 = exposed(m0[x] - nr[x] / d, E), e1 = exposed(m1[x] - ng[x] / d, E),
                e2 = exposed(m2[x] - nb[x] / d, E);
    used[x] += has;
    l0[x] += has * (e0 < 1.0f ? e0 : 1.0f);  // = to_ldr of the estimate
    l1[x] += has * (e1 < 1.0f ? e1 : 1.0f);
    l2[x] += has * (e2 < 1.0f ? e2 : 1.0f);
    s0[x] = in ? e0 : -1.0f;
    s1[x] = in ? e1 : -1.0f;
    s2[x] = in ? e2 : -1.0f;
  }
}
// The largest estimate so far (top, from +0) with a pass's (est; -1 where none, which leaves it).
SHIFTSTACK_CLONES void top_row(int n, const float* __restrict est, float* __restrict top) {
  for (int x = 0; x < n; ++x) top[x] = std::max(top[x], est[x]);  // [vectorised]
}

// kS: 0 = one spatial weight ws for the row (constant shifts), 1 = per-pixel shifts with the
// linear term, 2 = with the Gaussian. Branch-free, restrict-qualified: it vectorises.
template <int kS>
[[gnu::always_inline]] inline void accumulate_pass_t(
    int n, const float* __restrict w, float ws, float qdx, float qdy, const float* __restrict sx,
    const float* __restrict sy, float inv_2s2, const float* __restrict mp0,
    const float* __restrict mp1, const float* __restrict mp2, const float* __restrict r,
    const float* __restrict g, const float* __restrict b, float* __restrict nr,
    float* __restrict ng, float* __restrict nb, float* __restrict den) {
  for (int x = 0; x < n; ++x) {  // [vectorised]
    float s = ws;
    if constexpr (kS != 0) {
      const float ex = qdx + sx[x], ey = qdy + sy[x];
      const float d2 = ex * ex + ey * ey;
      s = exp_neg(clamp_arg((kS == 1 ? std::sqrt(d2) : d2) * inv_2s2));
    }
    const float t = r[x] + g[x] + b[x];
    const bool ok = (t - t) == 0.0f;
    // w and s are finite: the product is w s or +0 (a select on an exp_neg result would not
    // vectorise with GCC 12)
    const float wt = w[x] * s * (ok ? 1.0f : 0.0f);
    const float qr = ok ? r[x] : 0.0f, qg = ok ? g[x] : 0.0f, qb = ok ? b[x] : 0.0f;
    nr[x] += wt * (mp0[x] - qr);
    ng[x] += wt * (mp1[x] - qg);
    nb[x] += wt * (mp2[x] - qb);
    den[x] += wt;
  }
}

SHIFTSTACK_CLONES void accumulate_pass(int kS, int n, const float* w, float ws, float qdx,
                                       float qdy, const float* sx, const float* sy, float inv_2s2,
                                       const float* mp0, const float* mp1, const float* mp2,
                                       const float* r, const float* g, const float* b, float* nr,
                                       float* ng, float* nb, float* den) {
  switch (kS) {
    case 0:
      return accumulate_pass_t<0>(n, w, ws, qdx, qdy, sx, sy, inv_2s2, mp0, mp1, mp2, r, g, b, nr,
                                  ng, nb, den);
    case 1:
      return accumulate_pass_t<1>(n, w, ws, qdx, qdy, sx, sy, inv_2s2, mp0, mp1, mp2, r, g, b, nr,
                                  ng, nb, den);
    default:
      return accumulate_pass_t<2>(n, w, ws, qdx, qdy, sx, sy, inv_2s2, mp0, mp1, mp2, r, g, b, nr,
                                  ng, nb, den);
  }
}

// n += shift den along a row where den > 0 (plane_correct); shift 0 leaves n's bits.
SHIFTSTACK_CLONES void plane_shift_row(int n, const float* __restrict shift,
                                       const float* __restrict den, float* __restrict num) {
  for (int x = 0; x < n; ++x) {  // [vectorised]
    const bool on = (shift[x] != 0.0f) & (den[x] > 0.0f);
    num[x] = on ? num[x] + shift[x] * den[x] : num[x];
  }
}
// The pass-independent weights where the neighbour has a finite sample (cnt > 0), else 0.
SHIFTSTACK_CLONES void plane_known_row(int n, const float* __restrict w,
                                       const float* __restrict cnt, float* __restrict wt) {
  for (int x = 0; x < n; ++x) wt[x] = w[x] * (cnt[x] > 0.0f ? 1.0f : 0.0f);  // [vectorised]
}
// The weights' moments: sum wt, wt dx, wt dy, wt dx^2, wt dx dy, wt dy^2 (m), and the same of
// wt^2 (u).
SHIFTSTACK_CLONES void plane_moments_row(int n, const float* __restrict wt, float dx, float dy,
                                         float* __restrict m0, float* __restrict m1,
                                         float* __restrict m2, float* __restrict m3,
                                         float* __restrict m4, float* __restrict m5) {
  for (int x = 0; x < n; ++x) {  // [vectorised]
    const float a = wt[x];
    m0[x] += a;
    m1[x] += a * dx;
    m2[x] += a * dy;
    m3[x] += a * (dx * dx);
    m4[x] += a * (dx * dy);
    m5[x] += a * (dy * dy);
  }
}
SHIFTSTACK_CLONES void plane_square_row(int n, const float* __restrict wt, float* __restrict sq) {
  for (int x = 0; x < n; ++x) sq[x] = wt[x] * wt[x];  // [vectorised]
}
// One channel's numerators: sum wt d, wt dx d, wt dy d for d = p - q (the centre's value less the
// neighbour's).
SHIFTSTACK_CLONES void plane_numerators_row(int n, const float* __restrict wt, float dx, float dy,
                                            const float* __restrict p, const float* __restrict q,
                                            float* __restrict n0, float* __restrict nx,
                                            float* __restrict ny) {
  for (int x = 0; x < n; ++x) {  // [vectorised]
    const float d = wt[x] * (p[x] - q[x]);
    n0[x] += d;
    nx[x] += d * dx;
    ny[x] += d * dy;
  }
}

// Rows the plane fit keeps for a row of n pixels (plane_gate; kRows of them): the weights where
// the neighbour is known and their squares, the weights' moments and their squares', the mean
// image's numerators, and the shift per channel.
struct PlaneRows {
  static constexpr int kRows = 2 + 6 + 6 + 9 + 3;
  static_assert(size_t(kRows) == detail::kPlaneRowScratch, "kernel_scratch_bytes counts these");
  Scratch<float> buf;
  int n = 0;
  float* row(int i) { return buf.data() + size_t(i) * size_t(n); }
  float* wt() { return row(0); }
  float* sq() { return row(1); }
  float* gm(int k) { return row(2 + k); }                   // the weights' moments
  float* gu(int k) { return row(8 + k); }                   // and their squares'
  float* img(int c, int k) { return row(14 + 3 * c + k); }  // d = mean_p - mean_q
  float* shift(int c) { return row(23 + c); }               // g D per channel
  const float* shift(int c) const { return buf.data() + size_t(23 + c) * size_t(n); }
  void reset(int width) {
    n = width;
    buf.resize(size_t(kRows) * size_t(width));
    std::fill(buf.begin() + size_t(2) * width, buf.begin() + size_t(23) * width, 0.0f);
  }
};

// One offset's inputs to accumulate_taps along a row: its weights and the pass's samples there
// (from the first pixel of the range), and the spatial weight.
struct Tap {
  const float *w, *r, *g, *b;
  float ws;
};

// accumulate_pass<0> for every offset of a row at once, into sums that start at +0 (written whole),
// where each of the pass's samples the offsets read is finite: 16 (then 8) pixels at a time through
// all the offsets in order, the sums held in registers instead of loaded and stored once per
// offset. n is a multiple of 8 (the caller pads the row): a pixel's sums go offset by offset, each
// add waiting on the one before, so the pixels of a group are what runs side by side (a lone pixel
// would run its 49 adds in a row). Per pixel the same operations in the same order as
// accumulate_pass's, so the same bits: w ws times 1 is w ws, and a finite sample passes its mask
// unchanged, so neither mask is needed. (GCC vector extensions: one AVX register per 8 floats in
// the AVX2 and AVX-512 clones, two SSE registers in the default one.)
typedef float v8 __attribute__((vector_size(32)));
// (by reference: a vector passed by value in a function compiled without AVX changes the ABI)
[[gnu::always_inline]] inline void load8(v8& v, const float* p) {
  __builtin_memcpy(&v, p, sizeof v);
}
[[gnu::always_inline]] inline void store8(float* p, const v8& v) {
  __builtin_memcpy(p, &v, sizeof v);
}

// accumulate_taps for G groups of 8 pixels side by side from column x.
template <int G>
[[gnu::always_inline]] inline void accumulate_taps_t(int x, int taps, const Tap* t,
                                                     const float* const (&m)[3],
                                                     float* const (&sums)[4]) {
  v8 a[4][G];
  for (int s = 0; s < 4; ++s)
    for (int g = 0; g < G; ++g) a[s][g] = v8{} + 0.0f;  // +0, as accumulate_pass's sums start
  for (int k = 0; k < taps; ++k) {
    const Tap& q = t[k];
    v8 wt[G];
    for (int g = 0; g < G; ++g) {
      load8(wt[g], q.w + x + 8 * g);
      wt[g] *= q.ws;
    }
    const float* const c[3] = {q.r, q.g, q.b};
    for (int ch = 0; ch < 3; ++ch)
      for (int g = 0; g < G; ++g) {
        v8 mv, cv;
        load8(mv, m[ch] + x + 8 * g);
        load8(cv, c[ch] + x + 8 * g);
        a[ch][g] += wt[g] * (mv - cv);
      }
    for (int g = 0; g < G; ++g) a[3][g] += wt[g];
  }
  for (int s = 0; s < 4; ++s)
    for (int g = 0; g < G; ++g) store8(sums[s] + x + 8 * g, a[s][g]);
}

SHIFTSTACK_CLONES void accumulate_taps(int n, int taps, const Tap* t, const float* mp0,
                                       const float* mp1, const float* mp2, float* nr, float* ng,
                                       float* nb, float* den) {
  const float* const m[3] = {mp0, mp1, mp2};
  float* const sums[4] = {nr, ng, nb, den};
  assert(n % 8 == 0);
  int x = 0;
  // 16 pixels at a time where there are: two chains of dependent adds per sum in flight
  for (; x + 16 <= n; x += 16) accumulate_taps_t<2>(x, taps, t, m, sums);
  for (; x < n; x += 8) accumulate_taps_t<1>(x, taps, t, m, sums);
}

// Per half of the passes (h = pass index & 1) over a region: the sum of the passes' capped
// estimates (ldr: exposure applied, each capped as p.fold_cap says; their mean clamped to 1 is
// the half's A) and how many passes gave one (used); and the mean colour (HDR; its LDR is the
// estimate where no pass gave one). Row-major planes, `stride` floats per row.
struct HalfSums {
  Region region;
  float* ldr[2][3] = {};
  float* used[2] = {};
  float* mean[3] = {};
  size_t stride = 0;
  size_t at(int x, int y) const { return size_t(y - region.y0) * stride + size_t(x - region.x0); }
  // The same planes for a part of the region.
  HalfSums part(const Region& r) const {
    HalfSums s = *this;
    s.region = r;
    const size_t off = at(r.x0, r.y0);
    for (int h = 0; h < 2; ++h) {
      for (int c = 0; c < 3; ++c) s.ldr[h][c] += off;
      s.used[h] += off;
    }
    for (int c = 0; c < 3; ++c) s.mean[c] += off;
    return s;
  }
};

// Candidate B along a row: one pass's samples q at offset (ex0, ey0) weighted by the Gaussian w
// of the distance from the centre to where they were taken (gs for a constant shift, the offset
// plus the shift; per pixel from sx, sy), accumulated in HDR relative to the mean colour a (so a
// window of one value gives that value exactly). HDR, tone-mapped after: clamping each sample
// first would lose the energy of rare bright samples (a caustic), and B would then look right to
// both halves. The sums of d = a - q (n*0) and of w (m0) give the weighted mean; those sums times
// the sample's position (ex, ey), n*x, n*y, and the weights' moments m1 .. m5 = sum w ex, w ey,
// w ex^2, w ex ey, w ey^2 are the normal equations of a weighted plane fit, solved per pixel by
// plane_row and fit_row.
template <bool kPerPixel>
[[gnu::always_inline]] inline void resample_row_t(
    int n, float gs, float ex0, float ey0, const float* __restrict sx, const float* __restrict sy,
    float inv_2s2, const float* __restrict a0, const float* __restrict a1,
    const float* __restrict a2, const float* __restrict r, const float* __restrict g,
    const float* __restrict b, float* __restrict r0, float* __restrict rx, float* __restrict ry,
    float* __restrict g0, float* __restrict gx, float* __restrict gy, float* __restrict b0,
    float* __restrict bx, float* __restrict by, float* __restrict m0, float* __restrict m1,
    float* __restrict m2, float* __restrict m3, float* __restrict m4, float* __restrict m5) {
  for (int x = 0; x < n; ++x) {  // [vectorised]
    float s = gs, ex = ex0, ey = ey0;
    if constexpr (kPerPixel) {
      ex = ex0 + sx[x];
      ey = ey0 + sy[x];
      s = exp_neg(clamp_arg((ex * ex + ey * ey) * inv_2s2));
    }
    const float t = r[x] + g[x] + b[x];
    const bool ok = (t - t) == 0.0f;
    const float w = s * (ok ? 1.0f : 0.0f);
    const float dr = a0[x] - (ok ? r[x] : 0.0f), dg = a1[x] - (ok ? g[x] : 0.0f),
                db = a2[x] - (ok ? b[x] : 0.0f);
    const float wx = w * ex, wy = w * ey;
    r0[x] += w * dr;
    rx[x] += wx * dr;
    ry[x] += wy * dr;
    g0[x] += w * dg;
    gx[x] += wx * dg;
    gy[x] += wy * dg;
    b0[x] += w * db;
    bx[x] += wx * db;
    by[x] += wy * db;
    m0[x] += w;
    m1[x] += wx;
    m2[x] += wy;
    m3[x] += wx * ex;
    m4[x] += wx * ey;
    m5[x] += wy * ey;
  }
}

// Planes of one half's B sums: numerators [k * 3 + c] (k = 0 plain, 1 times ex, 2 times
// ey; c the channel), moments [m] (m0 .. m5 as above).
struct BPlanes {
  float* num[9];
  float* mom[6];
};

SHIFTSTACK_CLONES void resample_row(bool per_pixel, int n, float gs, float ex0, float ey0,
                                    const float* sx, const float* sy, float inv_2s2,
                                    const float* a0, const float* a1, const float* a2,
                                    const float* r, const float* g, const float* b,
                                    const BPlanes& o, size_t i) {
  float* const* q = o.num;
  float* const* m = o.mom;
  if (per_pixel)
    resample_row_t<true>(n, gs, ex0, ey0, sx, sy, inv_2s2, a0, a1, a2, r, g, b, q[0] + i, q[3] + i,
                         q[6] + i, q[1] + i, q[4] + i, q[7] + i, q[2] + i, q[5] + i, q[8] + i,
                         m[0] + i, m[1] + i, m[2] + i, m[3] + i, m[4] + i, m[5] + i);
  else
    resample_row_t<false>(n, gs, ex0, ey0, sx, sy, inv_2s2, a0, a1, a2, r, g, b, q[0] + i, q[3] + i,
                          q[6] + i, q[1] + i, q[4] + i, q[7] + i, q[2] + i, q[5] + i, q[8] + i,
                          m[0] + i, m[1] + i, m[2] + i, m[3] + i, m[4] + i, m[5] + i);
}

// plane_spread_at's sums along a run of n <= 64 pixels, one pass (its colour rows r, g, b) at a
// time: where the pass's colour is finite, cnt += 1 and ss[c] += (c - mean_c)^2, in double, in the
// passes' order, as plane_spread_at adds them.
SHIFTSTACK_CLONES void spread_sums_row(int n, const float* __restrict r, const float* __restrict g,
                                       const float* __restrict b, const float* const mean[3],
                                       double (*__restrict ss)[64], double* __restrict cnt) {
  const float* __restrict m0 = mean[0], * __restrict m1 = mean[1], * __restrict m2 = mean[2];
  double* __restrict s0 = ss[0], * __restrict s1 = ss[1], * __restrict s2 = ss[2];
  for (int x = 0; x < n; ++x) {  // [vectorised]
    const float t = r[x] + g[x] + b[x];
    const bool ok = (t - t) == 0.0f;
    const double d0 = double(r[x]) - double(m0[x]), d1 = double(g[x]) - double(m1[x]),
                 d2 = double(b[x]) - double(m2[x]);
    s0[x] += ok ? d0 * d0 : 0.0;
    s1[x] += ok ? d1 * d1 : 0.0;
    s2[x] += ok ? d2 * d2 : 0.0;
    cnt[x] += ok ? 1.0 : 0.0;
  }
}

// The plane fit's sums along a run of pixels (PlaneRows' rows, from the run's first) and its
// shifts, written by plane_gate_row.
struct GateRow {
  const float *mo[6], *u[6], *img[9];
  float* shift[3];
};
// plane_gate_at along a run of n <= 64 pixels (s^2 from spread_sums_row's sums), branch-free so
// it vectorises: the same operations in the same order, so the same bits.
SHIFTSTACK_CLONES void plane_gate_row(int n, double lambda, int K, const GateRow& g,
                                      const double (*__restrict ss)[64],
                                      const double* __restrict cnt) {
  // The shifts go into a local array first, copied out after: the loop then stores only there,
  // so its loads need no alias checks (GCC does not take the restrict of pointers from a struct,
  // and checking every pair of them at run time is more than it does).
  const float *const *mo = g.mo, *const *u = g.u, *const *img = g.img;
  double res[3][64];
  const double* __restrict s0 = ss[0], * __restrict s1 = ss[1], * __restrict s2 = ss[2];
  const double dK = double(K);
  for (int x = 0; x < n; ++x) {  // [vectorised]
    const double a0 = mo[0][x], a1 = mo[1][x], a2 = mo[2][x], a3 = mo[3][x], a4 = mo[4][x],
                 a5 = mo[5][x];
    const double q0 = s0[x], q1 = s1[x], q2 = s2[x], c = cnt[x];
    // plane_coefficients
    const double c00 = a3 * a5 - a4 * a4, c01 = a4 * a2 - a1 * a5, c02 = a1 * a4 - a3 * a2;
    const double det = a0 * c00 + a1 * c01 + a2 * c02;
    // no bools (GCC leaves the loop scalar with them): each select compares again
    const double bound = 1e-3 * a0 * a3 * a5;
    const double safe = a0 > 0.0 ? a0 : 1.0, det1 = det > bound ? det : 1.0;
    const double k1 = det > bound ? c01 / det1 : 0.0, k2 = det > bound ? c02 / det1 : 0.0;
    const double k0 = det > bound ? c00 / det1 : 1.0 / safe;
    // 1 where plane_gate_at goes on: m0 > 0 and k1 or k2 not 0
    const double fit = (a0 > 0.0 ? 1.0 : 0.0) * (std::fabs(k1) + std::fabs(k2) > 0.0 ? 1.0 : 0.0);
    const double a = k0 - 1.0 / safe;
    const double X = a * a * double(u[0][x]) + 2.0 * a * k1 * double(u[1][x]) +
                     2.0 * a * k2 * double(u[2][x]) + k1 * k1 * double(u[3][x]) +
                     2.0 * k1 * k2 * double(u[4][x]) + k2 * k2 * double(u[5][x]);
    const double c1 = c >= 2.0 ? c - 1.0 : 1.0;
    const double v0 = c >= 2.0 ? q0 / c1 : -1.0, v1 = c >= 2.0 ? q1 / c1 : -1.0,
                 v2 = c >= 2.0 ? q2 / c1 : -1.0;
    const double d0 = k0 * double(img[0][x]) + k1 * double(img[1][x]) + k2 * double(img[2][x]) -
                      double(img[0][x]) / safe;
    const double d1 = k0 * double(img[3][x]) + k1 * double(img[4][x]) + k2 * double(img[5][x]) -
                      double(img[3][x]) / safe;
    const double d2 = k0 * double(img[6][x]) + k1 * double(img[7][x]) + k2 * double(img[8][x]) -
                      double(img[6][x]) / safe;
    // 1 where channel c is shifted: s^2 known and D not 0 (masks multiplied, not nested selects,
    // which GCC leaves scalar here)
    const double g0 = fit * (v0 >= 0.0 ? 1.0 : 0.0) * (d0 * d0 > 0.0 ? 1.0 : 0.0),
                 g1 = fit * (v1 >= 0.0 ? 1.0 : 0.0) * (d1 * d1 > 0.0 ? 1.0 : 0.0),
                 g2 = fit * (v2 >= 0.0 ? 1.0 : 0.0) * (d2 * d2 > 0.0 ? 1.0 : 0.0);
    const double t0 = 1.0 - lambda * X * v0 / (g0 > 0.0 ? dK * d0 * d0 : 1.0);
    const double t1 = 1.0 - lambda * X * v1 / (g1 > 0.0 ? dK * d1 * d1 : 1.0);
    const double t2 = 1.0 - lambda * X * v2 / (g2 > 0.0 ? dK * d2 * d2 : 1.0);
    res[0][x] = g0 > 0.0 ? (t0 > 0.0 ? (t0 < 1.0 ? t0 : 1.0) * d0 : 0.0) : 0.0;
    res[1][x] = g1 > 0.0 ? (t1 > 0.0 ? (t1 < 1.0 ? t1 : 1.0) * d1 : 0.0) : 0.0;
    res[2][x] = g2 > 0.0 ? (t2 > 0.0 ? (t2 < 1.0 ? t2 : 1.0) * d2 : 0.0) : 0.0;
  }
  for (int c = 0; c < 3; ++c) {
    float* __restrict o = g.shift[c];
    for (int x = 0; x < n; ++x) o[x] = float(res[c][x]);
  }
}

// The plane fit's shifts along tile row y (FilterParams::plane; plane_gate_at), into pl.shift: sums
// over the window's offsets inside the image with the pass-independent weights (wall: rows of tn
// floats per offset, `row` the tile row's start; 0 where the neighbour has no finite sample), the
// mean image's from st and the tile's mean colour planes mp; s^2 by plane_spread_at.
void plane_gate(float lambda, const std::vector<PassView>& passes, int R, const Region& image,
                const Region& o, int y, const float* wall, size_t tn, size_t row, const Stats& st,
                const float* mp, PlaneRows& pl) {
  const int K = int(passes.size());
  const int n = o.width(), D = 2 * R + 1;
  pl.reset(n);
  for (int dy = -R; dy <= R; ++dy) {
    const int yq = y + dy;
    if (yq < image.y0 || yq >= image.y1) continue;
    for (int dx = -R; dx <= R; ++dx) {
      const int a = std::max(o.x0, image.x0 - dx) - o.x0, b = std::min(o.x1, image.x1 - dx) - o.x0;
      if (a >= b) continue;
      const int len = b - a;
      const size_t k = size_t((dy + R) * D + (dx + R)), mq = st.idx(o.x0 + a + dx, yq);
      plane_known_row(len, wall + k * tn + row + a, st.cnt.data() + mq, pl.wt() + a);
      const float fx = float(dx), fy = float(dy);
      plane_moments_row(len, pl.wt() + a, fx, fy, pl.gm(0) + a, pl.gm(1) + a, pl.gm(2) + a,
                        pl.gm(3) + a, pl.gm(4) + a, pl.gm(5) + a);
      plane_square_row(len, pl.wt() + a, pl.sq() + a);
      plane_moments_row(len, pl.sq() + a, fx, fy, pl.gu(0) + a, pl.gu(1) + a, pl.gu(2) + a,
                        pl.gu(3) + a, pl.gu(4) + a, pl.gu(5) + a);
      for (int c = 0; c < 3; ++c)
        plane_numerators_row(len, pl.wt() + a, fx, fy, mp + size_t(c) * tn + row + a,
                             st.m[c].data() + mq, pl.img(c, 0) + a, pl.img(c, 1) + a,
                             pl.img(c, 2) + a);
    }
  }
  // per run of kRun pixels: s^2 (plane_spread_at's, pass by pass along the run), then the gate
  constexpr int kRun = 64;
  const size_t i0 = st.idx(o.x0, y);
  for (int x0 = 0; x0 < n; x0 += kRun) {
    const int m = std::min(kRun, n - x0);
    double ss[3][kRun] = {}, cnt[kRun] = {};
    const float* mean[3] = {st.m[0].data() + i0 + x0, st.m[1].data() + i0 + x0,
                            st.m[2].data() + i0 + x0};
    for (const PassView& v : passes) {
      const int off = o.x0 + x0 - v.x_origin;
      spread_sums_row(m, v.row(Channel::R, y) + off, v.row(Channel::G, y) + off,
                      v.row(Channel::B, y) + off, mean, ss, cnt);
    }
    GateRow g;
    for (int k = 0; k < 6; ++k) {
      g.mo[k] = pl.gm(k) + x0;
      g.u[k] = pl.gu(k) + x0;
    }
    for (int c = 0; c < 3; ++c) {
      for (int k = 0; k < 3; ++k) g.img[3 * c + k] = pl.img(c, k) + x0;
      g.shift[c] = pl.shift(c) + x0;
    }
    plane_gate_row(m, lambda, K, g, ss, cnt);
  }
}

// The plane fit's correction of one pass's estimate along a tile row (FilterParams::plane): the
// correction plane_gate found on the mean image, times its factor (pl.shift, per channel), moved
// into acc's numerators (acc: the pass's estimate is mean_p - n / den, so n + shift den).
void plane_correct(int n, const PlaneRows& pl, Acc& acc) {
  float* nn[3] = {acc.nr.data(), acc.ng.data(), acc.nb.data()};
  for (int c = 0; c < 3; ++c) plane_shift_row(n, pl.shift(c), acc.den.data(), nn[c]);
}

// The mean colour of the passes' finite samples over region r (relative to each pixel's first
// one, as compute_stats forms it; 0 where none) into m[c], r.width() floats per row.
void mean_colour(const std::vector<PassView>& passes, const Region& r, float* const m[3]) {
  const int K = int(passes.size()), n = r.width();
  std::vector<float> ok(size_t(K) * n), cnt(n), ref(n), have(n), sum(n);
  for (int y = r.y0; y < r.y1; ++y) {
    std::fill(cnt.begin(), cnt.end(), 0.0f);
    finite_rows(passes, r.x0, n, y, ok.data(), cnt.data());
    for (int c = 0; c < 3; ++c)
      mean_rows(passes, r.x0, n, y, channel_at(c), ok.data(), cnt.data(), ref.data(), have.data(),
                sum.data(), m[c] + size_t(y - r.y0) * n);
  }
}

// Sums of `planes` planes e (over region src, row-major, one after the other) over the (2S + 1)^2
// pixels around each pixel of dst that lie in src (src must hold every such pixel inside the
// image), into out (planes of dst's size): along rows, then columns, each in ascending order, so
// a pixel's sums do not depend on the tile.
void window_sums(int planes, const float* e, const Region& src, const Region& dst, int S,
                 float* out) {
  const int sw = src.width(), sh = src.height(), n = dst.width();
  const size_t sn = size_t(src.area()), dn = size_t(dst.area());
  // Adding the offsets in ascending order, 0 for those outside src: the same bits as a sum over
  // the pixels inside (x + 0 is x, and the first term lands on 0 exactly), and it vectorises.
  std::vector<float> hsum(size_t(planes) * sh * n, 0.0f);
  for (int k = 0; k < planes; ++k)
    for (int y = 0; y < sh; ++y) {
      const float* row = e + k * sn + size_t(y) * sw;
      float* h = hsum.data() + (size_t(k) * sh + y) * n;
      for (int d = -S; d <= S; ++d) {
        // dst column x reads src column x + d (relative to src.x0) where it lies inside src
        const int xa = std::max(dst.x0, src.x0 - d), xb = std::min(dst.x1, src.x1 - d);
        if (xa >= xb) continue;
        add_row(xb - xa, row + (xa + d - src.x0), h + (xa - dst.x0));
      }
    }
  for (int k = 0; k < planes; ++k)
    for (int y = dst.y0; y < dst.y1; ++y) {
      float* o = out + k * dn + size_t(y - dst.y0) * n;
      std::fill_n(o, n, 0.0f);
      const int y0 = std::max(src.y0, y - S), y1 = std::min(src.y1, y + S + 1);
      for (int yy = y0; yy < y1; ++yy)
        add_row(n, hsum.data() + (size_t(k) * sh + (yy - src.y0)) * n, o);
    }
}

// o = a + b along a row.
SHIFTSTACK_CLONES void sum_rows(int n, const float* __restrict a, const float* __restrict b,
                                float* __restrict o) {
  for (int x = 0; x < n; ++x) o[x] = a[x] + b[x];  // [vectorised]
}
// One channel's terms of order 2's errors along a row, added to e0 (the mean against the other
// half's plane) and ep (the plane against the other half's): m the mean colour, mh / ph the
// halves' mean and plane relative to it.
SHIFTSTACK_CLONES void fit_errors_row(int n, float E, const float* __restrict m,
                                      const float* __restrict m0, const float* __restrict m1,
                                      const float* __restrict p0, const float* __restrict p1,
                                      float* __restrict e0, float* __restrict ep) {
  for (int x = 0; x < n; ++x) {  // [vectorised]
    const float a0 = to_ldr(m[x] - m0[x], E), a1 = to_ldr(m[x] - m1[x], E);
    const float q0 = to_ldr(m[x] - p0[x], E), q1 = to_ldr(m[x] - p1[x], E);
    e0[x] += rel_err2(a0, q1) + rel_err2(a1, q0);
    ep[x] += rel_err2(q0, q1) + rel_err2(q1, q0);
  }
}
// One channel's terms of the candidates' errors along a row, added to ea (each half's A against
// the other half's B) and eb (each half's B against the other's); u: the halves' estimate counts,
// l their sums (capped_mean), b their B.
SHIFTSTACK_CLONES void candidate_errors_row(int n, const float* __restrict u0,
                                            const float* __restrict u1, const float* __restrict l0,
                                            const float* __restrict l1, const float* __restrict b0,
                                            const float* __restrict b1, float* __restrict ea,
                                            float* __restrict eb) {
  for (int x = 0; x < n; ++x) {  // [vectorised]
    const float a0 = capped_mean(l0[x], u0[x]), a1 = capped_mean(l1[x], u1[x]);
    ea[x] += rel_err2(a0, b1[x]) + rel_err2(a1, b0[x]);
    eb[x] += rel_err2(b0[x], b1[x]) + rel_err2(b1[x], b0[x]);
  }
}
// blend_beta along a row (its arithmetic, with gamma and slope as FilterParams gives them; the
// plain reference keeps blend_beta).
SHIFTSTACK_CLONES void beta_row(int n, float gamma, float slope, const float* __restrict ea,
                                const float* __restrict eb, float* __restrict beta) {
  for (int x = 0; x < n; ++x) {  // [vectorised]
    const float s = gamma * ea[x] + eb[x];
    const float q = 0.5f + slope * (gamma * ea[x] - eb[x]) / s;
    float b = s > 0.0f ? q : 0.0f;
    b = b > 0.0f ? b : 0.0f;  // NaN gives 0
    beta[x] = b < 1.0f ? b : 1.0f;
  }
}
// The blend's output along a row: A over all passes (its capped mean, or the LDR mean colour
// where no pass gave an estimate), moved by beta towards B (where B has weight).
SHIFTSTACK_CLONES void blend_row(int n, float E, const float* __restrict beta,
                                 const float* __restrict u0, const float* __restrict u1,
                                 const float* __restrict l0, const float* __restrict l1,
                                 const float* __restrict mean, const float* __restrict d,
                                 const float* __restrict b, float* __restrict out) {
  for (int x = 0; x < n; ++x) {  // [vectorised]
    const float u = u0[x] + u1[x];
    const float a = capped_mean(l0[x] + l1[x], u), m = to_ldr(mean[x], E);
    const float av = u > 0.0f ? a : m;
    const float bv = d[x] > 0.0f ? b[x] : av;
    out[x] = av + beta[x] * (bv - av);
  }
}
// e0, ep = 0 where either half has no weight.
SHIFTSTACK_CLONES void mask_rows(int n, const float* __restrict w0, const float* __restrict w1,
                                 float* __restrict e0, float* __restrict ep) {
  for (int x = 0; x < n; ++x) {  // [vectorised]
    const bool ok = w0[x] > 0.0f;
    const bool ok1 = w1[x] > 0.0f;
    e0[x] = ok ? (ok1 ? e0[x] : 0.0f) : 0.0f;
    ep[x] = ok ? (ok1 ? ep[x] : 0.0f) : 0.0f;
  }
}
// B's LDR value along a row: the mean blended towards the plane by t (the mean itself where t is
// 0), 0 where w is 0.
SHIFTSTACK_CLONES void blend_fits_row(int n, float E, const float* __restrict m,
                                      const float* __restrict r0, const float* __restrict r1,
                                      const float* __restrict t, const float* __restrict w,
                                      float* __restrict o) {
  for (int x = 0; x < n; ++x) {  // [vectorised]
    const float r = t[x] > 0.0f ? r0[x] + t[x] * (r1[x] - r0[x]) : r0[x];
    const float v = to_ldr(m[x] - r, E);
    o[x] = w[x] > 0.0f ? v : 0.0f;
  }
}

// plane_coefficients along a row of moment planes (float in, double inside, float out),
// branch-free so it vectorises: where det(M) is under the bound (or m0 is 0), k = (1 / m0, 0, 0).
SHIFTSTACK_CLONES void plane_row(int n, const float* __restrict m0, const float* __restrict m1,
                                 const float* __restrict m2, const float* __restrict m3,
                                 const float* __restrict m4, const float* __restrict m5,
                                 float* __restrict k0, float* __restrict k1, float* __restrict k2) {
  for (int x = 0; x < n; ++x) {  // [vectorised]
    const double a0 = m0[x], a1 = m1[x], a2 = m2[x], a3 = m3[x], a4 = m4[x], a5 = m5[x];
    const double c00 = a3 * a5 - a4 * a4, c01 = a4 * a2 - a1 * a5, c02 = a1 * a4 - a3 * a2;
    const double det = a0 * c00 + a1 * c01 + a2 * c02;
    const bool ok = det > 1e-3 * a0 * a3 * a5;
    const double inv = 1.0 / (ok ? det : 1.0), mean = 1.0 / (a0 > 0.0 ? a0 : 1.0);
    k0[x] = float(ok ? c00 * inv : mean);
    k1[x] = float(ok ? c01 * inv : 0.0);
    k2[x] = float(ok ? c02 * inv : 0.0);
  }
}
// One channel's weighted mean (n0 / m0) and plane value (k . n) along a row; 0 where m0 is 0.
SHIFTSTACK_CLONES void fit_row(int n, const float* __restrict m0, const float* __restrict k0,
                               const float* __restrict k1, const float* __restrict k2,
                               const float* __restrict n0, const float* __restrict nx,
                               const float* __restrict ny, float* __restrict mean,
                               float* __restrict plane) {
  for (int x = 0; x < n; ++x) {  // [vectorised]
    const bool ok = m0[x] > 0.0f;
    mean[x] = ok ? n0[x] / (ok ? m0[x] : 1.0f) : 0.0f;
    plane[x] = ok ? k0[x] * n0[x] + k1[x] * nx[x] + k2[x] * ny[x] : 0.0f;
  }
}

// flag[(y - o.y0) * o.width() + (x - o.x0)] = 1 for every pixel of o whose window (radius R,
// clipped to the image) is one finite colour in every pass (group_constant's test for that
// window), else 0: per pixel of the grown region whether the passes agree, then runs of equal
// agreeing pixels along the rows and down the columns.
void one_colour_windows(const std::vector<PassView>& passes, const Region& image, const Region& o,
                        int R, unsigned char* flag) {
  const Region g = o.expand(R).intersect(image);
  const int gw = g.width(), gh = g.height(), n = o.width();
  const Channel ch[3] = {Channel::R, Channel::G, Channel::B};
  std::vector<const float*> v0(size_t(gh) * 3);  // pass 0's colour rows over g
  std::vector<unsigned char> agree(size_t(gw) * gh), hc(size_t(gw) * gh);
  for (int y = g.y0; y < g.y1; ++y) {
    unsigned char* a = agree.data() + size_t(y - g.y0) * gw;
    std::fill_n(a, gw, 1);
    for (int c = 0; c < 3; ++c) {
      const float* r0 = passes[0].row(ch[c], y) - passes[0].x_origin + g.x0;
      v0[size_t(y - g.y0) * 3 + c] = r0;
      for (int x = 0; x < gw; ++x) a[x] &= std::isfinite(r0[x]) ? 1 : 0;
      for (size_t j = 1; j < passes.size(); ++j) {
        const float* rj = passes[j].row(ch[c], y) - passes[j].x_origin + g.x0;
        for (int x = 0; x < gw; ++x) a[x] &= rj[x] == r0[x] ? 1 : 0;
      }
    }
  }
  // Noisy passes seldom agree anywhere: then no window is one colour.
  if (std::find(agree.begin(), agree.end(), 1) == agree.end()) {
    std::fill_n(flag, size_t(n) * o.height(), 0);
    return;
  }
  auto same = [&](int xa, int ya, int xb, int yb) {  // pass 0's colours at two pixels of g
    for (int c = 0; c < 3; ++c)
      if (v0[size_t(ya - g.y0) * 3 + c][xa - g.x0] != v0[size_t(yb - g.y0) * 3 + c][xb - g.x0])
        return false;
    return true;
  };
  // Along each row: hc = the pixel agrees and so does every pixel within R of it in the row, with
  // its colour (runs of such pixels from the left and from the right).
  std::vector<int> left(static_cast<size_t>(gw)), right(static_cast<size_t>(gw));
  for (int y = g.y0; y < g.y1; ++y) {
    const unsigned char* a = agree.data() + size_t(y - g.y0) * gw;
    for (int x = 0; x < gw; ++x)
      left[size_t(x)] =
          a[x] ? (x > 0 && a[x - 1] && same(g.x0 + x, y, g.x0 + x - 1, y) ? left[size_t(x - 1)] + 1
                                                                          : 1)
               : 0;
    for (int x = gw - 1; x >= 0; --x)
      right[size_t(x)] = a[x] ? (x + 1 < gw && a[x + 1] && same(g.x0 + x, y, g.x0 + x + 1, y)
                                     ? right[size_t(x + 1)] + 1
                                     : 1)
                              : 0;
    unsigned char* h = hc.data() + size_t(y - g.y0) * gw;
    for (int x = 0; x < gw; ++x) {
      const int ix = g.x0 + x;
      const int need_l = ix - std::max(image.x0, ix - R) + 1,
                need_r = std::min(image.x1 - 1, ix + R) - ix + 1;
      h[x] = left[size_t(x)] >= need_l && right[size_t(x)] >= need_r;
    }
  }
  if (std::find(hc.begin(), hc.end(), 1) == hc.end()) {
    std::fill_n(flag, size_t(n) * o.height(), 0);
    return;
  }
  // Down each column of o: the same over the rows' hc.
  std::vector<int> up(static_cast<size_t>(gh)), down(static_cast<size_t>(gh));
  for (int x = o.x0; x < o.x1; ++x) {
    const int gx = x - g.x0;
    auto hcv = [&](int gy) { return hc[size_t(gy) * gw + size_t(gx)] != 0; };
    for (int gy = 0; gy < gh; ++gy)
      up[size_t(gy)] = hcv(gy) ? (gy > 0 && hcv(gy - 1) && same(x, g.y0 + gy, x, g.y0 + gy - 1)
                                      ? up[size_t(gy - 1)] + 1
                                      : 1)
                               : 0;
    for (int gy = gh - 1; gy >= 0; --gy)
      down[size_t(gy)] = hcv(gy)
                             ? (gy + 1 < gh && hcv(gy + 1) && same(x, g.y0 + gy, x, g.y0 + gy + 1)
                                    ? down[size_t(gy + 1)] + 1
                                    : 1)
                             : 0;
    for (int y = o.y0; y < o.y1; ++y) {
      const int gy = y - g.y0;
      const int need_u = y - std::max(image.y0, y - R) + 1,
                need_d = std::min(image.y1 - 1, y + R) - y + 1;
      flag[size_t(y - o.y0) * n + size_t(x - o.x0)] =
          up[size_t(gy)] >= need_u && down[size_t(gy)] >= need_d;
    }
  }
}

// A plane of one float per pixel of a region, `stride` floats per row, data at its first pixel:
// where the kernels write the output's weight on the pixel's own samples (select_tile's SURE).
struct SelfPlane {
  float* data = nullptr;
  size_t stride = 0;
  explicit operator bool() const { return data != nullptr; }
  float* row(int y_rel) const { return data + size_t(y_rel) * stride; }
  SelfPlane shifted(int dx, int dy) const {
    return SelfPlane{data ? data + size_t(dy) * stride + size_t(dx) : nullptr, stride};
  }
};

// A pass's weight on the centre pixel's own sample over all its weights (den), times the pass's
// fold weight pw, added to s: wc the centre offset's weights, ws its spatial term (constant
// shifts) or, with per-pixel shifts (kS 1 linear, 2 Gaussian), the term of the shift (sx, sy).
SHIFTSTACK_CLONES void self_row(int kS, int n, float pw, const float* __restrict wc, float ws,
                                const float* __restrict sx, const float* __restrict sy,
                                float inv_2s2, const float* __restrict den, float* __restrict s) {
  for (int x = 0; x < n; ++x) {
    float g = ws;
    if (kS != 0) {
      const float d2 = sx[x] * sx[x] + sy[x] * sy[x];
      g = exp_neg(clamp_arg((kS == 1 ? std::sqrt(d2) : d2) * inv_2s2));
    }
    const float d = den[x];
    s[x] += d > 0.0f ? pw * (wc[x] * g / d) : 0.0f;
  }
}

// Candidate A (the passes filtered with the adaptive weights) over out.region: their LDR mean
// into out, or with `sums` the per-half sums into it (out.rgb unused); with `self`, each
// pixel's weight on its own samples (as the fold weighs the passes) into it.
TileWork adaptive_core(const FilterParams& p, const std::vector<PassView>& passes, Features f,
                       const Region& image, const TileOut& out, const HalfSums* sums,
                       SelfPlane self = {}) {
  const Region o = out.region;
  TileWork work;
  if (o.empty()) return work;
  const int R = p.radius, F = p.patch, K = int(passes.size());
  {
    // Large radii: halves of the region, so the weights of every offset stay within
    // kMaxWeightBytes (results do not depend on the split: no value depends on the tile).
    // (and the passes' estimates, which the median cap needs all of before the fold)
    const size_t D = size_t(2 * R + 1),
                 per_pixel = D * D + (p.fold_cap == FoldCap::Median ? 3 * size_t(K) : 0);
    if (per_pixel * size_t(o.area()) * sizeof(float) > kMaxWeightBytes && o.area() > 1) {
      TileOut a = out, b = out;
      if (o.width() >= o.height()) {
        const int xm = o.x0 + o.width() / 2;
        a.region.x1 = xm;
        b.region.x0 = xm;
        for (int c = 0; c < 3; ++c) b.rgb[c] = out.rgb[c] + (xm - o.x0);
      } else {
        const int ym = o.y0 + o.height() / 2;
        a.region.y1 = ym;
        b.region.y0 = ym;
        for (int c = 0; c < 3; ++c) b.rgb[c] = out.rgb[c] + size_t(ym - o.y0) * out.stride;
      }
      HalfSums sa, sb;
      if (sums) {
        sa = sums->part(a.region);
        sb = sums->part(b.region);
      }
      const TileWork wa = adaptive_core(p, passes, f, image, a, sums ? &sa : nullptr, self);
      const TileWork wb = adaptive_core(p, passes, f, image, b, sums ? &sb : nullptr,
                                        self.shifted(b.region.x0 - o.x0, b.region.y0 - o.y0));
      work.terms = {wa.terms.albedo || wb.terms.albedo, wa.terms.normal || wb.terms.normal,
                    wa.terms.depth || wb.terms.depth};
      work.constant_colour = wa.constant_colour && wb.constant_colour;
      return work;
    }
  }
  const ScopedFpMode ieee(ScopedFpMode::Ieee);
  if (passes.size() < 2) throw Error("filter", "adaptive weights need at least 2 passes");
  const Region win = o.expand(R).intersect(image);
  // the depth fit of the variances reads the passes' depth beyond `win` (the statistics' window):
  // whether it is made cannot depend on the shortcut below, which looks at `win` alone
  const bool depth_fit = f.depth;
  if (p.shortcuts) {
    if (f.albedo && group_constant(passes, win, ChannelGroup::Albedo, false)) f.albedo = false;
    if (f.normal && group_constant(passes, win, ChannelGroup::Normal, false)) f.normal = false;
    if (f.depth && group_constant(passes, win, ChannelGroup::Depth, false)) f.depth = false;
  }
  work.terms = f;
  if (p.shortcuts && group_constant(passes, win, ChannelGroup::Color, true)) {
    work.constant_colour = true;
    if (self)  // the output is every sample's value: its weight on its own is immaterial
      for (int y = 0; y < o.height(); ++y) std::fill_n(self.row(y), o.width(), 1.0f);
    if (sums) {  // every pass's estimate is this value
      for (int y = o.y0; y < o.y1; ++y)
        for (int x = o.x0; x < o.x1; ++x) {
          const size_t i = sums->at(x, y);
          for (int c = 0; c < 3; ++c) {
            const float v = passes[0].at(channel_at(c), x, y);
            sums->ldr[0][c][i] = sums->ldr[1][c][i] = to_ldr(v, p.exposure);
            sums->mean[c][i] = v;
          }
          sums->used[0][i] = sums->used[1][i] = 1.0f;
        }
      return work;
    }
    copy_colour(passes[0], out);  // every sample is this value: so is every weighted mean
    for (int c = 0; c < 3; ++c)
      for (int y = o.y0; y < o.y1; ++y)
        for (int x = 0; x < o.width(); ++x) out.row(c, y)[x] = to_ldr(out.row(c, y)[x], p.exposure);
    work.constant_colour = true;
    return work;
  }

  // Statistics: raw over the window grown by patch + 1, smoothed variance over it grown by patch.
  const CellGroups groups = cell_groups_of(passes);  // the stats' pooling and the fold's weights
  Stats st;
  const bool detail = first_round_detail_on(groups, K);
  st.reset(o.expand(R + F + 1 + (detail ? kDetailRadius : 0)).intersect(image), f);
  compute_stats(passes, groups, p.exposure, depth_fit, st);
  if (detail)
    first_round_detail(passes, p.exposure, o.expand(R + F + 1).intersect(image), image, depth_fit,
                       st);
  std::vector<float> sv[3];
  smooth_variance(st, o.expand(R + F).intersect(image), image, sv);
  std::vector<float> lit;  // the bright structures over the window (bright_match_on)
  const bool bright =
      bright_match_on(K) &&
      bright_structures(passes, p.exposure, o.expand(R).intersect(image), image, st, lit);

  // Per centre pixel: feature denominators k_f^2 max(tau, V_p, |grad_p|^2).
  const int n = o.width(), h = o.height();
  const size_t tn = size_t(n) * h;
  const float kf2 = p.k_feature * p.k_feature, kc2 = p.k_colour * p.k_colour;
  Scratch<float> fden[3];
  const bool on[3] = {f.albedo, f.normal, f.depth};
  {
    // the columns whose horizontal neighbours are both inside the image: row loops; the others
    // (at the image's left and right edges) one by one with gradient2
    const int xi0 = std::max(o.x0, image.x0 + 1), xi1 = std::min(o.x1, image.x1 - 1);
    std::vector<double> g2(size_t(n), 0.0);
    for (int g = 0; g < 3; ++g) {
      if (!on[g]) continue;
      fden[g].resize(tn);
      const int c0 = group_first(g), c1 = group_end(g);
      for (int y = o.y0; y < o.y1; ++y) {
        const int ya = std::max(image.y0, y - 1), yb = std::min(image.y1 - 1, y + 1);
        const bool up = (ya < y), down = (yb > y);  // rows above, below inside the image
        std::fill(g2.begin(), g2.end(), 0.0);
        for (int c = c0; c < c1; ++c) {
          const float* fm = st.fm[c].data();
          if (xi0 < xi1)
            gradient_row(xi1 - xi0, fm + st.idx(xi0 - 1, y), fm + st.idx(xi0, y),
                         fm + st.idx(xi0 + 1, y), fm + st.idx(xi0, ya), fm + st.idx(xi0, yb), up,
                         down, image.height() > 1, g2.data() + (xi0 - o.x0));
          for (int x = o.x0; x < o.x1; ++x)
            if (x < xi0 || x >= xi1)
              g2[size_t(x - o.x0)] += gradient2(
                  [&](int xx, int yy) { return double(st.fm[c][st.idx(xx, yy)]); }, x, y, image);
        }
        const size_t i = st.idx(o.x0, y);
        denominator_row(n, p.tau, double(kf2), g == 2 ? st.fm[6].data() + i : nullptr,
                        st.fv[g].data() + i, g2.data(), fden[g].data() + size_t(y - o.y0) * n);
      }
    }
  }

  // The normals' slopes at the centres (normal_slopes), 0 where not gated in; a row whose
  // slopes are all 0 takes the plain term (the same values: p + 0 dx + 0 dy is p).
  Scratch<float> nslope[6];      // sx of NX, NY, NZ, then sy
  std::vector<char> row_sloped;  // per tile row: some slope not 0 (empty: no slopes)
  if (slopes_on(p, f, passes)) {
    row_sloped.assign(size_t(h), 0);
    for (auto& pl : nslope) pl.resize(tn);
    for (int y = o.y0; y < o.y1; ++y)
      for (int x = o.x0; x < o.x1; ++x) {
        const size_t ti = size_t(y - o.y0) * n + size_t(x - o.x0);
        const bool gate = slopes_gate(passes, x, y);
        for (int c = 0; c < 3; ++c) {
          float sx = 0.0f, sy = 0.0f;
          if (gate)
            wide_slopes([&](int xx, int yy) { return st.fm[3 + c][st.idx(xx, yy)]; }, x, y, image,
                        &sx, &sy);
          nslope[c][ti] = sx;
          nslope[3 + c][ti] = sy;
          row_sloped[size_t(y - o.y0)] |= sx != 0.0f || sy != 0.0f;
        }
      }
  }

  // Spatial terms: per (pass, offset) for constant shifts; per-pixel shifts over the window.
  const detail::ShiftPlanes planes(passes, win);
  const bool per_pixel = planes.per_pixel;
  const int D = 2 * R + 1;
  std::vector<float> wg(size_t(K) * D * D, 1.0f);
  if (!per_pixel) {
    for (int j = 0; j < K; ++j)
      for (int dy = -R; dy <= R; ++dy)
        for (int dx = -R; dx <= R; ++dx)
          wg[(size_t(j) * D + (dy + R)) * D + (dx + R)] = float(spatial_weight(
              p, dx + double(passes[j].shift.constant.x), dy + double(passes[j].shift.constant.y)));
  }
  const double sg = p.sigma_value();
  const float inv_2s2 = float(1.0 / (2.0 * sg * sg));
  const int kS = !per_pixel ? 0 : (p.spatial == Spatial::Linear ? 1 : 2);

  // Noise of each neighbour against the centre's: raw variance sums (every pixel of the window)
  // and the smoothed sum at each centre; a neighbour weighs vbar_p / (vbar_p + k_var v_q).
  Scratch<float> vraw(st.cnt.size()), vbar(tn);
  for (size_t i = 0; i < vraw.size(); ++i) {
    const float a = st.v[0][i], b = st.v[1][i], c = st.v[2][i];
    vraw[i] = a >= 0.0f && b >= 0.0f && c >= 0.0f ? a + b + c : -1.0f;
  }
  for (int y = o.y0; y < o.y1; ++y)
    for (int x = o.x0; x < o.x1; ++x) {
      const size_t i = st.idx(x, y);
      const float a = sv[0][i], b = sv[1][i], c = sv[2][i];
      vbar[size_t(y - o.y0) * n + (x - o.x0)] =
          a >= 0.0f && b >= 0.0f && c >= 0.0f ? a + b + c : -1.0f;
    }
  const float kvar = p.k_var;

  // Centre means over the tile, contiguous rows.
  // (8 floats more: accumulate_taps reads whole groups of 8 columns, past the last row's end)
  Scratch<float> mp(3 * tn + 8);
  for (int c = 0; c < 3; ++c)
    for (int y = o.y0; y < o.y1; ++y)
      std::copy_n(st.m[c].data() + st.idx(o.x0, y), n, mp.data() + c * tn + size_t(y - o.y0) * n);

  // Distance maps over the tile grown by the patch (not clipped: outside the image they are 0).
  const Region pr = o.expand(F);
  const int pw = pr.width(), ph = pr.height();
  // Scratch: not zero-filled; what is not written below is filled where it is read.
  Scratch<float> dmap(size_t(pw) * ph), vmap(size_t(pw) * ph), hd(size_t(n) * ph),
      hv(size_t(n) * ph), wall(size_t(D) * D * tn + 8), wscratch(size_t(5) * n);
  // A. one weight per pixel pair and offset, shared by every pass
  for (int dy = -R; dy <= R; ++dy)
    for (int dx = -R; dx <= R; ++dx) {
      // 1. colour distance of each pixel pair (x, x + offset) over the grown tile (written
      // whole, but for pairs with a pixel outside the image: 0 there)
      for (int y = pr.y0; y < pr.y1; ++y) {
        float* drow = dmap.data() + size_t(y - pr.y0) * pw;
        float* vrow = vmap.data() + size_t(y - pr.y0) * pw;
        int xa = std::max({pr.x0, image.x0, image.x0 - dx}),
            xb = std::min({pr.x1, image.x1, image.x1 - dx});
        if (y < image.y0 || y >= image.y1 || y + dy < image.y0 || y + dy >= image.y1)
          xa = xb = pr.x1;  // the whole row outside the image: 0
        xa = std::min(xa, pr.x1);
        xb = std::max(xa, xb);
        // 0 where a pixel of the pair is outside the image
        std::fill(drow, drow + (xa - pr.x0), 0.0f);
        std::fill(vrow, vrow + (xa - pr.x0), 0.0f);
        std::fill(drow + (xb - pr.x0), drow + pw, 0.0f);
        std::fill(vrow + (xb - pr.x0), vrow + pw, 0.0f);
        if (xa >= xb) continue;
        const size_t ip = st.idx(xa, y), iq = st.idx(xa + dx, y + dy);
        colour_distance_row(xb - xa, st.cnt.data() + ip, st.cnt.data() + iq, st.t[0].data() + ip,
                            st.t[1].data() + ip, st.t[2].data() + ip, st.t[0].data() + iq,
                            st.t[1].data() + iq, st.t[2].data() + iq, sv[0].data() + ip,
                            sv[1].data() + ip, sv[2].data() + ip, sv[0].data() + iq,
                            sv[1].data() + iq, sv[2].data() + iq, kc2, drow + (xa - pr.x0),
                            vrow + (xa - pr.x0));
      }
      // 2. box over the patch: horizontal, then vertical (the same order for every pixel)
      for (int yy = 0; yy < ph; ++yy)
        box_row(n, 2 * F + 1, dmap.data() + size_t(yy) * pw, vmap.data() + size_t(yy) * pw,
                hd.data() + size_t(yy) * n, hv.data() + size_t(yy) * n);
      // 3. one weight per pixel pair
      float* wrow = wall.data() + size_t((dy + R) * D + (dx + R)) * tn;
      for (int y = o.y0; y < o.y1; ++y) {
        // only pixel pairs inside the image; in rows whose neighbours are inside the image, 0
        // for the pairs whose neighbour is not (B's accumulate_taps reads them, times a sample
        // of 0 beside the image; nothing reads the rows whose neighbours are all outside)
        float* w = wrow + size_t(y - o.y0) * n;
        const int xa = std::max(o.x0, image.x0 - dx), xb = std::min(o.x1, image.x1 - dx);
        if (y + dy < image.y0 || y + dy >= image.y1) continue;
        if (xa >= xb) {
          std::fill_n(w, n, 0.0f);
          continue;
        }
        std::fill(w, w + (xa - o.x0), 0.0f);
        std::fill(w + (xb - o.x0), w + n, 0.0f);
        const int lx = xa - o.x0, ly = y - o.y0;
        const size_t ip = st.idx(xa, y), iq = st.idx(xa + dx, y + dy);
        const size_t ti = size_t(ly) * n + lx;
        WeightRow r;
        r.hd = hd.data() + size_t(ly) * n + lx;
        r.hv = hv.data() + size_t(ly) * n + lx;
        r.hstride = size_t(n);
        r.taps = 2 * F + 1;
        for (int g = 0; g < 3; ++g) {
          r.on[g] = on[g];
          if (!on[g]) continue;
          r.fvp[g] = st.fv[g].data() + ip;
          r.fvq[g] = st.fv[g].data() + iq;
          r.fden[g] = fden[g].data() + ti;
        }
        for (int c = 0; c < kNumFeat; ++c)
          if (!st.fm[c].empty()) {
            r.fp[c] = st.fm[c].data() + ip;
            r.fq[c] = st.fm[c].data() + iq;
          }
        if (on[1] && !row_sloped.empty() && row_sloped[size_t(ly)]) {
          for (int c = 0; c < 3; ++c) {
            r.nsx[c] = nslope[c].data() + ti;
            r.nsy[c] = nslope[3 + c].data() + ti;
          }
          r.odx = float(dx);
          r.ody = float(dy);
        }
        r.cntq = st.cnt.data() + iq;
        r.vbar = vbar.data() + ti;
        r.vrawq = vraw.data() + iq;
        r.kvar = kvar;
        if (bright) {
          r.dc = dmap.data() + size_t(y - pr.y0) * pw + size_t(xa - pr.x0);
          r.litp = lit.data() + ip;
          r.litq = lit.data() + iq;
        }
        weights_row(xb - xa, r, wscratch.data(), w + lx);
      }
    }
  // B. each pass filtered with those weights and the spatial term of where it sampled each
  // neighbour, capped (filter.h: FoldCap), and the passes' capped values summed (per half); the
  // readers clamp the mean to 1. Every estimate is tone-mapped at once (the cap at 1, as the
  // paper folds its filtered passes); the median cap also keeps them all (exposure applied,
  // negative and NaN values as 0, a missing one as -1) and their largest, and sums again, in the
  // same pass order, the pixels and channels where one exceeds 1 (elsewhere the cap changes
  // nothing).
  const float E = p.exposure;
  const bool median = p.fold_cap == FoldCap::Median;
  Acc acc;
  // accumulate_taps where the shifts are constant and every sample the window reads is finite.
  // It takes whole groups of 8 columns (nb: the last group's extra sums are thrown away; mp and
  // wall have 8 floats to spare past the last row for them). A tile whose window (so widened)
  // reaches past the image's left or right edge reads each pass's rows through copies with 0
  // beside the image (padw floats per row: a row per channel and offset row), where the weights
  // are 0 (step A.3): w 0 times that 0 adds +0 to sums that are never -0, the same bits as
  // leaving the pair out as accumulate_pass does, given finite means (checked).
  bool blocked = kS == 0;
  for (int y = win.y0; y < win.y1 && blocked; ++y)
    for (int x = win.x0; x < win.x1; ++x) blocked = blocked && st.cnt[st.idx(x, y)] == float(K);
  const int nb = (n + 7) / 8 * 8;
  const bool padded = blocked && (o.x0 - R < image.x0 || o.x0 + nb + R > image.x1);
  for (size_t i = 0; padded && blocked && i < 3 * tn; ++i)
    blocked = blocked && (mp[i] - mp[i]) == 0.0f;
  const int padw = nb + 2 * R;
  Scratch<float> pad(padded && blocked ? size_t(3) * D * padw : 0);
  std::vector<Tap> taps;
  taps.reserve(size_t(D) * D);
  const size_t halves = sums ? 2 : 1;  // per half of the passes, or all in one sum
  std::vector<float> ldr_all(halves * 3 * tn, 0.0f), used_all(halves * tn, 0.0f);
  Scratch<float> est(median ? size_t(K) * 3 * tn : 0), own(median ? 0 : 3 * tn);  // fold_pass
  std::vector<float> top(median ? 3 * tn : 0, 0.0f);
  std::vector<float> selfsum(self ? tn : 0, 0.0f);  // sum over the passes of pw times self_row's
  // Row by row, and each pass's sums over a row before the next pass's (the offsets in the same
  // order for every pixel and the passes folded in the same order, so the same values as pass by
  // pass over the whole tile): the row's weights for every offset (D^2 rows of n floats) stay in
  // the L1 or L2 cache across the passes, and a pass's sums in registers (accumulate_taps) or L1
  // (accumulate_pass, offset by offset) across the offsets.
  // The plane fit (FilterParams::plane; not with per-pixel shifts): its shifts per row, the same
  // for every pass.
  const bool plane = p.plane > 0.0f && kS == 0 && K >= 2;
  PlaneRows pl;
  for (int y = o.y0; y < o.y1; ++y) {
    const size_t row = size_t(y - o.y0) * n;
    if (plane) plane_gate(p.plane, passes, R, image, o, y, wall.data(), tn, row, st, mp.data(), pl);
    for (int j = 0; j < K; ++j) {
      const PassView& v = passes[j];
      float* ldr = ldr_all.data() + (sums ? size_t(j & 1) * 3 * tn : 0) + row;
      float* used = used_all.data() + (sums ? size_t(j & 1) * tn : 0) + row;
      if (blocked) {
        acc.resize(size_t(nb));  // accumulate_taps writes the sums whole
        taps.clear();
        for (int dy = -R; dy <= R; ++dy) {
          const int yq = y + dy;
          if (yq < image.y0 || yq >= image.y1) continue;
          const float* rgb[3];
          int at = o.x0 - v.x_origin;  // where column 0's offset-0 sample is in rgb
          for (int c = 0; c < 3; ++c) rgb[c] = v.row(channel_at(c), yq);
          if (padded) {  // columns o.x0 - R .. o.x0 + nb + R of the row, 0 outside the image
            const int x0 = o.x0 - R, xi0 = std::max(image.x0, x0),
                      xi1 = std::min(image.x1, o.x0 + nb + R);
            for (int c = 0; c < 3; ++c) {
              float* d = pad.data() + (size_t(c) * D + size_t(dy + R)) * padw;
              std::fill(d, d + (xi0 - x0), 0.0f);
              std::copy(rgb[c] + (xi0 - v.x_origin), rgb[c] + (xi1 - v.x_origin), d + (xi0 - x0));
              std::fill(d + (xi1 - x0), d + padw, 0.0f);
              rgb[c] = d;
            }
            at = R;
          }
          for (int dx = -R; dx <= R; ++dx)
            taps.push_back(Tap{wall.data() + size_t((dy + R) * D + (dx + R)) * tn + row,
                               rgb[0] + (at + dx), rgb[1] + (at + dx), rgb[2] + (at + dx),
                               wg[(size_t(j) * D + (dy + R)) * D + (dx + R)]});
        }
        accumulate_taps(nb, int(taps.size()), taps.data(), mp.data() + row, mp.data() + tn + row,
                        mp.data() + 2 * tn + row, acc.nr.data(), acc.ng.data(), acc.nb.data(),
                        acc.den.data());
      } else {
        acc.reset(size_t(n));
        for (int dy = -R; dy <= R; ++dy) {
          const int yq = y + dy;
          if (yq < image.y0 || yq >= image.y1) continue;
          for (int dx = -R; dx <= R; ++dx) {
            // the tile's columns [a, b) whose neighbours at this offset are inside the image
            const int a = std::max(o.x0, image.x0 - dx) - o.x0,
                      b = std::min(o.x1, image.x1 - dx) - o.x0;
            if (a >= b) continue;
            const float* wrow = wall.data() + size_t((dy + R) * D + (dx + R)) * tn;
            const size_t ti = row + size_t(a);
            const int off = o.x0 + a + dx - v.x_origin;
            const float* sxp = per_pixel ? planes.x(j, o.x0 + a + dx, yq) : nullptr;
            const float* syp = per_pixel ? planes.y(j, o.x0 + a + dx, yq) : nullptr;
            accumulate_pass(kS, b - a, wrow + ti, wg[(size_t(j) * D + (dy + R)) * D + (dx + R)],
                            float(dx), float(dy), sxp, syp, inv_2s2, mp.data() + ti,
                            mp.data() + tn + ti, mp.data() + 2 * tn + ti,
                            v.row(Channel::R, yq) + off, v.row(Channel::G, yq) + off,
                            v.row(Channel::B, yq) + off, acc.nr.data() + a, acc.ng.data() + a,
                            acc.nb.data() + a, acc.den.data() + a);
          }
        }
      }
      if (plane) plane_correct(n, pl, acc);
      if (self)
        self_row(kS, n, groups.weight_of(j), wall.data() + size_t(R * D + R) * tn + row,
                 wg[(size_t(j) * D + R) * D + R], per_pixel ? planes.x(j, o.x0, y) : nullptr,
                 per_pixel ? planes.y(j, o.x0, y) : nullptr, inv_2s2, acc.den.data(),
                 selfsum.data() + row);
      // the estimates: this pass's planes for the median cap, else planes reused by every pass
      float* e = (median ? est.data() + size_t(j) * 3 * tn : own.data()) + row;
      fold_pass(n, E, groups.weight_of(j), mp.data() + row, mp.data() + tn + row,
                mp.data() + 2 * tn + row, acc.nr.data(), acc.ng.data(), acc.nb.data(),
                acc.den.data(), used, ldr, ldr + tn, ldr + 2 * tn, e, e + tn, e + 2 * tn);
      if (median)
        for (int c = 0; c < 3; ++c)
          top_row(n, e + size_t(c) * tn, top.data() + size_t(c) * tn + row);
    }
  }
  if (median) {
    const bool alone = groups.some_alone();
    std::vector<float> v(static_cast<size_t>(K)), own(v.size(), INFINITY);
    // strata passes whose first hit differs from every other pass's, per pixel, formed where an
    // estimate is first found over the cap (kUnformed until then)
    const bool hits = groups.strata && K >= 2 && (f.depth || f.normal || f.albedo);
    constexpr unsigned char kUnformed = 2;
    std::vector<unsigned char> distinct(hits ? size_t(K) * tn : 0, kUnformed);
    auto uncapped = [&](int j, size_t i) {
      if (!hits) return false;
      unsigned char* d = distinct.data() + i * size_t(K);
      if (d[0] == kUnformed)
        distinct_first_hits(passes, f, o.x0 + int(i % size_t(n)), o.y0 + int(i / size_t(n)), d);
      return d[j] != 0;
    };
    for (size_t ci = 0; ci < 3 * tn; ++ci) {
      if (!(top[ci] > 1.0f)) continue;
      // what the samples of each pass alone in its cell reach (own_reach), for the caps that
      // rest on such passes; +inf (no bound) for the others
      if (alone) {
        const size_t i = ci % tn;
        own_reaches(groups, passes, channel_at(int(ci / tn)), o.x0 + int(i % size_t(n)),
                    o.y0 + int(i / size_t(n)), image, E, own.data());
      }
      // the cap from every pass's estimate (both halves get the same cap), summed in pass order
      int m = 0;
      for (int j = 0; j < K; ++j) {
        const float e = est[size_t(j) * 3 * tn + ci];
        if (e >= 0.0f) v[m++] = groups.first_round() ? std::min(e, own[size_t(j)]) : e;
      }
      float cap = groups.first_round() ? fold_cap_two(v.data(), m) : fold_cap_median(v.data(), m);
      if (groups.on()) cap = fold_cap_cells(groups, est.data() + ci, 3 * tn, own.data(), cap);
      for (size_t h = 0; h < halves; ++h) ldr_all[h * 3 * tn + ci] = 0.0f;
      for (int j = 0; j < K; ++j) {
        const float e = est[size_t(j) * 3 * tn + ci];
        if (e >= 0.0f)
          ldr_all[(sums ? size_t(j & 1) * 3 * tn : 0) + ci] +=
              groups.weight_of(j) * (e < cap || uncapped(j, ci % tn) ? e : cap);
      }
    }
  }
  // A pixel whose own window is one colour gets that colour exactly, as a tile whose window is
  // one colour does above: which pixels that shortcut covers depends on the tiles, and the
  // weighted mean of equal values can be an ulp off them, so without this the bits depended on
  // the band height (docs/RESULTS.md, "PNG previews without zlib"). Only where the first two
  // passes agree at the pixel is the window looked at.
  std::vector<unsigned char> one(tn, 0);
  one_colour_windows(passes, image, o, R, one.data());
  auto one_colour = [&](int x, int y) { return one[size_t(y - o.y0) * n + size_t(x - o.x0)] != 0; };
  if (self)  // per pixel the fold's mean of the passes' weights on their own sample
    for (int y = o.y0; y < o.y1; ++y)
      for (int x = 0; x < n; ++x) {
        const size_t i = size_t(y - o.y0) * n + x;
        self.row(y - o.y0)[x] =
            one_colour(o.x0 + x, y) || !(used_all[i] + (sums ? used_all[tn + i] : 0.0f) > 0.0f)
                ? 1.0f
                : selfsum[i] / (used_all[i] + (sums ? used_all[tn + i] : 0.0f));
      }
  if (sums) {
    for (int y = o.y0; y < o.y1; ++y)
      for (int x = 0; x < n; ++x) {
        const size_t i = size_t(y - o.y0) * n + x, d = sums->at(o.x0 + x, y);
        if (one_colour(o.x0 + x, y)) {
          for (int c = 0; c < 3; ++c) {
            const float v = passes[0].at(channel_at(c), o.x0 + x, y);
            sums->ldr[0][c][d] = sums->ldr[1][c][d] = to_ldr(v, p.exposure);
            sums->mean[c][d] = v;
          }
          sums->used[0][d] = sums->used[1][d] = 1.0f;
          continue;
        }
        for (int h = 0; h < 2; ++h) {
          for (int c = 0; c < 3; ++c) sums->ldr[h][c][d] = ldr_all[(size_t(h) * 3 + c) * tn + i];
          sums->used[h][d] = used_all[size_t(h) * tn + i];
        }
        for (int c = 0; c < 3; ++c) sums->mean[c][d] = mp[c * tn + i];
      }
    return work;
  }
  const float* ldr = ldr_all.data();
  const float* used = used_all.data();
  for (int y = o.y0; y < o.y1; ++y)
    for (int x = 0; x < n; ++x) {
      const size_t i = size_t(y - o.y0) * n + x;
      const bool one = one_colour(o.x0 + x, y);
      for (int c = 0; c < 3; ++c)
        out.row(c, y)[x] = one ? to_ldr(passes[0].at(channel_at(c), o.x0 + x, y), p.exposure)
                           : used[i] > 0.0f ? capped_mean(ldr[c * tn + i], used[i])
                                            : to_ldr(mp[c * tn + i], E);
    }
  return work;
}

// adaptive_tile at p.radius (filter.h: all but the wide window and the selection); self, where
// given, gets candidate A's weight on each pixel's own samples (B's blend left out of it).
TileWork adaptive_at_radius(const FilterParams& p, const std::vector<PassView>& passes, Features f,
                            const Region& image, const TileOut& out, SelfPlane self = {});

// The wide window's weight per pixel of `o` (wide_weight of noise_level); false if all are 0.
bool wide_weights(const FilterParams& p, const std::vector<PassView>& passes, const Region& image,
                  const Region& o, std::vector<float>& g) {
  g.resize(size_t(o.area()));
  noise_level(passes, p.exposure, image, o, g.data());
  bool any = false;
  for (float& v : g) {
    v = wide_weight(p, v);
    any = any || v > 0.0f;
  }
  return any;
}

}  // namespace

namespace {
// noise_level's per-pass sums along a row: n, sum and the samples (to_ldr) of each pass's finite
// colour (v: n floats per pass; the sample as 0 where not finite). Branch-free, so it vectorises.
SHIFTSTACK_CLONES void noise_sum_row(int n, const float* __restrict c, float exposure,
                                     float* __restrict v, float* __restrict ok,
                                     float* __restrict cnt, float* __restrict sum) {
  for (int x = 0; x < n; ++x) {  // [vectorised]
    const float s = c[x];
    const bool finite = (s - s) == 0.0f;
    v[x] = finite ? to_ldr(s, exposure) : 0.0f;
    ok[x] = finite ? 1.0f : 0.0f;
    cnt[x] += ok[x];
    sum[x] += v[x];
  }
}
// Adds the relative variance of the mean, ss / ((n - 1) n) / (m^2 + 0.01), where n >= 2 (r starts
// at +0 and the terms are >= 0, so adding +0 elsewhere leaves it as skipping does).
SHIFTSTACK_CLONES void noise_rel_row(int n, const float* __restrict ss, const float* __restrict cnt,
                                     const float* __restrict m, float* __restrict r) {
  for (int x = 0; x < n; ++x) {  // [vectorised]
    const float k = cnt[x];
    const float q = ss[x] / ((k - 1.0f) * k) / (m[x] * m[x] + 0.01f);
    r[x] += k >= 2.0f ? q : 0.0f;
  }
}
// The same from squared deviations within the strata cells: ss / (dof n) / (m^2 + 0.01), where
// dof >= 1.
SHIFTSTACK_CLONES void noise_rel_pooled_row(int n, const float* __restrict ss,
                                            const float* __restrict dof,
                                            const float* __restrict cnt, const float* __restrict m,
                                            float* __restrict r) {
  for (int x = 0; x < n; ++x) {  // [vectorised]
    const float q = ss[x] / (dof[x] * cnt[x]) / (m[x] * m[x] + 0.01f);
    r[x] += dof[x] >= 1.0f ? q : 0.0f;
  }
}
// The squared deviations of one pass's samples from the mean m, where finite.
SHIFTSTACK_CLONES void noise_dev_row(int n, const float* __restrict v, const float* __restrict ok,
                                     const float* __restrict m, float* __restrict ss) {
  for (int x = 0; x < n; ++x) {  // [vectorised]
    const float d = v[x] - m[x];
    ss[x] += ok[x] != 0.0f ? d * d : 0.0f;
  }
}
}  // namespace

void noise_level(const std::vector<PassView>& passes, float exposure, const Region& image,
                 const Region& region, float* level) {
  const int K = int(passes.size());
  constexpr int R = FilterParams::kNoiseRadius;
  const Region w = region.expand(R).intersect(image);
  if (region.empty()) return;
  const int ww = w.width();
  // per pixel of w (each pixel's sums over the passes in pass order), then summed over columns
  // and rows of 2R + 1 (inside the image)
  std::vector<float> rel(size_t(w.area()), 0.0f), col(size_t(w.area()), 0.0f);
  std::vector<float> v(size_t(K) * ww), ok(size_t(K) * ww), cnt(ww), sum(ww), m(ww), ss(ww);
  const CellGroups groups = cell_groups_of(passes);  // deviations from the cells' means
  std::vector<float> gsum(groups.on() ? ww : 0), gcnt(gsum.size()), gmean(gsum.size()),
      dof(gsum.size());
  for (int y = w.y0; y < w.y1; ++y) {
    float* r = rel.data() + size_t(y - w.y0) * ww;
    for (int c = 0; c < 3; ++c) {
      std::fill(cnt.begin(), cnt.end(), 0.0f);
      std::fill(sum.begin(), sum.end(), 0.0f);
      std::fill(ss.begin(), ss.end(), 0.0f);
      for (int j = 0; j < K; ++j)
        noise_sum_row(ww, passes[j].row(channel_at(c), y) + (w.x0 - passes[j].x_origin), exposure,
                      v.data() + size_t(j) * ww, ok.data() + size_t(j) * ww, cnt.data(),
                      sum.data());
      ratio_row(ww, sum.data(), cnt.data(), 0.0f, m.data());
      if (groups.on()) {
        // the samples as noise_sum_row left them (0 where not finite)
        auto row = [&](int j) { return v.data() + size_t(j) * ww; };
        cell_deviations(
            groups, ww, row, ok.data(),
            [&](int j, const float* mean) {
              noise_dev_row(ww, row(j), ok.data() + size_t(j) * ww, mean, ss.data());
            },
            gsum.data(), gcnt.data(), gmean.data(), dof.data());
        noise_rel_pooled_row(ww, ss.data(), dof.data(), cnt.data(), m.data(), r);
      } else {
        for (int j = 0; j < K; ++j)
          noise_dev_row(ww, v.data() + size_t(j) * ww, ok.data() + size_t(j) * ww, m.data(),
                        ss.data());
        noise_rel_row(ww, ss.data(), cnt.data(), m.data(), r);
      }
    }
  }
  // columns of 2R + 1 rows, then rows of 2R + 1 columns, each clipped to w (= the image near its
  // border)
  // (as row loops over the offsets in ascending order: each sum adds the same terms in the same
  // order as a loop over them, from 0, so the same bits, and they vectorise)
  const int rw = region.width();
  std::vector<float> s(size_t(rw), 0.0f);
  for (int y = region.y0; y < region.y1; ++y) {
    const int ya = std::max(w.y0, y - R), yb = std::min(w.y1, y + R + 1);
    float* c = col.data() + size_t(y - w.y0) * ww;  // 0 from the start
    for (int yy = ya; yy < yb; ++yy) add_row(ww, rel.data() + size_t(yy - w.y0) * ww, c);
    std::fill(s.begin(), s.end(), 0.0f);
    for (int d = -R; d <= R; ++d) {
      // region column x takes w's column x + d where that lies inside w
      const int xa = std::max(region.x0, w.x0 - d), xb = std::min(region.x1, w.x1 - d);
      if (xa < xb) add_row(xb - xa, c + (xa + d - w.x0), s.data() + (xa - region.x0));
    }
    float* out = level + size_t(y - region.y0) * rw;
    for (int x = region.x0; x < region.x1; ++x) {
      const int xa = std::max(w.x0, x - R), xb = std::min(w.x1, x + R + 1);
      out[x - region.x0] = s[size_t(x - region.x0)] / float((yb - ya) * (xb - xa));
    }
  }
}

namespace {
// adaptive_tile without the selection: at p.radius and the wide window; self as at_radius's,
// blended as the output is.
TileWork wide_tile(const FilterParams& p, const std::vector<PassView>& passes, Features f,
                   const Region& image, const TileOut& out, SelfPlane self) {
  const Region o = out.region;
  if (!p.wide() || o.empty()) return adaptive_at_radius(p, passes, f, image, out, self);
  std::vector<float> g;
  const bool any = wide_weights(p, passes, image, o, g);
  TileWork work = adaptive_at_radius(p, passes, f, image, out, self);
  if (!any) return work;
  const FilterParams pw = p.wide_window();
  std::vector<float> wide(3 * size_t(o.area())), wide_self;
  // The wide window over the smallest box around the pixels that take it, per band of rows of
  // the tile (a pixel's value does not depend on the region it is evaluated in).
  constexpr int kBandRows = 8;
  for (int y0 = o.y0; y0 < o.y1; y0 += kBandRows) {
    const int y1 = std::min(o.y1, y0 + kBandRows);
    Region box{o.x1, o.y1, o.x0, o.y0};  // empty until a pixel widens it
    for (int y = y0; y < y1; ++y)
      for (int x = o.x0; x < o.x1; ++x)
        if (g[size_t(y - o.y0) * o.width() + (x - o.x0)] > 0.0f) {
          box.x0 = std::min(box.x0, x);
          box.x1 = std::max(box.x1, x + 1);
          box.y0 = std::min(box.y0, y);
          box.y1 = std::max(box.y1, y + 1);
        }
    if (box.empty()) continue;
    TileOut tw;
    tw.region = box;
    tw.stride = size_t(box.width());
    for (int c = 0; c < 3; ++c) tw.rgb[c] = wide.data() + size_t(c) * box.area();
    if (self) wide_self.resize(size_t(box.area()));
    const TileWork ww = adaptive_at_radius(
        pw, passes, f, image, tw, self ? SelfPlane{wide_self.data(), tw.stride} : SelfPlane{});
    work.terms = {work.terms.albedo || ww.terms.albedo, work.terms.normal || ww.terms.normal,
                  work.terms.depth || ww.terms.depth};
    for (int y = box.y0; y < box.y1; ++y)
      for (int x = box.x0; x < box.x1; ++x) {
        const float gw = g[size_t(y - o.y0) * o.width() + (x - o.x0)];
        if (!(gw > 0.0f)) continue;
        for (int c = 0; c < 3; ++c) {
          float& v = out.row(c, y)[x - o.x0];
          v += gw * (tw.row(c, y)[x - box.x0] - v);
        }
        if (self) {
          float& v = self.row(y - o.y0)[x - o.x0];
          v += gw * (wide_self[size_t(y - box.y0) * tw.stride + size_t(x - box.x0)] - v);
        }
      }
  }
  return work;
}
}  // namespace

namespace {

// Per pixel of region g (row-major): the mean over the passes of each colour channel's LDR value
// (exposure applied, clamped to [0, 1]; finite samples only) and the variance of that mean, pooled
// within the strata cells (all passes one group where there are none; per cell the sum of squares
// about its mean, sum l^2 - (sum l)^2 / n, in double); 0 where unknown. The kernel and the
// reference share it.
SHIFTSTACK_CLONES void ldr_sum_row(int n, const float* __restrict r, float E,
                                   double* __restrict sum, double* __restrict sq,
                                   double* __restrict cnt) {
  for (int x = 0; x < n; ++x) {  // [vectorised]
    const float s = r[x];
    const bool ok = (s - s) == 0.0f;
    const float v = s * E;
    const double l = ok ? double(v > 0.0f ? (v < 1.0f ? v : 1.0f) : 0.0f) : 0.0;
    sum[x] += l;
    sq[x] += l * l;
    cnt[x] += ok ? 1.0 : 0.0;
  }
}
// A cell's sums (cs, cq: of the LDR samples and their squares, cn: their count) into the totals,
// and its squared deviations from its mean into within, its degrees of freedom into dof, where it
// has two samples or more.
SHIFTSTACK_CLONES void cell_noise_row(int n, const double* __restrict cs,
                                      const double* __restrict cq, const double* __restrict cn,
                                      double* __restrict sum, double* __restrict cnt,
                                      double* __restrict within, double* __restrict dof) {
  for (int x = 0; x < n; ++x) {  // [vectorised]
    const bool two = cn[x] >= 2.0;
    sum[x] += cs[x];
    cnt[x] += cn[x];
    within[x] += two ? cq[x] - cs[x] * cs[x] / cn[x] : 0.0;
    dof[x] += two ? cn[x] - 1.0 : 0.0;
  }
}
// ldr_noise's outputs along a row: the mean (0 where no sample) and the variance of the mean (0
// where no degree of freedom).
SHIFTSTACK_CLONES void noise_out_row(int n, const double* __restrict sum,
                                     const double* __restrict cnt, const double* __restrict within,
                                     const double* __restrict dof, float* __restrict mo,
                                     float* __restrict vo) {
  for (int x = 0; x < n; ++x) {  // [vectorised]
    mo[x] = cnt[x] > 0.0 ? float(sum[x] / cnt[x]) : 0.0f;
    vo[x] = dof[x] > 0.0 ? float(std::max(0.0, within[x]) / dof[x] / cnt[x]) : 0.0f;
  }
}

void ldr_noise(const std::vector<PassView>& passes, const CellGroups& groups, float exposure,
               const Region& g, float* const mean[3], float* const var[3]) {
  const NoiseCells nc = noise_cells_of(groups, passes);
  const int n = g.width();
  std::vector<double> planes(kNoiseRowScratch * size_t(n));
  double *sum = planes.data(), *cnt = sum + n, *within = cnt + n, *dof = within + n, *cs = dof + n,
         *cq = cs + n, *cn = cq + n;
  for (int y = g.y0; y < g.y1; ++y)
    for (int c = 0; c < 3; ++c) {
      std::fill(planes.begin(), planes.begin() + 4 * n, 0.0);
      for (const std::vector<int>& m : nc.cells) {
        std::fill(planes.begin() + 4 * n, planes.end(), 0.0);
        for (int j : m) {
          const PassView& v = passes[size_t(j)];
          ldr_sum_row(n, v.row(channel_at(c), y) + (g.x0 - v.x_origin), exposure, cs, cq, cn);
        }
        cell_noise_row(n, cs, cq, cn, sum, cnt, within, dof);
      }
      for (int j : nc.rest) {  // in the mean alone (cq: scratch here)
        const PassView& v = passes[size_t(j)];
        ldr_sum_row(n, v.row(channel_at(c), y) + (g.x0 - v.x_origin), exposure, sum, cq, cnt);
      }
      float* mo = mean[c] + size_t(y - g.y0) * n;
      float* vo = var[c] + size_t(y - g.y0) * n;
      noise_out_row(n, sum, cnt, within, dof, mo, vo);
    }
}

}  // namespace

rules::LdrNoise::LdrNoise(const std::vector<PassView>& passes, const CellGroups& groups,
                          float exposure, const Region& r)
    : planes(6 * size_t(r.area())) {
  const size_t n = size_t(r.area());
  float* m[3] = {planes.data(), planes.data() + n, planes.data() + 2 * n};
  float* v[3] = {planes.data() + 3 * n, planes.data() + 4 * n, planes.data() + 5 * n};
  ldr_noise(passes, groups, exposure, r, m, v);
  for (int c = 0; c < 3; ++c) {
    mean[c] = m[c];
    var[c] = v[c];
  }
}

namespace {

// The gate's variance where the cells do not measure the noise (gate_noise_of_mean): along a
// row, one pass's finite HDR samples into hs (its LDR sums: ldr_sum_row).
SHIFTSTACK_CLONES void hdr_sum_row(int n, const float* __restrict r, float* __restrict hs) {
  for (int x = 0; x < n; ++x) {  // [vectorised]
    const float a = r[x];
    hs[x] += (a - a) == 0.0f ? a : 0.0f;
  }
}
// The mean of the HDR values (0 where none), the LDR values' variance (-1 where under 2) and
// the count.
SHIFTSTACK_CLONES void detail_stats_row(int n, const float* __restrict hs,
                                        const double* __restrict sl, const double* __restrict ql,
                                        const double* __restrict cn, float* __restrict m,
                                        float* __restrict v, float* __restrict cnt) {
  for (int x = 0; x < n; ++x) {  // [vectorised]
    const double k = cn[x];
    cnt[x] = float(k);
    m[x] = k > 0.0 ? float(double(hs[x]) / k) : 0.0f;
    const double ss = ql[x] - sl[x] * sl[x] / (k > 0.0 ? k : 1.0);
    v[x] = k >= 2.0 ? float((ss > 0.0 ? ss : 0.0) / (k - 1.0)) : -1.0f;
  }
}
// out += v / n where v > 0 (a variance of the samples into one of their mean).
SHIFTSTACK_CLONES void var_over_count_row(int n, const float* __restrict v,
                                          const float* __restrict cnt, float* __restrict out) {
  for (int x = 0; x < n; ++x)  // [vectorised]
    out[x] += v[x] > 0.0f ? v[x] / cnt[x] : 0.0f;
}

// Whether strata cells measure the noise for the gate: at least half the cells and two of them
// (every cell where there are fewer) hold two passes. Fewer pairs measure too little of the
// pixel, with too few degrees of freedom (N = 4 after 3 passes, one pair of the two cells: the
// study scenes' previews 1.003-1.009x the error).
bool cells_measure_noise(const CellGroups& groups, const std::vector<PassView>& passes) {
  const NoiseCells nc = noise_cells_of(groups, passes);
  size_t two = 0;
  for (const std::vector<int>& m : nc.cells) two += m.size() >= 2;
  const size_t C = nc.cells.size(), least = std::min(C, std::max<size_t>(2, (C + 1) / 2));
  return two > 0 && two >= least;
}

// gate_noise_of_mean by the first round's detail rule: each channel's variance of the LDR
// samples over all passes after first_round_detail (on a Stats over g grown by its reach: m the
// passes' HDR mean, v that variance, t the count), over the count.
void detail_noise_of_mean(const std::vector<PassView>& passes, float exposure, const Region& image,
                          const Region& g, float* var) {
  Stats st;
  st.reset(g.expand(kDetailRadius).intersect(image), Features{false, false, false});
  const Region& w = st.win;
  const int ww = w.width(), gw = g.width();
  std::vector<double> acc(3 * size_t(ww));
  double *sl = acc.data(), *ql = sl + ww, *cn = ql + ww;
  std::vector<float> hs(static_cast<size_t>(ww));
  for (int c = 0; c < 3; ++c) {
    const Channel ch = channel_at(c);
    for (int y = w.y0; y < w.y1; ++y) {
      std::fill(acc.begin(), acc.end(), 0.0);
      std::fill(hs.begin(), hs.end(), 0.0f);
      for (const PassView& v : passes) {
        const float* r = v.row(ch, y) + (w.x0 - v.x_origin);
        ldr_sum_row(ww, r, exposure, sl, ql, cn);
        hdr_sum_row(ww, r, hs.data());
      }
      detail_stats_row(ww, hs.data(), sl, ql, cn, st.m[c].data() + st.idx(w.x0, y),
                       st.v[c].data() + st.idx(w.x0, y), st.t[c].data() + st.idx(w.x0, y));
    }
  }
  first_round_detail(passes, exposure, g, image, have_depth(passes), st);
  std::fill_n(var, size_t(g.area()), 0.0f);
  for (int y = g.y0; y < g.y1; ++y)
    for (int c = 0; c < 3; ++c)
      var_over_count_row(gw, st.v[c].data() + st.idx(g.x0, y), st.t[c].data() + st.idx(g.x0, y),
                         var + size_t(y - g.y0) * gw);
}
}  // namespace

bool detail::gate_noise_of_mean(const std::vector<PassView>& passes, float exposure,
                                const Region& image, const Region& g, float* var) {
  const CellGroups groups = cell_groups_of(passes);
  if (!groups.strata || passes.size() < 2 || g.empty()) return false;
  if (cells_measure_noise(groups, passes)) {
    const LdrNoise noise(passes, groups, exposure, g);
    const size_t n = size_t(g.area());
    for (size_t i = 0; i < n; ++i) var[i] = noise.var[0][i] + noise.var[1][i] + noise.var[2][i];
  } else {
    detail_noise_of_mean(passes, exposure, image, g, var);
  }
  return true;
}

namespace {

// Adds src[x] (as double) to s[x] and 1 to c[x] along a row (select_blocks' 3x3 sums).
SHIFTSTACK_CLONES void add_counted_row(int n, const float* __restrict src, double* __restrict s,
                                       double* __restrict c) {
  for (int x = 0; x < n; ++x) {  // [vectorised]
    s[x] += double(src[x]);
    c[x] += 1.0;
  }
}
SHIFTSTACK_CLONES void add_counted_row(int n, const double* __restrict src, double* __restrict s,
                                       double* __restrict c) {
  for (int x = 0; x < n; ++x) {  // [vectorised]
    s[x] += src[x];
    c[x] += 1.0;
  }
}

// select_blocks' SURE terms of a row for one channel: ((X - m)^2 + (2 s_X - 1) v) / (abar^2 +
// 0.01), abar the 3x3 mean of the default's output (sum ab over na pixels), for the default (a,
// sa) into ta and the feature-led candidate (f, sf) into tf.
SHIFTSTACK_CLONES void sure_row(int n, const double* __restrict v, const double* __restrict ab,
                                const double* __restrict na, const double* __restrict m,
                                const double* __restrict a, const double* __restrict sa,
                                const double* __restrict f, const double* __restrict sf,
                                double* __restrict ta, double* __restrict tf) {
  for (int x = 0; x < n; ++x) {  // [vectorised]
    const double b = ab[x] / na[x];
    const double nrm = b * b + 0.01, ea = a[x] - m[x], ef = f[x] - m[x];
    ta[x] = (ea * ea + (2.0 * sa[x] - 1.0) * v[x]) / nrm;
    tf[x] = (ef * ef + (2.0 * sf[x] - 1.0) * v[x]) / nrm;
  }
}

}  // namespace

// (filter.h)
double select_share(double r, float s) {
  if (!(s > 0.0f) || !(r == r)) return 0.0;
  const double b = FilterParams::kSelectBlend, lo = double(s) * (1.0 - b),
               hi = double(s) * (1.0 + b);
  if (r <= lo) return 1.0;
  if (r >= hi) return 0.0;
  return (hi - r) / (hi - lo);
}

namespace rules {
// select_blocks, write_blocks, select_region: see adaptive_rules.h
template <class T>
void select_blocks(const FilterParams& p, const Region& ob, const T* const a[3], const T* sa,
                   const T* const fo[3], const T* sf, const float* const mean[3],
                   const float* const var[3], std::vector<float>& use) {
  constexpr int BR = FilterParams::kSelectRows, BC = FilterParams::kSelectCols;
  const int w = ob.width(), across = (w + BC - 1) / BC;
  auto oi = [&](int x, int y) { return size_t(y - ob.y0) * w + size_t(x - ob.x0); };
  // row scratch: the 3x3 sums and counts, the row's inputs as double, the terms per channel
  std::vector<double> buf(size_t(w) * kSelectRowScratch);
  double *ab = buf.data(), *na = ab + w, *v = na + w, *m = v + w, *ar = m + w, *sar = ar + w,
         *fr = sar + w, *sfr = fr + w, *ta = sfr + w, *tf = ta + 3 * w;
  std::vector<double> da(static_cast<size_t>(across)), df(static_cast<size_t>(across));
  // The default as the restore stage will leave it (FilterParams::restore_sigma): each block's
  // mean excess of the passes' mean over it, shared in proportion to it, A (1 + k), k = mean
  // excess / max(mean level, kRestoreMinOut) over the block (the stage spreads it over 2 sigma
  // around instead), so that F is compared with what the default's pixels will be.
  std::vector<T> restored(p.restore_sigma > 0.0f ? 3 * size_t(ob.area()) : 0);
  std::vector<double> gain(static_cast<size_t>(across) * size_t((ob.height() + BR - 1) / BR), 1.0);
  const T* ad[3] = {a[0], a[1], a[2]};
  if (!restored.empty()) {
    for (int by = ob.y0; by < ob.y1; by += BR)
      for (int k = 0; k < across; ++k) {
        double ex = 0.0, lv = 0.0;
        int npx = 0;
        for (int y = by; y < std::min(ob.y1, by + BR); ++y)
          for (int x = ob.x0 + k * BC; x < std::min(ob.x1, ob.x0 + (k + 1) * BC); ++x, ++npx)
            for (int c = 0; c < 3; ++c) {
              const size_t i = oi(x, y);
              ex += double(restore_excess(mean[c][i], float(a[c][i])));
              lv += double(a[c][i]);
            }
        gain[size_t((by - ob.y0) / BR) * across + size_t(k)] =
            1.0 + (ex / npx) / std::max(lv / npx, double(FilterParams::kRestoreMinOut));
      }
    const size_t bn = size_t(ob.area());
    for (int c = 0; c < 3; ++c) {
      for (int y = ob.y0; y < ob.y1; ++y)
        for (int x = ob.x0; x < ob.x1; ++x) {
          const size_t i = oi(x, y);
          const double g = gain[size_t((y - ob.y0) / BR) * across + size_t((x - ob.x0) / BC)];
          restored[size_t(c) * bn + i] = T(std::min(1.0, double(a[c][i]) * g));
        }
      ad[c] = restored.data() + size_t(c) * bn;
    }
  }
  use.clear();
  for (int by = ob.y0; by < ob.y1; by += BR) {
    std::fill(da.begin(), da.end(), 0.0);
    std::fill(df.begin(), df.end(), 0.0);
    const double* grow = gain.data() + size_t((by - ob.y0) / BR) * across;
    const int by_end = std::min(ob.y1, by + BR);
    for (int y = by; y < by_end; ++y) {
      for (int x = 0; x < w; ++x) {
        sar[x] = double(sa[oi(ob.x0 + x, y)]) * grow[x / BC];
        sfr[x] = double(sf[oi(ob.x0 + x, y)]);
      }
      for (int c = 0; c < 3; ++c) {
        std::fill_n(ab, 2 * size_t(w), 0.0);  // ab, na
        // the 3x3 pixels around each inside its block, rows then columns ascending: a block's
        // sums are its own pixels' alone, whatever blocks ob holds around it (the tiling's)
        for (int ty = std::max(by, y - 1); ty <= std::min(by_end - 1, y + 1); ++ty)
          for (int bx = ob.x0; bx < ob.x1; bx += BC) {
            const int bx_end = std::min(ob.x1, bx + BC);
            for (int dx = -1; dx <= 1; ++dx) {
              const int xa = std::max(bx, bx - dx), xb = std::min(bx_end, bx_end - dx);
              if (xa < xb)
                add_counted_row(xb - xa, ad[c] + oi(xa + dx, ty), ab + (xa - ob.x0),
                                na + (xa - ob.x0));
            }
          }
        for (int x = 0; x < w; ++x) {
          const size_t i = oi(ob.x0 + x, y);
          v[x] = double(var[c][i]);
          m[x] = double(mean[c][i]);
          ar[x] = double(ad[c][i]);
          fr[x] = double(fo[c][i]);
        }
        sure_row(w, v, ab, na, m, ar, sar, fr, sfr, ta + size_t(c) * w, tf + size_t(c) * w);
      }
      for (int x = 0; x < w; ++x) {
        const int k = x / BC;
        for (int c = 0; c < 3; ++c) {
          da[size_t(k)] += ta[size_t(c) * w + x];
          df[size_t(k)] += tf[size_t(c) * w + x];
        }
      }
    }
    for (int k = 0; k < across; ++k) {
      const double A = da[size_t(k)], F = df[size_t(k)];
      // where A's estimate is 0 nothing is to be gained: A, as F < s A never holds there
      const double r = A > 0.0 ? F / A : HUGE_VAL;
      use.push_back(float(select_share(r, p.select)));
    }
  }
}

void write_blocks(const Region& ob, const std::vector<float>& use, const TileOut& a,
                  const TileOut& f, const TileOut& out) {
  constexpr int BR = FilterParams::kSelectRows, BC = FilterParams::kSelectCols;
  const Region& o = out.region;
  const int across = (ob.width() + BC - 1) / BC;
  for (int y = o.y0; y < o.y1; ++y)
    for (int x = o.x0; x < o.x1; ++x) {
      const size_t k = size_t((y - ob.y0) / BR) * across + size_t((x - ob.x0) / BC);
      const float t = use[k];
      for (int c = 0; c < 3; ++c) {
        const float av = a.row(c, y)[x - ob.x0], fv = f.row(c, y)[x - ob.x0];
        out.row(c, y)[x - o.x0] = t >= 1.0f ? fv : t <= 0.0f ? av : av + t * (fv - av);
      }
      if (out.feature_led && use[k] >= 0.5f)
        out.feature_led[size_t(y - o.y0) * out.feature_led_stride + size_t(x - o.x0)] = 1;
    }
}

Region select_region(const Region& o, const Region& image) {
  constexpr int BR = FilterParams::kSelectRows, BC = FilterParams::kSelectCols;
  auto down = [](int v, int o0, int b) { return o0 + (v - o0) / b * b; };
  return Region{down(o.x0, image.x0, BC), down(o.y0, image.y0, BR),
                std::min(image.x1, down(o.x1 - 1, image.x0, BC) + BC),
                std::min(image.y1, down(o.y1 - 1, image.y0, BR) + BR)};
}

template void select_blocks<float>(const FilterParams&, const Region&, const float* const[3],
                                   const float*, const float* const[3], const float*,
                                   const float* const[3], const float* const[3],
                                   std::vector<float>&);
template void select_blocks<double>(const FilterParams&, const Region&, const double* const[3],
                                    const double*, const double* const[3], const double*,
                                    const float* const[3], const float* const[3],
                                    std::vector<float>&);
}  // namespace rules

namespace {

// The paper's feature terms of the feature-led candidate along a row, times w (in place): albedo
// exp(-|a_p - a_q|^2 / ka), normal max(0, 1 - |n_p - n_q| / nmax), depth max(0, 1 - dz / zmax)
// with dz = |z_p - z_q| / max(|z_p|, |z_q|) (equal depths 1; a non-finite one 0 unless equal).
SHIFTSTACK_CLONES void albedo_term_row(int n, float inv_ka, const float* __restrict p0,
                                       const float* __restrict p1, const float* __restrict p2,
                                       const float* __restrict q0, const float* __restrict q1,
                                       const float* __restrict q2, float* __restrict w) {
  for (int x = 0; x < n; ++x) {  // [vectorised]
    const float d0 = p0[x] - q0[x], d1 = p1[x] - q1[x], d2 = p2[x] - q2[x];
    const float arg = (d0 * d0 + d1 * d1 + d2 * d2) * inv_ka;
    // a 0/1 factor, not a select on the exp_neg result (which GCC 12 leaves scalar); NaN: 0
    w[x] *= exp_neg(clamp_arg(arg)) * (arg < detail::kMaxArg ? 1.0f : 0.0f);
  }
}
SHIFTSTACK_CLONES void normal_term_row(int n, float inv_nmax, const float* __restrict p0,
                                       const float* __restrict p1, const float* __restrict p2,
                                       const float* __restrict q0, const float* __restrict q1,
                                       const float* __restrict q2, float* __restrict w) {
  for (int x = 0; x < n; ++x) {  // [vectorised]
    const float d0 = p0[x] - q0[x], d1 = p1[x] - q1[x], d2 = p2[x] - q2[x];
    const float t = 1.0f - std::sqrt(d0 * d0 + d1 * d1 + d2 * d2) * inv_nmax;
    w[x] *= t > 0.0f ? t : 0.0f;  // NaN: 0
  }
}
SHIFTSTACK_CLONES void depth_term_row(int n, float inv_zmax, const float* __restrict zp,
                                      const float* __restrict zq, float* __restrict w) {
  for (int x = 0; x < n; ++x) {  // [vectorised]
    const float a = zp[x], b = zq[x];
    const float t = 1.0f - std::fabs(a - b) / std::max(std::fabs(a), std::fabs(b)) * inv_zmax;
    w[x] *= a == b ? 1.0f : (t > 0.0f ? t : 0.0f);
  }
}
// Accumulates one offset's weights w (0 where the neighbour's colour is not finite) on the
// neighbours' mean colours q relative to the centre's m: n_c += w (m_c - q_c), den += w.
SHIFTSTACK_CLONES void feature_accumulate_row(
    int n, const float* __restrict w, const float* __restrict m0, const float* __restrict m1,
    const float* __restrict m2, const float* __restrict q0, const float* __restrict q1,
    const float* __restrict q2, float* __restrict n0, float* __restrict n1, float* __restrict n2,
    float* __restrict den) {
  for (int x = 0; x < n; ++x) {  // [vectorised]
    const float t = q0[x] + q1[x] + q2[x];
    const bool ok = (t - t) == 0.0f;
    const float wt = ok ? w[x] : 0.0f;
    n0[x] += wt * (m0[x] - (ok ? q0[x] : 0.0f));
    n1[x] += wt * (m1[x] - (ok ? q1[x] : 0.0f));
    n2[x] += wt * (m2[x] - (ok ? q2[x] : 0.0f));
    den[x] += wt;
  }
}
}  // namespace

void feature_candidate(const FilterParams& p, const std::vector<PassView>& passes, Features f,
                       const Region& image, const TileOut& out, float* self) {
  const Region o = out.region;
  if (o.empty()) return;
  const ScopedFpMode ieee(ScopedFpMode::Ieee);
  const int R = p.radius, K = int(passes.size());
  const Region win = o.expand(R).intersect(image);
  const int ww = win.width(), n = o.width();
  const size_t wn = size_t(win.area());
  // the passes' mean colour (finite samples; NaN where none) and mean features over the window
  const bool on[3] = {f.albedo, f.normal, f.depth};
  std::vector<float> m(3 * wn), fm(size_t(kNumFeat) * wn), ok(size_t(K) * ww), cnt(4 * size_t(ww));
  float *ref = cnt.data() + ww, *have = ref + ww, *sum = have + ww;
  for (int y = win.y0; y < win.y1; ++y) {
    const size_t i = size_t(y - win.y0) * ww;
    std::fill_n(cnt.data(), ww, 0.0f);
    finite_rows(passes, win.x0, ww, y, ok.data(), cnt.data());
    for (int c = 0; c < 3; ++c) {
      float* mr = m.data() + size_t(c) * wn + i;
      mean_rows(passes, win.x0, ww, y, channel_at(c), ok.data(), cnt.data(), ref, have, sum, mr);
      for (int x = 0; x < ww; ++x)  // no finite sample: no weight as a neighbour (mean_rows: 0)
        mr[x] = cnt[size_t(x)] > 0.0f ? mr[x] : std::numeric_limits<float>::quiet_NaN();
    }
    for (int c = 0; c < kNumFeat; ++c) {
      if (!on[group_of(c)]) continue;
      float* fr = fm.data() + size_t(c) * wn + i;
      std::fill_n(fr, ww, 0.0f);
      for (const PassView& v : passes)
        add_row(ww, v.row(feature_channel(c), y) + (win.x0 - v.x_origin), fr);
      for (int x = 0; x < ww; ++x) fr[x] /= float(K);
    }
  }
  auto at = [&](const std::vector<float>& v, int plane, int x, int y) {
    return v.data() + size_t(plane) * wn + size_t(y - win.y0) * ww + size_t(x - win.x0);
  };
  const float inv_ka = 1.0f / p.ka, inv_nmax = 1.0f / p.nmax, inv_zmax = 1.0f / p.zmax;
  std::vector<float> num(3 * size_t(n)), den(n), w(n), own(n);
  for (int y = o.y0; y < o.y1; ++y) {
    std::fill(num.begin(), num.end(), 0.0f);
    std::fill(den.begin(), den.end(), 0.0f);
    std::fill(own.begin(), own.end(), 0.0f);
    const float* mp[3] = {at(m, 0, o.x0, y), at(m, 1, o.x0, y), at(m, 2, o.x0, y)};
    for (int dy = -R; dy <= R; ++dy) {
      if (y + dy < image.y0 || y + dy >= image.y1) continue;
      for (int dx = -R; dx <= R; ++dx) {
        // the row's columns [a, b) whose neighbour at this offset is inside the image
        const int a = std::max(o.x0, image.x0 - dx) - o.x0,
                  b = std::min(o.x1, image.x1 - dx) - o.x0;
        if (a >= b) continue;
        const int xa = o.x0 + a, qx = xa + dx, qy = y + dy, len = b - a;
        std::fill_n(w.data() + a, len, float(spatial_weight(p, dx, dy)));
        if (on[0])
          albedo_term_row(len, inv_ka, at(fm, 0, xa, y), at(fm, 1, xa, y), at(fm, 2, xa, y),
                          at(fm, 0, qx, qy), at(fm, 1, qx, qy), at(fm, 2, qx, qy), w.data() + a);
        if (on[1])
          normal_term_row(len, inv_nmax, at(fm, 3, xa, y), at(fm, 4, xa, y), at(fm, 5, xa, y),
                          at(fm, 3, qx, qy), at(fm, 4, qx, qy), at(fm, 5, qx, qy), w.data() + a);
        if (on[2]) depth_term_row(len, inv_zmax, at(fm, 6, xa, y), at(fm, 6, qx, qy), w.data() + a);
        feature_accumulate_row(len, w.data() + a, mp[0] + a, mp[1] + a, mp[2] + a, at(m, 0, qx, qy),
                               at(m, 1, qx, qy), at(m, 2, qx, qy), num.data() + a,
                               num.data() + n + a, num.data() + 2 * n + a, den.data() + a);
        if (dx == 0 && dy == 0) std::copy_n(w.data() + a, len, own.data() + a);
      }
    }
    for (int x = 0; x < n; ++x) {
      const float d = den[x];
      for (int c = 0; c < 3; ++c)
        out.row(c, y)[x] =
            to_ldr(d > 0.0f ? mp[c][x] - num[size_t(c) * n + x] / d : mp[c][x], p.exposure);
      if (self) self[size_t(y - o.y0) * n + x] = d > 0.0f ? own[x] / d : 1.0f;
    }
  }
}

namespace {
// Along a row, each value's difference from the cell's first pass (0 where equal, so that equal
// infinities add nothing) into s1 and its square into s2.
SHIFTSTACK_CLONES void dev_sum_row(int n, const float* __restrict v, const float* __restrict v0,
                                   double* __restrict s1, double* __restrict s2) {
  for (int x = 0; x < n; ++x) {  // [vectorised]
    const double d = v[x] == v0[x] ? 0.0 : double(v[x]) - double(v0[x]);
    s1[x] += d;
    s2[x] += d * d;
  }
}
// A cell's sum of squared deviations from its mean (m passes) added to acc along a row (one
// rounded under 0 as 0; NaN kept).
SHIFTSTACK_CLONES void dev_within_row(int n, double inv_m, const double* __restrict s1,
                                      const double* __restrict s2, double* __restrict acc) {
  for (int x = 0; x < n; ++x) {  // [vectorised]
    const double w = s2[x] - s1[x] * s1[x] * inv_m;
    acc[x] += w < 0.0 ? 0.0 : w;
  }
}
// Adds a pass's row to s (as double).
SHIFTSTACK_CLONES void add_double_row(int n, const float* __restrict v, double* __restrict s) {
  for (int x = 0; x < n; ++x) s[x] += double(v[x]);  // [vectorised]
}

// The feature terms that two pixels of one surface expect from their features' noise alone, from
// the pooled within-cell variances of the passes' features, each of their mean (over all K
// passes): g = exp(-2 sum va / ka) max(0, 1 - sqrt(2 sum vn) / nmax) max(0, 1 - sqrt(2 vz) /
// |mean z| / zmax) (the terms of features left out, and the depth's where vz is 0: 1). Per
// pixel along a row, from the groups' sums of squared deviations (a, nn, z: times scale, the
// variance of the mean) and the passes' depth sum (mz: times inv_k); self set to 1 where g is
// under FilterParams::kFeatureNoiseMin or not a number. The albedo's exp is exp_neg (float).
SHIFTSTACK_CLONES void feature_noise_row(int n, const bool on[3], double inv_ka, double inv_nmax,
                                         double inv_zmax, double scale, double inv_k,
                                         const double* __restrict a, const double* __restrict nn,
                                         const double* __restrict z, const double* __restrict mz,
                                         float* __restrict self) {
  const double t = double(FilterParams::kFeatureNoiseMin);
  const double ua = on[0] ? 2.0 * scale * inv_ka : 0.0, un = on[1] ? 1.0 : 0.0,
               uz = on[2] ? 1.0 : 0.0;
  for (int x = 0; x < n; ++x) {  // [vectorised]
    const double vn = 2.0 * scale * nn[x], vz = 2.0 * scale * z[x];
    const double tn = 1.0 - un * std::sqrt(vn) * inv_nmax;
    const double tz = 1.0 - uz * std::sqrt(vz) / std::fabs(mz[x] * inv_k) * inv_zmax;
    const double g = double(exp_neg(clamp_arg(float(ua * a[x])))) * (tn > 0.0 ? tn : 0.0) *
                     (z[x] == 0.0 ? 1.0 : (tz > 0.0 ? tz : 0.0));
    // NaN: a NaN argument is clamped to 87 (g ~ 0), a NaN term fails the comparison
    self[x] = g >= t && vn == vn && vz == vz ? self[x] : 1.0f;
  }
}

// Where a pixel's features are noisy at the feature-led candidate's scale (feature_noise_term
// under FilterParams::kFeatureNoiseMin, or NaN), that candidate's weights follow the pixel's noise
// (its features carry it), so its weight on the pixel's own samples understates how much of the
// noise it keeps: self (the plane of ob) is set to 1 there.
void feature_noise_self(const FilterParams& p, const std::vector<PassView>& passes,
                        const CellGroups& groups, Features f, const Region& ob, float* self) {
  const NoiseCells nc = noise_cells_of(groups, passes);
  const bool on[3] = {f.albedo, f.normal, f.depth};
  double dof = 0.0;
  for (const std::vector<int>& m : nc.cells) dof += double(m.size()) - 1.0;
  if (!(dof > 0.0) || !(on[0] || on[1] || on[2]) || ob.empty()) return;
  const int n = ob.width();
  const double K = double(passes.size()), scale = 1.0 / (dof * K);
  std::vector<double> rows(kFeatNoiseRowScratch * size_t(n));
  double *s1 = rows.data(), *s2 = s1 + n, *acc = s2 + n;  // acc: albedo, normal, depth, mean z
  for (int y = ob.y0; y < ob.y1; ++y) {
    std::fill(acc, acc + 4 * size_t(n), 0.0);
    for (int c = 0; c < kNumFeat; ++c) {
      if (!on[group_of(c)]) continue;
      const Channel ch = feature_channel(c);
      double* to = acc + size_t(group_of(c)) * n;
      for (const std::vector<int>& m : nc.cells) {
        std::fill(s1, s1 + 2 * size_t(n), 0.0);
        const PassView& v0 = passes[size_t(m[0])];
        const float* r0 = v0.row(ch, y) + (ob.x0 - v0.x_origin);
        for (size_t k = 1; k < m.size(); ++k) {
          const PassView& v = passes[size_t(m[k])];
          dev_sum_row(n, v.row(ch, y) + (ob.x0 - v.x_origin), r0, s1, s2);
        }
        dev_within_row(n, 1.0 / double(m.size()), s1, s2, to);
      }
      if (c == 6)
        for (const PassView& v : passes)
          add_double_row(n, v.row(ch, y) + (ob.x0 - v.x_origin), acc + 3 * size_t(n));
    }
    feature_noise_row(n, on, 1.0 / double(p.ka), 1.0 / double(p.nmax), 1.0 / double(p.zmax), scale,
                      1.0 / K, acc, acc + n, acc + 2 * size_t(n), acc + 3 * size_t(n),
                      self + size_t(y - ob.y0) * n);
  }
}

// adaptive_tile with the selection (select_noise_known): the default and the feature-led
// candidate over the whole blocks around the tile, each block's choice by select_blocks.
TileWork select_tile(const FilterParams& p, const std::vector<PassView>& passes,
                     const CellGroups& groups, Features f, const Region& image,
                     const TileOut& out) {
  const Region o = out.region, ob = select_region(o, image);
  const int w = ob.width();
  const size_t bn = size_t(ob.area());
  Scratch<float> planes(8 * bn);  // written whole by the two candidates
  TileOut ta, tf;
  ta.region = tf.region = ob;
  ta.stride = tf.stride = size_t(w);
  for (int c = 0; c < 3; ++c) {
    ta.rgb[c] = planes.data() + size_t(c) * bn;
    tf.rgb[c] = planes.data() + size_t(3 + c) * bn;
  }
  float* sa = planes.data() + 6 * bn;
  float* sf = planes.data() + 7 * bn;
  const TileWork work = wide_tile(p, passes, f, image, ta, SelfPlane{sa, size_t(w)});
  feature_candidate(p, passes, f, image, tf, sf);
  feature_noise_self(p, passes, groups, f, ob, sf);
  const LdrNoise noise(passes, groups, p.exposure, ob);
  const float* const a[3] = {ta.rgb[0], ta.rgb[1], ta.rgb[2]};
  const float* const fo[3] = {tf.rgb[0], tf.rgb[1], tf.rgb[2]};
  std::vector<float> use;
  select_blocks<float>(p, ob, a, sa, fo, sf, noise.mean, noise.var, use);
  write_blocks(ob, use, ta, tf, out);
  return work;
}
}  // namespace

TileWork adaptive_tile(const FilterParams& p, const std::vector<PassView>& passes, Features f,
                       const Region& image, const TileOut& out) {
  if (p.select > 0.0f && passes.size() >= 2 && !out.region.empty()) {
    const CellGroups groups = cell_groups_of(passes);
    if (select_noise_known(groups, passes)) return select_tile(p, passes, groups, f, image, out);
  }
  return wide_tile(p, passes, f, image, out, {});
}

namespace {

TileWork adaptive_at_radius(const FilterParams& p, const std::vector<PassView>& passes, Features f,
                            const Region& image, const TileOut& out, SelfPlane self) {
  if (!(p.resample > 0.0f) || cell_groups_of(passes).strata)  // strata: nothing to resample
    return adaptive_core(p, passes, f, image, out, nullptr, self);
  const Region o = out.region;
  if (o.empty()) return TileWork{};
  if (passes.size() < 2) throw Error("filter", "adaptive weights need at least 2 passes");
  const ScopedFpMode ieee(ScopedFpMode::Ieee);
  const int K = int(passes.size()), Rb = std::min(FilterParams::kResampleRadius, p.radius);
  // One colour over the window: A is that colour exactly (adaptive_core gives every pixel whose
  // window is one colour that colour, whatever its tile), and so is B (formed relative to the
  // mean colour, which is that colour), so the blend is too: the shortcut gives the full
  // evaluation's bits.
  if (p.shortcuts &&
      group_constant(passes, o.expand(p.radius).intersect(image), ChannelGroup::Color, true))
    return adaptive_core(p, passes, f, image, out, nullptr, self);

  // Candidate A per half over the tile grown by the error sums' reach.
  const Region big = o.expand(FilterParams::kSelectRadius).intersect(image);
  const int bw = big.width();
  const size_t bn = size_t(big.area());
  Scratch<float> planes(11 * bn);  // adaptive_core writes every pixel's sums
  HalfSums hs;
  hs.region = big;
  hs.stride = size_t(bw);
  for (int h = 0; h < 2; ++h) {
    for (int c = 0; c < 3; ++c) hs.ldr[h][c] = planes.data() + (size_t(h) * 3 + c) * bn;
    hs.used[h] = planes.data() + (6 + size_t(h)) * bn;
  }
  for (int c = 0; c < 3; ++c) hs.mean[c] = planes.data() + (8 + size_t(c)) * bn;
  TileOut grown;
  grown.region = big;
  Scratch<float> big_self(self ? bn : 0);
  const TileWork work = adaptive_core(p, passes, f, image, grown, &hs,
                                      self ? SelfPlane{big_self.data(), size_t(bw)} : SelfPlane{});
  if (self)
    for (int y = o.y0; y < o.y1; ++y)
      std::copy_n(big_self.data() + size_t(y - big.y0) * bw + (o.x0 - big.x0), o.width(),
                  self.row(y - o.y0));
  const float E = p.exposure;

  // Candidate B: per half the sums of resample_row (the weighted mean's and the plane's),
  // relative to the mean colour, over `bb`: `big`, or for order 2, which takes the weighted mean
  // or the plane by their errors summed around every pixel of `big`, `big` grown by those sums'
  // reach.
  const int order = p.resample_order, S = FilterParams::kSelectRadius;
  const Region bb = order == 2 ? o.expand(2 * S).intersect(image) : big;
  const int bbw = bb.width();
  const size_t bbn = size_t(bb.area());
  const double sb = double(p.resample) / std::pow(double(K), 0.25);
  const float inv_2s2 = float(1.0 / (2.0 * sb * sb));
  const detail::ShiftPlanes shifts(passes, bb.expand(Rb).intersect(image));
  std::vector<float> b1((order == 2 ? 33 : 30) * bbn, 0.0f);
  BPlanes o1[2];
  for (int h = 0; h < 2; ++h) {
    for (int k = 0; k < 9; ++k) o1[h].num[k] = b1.data() + (size_t(h) * 15 + k) * bbn;
    for (int m = 0; m < 6; ++m) o1[h].mom[m] = b1.data() + (size_t(h) * 15 + 9 + m) * bbn;
  }
  // The reference colour of B's sums: A's mean colour, or over bb where that is larger than big.
  float* bmean[3] = {hs.mean[0], hs.mean[1], hs.mean[2]};
  if (order == 2) {
    for (int c = 0; c < 3; ++c) bmean[c] = b1.data() + (30 + size_t(c)) * bbn;
    mean_colour(passes, bb, bmean);
  }
  // The Gaussian of each (pass, offset) for constant shifts. An offset whose weight stays under
  // kResampleSkip of the largest of its half is skipped (the centre offset never is): with many
  // passes sigma is small and few offsets count. With per-pixel shifts (in [-1/2, 1/2)) every
  // pixel has a sample within sqrt(1/2) px in each pass, so an offset whose nearest possible
  // sample is that much farther is skipped.
  const int Db = 2 * Rb + 1;
  std::vector<float> gtab(size_t(K) * Db * Db, 1.0f);
  float gmax[2] = {0.0f, 0.0f};
  auto gauss = [&](double ex, double ey) { return std::exp(-(ex * ex + ey * ey) / (2 * sb * sb)); };
  for (int j = 0; j < K; ++j)
    for (int dy = -Rb; dy <= Rb; ++dy)
      for (int dx = -Rb; dx <= Rb; ++dx) {
        float& g = gtab[(size_t(j) * Db + (dy + Rb)) * Db + (dx + Rb)];
        if (shifts.per_pixel) {
          auto near = [](int d) { return std::max(0.0, std::abs(d) - 0.5); };
          g = float(gauss(near(dx), near(dy)));
        } else {
          g = float(gauss(dx + double(passes[j].shift.constant.x),
                          dy + double(passes[j].shift.constant.y)));
        }
        gmax[j & 1] = std::max(gmax[j & 1], g);
      }
  if (shifts.per_pixel) gmax[0] = gmax[1] = float(gauss(std::sqrt(0.5), 0.0));
  for (int j = 0; j < K; ++j) {
    const PassView& v = passes[j];
    const size_t h = size_t(j & 1);
    // row by row, every offset of a row before the next (the same order for every pixel), so
    // that the row's sums stay in the L1 cache across the offsets
    for (int y = bb.y0; y < bb.y1; ++y)
      for (int dy = -Rb; dy <= Rb; ++dy)
        for (int dx = -Rb; dx <= Rb; ++dx) {
          const float gs = gtab[(size_t(j) * Db + (dy + Rb)) * Db + (dx + Rb)];
          if (gs < kResampleSkip * gmax[h] && (dx != 0 || dy != 0)) continue;
          const int yq = y + dy;
          if (yq < image.y0 || yq >= image.y1) continue;
          const int xa = std::max(bb.x0, image.x0 - dx), xb = std::min(bb.x1, image.x1 - dx);
          if (xa >= xb) continue;
          const size_t i = size_t(y - bb.y0) * bbw + size_t(xa - bb.x0);
          const int off = xa + dx - v.x_origin;
          const float* sx = shifts.per_pixel ? shifts.x(j, xa + dx, yq) : nullptr;
          const float* sy = shifts.per_pixel ? shifts.y(j, xa + dx, yq) : nullptr;
          const float *r = v.row(Channel::R, yq) + off, *g = v.row(Channel::G, yq) + off,
                      *b = v.row(Channel::B, yq) + off;
          const float ex0 = float(dx) + (shifts.per_pixel ? 0.0f : v.shift.constant.x),
                      ey0 = float(dy) + (shifts.per_pixel ? 0.0f : v.shift.constant.y);
          resample_row(shifts.per_pixel, xb - xa, gs, ex0, ey0, sx, sy, inv_2s2, bmean[0] + i,
                       bmean[1] + i, bmean[2] + i, r, g, b, o1[h], i);
        }
  }

  // Per half h the HDR values relative to the mean colour of the weighted mean (rel[h][0][c]) and
  // of the plane (rel[h][1][c]; order 0 leaves it 0) over bb (h = 0, 1) and over big (h = 2, both
  // halves' sums), and the sums of the weights w[h].
  Scratch<float> fitp(21 * bbn);
  auto rel = [&](int h, int plane, int c) { return fitp.data() + ((h * 2 + plane) * 3 + c) * bbn; };
  auto wsum = [&](int h) { return fitp.data() + (18 + size_t(h)) * bbn; };
  {
    Scratch<float> mom2[6], num2[9];  // both halves' sums over big
    for (auto& v : mom2) v.resize(bn);
    for (auto& v : num2) v.resize(bn);
    for (int y = big.y0; y < big.y1; ++y) {
      const size_t i = size_t(y - big.y0) * bw,
                   ib = size_t(y - bb.y0) * bbw + size_t(big.x0 - bb.x0);
      for (int q = 0; q < 6; ++q)
        sum_rows(bw, o1[0].mom[q] + ib, o1[1].mom[q] + ib, mom2[q].data() + i);
      for (int q = 0; q < 9; ++q)
        sum_rows(bw, o1[0].num[q] + ib, o1[1].num[q] + ib, num2[q].data() + i);
    }
    for (int h = 0; h < 3; ++h) {
      const size_t n = h < 2 ? bbn : bn;  // pixels: bb's, or big's for both halves
      const float* const* mo = h < 2 ? o1[h].mom : nullptr;
      std::vector<float> k0(n), k1(n), k2(n);
      const float* m[6];
      for (int q = 0; q < 6; ++q) m[q] = h < 2 ? mo[q] : mom2[q].data();
      if (order)
        plane_row(int(n), m[0], m[1], m[2], m[3], m[4], m[5], k0.data(), k1.data(), k2.data());
      std::copy_n(m[0], n, wsum(h));
      for (int c = 0; c < 3; ++c) {
        const float* n0 = h < 2 ? o1[h].num[c] : num2[c].data();
        const float* nx = h < 2 ? o1[h].num[3 + c] : num2[3 + c].data();
        const float* ny = h < 2 ? o1[h].num[6 + c] : num2[6 + c].data();
        fit_row(int(n), m[0], k0.data(), k1.data(), k2.data(), n0, nx, ny, rel(h, 0, c),
                rel(h, 1, c));
      }
    }
  }
  // Order 2: the errors of the weighted mean against the other half's plane, and of the plane
  // against the other half's (as A's and B's below), per pixel of bb, summed around every pixel
  // of big: their blend beta1 takes the plane where its noise costs less than the mean's bias.
  std::vector<float> beta1;
  if (order == 2) {
    std::vector<float> e1(2 * bbn, 0.0f);
    for (int c = 0; c < 3; ++c)
      fit_errors_row(int(bbn), E, bmean[c], rel(0, 0, c), rel(1, 0, c), rel(0, 1, c), rel(1, 1, c),
                     e1.data(), e1.data() + bbn);
    mask_rows(int(bbn), wsum(0), wsum(1), e1.data(), e1.data() + bbn);
    std::vector<float> sums(2 * bn);
    window_sums(2, e1.data(), bb, big, S, sums.data());
    beta1.resize(bn);
    beta_row(int(bn), p.blend_gamma, p.blend_slope, sums.data(), sums.data() + bn, beta1.data());
  }

  // B over big: per half (2: both) its LDR value and its sum of weights.
  Scratch<float> bl(12 * bn);  // written whole below
  auto bval = [&](int h, int c) { return bl.data() + (size_t(h) * 3 + c) * bn; };
  auto bwt = [&](int h) { return bl.data() + (9 + size_t(h)) * bn; };
  {
    // how far B goes from the weighted mean towards the plane: 0 (order 0), 1, or beta1
    const std::vector<float> fixed(order == 2 ? 0 : bw, order == 1 ? 1.0f : 0.0f);
    for (int y = big.y0; y < big.y1; ++y) {
      const size_t i = size_t(y - big.y0) * bw,
                   ib = size_t(y - bb.y0) * bbw + size_t(big.x0 - bb.x0);
      const float* t = order == 2 ? beta1.data() + i : fixed.data();
      for (int h = 0; h < 3; ++h) {
        const size_t k = h < 2 ? ib : i;  // halves over bb, both over big
        std::copy_n(wsum(h) + k, bw, bwt(h) + i);
        for (int c = 0; c < 3; ++c)
          blend_fits_row(bw, E, bmean[c] + ib, rel(h, 0, c) + k, rel(h, 1, c) + k, t, wsum(h) + k,
                         bval(h, c) + i);
      }
    }
  }

  // Errors of each candidate against the other half's B, per pixel of the grown tile.
  // 0 where a half has no estimate of either candidate.
  std::vector<float> err(2 * bn, 0.0f);  // e_A, then e_B
  for (int c = 0; c < 3; ++c)
    candidate_errors_row(int(bn), hs.used[0], hs.used[1], hs.ldr[0][c], hs.ldr[1][c], bval(0, c),
                         bval(1, c), err.data(), err.data() + bn);
  mask_rows(int(bn), hs.used[0], hs.used[1], err.data(), err.data() + bn);
  mask_rows(int(bn), bwt(0), bwt(1), err.data(), err.data() + bn);
  // Summed over the 5x5 pixels around each pixel of the tile (rows, then columns, in order).
  std::vector<float> esum(2 * size_t(o.area()));
  window_sums(2, err.data(), big, o, S, esum.data());
  const size_t on = size_t(o.area());
  std::vector<float> beta(size_t(o.width()));
  for (int y = o.y0; y < o.y1; ++y) {
    const size_t k = size_t(y - o.y0) * o.width();
    beta_row(o.width(), p.blend_gamma, p.blend_slope, esum.data() + k, esum.data() + on + k,
             beta.data());
    const size_t i = size_t(y - big.y0) * bw + size_t(o.x0 - big.x0);
    for (int c = 0; c < 3; ++c)
      blend_row(o.width(), E, beta.data(), hs.used[0] + i, hs.used[1] + i, hs.ldr[0][c] + i,
                hs.ldr[1][c] + i, hs.mean[c] + i, bwt(2) + i, bval(2, c) + i, out.row(c, y));
  }
  return work;
}

}  // namespace

}  // namespace shiftstack::filter
