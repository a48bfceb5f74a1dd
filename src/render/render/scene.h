// The scene as plain data. Loaders (the builtin scenes now, files later) fill a Scene; the
// renderer compiles it for Embree and never needs to know where it came from.
#pragma once

#include <cmath>
#include <glm/glm.hpp>
#include <memory>
#include <string>
#include <vector>

namespace shiftstack::render {

// Every component of v is finite (the loaders' and the renderer's checks).
inline bool finite3(glm::vec3 v) {
  return std::isfinite(v.x) && std::isfinite(v.y) && std::isfinite(v.z);
}

struct Camera {
  glm::vec3 position{0, 0, 5};
  glm::vec3 look_at{0, 0, 0};
  glm::vec3 up{0, 1, 0};
  float vfov_degrees = 40.0f;  // vertical field of view
};

// Textures: a procedural checker, or an image file read through OpenImageIO's TextureSystem
// (with a bounded cache). uv (0, 0) is the image's top-left corner (glTF's convention; the OBJ
// loader flips v).
struct Texture {
  enum class Type { Checker, Image } type = Type::Checker;
  glm::vec3 a{0.8f}, b{0.2f};
  float scale = 8.0f;    // checks per unit of uv
  std::string path;      // Image: the file
  glm::vec3 factor{1};   // Image: multiplies the texel (glTF baseColorFactor)
  std::string identity;  // Image: size and modification time of the file, for the settings hash
};

struct Material {
  enum class Type { Diffuse, Conductor, Dielectric } type = Type::Diffuse;
  glm::vec3 albedo{0.8f};    // Diffuse: reflectance; Conductor: Fresnel reflectance at normal (F0)
  int texture = -1;          // Diffuse only: index into Scene::textures, replaces albedo
  float roughness = 0.0f;    // Conductor: GGX alpha (clamped to >= 1e-4)
  float ior = 1.5f;          // Dielectric: index of refraction (outside is vacuum)
  glm::vec3 emission{0.0f};  // radiance emitted from the front face (triangle winding normal)
  bool two_sided_emission = false;  // emits from both faces (scene files whose winding is unknown)
  bool emits() const { return emission.x > 0 || emission.y > 0 || emission.z > 0; }
  bool is_delta() const {
    return type == Type::Dielectric || (type == Type::Conductor && roughness < 1e-4f);
  }
};

struct Mesh {
  std::vector<glm::vec3> positions;
  std::vector<glm::uvec3> triangles;
  std::vector<glm::vec2> uvs;      // per vertex, optional
  std::vector<glm::vec3> normals;  // per vertex, optional (smooth shading)
  int material = 0;
};

struct Sphere {
  glm::vec3 center{0.0f};
  float radius = 1.0f;
  int material = 0;
};

// Render settings a scene file may suggest (a command-line flag wins); unset: <= 0.
struct RenderHints {
  int width = 0, height = 0, spp = 0, passes = 0, max_depth = 0;
};

struct Scene {
  std::string name;
  RenderHints hints;
  Camera camera;
  glm::vec3 environment{0.0f};  // constant radiance of rays that escape
  std::vector<Material> materials;
  std::vector<Texture> textures;
  std::vector<Mesh> meshes;
  std::vector<Sphere> spheres;
  // Temporary files the scene reads (copies of textures embedded in a glTF), removed when the
  // last copy of the scene is gone.
  std::vector<std::shared_ptr<const std::string>> owned_files;

  // A canonical text of everything that changes the pixels, for the settings hash.
  std::string description() const;
  // Axis-aligned bounds of all geometry.
  void bounds(glm::vec3* lo, glm::vec3* hi) const;
  // The exponent k of the unit 2^k the renderer traces in: the power of two nearest the length of
  // the bounds' diagonal (in double), within +-100 (nearest_power_of_two_exponent).
  static int unit_exponent(const glm::vec3& lo, const glm::vec3& hi);
  // Throws shiftstack::Error naming `where` if indices, sizes or values are invalid.
  void validate(const std::string& where) const;
};

// The largest coordinate, in the tracing unit, of a ray origin that Embree traces (its FLT_LARGE:
// a camera past it fails Embree's own check of the ray).
inline constexpr float kMaxTracedCoordinate = 1.844e18f;

// Adds an axis-aligned-ish quad p0,p1,p2,p3 (counter-clockwise seen from the front) with uvs.
void add_quad(Mesh& m, glm::vec3 p0, glm::vec3 p1, glm::vec3 p2, glm::vec3 p3);

// Builtin scenes by name ("cornell", "furnace", ...). Throws shiftstack::Error for unknown names.
Scene builtin_scene(const std::string& name);
std::vector<std::string> builtin_scene_names();

// Resolves a SCENE argument: "builtin:NAME", FILE.obj (with its .mtl), FILE.gltf / FILE.glb, or
// FILE.json (a scene file: meshes, camera, environment, render hints). What a file asks for and
// the renderer does not support is a warning on the log; a missing or malformed file, or a
// missing texture, throws Error("FILE", reason).
std::shared_ptr<const Scene> load_scene(const std::string& spec);

// Camera settings from the command line; each set field replaces the scene's.
struct CameraOverride {
  bool has_position = false, has_look_at = false, has_up = false, has_fov = false;
  glm::vec3 position{0}, look_at{0}, up{0, 1, 0};
  float fov_degrees = 40.0f;
  bool any() const { return has_position || has_look_at || has_up || has_fov; }
};
void apply_camera(const CameraOverride& c, Scene* scene);

// Loaders, one per format (what load_scene dispatches to); `path` names errors and warnings.
Scene load_obj(const std::string& path);
Scene load_gltf(const std::string& path);
Scene load_scene_json(const std::string& path);
// FILE.obj, FILE.gltf or FILE.glb by its extension; Error(where, ...) for any other.
Scene load_mesh_file(const std::string& path, const std::string& where);
// Gives a scene with neither emitters nor environment a white environment, with a warning.
void light_fallback(Scene& s, const std::string& where);

}  // namespace shiftstack::render
