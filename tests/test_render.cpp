// Statistical and exact tests of the path tracer on scenes with known answers.
#include <gtest/gtest.h>
#include <tbb/task_arena.h>

#include <cmath>
#include <cstring>
#include <set>

#include "render/render.h"

using namespace shiftstack;
using namespace shiftstack::render;
using glm::vec3;

namespace {

PlanarImage render_full(const Scene& scene, RenderSettings st, int pass = 0,
                        const PassShift& shift = {}) {
  Renderer r(std::make_shared<Scene>(scene), st);
  PlanarImage img(Region::of_size(st.width, st.height), ChannelSet::all());
  r.render_rows(pass, shift, img);
  return img;
}

// The renderer's depth unit for a scene (the power of two nearest its extent).
int depth_unit_of(const Scene& scene) {
  return Renderer(std::make_shared<Scene>(scene), RenderSettings{1, 1, 1, 1, 0}).depth_unit();
}

struct MeanSe {
  double mean = 0, se = 0;
};
MeanSe mean_se(const std::vector<double>& v) {
  MeanSe m;
  for (double x : v) m.mean += x;
  m.mean /= double(v.size());
  double var = 0;
  for (double x : v) var += (x - m.mean) * (x - m.mean);
  var /= double(v.size() - 1);
  m.se = std::sqrt(var / double(v.size()));
  return m;
}

Scene furnace_sphere(Material::Type type, vec3 albedo) {
  Scene s;
  s.name = "furnace";
  s.environment = vec3(1.0f);
  Material m;
  m.type = type;
  m.albedo = albedo;
  m.ior = 1.5f;
  s.materials.push_back(m);
  s.spheres.push_back({vec3(0.0f), 1.0f, 0});
  s.camera.position = {0, 0, 4};
  s.camera.look_at = {0, 0, 0};
  s.camera.vfov_degrees = 20.0f;  // the sphere covers the centre of the image
  return s;
}

}  // namespace

TEST(Furnace, DiffuseConvexObjectReflectsAlbedoTimesEnvironment) {
  // Every bounce off a convex Lambertian sphere escapes: L = albedo * L_env exactly.
  RenderSettings st{32, 32, 4, 16, 1};
  auto img = render_full(furnace_sphere(Material::Type::Diffuse, vec3(0.5f, 0.25f, 0.8f)), st);
  for (int y = 12; y < 20; ++y)
    for (int x = 12; x < 20; ++x) {
      EXPECT_NEAR(img.at(Channel::R, x, y), 0.5f, 1e-5f);
      EXPECT_NEAR(img.at(Channel::G, x, y), 0.25f, 1e-5f);
      EXPECT_NEAR(img.at(Channel::B, x, y), 0.8f, 1e-5f);
    }
}

TEST(Furnace, GlassSphereConservesEnergyWithinStandardErrors) {
  // A smooth dielectric neither absorbs nor emits: in a uniform environment L = L_env. Almost
  // every path returns exactly 1; the few that bounce inside long enough for Russian roulette
  // come back as 1/0.95^n or 0, and a kill is rare: with too few paths (it was 9,216) no kill
  // happens in about half the seeds, the mean sits above 1 by more than 3 of its tiny standard
  // errors, and the test passed or failed by its seed. 295,000 paths see about 20 kills.
  for (uint64_t seed : {7u, 8u, 9u}) {
    RenderSettings st{64, 64, 512, 64, seed};
    auto img = render_full(furnace_sphere(Material::Type::Dielectric, vec3(1.0f)), st);
    std::vector<double> v;
    for (int y = 20; y < 44; ++y)
      for (int x = 20; x < 44; ++x) v.push_back(img.at(Channel::G, x, y));
    const auto m = mean_se(v);
    EXPECT_NEAR(m.mean, 1.0, 3.0 * m.se + 1e-6) << "seed " << seed << ", se " << m.se;
  }
}
// A Lambertian plane (albedo 0.5) under a parallel square emitter of radiance 2, side 1 at height
// 1, seen from straight above through a 0.5 degree field of view: every pixel sees the same spot.
Scene formfactor_scene() {
  Scene s;
  s.name = "formfactor";
  Material plane;
  plane.albedo = vec3(0.5f);
  Material light;
  light.albedo = vec3(0.0f);
  light.emission = vec3(2.0f);
  s.materials = {plane, light};
  Mesh floor;
  floor.material = 0;
  add_quad(floor, {-50, 0, 50}, {50, 0, 50}, {50, 0, -50}, {-50, 0, -50});
  Mesh lamp;
  lamp.material = 1;
  add_quad(lamp, {-0.5f, 1, -0.5f}, {0.5f, 1, -0.5f}, {0.5f, 1, 0.5f}, {-0.5f, 1, 0.5f});
  s.meshes = {floor, lamp};
  s.camera.position = {0, 0.5f, 0};
  s.camera.look_at = {0, 0, 0};
  s.camera.up = {0, 0, -1};
  s.camera.vfov_degrees = 0.5f;
  return s;
}

