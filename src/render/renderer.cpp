// Path tracer on Embree 3: next-event estimation on area lights with multiple importance sampling
// (power heuristic), Russian roulette, Lambertian (textured) diffuse, GGX conductor with visible-
// normal sampling, smooth dielectric, constant environment, pinhole camera.
#include <embree3/rtcore.h>
#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>

#include <algorithm>
#include <cfloat>
#include <cmath>
#include <sstream>

#include "core/error.h"
#include "core/fp_mode.h"
#include "image_sampler.h"
#include "render/render.h"

namespace shiftstack::render {

namespace {

using glm::vec2;
using glm::vec3;
constexpr float kPi = 3.14159265358979323846f;
constexpr float kInvPi = 1.0f / kPi;
constexpr float kMinAlpha = 1e-4f;

// The largest |component| of v (glm::vec3 or glm::dvec3).
template <class V>
auto largest(V v) {
  return std::max({std::fabs(v.x), std::fabs(v.y), std::fabs(v.z)});
}
// v times the power of two that brings its largest component into [1, 2) (exact; v itself where it
// is 0 or not finite): a direction whose squares neither underflow nor overflow.
template <class V>
V in_range(V v) {
  const auto m = largest(v);
  if (!(m > 0) || !std::isfinite(m)) return v;
  const int e = std::ilogb(m);
  return V(std::ldexp(v.x, -e), std::ldexp(v.y, -e), std::ldexp(v.z, -e));
}
// normalize(v) for any finite v != 0 (an up vector of 1e-38 or 1e38 included): the same bits as
// glm::normalize where its squares stay in range (scaling by 2^-e moves none of them).
template <class V>
V unit_vector(V v) {
  return glm::normalize(in_range(v));
}

// The camera's view direction and right vector in the tracing unit (`unit` times the scene's), for
// any camera Scene::validate takes: in float, the bits every pass was rendered with, where float
// holds them (the view vector a normal float, the cross product with the up vector at least 2^-10
// long: an angle of 0.06 degrees); else in double, where float lost them (a camera 1e-45 from its
// look-at point is 0 apart in float; an up vector within 1e-9 of the view direction gives a cross
// product of rounding noise, not a right vector).
void camera_basis(const Camera& c, float unit, vec3* fwd, vec3* right) {
  const vec3 d = c.look_at * unit - c.position * unit;
  const glm::dvec3 fd = unit_vector(glm::dvec3(c.look_at) - glm::dvec3(c.position));
  *fwd = largest(d) >= FLT_MIN && std::isfinite(largest(d)) ? unit_vector(d) : vec3(fd);
  const vec3 r = glm::cross(*fwd, in_range(c.up));
  *right =
      largest(r) >= 0x1p-10f ? unit_vector(r) : vec3(unit_vector(glm::cross(fd, glm::dvec3(c.up))));
}

uint64_t splitmix64(uint64_t x) {
  x += 0x9e3779b97f4a7c15ull;
  x = (x ^ (x >> 30)) * 0xbf58476d1ce4e5b9ull;
  x = (x ^ (x >> 27)) * 0x94d049bb133111ebull;
  return x ^ (x >> 31);
}

// PCG32 (O'Neill): small, fast, and its streams are independent enough for per-pixel use.
class Pcg32 {
 public:
  Pcg32(uint64_t seed, uint64_t seq) : state_(0), inc_((seq << 1u) | 1u) {
    next();
    state_ += seed;
    next();
  }
  uint32_t next() {
    const uint64_t old = state_;
    state_ = old * 6364136223846793005ull + inc_;
    const uint32_t xs = uint32_t(((old >> 18u) ^ old) >> 27u);
    const uint32_t rot = uint32_t(old >> 59u);
    return (xs >> rot) | (xs << ((~rot + 1u) & 31u));
  }
  float uniform() { return std::min(float(next()) * 0x1p-32f, 0x1.fffffep-1f); }

