// `shiftstack eval`: error metrics of an image against a reference, overall and on the edge mask.
#pragma once

#include <string>
#include <vector>

#include "filter/metrics.h"

namespace shiftstack::stream {

struct EvalOptions {
  std::string image, ref;
  bool ldr = false;       // tone-map both (exposure, clamp) before the linear metrics
  float exposure = 1.0f;
  bool json = false;
};

struct EvalResult {
  double rel_mse = 0, smape = 0, psnr = 0, ssim = 0;
  double edge_rel_mse = 0, edge_smape = 0, edge_psnr = 0, edge_ssim = 0;
  long edge_pixels = 0;  // 0 when the reference has no depth/normal channels
  long pixels = 0;
};

// Reads the colour of an EXR (any channel naming stream understands) into an RgbImage.
filter::RgbImage read_rgb_exr(const std::string& path);
// Pixels within one pixel of a depth (relative difference > 0.1) or normal (distance > 0.1)
// discontinuity of `ref_path`'s AOVs; empty if it has neither channel.
std::vector<unsigned char> edge_mask(const std::string& ref_path);
EvalResult evaluate(const EvalOptions& o);
std::string format_eval(const EvalResult& r, bool json);

}  // namespace shiftstack::stream
