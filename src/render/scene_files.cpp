// Scene files: Wavefront OBJ/MTL (tinyobjloader), glTF 2.0 (tinygltf) and shiftstack's JSON scene
// file, all filling the plain-data Scene. What a file asks for that the renderer cannot do is a
// warning on the log (and the feature is left out); what makes the file unusable is an Error.
#include <sys/stat.h>
#include <tiny_gltf.h>
#include <tiny_obj_loader.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <cctype>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <glm/gtc/matrix_inverse.hpp>
#include <glm/gtc/quaternion.hpp>
#include <glm/gtc/type_ptr.hpp>
#include <map>
#include <nlohmann/json.hpp>
#include <set>
#include <sstream>
#include <type_traits>

#include "core/error.h"
#include "core/json_file.h"
#include "core/progress.h"
#include "render/scene.h"

namespace shiftstack::render {

namespace fs = std::filesystem;
using glm::vec2;
using glm::vec3;

namespace {

void warn(const std::string& where, const std::string& what) {
  log_line("warning: " + where + ": " + what);
}

std::string first_line(const std::string& s) {
  std::string l = s.substr(0, s.find('\n'));
  while (!l.empty() && (l.back() == '\r' || l.back() == ' ')) l.pop_back();
  return l;
}

// A loader's warnings, one per line, each naming `path`; a line without a letter ends the one
// before it (tinyobjloader's "Degenerated face found\n.") and is not one of its own.
void warn_lines(const std::string& path, const std::string& text) {
  std::istringstream ws(text);
  for (std::string line; std::getline(ws, line);)
    if (std::any_of(line.begin(), line.end(),
                    [](char c) { return std::isalpha(static_cast<unsigned char>(c)); }))
      warn(path, first_line(line));
}

std::string vec3_text(vec3 v) {
  char buf[96];
  std::snprintf(buf, sizeof buf, "%g %g %g", double(v.x), double(v.y), double(v.z));
  return buf;
}

// A colour as the renderer takes it: a reflectance (Kd, Ks as a conductor's F0,
// baseColorFactor; hi = 1) in [0, 1] per channel, an emission (hi = +inf) >= 0. A reflectance
// above 1 reflects more light than the surface receives (the paths' throughput then grows without
// bound), a negative colour gave negative samples; outside, the value is clamped as pbrt-v4 clamps
// reflectances, with a warning naming the material and the value. Not a number stays for
// Scene::validate to refuse.
vec3 in_range(vec3 v, float hi, const std::string& where, const std::string& id, const char* what) {
  if (!finite3(v)) return v;
  const vec3 c = glm::clamp(v, vec3(0.0f), vec3(hi));
  if (c != v)
    warn(where, id + ": " + what + " " + vec3_text(v) +
                    (std::isinf(hi) ? " is negative" : " outside [0, 1]") + ", clamped to " +
                    vec3_text(c));
  return c;
}
vec3 reflectance(vec3 v, const std::string& where, const std::string& id, const char* what) {
  return in_range(v, 1.0f, where, id, what);
}
vec3 emission(vec3 v, const std::string& where, const std::string& id, const char* what) {
  return in_range(v, INFINITY, where, id, what);
}

// An image texture for `file`, which must exist; `where` names the referring file.
Texture image_texture(const fs::path& file, const std::string& where, vec3 factor) {
  struct stat st {};
  if (::stat(file.c_str(), &st) != 0 || !S_ISREG(st.st_mode))
    throw Error(where, "texture " + file.string() + " not found");
  Texture t;
  t.type = Texture::Type::Image;
  t.path = file.string();
  t.factor = factor;
  t.identity = std::to_string(st.st_size) + "@" + std::to_string(st.st_mtim.tv_sec) + "." +
               std::to_string(st.st_mtim.tv_nsec);
  return t;
}

bool has_light(const Scene& s) {
  if (s.environment.x > 0 || s.environment.y > 0 || s.environment.z > 0) return true;
  for (const auto& m : s.meshes)
    if (s.materials[size_t(m.material)].emits()) return true;
  return false;
}

// A camera that sees the whole scene (its bounds lo, hi) from +z, for files that bring none.
Camera framing_camera(vec3 lo, vec3 hi) {
  const vec3 c = 0.5f * lo + 0.5f * hi;
  // the bounds' half diagonal (in double: no float overflow), at least what float resolves
  // around c (a scene of one point), whatever the scene's units
  const double half = 0.5 * glm::length(glm::dvec3(hi) - glm::dvec3(lo)),
               least = 1e-6 * std::max({std::abs(double(c.x)), std::abs(double(c.y)),
                                        std::abs(double(c.z)), 1e-30});
  const float r = float(std::max(half, least));
  Camera cam;
  cam.vfov_degrees = 40.0f;
  cam.look_at = c;
  cam.position = c + vec3(0, 0, r / std::tan(glm::radians(20.0f)) * 1.1f + r);
  cam.up = {0, 1, 0};
  return cam;
}

Camera framing_camera(const Scene& s) {
  vec3 lo, hi;
  s.bounds(&lo, &hi);
  return framing_camera(lo, hi);
}

// The framing camera of a file (`where`) that brings none, or an Error where its bounds put it
// past float's range (non-finite bounds: Scene::validate names the vertex, whose fault it is).
Camera framed(const Scene& s, const std::string& where) {
  vec3 lo, hi;
  s.bounds(&lo, &hi);
  const Camera cam = framing_camera(lo, hi);
  if (!finite3(cam.position) && finite3(lo) && finite3(hi))
    throw Error(where,
                "the scene is too large to frame a camera for it in float (from its bounds the "
                "camera would lie past 3.4e38)");
  return cam;
}

void finish(Scene& s, const std::string& where, bool has_camera) {
  if (s.meshes.empty()) throw Error(where, "no triangles in the file");
  if (!has_camera) s.camera = framed(s, where);
}

}  // namespace

// No light at all would give a black image: a white environment is used instead, and said.
void light_fallback(Scene& s, const std::string& where) {
  if (has_light(s)) return;
  warn(where,
       "no emissive material and no environment: lighting it with a white environment "
       "(radiance 1)");
  s.environment = vec3(1.0f);
}

namespace {

// Appends b's materials, textures, meshes and spheres to a, re-indexed.
void append(Scene& a, const Scene& b) {
  const int mo = int(a.materials.size()), to = int(a.textures.size());
  for (Material m : b.materials) {
    if (m.texture >= 0) m.texture += to;
    a.materials.push_back(m);
  }
  a.textures.insert(a.textures.end(), b.textures.begin(), b.textures.end());
  a.owned_files.insert(a.owned_files.end(), b.owned_files.begin(), b.owned_files.end());
  for (Mesh m : b.meshes) {
    m.material += mo;
    a.meshes.push_back(std::move(m));
  }
  for (Sphere sp : b.spheres) {
    sp.material += mo;
    a.spheres.push_back(sp);
  }
}

// ---- OBJ
// -----------------------------------------------------------------------------------------

Material obj_material(const tinyobj::material_t& t, const fs::path& dir, const std::string& where,
                      Scene& s) {
  Material m;
  const std::string id = "material '" + t.name + "'";
  const vec3 kd(t.diffuse[0], t.diffuse[1], t.diffuse[2]);
  const vec3 ks(t.specular[0], t.specular[1], t.specular[2]);
  const vec3 ke(t.emission[0], t.emission[1], t.emission[2]);
  const bool glass = t.illum == 4 || t.illum == 6 || t.illum == 7 || t.dissolve < 1.0f;
  const float kmax = std::max(kd.x, std::max(kd.y, kd.z)),
              smax = std::max(ks.x, std::max(ks.y, ks.z));
  if (glass) {
    m.type = Material::Type::Dielectric;
    m.ior = t.ior > 1.0001f ? float(t.ior) : 1.5f;
    if (!(t.ior > 1.0001f)) warn(where, id + " is transparent without Ni > 1: using 1.5");
  } else if (smax > kmax && smax > 0.0f) {
    m.type = Material::Type::Conductor;
    m.albedo = reflectance(ks, where, id, "Ks");
    m.roughness = std::sqrt(2.0f / (std::max(0.0f, float(t.shininess)) + 2.0f));
  } else {
    m.albedo = reflectance(kd, where, id, "Kd");
    if (smax > 0.05f)
      warn(where, id + " has both Kd and Ks: rendered as diffuse (no layered materials)");
  }
  m.emission = emission(ke, where, id, "Ke");
  m.two_sided_emission = true;  // OBJ says nothing about which side of a face emits
  if (!t.diffuse_texname.empty() && m.type != Material::Type::Dielectric) {
    s.textures.push_back(image_texture(dir / t.diffuse_texname, where, m.albedo));
    m.texture = int(s.textures.size()) - 1;
  }
  for (auto [name, what] :
       {std::pair{&t.bump_texname, "bump map"}, std::pair{&t.normal_texname, "normal map"},
        std::pair{&t.displacement_texname, "displacement map"},
        std::pair{&t.alpha_texname, "alpha map (map_d)"},
        std::pair{&t.specular_texname, "specular map (map_Ks)"}})
    if (!name->empty()) warn(where, id + ": " + what + " not supported (ignored)");
  return m;
}

// Whether [p, e) is an OBJ face corner: up to three '/'-separated integers, the first present,
// the others present or empty (strtol's whole-token parse; the range and 0 are tinyobjloader's).
bool face_corner(const char* p, const char* e) {
  for (int part = 0; part < 3; ++part) {
    const char* q = p;
    while (q < e && *q != '/') ++q;
    if (q == p) {
      if (part == 0) return false;
    } else {
      char* end = nullptr;
      std::strtol(p, &end, 10);
      if (end != q || std::isspace(static_cast<unsigned char>(*p))) return false;
    }
    if (q == e) return true;
    p = q + 1;
  }
  return false;  // a fourth part
}

// tinyobjloader reads a number it cannot parse ("nan", "inf", "1.5.5", a stray word) as 0 and
// says nothing, so a corrupt file would render as another scene. Every value of the lines named in
// `keys` (up to a '#') must be a finite number: else an Error naming the file, the line and the
// value. Lines of MTL's spectral and CIE XYZ colours and its options ("d -halo"), which
// tinyobjloader does not read either, are a warning. With `faces`, each corner of an OBJ's f / l /
// p lines must be whole integers too (v, v/t, v//n or v/t/n): tinyobjloader reads "3.5", "3x"
// and "3e1" as 3 (a zero or a word it refuses itself). With `single`, an MTL's colour lines (Kd,
// Ka, Ks, Ke, Tf) must hold three values or one, which the MTL format means for all three
// (tinyobjloader reads "Kd 0.5" as 0.5 0 0, a red): each one-value line's material (its newmtl
// name), key and value go into *single, to be put back after tinyobjloader (one_value_colours);
// and its scalar lines (Ni, Ns, d, Tr, illum: a whole number) one value (tinyobjloader takes the
// first of several and leaves a line of none as it was).
using SingleColours = std::map<std::string, std::map<std::string, float>>;
void check_numbers(const std::string& path, const std::set<std::string>& keys,
                   std::vector<std::string>* mtllibs, bool faces = false,
                   SingleColours* single = nullptr) {
  std::string material;  // the MTL's current newmtl name
  std::ifstream in(path);
  std::string line;
  auto space = [](char c) { return c == ' ' || c == '\t' || c == '\r'; };
  for (size_t no = 1; std::getline(in, line); ++no) {
    const size_t hash = line.find('#');
    const size_t n = hash == std::string::npos ? line.size() : hash;
    size_t i = 0;
    while (i < n && space(line[i])) ++i;
    const size_t k0 = i;
    while (i < n && !space(line[i])) ++i;
    const std::string key = line.substr(k0, i - k0);
    if (single && key == "newmtl") {  // the name as tinyobjloader takes it: all the line after
      material = k0 + 7 <= line.size() ? line.substr(k0 + 7) : std::string();  // "newmtl "
      while (!material.empty() && (material.back() == '\r' || material.back() == '\n'))
        material.pop_back();
      continue;
    }
    if (mtllibs && key == "mtllib") {
      std::istringstream ls(line.substr(i, n - i));
      for (std::string name; ls >> name;) mtllibs->push_back(name);
      continue;
    }
    const auto at = [&] { return path + ":" + std::to_string(no); };  // made only for a message
    const bool face = faces && (key == "f" || key == "l" || key == "p");
    if (!face && (key.empty() || !keys.count(key))) continue;  // groups, ...: one lookup a line
    const bool colour =
        single && (key == "Kd" || key == "Ka" || key == "Ks" || key == "Ke" || key == "Tf");
    const bool scalar =
        single && (key == "Ni" || key == "Ns" || key == "d" || key == "Tr" || key == "illum");
    int values = 0;  // the line's numbers
    double first = 0;
    bool other = false;  // a colour line of another form (spectral, xyz), warned about
    for (;;) {
      while (i < n && space(line[i])) ++i;
      if (i >= n) break;
      const size_t t0 = i;
      while (i < n && !space(line[i])) ++i;
      const char* tok = line.c_str() + t0;  // the value is [tok, tok + (i - t0)), parsed in place
      if (face) {
        if (!face_corner(tok, line.c_str() + i))
          throw Error(at(), key + " has '" + line.substr(t0, i - t0) + "', not a vertex index");
        continue;
      }
      const auto is = [&](const char* w) { return line.compare(t0, i - t0, w) == 0; };
      if (is("spectral") || is("xyz")) {
        warn(at(), key + " " + line.substr(t0, i - t0) + " colours are not supported (read as 0)");
        other = true;
        break;
      }
      if (i - t0 > 1 && tok[0] == '-' && std::isalpha(static_cast<unsigned char>(tok[1]))) {
        warn(at(), key + " " + line.substr(t0, i - t0) + " is not supported (ignored)");
        other = true;
        break;  // MTL's "d -halo 0.5"
      }
      char* end = nullptr;
      const double v = std::strtod(tok, &end);
      if (end != line.c_str() + i || !std::isfinite(v))
        throw Error(at(), key + " has '" + line.substr(t0, i - t0) + "', not a finite number");
      if (key == "illum" && v != std::floor(v))  // tinyobjloader reads "illum 4.5" as 4: glass
        throw Error(at(), key + " has '" + line.substr(t0, i - t0) + "', not a whole number");
      if (values++ == 0) first = v;
    }
    if (face) continue;
    // an OBJ's v: x y z [w] (or with a vertex colour, x y z r g b [?]); vn: x y z; vt: u [v [w]]
    // (tinyobjloader reads the missing ones as 0)
    const bool counted = key == "v"    ? values == 3 || values == 4 || values == 6 || values == 7
                         : key == "vn" ? values == 3
                         : key == "vt" ? values >= 1 && values <= 3
                                       : true;
    if (!counted)
      throw Error(at(), key + " has " + std::to_string(values) + " values, not " +
                            (key == "vt" ? "u v" : "x y z"));
    if (scalar && !other && values != 1)
      throw Error(at(), key + " has " + std::to_string(values) + " values, not one");
    if (!colour || other || values == 3) continue;
    if (values != 1)
      throw Error(at(), key + " has " + std::to_string(values) +
                            " values, not three (r g b) or one (all three)");
    (*single)[material][key] = float(first);
  }
}

// The one-value colour lines of check_numbers put back: tinyobjloader read "Kd 0.5" as 0.5 0 0.
void one_value_colours(const SingleColours& single, std::vector<tinyobj::material_t>& mats) {
  for (tinyobj::material_t& t : mats) {
    const auto it = single.find(t.name);
    if (it == single.end()) continue;
    for (const auto& [key, v] : it->second) {
      tinyobj::real_t* c = key == "Kd"   ? t.diffuse
                           : key == "Ka" ? t.ambient
                           : key == "Ks" ? t.specular
                           : key == "Ke" ? t.emission
                                         : t.transmittance;
      c[0] = c[1] = c[2] = v;
    }
  }
}

}  // namespace

Scene load_obj(const std::string& path) {
  tinyobj::ObjReaderConfig cfg;
  cfg.triangulate = true;
  cfg.vertex_color = false;
  const fs::path dir = fs::path(path).parent_path();
  cfg.mtl_search_path = dir.string();
  tinyobj::ObjReader reader;
  std::error_code ec;  // the error_code forms: a name past NAME_MAX must not throw
  if (!fs::is_regular_file(path, ec)) throw Error(path, "no such file");
  std::vector<std::string> mtllibs;
  check_numbers(path, {"v", "vn", "vt"}, &mtllibs, true);
  SingleColours single;
  for (const std::string& m : mtllibs)
    if (fs::is_regular_file(dir / m, ec))
      check_numbers((dir / m).string(),
                    {"Kd", "Ka", "Ks", "Ke", "Tf", "Ni", "Ns", "d", "Tr", "illum"}, nullptr, false,
                    &single);
  if (!reader.ParseFromFile(path, cfg))
    throw Error(path, reader.Error().empty() ? "cannot parse" : first_line(reader.Error()));
  warn_lines(path, reader.Warning());
  const auto& a = reader.GetAttrib();
  Scene s;
  s.name = fs::path(path).filename().string();
  std::vector<tinyobj::material_t> mats = reader.GetMaterials();
  one_value_colours(single, mats);
  for (const auto& t : mats) s.materials.push_back(obj_material(t, dir, path, s));
  const int fallback = int(s.materials.size());
  s.materials.push_back(Material{});  // for faces without a material
  for (const auto& shape : reader.GetShapes()) {
    const auto& mesh = shape.mesh;
    std::map<int, Mesh> by_material;  // one Mesh per material of the shape
    std::map<int, std::map<std::array<int, 3>, unsigned>> index;
    std::map<int, bool> normals_ok;
    size_t corner = 0;
    for (size_t f = 0; f < mesh.num_face_vertices.size(); ++f) {
      const int nv = mesh.num_face_vertices[f];
      int mat = f < mesh.material_ids.size() ? mesh.material_ids[f] : -1;
      if (mat < 0 || mat >= fallback) mat = fallback;
      Mesh& m = by_material[mat];
      m.material = mat;
      if (!normals_ok.count(mat)) normals_ok[mat] = true;
      if (nv != 3) {
        corner += size_t(nv);
        continue;  // triangulate = true leaves only triangles; anything else is degenerate
      }
      unsigned tri[3];
      for (int k = 0; k < 3; ++k) {
        const tinyobj::index_t ix = mesh.indices[corner + size_t(k)];
        // Indices are ints from the file: widen before scaling them.
        const size_t vi = size_t(std::max(ix.vertex_index, 0)) * 3,
                     ni = size_t(std::max(ix.normal_index, 0)) * 3,
                     ti = size_t(std::max(ix.texcoord_index, 0)) * 2;
        if (ix.vertex_index < 0 || vi + 2 >= a.vertices.size())
          throw Error(path, "face of '" + shape.name + "' refers to a missing vertex");
        const std::array<int, 3> key{ix.vertex_index, ix.normal_index, ix.texcoord_index};
        auto& idx = index[mat];
        auto it = idx.find(key);
        if (it == idx.end()) {
          const unsigned v = unsigned(m.positions.size());
          m.positions.push_back({a.vertices[vi], a.vertices[vi + 1], a.vertices[vi + 2]});
          if (ix.normal_index >= 0 && ni + 2 < a.normals.size())
            m.normals.push_back({a.normals[ni], a.normals[ni + 1], a.normals[ni + 2]});
          else
            normals_ok[mat] = false;
          if (ix.texcoord_index >= 0 && ti + 1 < a.texcoords.size())
            m.uvs.push_back({a.texcoords[ti], 1.0f - a.texcoords[ti + 1]});
          else
            m.uvs.push_back({0.0f, 0.0f});
          it = idx.emplace(key, v).first;
        }
        tri[k] = it->second;
      }
      m.triangles.push_back({tri[0], tri[1], tri[2]});
      corner += 3;
    }
    for (auto& [mat, m] : by_material) {
      if (!normals_ok[mat] || m.normals.size() != m.positions.size()) m.normals.clear();
      for (auto& n : m.normals) n = glm::length(n) > 0 ? glm::normalize(n) : vec3(0, 0, 1);
      if (!m.triangles.empty()) s.meshes.push_back(std::move(m));
    }
  }
  finish(s, path, false);
  return s;
}

// ---- glTF
// ----------------------------------------------------------------------------------------

namespace {

struct ImageBytes {
  std::map<int, std::vector<unsigned char>> bytes;  // image index -> encoded bytes
};

bool keep_image_bytes(tinygltf::Image*, const int index, std::string*, std::string*, int, int,
                      const unsigned char* data, int size, void* user) {
  static_cast<ImageBytes*>(user)->bytes[index].assign(data, data + size);
  return true;
}

// One component converted to T: float for attributes, uint32_t for indices (exact beyond the
// 2^24 a float holds).
template <class T>
T read_component(const unsigned char* p, int type) {
  switch (type) {
    case TINYGLTF_COMPONENT_TYPE_UNSIGNED_BYTE:
      return T(*p);
    case TINYGLTF_COMPONENT_TYPE_UNSIGNED_SHORT: {
      uint16_t v;
      std::memcpy(&v, p, 2);
      return T(v);
    }
    case TINYGLTF_COMPONENT_TYPE_UNSIGNED_INT: {
      uint32_t v;
      std::memcpy(&v, p, 4);
      return T(v);
    }
    default: {
      float v;
      std::memcpy(&v, p, 4);
      if constexpr (std::is_integral_v<T>)  // a float index: only a valid one converts
        return std::isfinite(v) && v >= 0.0f && v < 4294967296.0f ? T(v) : T(0);
      else
        return v;
    }
  }
}

int component_size(int type) {
  switch (type) {
    case TINYGLTF_COMPONENT_TYPE_BYTE:
    case TINYGLTF_COMPONENT_TYPE_UNSIGNED_BYTE:
      return 1;
    case TINYGLTF_COMPONENT_TYPE_SHORT:
    case TINYGLTF_COMPONENT_TYPE_UNSIGNED_SHORT:
      return 2;
    default:
      return 4;
  }
}

// Reads accessor `ai` as `n`-component floats (or integers), checking every bound.
template <class T>
std::vector<T> read_accessor(const tinygltf::Model& g, int ai, int n, const std::string& where) {
  if (ai < 0 || ai >= int(g.accessors.size())) throw Error(where, "accessor out of range");
  const auto& acc = g.accessors[size_t(ai)];
  if (acc.sparse.isSparse) throw Error(where, "sparse accessors are not supported");
  const int comps = tinygltf::GetNumComponentsInType(uint32_t(acc.type));
  if (comps < n) throw Error(where, "accessor has too few components");
  if (acc.bufferView < 0) {  // all zeros, as the spec says
    if (acc.count > (size_t(1) << 24)) throw Error(where, "accessor without data is too large");
    return std::vector<T>(acc.count * size_t(n), T(0));
  }
  if (acc.bufferView >= int(g.bufferViews.size())) throw Error(where, "buffer view out of range");
  const auto& bv = g.bufferViews[size_t(acc.bufferView)];
  if (bv.buffer < 0 || bv.buffer >= int(g.buffers.size()))
    throw Error(where, "buffer out of range");
  const auto& buf = g.buffers[size_t(bv.buffer)];
  const int cs = component_size(acc.componentType);
  const size_t stride = bv.byteStride ? bv.byteStride : size_t(cs * comps);
  const size_t base = bv.byteOffset + acc.byteOffset;
  if (acc.count > 0 && base + stride * (acc.count - 1) + size_t(cs * comps) >
                           std::min(buf.data.size(), bv.byteOffset + bv.byteLength + 0))
    throw Error(where, "accessor reads past its buffer");
  std::vector<T> out(acc.count * size_t(n), T(0));
  const float scale =
      acc.normalized
          ? (acc.componentType == TINYGLTF_COMPONENT_TYPE_UNSIGNED_BYTE    ? 1.0f / 255.0f
             : acc.componentType == TINYGLTF_COMPONENT_TYPE_UNSIGNED_SHORT ? 1.0f / 65535.0f
                                                                           : 1.0f)
          : 1.0f;
  for (size_t i = 0; i < acc.count; ++i)
    for (int c = 0; c < n; ++c) {
      const T v = read_component<T>(buf.data.data() + base + i * stride + size_t(c * cs),
                                    acc.componentType);
      if constexpr (std::is_integral_v<T>)
        out[i * size_t(n) + size_t(c)] = v;
      else
        out[i * size_t(n) + size_t(c)] = v * scale;
    }
  return out;
}

glm::mat4 node_matrix(const tinygltf::Node& n) {
  if (n.matrix.size() == 16) {
    glm::mat4 m;
    for (int i = 0; i < 16; ++i) glm::value_ptr(m)[i] = float(n.matrix[size_t(i)]);
    return m;
  }
  glm::mat4 t(1.0f), r(1.0f), s(1.0f);
  if (n.translation.size() == 3)
    t = glm::translate(glm::mat4(1.0f), vec3(n.translation[0], n.translation[1], n.translation[2]));
  if (n.rotation.size() == 4)
    r = glm::mat4_cast(glm::quat(float(n.rotation[3]), float(n.rotation[0]), float(n.rotation[1]),
                                 float(n.rotation[2])));
  if (n.scale.size() == 3)
    s = glm::scale(glm::mat4(1.0f), vec3(n.scale[0], n.scale[1], n.scale[2]));
  return t * r * s;
}

struct GltfLoader {
  const tinygltf::Model& g;
  const std::string& where;
  const fs::path dir;
  ImageBytes& images;
  Scene s;
  std::map<int, fs::path> file_of_image;  // glTF image -> the file OpenImageIO reads
  bool has_camera = false;
  std::set<std::string> warned;

