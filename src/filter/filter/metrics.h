// Image error metrics (pure compute), on planar RGB float images of equal size.
#pragma once

#include <cstddef>
#include <vector>

namespace shiftstack::filter {

struct RgbImage {
  int width = 0, height = 0;
  std::vector<float> c[3];
  void reset(int w, int h) {
    width = w;
    height = h;
    for (auto& p : c) p.assign(size_t(w) * size_t(h), 0.0f);
  }
  float& at(int ch, int x, int y) { return c[ch][size_t(y) * width + x]; }
  float at(int ch, int x, int y) const { return c[ch][size_t(y) * width + x]; }
};

// relMSE = mean over pixels and channels of (x - y)^2 / (y^2 + 0.01); `mask` (optional, one byte
// per pixel) restricts the mean to pixels where it is non-zero.
double rel_mse(const RgbImage& x, const RgbImage& ref,
               const std::vector<unsigned char>* mask = nullptr);
// SMAPE = mean |x - y| / (|x| + |y| + 0.01). A pair with a sample not finite counts as no error
// where the two are the same infinity, else as the largest (relMSE +inf, SMAPE 1), never NaN.
double smape(const RgbImage& x, const RgbImage& ref,
             const std::vector<unsigned char>* mask = nullptr);
// PSNR in dB and SSIM (Gaussian window sigma 1.5, 11 taps, K1 = 0.01, K2 = 0.03, data range 255)
// on 8-bit sRGB values of LDR images in [0, 1], averaged over channels.
double psnr8(const RgbImage& x_ldr, const RgbImage& ref_ldr,
             const std::vector<unsigned char>* mask = nullptr);
double ssim8(const RgbImage& x_ldr, const RgbImage& ref_ldr,
             const std::vector<unsigned char>* mask = nullptr);

}  // namespace shiftstack::filter
