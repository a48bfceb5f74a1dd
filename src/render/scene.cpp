#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <sstream>

#include "core/error.h"
#include "core/fp_mode.h"
#include "render/scene.h"

namespace shiftstack::render {

namespace {
void put(std::ostringstream& o, glm::vec3 v) {
  o << v.x << ' ' << v.y << ' ' << v.z << ' ';
}
}  // namespace

void add_quad(Mesh& m, glm::vec3 p0, glm::vec3 p1, glm::vec3 p2, glm::vec3 p3) {
  const unsigned b = unsigned(m.positions.size());
  m.positions.insert(m.positions.end(), {p0, p1, p2, p3});
  m.uvs.insert(m.uvs.end(), {{0, 0}, {1, 0}, {1, 1}, {0, 1}});
  m.triangles.push_back({b, b + 1, b + 2});
  m.triangles.push_back({b, b + 2, b + 3});
}

std::string Scene::description() const {
  std::ostringstream o;
  o.precision(9);
  o << "scene " << name << "\ncamera ";
  put(o, camera.position);
  put(o, camera.look_at);
  put(o, camera.up);
  o << camera.vfov_degrees << "\nenv ";
  put(o, environment);
  for (auto& m : materials) {
    o << "\nmat " << int(m.type) << ' ' << m.texture << ' ' << m.roughness << ' ' << m.ior << ' ';
    put(o, m.albedo);
    put(o, m.emission);
    if (m.two_sided_emission) o << "two-sided";
  }
  for (auto& t : textures) {
    o << "\ntex " << int(t.type) << ' ' << t.scale << ' ';
    put(o, t.a);
    put(o, t.b);
    if (t.type == Texture::Type::Image) {
      o << t.path << ' ' << t.identity << ' ';
      put(o, t.factor);
    }
  }
  for (auto& m : meshes) {
    o << "\nmesh " << m.material << ' ' << m.positions.size() << ' ' << m.triangles.size();
    for (auto& p : m.positions) put(o, p);
    for (auto& t : m.triangles) o << t.x << ' ' << t.y << ' ' << t.z << ' ';
    for (auto& uv : m.uvs) o << uv.x << ' ' << uv.y << ' ';
    for (auto& n : m.normals) put(o, n);
  }
  for (auto& s : spheres) {
    o << "\nsphere " << s.material << ' ' << s.radius << ' ';
    put(o, s.center);
  }
  return o.str();
}

void Scene::bounds(glm::vec3* lo, glm::vec3* hi) const {
  glm::vec3 a(INFINITY), b(-INFINITY);
  for (auto& m : meshes)
    for (auto& p : m.positions) {
      a = glm::min(a, p);
      b = glm::max(b, p);
    }
  for (auto& s : spheres) {
    a = glm::min(a, s.center - glm::vec3(s.radius));
    b = glm::max(b, s.center + glm::vec3(s.radius));
  }
  if (a.x > b.x) a = b = glm::vec3(0.0f);
  *lo = a;
  *hi = b;
}

int Scene::unit_exponent(const glm::vec3& lo, const glm::vec3& hi) {
  return nearest_power_of_two_exponent(glm::length(glm::dvec3(hi) - glm::dvec3(lo)));
}

void Scene::validate(const std::string& where) const {
  auto fail = [&](const std::string& why) { throw Error(where, why); };
  if (materials.empty()) fail("scene has no materials");
  if (meshes.empty() && spheres.empty()) fail("scene has no geometry");
  for (size_t i = 0; i < materials.size(); ++i) {
    auto& m = materials[i];
    const std::string id = "material " + std::to_string(i);
    if (!finite3(m.albedo) || !finite3(m.emission)) fail(id + " has a non-finite value");
    if (m.emission.x < 0 || m.emission.y < 0 || m.emission.z < 0)
      fail(id + " has negative emission");
    if (m.texture >= int(textures.size())) fail(id + " refers to a missing texture");
    if (m.type == Material::Type::Dielectric && !(m.ior > 0.0f && std::isfinite(m.ior)))
      fail(id + " has an invalid index of refraction");
    if (!(m.roughness >= 0.0f && std::isfinite(m.roughness))) fail(id + " has invalid roughness");
  }
  for (size_t i = 0; i < meshes.size(); ++i) {
    auto& m = meshes[i];
    const std::string id = "mesh " + std::to_string(i);
    if (m.material < 0 || m.material >= int(materials.size())) fail(id + " has no valid material");
    for (size_t v = 0; v < m.positions.size(); ++v)
      if (!finite3(m.positions[v]))
        fail(id + " has a non-finite vertex (vertex " + std::to_string(v) + " of " +
             std::to_string(m.positions.size()) + ")");
    for (auto& t : m.triangles)
      if (t.x >= m.positions.size() || t.y >= m.positions.size() || t.z >= m.positions.size())
        fail(id + " has a triangle index out of range");
    if (!m.uvs.empty() && m.uvs.size() != m.positions.size()) fail(id + " uv count mismatch");
    if (!m.normals.empty() && m.normals.size() != m.positions.size())
      fail(id + " normal count mismatch");
  }
  for (size_t i = 0; i < spheres.size(); ++i) {
    auto& s = spheres[i];
    const std::string id = "sphere " + std::to_string(i);
    if (s.material < 0 || s.material >= int(materials.size())) fail(id + " has no valid material");
    if (!finite3(s.center) || !(s.radius > 0.0f && std::isfinite(s.radius)))
      fail(id + " has an invalid center or radius");
  }
  // After the geometry: a camera framed from the geometry's bounds takes their fault, which is
  // the one to name.
  if (!finite3(camera.position) || !finite3(camera.look_at) || !finite3(camera.up))
    fail("camera has a non-finite coordinate");
  // in double: the squares of a far camera's float coordinates (past 1.8e19) overflow float
  const glm::dvec3 f = glm::dvec3(camera.look_at) - glm::dvec3(camera.position),
                   up = glm::dvec3(camera.up);
  if (glm::length(f) <= 0.0) fail("camera position equals look-at point");
  if (glm::length(glm::cross(f, up)) <= 1e-12 * glm::length(f) * glm::length(up))
    fail("camera up vector is parallel to the view direction");
  if (!(camera.vfov_degrees > 0.0f && camera.vfov_degrees < 180.0f))
    fail("camera field of view must be in (0, 180) degrees");
  {  // the camera, in the unit the scene is traced in, where the ray tracer takes a ray's origin
    glm::vec3 lo, hi;
    bounds(&lo, &hi);
    const glm::dvec3 c = glm::abs(glm::dvec3(camera.position));
    const double far = std::max({c.x, c.y, c.z}) * std::ldexp(1.0, -unit_exponent(lo, hi));
    if (!(far <= double(kMaxTracedCoordinate))) {
      char buf[160];
      std::snprintf(buf, sizeof buf,
                    "camera is %.3g times the scene's size from the origin, past the %.3g the ray "
                    "tracer takes: place it nearer",
                    far, double(kMaxTracedCoordinate));
      fail(buf);
    }
  }
  if (!finite3(environment) || environment.x < 0 || environment.y < 0 || environment.z < 0)
    fail("environment radiance must be finite and >= 0");
}

std::shared_ptr<const Scene> load_scene(const std::string& spec) {
  const std::string prefix = "builtin:";
  if (spec.rfind(prefix, 0) == 0) {
    auto scene = std::make_shared<Scene>(builtin_scene(spec.substr(prefix.size())));
    scene->validate(spec);
    return scene;
  }
  const std::string ext = std::filesystem::path(spec).extension().string();
  std::shared_ptr<Scene> scene;
  if (ext == ".obj" || ext == ".gltf" || ext == ".glb") {
    scene = std::make_shared<Scene>(load_mesh_file(spec, spec));
    light_fallback(*scene, spec);
  } else if (ext == ".json") {
    scene = std::make_shared<Scene>(load_scene_json(spec));
  } else {
    std::string names;
    for (auto& n : builtin_scene_names()) names += (names.empty() ? "builtin:" : ", builtin:") + n;
    throw Error(
        spec,
        "unknown scene: expected FILE.obj, FILE.gltf, FILE.glb, FILE.json or one of " + names);
  }
  scene->validate(spec);
  return scene;
}

}  // namespace shiftstack::render