  void warn_once(const std::string& what) {
    if (warned.insert(what).second) warn(where, what);
  }

  // The file OpenImageIO reads for glTF image i: its URI, or a temporary copy of embedded bytes.
  fs::path image_file(int i) {
    const auto& im = g.images.at(size_t(i));
    if (!im.uri.empty() && im.uri.rfind("data:", 0) != 0) return dir / im.uri;
    auto it = images.bytes.find(i);
    if (it == images.bytes.end()) throw Error(where, "image " + std::to_string(i) + " has no data");
    const char* tmp = std::getenv("TMPDIR");
    const std::string ext = im.mimeType == "image/jpeg" ? ".jpg" : ".png";
    std::string p =
        (fs::path(tmp && *tmp ? tmp : "/tmp") /
         ("shiftstack-" + std::to_string(::getpid()) + "-" + std::to_string(i) + "-XXXXXX" + ext))
            .string();
    std::vector<char> name(p.begin(), p.end());
    name.push_back('\0');
    const int fd = ::mkstemps(name.data(), int(ext.size()));
    if (fd < 0)
      throw Error(where, "cannot write a temporary copy of embedded image " + std::to_string(i));
    const auto& b = it->second;
    const bool ok = ::write(fd, b.data(), b.size()) == ssize_t(b.size());
    ::close(fd);
    s.owned_files.push_back(
        std::shared_ptr<const std::string>(new std::string(name.data()), [](const std::string* f) {
          ::unlink(f->c_str());
          delete f;
        }));
    if (!ok)
      throw Error(where, "cannot write a temporary copy of embedded image " + std::to_string(i));
    return name.data();
  }

