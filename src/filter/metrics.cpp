#include "filter/metrics.h"

#include <algorithm>
#include <cmath>

#include "core/error.h"
#include "filter/filter.h"

namespace shiftstack::filter {

namespace {
void check(const RgbImage& a, const RgbImage& b) {
  if (a.width != b.width || a.height != b.height)
    throw Error("metrics", "images differ in size: " + std::to_string(a.width) + "x" +
                               std::to_string(a.height) + " vs " + std::to_string(b.width) + "x" +
                               std::to_string(b.height));
}
bool in_mask(const std::vector<unsigned char>* m, size_t i) {
  return !m || (*m)[i] != 0;
}

std::vector<double> to8(const std::vector<float>& v) {
  std::vector<double> o(v.size());
  for (size_t i = 0; i < v.size(); ++i) o[i] = double(srgb8(v[i]));
  return o;
}

// Separable Gaussian blur with zero padding normalised at the borders (same-size output).
std::vector<double> blur(const std::vector<double>& v, int w, int h) {
  constexpr int R = 5;
  double k[2 * R + 1], s = 0;
  for (int i = -R; i <= R; ++i) s += k[i + R] = std::exp(-i * i / (2 * 1.5 * 1.5));
  for (auto& x : k) x /= s;
  std::vector<double> t(v.size()), o(v.size());
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      double a = 0, ws = 0;
      for (int i = -R; i <= R; ++i)
        if (x + i >= 0 && x + i < w) {
          a += k[i + R] * v[size_t(y) * w + x + i];
          ws += k[i + R];
        }
      t[size_t(y) * w + x] = a / ws;
    }
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      double a = 0, ws = 0;
      for (int i = -R; i <= R; ++i)
        if (y + i >= 0 && y + i < h) {
          a += k[i + R] * t[size_t(y + i) * w + x];
          ws += k[i + R];
        }
      o[size_t(y) * w + x] = a / ws;
    }
  return o;
}
}  // namespace

namespace {
// Mean over channels and (masked) pixels of f(x, y).
template <class F>
double masked_mean(const RgbImage& x, const RgbImage& ref, const std::vector<unsigned char>* mask,
                   F f) {
  check(x, ref);
  double s = 0;
  size_t n = 0;
  for (int c = 0; c < 3; ++c)
    for (size_t i = 0; i < x.c[c].size(); ++i) {
      if (!in_mask(mask, i)) continue;
      s += f(double(x.c[c][i]), double(ref.c[c][i]));
      ++n;
    }
  return n ? s / double(n) : 0.0;
}
}  // namespace

// A pair of samples of which one is not finite: the same value (two infinities of one sign) is no
// error, any other pair the largest (relMSE's +inf, SMAPE's 1, its limit as a sample goes to
// infinity), where the plain formulas would give NaN (inf / inf, NaN) and take the mean with them.
double rel_mse(const RgbImage& x, const RgbImage& ref, const std::vector<unsigned char>* mask) {
  return masked_mean(x, ref, mask, [](double a, double y) {
    if (!std::isfinite(a) || !std::isfinite(y)) return a == y ? 0.0 : INFINITY;
    return (a - y) * (a - y) / (y * y + 0.01);
  });
}

double smape(const RgbImage& x, const RgbImage& ref, const std::vector<unsigned char>* mask) {
  return masked_mean(x, ref, mask, [](double a, double b) {
    if (!std::isfinite(a) || !std::isfinite(b)) return a == b ? 0.0 : 1.0;
    return std::abs(a - b) / (std::abs(a) + std::abs(b) + 0.01);
  });
}

double psnr8(const RgbImage& x, const RgbImage& ref, const std::vector<unsigned char>* mask) {
  check(x, ref);
  double s = 0;
  size_t n = 0;
  for (int c = 0; c < 3; ++c) {
    const auto a = to8(x.c[c]), b = to8(ref.c[c]);
    for (size_t i = 0; i < a.size(); ++i) {
      if (!in_mask(mask, i)) continue;
      s += (a[i] - b[i]) * (a[i] - b[i]);
      ++n;
    }
  }
  const double mse = n ? s / double(n) : 0.0;
  return mse > 0 ? 10.0 * std::log10(255.0 * 255.0 / mse) : INFINITY;
}

double ssim8(const RgbImage& x, const RgbImage& ref, const std::vector<unsigned char>* mask) {
  check(x, ref);
  const int w = x.width, h = x.height;
  const double C1 = (0.01 * 255) * (0.01 * 255), C2 = (0.03 * 255) * (0.03 * 255);
  double total = 0;
  size_t n = 0;
  for (int c = 0; c < 3; ++c) {
    const auto a = to8(x.c[c]), b = to8(ref.c[c]);
    std::vector<double> aa(a.size()), bb(a.size()), ab(a.size());
    for (size_t i = 0; i < a.size(); ++i) {
      aa[i] = a[i] * a[i];
      bb[i] = b[i] * b[i];
      ab[i] = a[i] * b[i];
    }
    const auto ma = blur(a, w, h), mb = blur(b, w, h), saa = blur(aa, w, h), sbb = blur(bb, w, h),
               sab = blur(ab, w, h);
    // Like scikit-image, average only where the 11x11 window lies inside the image.
    const int pad = (w > 10 && h > 10) ? 5 : 0;
    for (size_t i = 0; i < a.size(); ++i) {
      const int px = int(i % size_t(w)), py = int(i / size_t(w));
      if (px < pad || py < pad || px >= w - pad || py >= h - pad) continue;
      if (!in_mask(mask, i)) continue;
      const double va = saa[i] - ma[i] * ma[i], vb = sbb[i] - mb[i] * mb[i],
                   cov = sab[i] - ma[i] * mb[i];
      total += ((2 * ma[i] * mb[i] + C1) * (2 * cov + C2)) /
               ((ma[i] * ma[i] + mb[i] * mb[i] + C1) * (va + vb + C2));
      ++n;
    }
  }
  return n ? total / double(n) : 1.0;
}

}  // namespace shiftstack::filter
