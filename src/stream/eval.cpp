#include "stream/eval.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <nlohmann/json.hpp>

#include "core/error.h"
#include "filter/filter.h"
#include "stream/pass_io.h"
#include "stream/stream.h"

#include <filesystem>

namespace shiftstack::stream {

filter::RgbImage read_rgb_exr(const std::string& path) {
  return read_rgb(read_pass_header(path));
}

filter::RgbImage read_rgb(const PassHeader& h) {
  if (!h.channels.has(ChannelGroup::Color)) throw Error(h.path, "no colour channels");
  filter::RgbImage img;
  img.reset(h.data_window.width(), h.data_window.height());
  float* dst[kNumChannels] = {};
  for (int c = 0; c < 3; ++c) dst[c] = img.c[c].data();
  PassReader(h).read_rows(h.data_window.y0, h.data_window.y1,
                          ChannelSet::of_groups({ChannelGroup::Color}), dst, size_t(img.width));
  return img;
}

std::vector<unsigned char> edge_mask(const std::string& ref_path) {
  return edge_mask(read_pass_header(ref_path));
}

std::vector<unsigned char> edge_mask(const PassHeader& h) {
  const bool has_z = h.channels.has(ChannelGroup::Depth),
             has_n = h.channels.has(ChannelGroup::Normal);
  if (!has_z && !has_n) return {};
  const int W = h.data_window.width(), H = h.data_window.height();
  const size_t n = size_t(W) * size_t(H);
  std::vector<float> z(has_z ? n : 0), nx(has_n ? n : 0), ny(has_n ? n : 0), nz(has_n ? n : 0);
  float* dst[kNumChannels] = {};
  if (has_z) dst[int(Channel::Z)] = z.data();
  if (has_n) {
    dst[int(Channel::NX)] = nx.data();
    dst[int(Channel::NY)] = ny.data();
    dst[int(Channel::NZ)] = nz.data();
  }
  ChannelSet want;
  if (has_z) want.add(ChannelGroup::Depth);
  if (has_n) want.add(ChannelGroup::Normal);
  PassReader(h).read_rows(h.data_window.y0, h.data_window.y1, want, dst, size_t(W));
  auto differs = [&](size_t a, size_t b) {
    if (has_z) {
      const float za = z[a], zb = z[b];
      if (za != zb) {
        const float m = std::max(std::abs(za), std::abs(zb));
        if (!std::isfinite(m) || std::abs(za - zb) > 0.1f * m) return true;
      }
    }
    if (has_n) {
      const float dx = nx[a] - nx[b], dy = ny[a] - ny[b], dz = nz[a] - nz[b];
      if (dx * dx + dy * dy + dz * dz > 0.01f) return true;
    }
    return false;
  };
  std::vector<unsigned char> disc(n, 0), mask(n, 0);
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x) {
      const size_t i = size_t(y) * W + x;
      if ((x + 1 < W && differs(i, i + 1)) || (y + 1 < H && differs(i, i + W))) {
        disc[i] = 1;
        if (x + 1 < W) disc[i + 1] = 1;
        if (y + 1 < H) disc[i + W] = 1;
      }
    }
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x) {
      bool any = false;
      for (int dy = -1; dy <= 1 && !any; ++dy)
        for (int dx = -1; dx <= 1 && !any; ++dx) {
          const int xx = x + dx, yy = y + dy;
          any = xx >= 0 && yy >= 0 && xx < W && yy < H && disc[size_t(yy) * W + xx];
        }
      mask[size_t(y) * W + x] = any;
    }
  return mask;
}