  int texture(int gltf_texture, vec3 factor) {
    const auto& t = g.textures.at(size_t(gltf_texture));
    if (t.source < 0) return -1;
    if (t.sampler >= 0) {
      const auto& smp = g.samplers.at(size_t(t.sampler));
      if (smp.wrapS != TINYGLTF_TEXTURE_WRAP_REPEAT || smp.wrapT != TINYGLTF_TEXTURE_WRAP_REPEAT)
        warn_once("texture wrap modes other than repeat are not supported (repeating)");
    }
    auto known = file_of_image.find(t.source);
    const fs::path file = known != file_of_image.end()
                              ? known->second
                              : (file_of_image[t.source] = image_file(t.source));
    s.textures.push_back(image_texture(file, where, factor));
    return int(s.textures.size()) - 1;
  }

  Material material(int mi) {
    Material m;
    if (mi < 0) return m;
    const auto& gm = g.materials.at(size_t(mi));
    const auto& pbr = gm.pbrMetallicRoughness;
    const std::string id = "material " + std::to_string(mi) + " '" + gm.name + "'";
    const vec3 base =
        reflectance(vec3(pbr.baseColorFactor[0], pbr.baseColorFactor[1], pbr.baseColorFactor[2]),
                    where, id, "baseColorFactor");
    m.albedo = base;
    if (pbr.metallicFactor >= 0.5) {
      m.type = Material::Type::Conductor;
      m.roughness = float(pbr.roughnessFactor * pbr.roughnessFactor);
    }
    if (pbr.metallicRoughnessTexture.index >= 0)
      warn_once("metallic-roughness textures are not supported (their factors are used)");
    if (pbr.baseColorTexture.index >= 0) {
      if (pbr.baseColorTexture.texCoord != 0) warn_once("only TEXCOORD_0 is supported");
      m.texture = texture(pbr.baseColorTexture.index, base);
    }
    vec3 e(gm.emissiveFactor[0], gm.emissiveFactor[1], gm.emissiveFactor[2]);
    if (auto it = gm.extensions.find("KHR_materials_emissive_strength"); it != gm.extensions.end())
      if (it->second.Has("emissiveStrength"))
        e *= float(it->second.Get("emissiveStrength").GetNumberAsDouble());
    m.emission = emission(e, where, id, "emission");
    m.two_sided_emission = gm.doubleSided;
    if (gm.emissiveTexture.index >= 0)
      warn_once("emissive textures are not supported (the emissive factor is used)");
    if (auto it = gm.extensions.find("KHR_materials_transmission"); it != gm.extensions.end())
      if (it->second.Has("transmissionFactor") &&
          it->second.Get("transmissionFactor").GetNumberAsDouble() >= 0.5) {
        m.type = Material::Type::Dielectric;
        m.ior = 1.5f;
        if (auto io = gm.extensions.find("KHR_materials_ior"); io != gm.extensions.end())
          if (io->second.Has("ior")) m.ior = float(io->second.Get("ior").GetNumberAsDouble());
        m.texture = -1;
      }
    if (gm.normalTexture.index >= 0) warn_once("normal maps are not supported (ignored)");
    if (gm.occlusionTexture.index >= 0) warn_once("occlusion textures are not used");
    if (gm.alphaMode != "OPAQUE" && !gm.alphaMode.empty())
      warn_once("alpha mode " + gm.alphaMode + " is not supported (rendered opaque)");
    for (const auto& [name, value] : gm.extensions)
      if (name != "KHR_materials_emissive_strength" && name != "KHR_materials_transmission" &&
          name != "KHR_materials_ior")
        warn_once("material extension " + name + " is not supported (ignored)");
    return m;
  }