 private:
  uint64_t state_, inc_;
};

// The random numbers of one camera sample's path. The 2D samples of its first kNetVertices
// vertices (the light sample of next-event estimation, then the BSDF sample, at each) come from
// nets of the pass: for each such pair, the first n = 2^m >= spp points of the Sobol (0,2)-
// sequence, Owen-scrambled and with their order shuffled (Burley 2020), from the run's seed, the
// pass and the pair. A pixel takes sample k's point of pair p at index k xor mask_p (a bijection
// of the n indices) and rotates it by its own offset (Cranley-Patterson): every point is
// uniform (unbiased), each pair alone is stratified over the pixel's samples, the pairs are not
// correlated (each net's order is shuffled apart), and a pixel pays a table lookup per sample,
// not a scramble. Light selection, Russian roulette and deeper vertices draw from PCG. Passes
// are seeded apart, so they stay independent estimates, as the filter's half sets need.
constexpr int kNetVertices = 3, kNetPairs = 2 * kNetVertices;

struct PassNets {
  uint32_t n = 1;         // points per net, a power of two
  std::vector<float> uv;  // [pair][point][2]
  PassNets(uint64_t seed, int spp) {
    while (n < uint32_t(spp) && n < (1u << 16)) n <<= 1;
    uv.resize(size_t(kNetPairs) * n * 2);
    for (int p = 0; p < kNetPairs; ++p) {
      const uint32_t s = uint32_t(splitmix64(seed ^ (0x632be59bd9b4e019ull * uint64_t(p + 1))));
      for (uint32_t j = 0; j < n; ++j) {
        const uint32_t k = owen_scramble(j, s);  // keeps the block of n indices (top bits fixed)
        float* out = &uv[(size_t(p) * n + j) * 2];
        // 24 bits, so a float below 1 (rounding could reach 1)
        out[0] = float(owen_scramble(sobol_dim0(k), s * 0x85ebca6bu + 1u) >> 8) * 0x1p-24f;
        out[1] = float(owen_scramble(sobol_dim1(k), s * 0xc2b2ae35u + 2u) >> 8) * 0x1p-24f;
      }
    }
  }
};

struct PixelNets {  // a pixel's index masks and rotations, one of each per pair
  uint32_t mask[kNetPairs];
  float rot[kNetPairs][2];
  void draw(Pcg32& rng, uint32_t n) {
    for (int p = 0; p < kNetPairs; ++p) {
      mask[p] = rng.next() & (n - 1);
      rot[p][0] = rng.uniform();
      rot[p][1] = rng.uniform();
    }
  }
};

struct PathSampler {
  Pcg32* rng = nullptr;
  const PassNets* nets = nullptr;
  const PixelNets* pixel = nullptr;
  uint32_t index = 0;  // the sample's index in the pixel's spp
  float uniform() { return rng->uniform(); }
  // Pair p = 2 * vertex + (0: light, 1: BSDF).
  void pair(int p, float* u1, float* u2) {
    // Beyond the first 2^16 samples of a pixel (nets are at most that large) a point would repeat.
    if (p >= kNetPairs || index >= nets->n) {
      *u1 = rng->uniform();
      *u2 = rng->uniform();
      return;
    }
    const uint32_t j = (index ^ pixel->mask[p]) & (nets->n - 1);
    const float* q = &nets->uv[(size_t(p) * nets->n + j) * 2];
    float a = q[0] + pixel->rot[p][0], b = q[1] + pixel->rot[p][1];
    a = a < 1.0f ? a : a - 1.0f;
    b = b < 1.0f ? b : b - 1.0f;
    // a float sum can round up to exactly 1: keep the unit interval half open
    *u1 = std::min(a, 0x1.fffffep-1f);
    *u2 = std::min(b, 0x1.fffffep-1f);
  }
};

float max3(vec3 v) {
  return std::max(v.x, std::max(v.y, v.z));
}
float luminance(vec3 c) {
  return 0.2126f * c.x + 0.7152f * c.y + 0.0722f * c.z;
}

// Orthonormal basis around unit n (Duff et al. 2017).
struct Frame {
  vec3 t, b, n;
  explicit Frame(vec3 nn) : n(nn) {
    const float sign = std::copysign(1.0f, n.z);
    const float a = -1.0f / (sign + n.z);
    const float bb = n.x * n.y * a;
    t = vec3(1.0f + sign * n.x * n.x * a, sign * bb, -sign * n.x);
    b = vec3(bb, sign + n.y * n.y * a, -n.y);
  }
  vec3 to_local(vec3 v) const { return {glm::dot(v, t), glm::dot(v, b), glm::dot(v, n)}; }
  vec3 to_world(vec3 v) const { return v.x * t + v.y * b + v.z * n; }
};

// ---- BSDFs, in the local frame of the shading normal, wo.z > 0 -------------------------------

struct BsdfSample {
  vec3 wi;
  vec3 weight;  // f * |cos| / pdf
  float pdf = 0;
  bool delta = false;
  bool valid = false;
};

struct Ggx {
  float alpha;
  float lambda(vec3 w) const {
    const float xy2 = w.x * w.x + w.y * w.y;
    if (xy2 <= 0.0f) return 0.0f;
    const float tan2 = xy2 / (w.z * w.z);
    return 0.5f * (-1.0f + std::sqrt(1.0f + alpha * alpha * tan2));
  }
  float g1(vec3 w) const { return 1.0f / (1.0f + lambda(w)); }
  // D(h) = a^2 / (pi (a^2 z^2 + x^2 + y^2)^2): written with x^2 + y^2 so that tiny alpha keeps
  // its precision.
  float d(vec3 h) const {
    const float a2 = alpha * alpha;
    const float k = a2 * h.z * h.z + (h.x * h.x + h.y * h.y);
    return a2 / (kPi * k * k);
  }
  vec3 sample_vndf(vec3 wo, float u1, float u2) const {
    const vec3 vh = glm::normalize(vec3(alpha * wo.x, alpha * wo.y, wo.z));
    const float lensq = vh.x * vh.x + vh.y * vh.y;
    const vec3 t1 = lensq > 0 ? vec3(-vh.y, vh.x, 0) / std::sqrt(lensq) : vec3(1, 0, 0);
    const vec3 t2 = glm::cross(vh, t1);
    const float r = std::sqrt(u1), phi = 2.0f * kPi * u2;
    const float p1 = r * std::cos(phi);
    float p2 = r * std::sin(phi);
    const float s = 0.5f * (1.0f + vh.z);
    p2 = (1.0f - s) * std::sqrt(std::max(0.0f, 1.0f - p1 * p1)) + s * p2;
    const vec3 nh = p1 * t1 + p2 * t2 + std::sqrt(std::max(0.0f, 1.0f - p1 * p1 - p2 * p2)) * vh;
    return glm::normalize(vec3(alpha * nh.x, alpha * nh.y, std::max(1e-7f, nh.z)));
  }
};

vec3 schlick(vec3 f0, float cos_theta) {
  const float m = std::clamp(1.0f - cos_theta, 0.0f, 1.0f);
  const float m5 = (m * m) * (m * m) * m;
  return f0 + (vec3(1.0f) - f0) * m5;
}

// Exact Fresnel reflectance for a dielectric; eta = n_incident / n_transmitted.
float fresnel_dielectric(float cos_i, float eta, float* cos_t) {
  const float sin2_t = eta * eta * std::max(0.0f, 1.0f - cos_i * cos_i);
  if (sin2_t >= 1.0f) {
    *cos_t = 0.0f;
    return 1.0f;
  }
  const float ct = std::sqrt(1.0f - sin2_t);
  *cos_t = ct;
  const float rs = (eta * cos_i - ct) / (eta * cos_i + ct);
  const float rp = (cos_i - eta * ct) / (cos_i + eta * ct);
  return 0.5f * (rs * rs + rp * rp);
}

float power_heuristic_other(float pdf_this, float pdf_other) {
  // 1 / (1 + (other/this)^2), written to stay finite for extreme pdfs.
  if (!(pdf_this > 0.0f)) return 0.0f;
  const float r = pdf_other / pdf_this;
  if (!std::isfinite(r)) return 0.0f;
  return 1.0f / (1.0f + r * r);
}

struct Hit {
  vec3 p;
  vec3 ng;  // geometric normal, facing the incoming ray
  vec3 ns;  // shading normal, facing the incoming ray
  vec2 uv{0.0f};
  float t = 0;
  int material = 0;
  bool front = true;  // ray arrived on the front (outward / winding-normal) side
  int light = -1;     // index into the light list, if this triangle is an area light
};

struct LightTri {
  vec3 p0, e1, e2, n;  // n: unit emitting-side normal
  float area;
  vec3 le;
  bool two_sided = false;  // emits from both faces
};

}  // namespace

struct Renderer::Impl {
  RTCDevice device = nullptr;
  RTCScene rtc = nullptr;
  // Per Embree geometry id: mesh index (>= 0) or -(sphere index + 1).
  std::vector<int> geom_to_object;
  std::vector<int> mesh_light_offset;  // per mesh: first light index, or -1
  std::vector<LightTri> lights;
  std::vector<float> light_cdf;  // inclusive, normalised to 1
  std::vector<float> light_pmf;
  float extent = 1.0f;
  // The scene is traced in its units times `unit`, the power of two nearest 1 / (the scene's
  // extent), and the depth AOV put back in the scene's units (times to_scene = 1 / unit): so
  // every float computation (Embree's, the normals' and the lights' cross products, the pdfs'
  // squared distances) works near 1 whatever units the scene is in, and a scene times 2^j renders
  // the same bits (depth 2^j times). vertices: per mesh, its positions so scaled, in Embree's
  // vertex buffer (the one copy); spheres: the spheres so scaled.
  float unit = 1.0f;
  double to_scene = 1.0;
  double miss_depth = kMissDepth;  // depth written where every sample misses (core: miss_depth)
  std::vector<const float*> vertices;
  std::vector<Sphere> spheres;
  uint64_t scene_digest = 0;  // hash of the scene description, computed once (it is O(scene))
  // camera
  vec3 cam_pos, cam_fwd, cam_right, cam_up;
  float tan_half = 1.0f, aspect = 1.0f;
  // image textures (through the OpenImageIO plugin, opened only if the scene has any)
  std::unique_ptr<ImageSampler> images;
  std::vector<int> image_of_texture;  // per texture: index in `images`, or -1

