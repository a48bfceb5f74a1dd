// The adaptive weights' plain reference (filter.h: adaptive_tile_reference,
// feature_candidate_reference; detail::detail_ldr_variance_reference): every pixel on its own, in
// double, straight from the formulas of filter.h, with the per-pixel rules of adaptive_rules.h;
// the tests hold the fast kernel (adaptive.cpp) to it.
#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <vector>

#include "adaptive_rules.h"
#include "core/error.h"
#include "filter/filter.h"
#include "kernel_common.h"

namespace shiftstack::filter {

using detail::spatial_weight;
using namespace rules;

namespace {

// The passes' depths' spread at (x, y) for first_round_detail_at, in double: the depth fit's szz
// (depth_moment_row) where every depth is finite; where some are infinite (a sky written as inf)
// and the rest finite, +inf (apart); where all are infinite, 0; -1 where one is not a number.
double depth_spread_reference(const std::vector<PassView>& passes, int x, int y) {
  const int K = int(passes.size());
  double zb = 0;
  int finite = 0;
  for (int j = 0; j < K; ++j) {
    const double z = passes[size_t(j)].at(Channel::Z, x, y);
    if (std::isnan(z)) return -1.0;
    if (std::isfinite(z)) ++finite, zb += z;
  }
  if (finite == 0) return 0.0;
  if (finite < K) return INFINITY;
  zb /= K;
  const double k = zb != 0 ? 1.0 / std::abs(zb) : 1.0;
  double q = 0;
  for (int j = 0; j < K; ++j) q += std::pow((passes[size_t(j)].at(Channel::Z, x, y) - zb) * k, 2);
  return q;
}

// feature_noise_row's g for one pixel, in double (the references').
double feature_noise_term(const FilterParams& p, const bool on[3], double va, double vn, double vz,
                          double mz) {
  double g = 1.0;
  if (on[0]) g *= std::exp(-2.0 * va / p.ka);
  if (on[1]) g *= std::max(0.0, 1.0 - std::sqrt(2.0 * vn) / p.nmax);
  if (on[2] && vz != 0.0) g *= std::max(0.0, 1.0 - std::sqrt(2.0 * vz) / std::fabs(mz) / p.zmax);
  return std::isnan(va + vn + vz) ? std::numeric_limits<double>::quiet_NaN() : g;
}

// feature_noise_self in double, one pixel at a time, for the references.
void feature_noise_self_reference(const FilterParams& p, const std::vector<PassView>& passes,
                                  const CellGroups& groups, Features f, const Region& ob,
                                  double* self) {
  const NoiseCells nc = noise_cells_of(groups, passes);
  const bool on[3] = {f.albedo, f.normal, f.depth};
  double dof = 0.0;
  for (const std::vector<int>& m : nc.cells) dof += double(m.size()) - 1.0;
  if (!(dof > 0.0) || !(on[0] || on[1] || on[2])) return;
  const double K = double(passes.size());
  for (int y = ob.y0; y < ob.y1; ++y)
    for (int x = ob.x0; x < ob.x1; ++x) {
      double v[3] = {0, 0, 0}, mz = 0;  // per group: the sum of the channels' within-cell squares
      for (int c = 0; c < kNumFeat; ++c) {
        if (!on[group_of(c)]) continue;
        const Channel ch = feature_channel(c);
        for (const std::vector<int>& m : nc.cells) {
          const double v0 = passes[size_t(m[0])].at(ch, x, y);
          double s1 = 0, s2 = 0;
          for (size_t k = 1; k < m.size(); ++k) {
            const double a = passes[size_t(m[k])].at(ch, x, y);
            const double d = a == v0 ? 0.0 : a - v0;
            s1 += d;
            s2 += d * d;
          }
          const double wc = s2 - s1 * s1 / double(m.size());
          v[group_of(c)] += wc < 0.0 ? 0.0 : wc;
        }
        if (c == 6)
          for (const PassView& pv : passes) mz += pv.at(ch, x, y);
      }
      const double g =
          feature_noise_term(p, on, v[0] / (dof * K), v[1] / (dof * K), v[2] / (dof * K), mz / K);
      if (!(g >= double(FilterParams::kFeatureNoiseMin)))
        self[size_t(y - ob.y0) * ob.width() + size_t(x - ob.x0)] = 1.0;
    }
}

}  // namespace

double detail::detail_ldr_variance_reference(const std::vector<PassView>& passes, double exposure,
                                             const Region& image, int x, int y, Channel ch) {
  const int K = int(passes.size());
  // the passes' mean (finite samples) and their LDR values' variance (-1 where under 2), at any
  // pixel, in double
  auto stats = [&](int px, int py, double* mean, double* var) {
    std::vector<double> a, l;
    for (const PassView& v : passes) {
      const double s = v.at(ch, px, py);
      if (!std::isfinite(s)) continue;
      a.push_back(s);
      const double e = s * exposure;
      l.push_back(e > 0.0 ? (e < 1.0 ? e : 1.0) : 0.0);
    }
    double m = 0.0, ml = 0.0, q = 0.0;
    for (size_t i = 0; i < a.size(); ++i) m += a[i], ml += l[i];
    if (!a.empty()) m /= double(a.size()), ml /= double(a.size());
    for (double u : l) q += (u - ml) * (u - ml);
    *mean = m;
    *var = a.size() >= 2 ? q / double(a.size() - 1) : -1.0;
  };
  const auto value = [&](int j, int px, int py) {
    return double(passes[size_t(j)].at(ch, px, py));
  };
  const auto m = [&](int px, int py) {
    double a, b;
    stats(px, py, &a, &b);
    return a;
  };
  const auto v = [&](int px, int py) {
    double a, b;
    stats(px, py, &a, &b);
    return b;
  };
  const bool depth = have_depth(passes);
  const auto szz = [&](int px, int py) {
    return depth ? depth_spread_reference(passes, px, py) : -1.0;
  };
  return first_round_detail_at(x, y, K, exposure, image, value, m, v, szz);
}

// ---- plain reference -------------------------------------------------------------------------

namespace {
// Per pixel of a region: the sums of the even and the odd passes' capped estimates (0-2, 3-5; as
// HalfSums::ldr), how many of each gave one (6, 7), the LDR of the mean colour (8-10), and the
// sum of the passes' weights on the pixel's own sample over all theirs (11; as used's terms).
using RefSums = std::array<double, 12>;
// The fold's mean of the passes' weights on the pixel's own sample (1 where no pass gave one).
double ref_self(const RefSums& r) {
  const double u = r[6] + r[7];
  return u > 0 ? r[11] / u : 1.0;
}

void reference_sums(const FilterParams& p, const std::vector<PassView>& passes, Features f,
                    const Region& image, const Region& region, std::vector<RefSums>& sums) {
  const int R = p.radius, F = p.patch, K = int(passes.size());
  const double E = p.exposure;
  sums.assign(size_t(region.area()), RefSums{});
  struct Px {
    int cnt = 0;
    double m[3] = {0, 0, 0}, t[3] = {0, 0, 0}, v[3] = {-1, -1, -1};
    double fm[kNumFeat] = {}, fv[3] = {};
  };
  const bool on[3] = {f.albedo, f.normal, f.depth};
  const CellGroups groups = cell_groups_of(passes);
  const bool detail = first_round_detail_on(groups, K);
  const Region reg = region.expand(R + F + 1 + (detail ? kDetailRadius : 0)).intersect(image);
  const bool fit = depth_fit_on(groups, K, f.depth);
  bool per_pixel = false;
  for (const PassView& v : passes) per_pixel = per_pixel || v.shift.per_pixel;
  const bool plane = p.plane > 0.0f && !per_pixel && K >= 2;
  const bool sloped = slopes_on(p, f, passes);
  std::vector<Px> px(size_t(reg.area()));
  auto at = [&](int x, int y) -> Px& {
    return px[size_t(y - reg.y0) * reg.width() + size_t(x - reg.x0)];
  };
  for (int y = reg.y0; y < reg.y1; ++y)
    for (int x = reg.x0; x < reg.x1; ++x) {
      Px& s = at(x, y);
      std::vector<int> ok;
      for (int j = 0; j < K; ++j) {
        const double t = double(passes[j].at(Channel::R, x, y)) + passes[j].at(Channel::G, x, y) +
                         passes[j].at(Channel::B, x, y);
        if (std::isfinite(t)) ok.push_back(j);
      }
      s.cnt = int(ok.size());
      // every pass's squared deviations from the mean of channel c, less what a fit on the
      // passes' depths (relative to their mean) explains where it is made; *d its degrees of
      // freedom (compute_stats: depth_moment_row, residual_row)
      auto all_pass = [&](int c, int* d) {
        double sa = 0;
        for (int j : ok) sa += std::pow(passes[j].at(channel_at(c), x, y) - s.m[c], 2);
        *d = s.cnt - 1;
        if (!fit || s.cnt != K) return sa;
        double zb = 0;
        for (int j = 0; j < K; ++j) {
          const double z = passes[j].at(Channel::Z, x, y);
          if (!std::isfinite(z)) return sa;
          zb += z;
        }
        zb /= K;
        const double k = zb != 0 ? 1.0 / std::abs(zb) : 1.0;
        double szz = 0, scz = 0;
        for (int j = 0; j < K; ++j) {
          const double dz = (passes[j].at(Channel::Z, x, y) - zb) * k;
          szz += dz * dz;
          scz += (passes[j].at(channel_at(c), x, y) - s.m[c]) * dz;
        }
        if (!(szz > double(depth_fit_least_szz(K)))) return sa;
        *d = K - 2;
        return std::max(0.0, sa - scz * scz / szz);
      };
      for (int c = 0; c < 3; ++c) {
        double sum = 0;
        for (int j : ok) sum += passes[j].at(channel_at(c), x, y);
        s.m[c] = s.cnt ? sum / s.cnt : 0.0;
        double ss = 0;
        int dof = 0;
        if (groups.on()) {  // deviations from each cell's own mean, pooled
          for (const std::vector<int>& g : groups.members) {
            double gs = 0;
            int gn = 0;
            for (int j : g)
              if (std::find(ok.begin(), ok.end(), j) != ok.end()) {
                gs += passes[j].at(channel_at(c), x, y);
                ++gn;
              }
            for (int j : g)
              if (std::find(ok.begin(), ok.end(), j) != ok.end())
                ss += std::pow(passes[j].at(channel_at(c), x, y) - gs / gn, 2);
            dof += std::max(0, gn - 1);
          }
          if (groups.mix > 0.0f && dof >= 1 && s.cnt >= 2) {  // CellGroups::mix
            int sd = 0;
            const double sa = all_pass(c, &sd);
            ss = (1.0 - groups.mix) * ss / dof + groups.mix * sa / sd;
            dof = 1;
          }
        } else if (fit) {
          ss = all_pass(c, &dof);
        } else {
          for (int j : ok) ss += std::pow(passes[j].at(channel_at(c), x, y) - s.m[c], 2);
          dof = s.cnt - 1;
        }
        if (dof >= 1) s.v[c] = ss / dof / s.cnt * std::pow(compress_slope(s.m[c], E), 2);
        s.t[c] = compress(s.m[c], E);
      }
      for (int i = 0; i < kNumFeat; ++i) {
        if (!on[group_of(i)]) continue;  // the passes may not hold it
        double sum = 0;
        for (int j = 0; j < K; ++j) sum += passes[j].at(feature_channel(i), x, y);
        s.fm[i] = sum / K;
        double ss = 0;
        int dof = K - 1;
        if (groups.on()) {
          for (const std::vector<int>& g : groups.members) {
            double gs = 0;
            for (int j : g) gs += passes[j].at(feature_channel(i), x, y);
            for (int j : g)
              ss += std::pow(passes[j].at(feature_channel(i), x, y) - gs / double(g.size()), 2);
          }
          dof = groups.dof;
        } else {
          for (int j = 0; j < K; ++j)
            ss += std::pow(passes[j].at(feature_channel(i), x, y) - s.fm[i], 2);
        }
        const double v = ss / dof / K;
        s.fv[group_of(i)] += std::isfinite(v) ? v : 0.0;
      }
    }
  if (detail) {  // the first round's detail (first_round_detail), from the variances as computed
    const Region inner = region.expand(R + F + 1).intersect(image);
    const auto szz = [&](int x, int y) {
      return f.depth ? depth_spread_reference(passes, x, y) : -1.0;
    };
    std::vector<double> nv(3 * size_t(inner.area()));
    for (int c = 0; c < 3; ++c) {
      auto value = [&](int j, int x, int y) {
        return double(passes[size_t(j)].at(channel_at(c), x, y));
      };
      auto mean = [&](int x, int y) { return at(x, y).m[c]; };
      auto var = [&](int x, int y) { return at(x, y).v[c]; };
      for (int y = inner.y0; y < inner.y1; ++y)
        for (int x = inner.x0; x < inner.x1; ++x)
          nv[size_t(c) * inner.area() + size_t(y - inner.y0) * inner.width() +
             size_t(x - inner.x0)] =
              first_round_detail_at(x, y, K, E, image, value, mean, var, szz);
    }
    for (int c = 0; c < 3; ++c)
      for (int y = inner.y0; y < inner.y1; ++y)
        for (int x = inner.x0; x < inner.x1; ++x)
          at(x, y).v[c] = nv[size_t(c) * inner.area() + size_t(y - inner.y0) * inner.width() +
                             size_t(x - inner.x0)];
  }
  auto smoothed = [&](int x, int y, int c) {
    double sum = 0;
    int n = 0;
    const Px& sp = at(x, y);
    for (int ty = -1; ty <= 1; ++ty)
      for (int tx = -1; tx <= 1; ++tx)
        if (image.contains(x + tx, y + ty)) {
          const Px& q = at(x + tx, y + ty);
          if (q.v[c] >= 0 && shares_variance(sp.t[c], sp.v[c], q.t[c], q.v[c]) > 0) {
            sum += q.v[c];
            ++n;
          }
        }
    return n ? sum / n : -1.0;
  };
  const double kc2 = double(p.k_colour) * p.k_colour, kf2 = double(p.k_feature) * p.k_feature;
  // the colour term of the pixel pair (a, b) (colour_distance_row's); false where undefined
  auto pair_term = [&](int ax, int ay, int bx, int by, double* d) {
    const Px &a = at(ax, ay), &b = at(bx, by);
    if (a.cnt == 0 || b.cnt == 0) return false;
    *d = 0;
    for (int c = 0; c < 3; ++c) {
      const double va = smoothed(ax, ay, c), vb = smoothed(bx, by, c);
      if (va < 0 || vb < 0) return false;
      *d += (std::pow(a.t[c] - b.t[c], 2) - (va + std::min(va, vb))) / (kEps + kc2 * (va + vb));
    }
    *d /= 3;
    return true;
  };
  // the bright structures over the neighbours' reach (bright_match_on), once per pixel
  const bool bright = bright_match_on(K);
  const Region lr = region.expand(R).intersect(image);
  std::vector<char> lit_plane(bright ? size_t(lr.area()) : 0);
  if (bright)
    for (int y = lr.y0; y < lr.y1; ++y)
      for (int x = lr.x0; x < lr.x1; ++x)
        lit_plane[size_t(y - lr.y0) * lr.width() + size_t(x - lr.x0)] = bright_structure_at(
            x, y, K, E, image,
            [&](int j, int c, int xx, int yy) {
              return double(passes[size_t(j)].at(channel_at(c), xx, yy));
            },
            [&](int c) { return double(float(at(x, y).m[c])); });
  auto lit = [&](int x, int y) {
    return lit_plane[size_t(y - lr.y0) * lr.width() + size_t(x - lr.x0)] != 0;
  };
  for (int y = region.y0; y < region.y1; ++y)
    for (int x = region.x0; x < region.x1; ++x) {
      const Px& sp = at(x, y);
      const bool lit_p = bright && lit(x, y);
      double fden[3] = {};
      for (int g = 0; g < 3; ++g) {
        if (!on[g]) continue;
        const int c0 = group_first(g), c1 = group_end(g);
        double g2 = 0;
        for (int c = c0; c < c1; ++c)
          g2 += gradient2([&](int xx, int yy) { return at(xx, yy).fm[c]; }, x, y, image);
        const double tau =
            g == 2 ? p.tau * (std::isfinite(sp.fm[6]) ? sp.fm[6] * sp.fm[6] : 0.0) : double(p.tau);
        fden[g] = kf2 * std::max({tau, sp.fv[g], g2});
      }
      // the normals' slopes (normal_slopes, where gated in): x, y of each channel
      float ns[3][2] = {};
      if (sloped && slopes_gate(passes, x, y))
        for (int c = 0; c < 3; ++c)
          wide_slopes([&](int xx, int yy) { return at(xx, yy).fm[3 + c]; }, x, y, image, &ns[c][0],
                      &ns[c][1]);
      std::vector<std::array<double, 3>> num(size_t(K), {0, 0, 0});
      std::vector<double> den(size_t(K), 0.0), own(size_t(K), 0.0);
      // the plane fit's sums (plane_gate), with the weights W: their moments and their squares',
      // and per channel the mean image's numerators (d = mean_p - mean_q)
      double gm[6] = {}, gu[6] = {}, gi[9] = {};
      for (int dy = -R; dy <= R; ++dy)
        for (int dx = -R; dx <= R; ++dx) {
          const int qx = x + dx, qy = y + dy;
          if (!image.contains(qx, qy)) continue;
          const Px& sq = at(qx, qy);
          if (sq.cnt == 0) continue;
          // colour: mean over the patch pairs where both pixels have a mean and a variance
          double sd = 0;
          int nv = 0;
          for (int ty = -F; ty <= F; ++ty)
            for (int tx = -F; tx <= F; ++tx) {
              const int ax = x + tx, ay = y + ty, bx = qx + tx, by = qy + ty;
              if (!image.contains(ax, ay) || !image.contains(bx, by)) continue;
              double d;
              if (!pair_term(ax, ay, bx, by, &d)) continue;
              sd += d;
              ++nv;
            }
          double arg = nv ? sd / nv : 0.0;
          double pair;  // a neighbour in a bright structure, a centre not in one (bright_match_on)
          if (bright && !lit_p && lit(qx, qy) && pair_term(x, y, qx, qy, &pair))
            arg = std::max(arg, pair);
          for (int g = 0; g < 3; ++g) {
            if (!on[g]) continue;
            const int c0 = group_first(g), c1 = group_end(g);
            double d2 = 0;
            bool equal = true;
            for (int c = c0; c < c1; ++c) {
              const double e =  // the centre's value, extrapolated for the normals
                  g == 1 ? sp.fm[c] + (double(ns[c - 3][0]) * dx + double(ns[c - 3][1]) * dy)
                         : sp.fm[c];
              equal = equal && e == sq.fm[c];
              d2 += std::pow(e - sq.fm[c], 2);
            }
            double t;
            if (equal)
              t = 0;
            else if (!std::isfinite(d2))
              t = 87;
            else
              t = (d2 - (sp.fv[g] + std::min(sp.fv[g], sq.fv[g]))) / fden[g];
            if (std::isnan(t)) t = 0;
            arg = std::max(arg, t);
          }
          double W = arg < kMaxArg ? std::exp(-std::max(arg, 0.0)) : 0.0;
          if (p.k_var > 0) {
            double vb = 0, vq = 0;
            bool known = true;
            for (int c = 0; c < 3; ++c) {
              const double a = smoothed(x, y, c);
              known = known && a >= 0 && sq.v[c] >= 0;
              vb += a;
              vq += sq.v[c];
            }
            if (known && vb + p.k_var * vq > 0) W *= vb / (vb + p.k_var * vq);
          }
          for (int j = 0; j < K; ++j) {
            const PassView& v = passes[j];
            const double c[3] = {v.at(Channel::R, qx, qy), v.at(Channel::G, qx, qy),
                                 v.at(Channel::B, qx, qy)};
            if (!std::isfinite(c[0] + c[1] + c[2])) continue;
            const Shift s = v.shift.at(qx, qy);
            const double w = W * spatial_weight(p, dx + double(s.x), dy + double(s.y));
            for (int k = 0; k < 3; ++k) num[j][k] += w * c[k];
            den[j] += w;
            if (dx == 0 && dy == 0) own[j] = w;
          }
          if (plane) {
            const double e[2] = {double(dx), double(dy)};
            const double mom[6] = {1.0, e[0], e[1], e[0] * e[0], e[0] * e[1], e[1] * e[1]};
            for (int k = 0; k < 6; ++k) {
              gm[k] += W * mom[k];
              gu[k] += W * W * mom[k];
            }
            for (int k = 0; k < 3; ++k) {
              const double dm = double(float(sp.m[k])) - double(float(sq.m[k]));
              for (int t = 0; t < 3; ++t) gi[3 * k + t] += W * (t == 0 ? 1.0 : e[t - 1]) * dm;
            }
          }
        }
      // the plane's shift of every pass's estimate per channel (0 without the plane)
      double shift[3] = {0, 0, 0};
      if (plane) {
        const double m[3] = {double(float(sp.m[0])), double(float(sp.m[1])),
                             double(float(sp.m[2]))};
        double s2[3];
        plane_spread_at(passes, x, y, m, s2);
        plane_gate_at(p.plane, K, gm, gu, gi, s2, shift);
      }
      RefSums& r = sums[size_t(y - region.y0) * region.width() + size_t(x - region.x0)];
      // strata passes with the median cap: those whose first hit differs from every other
      // pass's are not capped
      std::vector<unsigned char> distinct(size_t(K), 0);
      if (p.fold_cap == FoldCap::Median && groups.strata)
        distinct_first_hits(passes, f, x, y, distinct.data());
      for (int c = 0; c < 3; ++c) {
        // each pass's estimate in exposure units, capped at 1 or at max(1, their median)
        std::vector<double> e, byj(size_t(K), -1.0);
        for (int j = 0; j < K; ++j)
          if (den[j] > 0) {
            e.push_back(std::max(0.0, double(float(num[j][c] / den[j] - shift[c])) * p.exposure));
            byj[size_t(j)] = e.back();
          }
        double cap = 1;
        if (p.fold_cap == FoldCap::Median && !e.empty()) {
          // own_reach of each pass alone in its cell (strata), +inf for the others
          std::vector<double> own(size_t(K), INFINITY);
          if (groups.strata)
            own_reaches(groups, passes, channel_at(c), x, y, image, double(p.exposure), own.data());
          std::vector<double> s;
          for (int j = 0; j < K; ++j)
            if (byj[size_t(j)] >= 0)
              s.push_back(groups.first_round() ? std::min(byj[size_t(j)], own[size_t(j)])
                                               : byj[size_t(j)]);
          std::sort(s.begin(), s.end());
          const size_t m = s.size();
          const double med = m == 2 ? s[0] : m % 2 ? s[m / 2] : (s[m / 2 - 1] + s[m / 2]) / 2;
          cap = std::max(1.0, groups.first_round() && m >= 2 ? s[m - 2] : med);
          if (groups.on()) cap = fold_cap_cells(groups, byj.data(), 1, own.data(), cap);
        }
        size_t i = 0;
        for (int j = 0; j < K; ++j)
          if (den[j] > 0) {
            const double v = distinct[size_t(j)] ? e[i] : std::min(e[i], cap);
            r[3 * (j & 1) + c] += double(groups.weight_of(j)) * v;
            ++i;
          }
      }
      for (int j = 0; j < K; ++j)
        if (den[j] > 0) {
          r[6 + (j & 1)] += double(groups.weight_of(j));
          r[11] += double(groups.weight_of(j)) * own[j] / den[j];
        }
      for (int c = 0; c < 3; ++c) r[8 + c] = to_ldr(float(sp.m[c]), p.exposure);
    }
}

void reference_at_radius(const FilterParams& p, const std::vector<PassView>& passes, Features f,
                         const Region& image, const TileOut& out,
                         std::vector<double>* self = nullptr);

}  // namespace

namespace {
// adaptive_tile_reference without the selection; self as reference_at_radius's, blended as the
// output is.
void wide_reference(const FilterParams& p, const std::vector<PassView>& passes, Features f,
                    const Region& image, const TileOut& out, std::vector<double>* self) {
  reference_at_radius(p, passes, f, image, out, self);
  if (!p.wide()) return;
  // the noise level directly: per pixel of the 13x13 around each pixel, inside the image
  const Region o = out.region;
  const CellGroups groups = cell_groups_of(passes);
  auto rel = [&](int x, int y) {
    double r = 0;
    for (int c = 0; c < 3; ++c) {
      std::vector<double> v;
      double within = 0;  // strata cells: squared deviations from each cell's mean
      int dof = 0;
      for (const std::vector<int>& g : groups.members) {
        std::vector<double> gv;
        for (int j : g) {
          const float s = passes[size_t(j)].at(channel_at(c), x, y);
          if (std::isfinite(s)) gv.push_back(to_ldr(s, p.exposure));
        }
        double gm = 0;
        for (double s : gv) gm += s;
        gm /= std::max<size_t>(1, gv.size());
        for (double s : gv) within += (s - gm) * (s - gm);
        dof += std::max(0, int(gv.size()) - 1);
      }
      for (const PassView& pv : passes) {
        const float s = pv.at(channel_at(c), x, y);
        if (std::isfinite(s)) v.push_back(to_ldr(s, p.exposure));
      }
      if (v.size() < 2) continue;
      double m = 0, ss = 0;
      for (double s : v) m += s;
      m /= double(v.size());
      for (double s : v) ss += (s - m) * (s - m);
      if (groups.on()) {
        if (dof >= 1) r += within / (double(dof) * double(v.size())) / (m * m + 0.01);
      } else {
        r += ss / (double(v.size() - 1) * double(v.size())) / (m * m + 0.01);
      }
    }
    return r;
  };
  std::vector<float> wide(3 * size_t(o.area()));
  TileOut tw;
  tw.region = o;
  tw.stride = size_t(o.width());
  for (int c = 0; c < 3; ++c) tw.rgb[c] = wide.data() + size_t(c) * o.area();
  const FilterParams pw = p.wide_window();
  std::vector<double> wide_self;
  reference_at_radius(pw, passes, f, image, tw, self ? &wide_self : nullptr);
  for (int y = o.y0; y < o.y1; ++y)
    for (int x = o.x0; x < o.x1; ++x) {
      double s = 0;
      int n = 0;
      constexpr int R = FilterParams::kNoiseRadius;
      for (int yy = y - R; yy <= y + R; ++yy)
        for (int xx = x - R; xx <= x + R; ++xx)
          if (image.contains(xx, yy)) {
            s += rel(xx, yy);
            ++n;
          }
      const double g = wide_weight(p, float(s / n));
      for (int c = 0; c < 3; ++c) {
        float& v = out.row(c, y)[x - o.x0];
        v = float(v + g * (tw.row(c, y)[x - o.x0] - v));
      }
      if (self) {
        const size_t i = size_t(y - o.y0) * o.width() + (x - o.x0);
        (*self)[i] += g * (wide_self[i] - (*self)[i]);
      }
    }
}
}  // namespace

void feature_candidate_reference(const FilterParams& p, const std::vector<PassView>& passes,
                                 Features f, const Region& image, const TileOut& out,
                                 double* self) {
  const Region o = out.region;
  const int R = p.radius, K = int(passes.size());
  const bool on[3] = {f.albedo, f.normal, f.depth};
  auto mean = [&](int x, int y, double m[3]) {
    int cnt = 0;
    m[0] = m[1] = m[2] = 0;
    for (const PassView& v : passes) {
      const double c[3] = {v.at(Channel::R, x, y), v.at(Channel::G, x, y), v.at(Channel::B, x, y)};
      if (!std::isfinite(c[0] + c[1] + c[2])) continue;
      for (int k = 0; k < 3; ++k) m[k] += c[k];
      ++cnt;
    }
    for (int k = 0; k < 3; ++k) m[k] = cnt ? m[k] / cnt : std::nan("");
    return cnt > 0;
  };
  auto feat = [&](int x, int y, int c) {
    double s = 0;
    for (const PassView& v : passes) s += v.at(feature_channel(c), x, y);
    return s / K;
  };
  for (int y = o.y0; y < o.y1; ++y)
    for (int x = o.x0; x < o.x1; ++x) {
      double mp[3], num[3] = {0, 0, 0}, den = 0, own = 0;
      mean(x, y, mp);
      for (int dy = -R; dy <= R; ++dy)
        for (int dx = -R; dx <= R; ++dx) {
          const int qx = x + dx, qy = y + dy;
          if (!image.contains(qx, qy)) continue;
          double mq[3];
          if (!mean(qx, qy, mq)) continue;
          double w = spatial_weight(p, dx, dy);
          if (on[0]) {
            double d2 = 0;
            for (int c = 0; c < 3; ++c) d2 += std::pow(feat(x, y, c) - feat(qx, qy, c), 2);
            const double arg = d2 / p.ka;
            w *= arg < kMaxArg ? std::exp(-arg) : 0.0;
          }
          if (on[1]) {
            double d2 = 0;
            for (int c = 3; c < 6; ++c) d2 += std::pow(feat(x, y, c) - feat(qx, qy, c), 2);
            const double t = 1.0 - std::sqrt(d2) / p.nmax;
            w *= t > 0 ? t : 0.0;
          }
          if (on[2]) {
            const double a = feat(x, y, 6), b = feat(qx, qy, 6);
            const double t = 1.0 - std::fabs(a - b) / std::max(std::fabs(a), std::fabs(b)) / p.zmax;
            w *= a == b ? 1.0 : (t > 0 ? t : 0.0);
          }
          for (int c = 0; c < 3; ++c) num[c] += w * mq[c];
          den += w;
          if (dx == 0 && dy == 0) own = w;
        }
      for (int c = 0; c < 3; ++c)
        out.row(c, y)[x - o.x0] = to_ldr(float(den > 0 ? num[c] / den : mp[c]), p.exposure);
      if (self) self[size_t(y - o.y0) * o.width() + (x - o.x0)] = den > 0 ? own / den : 1.0;
    }
}

void adaptive_tile_reference(const FilterParams& p, const std::vector<PassView>& passes, Features f,
                             const Region& image, const TileOut& out) {
  const CellGroups groups = cell_groups_of(passes);
  if (!(p.select > 0.0f && passes.size() >= 2 && !out.region.empty() &&
        select_noise_known(groups, passes))) {
    wide_reference(p, passes, f, image, out, nullptr);
    return;
  }
  // both candidates over the whole blocks around the region, each block's choice as the kernel's
  const Region o = out.region, ob = select_region(o, image);
  const size_t bn = size_t(ob.area());
  std::vector<float> planes(6 * bn);
  TileOut ta, tf;
  ta.region = tf.region = ob;
  ta.stride = tf.stride = size_t(ob.width());
  for (int c = 0; c < 3; ++c) {
    ta.rgb[c] = planes.data() + size_t(c) * bn;
    tf.rgb[c] = planes.data() + size_t(3 + c) * bn;
  }
  std::vector<double> sa, sf(bn);
  wide_reference(p, passes, f, image, ta, &sa);
  feature_candidate_reference(p, passes, f, image, tf, sf.data());
  feature_noise_self_reference(p, passes, groups, f, ob, sf.data());
  std::vector<double> a(3 * bn), fo(3 * bn);
  for (size_t i = 0; i < 3 * bn; ++i) {
    a[i] = planes[i];
    fo[i] = planes[3 * bn + i];
  }
  const LdrNoise noise(passes, groups, p.exposure, ob);
  const double* const ap[3] = {a.data(), a.data() + bn, a.data() + 2 * bn};
  const double* const fp[3] = {fo.data(), fo.data() + bn, fo.data() + 2 * bn};
  std::vector<float> use;
  select_blocks<double>(p, ob, ap, sa.data(), fp, sf.data(), noise.mean, noise.var, use);
  write_blocks(ob, use, ta, tf, out);
}

namespace {

void reference_at_radius(const FilterParams& p, const std::vector<PassView>& passes, Features f,
                         const Region& image, const TileOut& out, std::vector<double>* self) {
  if (passes.size() < 2) throw Error("filter", "adaptive weights need at least 2 passes");
  const Region o = out.region;
  if (self) self->assign(size_t(o.area()), 1.0);
  const int K = int(passes.size());
  auto mean_a = [](const RefSums& r, int c) {
    const double u = r[6] + r[7];
    return u > 0 ? std::min(1.0, (r[c] + r[3 + c]) / u) : r[8 + c];
  };
  std::vector<RefSums> sums;
  if (!(p.resample > 0.0f) || cell_groups_of(passes).strata) {
    reference_sums(p, passes, f, image, o, sums);
    for (int y = o.y0; y < o.y1; ++y)
      for (int x = o.x0; x < o.x1; ++x) {
        const size_t i = size_t(y - o.y0) * o.width() + (x - o.x0);
        for (int c = 0; c < 3; ++c) out.row(c, y)[x - o.x0] = float(mean_a(sums[i], c));
        if (self) (*self)[i] = ref_self(sums[i]);
      }
    return;
  }
  // Candidates A (per half and all) and B (per half, directly), errors, blend: see filter.h.
  const int S = FilterParams::kSelectRadius, Rb = std::min(FilterParams::kResampleRadius, p.radius);
  const Region big = o.expand(S).intersect(image);
  reference_sums(p, passes, f, image, big, sums);
  const double sb = double(p.resample) / std::pow(double(K), 0.25);
  struct Cand {
    double num[2][3] = {}, gsum[2] = {}, ea = 0, eb = 0;  // B's HDR sums per half
    // per half the sums times ex and ey, and the moments sum w ex, w ey, w ex^2, w ex ey, w ey^2
    double numx[2][3] = {}, numy[2][3] = {}, mom[2][5] = {};
    double e0 = 0, e1 = 0, beta1 = 0;  // order 2: the errors of the mean and the plane, the blend
  };
  // B of half h (2: both) for channel c: the weighted mean (plane false) or the weighted plane's
  // value at the centre.
  auto bvalue = [&](const Cand& cd, int h, int c, bool plane) {
    auto sum = [&](const auto& a) { return h < 2 ? a[h] : a[0] + a[1]; };
    const double n0 = h < 2 ? cd.num[h][c] : cd.num[0][c] + cd.num[1][c];
    const double g = sum(cd.gsum);
    if (!plane) return n0 / g;
    double m[6] = {g};
    for (int k = 0; k < 5; ++k) m[1 + k] = h < 2 ? cd.mom[h][k] : cd.mom[0][k] + cd.mom[1][k];
    const double nx = h < 2 ? cd.numx[h][c] : cd.numx[0][c] + cd.numx[1][c];
    const double ny = h < 2 ? cd.numy[h][c] : cd.numy[0][c] + cd.numy[1][c];
    return plane_intercept(m, n0, nx, ny);
  };
  // The B the blend with A takes: order 0 the mean, 1 the plane, 2 the mean blended towards the
  // plane by beta1.
  auto bstar = [&](const Cand& cd, int h, int c) {
    if (p.resample_order == 0) return bvalue(cd, h, c, false);
    if (p.resample_order == 1) return bvalue(cd, h, c, true);
    const double b0 = bvalue(cd, h, c, false);
    return b0 + cd.beta1 * (bvalue(cd, h, c, true) - b0);
  };
  // B's sums over big, grown by the error sums' reach for order 2.
  const Region r2 = p.resample_order == 2 ? o.expand(2 * S).intersect(image) : big;
  // The fast kernel's skip rule (kResampleSkip): per half the largest weight an offset can have,
  // and an offset whose bound stays under that fraction of it is left out.
  bool per_pixel = false;
  for (const PassView& v : passes) per_pixel |= v.shift.per_pixel;
  auto bound = [&](int j, int dx, int dy) {
    if (per_pixel) {
      auto near = [](int d) { return std::max(0.0, std::abs(d) - 0.5); };
      return std::exp(-(near(dx) * near(dx) + near(dy) * near(dy)) / (2 * sb * sb));
    }
    const double ex = dx + double(passes[j].shift.constant.x),
                 ey = dy + double(passes[j].shift.constant.y);
    return std::exp(-(ex * ex + ey * ey) / (2 * sb * sb));
  };
  double gmax[2] = {0, 0};
  for (int j = 0; j < K; ++j)
    for (int dy = -Rb; dy <= Rb; ++dy)
      for (int dx = -Rb; dx <= Rb; ++dx) gmax[j & 1] = std::max(gmax[j & 1], bound(j, dx, dy));
  if (per_pixel) gmax[0] = gmax[1] = std::exp(-0.5 / (2 * sb * sb));
  auto skipped = [&](int j, int dx, int dy) {
    return (dx != 0 || dy != 0) && float(bound(j, dx, dy)) < kResampleSkip * float(gmax[j & 1]);
  };
  std::vector<Cand> cand(size_t(r2.area()));
  auto idx = [&](int x, int y) { return size_t(y - r2.y0) * r2.width() + size_t(x - r2.x0); };
  auto aidx = [&](int x, int y) { return size_t(y - big.y0) * big.width() + size_t(x - big.x0); };
  for (int y = r2.y0; y < r2.y1; ++y)
    for (int x = r2.x0; x < r2.x1; ++x) {
      Cand& cd = cand[idx(x, y)];
      for (int j = 0; j < K; ++j)
        for (int dy = -Rb; dy <= Rb; ++dy)
          for (int dx = -Rb; dx <= Rb; ++dx) {
            const int qx = x + dx, qy = y + dy;
            if (!image.contains(qx, qy) || skipped(j, dx, dy)) continue;
            const PassView& v = passes[j];
            const double c[3] = {v.at(Channel::R, qx, qy), v.at(Channel::G, qx, qy),
                                 v.at(Channel::B, qx, qy)};
            if (!std::isfinite(c[0] + c[1] + c[2])) continue;
            const Shift s = v.shift.at(qx, qy);
            const double ex = dx + double(s.x), ey = dy + double(s.y);
            const double w = std::exp(-(ex * ex + ey * ey) / (2 * sb * sb));
            const int h = j & 1;
            for (int k = 0; k < 3; ++k) {
              cd.num[h][k] += w * c[k];
              cd.numx[h][k] += w * ex * c[k];
              cd.numy[h][k] += w * ey * c[k];
            }
            cd.gsum[h] += w;
            const double mom[5] = {w * ex, w * ey, w * ex * ex, w * ex * ey, w * ey * ey};
            for (int k = 0; k < 5; ++k) cd.mom[h][k] += mom[k];
          }
      if (p.resample_order != 2 || !(cd.gsum[0] > 0 && cd.gsum[1] > 0)) continue;
      for (int c = 0; c < 3; ++c) {
        auto ldr = [&](double v) { return double(to_ldr(float(v), p.exposure)); };
        const double m0 = ldr(bvalue(cd, 0, c, false)), m1 = ldr(bvalue(cd, 1, c, false));
        const double q0 = ldr(bvalue(cd, 0, c, true)), q1 = ldr(bvalue(cd, 1, c, true));
        cd.e0 += rel_err2(m0, q1) + rel_err2(m1, q0);
        cd.e1 += rel_err2(q0, q1) + rel_err2(q1, q0);
      }
    }
  auto window = [&](int x, int y, auto get) {
    double e = 0;
    for (int yy = y - S; yy <= y + S; ++yy)
      for (int xx = x - S; xx <= x + S; ++xx)
        if (image.contains(xx, yy)) e += get(cand[idx(xx, yy)]);
    return e;
  };
  for (int y = big.y0; y < big.y1; ++y)
    for (int x = big.x0; x < big.x1; ++x) {
      Cand& cd = cand[idx(x, y)];
      if (p.resample_order == 2)
        cd.beta1 = blend_beta(p, window(x, y, [](const Cand& c) { return c.e0; }),
                              window(x, y, [](const Cand& c) { return c.e1; }));
      const RefSums& r = sums[aidx(x, y)];
      if (!(r[6] > 0 && r[7] > 0 && cd.gsum[0] > 0 && cd.gsum[1] > 0)) continue;
      for (int c = 0; c < 3; ++c) {
        const double a0 = std::min(1.0, r[c] / r[6]), a1 = std::min(1.0, r[3 + c] / r[7]);
        const double b0 = to_ldr(float(bstar(cd, 0, c)), p.exposure),
                     b1 = to_ldr(float(bstar(cd, 1, c)), p.exposure);
        cd.ea += rel_err2(a0, b1) + rel_err2(a1, b0);
        cd.eb += rel_err2(b0, b1) + rel_err2(b1, b0);
      }
    }
  for (int y = o.y0; y < o.y1; ++y)
    for (int x = o.x0; x < o.x1; ++x) {
      const double beta = blend_beta(p, window(x, y, [](const Cand& c) { return c.ea; }),
                                     window(x, y, [](const Cand& c) { return c.eb; }));
      const Cand& cd = cand[idx(x, y)];
      const double g = cd.gsum[0] + cd.gsum[1];
      for (int c = 0; c < 3; ++c) {
        const double av = mean_a(sums[aidx(x, y)], c);
        const double bv = g > 0 ? to_ldr(float(bstar(cd, 2, c)), p.exposure) : av;
        out.row(c, y)[x - o.x0] = float(av + beta * (bv - av));
      }
      if (self) (*self)[size_t(y - o.y0) * o.width() + (x - o.x0)] = ref_self(sums[aidx(x, y)]);
    }
}

}  // namespace

}  // namespace shiftstack::filter