  std::map<int, int> material_index;
  int scene_material(int mi) {
    auto it = material_index.find(mi);
    if (it != material_index.end()) return it->second;
    s.materials.push_back(material(mi));
    return material_index[mi] = int(s.materials.size()) - 1;
  }

  void mesh(int mi, const glm::mat4& M) {
    const auto& gm = g.meshes.at(size_t(mi));
    const glm::mat3 N = glm::inverseTranspose(glm::mat3(M));
    for (const auto& p : gm.primitives) {
      if (p.mode != TINYGLTF_MODE_TRIANGLES && p.mode != -1) {
        warn_once("primitives other than triangles are not supported (skipped)");
        continue;
      }
      auto pos = p.attributes.find("POSITION");
      if (pos == p.attributes.end()) continue;
      const std::string id = where + ": mesh " + std::to_string(mi);
      const std::vector<float> P = read_accessor<float>(g, pos->second, 3, id);
      Mesh m;
      m.material = scene_material(p.material);
      const size_t nv = P.size() / 3;
      for (size_t i = 0; i < nv; ++i)
        m.positions.push_back(vec3(M * glm::vec4(P[3 * i], P[3 * i + 1], P[3 * i + 2], 1.0f)));
      if (auto n = p.attributes.find("NORMAL"); n != p.attributes.end()) {
        const std::vector<float> Nn = read_accessor<float>(g, n->second, 3, id);
        if (Nn.size() == P.size())
          for (size_t i = 0; i < nv; ++i) {
            const vec3 v = N * vec3(Nn[3 * i], Nn[3 * i + 1], Nn[3 * i + 2]);
            m.normals.push_back(glm::length(v) > 0 ? glm::normalize(v) : vec3(0, 0, 1));
          }
      }
      if (auto t = p.attributes.find("TEXCOORD_0"); t != p.attributes.end()) {
        const std::vector<float> T = read_accessor<float>(g, t->second, 2, id);
        if (T.size() / 2 == nv)
          for (size_t i = 0; i < nv; ++i) m.uvs.push_back({T[2 * i], T[2 * i + 1]});
      }
      if (p.indices >= 0) {
        const std::vector<uint32_t> I = read_accessor<uint32_t>(g, p.indices, 1, id);
        for (size_t i = 0; i + 2 < I.size(); i += 3) {
          const unsigned a = I[i], b = I[i + 1], c = I[i + 2];
          if (a >= nv || b >= nv || c >= nv) throw Error(id, "index out of range");
          m.triangles.push_back({a, b, c});
        }
      } else {
        for (unsigned i = 0; i + 2 < nv; i += 3) m.triangles.push_back({i, i + 1, i + 2});
      }
      if (!m.triangles.empty()) s.meshes.push_back(std::move(m));
    }
  }

