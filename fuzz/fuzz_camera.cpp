// Fuzzes the renderer's camera: the bytes after the first are up to ten floats, any bit pattern
// (NaN, Inf, denormals, 3e38), that replace a builtin scene's camera position, look-at point, up
// vector and field of view in that order (a camera value past the input's end keeps the scene's);
// the first byte picks the scene, the pass's shift and the scene's scale (its geometry times 2^j,
// j in -96..84 by 12, 0 where the top four bits are 0; the camera as given: the tracing unit moves
// with the scale, the camera not). The camera must be refused by Scene::validate with a
// shiftstack::Error, or render (4 x 3 pixels, 2 samples, one thread) a pass whose every value is
// what a pass may hold (check_pass_values); never a crash, a hang, a sanitizer report or an abort
// in Embree (whose own check of a ray's origin and direction ends the process: an up vector of
// 1e-38 gave NaN directions, a camera 1e30 from a scene of size 1 an origin past what Embree takes;
// a camera 1e-45 from its look-at point, 0 apart in float, NaN directions again; seeds
// regression_up_underflow, regression_camera_far, regression_fwd_underflow).
#include <tbb/task_arena.h>

#include <cmath>
#include <cstdint>
#include <cstring>
#include <memory>
#include <string>

#include "core/error.h"
#include "fuzz_common.h"
#include "render/render.h"
#include "render/scene.h"

namespace ss = shiftstack;

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size < 1) return 0;
  static const char* kScenes[] = {"cornell", "stiff", "wires", "blinds", "clay"};
  const std::string name = kScenes[(data[0] & 7) % 5];
  ss::render::Scene s = ss::render::builtin_scene(name);
  const float k = std::ldexp(1.0f, ((data[0] >> 4) ^ 8) * 12 - 96);  // 2^0 for 0x0_
  for (ss::render::Mesh& m : s.meshes)
    for (glm::vec3& p : m.positions) p *= k;
  for (ss::render::Sphere& sp : s.spheres) {
    sp.center *= k;
    sp.radius *= k;
  }
  float v[10] = {s.camera.position.x, s.camera.position.y,  s.camera.position.z, s.camera.look_at.x,
                 s.camera.look_at.y,  s.camera.look_at.z,   s.camera.up.x,       s.camera.up.y,
                 s.camera.up.z,       s.camera.vfov_degrees};
  for (size_t i = 0; i < 10 && 1 + 4 * (i + 1) <= size; ++i)
    std::memcpy(&v[i], data + 1 + 4 * i, 4);
  s.camera.position = {v[0], v[1], v[2]};
  s.camera.look_at = {v[3], v[4], v[5]};
  s.camera.up = {v[6], v[7], v[8]};
  s.camera.vfov_degrees = v[9];
  try {
    s.validate("camera");
  } catch (const ss::Error&) {
    return 0;
  }
  const auto scene = std::make_shared<const ss::render::Scene>(std::move(s));
  const ss::render::RenderSettings st{4, 3, 2, 4, 1, 16.0f};
  ss::PlanarImage img(ss::Region::of_size(st.width, st.height), ss::ChannelSet::all());
  const ss::ShiftScheme scheme = data[0] & 8 ? ss::ShiftScheme::Sobol : ss::ShiftScheme::Strata;
  try {
    tbb::task_arena(1).execute([&] {
      ss::render::Renderer r(scene, st);
      r.render_rows(1, ss::pass_shift(scheme, 1, 4, 7), img);
    });
  } catch (const ss::Error& e) {  // a valid camera renders: a refusal here is a finding
    std::fprintf(stderr, "valid camera refused by the renderer: %s\n", e.what());
    std::abort();
  }
  check_pass_values("builtin:" + name + " with the input's camera", img);
  return 0;
}