namespace {
filter::RgbImage tonemapped(filter::RgbImage img, float exposure) {
  for (auto& p : img.c)
    for (auto& v : p) v = filter::to_ldr(v, exposure);
  return img;
}
double half_noise(const filter::RgbImage& a, const filter::RgbImage& b,
                  const filter::RgbImage& ref) {
  // For independent halves A, B of equal variance, E[(A - B)^2] / 4 is the variance of their mean.
  double s = 0;
  size_t n = 0;
  for (int c = 0; c < 3; ++c)
    for (size_t i = 0; i < a.c[c].size(); ++i) {
      const double d = double(a.c[c][i]) - b.c[c][i], y = ref.c[c][i];
      s += d * d / 4.0 / (y * y + 0.01);
      ++n;
    }
  return n ? s / double(n) : 0.0;
}
// Non-finite colour samples of an image: how many, and the first (row-major over the pixels, the
// channels of one pixel together) in x, y.
long count_nonfinite(const filter::RgbImage& img, int* fx = nullptr, int* fy = nullptr) {
  long n = 0;
  size_t first = SIZE_MAX;
  for (int c = 0; c < 3; ++c)
    for (size_t i = 0; i < img.c[c].size(); ++i)
      if (!std::isfinite(img.c[c][i])) {
        ++n;
        first = std::min(first, i);
      }
  if (n && fx && fy) {
    *fx = int(first % size_t(img.width));
    *fy = int(first / size_t(img.width));
  }
  return n;
}

// A reference is what errors are measured against: one NaN or Inf there makes every figure wrong.
void require_finite(const filter::RgbImage& img, const std::string& path) {
  int x = 0, y = 0;
  if (const long n = count_nonfinite(img, &x, &y))
    throw Error(path, std::to_string(n) + " non-finite colour sample" + (n == 1 ? "" : "s") +
                          " (NaN or Inf), the first at pixel (" + std::to_string(x) + ", " +
                          std::to_string(y) + "): a reference must be finite");
}

// Reference::ldr_bias_*: the halves' Jensen gap under the tone map, over the image and per block.
// The mean is formed in double with the halves' weights (w1 that of b), so that where the clamp is
// linear the gap is exactly 0.
void ldr_bias(const filter::RgbImage& a, const filter::RgbImage& b, double w1, float exposure,
              Reference& r) {
  constexpr int kBlock = 16;
  const int W = a.width, H = a.height;
  const int bw = (W + kBlock - 1) / kBlock, bh = (H + kBlock - 1) / kBlock;
  std::vector<double> block(size_t(bw) * size_t(bh), 0.0);
  auto ldr = [&](double v) {
    const double x = v * exposure;
    return x > 0.0 ? (x < 1.0 ? x : 1.0) : 0.0;  // filter::to_ldr in double (NaN to 0)
  };
  double s = 0;
  for (int c = 0; c < 3; ++c)
    for (int y = 0; y < H; ++y)
      for (int x = 0; x < W; ++x) {
        const size_t i = size_t(y) * W + x;
        const double va = a.c[c][i], vb = b.c[c][i];
        const double l = ldr((1.0 - w1) * va + w1 * vb);
        const double g = l - ((1.0 - w1) * ldr(va) + w1 * ldr(vb));
        s += g * g / (l * l + 0.01);
        block[size_t(y / kBlock) * bw + x / kBlock] += std::abs(g);
      }
  const size_t n = size_t(W) * size_t(H) * 3;
  r.ldr_bias_relmse = n ? s / double(n) : 0.0;
  size_t worst = 0;
  for (size_t i = 1; i < block.size(); ++i)
    if (block[i] > block[worst]) worst = i;
  if (!block.empty() && block[worst] > 0) {  // no place to name where there is no gap
    r.ldr_bias_x = std::min(W - 1, int(worst % bw) * kBlock + kBlock / 2);
    r.ldr_bias_y = std::min(H - 1, int(worst / bw) * kBlock + kBlock / 2);
  }
}
}  // namespace

