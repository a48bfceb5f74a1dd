// Stiff and extreme cases: the renderer on the stiff builtins and at extreme scales, the filter on
// extreme input, the running average over many passes.
#include <gtest/gtest.h>
#include <tbb/task_arena.h>

#include <cmath>
#include <random>

#include "filter/filter.h"
#include "filter_test_util.h"
#include "render/render.h"

using namespace shiftstack;
using namespace shiftstack::filter;

namespace {

PlanarImage render_builtin(const std::string& name, render::RenderSettings st, int pass = 0) {
  render::Renderer r(render::load_scene("builtin:" + name), st);
  PlanarImage img(Region::of_size(st.width, st.height), ChannelSet::all());
  r.render_rows(pass, hammersley_shift(pass % 4, 4), img);
  return img;
}

}  // namespace

TEST(Stiff, EveryBuiltinOverManySeedsHasOnlyFiniteValues) {
  for (const auto& name : render::builtin_scene_names())
    for (uint64_t seed = 0; seed < 6; ++seed) {
      const auto img = render_builtin(name, {24, 18, 4, 8, seed}, int(seed));
      for (int c = 0; c < kNumChannels; ++c)
        for (int i = 0; i < 24 * 18; ++i)
          ASSERT_TRUE(std::isfinite(img.plane(channel_at(c))[i]))
              << name << " seed " << seed << " channel " << channel_name(channel_at(c));
    }
}

TEST(Wires, FenceBarsAreThinnerThanAPixel) {
  // builtin:wires exists for sub-pixel detail: across the sky above the rail, each fence bar
  // (every 0.2 units) darkens a pixel partly, none fully (sky 1, bar 0.08).
  const auto img = render_builtin("wires", {320, 240, 64, 4, 3});
  int partial = 0;
  float lo = INFINITY;
  for (int x = 60; x < 260; ++x) {
    const float g = img.at(Channel::G, x, 70);
    lo = std::min(lo, g);
    partial += g < 0.9f;
  }
  EXPECT_GE(partial, 18);
  EXPECT_LE(partial, 26);
  EXPECT_GT(lo, 0.4f) << "a bar covers a whole pixel";
}

TEST(Blinds, SlatsAreThinnerThanAPixel) {
  // builtin:blinds' slats (every 0.06, 0.01 thick) cross the window every 3 rows at 320x240, each
  // darkening one or two pixels in part against the outside (0.85), none fully.
  const auto img = render_builtin("blinds", {320, 240, 64, 4, 3});
  int partial = 0;
  float lo = INFINITY;
  for (int y = 56; y < 120; ++y) {
    const float g = img.at(Channel::G, 160, y);
    lo = std::min(lo, g);
    partial += g < 0.8f;
  }
  EXPECT_GE(partial, 20);  // 21 slats in these 64 rows
  EXPECT_LE(partial, 42);
  EXPECT_GT(lo, 0.3f) << "a slat covers a whole pixel";
}

TEST(Stiff, HasAMillionToOneDynamicRange) {
  // At the default size the light covers about one pixel.
  const auto img = render_builtin("stiff", {320, 240, 4, 8, 1});
  float lo = INFINITY, hi = 0;
  for (int i = 0; i < 320 * 240; ++i) {
    const float v = img.plane(Channel::G)[i];
    if (v > 0) lo = std::min(lo, v);
    hi = std::max(hi, v);
  }
  EXPECT_GT(hi / lo, 1e6f) << lo << " " << hi;
}

TEST(Stiff, SameImageAtScales1eMinus4And1e5) {
  // Radiance does not depend on the unit of length: the scaled scenes must give the same image
  // (up to the paths that float rounding sends elsewhere), and depth must scale with the unit.
  const render::RenderSettings st{40, 30, 16, 8, 3};
  const auto base = render_builtin("stiff", st), tiny = render_builtin("stiff-tiny", st),
             huge = render_builtin("stiff-huge", st);
  for (auto [img, scale] : {std::pair{&tiny, 1e-4}, std::pair{&huge, 1e5}}) {
    double albedo_diff = 0, normal_diff = 0, depth_rel = 0;
    const int n = 40 * 30;
    for (int i = 0; i < n; ++i) {
      albedo_diff += std::abs(img->plane(Channel::AlbedoG)[i] - base.plane(Channel::AlbedoG)[i]);
      normal_diff += std::abs(img->plane(Channel::NY)[i] - base.plane(Channel::NY)[i]);
      const double zb = base.plane(Channel::Z)[i];
      if (zb < 1e20) depth_rel += std::abs(img->plane(Channel::Z)[i] / scale - zb) / zb;
    }
    EXPECT_LT(albedo_diff / n, 0.01) << scale;
    EXPECT_LT(normal_diff / n, 0.01) << scale;
    EXPECT_LT(depth_rel / n, 1e-3) << scale;
    // Mean radiance over the image, ignoring the directly visible light's pixels.
    double mb = 0, mi = 0;
    for (int i = 0; i < n; ++i) {
      if (base.plane(Channel::G)[i] > 1e4f || img->plane(Channel::G)[i] > 1e4f) continue;
      mb += base.plane(Channel::G)[i];
      mi += img->plane(Channel::G)[i];
    }
    EXPECT_NEAR(mi / mb, 1.0, 0.1) << scale;
  }
}

