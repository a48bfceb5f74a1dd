// Scene files: OBJ/MTL, glTF 2.0 and the JSON scene file, against builtin equivalents; camera
// flags, warnings for what the renderer does not support, one-line errors for broken input.
#include <gtest/gtest.h>

#include <cmath>
#include <fstream>

#include "core/error.h"
#include "exr_test_util.h"
#include "render/render.h"
#include "stream/pass_io.h"
#include "test_util.h"

using namespace shiftstack;
using namespace shiftstack::render;
using glm::vec3;
using testutil::run_cli;

namespace {

void write(const std::string& path, const std::string& text) {
  std::ofstream(path) << text;
}

// A 64x64 sRGB checker PNG, 8x8 pixels per check: 8 checks per unit of uv, as Texture::Checker.
void write_checker_png(const std::string& path, unsigned char a, unsigned char b) {
  std::vector<unsigned char> px(64 * 64 * 3);
  for (int y = 0; y < 64; ++y)
    for (int x = 0; x < 64; ++x)
      for (int c = 0; c < 3; ++c)
        px[size_t(y * 64 + x) * 3 + size_t(c)] = ((x / 8 + y / 8) & 1) ? b : a;
  stream::PngWriter w(path, 64, 64, {});
  w.write_rows(0, 64, px.data());
  w.commit();
}

float srgb_to_linear(unsigned char v) {
  const float s = v / 255.0f;
  return s <= 0.04045f ? s / 12.92f : std::pow((s + 0.055f) / 1.055f, 2.4f);
}

vec3 mean_colour(const Scene& s, RenderSettings st) {
  Renderer r(std::make_shared<Scene>(s), st);
  PlanarImage img(Region::of_size(st.width, st.height), ChannelSet::all());
  r.render_rows(0, Shift{}, img);
  vec3 m(0.0f);
  for (int i = 0; i < st.width * st.height; ++i)
    m += vec3(img.plane(Channel::R)[i], img.plane(Channel::G)[i], img.plane(Channel::B)[i]);
  return m / float(st.width * st.height);
}

// The builtin Cornell box without its spheres, with a white floor and a two-sided light (what an
// OBJ of it gives), and that OBJ, written from the same quads.
Scene cornell_quads() {
  Scene s = builtin_scene("cornell");
  s.spheres.clear();
  s.textures.clear();
  s.materials[3] = s.materials[0];  // the checker floor becomes white
  for (auto& m : s.materials) m.two_sided_emission = m.emits();
  return s;
}

void write_obj_of(const Scene& s, const std::string& dir) {
  std::ofstream obj(dir + "/cornell.obj"), mtl(dir + "/cornell.mtl");
  obj << "mtllib cornell.mtl\n";
  for (size_t i = 0; i < s.materials.size(); ++i) {
    const auto& m = s.materials[i];
    mtl << "newmtl m" << i << "\nKd " << m.albedo.x << " " << m.albedo.y << " " << m.albedo.z
        << "\nKe " << m.emission.x << " " << m.emission.y << " " << m.emission.z << "\n";
  }
  int base = 1;
  for (const auto& mesh : s.meshes) {
    for (auto& p : mesh.positions) obj << "v " << p.x << " " << p.y << " " << p.z << "\n";
    obj << "usemtl m" << mesh.material << "\n";
    for (auto& t : mesh.triangles)
      obj << "f " << base + int(t.x) << " " << base + int(t.y) << " " << base + int(t.z) << "\n";
    base += int(mesh.positions.size());
  }
}

}  // namespace

TEST(SceneFiles, ObjCornellBoxRendersLikeTheBuiltinOne) {
  testutil::TempDir dir;
  const Scene ref = cornell_quads();
  write_obj_of(ref, dir.path());
  Scene obj = load_obj(dir / "cornell.obj");
  obj.camera = ref.camera;
  size_t tris = 0, ref_tris = 0;
  for (auto& m : obj.meshes) tris += m.triangles.size();
  for (auto& m : ref.meshes) ref_tris += m.triangles.size();
  ASSERT_EQ(tris, ref_tris);
  const RenderSettings st{40, 30, 256, 6, 3};
  const vec3 a = mean_colour(ref, st), b = mean_colour(obj, st);
  for (int c = 0; c < 3; ++c) EXPECT_NEAR(b[c], a[c], 0.03f * a[c]) << c;
  // The command line renders it, with the camera from flags.
  auto r = run_cli("render " + dir / "cornell.obj" + " --out " + dir / "out" +
                   " --passes 1 --spp 2 --width 16 --height 12 --camera-pos 0,0,3.9 --look-at 0,0,0"
                   " --fov 39 --quiet");
  EXPECT_EQ(r.code, 0) << r.output;
  EXPECT_TRUE(std::filesystem::exists(dir / "out/pass_0000.exr"));
}

