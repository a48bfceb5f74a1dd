// The energy put back after the adaptive filter (FilterParams::restore_sigma): the excess of the
// passes' mean of LDR values over the output, spread by a normalised Gaussian and shared in
// proportion to the output. Separable row and column
// steps for the streaming sweep, and the direct 2D reference they are tested against.
#include <algorithm>
#include <cmath>
#include <vector>

#include "filter/filter.h"

namespace shiftstack::filter {

std::vector<float> restore_taps(const FilterParams& p) {
  const int R = p.restore_radius();
  std::vector<float> g(size_t(2 * R + 1));
  const double s2 = 2.0 * double(p.restore_sigma) * double(p.restore_sigma);
  for (int d = -R; d <= R; ++d) g[size_t(d + R)] = float(std::exp(-double(d * d) / s2));
  return g;
}

void restore_inputs_row(const std::vector<PassView>& passes, float exposure, int x0, int y, int w,
                        const float* const pre[3], const unsigned char* feature_led, float* ex,
                        float* lv, float* sum, float* cnt) {
  std::fill_n(ex, w, 0.0f);
  std::fill_n(lv, w, 0.0f);
  for (int c = 0; c < 3; ++c) {
    std::fill_n(sum, w, 0.0f);
    std::fill_n(cnt, w, 0.0f);
    for (const PassView& v : passes) {
      const float* r = v.row(Channel(c), y) + (x0 - v.x_origin);
      for (int x = 0; x < w; ++x) {
        const bool ok = std::isfinite(r[x]);
        sum[x] += ok ? to_ldr(r[x], exposure) : 0.0f;
        cnt[x] += ok ? 1.0f : 0.0f;
      }
    }
    const float* o = pre[c];
    for (int x = 0; x < w; ++x) {
      const bool keeps = feature_led && feature_led[x];
      ex[x] += keeps ? 0.0f : restore_excess(cnt[x] > 0.0f ? sum[x] / cnt[x] : 0.0f, o[x]);
      lv[x] += o[x];
    }
  }
}

float restore_norm(const std::vector<float>& g, int x, int n) {
  const int R = int(g.size() / 2);
  double s = 0.0;
  for (int d = -R; d <= R; ++d)
    if (x + d >= 0 && x + d < n) s += g[size_t(d + R)];
  return float(1.0 / s);
}

std::vector<float> restore_norms(const std::vector<float>& g, int n) {
  std::vector<float> norm(size_t(n > 0 ? n : 0));
  for (int x = 0; x < n; ++x) norm[size_t(x)] = restore_norm(g, x, n);
  return norm;
}

bool restore_row(const std::vector<float>& g, const float* norm, const float* in, int w,
                 float* out) {
  bool any = false;
  for (int x = 0; x < w; ++x) any |= in[x] != 0.0f;
  if (!any) return false;
  const int R = int(g.size() / 2);
  for (int x = 0; x < w; ++x) out[x] = 0.0f;
  // One tap offset at a time over the whole row: the inner loop is a plain multiply-add over
  // contiguous floats, which the compiler vectorises; the order of the sum per pixel (d from -R
  // to R) does not depend on where the row is.
  for (int d = -R; d <= R; ++d) {
    const float gd = g[size_t(d + R)];
    const int x0 = d < 0 ? -d : 0, x1 = d > 0 ? w - d : w;
    for (int x = x0; x < x1; ++x) out[x] += gd * in[x + d];
  }
  for (int x = 0; x < w; ++x) out[x] *= norm[x];
  return true;
}

bool restore_column(const std::vector<float>& g, float norm_y, const float* const* rows, int w,
                    float* out) {
  const int n = int(g.size());
  bool any = false;
  for (int i = 0; i < n; ++i) any |= rows[i] != nullptr;
  if (!any) return false;
  for (int x = 0; x < w; ++x) out[x] = 0.0f;
  for (int i = 0; i < n; ++i) {
    if (!rows[i]) continue;  // outside the image or zero: adds nothing
    const float gi = g[size_t(i)];
    const float* r = rows[i];
    for (int x = 0; x < w; ++x) out[x] += gi * r[x];
  }
  for (int x = 0; x < w; ++x) out[x] *= norm_y;
  return true;
}

void restore_finish_row(const std::vector<float>& g, float norm_y, const float* const* excess_rows,
                        const float* const* level_rows, const float* const pre[3], int w,
                        float* const out[3], float* se, float* so) {
  if (!restore_column(g, norm_y, excess_rows, w, se)) {
    for (int c = 0; c < 3; ++c) std::copy_n(pre[c], w, out[c]);
    return;
  }
  restore_column(g, norm_y, level_rows, w, so);
  for (int c = 0; c < 3; ++c)
    for (int x = 0; x < w; ++x) out[c][x] = restore_share(pre[c][x], se[x], so[x]);
}

void restore_reference(const FilterParams& p, int w, int h, const float* const mean_ldr[3],
                       const float* const pre[3], float* const out[3],
                       const unsigned char* feature_led) {
  const int R = p.restore_radius();
  const double s2 = 2.0 * double(p.restore_sigma) * double(p.restore_sigma);
  const size_t n = size_t(w) * size_t(h);
  std::vector<double> e(n, 0.0), o(n, 0.0);
  for (int c = 0; c < 3; ++c)
    for (size_t i = 0; i < n; ++i) {
      e[i] += feature_led && feature_led[i] ? 0.0 : restore_excess(mean_ldr[c][i], pre[c][i]);
      o[i] += pre[c][i];
    }
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      double se = 0.0, so = 0.0, sg = 0.0;
      for (int dy = -R; dy <= R; ++dy)
        for (int dx = -R; dx <= R; ++dx) {
          const int qx = x + dx, qy = y + dy;
          if (qx < 0 || qx >= w || qy < 0 || qy >= h) continue;
          const double g = std::exp(-double(dx * dx) / s2) * std::exp(-double(dy * dy) / s2);
          const size_t q = size_t(qy) * size_t(w) + size_t(qx);
          se += g * e[q];
          so += g * o[q];
          sg += g;
        }
      const size_t i = size_t(y) * size_t(w) + size_t(x);
      const double level = std::max(so / sg, double(FilterParams::kRestoreMinOut));
      for (int c = 0; c < 3; ++c) {
        const double v = R > 0 ? double(pre[c][i]) * (1.0 + se / sg / level) : double(pre[c][i]);
        out[c][i] = float(std::min(v, 1.0));
      }
    }
}

}  // namespace shiftstack::filter
