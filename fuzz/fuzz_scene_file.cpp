// Fuzzes the scene-file loaders and the renderer on what they load: any bytes as FILE.obj (with an
// .mtl beside it), FILE.gltf or FILE.json (chosen by the first byte) must give a scene or a
// shiftstack::Error, never a crash, a hang or a sanitizer report; a scene loaded is rendered
// (4 x 3 pixels, 2 samples, one thread) and every value of the pass must be what a pass may hold:
// colour finite and >= 0, depth finite and >= 0 (miss_depth of its unit where nothing was hit),
// normal components and albedo, diffuse in their ranges ([-1, 1], [0, 1]).
#include <tbb/task_arena.h>

#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <memory>

#include "core/error.h"
#include "fuzz_common.h"
#include "render/render.h"
#include "render/scene.h"

namespace ss = shiftstack;

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size < 1) return 0;
  static const char* kExt[] = {".obj", ".gltf", ".json"};
  const std::string name = std::string("scene") + kExt[data[0] % 3];
  const std::string path = write_input(name, data + 1, size - 1);
  if (data[0] % 3 == 0) write_input("scene.mtl", data + 1, size - 1);  // mtllib scene.mtl
  std::shared_ptr<const ss::render::Scene> scene;
  try {
    scene = ss::render::load_scene(path);
  } catch (const ss::Error&) {
    return 0;
  }
  try {
    const ss::render::RenderSettings st{4, 3, 2, 4, 1, 16.0f};
    ss::PlanarImage img(ss::Region::of_size(st.width, st.height), ss::ChannelSet::all());
    tbb::task_arena(1).execute([&] {
      ss::render::Renderer r(scene, st);
      r.render_rows(0, ss::PassShift(ss::hammersley_shift(0, 2)), img);
    });
    check_pass_values(path, img);
  } catch (const ss::Error&) {  // e.g. a texture that cannot be read
  }
  return 0;
}