// An OBJ without a camera is framed from its bounds at any scale: the camera kept 1e-6 units away
// from scenes smaller than that (a dot in the middle of the image at 1e-8 units), and the camera
// check's float squares overflowed for a far one.
TEST(SceneFiles, ObjIsFramedAtAnyScale) {
  testutil::TempDir dir;
  Scene ref = cornell_quads();
  write_obj_of(ref, dir.path());
  const Scene unit = load_obj(dir / "cornell.obj");
  const float d = glm::length(unit.camera.position - unit.camera.look_at);
  for (float k : {1e-12f, 1e-8f, 1e20f, 1e35f}) {
    Scene s = ref;
    for (Mesh& m : s.meshes)
      for (glm::vec3& p : m.positions) p *= k;
    testutil::TempDir sub;
    write_obj_of(s, sub.path());
    const Scene o = load_obj(sub / "cornell.obj");
    EXPECT_NO_THROW(o.validate("scaled")) << k;
    const double dk = glm::length(glm::dvec3(o.camera.position) - glm::dvec3(o.camera.look_at));
    EXPECT_NEAR(dk / (double(d) * k), 1.0, 1e-5) << k;
    EXPECT_NEAR(o.camera.look_at.x / k, unit.camera.look_at.x, 1e-5) << k;
  }
}

