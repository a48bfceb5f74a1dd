#include "stream/error_log.h"

#include <chrono>
#include <cstdio>
#include <filesystem>

#include "core/error.h"
#include "core/progress.h"
#include "stream/atomic_file.h"

namespace shiftstack::stream {

namespace fs = std::filesystem;

namespace {
constexpr const char* kColumns =
    "method,passes,render_s,filter_s,wall_s,relmse,smape,psnr,ssim,edge_relmse,edge_smape,"
    "edge_psnr,edge_ssim,ref_noise_relmse";
}

ErrorLog::ErrorLog(const std::string& ref_path, const std::string& csv_path, float exposure,
                   int width, int height)
    : ref_(load_reference(ref_path, exposure)), exposure_(exposure), csv_path_(csv_path) {
  if (width > 0) require_size(ref_, width, height);
  std::error_code ec;
  const bool fresh = !fs::exists(csv_path, ec) || fs::file_size(csv_path, ec) == 0;
  if (!fresh) {  // a resumed run: its rows keep the columns the file has (older ones lack the bias)
    std::ifstream in(csv_path);
    std::string header;
    std::getline(in, header);
    bias_column_ = header == std::string(kColumns) + ",ref_bias_relmse";
  }
  csv_.open(csv_path, std::ios::app);
  if (!csv_) throw Error(csv_path, "cannot open for appending");
  if (fresh) csv_ << kColumns << ",ref_bias_relmse\n";
}

ErrorRow ErrorLog::add(const std::string& method, const std::string& image, int passes,
                       double render_s, double filter_s, double wall_s) {
  ErrorRow r{method,   passes, render_s,
             filter_s, wall_s, evaluate(read_rgb_exr(image), ref_, true, exposure_)};
  char buf[512];
  const EvalResult& e = r.eval;
  std::snprintf(buf, sizeof buf,
                "%s,%d,%.4f,%.4f,%.4f,%.8g,%.8g,%.6f,%.8f,%.8g,%.8g,%.6f,%.8f,%.6g\n",
                method.c_str(), passes, render_s, filter_s, wall_s, e.rel_mse, e.smape, e.psnr,
                e.ssim, e.edge_rel_mse, e.edge_smape, e.edge_psnr, e.edge_ssim, e.ref_noise_relmse);
  std::string row = buf;
  if (bias_column_) {
    std::snprintf(buf, sizeof buf, ",%.6g", e.ref_bias_relmse);
    row.insert(row.size() - 1, buf);  // before the newline
  }
  if (!bias_warned_ && notable_ref_bias(e)) {  // once per log, at the first error it matters to
    bias_warned_ = true;
    log_line(ref_bias_warning(e, ref_.path));
  }
  csv_ << row;
  csv_.flush();
  if (!csv_) throw Error(csv_path_, "write failed");
  return r;
}

void ErrorLog::add_final_modes(const std::vector<PassInput>& passes,
                               const filter::FilterParams& params, filter::Mode mode,
                               size_t mem_bytes, const std::string& out_dir, double render_s) {
  // With adaptive weights the full mode gives the last progressive preview in one sweep (what a
  // user who wants no previews pays); the paper's weights (progressive and full) are filtered
  // too, so both are always compared.
  struct Variant {
    const char* name;
    filter::Mode mode;
    filter::Weights weights;
  };
  std::vector<Variant> variants;
  if (params.weights == filter::Weights::Adaptive)
    variants = {{"full", filter::Mode::Full, filter::Weights::Adaptive},
                {"paper", filter::Mode::Progressive, filter::Weights::Paper},
                {"paper_full", filter::Mode::Full, filter::Weights::Paper}};
  else
    variants = {{"full", filter::Mode::Full, filter::Weights::Paper}};
  variants.push_back({"noshift", filter::Mode::NoShift, filter::Weights::Paper});
  // A run at the default radius of its weights and mode (none given, or that one given) compares
  // each variant at that variant's own (the paper's filter at the paper's 3); any other radius
  // given for the run is kept for all of them.
  const bool own_radius = params.radius == filter::default_radius(params.weights, mode);
  for (const Variant& v : variants) {
    const std::string dir = (fs::path(out_dir) / "modes" / v.name).string();
    ensure_writable_dir(dir);
    filter::FilterParams p = params;
    p.weights = v.weights;
    if (own_radius) p.radius = filter::default_radius(v.weights, v.mode);
    PreviewBuilder b(dir, p, v.mode, mem_bytes);
    b.fit_coarse_levels(passes);  // as the run did, where the coarse levels are left to fit
    const auto t0 = std::chrono::steady_clock::now();
    if (v.mode == filter::Mode::Progressive)
      for (size_t k = 1; k <= passes.size(); ++k)
        b.sweep(std::vector<PassInput>(passes.begin(), passes.begin() + long(k)));
    else
      b.sweep(passes);
    const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    // A user who wanted this mode instead would have spent the render time plus this filter
    // time (pass render times are summed: their overlap with filtering is not credited).
    add(v.name, (fs::path(dir) / "preview.exr").string(), int(passes.size()), render_s, s,
        render_s + s);
  }
}

std::string ErrorLog::json_fields(const ErrorRow& r) {
  char buf[256];
  std::snprintf(buf, sizeof buf, "\"%s_relmse\":%.8g,\"%s_ssim\":%.8f,\"%s_edge_relmse\":%.8g",
                r.method.c_str(), r.eval.rel_mse, r.method.c_str(), r.eval.ssim, r.method.c_str(),
                r.eval.edge_rel_mse);
  return buf;
}

}  // namespace shiftstack::stream
