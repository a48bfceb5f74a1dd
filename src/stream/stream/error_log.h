// Error against run time: with --ref, `filter` and `run` evaluate their outputs after every pass
// and append one CSV row per method (OUTDIR/errors.csv), so a user sees how the error falls as
// time is spent.
#pragma once

#include <fstream>
#include <string>
#include <vector>

#include "stream/eval.h"
#include "stream/stream.h"

namespace shiftstack::stream {

struct ErrorRow {
  std::string method;
  int passes = 0;
  double render_s = 0, filter_s = 0, wall_s = 0;
  EvalResult eval;
};

class ErrorLog {
 public:
  // Loads the reference once; rows go to csv_path (created with a header if new).
  // `width` x `height` (if > 0): the images' size, refused (an Error naming the reference) where
  // the reference's differs, before csv_path is touched, so that `run` and `filter` stop before
  // any pass is rendered or filtered.
  ErrorLog(const std::string& ref_path, const std::string& csv_path, float exposure, int width = 0,
           int height = 0);
  // Evaluates an image file (LDR comparison, as the previews are LDR) and appends a row; the
  // first row where the reference's own LDR bias is notable (notable_ref_bias) logs a warning.
  ErrorRow add(const std::string& method, const std::string& image, int passes, double render_s,
               double filter_s, double wall_s);
  // After the last pass: filters all passes with the other methods into out_dir/modes/NAME and
  // adds their rows, timed: the full mode ("full", one sweep); with adaptive weights also the
  // paper's (progressive "paper", full "paper_full"); and the no-shift mode ("noshift"). `params`
  // and `mode` are the run's own: at its default radius (filter::default_radius) each variant
  // takes its own default.
  void add_final_modes(const std::vector<PassInput>& passes, const filter::FilterParams& params,
                       filter::Mode mode, size_t mem_bytes, const std::string& out_dir,
                       double render_s);
  static std::string json_fields(const ErrorRow& r);  // "k":v,... for the JSONL log

 private:
  Reference ref_;
  float exposure_;
  std::ofstream csv_;
  std::string csv_path_;
  bool bias_column_ = true;  // the file's header has ref_bias_relmse (not: an older log resumed)
  bool bias_warned_ = false;
};

}  // namespace shiftstack::stream