  std::vector<bool> visited;
  void node(int ni, const glm::mat4& parent, int depth) {
    if (depth > 256) throw Error(where, "node hierarchy deeper than 256 (a cycle?)");
    const auto& n = g.nodes.at(size_t(ni));
    if (visited.empty()) visited.assign(g.nodes.size(), false);
    if (visited[size_t(ni)])  // glTF node hierarchies are trees: a second parent is malformed
      throw Error(where,
                  "node " + std::to_string(ni) + " is reached twice (a node has one parent)");
    visited[size_t(ni)] = true;
    const glm::mat4 M = parent * node_matrix(n);
    if (n.mesh >= 0) mesh(n.mesh, M);
    if (n.camera >= 0 && !has_camera) {
      const auto& c = g.cameras.at(size_t(n.camera));
      if (c.type == "perspective") {
        s.camera.position = vec3(M * glm::vec4(0, 0, 0, 1));
        s.camera.look_at = s.camera.position + glm::normalize(vec3(M * glm::vec4(0, 0, -1, 0)));
        s.camera.up = glm::normalize(vec3(M * glm::vec4(0, 1, 0, 0)));
        s.camera.vfov_degrees = float(glm::degrees(c.perspective.yfov));
        has_camera = true;
      } else {
        warn_once("orthographic cameras are not supported (ignored)");
      }
    }
    if (n.extensions.count("KHR_lights_punctual"))
      warn_once(
          "punctual lights (KHR_lights_punctual) are not supported: the renderer has area "
          "lights (emissive materials) and a constant environment; ignored");
    if (n.skin >= 0) warn_once("skins are not supported (rendered in the bind pose)");
    for (int c : n.children) node(c, M, depth + 1);
  }
};

}  // namespace

Scene load_gltf(const std::string& path) {
  std::error_code ec;
  if (!fs::is_regular_file(path, ec)) throw Error(path, "no such file");
  tinygltf::Model model;
  tinygltf::TinyGLTF loader;
  ImageBytes images;
  loader.SetImageLoader(keep_image_bytes, &images);
  std::string err, warning;
  const bool binary = fs::path(path).extension() == ".glb";
  const bool ok = binary ? loader.LoadBinaryFromFile(&model, &err, &warning, path)
                         : loader.LoadASCIIFromFile(&model, &err, &warning, path);
  if (!ok) throw Error(path, err.empty() ? "cannot parse" : first_line(err));
  warn_lines(path, warning);
  GltfLoader L{model, path, fs::path(path).parent_path(), images, {}, {}, false, {}, {}, {}};
  L.s.name = fs::path(path).filename().string();
  for (const auto& e : model.extensionsUsed)
    if (e != "KHR_materials_emissive_strength" && e != "KHR_materials_transmission" &&
        e != "KHR_materials_ior" && e != "KHR_lights_punctual")
      L.warn_once("extension " + e + " is not supported (ignored)");
  if (!model.animations.empty()) L.warn_once("animations are not supported (first frame)");
  const int sc = model.defaultScene >= 0 ? model.defaultScene : 0;
  try {
    if (sc < int(model.scenes.size())) {
      for (int n : model.scenes[size_t(sc)].nodes) L.node(n, glm::mat4(1.0f), 0);
    } else {
      for (size_t n = 0; n < model.nodes.size(); ++n) L.node(int(n), glm::mat4(1.0f), 0);
    }
  } catch (const std::out_of_range&) {  // an index that points at nothing (checked with .at())
    throw Error(path,
                "malformed glTF: an index refers to a missing node, mesh, material, "
                "texture, image, sampler or camera");
  }
  if (L.s.materials.empty()) L.s.materials.push_back(Material{});
  finish(L.s, path, L.has_camera);
  return std::move(L.s);
}

// ---- JSON scene file
// -----------------------------------------------------------------------------

namespace {

vec3 json_vec3(const nlohmann::json& j, const std::string& where) {
  if (!j.is_array() || j.size() != 3 || !j[0].is_number() || !j[1].is_number() || !j[2].is_number())
    throw Error(where, "expected [x, y, z]");
  return {j[0].get<float>(), j[1].get<float>(), j[2].get<float>()};
}

}  // namespace

Scene load_scene_json(const std::string& path) {
  const nlohmann::json j = read_json_file(path);
  if (!j.is_object()) throw Error(path, "expected a JSON object");
  warn_unknown_keys(j, {"meshes", "camera", "environment", "render"}, path);
  if (!j.contains("meshes") || !j["meshes"].is_array() || j["meshes"].empty())
    throw Error(path, "needs a \"meshes\" array of mesh files");
  const fs::path dir = fs::path(path).parent_path();
  Scene s;
  s.name = fs::path(path).filename().string();
  bool camera_from_file = false;
  int i = 0;
  for (const auto& e : j["meshes"]) {
    const std::string where = path + ": meshes[" + std::to_string(i++) + "]";
    std::string file;
    if (e.is_string())
      file = e.get<std::string>();
    else if (e.is_object() && e.contains("file") && e["file"].is_string()) {
      file = e["file"].get<std::string>();
      warn_unknown_keys(e, {"file"}, where);
    } else
      throw Error(where, "expected a file name or {\"file\": ...}");
    fs::path p = file;
    if (p.is_relative()) p = dir / p;
    Scene part = load_mesh_file(p.string(), where);
    if (!camera_from_file && p.extension() != ".obj") {  // a glTF camera, if it had one
      s.camera = part.camera;
      camera_from_file = true;
    }
    append(s, part);
  }
  if (j.contains("environment"))
    s.environment = json_vec3(j["environment"], path + ": environment");
  bool has_camera = false;
  if (j.contains("camera")) {
    const auto& c = j["camera"];
    const std::string w = path + ": camera";
    if (!c.is_object()) throw Error(w, "expected an object");
    warn_unknown_keys(c, {"position", "look_at", "up", "fov"}, w);
    Camera cam = framing_camera(s);
    if (c.contains("position")) cam.position = json_vec3(c["position"], w + ".position");
    if (c.contains("look_at")) cam.look_at = json_vec3(c["look_at"], w + ".look_at");
    if (c.contains("up")) cam.up = json_vec3(c["up"], w + ".up");
    if (c.contains("fov")) {
      if (!c["fov"].is_number()) throw Error(w + ".fov", "expected degrees");
      cam.vfov_degrees = c["fov"].get<float>();
    }
    s.camera = cam;
    has_camera = true;
  }
  if (j.contains("render")) {
    const auto& r = j["render"];
    const std::string w = path + ": render";
    if (!r.is_object()) throw Error(w, "expected an object");
    warn_unknown_keys(r, {"width", "height", "spp", "passes", "max_depth"}, w);
    auto get = [&](const char* key, int* out) {
      if (!r.contains(key)) return;
      if (!r[key].is_number_integer() || r[key].get<int>() <= 0)
        throw Error(w + "." + key, "expected a positive integer");
      *out = r[key].get<int>();
    };
    get("width", &s.hints.width);
    get("height", &s.hints.height);
    get("spp", &s.hints.spp);
    get("passes", &s.hints.passes);
    get("max_depth", &s.hints.max_depth);
  }
  if (!j.contains("environment")) light_fallback(s, path);
  if (!has_camera && !camera_from_file) s.camera = framed(s, path);
  return s;
}

Scene load_mesh_file(const std::string& path, const std::string& where) {
  const std::string ext = fs::path(path).extension().string();
  if (ext == ".obj") return load_obj(path);
  if (ext == ".gltf" || ext == ".glb") return load_gltf(path);
  throw Error(where, "unknown mesh format '" + ext + "' (expected .obj, .gltf or .glb)");
}

void apply_camera(const CameraOverride& c, Scene* s) {
  if (c.has_position) s->camera.position = c.position;
  if (c.has_look_at) s->camera.look_at = c.look_at;
  if (c.has_up) s->camera.up = c.up;
  if (c.has_fov) s->camera.vfov_degrees = c.fov_degrees;
}

}  // namespace shiftstack::render