Reference load_reference(const std::string& path, float exposure) {
  if (!(exposure > 0 && std::isfinite(exposure)))
    throw Error("--exposure", "must be finite and > 0");
  Reference r;
  r.path = path;
  std::error_code ec;
  const bool json = path.size() > 5 && path.compare(path.size() - 5, 5, ".json") == 0;
  if (!json && !std::filesystem::is_directory(path, ec)) {
    r.hdr = read_rgb_exr(path);
    require_finite(r.hdr, path);
    r.mask = edge_mask(path);
    return r;
  }
  auto passes = collect_inputs(path);
  if (passes.size() < 2) throw Error(path, "a reference needs at least 2 passes");
  for (auto& p : passes)
    if (!(p.shift == PassShift()))
      throw Error(p.header.path, json ? "a reference pass must be unshifted (shift [0, 0])"
                                      : "a reference pass must be unshifted (--shift none)");
  // Halves: the mean of the even passes and of the odd passes.
  filter::RgbImage half[2];
  int count[2] = {0, 0};
  for (size_t j = 0; j < passes.size(); ++j) {
    const filter::RgbImage img = read_rgb(passes[j].header);
    require_finite(img, passes[j].header.path);
    auto& h = half[j % 2];
    if (count[j % 2]++ == 0) {
      h = img;
      continue;
    }
    for (int c = 0; c < 3; ++c)
      for (size_t i = 0; i < img.c[c].size(); ++i)
        h.c[c][i] = filter::fold_mean(h.c[c][i], img.c[c][i], count[j % 2]);
  }
  r.hdr = half[0];
  const double w1 = double(count[1]) / double(count[0] + count[1]);
  for (int c = 0; c < 3; ++c)
    for (size_t i = 0; i < r.hdr.c[c].size(); ++i)
      r.hdr.c[c][i] = float((1.0 - w1) * half[0].c[c][i] + w1 * half[1].c[c][i]);
  r.mask = edge_mask(passes[0].header);
  r.noise_relmse = half_noise(half[0], half[1], r.hdr);
  r.noise_relmse_ldr = half_noise(tonemapped(half[0], exposure), tonemapped(half[1], exposure),
                                  tonemapped(r.hdr, exposure));
  ldr_bias(half[0], half[1], w1, exposure, r);
  return r;
}

void require_size(const Reference& ref, int width, int height) {
  if (width != ref.hdr.width || height != ref.hdr.height)
    throw Error(ref.path, "reference size " + std::to_string(ref.hdr.width) + "x" +
                              std::to_string(ref.hdr.height) + " differs from the image's " +
                              std::to_string(width) + "x" + std::to_string(height));
}

EvalResult evaluate(const filter::RgbImage& x, const Reference& ref, bool ldr, float exposure) {
  require_size(ref, x.width, x.height);
  const filter::RgbImage xl = tonemapped(x, exposure), rl = tonemapped(ref.hdr, exposure);
  const filter::RgbImage& xa = ldr ? xl : x;
  const filter::RgbImage& ra = ldr ? rl : ref.hdr;
  EvalResult r;
  r.pixels = long(x.width) * x.height;
  r.nonfinite = count_nonfinite(x, &r.nonfinite_x, &r.nonfinite_y);
  r.rel_mse = filter::rel_mse(xa, ra);
  r.smape = filter::smape(xa, ra);
  r.psnr = filter::psnr8(xl, rl);
  r.ssim = filter::ssim8(xl, rl);
  r.ref_noise_relmse = ldr ? ref.noise_relmse_ldr : ref.noise_relmse;
  if (ldr) {
    r.ref_bias_relmse = ref.ldr_bias_relmse;
    r.ref_bias_x = ref.ldr_bias_x;
    r.ref_bias_y = ref.ldr_bias_y;
  }
  for (auto m : ref.mask) r.edge_pixels += m;
  if (r.edge_pixels > 0) {
    r.edge_rel_mse = filter::rel_mse(xa, ra, &ref.mask);
    r.edge_smape = filter::smape(xa, ra, &ref.mask);
    r.edge_psnr = filter::psnr8(xl, rl, &ref.mask);
    r.edge_ssim = filter::ssim8(xl, rl, &ref.mask);
  }
  return r;
}

EvalResult evaluate(const EvalOptions& o) {
  Reference ref = load_reference(o.ref, o.exposure);
  if (!o.edges.empty()) {
    const PassHeader h = read_pass_header(o.edges);
    if (h.data_window.width() != ref.hdr.width || h.data_window.height() != ref.hdr.height)
      throw Error(o.edges, "size differs from the reference's");
    ref.mask = edge_mask(o.edges);
    if (ref.mask.empty()) throw Error(o.edges, "no depth or normal channels for an edge mask");
  }
  return evaluate(read_rgb_exr(o.image), ref, o.ldr, o.exposure);
}