TEST(DirectLight, SquareAreaLightOverDiffusePlaneMatchesFormFactor) {
  // Radiance right below the centre is rho * Le * F, F the point-to-rectangle form factor.
  const Scene s = formfactor_scene();
  auto quarter = [](double X, double Y) {
    const double a = std::sqrt(1 + X * X), b = std::sqrt(1 + Y * Y);
    return (X / a * std::atan(Y / a) + Y / b * std::atan(X / b)) / (2 * M_PI);
  };
  const double expect = 0.5 * 2.0 * 4.0 * quarter(0.5, 0.5);
  RenderSettings st{16, 16, 64, 4, 3};
  auto img = render_full(s, st);
  std::vector<double> v;
  for (int i = 0; i < 16 * 16; ++i) v.push_back(img.plane(Channel::R)[i]);
  const auto m = mean_se(v);
  EXPECT_NEAR(m.mean, expect, 3.0 * m.se + 1e-4 * expect) << "se " << m.se;
  EXPECT_GT(m.se, 0.0);  // the estimator really is stochastic (NEE + BSDF sampling with MIS)
}

// The first vertices' light and BSDF samples are stratified over a pixel's samples (scrambled
// Sobol nets): the same direct light, all pixels seeing the same spot, has a pixel spread at
// 16 spp well under the 1/16 of its spread at 1 spp that independent samples would give, and the
// same mean.
TEST(DirectLight, StratifiedSamplesLowerTheNoiseAndKeepTheMean) {
  const Scene s = formfactor_scene();
  auto spread = [&](int spp, double* mean) {
    auto img = render_full(s, RenderSettings{32, 32, spp, 1, 5});
    std::vector<double> v(img.plane(Channel::R), img.plane(Channel::R) + 32 * 32);
    const auto m = mean_se(v);
    *mean = m.mean;
    return m.se * m.se * double(v.size());  // the variance of one pixel
  };
  double m1, m16;
  const double v1 = spread(1, &m1), v16 = spread(16, &m16);
  EXPECT_LT(v16, 0.5 * v1 / 16) << "1 spp " << v1 << ", 16 spp " << v16;
  EXPECT_NEAR(m16, m1, 4.0 * std::sqrt(v1 / (32 * 32)));
}

TEST(Aov, PlaneFacingCameraHasExactDepthNormalAndAlbedo) {
  Scene s;
  s.name = "wall";
  Material m;
  m.albedo = vec3(0.2f, 0.4f, 0.6f);
  s.materials = {m};
  Mesh wall;
  add_quad(wall, {-10, -10, 0}, {10, -10, 0}, {10, 10, 0}, {-10, 10, 0});
  s.meshes = {wall};
  s.camera.position = {0, 0, 3};
  s.camera.look_at = {0, 0, 0};
  s.camera.vfov_degrees = 60;
  auto img = render_full(s, {24, 16, 8, 2, 0});
  for (int y = 0; y < 16; ++y)
    for (int x = 0; x < 24; ++x) {
      EXPECT_NEAR(img.at(Channel::Z, x, y), 3.0f, 3e-6f);
      EXPECT_NEAR(img.at(Channel::NZ, x, y), 1.0f, 1e-6f);
      EXPECT_NEAR(img.at(Channel::NX, x, y), 0.0f, 1e-6f);
      EXPECT_NEAR(img.at(Channel::AlbedoR, x, y), 0.2f, 1e-6f);
      EXPECT_NEAR(img.at(Channel::AlbedoB, x, y), 0.6f, 1e-6f);
    }
}

