// Fuzzes pass reading and validation: any bytes named pass_0000.exr must give a pass or a
// shiftstack::Error, never a crash, a hang or a sanitizer report.
#include <cstdint>

#include "core/error.h"
#include "fuzz_common.h"
#include "stream/stream.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string path = write_input("pass_0000.exr", data, size);
  try {
    auto passes = shiftstack::stream::collect_inputs(scratch_dir());
    // Decode everything: a header that lies about sizes must be caught while reading.
    const auto& h = passes[0].header;
    if (h.data_window.area() <= (1 << 16)) {
      shiftstack::stream::PassReader r(h);
      std::vector<float> buf(size_t(h.data_window.area()) * shiftstack::kNumChannels);
      float* dst[shiftstack::kNumChannels];
      for (int c = 0; c < shiftstack::kNumChannels; ++c)
        dst[c] = buf.data() + size_t(c) * h.data_window.area();
      r.read_rows(h.data_window.y0, h.data_window.y1, h.channels, dst,
                  size_t(h.data_window.width()));
    }
  } catch (const shiftstack::Error&) {
  }
  return 0;
}