TEST(SceneFiles, TexturedGltfRendersLikeTheBuiltinChecker) {
  // A floor with a checker image texture, lit by an emissive quad (emissive strength extension),
  // seen by the file's camera: the builtin equivalent has the procedural checker of the same
  // (linear) colours.
  testutil::TempDir dir;
  write_checker_png(dir / "checker.png", 200, 30);
  // Two quads: floor y = -1 (uv 0..1) and a light at y = 1 facing down; a camera at z = 4.
  const float P[] = {-1,    -1, 1,     1,    -1, 1,     1,    -1, -1,   -1,    -1, -1,     // floor
                     -0.5f, 1,  -0.5f, 0.5f, 1,  -0.5f, 0.5f, 1,  0.5f, -0.5f, 1,  0.5f};  // light
  const float T[] = {0, 0, 1, 0, 1, 1, 0, 1, 0, 0, 1, 0, 1, 1, 0, 1};
  const uint16_t I[] = {0, 1, 2, 0, 2, 3, 0, 2, 1, 0, 3, 2};  // floor up, light up (see below)
  std::string bytes(reinterpret_cast<const char*>(P), sizeof P);
  bytes += std::string(reinterpret_cast<const char*>(T), sizeof T);
  bytes += std::string(reinterpret_cast<const char*>(I), sizeof I);
  std::ofstream(dir / "quads.bin", std::ios::binary) << bytes;
  write(dir / "scene.gltf", R"({
    "asset": {"version": "2.0"},
    "extensionsUsed": ["KHR_materials_emissive_strength", "KHR_lights_punctual"],
    "buffers": [{"uri": "quads.bin", "byteLength": )" +
                                std::to_string(bytes.size()) + R"(}],
    "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": 96},
                    {"buffer": 0, "byteOffset": 96, "byteLength": 64},
                    {"buffer": 0, "byteOffset": 160, "byteLength": 24}],
    "accessors": [
      {"bufferView": 0, "byteOffset": 0, "componentType": 5126, "count": 4, "type": "VEC3", "min": [-1,-1,-1], "max": [1,-1,1]},
      {"bufferView": 0, "byteOffset": 48, "componentType": 5126, "count": 4, "type": "VEC3", "min": [-0.5,1,-0.5], "max": [0.5,1,0.5]},
      {"bufferView": 1, "byteOffset": 0, "componentType": 5126, "count": 4, "type": "VEC2"},
      {"bufferView": 2, "byteOffset": 0, "componentType": 5123, "count": 6, "type": "SCALAR"},
      {"bufferView": 2, "byteOffset": 12, "componentType": 5123, "count": 6, "type": "SCALAR"}],
    "images": [{"uri": "checker.png"}],
    "textures": [{"source": 0}],
    "materials": [
      {"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}, "metallicFactor": 0}},
      {"pbrMetallicRoughness": {"baseColorFactor": [0,0,0,1], "metallicFactor": 0},
       "emissiveFactor": [1, 1, 1], "normalTexture": {"index": 0}, "doubleSided": true,
       "extensions": {"KHR_materials_emissive_strength": {"emissiveStrength": 5}}}],
    "meshes": [
      {"primitives": [{"attributes": {"POSITION": 0, "TEXCOORD_0": 2}, "indices": 3, "material": 0}]},
      {"primitives": [{"attributes": {"POSITION": 1, "TEXCOORD_0": 2}, "indices": 4, "material": 1}]}],
    "cameras": [{"type": "perspective", "perspective": {"yfov": 0.8, "znear": 0.1}}],
    "extensions": {"KHR_lights_punctual": {"lights": [{"type": "point", "color": [1,1,1]}]}},
    "nodes": [{"mesh": 0}, {"mesh": 1, "translation": [0, -0.2, 0]},
              {"camera": 0, "translation": [0, 1.5, 3], "rotation": [-0.2588, 0, 0, 0.9659]},
              {"extensions": {"KHR_lights_punctual": {"light": 0}}}],
    "scenes": [{"nodes": [0, 1, 2, 3]}], "scene": 0})");
  const Scene g = load_gltf(dir / "scene.gltf");
  ASSERT_EQ(g.meshes.size(), 2u);
  EXPECT_NEAR(g.meshes[1].positions[0].y, 0.8f, 1e-6f);  // the node's translation
  EXPECT_NEAR(g.camera.vfov_degrees, 0.8f * 180.0f / 3.14159265f, 1e-3f);
  EXPECT_EQ(g.camera.position, vec3(0, 1.5f, 3));
  EXPECT_LT(g.camera.look_at.y, 1.5f - 0.4f);  // tilted down 30 degrees by the node's rotation
  ASSERT_EQ(g.textures.size(), 1u);
  EXPECT_EQ(g.textures[0].type, Texture::Type::Image);

  Scene ref = g;  // the same scene with the procedural checker of the decoded colours
  ref.textures[0] = Texture{};
  ref.textures[0].a = vec3(srgb_to_linear(200));
  ref.textures[0].b = vec3(srgb_to_linear(30));
  ref.textures[0].scale = 8.0f;
  const RenderSettings st{48, 36, 128, 4, 5};
  const vec3 a = mean_colour(ref, st), b = mean_colour(g, st);
  for (int c = 0; c < 3; ++c) EXPECT_NEAR(b[c], a[c], 0.03f * a[c]) << c;
  EXPECT_GT(a.x, 0.01f);

  // The command line: renders, and warns about what it leaves out.
  auto r = run_cli("render " + dir / "scene.gltf" + " --out " + dir / "out" +
                   " --passes 1 --spp 1 --width 16 --height 12");
  EXPECT_EQ(r.code, 0) << r.output;
  EXPECT_NE(r.output.find("warning: " + dir / "scene.gltf" + ": punctual lights"),
            std::string::npos)
      << r.output;
  EXPECT_NE(r.output.find("normal maps are not supported"), std::string::npos) << r.output;
}