TEST(Aov, SphereNormalsMatchAnalyticNormalsAndMissesAreMarked) {
  Scene s = furnace_sphere(Material::Type::Diffuse, vec3(0.5f));
  s.environment = vec3(0.0f);
  s.camera.vfov_degrees = 40;
  const int W = 64, H = 64;
  auto img = render_full(s, {W, H, 16, 2, 0});
  // the unit sphere's box has a diagonal of 2 sqrt(3): depth unit 2^2, misses at 4e30
  ASSERT_EQ(depth_unit_of(s), 2);
  const float miss = miss_depth(2);
  const vec3 cam(0, 0, 4);
  const float th = std::tan(0.5f * 40.0f * float(M_PI) / 180.0f);
  int checked = 0, misses = 0;
  for (int y = 1; y < H - 1; ++y)
    for (int x = 1; x < W - 1; ++x) {
      bool all_hit = true, all_miss = true;
      for (int dy = -1; dy <= 1; ++dy)
        for (int dx = -1; dx <= 1; ++dx) {
          const bool hit = img.at(Channel::Z, x + dx, y + dy) < miss;
          all_hit &= hit;
          all_miss &= !hit;
        }
      if (all_miss) {
        EXPECT_EQ(img.at(Channel::Z, x, y), miss);
        EXPECT_EQ(img.at(Channel::NX, x, y), 0.0f);
        EXPECT_EQ(img.at(Channel::AlbedoG, x, y), 0.0f);
        ++misses;
      }
      if (!all_hit) continue;
      // Analytic normal where the ray through the pixel centre meets the unit sphere.
      const float sx = (2.0f * (x + 0.5f) / W - 1.0f) * th,
                  sy = (1.0f - 2.0f * (y + 0.5f) / H) * th;
      const vec3 d = glm::normalize(vec3(sx, sy, -1.0f));
      const float b = glm::dot(cam, d), c = glm::dot(cam, cam) - 1.0f;
      const float t = -b - std::sqrt(b * b - c);
      const vec3 n = glm::normalize(cam + t * d);
      EXPECT_NEAR(img.at(Channel::NX, x, y), n.x, 0.03f);
      EXPECT_NEAR(img.at(Channel::NY, x, y), n.y, 0.03f);
      EXPECT_NEAR(img.at(Channel::NZ, x, y), n.z, 0.03f);
      EXPECT_NEAR(img.at(Channel::Z, x, y), t * -d.z, 0.02f);
      ++checked;
    }
  EXPECT_GT(checked, 500);
  EXPECT_GT(misses, 500);
}

// A white half-plane x < 0 seen head on: its edge falls exactly on the image's centre column.
Scene edge_scene() {
  Scene s;
  s.name = "edge";
  Material m;
  m.albedo = vec3(1.0f);
  s.materials = {m};
  Mesh half;
  add_quad(half, {-20, -20, 0}, {0, -20, 0}, {0, 20, 0}, {-20, 20, 0});
  s.meshes = {half};
  s.camera.position = {0, 0, 5};
  s.camera.look_at = {0, 0, 0};
  s.camera.vfov_degrees = 30;
  return s;
}