  vec3 vertex(size_t mesh, unsigned i) const {
    const float* p = vertices[mesh] + 3 * size_t(i);
    return {p[0], p[1], p[2]};
  }

  ~Impl() {
    if (rtc) rtcReleaseScene(rtc);
    if (device) rtcReleaseDevice(device);
  }
};

Renderer::Renderer(std::shared_ptr<const Scene> scene, const RenderSettings& settings)
    : scene_(std::move(scene)), settings_(settings), impl_(std::make_unique<Impl>()) {
  const Scene& s = *scene_;
  auto& I = *impl_;
  if (settings.width <= 0 || settings.height <= 0)
    throw Error("render", "image size must be positive");
  if (settings.spp <= 0) throw Error("render", "samples per pixel must be positive");
  if (settings.max_depth < 1) throw Error("render", "max depth must be at least 1");

  {
    std::vector<std::string> paths;
    I.image_of_texture.assign(s.textures.size(), -1);
    for (size_t t = 0; t < s.textures.size(); ++t)
      if (s.textures[t].type == Texture::Type::Image) {
        I.image_of_texture[t] = int(paths.size());
        paths.push_back(s.textures[t].path);
      }
    if (!paths.empty()) I.images = open_image_sampler(paths, settings.texture_cache_mb);
  }
  I.device = rtcNewDevice(nullptr);
  if (!I.device) throw Error("embree", "cannot create device");
  I.rtc = rtcNewScene(I.device);
  rtcSetSceneBuildQuality(I.rtc, RTC_BUILD_QUALITY_HIGH);

  vec3 lo, hi;
  s.bounds(&lo, &hi);
  {
    // the extent in double: no float overflow
    const int k = Scene::unit_exponent(lo, hi);
    I.unit = std::ldexp(1.0f, -k);
    I.to_scene = std::ldexp(1.0, k);
    I.miss_depth = miss_depth(k);
  }
  for (size_t mi = 0; mi < s.meshes.size(); ++mi) {
    const Mesh& m = s.meshes[mi];
    RTCGeometry g = rtcNewGeometry(I.device, RTC_GEOMETRY_TYPE_TRIANGLE);
    auto* v = static_cast<float*>(rtcSetNewGeometryBuffer(
        g, RTC_BUFFER_TYPE_VERTEX, 0, RTC_FORMAT_FLOAT3, 3 * sizeof(float), m.positions.size()));
    for (size_t i = 0; i < m.positions.size(); ++i) {
      v[3 * i] = m.positions[i].x * I.unit;
      v[3 * i + 1] = m.positions[i].y * I.unit;
      v[3 * i + 2] = m.positions[i].z * I.unit;
    }
    I.vertices.push_back(v);
    auto* idx = static_cast<unsigned*>(rtcSetNewGeometryBuffer(
        g, RTC_BUFFER_TYPE_INDEX, 0, RTC_FORMAT_UINT3, 3 * sizeof(unsigned), m.triangles.size()));
    for (size_t i = 0; i < m.triangles.size(); ++i) {
      idx[3 * i] = m.triangles[i].x;
      idx[3 * i + 1] = m.triangles[i].y;
      idx[3 * i + 2] = m.triangles[i].z;
    }
    rtcCommitGeometry(g);
    const unsigned id = rtcAttachGeometry(I.rtc, g);
    rtcReleaseGeometry(g);
    if (I.geom_to_object.size() <= id) I.geom_to_object.resize(id + 1, 0);
    I.geom_to_object[id] = int(mi);

    const Material& mat = s.materials[m.material];
    I.mesh_light_offset.push_back(-1);
    if (mat.emits()) {
      I.mesh_light_offset.back() = int(I.lights.size());
      for (auto& t : m.triangles) {
        LightTri L;
        L.p0 = I.vertex(mi, t.x);
        L.e1 = I.vertex(mi, t.y) - L.p0;
        L.e2 = I.vertex(mi, t.z) - L.p0;
        const vec3 c = glm::cross(L.e1, L.e2);
        L.area = 0.5f * glm::length(c);
        L.n = L.area > 0 ? glm::normalize(c) : vec3(0, 0, 1);
        L.le = mat.emission;
        L.two_sided = mat.two_sided_emission;
        I.lights.push_back(L);
      }
    }
  }
  for (size_t si = 0; si < s.spheres.size(); ++si) {
    Sphere sp = s.spheres[si];
    sp.center *= I.unit;
    sp.radius *= I.unit;
    I.spheres.push_back(sp);
    RTCGeometry g = rtcNewGeometry(I.device, RTC_GEOMETRY_TYPE_SPHERE_POINT);
    auto* v = static_cast<float*>(rtcSetNewGeometryBuffer(g, RTC_BUFFER_TYPE_VERTEX, 0,
                                                          RTC_FORMAT_FLOAT4, 4 * sizeof(float), 1));
    v[0] = sp.center.x;
    v[1] = sp.center.y;
    v[2] = sp.center.z;
    v[3] = sp.radius;
    rtcCommitGeometry(g);
    const unsigned id = rtcAttachGeometry(I.rtc, g);
    rtcReleaseGeometry(g);
    if (I.geom_to_object.size() <= id) I.geom_to_object.resize(id + 1, 0);
    I.geom_to_object[id] = -int(si) - 1;
  }
  rtcCommitScene(I.rtc);
  if (rtcGetDeviceError(I.device) != RTC_ERROR_NONE)
    throw Error("embree", "building the acceleration structure failed");

  // Light selection proportional to emitted power (area x luminance).
  double total = 0;
  std::vector<double> power(I.lights.size());
  for (size_t i = 0; i < I.lights.size(); ++i) {
    power[i] = double(I.lights[i].area) * std::max(1e-30, double(luminance(I.lights[i].le)));
    total += power[i];
  }
  double acc = 0;
  for (size_t i = 0; i < I.lights.size(); ++i) {
    acc += power[i];
    I.light_cdf.push_back(float(acc / total));
    I.light_pmf.push_back(float(power[i] / total));
  }
  if (!I.light_cdf.empty()) I.light_cdf.back() = 1.0f;

  I.scene_digest = fnv1a64(s.description());
  I.extent = std::max(glm::length(hi * I.unit - lo * I.unit), 1e-30f);

  I.cam_pos = s.camera.position * I.unit;
  camera_basis(s.camera, I.unit, &I.cam_fwd, &I.cam_right);
  I.cam_up = glm::cross(I.cam_right, I.cam_fwd);
  I.tan_half = std::tan(0.5f * s.camera.vfov_degrees * kPi / 180.0f);
  I.aspect = float(settings.width) / float(settings.height);
}

Renderer::~Renderer() = default;

SceneFeatures Renderer::features() const {
  SceneFeatures f;
  f.area_light_triangles = int(impl_->lights.size());
  f.environment = max3(scene_->environment) > 0.0f;
  for (auto& m : scene_->materials) {
    f.textures |= m.texture >= 0;
    f.dielectrics |= m.type == Material::Type::Dielectric;
    f.conductors |= m.type == Material::Type::Conductor;
  }
  return f;
}

int Renderer::depth_unit() const {
  return std::ilogb(impl_->to_scene);  // (to_scene = 2^k, k within +-100: Scene::unit_exponent)
}

std::string left_out_summary(const SceneFeatures& f) {
  std::string s;
  auto add = [&](const char* what) { s += (s.empty() ? "" : "; ") + std::string(what); };
  if (f.area_light_triangles == 0) add("light sampling (no area lights)");
  if (!f.environment) add("environment lookups (no environment)");
  if (!f.textures) add("texture fetches (no textures)");
  if (!f.dielectrics) add("dielectric paths (no glass)");
  if (!f.conductors) add("microfacet sampling (no conductors)");
  return s;
}

std::string Renderer::settings_hash(ShiftScheme scheme, int passes) const {
  std::ostringstream o;
  o << hex64(impl_->scene_digest) << "\nsettings " << settings_.width << ' ' << settings_.height
    << ' ' << settings_.spp << ' ' << settings_.max_depth << ' ' << settings_.seed << ' '
    << shift_scheme_name(scheme) << ' ' << passes << " v"
    << SHIFTSTACK_VERSION
    // The renderer's random numbers for a seed: bumped when they change (2: the first vertices'
    // samples from the pass's Sobol nets), so a resumed render re-renders passes of an older
    // sampler instead of mixing them in (a pass is bit-identical for the same hash).
    << " sampler 2";
  // Strata grids whose sides are not powers of 2 took their cells column by column before
  // (pass_meta.h: strata_grid): passes of the two orders must not be mixed in one folder.
  if (scheme == ShiftScheme::Strata && !strata_grid(strata_cells(passes)).powers_of_2())
    o << " cells 2";
  return hex64(fnv1a64(o.str()));
}

namespace {

struct Tracer {
  const Scene& s;
  const Renderer::Impl& I;
  int max_depth;