TEST(SceneFiles, GlbWithAnEmbeddedTextureRenders) {
  // A binary glTF whose PNG lives in its own buffer: written to a temporary file for the
  // TextureSystem, the texture must show (a white texture lights the floor, a black one not).
  for (unsigned char v : {255, 0}) {
    testutil::TempDir dir;
    write_checker_png(dir / "t.png", v, v);
    const std::string png = testutil::read_file(dir / "t.png");
    const float P[] = {-1, 0, 1, 1, 0, 1, 1, 0, -1, -1, 0, -1};
    const float T[] = {0, 0, 1, 0, 1, 1, 0, 1};
    const uint16_t I[] = {0, 1, 2, 0, 2, 3, 0, 0};  // padded to 4 bytes
    std::string bin(reinterpret_cast<const char*>(P), sizeof P);
    bin += std::string(reinterpret_cast<const char*>(T), sizeof T);
    bin += std::string(reinterpret_cast<const char*>(I), sizeof I);
    const size_t png_at = bin.size();
    bin += png;
    while (bin.size() % 4) bin.push_back('\0');
    std::string json = R"({"asset": {"version": "2.0"},
      "buffers": [{"byteLength": )" +
                       std::to_string(bin.size()) + R"(}],
      "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": 48},
                      {"buffer": 0, "byteOffset": 48, "byteLength": 32},
                      {"buffer": 0, "byteOffset": 80, "byteLength": 12},
                      {"buffer": 0, "byteOffset": )" +
                       std::to_string(png_at) + R"(, "byteLength": )" + std::to_string(png.size()) +
                       R"(}],
      "accessors": [
        {"bufferView": 0, "componentType": 5126, "count": 4, "type": "VEC3", "min": [-1,0,-1], "max": [1,0,1]},
        {"bufferView": 1, "componentType": 5126, "count": 4, "type": "VEC2"},
        {"bufferView": 2, "componentType": 5123, "count": 6, "type": "SCALAR"}],
      "images": [{"bufferView": 3, "mimeType": "image/png"}],
      "textures": [{"source": 0}],
      "materials": [{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}, "metallicFactor": 0}}],
      "meshes": [{"primitives": [{"attributes": {"POSITION": 0, "TEXCOORD_0": 1}, "indices": 2, "material": 0}]}],
      "nodes": [{"mesh": 0}], "scenes": [{"nodes": [0]}], "scene": 0})";
    while (json.size() % 4) json.push_back(' ');
    auto u32 = [](uint32_t x) { return std::string(reinterpret_cast<const char*>(&x), 4); };
    const std::string glb = u32(0x46546C67) + u32(2) +
                            u32(uint32_t(12 + 8 + json.size() + 8 + bin.size())) +
                            u32(uint32_t(json.size())) + u32(0x4E4F534A) + json +
                            u32(uint32_t(bin.size())) + u32(0x004E4942) + bin;
    std::ofstream(dir / "plane.glb", std::ios::binary) << glb;
    Scene g = *load_scene(dir / "plane.glb");
    ASSERT_EQ(g.textures.size(), 1u);
    EXPECT_EQ(g.environment, vec3(1.0f));  // no light in the file: the white environment
    g.camera.position = {0, 1.5f, 0.01f};  // sees only the plane
    g.camera.look_at = {0, 0, 0};
    const vec3 m = mean_colour(g, {16, 12, 16, 2, 1});
    if (v == 255)
      EXPECT_GT(m.x, 0.3f);
    else
      EXPECT_LT(m.x, 1e-6f);
  }
}

TEST(SceneFiles, JsonSceneFileSetsCameraEnvironmentAndRenderHints) {
  testutil::TempDir dir;
  write_obj_of(cornell_quads(), dir.path());
  write(dir / "scene.json", R"({"meshes": ["cornell.obj"],
    "camera": {"position": [0, 0, 3.9], "look_at": [0, 0, 0], "fov": 39, "lookat": [1, 1, 1]},
    "environment": [0.1, 0.1, 0.1],
    "render": {"width": 20, "height": 10, "spp": 2, "passes": 2, "sppp": 4},
    "colour": "blue"})");
  const Scene s = load_scene_json(dir / "scene.json");
  EXPECT_EQ(s.camera.position, vec3(0, 0, 3.9f));
  EXPECT_EQ(s.environment, vec3(0.1f));
  EXPECT_EQ(s.hints.width, 20);
  auto r = run_cli("render " + dir / "scene.json" + " --out " + dir / "a" + " --height 12");
  ASSERT_EQ(r.code, 0) << r.output;
  EXPECT_NE(r.output.find("unknown key \"colour\""), std::string::npos) << r.output;
  // typos inside the objects too, each named where it is
  EXPECT_NE(r.output.find("scene.json: camera: unknown key \"lookat\" (ignored)"),
            std::string::npos)
      << r.output;
  EXPECT_NE(r.output.find("scene.json: render: unknown key \"sppp\" (ignored)"), std::string::npos)
      << r.output;
  const auto h = stream::read_pass_header(dir / "a/pass_0001.exr");  // passes: 2 from the file
  EXPECT_EQ(h.data_window.width(), 20);                              // from the file
  EXPECT_EQ(h.data_window.height(), 12);                             // the flag wins
  EXPECT_FALSE(std::filesystem::exists(dir / "a/pass_0002.exr"));
}

