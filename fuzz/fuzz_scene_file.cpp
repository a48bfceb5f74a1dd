// Fuzzes the scene-file loaders: any bytes as FILE.obj (with an .mtl beside it), FILE.gltf or
// FILE.json (chosen by the first byte) must give a scene or a shiftstack::Error, never a crash,
// a hang or a sanitizer report.
#include <cstdint>

#include "core/error.h"
#include "fuzz_common.h"
#include "render/scene.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size < 1) return 0;
  static const char* kExt[] = {".obj", ".gltf", ".json"};
  const std::string name = std::string("scene") + kExt[data[0] % 3];
  const std::string path = write_input(name, data + 1, size - 1);
  if (data[0] % 3 == 0) write_input("scene.mtl", data + 1, size - 1);  // mtllib scene.mtl
  try {
    auto scene = shiftstack::render::load_scene(path);
    (void)scene;
  } catch (const shiftstack::Error&) {
  }
  return 0;
}