  static void setup_ray(RTCRayHit& rh, vec3 org, vec3 dir) {
    rh.ray.org_x = org.x;
    rh.ray.org_y = org.y;
    rh.ray.org_z = org.z;
    rh.ray.dir_x = dir.x;
    rh.ray.dir_y = dir.y;
    rh.ray.dir_z = dir.z;
    rh.ray.tnear = 0.0f;
    rh.ray.tfar = INFINITY;
    rh.ray.mask = 0xffffffffu;
    rh.ray.flags = 0;
    rh.ray.time = 0.0f;
    rh.hit.geomID = RTC_INVALID_GEOMETRY_ID;
    rh.hit.instID[0] = RTC_INVALID_GEOMETRY_ID;
  }

  bool intersect(vec3 org, vec3 dir, Hit* hit) const {
    alignas(16) RTCRayHit rh;
    setup_ray(rh, org, dir);
    RTCIntersectContext ctx;
    rtcInitIntersectContext(&ctx);
    rtcIntersect1(I.rtc, &ctx, &rh);
    return to_hit(rh, org, dir, hit);
  }

  // The surface an intersected ray found (false: none).
  bool to_hit(const RTCRayHit& rh, vec3 org, vec3 dir, Hit* hit) const {
    if (rh.hit.geomID == RTC_INVALID_GEOMETRY_ID) return false;
    const int obj = I.geom_to_object[rh.hit.geomID];
    hit->t = rh.ray.tfar;
    hit->light = -1;
    if (obj >= 0) {
      const Mesh& m = s.meshes[obj];
      const glm::uvec3 tri = m.triangles[rh.hit.primID];
      const float u = rh.hit.u, v = rh.hit.v, w = 1.0f - u - v;
      const vec3 p0 = I.vertex(size_t(obj), tri.x), p1 = I.vertex(size_t(obj), tri.y),
                 p2 = I.vertex(size_t(obj), tri.z);
      hit->p = w * p0 + u * p1 + v * p2;
      vec3 ng = glm::normalize(glm::cross(p1 - p0, p2 - p0));
      vec3 ns = ng;
      if (!m.normals.empty()) {
        const vec3 n = w * m.normals[tri.x] + u * m.normals[tri.y] + v * m.normals[tri.z];
        if (glm::dot(n, n) > 0) ns = glm::normalize(n);
        if (glm::dot(ns, ng) < 0) ns = -ns;
      }
      if (!m.uvs.empty()) hit->uv = w * m.uvs[tri.x] + u * m.uvs[tri.y] + v * m.uvs[tri.z];
      hit->material = m.material;
      hit->front = glm::dot(dir, ng) < 0;
      if (!hit->front) {
        ng = -ng;
        ns = -ns;
      }
      hit->ng = ng;
      hit->ns = ns;
      if (I.mesh_light_offset[obj] >= 0) hit->light = I.mesh_light_offset[obj] + int(rh.hit.primID);
    } else {
      const Sphere& sp = I.spheres[size_t(-obj - 1)];
      const vec3 p = org + rh.ray.tfar * dir;
      vec3 n = p - sp.center;
      const float len = glm::length(n);
      n = len > 0 ? n / len : vec3(0, 0, 1);
      hit->p = sp.center + sp.radius * n;
      hit->front = glm::dot(dir, n) < 0;
      if (!hit->front) n = -n;
      hit->ng = hit->ns = n;
      hit->material = sp.material;
      // Spherical uv (u = azimuth, v = polar angle), only for a textured material: an atan2 and
      // an acos per hit were 2 % of a cornell render, whose spheres have no texture.
      if (s.materials[size_t(sp.material)].texture >= 0) {
        const vec3 o = hit->front ? n : -n;
        hit->uv = vec2(0.5f + std::atan2(o.z, o.x) / (2 * kPi),
                       std::acos(std::clamp(o.y, -1.f, 1.f)) / kPi);
      }
    }
    return true;
  }