// A reflectance outside [0, 1] (a surface giving back more light than it gets, or a negative
// colour, which gave negative samples) and a negative emission are clamped, with a warning naming
// the file, the material and the value; OBJ's Kd, Ks and Ke, glTF's baseColorFactor and emission.
// An MTL colour of one value is that value for all three (the MTL format's rule): tinyobjloader
// read "Kd 0.5" as 0.5 0 0, a red, without a word. Two values, four, or none are an error, and a
// scalar line (d, Ns, ...) of other than one value.
TEST(SceneFiles, MtlColourOfOneValueIsGrey) {
  testutil::TempDir dir;
  write(dir / "g.mtl", "newmtl grey\nKd 0.5 # one value: grey\nnewmtl lamp\nKd 0 0 0\nKe 2\n");
  write(dir / "g.obj",
        "mtllib g.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nusemtl grey\nf 1 2 3\n"
        "usemtl lamp\nf 1 2 4\n");
  const Scene s = load_obj(dir / "g.obj");
  ASSERT_EQ(s.meshes.size(), 2u);
  for (const Mesh& m : s.meshes) {
    const Material& mat = s.materials[size_t(m.material)];
    if (mat.emits())
      EXPECT_EQ(mat.emission, vec3(2.0f));
    else
      EXPECT_EQ(mat.albedo, vec3(0.5f));
  }
  for (const char* bad :
       {"Kd 0.5 0.2", "Kd 0.5 0.2 0.1 0.9", "Kd", "d 0.5 0.7", "Ns", "illum 4.5", "illum x"}) {
    write(dir / "b.mtl", std::string("newmtl b\n") + bad + "\n");
    write(dir / "b.obj", "mtllib b.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nusemtl b\nf 1 2 3\n");
    try {
      load_obj(dir / "b.obj");
      ADD_FAILURE() << bad << " was read";
    } catch (const shiftstack::Error& e) {
      EXPECT_NE(std::string(e.what()).find(
                    "b.mtl:2: " + std::string(bad).substr(0, std::string(bad).find(' ')) + " has"),
                std::string::npos)
          << e.what();
    }
  }
}

