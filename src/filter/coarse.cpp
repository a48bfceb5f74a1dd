// The coarse level (FilterParams::coarse): the adaptive filter over the passes averaged 2x2, its
// output's low frequencies put into the full-resolution output where they differ from the
// output's own by no more than the passes' noise explains.
#include <algorithm>
#include <cmath>
#include <limits>
#include <vector>

#include "core/simd.h"
#include "filter/filter.h"
#include "kernel_common.h"

namespace shiftstack::filter {

using detail::Scratch;

Region coarse_image(const Region& image) {
  return {0, 0, (image.width() + 1) / 2, (image.height() + 1) / 2};
}

Region coarse_of(const Region& image, const Region& fine) {
  auto up = [](int v) { return (v + 1) >> 1; };  // v >= 0: ceil(v / 2)
  return {up(fine.x0 - image.x0), up(fine.y0 - image.y0), up(fine.x1 - image.x0),
          up(fine.y1 - image.y0)};
}

namespace {

// The coarse pixels whose filtered values the coarse level of `c` needs: c itself, or with a
// level below (p.levels() > 1), c grown by the two on each side that its compose reads
// (coarse_around, and their blocks' D), out to whole blocks of 2 x 2 coarse pixels, so that
// every block the level below forms lies inside. In cimage.
Region coarse_filtered(const FilterParams& p, const Region& c, const Region& cimage) {
  if (p.levels() <= 1) return c;
  const Region g = c.expand(2);
  return Region{g.x0 & ~1, g.y0 & ~1, (g.x1 + 1) & ~1, (g.y1 + 1) & ~1}.intersect(cimage);
}

int stored_channels(const PassView& v) {
  int n = 0;
  for (int c = 0; c < kNumChannels; ++c) n += v.base[c] != nullptr;
  return n;
}

// The coarse pass's shift: half the fine one where every pixel has the same whole-pixel
// footprint; unshifted where the passes' samples cover cells of the pixel (strata: the 2x2 block
// holds every cell's part of four pixels) or move per pixel (Sobol: four shifts averaged).
PassShift coarse_shift(const PassShift& s) {
  if (s.per_pixel || s.cell >= 0) return PassShift{};
  return PassShift(Shift{0.5f * s.constant.x, 0.5f * s.constant.y});
}

// The means of n blocks of 2 x 2 samples along a row (r1 the row below, or r0 again at an
// image's odd last row), finite samples only; NaN where none is.
SHIFTSTACK_CLONES void block_mean_row(int n, const float* __restrict r0, const float* __restrict r1,
                                      float* __restrict d) {
  const float nan = std::numeric_limits<float>::quiet_NaN();
  for (int X = 0; X < n; ++X) {  // [vectorised]
    const float a = r0[2 * X], b = r0[2 * X + 1], e = r1[2 * X], g = r1[2 * X + 1];
    const float ma = (a - a) == 0.0f ? 1.0f : 0.0f, mb = (b - b) == 0.0f ? 1.0f : 0.0f;
    const float me = (e - e) == 0.0f ? 1.0f : 0.0f, mg = (g - g) == 0.0f ? 1.0f : 0.0f;
    const float s = (ma > 0.0f ? a : 0.0f) + (mb > 0.0f ? b : 0.0f) + (me > 0.0f ? e : 0.0f) +
                    (mg > 0.0f ? g : 0.0f);
    const float k = ma + mb + me + mg;
    d[X] = k > 0.0f ? s / k : nan;
  }
}
// The same for a block of one column (an image's odd last column).
float block_mean_edge(float a, float e) {
  const float ma = (a - a) == 0.0f ? 1.0f : 0.0f, me = (e - e) == 0.0f ? 1.0f : 0.0f;
  const float k = ma + me;
  return k > 0.0f ? ((ma > 0.0f ? a : 0.0f) + (me > 0.0f ? e : 0.0f)) / k
                  : std::numeric_limits<float>::quiet_NaN();
}
// Sums of one pass's finite LDR values along a row relative to each pixel's first finite one
// (ref, set here from the first), and their count: where every pass has the same value, the
// sums, the mean and the deviations are exactly 0 (a mean of equal floats can be an ulp off them).
SHIFTSTACK_CLONES void ldr_sum_row(int n, float E, const float* __restrict c, float* __restrict ref,
                                   float* __restrict sum, float* __restrict cnt) {
  for (int x = 0; x < n; ++x) {  // [vectorised]
    const float v = c[x], ok = (v - v) == 0.0f ? 1.0f : 0.0f, l = to_ldr(v, E);
    const float first = ok * (cnt[x] == 0.0f ? 1.0f : 0.0f);
    ref[x] = first > 0.0f ? l : ref[x];
    sum[x] += ok > 0.0f ? l - ref[x] : 0.0f;
    cnt[x] += ok;
  }
}
SHIFTSTACK_CLONES void mean_of_row(int n, const float* __restrict sum, const float* __restrict cnt,
                                   float* __restrict mean) {
  for (int x = 0; x < n; ++x)  // [vectorised]
    mean[x] = cnt[x] > 0.0f ? sum[x] / cnt[x] : 0.0f;
}
// Squared deviations of one pass's finite LDR values from the mean along a row (both relative
// to ref).
SHIFTSTACK_CLONES void ldr_dev_row(int n, float E, const float* __restrict c,
                                   const float* __restrict ref, const float* __restrict mean,
                                   float* __restrict ss) {
  for (int x = 0; x < n; ++x) {  // [vectorised]
    const float v = c[x], ok = (v - v) == 0.0f ? 1.0f : 0.0f;
    const float d = (to_ldr(v, E) - ref[x]) - mean[x];
    ss[x] += ok > 0.0f ? d * d : 0.0f;
  }
}
// vm += the variance of the mean, ss / (n - 1) / n, where n >= 2.
SHIFTSTACK_CLONES void var_of_mean_row(int n, const float* __restrict ss,
                                       const float* __restrict cnt, float* __restrict vm) {
  for (int x = 0; x < n; ++x) {  // [vectorised]
    const float k = cnt[x];
    vm[x] += k > 1.5f ? ss[x] / ((k - 1.0f) * k) : 0.0f;
  }
}

}  // namespace

size_t coarse_scratch_bytes(const FilterParams& p, int passes, int channels, int w, int h) {
  if (!(p.coarse > 0.0f)) return 0;
  const FilterParams pc = p.coarse_level();
  const int M = p.coarse_reach();
  // the coarse pixels of the fine region and the margin
  const int cw = (w + 1) / 2 + 2 * M, ch = (h + 1) / 2 + 2 * M;
  // (the variance: 6 rows of floats, the pooled one's plane over the fine region, and the
  // working memory of gate_noise_of_mean: 6 planes, or 10 over the
  // region grown by kDetailRadius, and their rows)
  const size_t D = FilterParams::kDetailRadius, gw = size_t(w) + 2 * D,
               fine = size_t(w) * size_t(h), grown = gw * (size_t(h) + 2 * D);
  const size_t base =
      size_t(std::max(1, passes)) * size_t(channels) * size_t(cw) * size_t(ch) * sizeof(float) +
      (6 * size_t(w) + fine + std::max(6 * fine, 10 * grown) + 9 * gw) * sizeof(float) +
      std::max(detail::kNoiseRowScratch * size_t(w), 3 * gw) * sizeof(double);
  if (p.levels() <= 1)
    return base + kernel_scratch_bytes(pc, Mode::Full, passes, (w + 1) / 2, (h + 1) / 2);
  // the coarse pixels filtered (coarse_filtered: at most 3 more on each side), their C, and the
  // level below over them: its C, D, delta and V, and its own working memory
  const int fw = (w + 1) / 2 + 6, fh = (h + 1) / 2 + 6;
  return base + 3 * size_t(fw) * size_t(fh) * sizeof(float) +
         kernel_scratch_bytes(pc, Mode::Full, passes, fw, fh) +
         10 * size_t((fw + 1) / 2) * size_t((fh + 1) / 2) * sizeof(float) +
         coarse_scratch_bytes(p.coarse_next(), passes, channels, fw, fh);
}

TileWork coarse_tile(const FilterParams& p, const std::vector<PassView>& passes, Features f,
                     const Region& image, const Region& fine, const CoarseOut& out) {
  const Region cimage = coarse_image(image), c = coarse_of(image, fine).intersect(cimage);
  if (c.empty() || passes.empty()) return TileWork{};
  // The variance of the block's mean: per fine pixel the passes' variance of the mean of their
  // LDR colour, summed over RGB (finite samples; none where under 2), summed over the block's
  // pixels and divided by their count squared. Strata passes, half their cells or more with two,
  // measure it within the cells (gate_noise_of_mean): their spread across cells holds the
  // pixel's sub-pixel detail too, and a gate that took thin wires for noise put the coarse
  // level's blur on them (docs/RESULTS.md, "The coarse gate's noise: within the strata cells").
  // Other strata passes (the first round, one pass per cell, or too few cells with two) take
  // each channel's variance over all passes as the first round's detail rule leaves it
  // (gate_noise_of_mean too): where the spread continues along a line it is detail, and the
  // median of the variances around is the noise.
  const int K = int(passes.size());
  const float E = p.exposure;
  bool noisy = false;
  const int fx0 = 2 * c.x0, fn = std::min(image.width(), 2 * c.x1) - fx0;
  Scratch<float> rows(6 * size_t(fn));
  float *vm = rows.data(), *sum = vm + fn, *cnt = sum + fn, *mean = cnt + fn, *ss = mean + fn,
        *ref = ss + fn;
  // the fine pixels of c: the variance of the mean per pixel, where the cells or the first
  // round's rule measure it
  const Region G{image.x0 + fx0, image.y0 + 2 * c.y0, image.x0 + fx0 + fn,
                 std::min(image.y1, image.y0 + 2 * c.y1)};
  Scratch<float> gate(size_t(G.area()));
  const bool pooled = detail::gate_noise_of_mean(passes, E, image, G, gate.data());
  for (int Y = c.y0; Y < c.y1; ++Y) {
    const int fy = image.y0 + 2 * Y, ny = fy + 1 < image.y1 ? 2 : 1;
    std::fill_n(vm, fn, 0.0f);
    if (pooled) {
      for (int by = 0; by < ny; ++by)
        for (int x = 0; x < fn; ++x) vm[x] += gate[size_t(fy + by - G.y0) * fn + size_t(x)];
    } else {
      for (int by = 0; by < ny; ++by)
        for (Channel ch : {Channel::R, Channel::G, Channel::B}) {
          std::fill_n(sum, 2 * size_t(fn), 0.0f);
          std::fill_n(ss, 2 * size_t(fn), 0.0f);  // and ref
          auto at = [&](int j) {  // pass j's row from the region's first fine column
            const PassView& v = passes[size_t(j)];
            return v.row(ch, fy + by) + (image.x0 + fx0 - v.x_origin);
          };
          for (int j = 0; j < K; ++j) ldr_sum_row(fn, E, at(j), ref, sum, cnt);
          mean_of_row(fn, sum, cnt, mean);
          for (int j = 0; j < K; ++j) ldr_dev_row(fn, E, at(j), ref, mean, ss);
          var_of_mean_row(fn, ss, cnt, vm);
        }
    }
    float* vr = out.var + size_t(Y - c.y0) * out.stride;
    const float inv = 1.0f / float(ny * ny * 4), inv1 = 1.0f / float(ny * ny);
    const int pairs = fn / 2;
    for (int X = 0; X < pairs; ++X) vr[X] = (vm[2 * X] + vm[2 * X + 1]) * inv;
    if (pairs < c.width()) vr[pairs] = vm[2 * pairs] * inv1;  // the image's odd last column
    for (int X = 0; X < c.width(); ++X) noisy = noisy || vr[X] > 0.0f;
  }
  // Where every pass agrees on every pixel's LDR colour (a region of one colour, a light that
  // clips), V is 0 and the gate leaves the output as it is whatever C: C is not formed (an exact
  // shortcut, as the kernels' are: off with p.shortcuts false).
  if (!noisy && p.shortcuts) {
    for (int Y = c.y0; Y < c.y1; ++Y)
      for (int k = 0; k < 3; ++k)
        std::fill_n(out.rgb[k] + size_t(Y - c.y0) * out.stride, c.width(), 0.0f);
    TileWork none;
    none.constant_colour = true;
    return none;
  }
  const FilterParams pc = p.coarse_level();
  const Region cw = c.expand(p.coarse_reach()).intersect(cimage);
  const int ww = cw.width();
  const size_t area = size_t(cw.area());
  const int nch = stored_channels(passes[0]);
  Scratch<float> buf(size_t(K) * size_t(nch) * area);
  std::vector<PassView> cv(static_cast<size_t>(K));
  const int full = std::min(cw.x1, image.width() / 2);  // blocks of two columns: [cw.x0, full)
  for (int j = 0; j < K; ++j) {
    const PassView& v = passes[size_t(j)];
    PassView& o = cv[size_t(j)];
    o.row_stride = size_t(ww);
    o.ring_rows = cw.height();
    o.y_origin = cw.y0;
    o.x_origin = cw.x0;
    o.rows = cw;
    o.shift = coarse_shift(v.shift);
    int slot = 0;
    for (int ch = 0; ch < kNumChannels; ++ch) {
      if (!v.base[ch]) continue;
      float* dst = buf.data() + (size_t(j) * size_t(nch) + size_t(slot++)) * area;
      o.base[ch] = dst;
      for (int Y = cw.y0; Y < cw.y1; ++Y) {
        const int fy = image.y0 + 2 * Y;
        const float* r0 = v.row(Channel(ch), fy) + (image.x0 - v.x_origin);
        const float* r1 =
            fy + 1 < image.y1 ? v.row(Channel(ch), fy + 1) + (image.x0 - v.x_origin) : r0;
        float* d = dst + size_t(Y - cw.y0) * size_t(ww);  // coarse column cw.x0
        if (full > cw.x0) block_mean_row(full - cw.x0, r0 + 2 * cw.x0, r1 + 2 * cw.x0, d);
        if (full < cw.x1)  // the image's odd last column
          d[full - cw.x0] = block_mean_edge(r0[2 * full], r1[2 * full]);
      }
    }
  }
  if (p.levels() <= 1) {
    TileOut o;
    o.region = c;
    o.stride = out.stride;
    for (int k = 0; k < 3; ++k) o.rgb[k] = out.rgb[k];
    TileWork w = adaptive_tile(pc, cv, f, cimage, o);
    if (!w.constant_colour) w.coarse_pixels = double(c.area());
    return w;
  }
  // The levels below: this level's output over cf, then the level below, coarse_tile on the
  // coarse passes, over cf's blocks (q), composed into it as the sweep composes this level into
  // the fine output (coarse_delta_row per row of q, coarse_compose_row per row of c).
  const Region cf = coarse_filtered(p, c, cimage);
  const int fw = cf.width();
  const size_t fa = size_t(cf.area());
  Scratch<float> cbuf(3 * fa);
  TileOut o;
  o.region = cf;
  o.stride = size_t(fw);
  for (int k = 0; k < 3; ++k) o.rgb[k] = cbuf.data() + size_t(k) * fa;
  TileWork work = adaptive_tile(pc, cv, f, cimage, o);
  const FilterParams pn = p.coarse_next();
  const Region q = coarse_of(cimage, cf).intersect(coarse_image(cimage));
  const int qw = q.width();
  const size_t qa = size_t(q.area());
  Scratch<float> qbuf(10 * qa);  // C 0-2, D 3-5, delta 6-8, V 9
  auto qrow = [&](int k, int Y) { return qbuf.data() + size_t(k) * qa + size_t(Y - q.y0) * qw; };
  auto crow = [&](int k, int y, int x) {
    return cbuf.data() + size_t(k) * fa + size_t(y - cf.y0) * fw + (x - cf.x0);
  };
  CoarseOut qo;
  for (int k = 0; k < 3; ++k) qo.rgb[k] = qrow(k, q.y0);
  qo.var = qrow(9, q.y0);
  qo.stride = size_t(qw);
  const TileWork below = coarse_tile(pn, cv, f, cimage, cf, qo);
  work.coarse_pixels = (work.constant_colour ? 0.0 : double(c.area())) + below.coarse_pixels;
  for (int Y = q.y0; Y < q.y1; ++Y) {
    const int y = 2 * Y;
    const bool two = y + 1 < cimage.y1;
    const float* f0[3] = {crow(0, y, 2 * q.x0), crow(1, y, 2 * q.x0), crow(2, y, 2 * q.x0)};
    const float* f1[3] = {two ? crow(0, y + 1, 2 * q.x0) : nullptr,
                          two ? crow(1, y + 1, 2 * q.x0) : nullptr,
                          two ? crow(2, y + 1, 2 * q.x0) : nullptr};
    const float* cq[3] = {qrow(0, Y), qrow(1, Y), qrow(2, Y)};
    float* d[3] = {qrow(3, Y), qrow(4, Y), qrow(5, Y)};
    float* l[3] = {qrow(6, Y), qrow(7, Y), qrow(8, Y)};
    coarse_delta_range(pn, cimage.width(), q.x0, q.x1, f0, two ? f1 : nullptr, cq, qrow(9, Y), d,
                       l);
  }
  for (int Y = c.y0; Y < c.y1; ++Y) {
    int ys[2];
    coarse_around(Y, cimage.height(), ys);
    const float *dr[2][3], *lr[2][3];
    for (int r = 0; r < 2; ++r)
      for (int k = 0; k < 3; ++k) {
        dr[r][k] = qrow(3 + k, ys[r]);
        lr[r][k] = qrow(6 + k, ys[r]);
      }
    const float* pre[3] = {crow(0, Y, c.x0), crow(1, Y, c.x0), crow(2, Y, c.x0)};
    float* o3[3];
    for (int k = 0; k < 3; ++k) o3[k] = out.rgb[k] + size_t(Y - c.y0) * out.stride;
    coarse_compose_range(cimage.width(), Y, c.x0, c.x1, pre, q.x0, dr, lr, o3);
  }
  return work;
}

void coarse_delta_range(const FilterParams& p, int fine_w, int X0, int X1, const float* const f0[3],
                        const float* const f1[3], const float* const c[3], const float* var,
                        float* const d[3], float* const delta[3]) {
  const float k = p.coarse;
  for (int X = X0; X < X1; ++X) {
    const int x = 2 * X, nx = x + 1 < fine_w ? 2 : 1, i = X - X0, xi = x - 2 * X0;
    float dv[3], t = 0.0f;
    for (int ch = 0; ch < 3; ++ch) {
      float s = 0.0f;
      for (int b = 0; b < nx; ++b) s += f0[ch][xi + b] + (f1 ? f1[ch][xi + b] : 0.0f);
      dv[ch] = s / float(nx * (f1 ? 2 : 1));
      const float l = c[ch][i] - dv[ch];
      t += l * l;
    }
    const float v = k * var[i];
    // exp(-t / v): 1 where the two agree, 0 where they differ by far more than the noise of the
    // block's mean explains (and where the passes measure none)
    const float a = t / v, g = v > 0.0f && a < 87.0f ? detail::exp_neg(a) : 0.0f;  // NaN: 0
    for (int ch = 0; ch < 3; ++ch) {
      d[ch][i] = dv[ch];
      delta[ch][i] = g > 0.0f ? g * (c[ch][i] - dv[ch]) : 0.0f;
    }
  }
}

void coarse_delta_row(const FilterParams& p, int fine_w, const float* const f0[3],
                      const float* const f1[3], const float* const c[3], const float* var,
                      float* const d[3], float* const delta[3]) {
  coarse_delta_range(p, fine_w, 0, (fine_w + 1) / 2, f0, f1, c, var, d, delta);
}

namespace {

// One coarse row's side of n intervals: per interval k its fine pixel rows.p[.][2k] (the odd or
// the even ones of the run: stride 2) guided against coarse pixel k of the row (rows.d, rows.delta:
// unit stride), b times the guide weight times delta added to a0..a2[2k].
struct ComposeRows {
  const float* p[3];      // the fine pixels, from the run's first
  const float* d[3];      // the coarse row's block means, from the first pixel's coarse column
  const float* delta[3];  // its gated differences, likewise
};
SHIFTSTACK_CLONES void compose_side(int n, float b, ComposeRows rows, float* __restrict a0,
                                    float* __restrict a1, float* __restrict a2) {
  const float inv_s2 = 1.0f / (FilterParams::kCoarseGuide * FilterParams::kCoarseGuide);
  // the loads need no restrict: the stores are into a0, a1, a2 alone
  const float *p0 = rows.p[0], *p1 = rows.p[1], *p2 = rows.p[2];
  const float *d0 = rows.d[0], *d1 = rows.d[1], *d2 = rows.d[2];
  const float *l0 = rows.delta[0], *l1 = rows.delta[1], *l2 = rows.delta[2];
  for (int k = 0; k < n; ++k) {  // [vectorised]
    const float e0 = p0[2 * k] - d0[k], e1 = p1[2 * k] - d1[k], e2 = p2[2 * k] - d2[k];
    float dist = e0 * e0 / (d0[k] * d0[k] + 0.01f);
    dist += e1 * e1 / (d1[k] * d1[k] + 0.01f);
    dist += e2 * e2 / (d2[k] * d2[k] + 0.01f);
    // a 0/1 factor, not a select on the exp_neg result (which GCC leaves scalar in the AVX
    // clones): b e times 1, or b times 0 (+0; NaN: 0)
    const float a = dist * inv_s2, ok = a < 87.0f ? 1.0f : 0.0f;
    const float w = b * detail::exp_neg(a < 87.0f ? a : 0.0f) * ok;
    a0[2 * k] += w * l0[k];
    a1[2 * k] += w * l1[k];
    a2[2 * k] += w * l2[k];
  }
}
// The coarse level's share of one fine pixel x (where both coarse pixels around it may be the
// same one, at the image's ends: coarse_around), added to acc: compose_side for that pixel alone,
// once per coarse pixel around it, in the runs' order. pre points at fine column x0, d_rows and
// delta_rows at coarse column X0.
void compose_pixel(int fine_w, int x, int x0, int X0, float wy0, float wy1,
                   const float* const pre[3], const float* const d_rows[2][3],
                   const float* const delta_rows[2][3], float acc[3]) {
  const float wx1 = x % 2 == 0 ? 0.75f : 0.25f, wx0 = 1.0f - wx1;
  int xs[2];
  coarse_around(x, fine_w, xs);
  for (int r = 0; r < 2; ++r)
    for (int s = 0; s < 2; ++s) {
      ComposeRows rows;
      for (int ch = 0; ch < 3; ++ch) {
        rows.p[ch] = pre[ch] + (x - x0);
        rows.d[ch] = d_rows[r][ch] + (xs[s] - X0);
        rows.delta[ch] = delta_rows[r][ch] + (xs[s] - X0);
      }
      compose_side(1, (r == 0 ? wy0 : wy1) * (s == 0 ? wx0 : wx1), rows, acc, acc + 1, acc + 2);
    }
}
// out = clamp(pre + acc, 0, 1) along a run; in place (out == pre) apart, so that neither needs a
// run-time alias check (which fails, and leaves the loop scalar, where they are the same).
SHIFTSTACK_CLONES void compose_out(int n, const float* __restrict acc, const float* __restrict pre,
                                   float* __restrict out) {
  for (int x = 0; x < n; ++x) out[x] = std::clamp(pre[x] + acc[x], 0.0f, 1.0f);  // [vectorised]
}
SHIFTSTACK_CLONES void compose_in_place(int n, const float* __restrict acc, float* __restrict io) {
  for (int x = 0; x < n; ++x) io[x] = std::clamp(io[x] + acc[x], 0.0f, 1.0f);  // [vectorised]
}

}  // namespace

void coarse_compose_range(int fine_w, int fy, int x0, int x1, const float* const pre[3], int X0,
                          const float* const d_rows[2][3], const float* const delta_rows[2][3],
                          float* const out[3]) {
  // the bilinear weights of the coarse pixels on either side (coarse_around)
  const float wy1 = fy % 2 == 0 ? 0.75f : 0.25f, wy0 = 1.0f - wy1;
  // Fine pixels 2k + 1 and 2k + 2 lie between coarse columns k and k + 1 (weights 3/4, 1/4 and
  // 1/4, 3/4), for k < n; pixel 0 and those past 2n are the ends. The intervals [k0, k1) whose
  // two pixels are both in [x0, x1) go in chunks of kRun, the sums in acc (fine pixel 2 k + 1 + i
  // at acc[.][i] from the chunk's first k), in the order of compose_pixel: row 0 left, row 0
  // right, row 1 left, row 1 right; the pixels of [x0, x1) outside them one at a time.
  constexpr int kRun = 128;
  const int n = std::max(0, (fine_w - 1) / 2);
  const int k0 = x0 / 2, k1 = std::max(k0, std::min(n, (x1 - 1) / 2));
  float acc[3][2 * kRun];
  for (int ka = k0; ka < k1; ka += kRun) {
    const int m = std::min(kRun, k1 - ka), f0 = 2 * ka + 1;
    for (auto& a : acc) std::fill(a, a + 2 * m, 0.0f);
    for (int r = 0; r < 2; ++r) {
      const float by = r == 0 ? wy0 : wy1;
      for (int s = 0; s < 2; ++s)
        for (int odd = 0; odd < 2; ++odd) {  // odd: fine pixels 2k + 1, else 2k + 2
          ComposeRows rows;
          for (int ch = 0; ch < 3; ++ch) {
            rows.p[ch] = pre[ch] + (f0 + (1 - odd) - x0);
            rows.d[ch] = d_rows[r][ch] + (ka + s - X0);
            rows.delta[ch] = delta_rows[r][ch] + (ka + s - X0);
          }
          const float bx = (odd == 1) == (s == 0) ? 0.75f : 0.25f;
          compose_side(m, by * bx, rows, acc[0] + (1 - odd), acc[1] + (1 - odd),
                       acc[2] + (1 - odd));
        }
    }
    for (int ch = 0; ch < 3; ++ch) {
      if (out[ch] == pre[ch])
        compose_in_place(2 * m, acc[ch], out[ch] + (f0 - x0));
      else
        compose_out(2 * m, acc[ch], pre[ch] + (f0 - x0), out[ch] + (f0 - x0));
    }
  }
  // the pixels the runs left: before 2 k0 + 1 and from 2 k1 + 1 on
  const int run0 = 2 * k0 + 1, run1 = k1 > k0 ? 2 * k1 + 1 : run0;
  for (int x = x0; x < x1; ++x) {
    if (x == run0 && run1 > run0) {
      x = run1 - 1;
      continue;
    }
    float a[3] = {0.0f, 0.0f, 0.0f};
    compose_pixel(fine_w, x, x0, X0, wy0, wy1, pre, d_rows, delta_rows, a);
    for (int ch = 0; ch < 3; ++ch)
      out[ch][x - x0] = std::clamp(pre[ch][x - x0] + a[ch], 0.0f, 1.0f);
  }
}

void coarse_compose_row(int fine_w, int fy, const float* const pre[3],
                        const float* const d_rows[2][3], const float* const delta_rows[2][3],
                        float* const out[3]) {
  coarse_compose_range(fine_w, fy, 0, fine_w, pre, 0, d_rows, delta_rows, out);
}

void coarse_reference(const FilterParams& p, const std::vector<PassView>& passes, Features f,
                      const Region& image, const float* const pre[3], float* const out[3]) {
  const int W = image.width(), H = image.height();
  const Region ci = coarse_image(image);
  const int cw = ci.width(), chh = ci.height();
  const FilterParams pc = p.coarse_level();
  const int K = int(passes.size());
  const double E = p.exposure;
  // the passes averaged over 2x2 blocks (finite samples), in double
  std::vector<std::vector<float>> planes(size_t(K) * kNumChannels);
  std::vector<PassView> cv(static_cast<size_t>(K));
  for (int j = 0; j < K; ++j) {
    const PassView& v = passes[size_t(j)];
    PassView& o = cv[size_t(j)];
    o.row_stride = size_t(cw);
    o.ring_rows = chh;
    o.rows = ci;
    o.shift = coarse_shift(v.shift);
    for (int ch = 0; ch < kNumChannels; ++ch) {
      if (!v.base[ch]) continue;
      auto& pl = planes[size_t(j) * kNumChannels + size_t(ch)];
      pl.assign(size_t(cw) * size_t(chh), 0.0f);
      for (int Y = 0; Y < chh; ++Y)
        for (int X = 0; X < cw; ++X) {
          double s = 0.0;
          int n = 0;
          for (int y = 2 * Y; y < std::min(H, 2 * Y + 2); ++y)
            for (int x = 2 * X; x < std::min(W, 2 * X + 2); ++x) {
              const float a = v.at(Channel(ch), image.x0 + x, image.y0 + y);
              if (std::isfinite(a)) s += a, ++n;
            }
          pl[size_t(Y) * cw + X] = n ? float(s / n) : std::numeric_limits<float>::quiet_NaN();
        }
      o.base[ch] = pl.data();
    }
  }
  // the coarse filter over the whole coarse image (the fast kernel, tested against its own
  // reference elsewhere: its results do not depend on the tiling)
  std::vector<float> C(3 * size_t(cw) * chh);
  TileOut to;
  to.region = ci;
  to.stride = size_t(cw);
  for (int k = 0; k < 3; ++k) to.rgb[k] = C.data() + size_t(k) * cw * chh;
  adaptive_tile(pc, cv, f, ci, to);
  if (p.levels() > 1) {  // the levels below, into C
    const std::vector<float> c0(C);
    const float* cp[3];
    float* co[3];
    for (int k = 0; k < 3; ++k) {
      cp[k] = c0.data() + size_t(k) * cw * chh;
      co[k] = C.data() + size_t(k) * cw * chh;
    }
    coarse_reference(p.coarse_next(), cv, f, ci, cp, co);
  }
  // strata passes, half their cells or more with two passes: the variance within the cells (by
  // the passes' cell numbers; a pass of none, the whole-pixel pass of an odd N, and the passes of
  // a cell of one, in the mean alone)
  std::vector<std::vector<int>> cells;
  for (int j = 0; j < K; ++j) {
    const int c = passes[size_t(j)].shift.cell;
    if (c < 0) continue;
    size_t k = 0;
    while (k < cells.size() && passes[size_t(cells[k][0])].shift.cell != c) ++k;
    if (k == cells.size()) cells.emplace_back();
    cells[k].push_back(j);
  }
  size_t two = 0;
  for (const std::vector<int>& m : cells) two += m.size() >= 2;
  // where at least half the cells, and two of them (every cell where there are fewer), hold two
  // passes or more
  const bool within =
      two > 0 && two >= std::min(cells.size(), std::max<size_t>(2, (cells.size() + 1) / 2));
  // other strata passes (the first round, or too few cells with two): each channel's variance
  // over all passes after the first round's detail rule
  const bool by_rule = !cells.empty() && !within && K >= 2;
  // per coarse pixel: the block's mean of the output (D), the variance of the block's mean, and
  // the gated difference
  std::vector<double> D(3 * size_t(cw) * chh), L(3 * size_t(cw) * chh);
  for (int Y = 0; Y < chh; ++Y)
    for (int X = 0; X < cw; ++X) {
      const size_t i = size_t(Y) * cw + X;
      double vs = 0.0, dv[3] = {0, 0, 0};
      int px = 0;
      for (int y = 2 * Y; y < std::min(H, 2 * Y + 2); ++y)
        for (int x = 2 * X; x < std::min(W, 2 * X + 2); ++x) {
          ++px;
          for (int k = 0; k < 3; ++k) dv[k] += pre[k][size_t(y) * W + x];
          for (Channel ch : {Channel::R, Channel::G, Channel::B}) {
            auto ldr = [&](int j, double* u) {
              const float a = passes[size_t(j)].at(ch, image.x0 + x, image.y0 + y);
              *u = to_ldr(a, float(E));
              return std::isfinite(a);
            };
            if (by_rule) {
              int n = 0;
              for (int j = 0; j < K; ++j)
                n += std::isfinite(passes[size_t(j)].at(ch, image.x0 + x, image.y0 + y));
              const double d = detail::detail_ldr_variance_reference(passes, E, image, image.x0 + x,
                                                                     image.y0 + y, ch);
              if (d > 0.0) vs += d / n;
              continue;
            }
            if (within) {
              double ss = 0.0, dof = 0.0, n = 0.0;
              for (const std::vector<int>& m : cells) {
                std::vector<double> l;
                for (int j : m)
                  if (double u; ldr(j, &u)) l.push_back(u);
                n += double(l.size());
                if (l.size() < 2) continue;
                double cm = 0.0;
                for (double u : l) cm += u;
                cm /= double(l.size());
                for (double u : l) ss += (u - cm) * (u - cm);
                dof += double(l.size() - 1);
              }
              for (int j = 0; j < K; ++j)
                if (double u; passes[size_t(j)].shift.cell < 0 && ldr(j, &u)) n += 1.0;
              if (dof > 0.0) vs += ss / dof / n;
              continue;
            }
            std::vector<double> l;
            for (int j = 0; j < K; ++j) {
              const float a = passes[size_t(j)].at(ch, image.x0 + x, image.y0 + y);
              if (std::isfinite(a)) l.push_back(to_ldr(a, float(E)));
            }
            if (l.size() < 2) continue;
            double m = 0.0, ss = 0.0;
            for (double u : l) m += u;
            m /= double(l.size());
            for (double u : l) ss += (u - m) * (u - m);
            vs += ss / double(l.size() - 1) / double(l.size());
          }
        }
      vs /= double(px) * px;
      double t = 0.0;
      for (int k = 0; k < 3; ++k) {
        dv[k] /= px;
        const double l = C[size_t(k) * cw * chh + i] - dv[k];
        t += l * l;
      }
      const double v = double(p.coarse) * vs, g = v > 0.0 && t / v < 87.0 ? std::exp(-t / v) : 0.0;
      for (int k = 0; k < 3; ++k) {
        D[size_t(k) * cw * chh + i] = dv[k];
        L[size_t(k) * cw * chh + i] = g > 0.0 ? g * (C[size_t(k) * cw * chh + i] - dv[k]) : 0.0;
      }
    }
  // per fine pixel: the bilinear weights of the four coarse pixels around its centre (clamped at
  // the image's border) times the guide, the output's agreement with each one's D
  const double s2 = double(FilterParams::kCoarseGuide) * FilterParams::kCoarseGuide;
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x) {
      const double u = (x + 0.5) / 2 - 0.5, w = (y + 0.5) / 2 - 0.5;
      const int X0 = int(std::floor(u)), Y0 = int(std::floor(w));
      const double fx = u - X0, fy = w - Y0;
      double acc[3] = {0, 0, 0};
      for (int r = 0; r < 2; ++r)
        for (int s = 0; s < 2; ++s) {
          const int X = std::clamp(X0 + s, 0, cw - 1), Y = std::clamp(Y0 + r, 0, chh - 1);
          const double b = (r ? fy : 1 - fy) * (s ? fx : 1 - fx);
          const size_t i = size_t(Y) * cw + X;
          double dist = 0.0;
          for (int k = 0; k < 3; ++k) {
            const double dq = D[size_t(k) * cw * chh + i], e = pre[k][size_t(y) * W + x] - dq;
            dist += e * e / (dq * dq + 0.01);
          }
          const double g = dist / s2 < 87.0 ? b * std::exp(-dist / s2) : 0.0;
          for (int k = 0; k < 3; ++k) acc[k] += g * L[size_t(k) * cw * chh + i];
        }
      for (int k = 0; k < 3; ++k)
        out[k][size_t(y) * W + x] = float(std::clamp(pre[k][size_t(y) * W + x] + acc[k], 0.0, 1.0));
    }
}

}  // namespace shiftstack::filter