  bool occluded(vec3 org, vec3 dir, float tfar) const {
    alignas(16) RTCRay r;
    r.org_x = org.x;
    r.org_y = org.y;
    r.org_z = org.z;
    r.dir_x = dir.x;
    r.dir_y = dir.y;
    r.dir_z = dir.z;
    r.tnear = 0.0f;
    r.tfar = tfar;
    r.mask = 0xffffffffu;
    r.flags = 0;
    r.time = 0.0f;
    RTCIntersectContext ctx;
    rtcInitIntersectContext(&ctx);
    rtcOccluded1(I.rtc, &ctx, &r);
    return r.tfar < 0.0f;
  }

  // Origin offset off the surface, on the side of direction d; scales with the scene and |p| so
  // that tiny and huge scenes both avoid self-intersection.
  vec3 offset(const Hit& h, vec3 d) const {
    const float mag = std::max(std::abs(h.p.x), std::max(std::abs(h.p.y), std::abs(h.p.z)));
    const float eps = 1e-5f * I.extent + 4e-6f * mag;
    return h.p + (glm::dot(d, h.ng) >= 0 ? eps : -eps) * h.ng;
  }

  vec3 albedo_of(const Material& m, vec2 uv) const {
    if (m.texture >= 0) {
      const Texture& t = s.textures[m.texture];
      if (t.type == Texture::Type::Image) {
        float rgb[3];
        I.images->sample(I.image_of_texture[size_t(m.texture)], uv.x, uv.y, rgb);
        return t.factor * vec3(rgb[0], rgb[1], rgb[2]);
      }
      const int cx = int(std::floor(uv.x * t.scale)), cy = int(std::floor(uv.y * t.scale));
      return ((cx + cy) & 1) ? t.b : t.a;
    }
    return m.albedo;
  }

