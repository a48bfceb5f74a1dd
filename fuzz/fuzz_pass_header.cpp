// Fuzzes pass reading and validation: any bytes named pass_0000.exr must give a pass or a
// shiftstack::Error, never a crash, a hang or a sanitizer report; and a pass read row by row
// (chunks read in part, as the band cache's rings of rows alone read them) must give the bits of
// the same pass read whole.
#include <cstdint>
#include <cstdlib>
#include <cstring>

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
      const size_t W = size_t(h.data_window.width());
      r.read_rows(h.data_window.y0, h.data_window.y1, h.channels, dst, W);
      if (h.data_window.height() <= 256) {
        std::vector<float> row(W * shiftstack::kNumChannels, 0.0f);
        float* rdst[shiftstack::kNumChannels];
        for (int c = 0; c < shiftstack::kNumChannels; ++c) rdst[c] = row.data() + size_t(c) * W;
        for (int y = h.data_window.y0; y < h.data_window.y1; ++y) {
          r.read_rows(y, y + 1, h.channels, rdst, W);
          for (shiftstack::Channel c : h.channels.list())
            if (std::memcmp(rdst[int(c)], dst[int(c)] + size_t(y - h.data_window.y0) * W,
                            W * sizeof(float)) != 0)
              std::abort();  // a row read alone differs from the same row read with its chunk
        }
      }
    }
  } catch (const shiftstack::Error&) {
  }
  return 0;
}