TEST(Shift, ShiftedPassSamplesTheEdgeAtPixelPlusShift) {
  // A white half-plane x < 0 seen head on: its edge falls exactly on the image's centre column,
  // so the albedo of column c is the covered fraction of [c + s, c + s + 1), i.e. the unshifted
  // render sampled at +s.
  const Scene s = edge_scene();
  const int W = 16, H = 4, spp = 64;
  for (float sx : {-0.4f, -0.25f, 0.0f, 0.3f, 0.45f}) {
    auto img = render_full(s, {W, H, spp, 1, 0}, 0, Shift{sx, 0.2f});
    for (int x = 0; x < W; ++x) {
      const double cover = std::clamp(W / 2.0 - (x + sx), 0.0, 1.0);
      for (int y = 0; y < H; ++y)
        EXPECT_NEAR(img.at(Channel::AlbedoR, x, y), cover, 1.0 / spp + 1e-5)
            << "column " << x << " shift " << sx;
    }
  }
}

TEST(Shift, StrataPassSamplesOnlyItsCell) {
  // The same edge: a strata pass covers [c + 1/2 + s - f/2, c + 1/2 + s + f/2) of each pixel (f
  // its footprint's width), so the edge column's albedo is the covered fraction of that cell,
  // and the mean over all passes is the unshifted pixel's.
  const Scene s = edge_scene();
  const int W = 15, H = 4, spp = 64, N = 8;  // 4 cells: 2 x 2; the edge halves column 7
  std::vector<double> mean(W, 0.0);
  for (int j = 0; j < N; ++j) {
    const PassShift sh = pass_shift(ShiftScheme::Strata, j, N, 0);
    ASSERT_EQ(sh.footprint.x, 0.5f);
    auto img = render_full(s, {W, H, spp, 1, 0}, j, sh);
    for (int x = 0; x < W; ++x) {
      const double a = x + 0.5 + sh.constant.x - 0.5 * sh.footprint.x;
      const double cover = std::clamp((W / 2.0 - a) / sh.footprint.x, 0.0, 1.0);
      for (int y = 0; y < H; ++y)
        EXPECT_NEAR(img.at(Channel::AlbedoR, x, y), cover, 1.0 / spp + 1e-5)
            << "column " << x << " pass " << j;
      mean[size_t(x)] += img.at(Channel::AlbedoR, x, 0) / N;
    }
  }
  for (int x = 0; x < W; ++x)
    EXPECT_NEAR(mean[size_t(x)], std::clamp(W / 2.0 - x, 0.0, 1.0), 1e-5) << x;
  EXPECT_NEAR(mean[7], 0.5, 1e-5);
}

TEST(Shift, SobolShiftsEveryPixelByItsOwnPoint) {
  // The same half-plane edge: with per-pixel Sobol shifts each pixel's footprint is
  // [c + s(c, y), c + s(c, y) + 1), so each pixel of the edge column has its own coverage.
  const Scene s = edge_scene();
  const int W = 16, H = 8, spp = 64;
  for (int pass : {0, 1, 5}) {
    const PassShift sh = PassShift::sobol(99, pass);
    auto img = render_full(s, {W, H, spp, 1, 0}, pass, sh);
    std::set<float> covers;
    for (int y = 0; y < H; ++y)
      for (int x = 0; x < W; ++x) {
        const Shift px = sobol_shift(99, x, y, pass);
        const double cover = std::clamp(W / 2.0 - (x + px.x), 0.0, 1.0);
        EXPECT_NEAR(img.at(Channel::AlbedoR, x, y), cover, 1.0 / spp + 1e-5)
            << "pixel " << x << "," << y << " pass " << pass;
        if (x == W / 2 - 1 || x == W / 2) covers.insert(img.at(Channel::AlbedoR, x, y));
      }
    EXPECT_GT(covers.size(), 4u) << "the edge pixels should not all share one shift";
  }
}