  // f(wo, wi) * |cos wi| and pdf(wi) of a non-delta material, local frame.
  vec3 eval(const Material& m, vec3 albedo, vec3 wo, vec3 wi, float* pdf) const {
    *pdf = 0.0f;
    if (wi.z <= 0.0f || wo.z <= 0.0f) return vec3(0.0f);
    if (m.type == Material::Type::Diffuse) {
      *pdf = wi.z * kInvPi;
      return albedo * (wi.z * kInvPi);
    }
    // conductor
    const Ggx g{std::max(m.roughness, kMinAlpha)};
    const vec3 h = glm::normalize(wo + wi);
    const float dv = g.d(h);
    const float lo = g.lambda(wo), li = g.lambda(wi);
    *pdf = dv * g.g1(wo) / (4.0f * wo.z);
    const vec3 f = schlick(m.albedo, glm::dot(wi, h));
    return f * (dv / (4.0f * wo.z * (1.0f + lo + li)));
  }

  BsdfSample sample(const Material& m, vec3 albedo, vec3 wo, bool front, float u1, float u2) const {
    BsdfSample bs;
    if (m.type == Material::Type::Diffuse) {
      const float r = std::sqrt(u1), phi = 2.0f * kPi * u2;
      bs.wi = vec3(r * std::cos(phi), r * std::sin(phi), std::sqrt(std::max(0.0f, 1.0f - u1)));
      bs.pdf = bs.wi.z * kInvPi;
      bs.weight = albedo;
      bs.valid = bs.wi.z > 0.0f;
      return bs;
    }
    if (m.type == Material::Type::Conductor) {
      const Ggx g{std::max(m.roughness, kMinAlpha)};
      const vec3 h = g.sample_vndf(wo, u1, u2);
      bs.wi = 2.0f * glm::dot(wo, h) * h - wo;
      if (bs.wi.z <= 0.0f) return bs;
      bs.pdf = g.d(h) * g.g1(wo) / (4.0f * wo.z);
      const float lo = g.lambda(wo), li = g.lambda(bs.wi);
      bs.weight = schlick(m.albedo, glm::dot(bs.wi, h)) * ((1.0f + lo) / (1.0f + lo + li));
      bs.valid = bs.pdf > 0.0f;
      return bs;
    }
    // smooth dielectric
    const float eta = front ? 1.0f / m.ior : m.ior;
    float cos_t;
    const float f = fresnel_dielectric(wo.z, eta, &cos_t);
    bs.delta = true;
    bs.valid = true;
    bs.pdf = 1.0f;
    bs.weight = vec3(1.0f);
    if (u1 < f)
      bs.wi = vec3(-wo.x, -wo.y, wo.z);
    else
      bs.wi = glm::normalize(vec3(-eta * wo.x, -eta * wo.y, -cos_t));
    return bs;
  }

  struct Sample {
    vec3 radiance{0.0f};
    bool hit = false;
    float depth = 0;
    vec3 normal{0.0f};
    vec3 albedo{0.0f};
    // not a conductor's or a dielectric's first hit (Channel::Diffuse): a diffuse surface or
    // the environment
    bool diffuse = true;
  };