bool notable_ref_bias(const EvalResult& r) {
  return r.ref_bias_relmse > 0 && r.ref_bias_relmse >= kNotableRefBias * r.rel_mse;
}

std::string ref_bias_warning(const EvalResult& r, const std::string& ref_path) {
  char share[64] = "the error measured is 0";
  if (r.rel_mse > 0)
    std::snprintf(share, sizeof share, "%.0f%% of the error measured",
                  100.0 * r.ref_bias_relmse / r.rel_mse);
  char buf[512];
  std::snprintf(buf, sizeof buf,
                "warning: %sreference not converged in LDR: its tone-mapped bias is relMSE >= "
                "~%.3g (%s), the most around pixel (%d, %d); a reference with more samples there "
                "measures the error better",
                ref_path.empty() ? "" : (ref_path + ": ").c_str(), r.ref_bias_relmse, share,
                r.ref_bias_x, r.ref_bias_y);
  return buf;
}

std::string format_eval(const EvalResult& r, bool json) {
  if (json) {
    nlohmann::ordered_json j;
    // JSON has no infinity: an infinite figure is "inf" (an image with Inf or NaN samples has an
    // infinite relMSE; two equal images an infinite PSNR)
    auto number = [](double v) {
      return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(v > 0 ? "inf" : "nan");
    };
    j["relmse"] = number(r.rel_mse);
    j["smape"] = r.smape;
    j["psnr"] = number(r.psnr);
    j["ssim"] = r.ssim;
    j["pixels"] = r.pixels;
    j["nonfinite"] = r.nonfinite;
    if (r.ref_noise_relmse >= 0) j["ref_noise_relmse"] = r.ref_noise_relmse;
    if (r.ref_bias_relmse >= 0) {
      j["ref_bias_relmse"] = r.ref_bias_relmse;
      if (r.ref_bias_x >= 0) j["ref_bias_at"] = {r.ref_bias_x, r.ref_bias_y};
    }
    j["edge_pixels"] = r.edge_pixels;
    if (r.edge_pixels) {
      j["edge_relmse"] = number(r.edge_rel_mse);
      j["edge_smape"] = r.edge_smape;
      j["edge_psnr"] = number(r.edge_psnr);
      j["edge_ssim"] = r.edge_ssim;
    }
    return j.dump() + "\n";
  }
  char buf[512];
  std::snprintf(buf, sizeof buf, "relMSE %.6g  SMAPE %.6g  PSNR %.4f dB  SSIM %.6f  (%ld pixels)\n",
                r.rel_mse, r.smape, r.psnr, r.ssim, r.pixels);
  std::string s = buf;
  if (r.nonfinite) {
    std::snprintf(buf, sizeof buf,
                  "warning: the image has %ld non-finite colour samples (NaN or Inf), the first at "
                  "pixel (%d, %d); the LDR metrics and PSNR / SSIM take NaN as 0 and Inf as 1\n",
                  r.nonfinite, r.nonfinite_x, r.nonfinite_y);
    s += buf;
  }
  if (r.ref_noise_relmse >= 0) {
    std::snprintf(
        buf, sizeof buf,
        "reference noise: relMSE ~%.3g (estimated from two halves; smaller errors are not "
        "measurable)\n",
        r.ref_noise_relmse);
    s += buf;
  }
  if (notable_ref_bias(r)) s += ref_bias_warning(r, "") + "\n";
  if (r.edge_pixels) {
    std::snprintf(buf, sizeof buf,
                  "edges: relMSE %.6g  SMAPE %.6g  PSNR %.4f dB  SSIM %.6f  (%ld pixels)\n",
                  r.edge_rel_mse, r.edge_smape, r.edge_psnr, r.edge_ssim, r.edge_pixels);
    s += buf;
  }
  return s;
}

}  // namespace shiftstack::stream