TEST(Determinism, SameBitsWhateverTheThreadCountOrStripSplit) {
  const Scene s = builtin_scene("cornell");
  RenderSettings st{48, 40, 4, 6, 11};
  Renderer r(std::make_shared<Scene>(s), st);
  for (const PassShift& sh : {PassShift(hammersley_shift(3, 8)), PassShift::sobol(11, 3)}) {
    PlanarImage one(Region::of_size(48, 40), ChannelSet::all());
    tbb::task_arena(1).execute([&] { r.render_rows(3, sh, one); });
    PlanarImage two(Region::of_size(48, 40), ChannelSet::all());
    tbb::task_arena(2).execute([&] { r.render_rows(3, sh, two); });
    PlanarImage top({0, 0, 48, 13}, ChannelSet::all()), bottom({0, 13, 48, 40}, ChannelSet::all());
    r.render_rows(3, sh, bottom);
    r.render_rows(3, sh, top);
    for (int c = 0; c < kNumChannels; ++c) {
      const Channel ch = channel_at(c);
      ASSERT_EQ(0, std::memcmp(one.plane(ch), two.plane(ch), 48 * 40 * sizeof(float))) << c;
      ASSERT_EQ(0, std::memcmp(one.plane(ch), top.plane(ch), 48 * 13 * sizeof(float))) << c;
      ASSERT_EQ(0, std::memcmp(one.row(ch, 13), bottom.plane(ch), 48 * 27 * sizeof(float))) << c;
    }
    // A different pass index gives different noise.
    PlanarImage other(Region::of_size(48, 40), ChannelSet::all());
    r.render_rows(4, sh, other);
    EXPECT_NE(0, std::memcmp(one.plane(Channel::R), other.plane(Channel::R), 48 * 40 * 4));
  }
}

// The renderer traces a scene in its units times the power of two nearest 1 / its extent (the
// depth put back in the scene's units), so a scene times 2^j renders the same bits (depth 2^j
// times, its depth unit 2^j times, the sky at kMissDepth tracing units while that fits a float)
// over float's whole range, and any other scale the same image to float rounding. Before,
// normalize(cross(e1, e2)) overflowed from coordinates of about 1e10 (black walls: no normals, no
// light area), and the framing camera of an OBJ kept 1e-6 units away from scenes smaller than
// that (docs/RESULTS.md, "Scale-free in the scene's units").
// The camera's up vector times any power of two renders the same bits, from float's smallest
// denormal to its largest power of two: the renderer brings the up vector (and the view
// direction) into float's range before it normalises them. Before, normalize(cross(fwd, up))
// underflowed to NaN for an up of 1e-38 (Embree's ray check then aborted the process) and
// overflowed to 0 for 1e38 (every ray along the view direction).
TEST(Scale, UpVectorOfAnyScaleRendersTheSameBits) {
  const Scene base = builtin_scene("cornell");
  RenderSettings st{24, 18, 2, 3, 1};
  const PlanarImage ref = render_full(base, st);
  for (int j : {-149, -140, -126, -64, 64, 127}) {
    Scene s = base;
    s.camera.up = base.camera.up * std::ldexp(1.0f, j);
    ASSERT_NE(s.camera.up, glm::vec3(0.0f)) << j;
    s.validate("scaled up");
    const PlanarImage img = render_full(s, st);
    for (int c = 0; c < kNumChannels; ++c)
      ASSERT_EQ(0, std::memcmp(ref.plane(channel_at(c)), img.plane(channel_at(c)),
                               sizeof(float) * st.width * st.height))
          << "up x 2^" << j << ", channel " << c;
  }
  // An up vector parallel to the view direction in float but not in double (its float rounding
  // off it by 1e-8, so Scene::validate takes it): float's cross product is 0 (NaN rays, which
  // Embree's own check of a ray aborted on), the renderer's right vector comes from double.
  Scene s = builtin_scene("blinds");  // a view direction along no axis
  s.camera.up = glm::normalize(s.camera.look_at - s.camera.position) * 2.0f;
  ASSERT_EQ(glm::cross(glm::normalize(s.camera.look_at - s.camera.position), s.camera.up),
            glm::vec3(0.0f));
  s.validate("up along the view direction in float");
  const PlanarImage img = render_full(s, st);
  for (int c = 0; c < kNumChannels; ++c)
    for (int i = 0; i < st.width * st.height; ++i)
      ASSERT_TRUE(std::isfinite(img.plane(channel_at(c))[i])) << "channel " << c << ", pixel " << i;
}