namespace {

struct Case {
  std::string name;
  int W = 12, H = 9, K = 3;
  FilterParams p;
  std::function<void(std::vector<PlanarImage>&)> edit = [](auto&) {};
};

std::vector<PlanarImage> make_passes(const Case& c, unsigned seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> u(0.f, 1.f);
  std::vector<PlanarImage> v;
  for (int j = 0; j < c.K; ++j) {
    PlanarImage img(Region::of_size(c.W, c.H), ChannelSet::all());
    for (int i = 0; i < c.W * c.H; ++i) {
      for (Channel ch : {Channel::R, Channel::G, Channel::B}) img.plane(ch)[i] = u(rng);
      for (Channel ch : {Channel::AlbedoR, Channel::AlbedoG, Channel::AlbedoB})
        img.plane(ch)[i] = 0.5f;
      img.plane(Channel::NZ)[i] = 1.0f;
      img.plane(Channel::Z)[i] = 2.0f + 0.01f * u(rng);
    }
    v.push_back(std::move(img));
  }
  c.edit(v);
  return v;
}

std::vector<PassView> views(const std::vector<PlanarImage>& imgs) {
  std::vector<Shift> shifts;
  for (size_t j = 0; j < imgs.size(); ++j)
    shifts.push_back(hammersley_shift(int(j), int(imgs.size())));
  return testutil::views_of(imgs, shifts);
}

// Filters every target pass (whole image, then 1-row and 5x5 tiles, on 1 and 2 threads) and checks
// the outputs are finite, their LDR in [0, 1], and all runs bit-identical.
void check(const Case& c) {
  const auto imgs = make_passes(c, 7);
  const auto v = views(imgs);
  const Region image = Region::of_size(c.W, c.H);
  auto run = [&](int tile_w, int tile_h, int threads, int target, bool noshift) {
    std::vector<float> out[3];
    for (auto& o : out) o.assign(size_t(c.W) * c.H, -7.0f);
    tbb::task_arena(threads).execute([&] {
      for (int y = 0; y < c.H; y += tile_h)
        for (int x = 0; x < c.W; x += tile_w) {
          TileOut t;
          t.region = Region{x, y, std::min(c.W, x + tile_w), std::min(c.H, y + tile_h)};
          t.stride = size_t(c.W);
          for (int ch = 0; ch < 3; ++ch) t.rgb[ch] = out[ch].data() + size_t(y) * c.W + x;
          if (noshift)
            noshift_tile(c.p, v, Features{}, image, t);
          else
            filter_tile(c.p, v, target, Features{}, image, t);
        }
    });
    return std::vector<std::vector<float>>{out[0], out[1], out[2]};
  };
  for (bool noshift : {false, true})
    for (int target : {0, c.K - 1}) {
      if (noshift && target) continue;
      const auto whole = run(c.W, c.H, 1, target, noshift);
      for (int ch = 0; ch < 3; ++ch)
        for (float x : whole[ch]) {
          ASSERT_TRUE(std::isfinite(x)) << c.name << (noshift ? " noshift" : "");
          const float l = to_ldr(x, c.p.exposure);
          ASSERT_TRUE(l >= 0.0f && l <= 1.0f) << c.name;
        }
      ASSERT_EQ(whole, run(c.W, 1, 2, target, noshift)) << c.name;
      ASSERT_EQ(whole, run(5, 5, 2, target, noshift)) << c.name;
    }
}

void scale_colour(std::vector<PlanarImage>& v, float s) {
  for (auto& img : v)
    for (Channel ch : {Channel::R, Channel::G, Channel::B})
      for (int i = 0; i < img.width() * img.height(); ++i) img.plane(ch)[i] *= s;
}

}  // namespace

