// The builtin scenes. builtin:cornell is the project's default scene.
#include "core/error.h"
#include "render/scene.h"

namespace shiftstack::render {

namespace {

using glm::vec3;

Texture checker(vec3 a, vec3 b, float scale) {
  Texture t;
  t.type = Texture::Type::Checker;
  t.a = a;
  t.b = b;
  t.scale = scale;
  return t;
}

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

  s.textures.push_back(checker(vec3(0.85f, 0.82f, 0.75f), vec3(0.12f, 0.12f, 0.14f), 8.0f));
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

// The Cornell box as a clay render: every surface the same untextured white, the spheres diffuse
// too and the light a white emitter, framed so that every pixel sees the box. Its albedo is one
// value over the whole image: the case of a scene whose albedo carries no information.
Scene clay() {
  Scene s = cornell();
  s.name = "clay";
  s.camera.vfov_degrees = 27.0f;
  s.textures.clear();
  for (Material& m : s.materials) {
    const glm::vec3 e = m.emission;
    m = Material{};
    m.albedo = vec3(0.73f);
    m.emission = e;
  }
  return s;
}

// A box mesh (12 triangles, outward normals) spanning lo..hi.
Mesh box(int material, vec3 lo, vec3 hi) {
  Mesh m;
  m.material = material;
  const vec3 p[8] = {{lo.x, lo.y, lo.z}, {hi.x, lo.y, lo.z}, {hi.x, hi.y, lo.z},
                     {lo.x, hi.y, lo.z}, {lo.x, lo.y, hi.z}, {hi.x, lo.y, hi.z},
                     {hi.x, hi.y, hi.z}, {lo.x, hi.y, hi.z}};
  add_quad(m, p[4], p[5], p[6], p[7]);  // +z
  add_quad(m, p[1], p[0], p[3], p[2]);  // -z
  add_quad(m, p[5], p[1], p[2], p[6]);  // +x
  add_quad(m, p[0], p[4], p[7], p[3]);  // -x
  add_quad(m, p[7], p[6], p[2], p[3]);  // +y
  add_quad(m, p[0], p[1], p[5], p[4]);  // -y
  return m;
}

// Numerically stiff content: a tiny (area 1e-4), very bright (radiance 1e6) light, a glass sphere
// that focuses it into a caustic, a near-mirror GGX sphere (alpha 1e-3), a thin rod (0.005 wide)
// and a dark floor under a faint sky: over 1e6 of dynamic range in one image. `scale` multiplies
// every length (radiance is scale-free, so the image should not change): 1e-4 and 1e5 test the
// ray epsilons and the depth comparisons.
Scene stiff(float scale, const std::string& name) {
  Scene s;
  s.name = name;
  const float k = scale;
  s.camera.position = vec3(0.0f, 0.35f, 2.6f) * k;
  s.camera.look_at = vec3(0.0f, 0.0f, 0.0f) * k;
  s.camera.up = {0.0f, 1.0f, 0.0f};
  s.camera.vfov_degrees = 45.0f;
  s.environment = vec3(1e-3f);
  s.textures.push_back(checker(vec3(0.5f), vec3(0.05f), 10.0f));
  enum { kFloor, kWall, kLight, kMirror, kGlass, kRod };
  s.materials.resize(6);
  s.materials[kFloor].texture = 0;
  s.materials[kWall].albedo = vec3(0.4f);
  s.materials[kLight].albedo = vec3(0.0f);
  s.materials[kLight].emission = vec3(1e6f);
  s.materials[kMirror].type = Material::Type::Conductor;
  s.materials[kMirror].albedo = vec3(0.98f);
  s.materials[kMirror].roughness = 1e-3f;
  s.materials[kGlass].type = Material::Type::Dielectric;
  s.materials[kGlass].ior = 1.5f;
  s.materials[kRod].albedo = vec3(0.7f, 0.3f, 0.2f);
  Mesh floor;
  floor.material = kFloor;
  add_quad(floor, vec3(-2, -0.5f, 2) * k, vec3(2, -0.5f, 2) * k, vec3(2, -0.5f, -2) * k,
           vec3(-2, -0.5f, -2) * k);
  s.meshes.push_back(floor);
  Mesh wall;
  wall.material = kWall;
  add_quad(wall, vec3(-2, -0.5f, -1.2f) * k, vec3(2, -0.5f, -1.2f) * k, vec3(2, 0.6f, -1.2f) * k,
           vec3(-2, 0.6f, -1.2f) * k);  // low enough that the faint sky shows above it
  s.meshes.push_back(wall);
  const float a = 0.005f, h = 0.9f;  // side 0.01: area 1e-4, facing down, in view
  Mesh light;
  light.material = kLight;
  add_quad(light, vec3(0.3f - a, h, -a) * k, vec3(0.3f + a, h, -a) * k, vec3(0.3f + a, h, a) * k,
           vec3(0.3f - a, h, a) * k);
  s.meshes.push_back(light);
  s.meshes.push_back(box(kRod, vec3(-0.6f, -0.5f, 0.2f) * k, vec3(-0.595f, 0.4f, 0.205f) * k));
  s.spheres.push_back({vec3(0.3f, -0.1f, 0.0f) * k, 0.3f * k, kGlass});
  s.spheres.push_back({vec3(-0.3f, -0.2f, -0.5f) * k, 0.3f * k, kMirror});
  return s;
}

// Thin and distant objects, the case the paper names as its weakness (one shift per pass makes
// them appear in some passes and vanish in others): a dark picket fence of bars 1/3 px wide at the
// default 320x240, a far lattice ("foliage") of bars about 0.3 px wide, and power lines of 0.2
// to 0.6 px against a bright sky, over a checker ground. Lit by the sky only.
Scene wires() {
  Scene s;
  s.name = "wires";
  s.camera.position = {0.0f, 1.2f, 6.0f};
  s.camera.look_at = {0.0f, 1.3f, 0.0f};
  s.camera.up = {0.0f, 1.0f, 0.0f};
  s.camera.vfov_degrees = 40.0f;
  s.environment = vec3(1.0f, 1.0f, 1.05f);
  s.textures.push_back(checker(vec3(0.45f, 0.42f, 0.35f), vec3(0.2f), 1.0f));
  enum { kGround, kFence, kLine, kLeaf, kPole };
  s.materials.resize(5);
  s.materials[kGround].texture = 0;
  s.materials[kFence].albedo = vec3(0.08f, 0.06f, 0.05f);
  s.materials[kLine].albedo = vec3(0.03f);
  s.materials[kLeaf].albedo = vec3(0.12f, 0.35f, 0.08f);
  s.materials[kPole].albedo = vec3(0.3f, 0.22f, 0.15f);
  Mesh ground;
  ground.material = kGround;
  add_quad(ground, {-60, 0, 10}, {60, 0, 10}, {60, 0, -80}, {-60, 0, -80});
  s.meshes.push_back(ground);
  // Fence at distance 6, dark against sky and ground: bars 0.006 wide (0.34 px), every 0.2, and
  // three rails.
  const float fw = 0.003f;
  for (int i = -16; i <= 16; ++i) {
    const float x = 0.2f * float(i) + 0.037f;  // off the pixel grid
    s.meshes.push_back(box(kFence, {x - fw, 0.0f, -fw}, {x + fw, 2.4f, fw}));
  }
  for (float y : {0.35f, 0.95f, 2.1f})
    s.meshes.push_back(box(kFence, {-3.3f, y - fw, -fw}, {3.3f, y + fw, fw}));
  // Lattice at distance 18: bars 0.03 wide (0.58 px) and 0.016 (0.31 px), 0.35 apart.
  for (int i = -14; i <= 14; ++i) {
    const float x = 0.35f * float(i) + 0.011f, w = i % 2 ? 0.008f : 0.015f;
    s.meshes.push_back(box(kLeaf, {x - w, 0.0f, -12.0f - w}, {x + w, 3.2f, -12.0f + w}));
  }
  for (int i = 0; i < 9; ++i) {
    const float y = 0.35f * float(i) + 0.2f, w = i % 2 ? 0.008f : 0.015f;
    s.meshes.push_back(box(kLeaf, {-5.0f, y - w, -12.0f - w}, {5.0f, y + w, -12.0f + w}));
  }
  // Power lines at distance 26, 0.02 to 0.06 thick (0.27 to 0.8 px), and their poles.
  const float lw[3] = {0.01f, 0.02f, 0.03f};
  for (int i = 0; i < 3; ++i) {
    const float y = 3.6f + 0.45f * float(i);
    s.meshes.push_back(
        box(kLine, {-40.0f, y - lw[i], -20.0f - lw[i]}, {40.0f, y + lw[i], -20.0f + lw[i]}));
  }
  for (float x : {-9.0f, 9.0f})
    s.meshes.push_back(box(kPole, {x - 0.1f, 0.0f, -20.1f}, {x + 0.1f, 4.7f, -19.9f}));
  return s;
}

// Thin structure indoors, lit through it: a closed room seen from inside, its back wall's window
// closed by venetian blinds (horizontal slats 0.01 thick, about 0.3 px at 160x120, every 0.06)
// against a dim overcast outside (an emitter of radiance 0.9), and a bright panel above and
// behind the window, out of view, whose light comes in only between the slats: thin stripes of
// sun on the floor, and a room lit mostly indirectly (noisy). Three dark cables of about 0.2 px
// hang in front of the right wall. Unlike builtin:wires (dark detail on a uniform sky that lights
// everything), thin detail here is bright as well as dark and the light itself comes through it.
Scene blinds() {
  Scene s;
  s.name = "blinds";
  s.camera.position = {0.6f, 1.3f, 3.2f};
  s.camera.look_at = {-0.2f, 0.9f, -3.0f};
  s.camera.up = {0.0f, 1.0f, 0.0f};
  s.camera.vfov_degrees = 42.0f;
  enum { kFloor, kWall, kSlat, kSun, kSky, kCable };
  s.materials.resize(6);
  s.materials[kFloor].albedo = vec3(0.55f, 0.45f, 0.35f);
  s.materials[kWall].albedo = vec3(0.7f);
  s.materials[kSlat].albedo = vec3(0.35f, 0.33f, 0.3f);
  s.materials[kSun].albedo = vec3(0.0f);
  s.materials[kSun].emission = vec3(600.0f, 520.0f, 400.0f);
  s.materials[kSky].albedo = vec3(0.0f);
  s.materials[kSky].emission = vec3(0.8f, 0.85f, 0.95f);
  s.materials[kCable].albedo = vec3(0.04f);
  auto quad = [&](int mat, vec3 a, vec3 b, vec3 c, vec3 d) {
    Mesh m;
    m.material = mat;
    add_quad(m, a, b, c, d);
    s.meshes.push_back(std::move(m));
  };
  const float W = 2.5f, Ht = 2.6f, Z = -3.0f, F = 3.5f;  // room half width, height, back, front
  quad(kFloor, {-W, 0, F}, {W, 0, F}, {W, 0, Z}, {-W, 0, Z});     // floor, +y
  quad(kWall, {-W, Ht, Z}, {W, Ht, Z}, {W, Ht, F}, {-W, Ht, F});  // ceiling, -y
  quad(kWall, {-W, 0, F}, {-W, 0, Z}, {-W, Ht, Z}, {-W, Ht, F});  // left wall, +x
  quad(kWall, {W, 0, Z}, {W, 0, F}, {W, Ht, F}, {W, Ht, Z});      // right wall, -x
  quad(kWall, {W, 0, F}, {-W, 0, F}, {-W, Ht, F}, {W, Ht, F});    // front wall, -z
  // Back wall (+z) around the window x in [-1.2, 0.8], y in [0.8, 2.2].
  const float x0 = -1.2f, x1 = 0.8f, y0 = 0.8f, y1 = 2.2f;
  quad(kWall, {-W, 0, Z}, {W, 0, Z}, {W, y0, Z}, {-W, y0, Z});
  quad(kWall, {-W, y1, Z}, {W, y1, Z}, {W, Ht, Z}, {-W, Ht, Z});
  quad(kWall, {-W, y0, Z}, {x0, y0, Z}, {x0, y1, Z}, {-W, y1, Z});
  quad(kWall, {x1, y0, Z}, {W, y0, Z}, {W, y1, Z}, {x1, y1, Z});
  // Outside: an overcast backdrop, and the sun, a panel above the window's line of sight facing
  // the room.
  quad(kSky, {-8, -2, -9}, {8, -2, -9}, {8, 8, -9}, {-8, 8, -9});
  quad(kSun, {-1.6f, 3.0f, -6.0f}, {1.2f, 3.0f, -6.0f}, {1.2f, 3.6f, -6.0f}, {-1.6f, 3.6f, -6.0f});
  // Slats across the window: 0.01 thick, 0.05 deep, every 0.06.
  for (float y = y0 + 0.03f; y < y1; y += 0.06f)
    s.meshes.push_back(box(kSlat, {x0, y - 0.005f, Z - 0.025f}, {x1, y + 0.005f, Z + 0.025f}));
  // Cables hanging in front of the right wall.
  for (float x : {1.3f, 1.45f, 1.65f})
    s.meshes.push_back(
        box(kCable, {x - 0.003f, 0.2f, -1.5f - 0.003f}, {x + 0.003f, Ht, -1.5f + 0.003f}));
  return s;
}

}  // namespace

std::vector<std::string> builtin_scene_names() {
  return {"cornell", "clay", "stiff", "stiff-tiny", "stiff-huge", "wires", "blinds"};
}

Scene builtin_scene(const std::string& name) {
  if (name == "cornell") return cornell();
  if (name == "clay") return clay();
  if (name == "stiff") return stiff(1.0f, name);
  if (name == "stiff-tiny") return stiff(1e-4f, name);
  if (name == "stiff-huge") return stiff(1e5f, name);
  if (name == "wires") return wires();
  if (name == "blinds") return blinds();
  std::string names;
  for (auto& n : builtin_scene_names()) names += (names.empty() ? "builtin:" : ", builtin:") + n;
  throw Error("builtin:" + name, "unknown builtin scene (known: " + names + ")");
}

}  // namespace shiftstack::render
