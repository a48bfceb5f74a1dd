// Fuzzes the whole filter on one pass: any bytes named pass_0000.exr that are a small pass (at
// most 64 x 64) are filtered with the default weights (the strata, the selection, the plane fit,
// the coarse levels: what the header's shift and channels lead to), or in the full or noshift
// mode, or with the paper's weights (by the input's size), and must give the outputs or a
// shiftstack::Error, never a crash, a hang or a sanitizer report.
#include <cstdint>
#include <filesystem>

#include "core/error.h"
#include "fuzz_common.h"
#include "stream/stream.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  write_input("in/pass_0000.exr", data, size);
  try {
    const auto passes = shiftstack::stream::collect_inputs(scratch_dir() + "/in");
    const auto& h = passes[0].header;
    if (h.data_window.width() > 64 || h.data_window.height() > 64) return 0;
    // the mode and weights by the input's size, so that the corpus reaches every one
    const auto o =
        fuzz_filter_options(scratch_dir() + "/in", scratch_dir() + "/out", int(size % 4));
    shiftstack::stream::run_filter(o);
  } catch (const shiftstack::Error&) {
  }
  return 0;
}