TEST(SceneFiles, MaterialColoursOutsideTheirRangeAreClampedWithAWarning) {
  testutil::TempDir dir;
  write(dir / "m.mtl",
        "newmtl wall\nKd 1.5 0.5 -0.2\nnewmtl metal\nKd 0 0 0\nKs 1.2 0.9 0.9\nNs 100\n"
        "newmtl light\nKd 0 0 0\nKe -1 2 2\n");
  write(dir / "m.obj",
        "mtllib m.mtl\nv -1 -1 0\nv 1 -1 0\nv 1 1 0\nv -1 1 0\nv -1 -1 -1\nv 1 -1 -1\n"
        "usemtl wall\nf 1 2 3\nusemtl metal\nf 1 3 4\nusemtl light\nf 1 5 6\n");
  const Scene o = load_obj(dir / "m.obj");
  ASSERT_GE(o.materials.size(), 3u);
  EXPECT_EQ(o.materials[0].albedo, vec3(1.0f, 0.5f, 0.0f));
  EXPECT_EQ(o.materials[1].type, Material::Type::Conductor);
  EXPECT_EQ(o.materials[1].albedo, vec3(1.0f, 0.9f, 0.9f));
  EXPECT_EQ(o.materials[2].emission, vec3(0.0f, 2.0f, 2.0f));
  auto r = run_cli("render " + dir / "m.obj" + " --out " + dir / "out" +
                   " --passes 1 --spp 1 --width 8 --height 8 --camera-pos 0,0,3 --look-at 0,0,0");
  ASSERT_EQ(r.code, 0) << r.output;
  for (const std::string w :
       {": material 'wall': Kd 1.5 0.5 -0.2 outside [0, 1], clamped to 1 0.5 0",
        ": material 'metal': Ks 1.2 0.9 0.9 outside [0, 1], clamped to 1 0.9 0.9",
        ": material 'light': Ke -1 2 2 is negative, clamped to 0 2 2"})
    EXPECT_NE(r.output.find("warning: " + dir / "m.obj" + w), std::string::npos) << r.output;
  // No negative sample from a negative colour.
  const PlanarImage img = testutil::read_pass(stream::read_pass_header(dir / "out/pass_0000.exr"),
                                              ChannelSet::of_groups({ChannelGroup::Color}));
  for (Channel c : {Channel::R, Channel::G, Channel::B})
    for (int i = 0; i < 64; ++i) EXPECT_GE(img.plane(c)[i], 0.0f);

  const float P[] = {-1, -1, 0, 1, -1, 0, 1, 1, 0};
  const uint16_t I[] = {0, 1, 2};
  std::string bytes(reinterpret_cast<const char*>(P), sizeof P);
  bytes += std::string(reinterpret_cast<const char*>(I), sizeof I);
  std::ofstream(dir / "t.bin", std::ios::binary) << bytes;
  write(dir / "t.gltf", R"({
    "asset": {"version": "2.0"},
    "buffers": [{"uri": "t.bin", "byteLength": )" +
                            std::to_string(bytes.size()) + R"(}],
    "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": 36},
                    {"buffer": 0, "byteOffset": 36, "byteLength": 6}],
    "accessors": [
      {"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3", "min": [-1,-1,0], "max": [1,1,0]},
      {"bufferView": 1, "componentType": 5123, "count": 3, "type": "SCALAR"}],
    "materials": [{"name": "hot", "pbrMetallicRoughness": {"baseColorFactor": [2, 0.5, -1, 1]},
                   "emissiveFactor": [1, -0.5, 1]}],
    "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "indices": 1, "material": 0}]}],
    "nodes": [{"mesh": 0}], "scenes": [{"nodes": [0]}], "scene": 0})");
  const Scene g = load_gltf(dir / "t.gltf");
  ASSERT_FALSE(g.materials.empty());
  const Material& m = g.materials[g.meshes.at(0).material];
  EXPECT_EQ(m.albedo, vec3(1.0f, 0.5f, 0.0f));
  EXPECT_EQ(m.emission, vec3(1.0f, 0.0f, 1.0f));
  r = run_cli("render " + dir / "t.gltf" + " --out " + dir / "out2 --passes 1 --spp 1 --width 8" +
              " --height 8");
  ASSERT_EQ(r.code, 0) << r.output;
  EXPECT_NE(r.output.find("material 0 'hot': baseColorFactor 2 0.5 -1 outside [0, 1], clamped to "
                          "1 0.5 0"),
            std::string::npos)
      << r.output;
  EXPECT_NE(r.output.find("material 0 'hot': emission 1 -0.5 1 is negative, clamped to 1 0 1"),
            std::string::npos)
      << r.output;
}

