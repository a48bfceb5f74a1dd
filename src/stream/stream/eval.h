// `shiftstack eval`: error metrics of an image against a reference, overall and on the edge mask.
#pragma once

#include <string>
#include <vector>

#include "filter/metrics.h"
#include "stream/pass_io.h"

namespace shiftstack::stream {

struct EvalOptions {
  std::string image, ref;
  bool ldr = false;  // tone-map both (exposure, clamp) before the linear metrics
  float exposure = 1.0f;
  bool json = false;
  std::string edges;  // take the edge mask from this EXR's depth/normals (default: the reference)
};

struct EvalResult {
  double rel_mse = 0, smape = 0, psnr = 0, ssim = 0;
  double edge_rel_mse = 0, edge_smape = 0, edge_psnr = 0, edge_ssim = 0;
  long edge_pixels = 0;  // 0 when the reference has no depth/normal channels
  long pixels = 0;
  long nonfinite = 0;  // the image's NaN / Inf colour samples (reported, not fixed)
  int nonfinite_x = -1, nonfinite_y = -1;  // the first of them
  double ref_noise_relmse = -1;            // of the reference, for the metric used (-1: unknown)
  // With `ldr`: Reference::ldr_bias_relmse and where (-1: unknown, or not `ldr`).
  double ref_bias_relmse = -1;
  int ref_bias_x = -1, ref_bias_y = -1;
};

// A reference image: an EXR file, or >= 2 unshifted passes of one render, a folder of pass_*.exr
// or a passes.json (passes from another renderer; shifts [0, 0]): their mean is the reference,
// and two halves of it estimate its own remaining noise. A non-finite colour sample in any of
// them is refused (an Error naming the file and the first such pixel).
struct Reference {
  std::string path;
  filter::RgbImage hdr;             // reference colour
  std::vector<unsigned char> mask;  // edge mask (empty without depth/normal AOVs)
  double noise_relmse = -1;         // estimated relMSE of the reference itself (-1: unknown)
  double noise_relmse_ldr = -1;     // the same after tone mapping
  // The tone-mapped reference's own bias, a lower estimate from the two halves (-1: unknown).
  // The clamp to [0, 1] is concave above 0, so the LDR of a noisy mean is biased low (Jensen),
  // the more the fewer samples: to_ldr(mean) - mean(to_ldr(halves)) is the bias of half the
  // samples less that of all of them, which equals the latter where the bias falls as 1 / samples
  // and is smaller where it falls slower (a caustic's heavy tail). Its mean of g^2 / (y^2 + 0.01)
  // (y the tone-mapped reference, as relMSE) is ~0 where the reference converged in LDR;
  // ldr_bias_x, _y: the centre of the 16x16 block where |g| is largest (-1 where g is 0).
  double ldr_bias_relmse = -1;
  int ldr_bias_x = -1, ldr_bias_y = -1;
};
Reference load_reference(const std::string& path, float exposure);
// Refuses (an Error naming the reference) an image of another size than the reference's.
void require_size(const Reference& ref, int width, int height);
EvalResult evaluate(const filter::RgbImage& image, const Reference& ref, bool ldr, float exposure);

// Reads the colour of an EXR (any channel naming stream understands) into an RgbImage.
filter::RgbImage read_rgb_exr(const std::string& path);
filter::RgbImage read_rgb(const PassHeader& h);  // the same through a header (its channel map)
// Pixels within one pixel of a depth (relative difference > 0.1) or normal (distance > 0.1)
// discontinuity of `ref_path`'s AOVs; empty if it has neither channel.
std::vector<unsigned char> edge_mask(const std::string& ref_path);
std::vector<unsigned char> edge_mask(const PassHeader& h);
EvalResult evaluate(const EvalOptions& o);
std::string format_eval(const EvalResult& r, bool json);
// Whether the reference's LDR bias is worth a warning: at least kNotableRefBias of the relMSE
// measured (format_eval's text then says so; its JSON always has the figure where known).
constexpr double kNotableRefBias = 0.01;
bool notable_ref_bias(const EvalResult& r);
// The one-line warning for it, naming ref_path if not empty.
std::string ref_bias_warning(const EvalResult& r, const std::string& ref_path);

}  // namespace shiftstack::stream
