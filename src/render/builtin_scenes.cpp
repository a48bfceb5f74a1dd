// The builtin scenes. builtin:cornell is the project's default scene.
#include "core/error.h"
#include "render/scene.h"

namespace shiftstack::render {

namespace {

using glm::vec3;

// Cornell box in [-1,1]^3, open towards the camera: checker-textured floor (so albedo carries
// information the colour does not), red/green side walls, a glossy metal sphere, a glass sphere
// that throws a caustic on the floor, and a square area light under the ceiling.
Scene cornell() {
  Scene s;
  s.name = "cornell";
  s.camera.position = {0.0f, 0.0f, 3.9f};
  s.camera.look_at = {0.0f, 0.0f, 0.0f};
  s.camera.up = {0.0f, 1.0f, 0.0f};
  s.camera.vfov_degrees = 39.0f;

  s.textures.push_back(
      {Texture::Type::Checker, vec3(0.85f, 0.82f, 0.75f), vec3(0.12f, 0.12f, 0.14f), 8.0f});
  enum { kWhite, kRed, kGreen, kChecker, kLight, kMetal, kGlass };
  s.materials.resize(7);
  s.materials[kWhite].albedo = vec3(0.73f);
  s.materials[kRed].albedo = vec3(0.63f, 0.065f, 0.05f);
  s.materials[kGreen].albedo = vec3(0.14f, 0.45f, 0.091f);
  s.materials[kChecker].texture = 0;
  s.materials[kLight].albedo = vec3(0.0f);
  s.materials[kLight].emission = vec3(17.0f, 12.0f, 4.0f);
  s.materials[kMetal].type = Material::Type::Conductor;
  s.materials[kMetal].albedo = vec3(0.95f, 0.93f, 0.88f);
  s.materials[kMetal].roughness = 0.15f;
  s.materials[kGlass].type = Material::Type::Dielectric;
  s.materials[kGlass].ior = 1.5f;

  auto quad = [&](int mat, vec3 a, vec3 b, vec3 c, vec3 d) {
    Mesh m;
    m.material = mat;
    add_quad(m, a, b, c, d);
    s.meshes.push_back(std::move(m));
  };
  quad(kChecker, {-1, -1, 1}, {1, -1, 1}, {1, -1, -1}, {-1, -1, -1});  // floor, +y
  quad(kWhite, {-1, 1, -1}, {1, 1, -1}, {1, 1, 1}, {-1, 1, 1});        // ceiling, -y
  quad(kWhite, {-1, -1, -1}, {1, -1, -1}, {1, 1, -1}, {-1, 1, -1});    // back, +z
  quad(kRed, {-1, -1, 1}, {-1, -1, -1}, {-1, 1, -1}, {-1, 1, 1});      // left, +x
  quad(kGreen, {1, -1, -1}, {1, -1, 1}, {1, 1, 1}, {1, 1, -1});        // right, -x
  const float h = 0.995f, a = 0.25f;
  quad(kLight, {-a, h, -a}, {a, h, -a}, {a, h, a}, {-a, h, a});  // light, facing down

  s.spheres.push_back({vec3(-0.45f, -0.6f, -0.35f), 0.4f, kMetal});
  s.spheres.push_back({vec3(0.45f, -0.62f, 0.3f), 0.38f, kGlass});
  return s;
}

}  // namespace

std::vector<std::string> builtin_scene_names() {
  return {"cornell"};
}

Scene builtin_scene(const std::string& name) {
  if (name == "cornell") return cornell();
  std::string names;
  for (auto& n : builtin_scene_names()) names += (names.empty() ? "builtin:" : ", builtin:") + n;
  throw Error("builtin:" + name, "unknown builtin scene (known: " + names + ")");
}

}  // namespace shiftstack::render
