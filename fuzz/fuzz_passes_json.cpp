// Fuzzes passes.json parsing: any bytes must give passes or a shiftstack::Error. The folder holds
// one valid pass (a.exr) that the JSON may refer to.
#include <cstdint>

#include "core/error.h"
#include "fuzz_common.h"
#include "stream/pass_io.h"
#include "stream/stream.h"

namespace {
void make_valid_pass() {
  static bool done = false;
  if (done) return;
  done = true;
  using namespace shiftstack;
  PassMeta m;
  m.width = 8;
  m.height = 4;
  m.scene_hash = "fuzz";
  PlanarImage img(Region::of_size(8, 4), ChannelSet::all());
  stream::PassWriter w(scratch_dir() + "/a.exr", m, stream::Compression::Zip);
  w.write_rows(img);
  w.commit();
}
}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  make_valid_pass();
  const std::string path = write_input("passes.json", data, size);
  try {
    shiftstack::stream::collect_inputs(path);
  } catch (const shiftstack::Error&) {
  }
  return 0;
}