TEST(SceneFiles, BrokenInputGivesOneLineErrors) {
  testutil::TempDir dir;
  struct Case {
    std::string file, text, expect;
  } cases[] = {
      {"missing.obj", "", "no such file"},
      // a name past NAME_MAX (255 bytes): "no such file", not std::filesystem's exception
      {std::string(300, 'n') + ".obj", "", "no such file"},
      {std::string(300, 'g') + ".gltf", "", "no such file"},
      {"notex.obj", "mtllib notex.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nusemtl a\nf 1 2 3\n",
       "texture " + dir / "nothere.png" + " not found"},
      {"bad.gltf", "{\"asset\": {\"version\": \"2.0\"}, \"nodes\": [", "bad.gltf"},
      {"empty.obj", "# nothing\n", "no triangles"},
      // a coordinate over float's range: named as the vertex's fault, not the camera's framed
      // from it
      {"inf.obj", "mtllib lit.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 1e39\nusemtl l\nf 1 2 3\n",
       "mesh 0 has a non-finite vertex (vertex 2 of 3)"},
      // values tinyobjloader would read as 0 without a word
      {"nan.obj", "v 0 0 0\nv 1 0 0\n# a comment\nv 0 1 nan\nf 1 2 3\n",
       "nan.obj:4: v has 'nan', not a finite number"},
      {"word.obj", "mtllib word.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nusemtl w\nf 1 2 3\n",
       "word.mtl:2: Kd has 'O.5', not a finite number"},
      // a vertex or normal short of a coordinate (tinyobjloader: 0)
      {"short.obj", "v 0 0 0\nv 1 0\nv 0 1 0\nf 1 2 3\n", "short.obj:2: v has 2 values, not x y z"},
      {"shortn.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nvn 0 1\nf 1//1 2//1 3//1\n",
       "shortn.obj:4: vn has 2 values, not x y z"},
      // face corners tinyobjloader reads as 3 without a word
      {"frac.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nf 1 2 3.5\n",
       "frac.obj:5: f has '3.5', not a vertex index"},
      {"exp.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nvn 0 0 1\nf 1//1 2//1 3//1e1 # n\n",
       "exp.obj:5: f has '3//1e1', not a vertex index"},
      {"suffix.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nl 1 2x\n",
       "suffix.obj:5: l has '2x', not a vertex index"},
      // bounds near float's largest: no camera framing them lies within float
      {"huge.obj", "v -3e38 -3e38 -1e38\nv 3e38 -3e38 -1e38\nv 0 3e38 -1e38\nf 1 2 3\n",
       "huge.obj: the scene is too large to frame a camera for it in float"},
      {"bad.json", "{\"meshes\": 3}", "needs a \"meshes\" array"},
      {"scene.txt", "x", "unknown scene"},
  };
  write(dir / "notex.mtl", "newmtl a\nKd 1 1 1\nmap_Kd nothere.png\n");
  write(dir / "lit.mtl", "newmtl l\nKe 1 1 1\n");
  write(dir / "word.mtl", "newmtl w\nKd 0.5 O.5 0.5 # a letter O\nKe 1 1 1\n");
  for (const auto& c : cases) {
    if (!c.text.empty()) write(dir / c.file, c.text);
    auto r = run_cli("render " + dir / c.file + " --out " + dir / "out --passes 1 --spp 1");
    EXPECT_EQ(r.code, 1) << c.file << "\n" << r.output;
    EXPECT_NE(r.output.find("shiftstack: error: " + dir / ""), std::string::npos) << r.output;
    EXPECT_NE(r.output.find(c.expect), std::string::npos) << c.file << "\n" << r.output;
    EXPECT_EQ(std::count(r.output.begin(), r.output.end(), '\n'), 1) << r.output;
  }
  // An mtllib name past NAME_MAX (found by fuzz_scene_file: std::filesystem threw, the process
  // aborted): tinyobjloader's warning, the default material.
  write(dir / "long.obj", "mtllib " + std::string(300, 'm') +
                              ".mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\n"
                              "f 1 2 3\n");
  auto r = run_cli("render " + dir / "long.obj" + " --out " + dir / "out_long" +
                   " --passes 1 --spp 1 --width 4 --height 4 --quiet");
  EXPECT_EQ(r.code, 0) << r.output;
  EXPECT_NE(r.output.find("Failed to load material file"), std::string::npos) << r.output;
  // tinyobjloader's "Degenerated face found\n." is one warning, not a second one of "."
  write(dir / "degenerate.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2\nf 1 2 3\n");
  r = run_cli("render " + dir / "degenerate.obj" + " --out " + dir / "out_degenerate" +
              " --passes 1 --spp 1 --width 4 --height 4 --quiet");
  EXPECT_EQ(r.code, 0) << r.output;
  EXPECT_NE(r.output.find("degenerate.obj: Degenerated face found\n"), std::string::npos)
      << r.output;
  EXPECT_EQ(r.output.find("degenerate.obj: .\n"), std::string::npos) << r.output;
  r = run_cli("render builtin:cornell --out " + dir / "out" + " --camera-pos 1,2");
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.output.find("--camera-pos: expected X,Y,Z"), std::string::npos) << r.output;
  r = run_cli("render builtin:cornell --out " + dir / "out" +
              " --camera-pos 0,0,0 --look-at 0,0,0");
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.output.find("camera position equals look-at point"), std::string::npos) << r.output;
}