TEST(Scale, SceneTimesAPowerOfTwoRendersTheSameBits) {
  const Scene base = builtin_scene("cornell");  // meshes, spheres (glass, metal), an area light
  RenderSettings st{32, 24, 4, 6, 5};
  const PlanarImage ref = render_full(base, st, 1, PassShift(hammersley_shift(1, 4)));
  auto scaled_scene = [&](float k) {
    Scene s = base;
    for (Mesh& m : s.meshes)
      for (vec3& p : m.positions) p *= k;
    for (Sphere& sp : s.spheres) {
      sp.center *= k;
      sp.radius *= k;
    }
    s.camera.position *= k;
    s.camera.look_at *= k;
    s.validate("scaled");
    return s;
  };
  auto scaled = [&](float k) {
    return render_full(scaled_scene(k), st, 1, PassShift(hammersley_shift(1, 4)));
  };
  const int u = depth_unit_of(base);
  for (int j : {40, -40, 110, -110}) {
    const float k = std::ldexp(1.0f, j);
    const PlanarImage img = scaled(k);
    const int uj = std::clamp(u + j, -100, 100);  // (nearest_power_of_two_exponent's range)
    ASSERT_EQ(depth_unit_of(scaled_scene(k)), uj);
    for (int c = 0; c < kNumChannels; ++c) {
      const Channel ch = channel_at(c);
      for (int i = 0; i < st.width * st.height; ++i) {
        const float a = ref.plane(ch)[i], b = img.plane(ch)[i];
        if (ch == Channel::Z && a == miss_depth(u))
          ASSERT_EQ(b, miss_depth(uj)) << "sky, 2^" << j << ", pixel " << i;
        else if (ch == Channel::Z)
          ASSERT_EQ(b, a * k) << "depth, 2^" << j << ", pixel " << i;
        else
          ASSERT_EQ(b, a) << "channel " << c << ", 2^" << j << ", pixel " << i;
      }
    }
  }
  for (float k : {1e-30f, 1e30f}) {  // not powers of two: the vertices round, the image does not
    const PlanarImage img = scaled(k);
    double err = 0, sum = 0;
    for (int i = 0; i < st.width * st.height; ++i) {
      err += std::abs(double(img.plane(Channel::R)[i]) - ref.plane(Channel::R)[i]);
      sum += ref.plane(Channel::R)[i];
    }
    EXPECT_LT(err, 1e-4 * sum) << "x" << k;
  }
}

TEST(Cornell, EveryChannelIsFiniteAndAlbedoWithinRange) {
  auto img = render_full(builtin_scene("cornell"), {40, 30, 8, 8, 5});
  for (int c = 0; c < kNumChannels; ++c)
    for (int i = 0; i < 40 * 30; ++i) {
      const float v = img.plane(channel_at(c))[i];
      if (channel_at(c) == Channel::Z)
        EXPECT_TRUE(std::isfinite(v));
      else
        EXPECT_TRUE(std::isfinite(v)) << c;
      if (c >= int(Channel::AlbedoR)) {
        EXPECT_GE(v, 0.0f);
        EXPECT_LE(v, 1.0f);
      }
    }
}

TEST(SceneValidation, RejectsBrokenScenes) {
  Scene s = furnace_sphere(Material::Type::Diffuse, vec3(0.5f));
  s.spheres[0].material = 3;
  EXPECT_THROW(s.validate("x"), std::exception);
  s = furnace_sphere(Material::Type::Diffuse, vec3(0.5f));
  s.camera.look_at = s.camera.position;
  EXPECT_THROW(s.validate("x"), std::exception);
  s = furnace_sphere(Material::Type::Diffuse, vec3(0.5f));
  s.spheres[0].radius = -1;
  EXPECT_THROW(s.validate("x"), std::exception);
  EXPECT_THROW(load_scene("builtin:nope"), std::exception);
  EXPECT_THROW(load_scene("nope.xyz"), std::exception);
  EXPECT_NO_THROW(load_scene("builtin:cornell"));
}