  // One path from org along dir; `first`, if given, is the camera ray already intersected.
  Sample trace(vec3 org, vec3 dir, PathSampler& sampler, const RTCRayHit* first = nullptr) const {
    Sample out;
    vec3 beta(1.0f), L(0.0f);
    vec3 aov_tint(1.0f);
    bool albedo_done = false;
    bool prev_delta = true;
    float prev_pdf = 0.0f;
    const bool have_lights = !I.lights.empty();
    const bool have_env = max3(s.environment) > 0.0f;
    for (int depth = 0;; ++depth) {
      Hit h;
      if (!(depth == 0 && first ? to_hit(*first, org, dir, &h) : intersect(org, dir, &h))) {
        if (have_env) L += beta * s.environment;
        break;
      }
      const Material& m = s.materials[h.material];
      if (depth == 0) {
        out.hit = true;
        out.depth = h.t * glm::dot(dir, I.cam_fwd);
        out.normal = h.ns;
        out.diffuse = m.type == Material::Type::Diffuse;
      }
      if ((h.front || m.two_sided_emission) && m.emits()) {
        if (prev_delta || h.light < 0) {
          L += beta * m.emission;
        } else {
          const LightTri& lt = I.lights[h.light];
          const float cos_l = std::abs(glm::dot(dir, lt.n));
          const float pdf_l = I.light_pmf[h.light] * h.t * h.t / (lt.area * cos_l);
          L += beta * m.emission * power_heuristic_other(prev_pdf, pdf_l);
        }
      }
      const vec3 albedo = albedo_of(m, h.uv);
      const bool delta = m.is_delta();
      const bool aov_stop = m.type == Material::Type::Diffuse ||
                            (m.type == Material::Type::Conductor && m.roughness >= 0.1f);
      if (!albedo_done && (aov_stop || depth >= max_depth)) {
        out.albedo = aov_tint * (m.type == Material::Type::Dielectric ? vec3(1.0f) : albedo);
        albedo_done = true;
      }
      if (depth >= max_depth) break;

      const Frame frame(h.ns);
      const vec3 wo = frame.to_local(-dir);
      if (wo.z <= 0.0f) break;

      // Next-event estimation.
      if (have_lights && !delta) {
        const float ul = sampler.uniform();
        float ua, ub;
        sampler.pair(2 * depth, &ua, &ub);
        const int li =
            int(std::lower_bound(I.light_cdf.begin(), I.light_cdf.end(), ul) - I.light_cdf.begin());
        const LightTri& lt = I.lights[std::min(li, int(I.lights.size()) - 1)];
        const float su = std::sqrt(ua);
        const vec3 q = lt.p0 + (su * (1.0f - ub)) * lt.e1 + (su * ub) * lt.e2;
        vec3 d = q - h.p;
        const float dist2 = glm::dot(d, d);
        const float dist = std::sqrt(dist2);
        if (dist > 0) {
          d /= dist;
          const float cos_l = lt.two_sided ? std::abs(glm::dot(d, lt.n)) : -glm::dot(d, lt.n);
          const vec3 wi = frame.to_local(d);
          if (cos_l > 0 && wi.z > 0 && glm::dot(d, h.ng) > 0) {
            float pdf_b;
            const vec3 fc = eval(m, albedo, wo, wi, &pdf_b);
            const float pdf_l =
                I.light_pmf[std::min(li, int(I.lights.size()) - 1)] * dist2 / (lt.area * cos_l);
            if (max3(fc) > 0 && pdf_l > 0 && std::isfinite(pdf_l)) {
              const vec3 o = offset(h, d);
              // Aim from the offset origin at q itself (an unnormalised direction, t in [0, 1)),
              // so the ray stops just short of the light whatever the offset.
              if (!occluded(o, q - o, 1.0f - 1e-4f))
                L += beta * fc * lt.le * (power_heuristic_other(pdf_l, pdf_b) / pdf_l);
            }
          }
        }
      }

      float u1, u2;
      sampler.pair(2 * depth + 1, &u1, &u2);
      const BsdfSample bs = sample(m, albedo, wo, h.front, u1, u2);
      if (!bs.valid) break;
      beta *= bs.weight;
      if (!finite3(beta) || max3(beta) <= 0.0f) break;
      if (m.type == Material::Type::Conductor) aov_tint *= m.albedo;
      prev_delta = bs.delta;
      prev_pdf = bs.pdf;
      dir = glm::normalize(frame.to_world(bs.wi));
      org = offset(h, dir);
      if (depth >= 3) {
        const float survive = std::min(0.95f, max3(beta));
        if (sampler.uniform() >= survive) break;
        beta /= survive;
      }
    }
    out.radiance = L;
    return out;
  }
};

}  // namespace

void Renderer::render_rows(int pass, const PassShift& shift, PlanarImage& out) const {
  const Region reg = out.region();
  const int W = settings_.width, H = settings_.height;
  if (reg.x0 != 0 || reg.x1 != W || reg.y0 < 0 || reg.y1 > H)
    throw Error("render", "strip " + reg.str() + " outside the image");
  const Tracer tracer{*scene_, *impl_, settings_.max_depth};
  const auto& I = *impl_;
  const int spp = settings_.spp;
  const uint64_t base = splitmix64(settings_.seed ^ splitmix64(uint64_t(pass) + 0x51ed27));
  const PassNets nets(splitmix64(base + 0x7a3d), spp);
  ChannelSet ch = out.channels();
  const Shift fp = shift.footprint;
  const bool fp_whole = fp.x == 1.0f && fp.y == 1.0f;

  tbb::parallel_for(tbb::blocked_range<int64_t>(0, reg.area(), 64), [&](const auto& r) {
    // Denormals flushed while tracing (Embree's advice), the thread's mode restored after.
    const ScopedFpMode flush(ScopedFpMode::Flush);
    // The camera rays of the range's pixels first, intersected as one coherent stream (Embree
    // forms packets of neighbouring rays), at most kStream at a time (so memory does not grow
    // with spp); then each path goes on alone. A pixel's random numbers are drawn in the same
    // order as one ray at a time would draw them.
    constexpr int64_t kStream = 4096;
    struct Px {
      Pcg32 rng{0, 0};
      PixelNets nets;
      float rx = 0, ry = 0;
      Shift sh;
      double c[3] = {0, 0, 0}, n[3] = {0, 0, 0}, a[3] = {0, 0, 0}, z = 0;
      int hits = 0, diffuse = 0;
    };
    const int64_t np = int64_t(r.size()), total = np * spp;
    std::vector<Px> px(static_cast<size_t>(np));
    std::vector<RTCRayHit> primary(size_t(std::min(kStream, total)));
    for (int64_t b0 = 0; b0 < total; b0 += kStream) {
      const int64_t b1 = std::min(total, b0 + kStream);
      for (int64_t t = b0; t < b1; ++t) {
        const int64_t i = r.begin() + t / spp;
        const int k = int(t % spp);
        const int x = int(i % W), y = reg.y0 + int(i / W);
        Px& q = px[size_t(t / spp)];
        if (k == 0) {
          const uint64_t pix = uint64_t(y) * uint64_t(W) + uint64_t(x);
          q.rng = Pcg32(splitmix64(base ^ pix), splitmix64(pix + base));
          // Per-pixel Cranley-Patterson rotation of a Hammersley set: stratified, unbiased.
          q.rx = q.rng.uniform();
          q.ry = q.rng.uniform();
          q.nets.draw(q.rng, nets.n);
          q.sh = shift.at(x, y);
        }
        float u = float(k) / float(spp) + q.rx;
        float v = float(radical_inverse_base2(uint32_t(k))) + q.ry;
        u -= std::floor(u);
        v -= std::floor(v);
        // Within the pass's footprint, centred on the shift (Strata's cell; else the pixel).
        float fx, fy;
        if (fp_whole) {
          fx = float(x) + u + q.sh.x;
          fy = float(y) + v + q.sh.y;
        } else {
          fx = float(x) + u * fp.x + (q.sh.x + 0.5f * (1.0f - fp.x));
          fy = float(y) + v * fp.y + (q.sh.y + 0.5f * (1.0f - fp.y));
        }
        const float sx = (2.0f * fx / float(W) - 1.0f) * I.aspect * I.tan_half;
        const float sy = (1.0f - 2.0f * fy / float(H)) * I.tan_half;
        const vec3 dir = glm::normalize(I.cam_fwd + sx * I.cam_right + sy * I.cam_up);
        Tracer::setup_ray(primary[size_t(t - b0)], I.cam_pos, dir);
      }
      RTCIntersectContext ctx;
      rtcInitIntersectContext(&ctx);
      ctx.flags = RTC_INTERSECT_CONTEXT_FLAG_COHERENT;
      rtcIntersect1M(I.rtc, &ctx, primary.data(), unsigned(b1 - b0), sizeof(RTCRayHit));
      for (int64_t t = b0; t < b1; ++t) {
        Px& q = px[size_t(t / spp)];
        const RTCRayHit& first = primary[size_t(t - b0)];
        const vec3 dir(first.ray.dir_x, first.ray.dir_y, first.ray.dir_z);
        PathSampler ps{&q.rng, &nets, &q.nets, uint32_t(t % spp)};
        auto smp = tracer.trace(I.cam_pos, dir, ps, &first);
        if (!finite3(smp.radiance)) smp.radiance = vec3(0.0f);
        for (int j = 0; j < 3; ++j) {
          q.c[j] += smp.radiance[j];
          q.n[j] += smp.normal[j];
          q.a[j] += smp.albedo[j];
        }
        if (smp.hit) {
          q.z += smp.depth;
          ++q.hits;
        }
        q.diffuse += smp.diffuse;
      }
    }
    const double inv = 1.0 / spp;
    for (int64_t i = r.begin(); i != r.end(); ++i) {
      const Px& q = px[size_t(i - r.begin())];
      auto put = [&](Channel cc, double v) {
        if (ch.has(cc)) out.plane(cc)[i] = float(v);
      };
      put(Channel::R, q.c[0] * inv);
      put(Channel::G, q.c[1] * inv);
      put(Channel::B, q.c[2] * inv);
      put(Channel::Z, q.hits ? q.z / q.hits * I.to_scene : I.miss_depth);
      put(Channel::NX, q.n[0] * inv);
      put(Channel::NY, q.n[1] * inv);
      put(Channel::NZ, q.n[2] * inv);
      put(Channel::AlbedoR, q.a[0] * inv);
      put(Channel::AlbedoG, q.a[1] * inv);
      put(Channel::AlbedoB, q.a[2] * inv);
      put(Channel::Diffuse, double(q.diffuse) / spp);  // all the samples: exactly 1
    }
  });
  (void)H;
}

}  // namespace shiftstack::render