TEST(FilterExtreme, OutputStaysFiniteInLdrRangeAndDeterministic) {
  std::vector<Case> cases;
  for (float s : {1e-30f, 1e30f}) {
    Case c;
    c.name = "radiance x" + std::to_string(s);
    c.edit = [s](auto& v) { scale_colour(v, s); };
    cases.push_back(c);
  }
  {
    Case c;
    c.name = "radiance 1e-30..1e30 mixed, negative values";
    c.edit = [](auto& v) {
      std::mt19937 rng(3);
      for (auto& img : v)
        for (int i = 0; i < img.width() * img.height(); ++i)
          img.plane(Channel::R)[i] =
              std::pow(10.0f, float(int(rng() % 61) - 30)) * (rng() % 3 ? 1.f : -1.f);
    };
    cases.push_back(c);
  }
  {
    Case c;
    c.name = "NaN and Inf samples, centres too";
    c.edit = [](auto& v) {
      std::mt19937 rng(4);
      for (auto& img : v)
        for (int i = 0; i < img.width() * img.height(); ++i) {
          const int r = int(rng() % 10);
          if (r == 0) img.plane(Channel::G)[i] = NAN;
          if (r == 1) img.plane(Channel::B)[i] = INFINITY;
          if (r == 2) img.plane(Channel::R)[i] = -INFINITY;
        }
    };
    cases.push_back(c);
  }
  {
    Case c;
    c.name = "depth 0, infinite and NaN; zero-length and NaN normals";
    c.edit = [](auto& v) {
      for (auto& img : v)
        for (int i = 0; i < img.width() * img.height(); ++i) {
          img.plane(Channel::Z)[i] = i % 3 == 0 ? 0.0f : (i % 3 == 1 ? INFINITY : NAN);
          img.plane(Channel::NX)[i] = img.plane(Channel::NY)[i] = img.plane(Channel::NZ)[i] = 0.0f;
          if (i % 7 == 0) img.plane(Channel::NY)[i] = NAN;
          if (i % 5 == 0) img.plane(Channel::AlbedoR)[i] = NAN;
        }
    };
    cases.push_back(c);
  }
  for (int r : {0, 1, 3, 16, 32}) {
    Case c;
    c.name = "radius " + std::to_string(r);
    c.p.radius = r;
    cases.push_back(c);
  }
  for (int k : {1, 2, 64, 256}) {
    Case c;
    c.name = "passes " + std::to_string(k);
    c.K = k;
    c.W = 5;
    c.H = 4;
    cases.push_back(c);
  }
  for (auto [w, h] : {std::pair{1, 1}, std::pair{1, 4096}, std::pair{4096, 1}}) {
    Case c;
    c.name = "image " + std::to_string(w) + "x" + std::to_string(h);
    c.W = w;
    c.H = h;
    c.K = 2;
    cases.push_back(c);
  }
  for (float k : {1e-12f, 1e12f}) {
    Case c;
    c.name = "kc ka " + std::to_string(k);
    c.p.kc = c.p.ka = c.p.ks = k;
    cases.push_back(c);
  }
  for (float s : {1e-6f, 1e6f}) {
    Case c;
    c.name = "sigma " + std::to_string(s);
    c.p.sigma = s;
    cases.push_back(c);
  }
  for (const auto& c : cases) check(c);
}

TEST(FilterExtreme, RunningAverageStaysExactOverTenThousandPasses) {
  std::mt19937 rng(11);
  std::uniform_real_distribution<float> u(0.f, 1.f);
  float hi = 0, lo = 0, plain = 0;
  long double exact = 0;
  for (int k = 1; k <= 10000; ++k) {
    const float x = u(rng) * (k % 2 ? 1.0f : 0.37f);
    exact += x;
    fold_mean2(hi, lo, x, k);
    plain = k == 1 ? x : fold_mean(plain, x, k);
  }
  const long double mean = exact / 10000;
  EXPECT_LT(std::abs((long double)hi + lo - mean), 1e-6L);
  EXPECT_LT(std::abs((long double)hi - mean), 1e-6L);
  std::printf("plain float running mean error after 10000 passes: %.3g\n",
              double(std::abs((long double)plain - mean)));
}
