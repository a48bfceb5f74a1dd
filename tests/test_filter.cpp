// The fast kernels against the plain reference implementations, and the filter's conventions.
#include <gtest/gtest.h>
#include <tbb/parallel_for.h>

#include <algorithm>
#include <atomic>
#include <bit>
#include <cmath>
#include <cstdint>
#include <functional>
#include <limits>
#include <map>
#include <random>

#include "core/alloc.h"
#include "core/error.h"
#include "core/image.h"
#include "filter/filter.h"
#include "filter/metrics.h"
#include "filter_test_util.h"
#include "kernel_common.h"

using namespace shiftstack;
using namespace shiftstack::filter;

namespace {
// The regions of a grid of ts x ts tiles over a W x H image (the last row and column clipped).
std::vector<Region> tile_grid(int W, int H, int ts) {
  std::vector<Region> tiles;
  for (int y = 0; y < H; y += ts)
    for (int x = 0; x < W; x += ts)
      tiles.push_back(Region{x, y, std::min(W, x + ts), std::min(H, y + ts)});
  return tiles;
}

// k random passes over a WxH image: two regions with different features, noisy colour.
std::vector<PlanarImage> random_passes(int k, int W, int H, unsigned seed, bool with_sky = true) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> u(0.0f, 1.0f);
  std::vector<PlanarImage> v;
  const int edge = W / 2 + int(seed % 3);
  for (int j = 0; j < k; ++j) {
    PlanarImage img(Region::of_size(W, H), ChannelSet::all());
    for (int y = 0; y < H; ++y)
      for (int x = 0; x < W; ++x) {
        const bool left = x < edge;
        const bool sky = with_sky && y < 2 && !left;
        const float base = left ? 0.3f : 0.7f;
        img.at(Channel::R, x, y) = base + 0.3f * (u(rng) - 0.5f);
        img.at(Channel::G, x, y) = base * 0.8f + 0.3f * (u(rng) - 0.5f);
        img.at(Channel::B, x, y) = base * 0.5f + 0.3f * (u(rng) - 0.5f);
        img.at(Channel::AlbedoR, x, y) = (left ? 0.5f : 0.52f) + 0.02f * u(rng);
        img.at(Channel::AlbedoG, x, y) = 0.4f + 0.02f * u(rng);
        img.at(Channel::AlbedoB, x, y) = 0.3f;
        img.at(Channel::NX, x, y) = left ? 0.0f : 0.05f * u(rng);
        img.at(Channel::NY, x, y) = 0.02f * u(rng);
        img.at(Channel::NZ, x, y) = 1.0f;
        img.at(Channel::Z, x, y) = sky ? INFINITY : (left ? 2.0f : 2.1f) + 0.05f * u(rng);
      }
    v.push_back(std::move(img));
  }
  return v;
}

std::vector<Shift> random_shifts(int k, unsigned seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> u(-0.5f, 0.5f);
  std::vector<Shift> s;
  for (int j = 0; j < k; ++j) s.push_back({u(rng), u(rng)});
  return s;
}

using testutil::views_of;

struct Out {
  std::vector<float> p[3];
  TileOut tile;
  Out(Region r) {
    tile.region = r;
    tile.stride = size_t(r.width());
    for (int c = 0; c < 3; ++c) {
      p[c].assign(size_t(r.area()), -1.0f);
      tile.rgb[c] = p[c].data();
    }
  }
};

// K grey passes of colour and depth, sample(j, x, y) -> {colour, depth}, called pass by pass,
// row by row (so a sample that draws from a generator draws in that order).
template <class Sample>
std::vector<PlanarImage> grey_depth_passes(int K, Region image, Sample sample) {
  std::vector<PlanarImage> imgs;
  for (int j = 0; j < K; ++j) {
    PlanarImage img(image, ChannelSet::of_groups({ChannelGroup::Color, ChannelGroup::Depth}));
    for (int y = image.y0; y < image.y1; ++y)
      for (int x = image.x0; x < image.x1; ++x) {
        const auto [v, z] = sample(j, x, y);
        for (Channel c : {Channel::R, Channel::G, Channel::B}) img.at(c, x, y) = v;
        img.at(Channel::Z, x, y) = z;
      }
    imgs.push_back(std::move(img));
  }
  return imgs;
}

float max_diff(const Out& a, const Out& b) {
  float m = 0;
  for (int c = 0; c < 3; ++c)
    for (size_t i = 0; i < a.p[c].size(); ++i) m = std::max(m, std::abs(a.p[c][i] - b.p[c][i]));
  return m;
}

}  // namespace

// The fast kernel against the reference on random passes, every feature set, radii 0, 1, 3, both
// spatial terms, first and last target; `shifts(K, seed)` gives the passes' shifts.
template <class ShiftsOf>
void expect_kernel_matches_reference(int W, int H, ShiftsOf shifts) {
  for (unsigned seed = 1; seed <= 4; ++seed)
    for (int radius : {0, 1, 3}) {
      const int K = 1 + int(seed);
      auto imgs = random_passes(K, W, H, seed);
      auto views = views_of(imgs, shifts(K, seed));
      FilterParams p;
      p.radius = radius;
      p.spatial = seed % 2 ? Spatial::Linear : Spatial::Gauss;
      p.exposure = seed == 3 ? 2.0f : 1.0f;
      for (int fm = 0; fm < 8; ++fm) {
        const Features f{bool(fm & 4), bool(fm & 2), bool(fm & 1)};
        for (int target : {0, K - 1}) {
          const Region image = Region::of_size(W, H);
          Out fast(image), ref(image);
          filter_tile(p, views, target, f, image, fast.tile);
          filter_tile_reference(p, views, target, f, image, ref.tile);
          EXPECT_LE(max_diff(fast, ref), 1e-5f)
              << "seed " << seed << " r " << radius << " features " << fm << " target " << target;
        }
      }
    }
}

TEST(FilterKernel, MatchesReferenceOnRandomInputsForEveryFeatureSet) {
  expect_kernel_matches_reference(23, 17,
                                  [](int K, unsigned seed) { return random_shifts(K, seed * 7); });
}

TEST(FilterKernel, PerPixelSobolShiftsMatchReference) {
  // The spatial term with a shift per pass and pixel: centre and neighbour each at their own.
  expect_kernel_matches_reference(
      21, 13, [](int K, unsigned seed) { return testutil::sobol_shifts(K, seed * 11); });
}

TEST(FilterKernel, PerPixelShiftsChangeTheResult) {
  // Same pixels, Sobol shifts against Hammersley shifts: the spatial weights differ per pixel, so
  // the outputs must differ (a kernel that ignored the per-pixel shifts would not notice).
  const int W = 16, H = 12, K = 4;
  auto imgs = random_passes(K, W, H, 5);
  std::vector<Shift> ham;
  for (int j = 0; j < K; ++j) ham.push_back(hammersley_shift(j, K));
  FilterParams p;
  p.radius = 2;
  p.kc = 1e6f;  // the spatial term decides
  const Region image = Region::of_size(W, H);
  Out a(image), b(image);
  filter_tile(p, views_of(imgs, ham), 1, Features{false, false, false}, image, a.tile);
  filter_tile(p, views_of(imgs, testutil::sobol_shifts(K, 3)), 1, Features{false, false, false},
              image, b.tile);
  EXPECT_GT(max_diff(a, b), 1e-3f);
}

TEST(FilterKernel, NoShiftMatchesReference) {
  const int W = 19, H = 15;
  for (unsigned seed = 1; seed <= 3; ++seed) {
    const int K = 2 + int(seed);
    auto imgs = random_passes(K, W, H, seed);
    auto views = views_of(imgs, std::vector<Shift>(K));
    FilterParams p;
    p.radius = int(seed);
    for (int fm = 0; fm < 8; ++fm) {
      const Features f{bool(fm & 4), bool(fm & 2), bool(fm & 1)};
      const Region image = Region::of_size(W, H);
      Out fast(image), ref(image);
      noshift_tile(p, views, f, image, fast.tile);
      noshift_tile_reference(p, views, f, image, ref.tile);
      EXPECT_LE(max_diff(fast, ref), 1e-5f) << "seed " << seed << " features " << fm;
    }
  }
}

TEST(FilterKernel, TilingDoesNotChangeABit) {
  // Constant shifts, and per-pixel Sobol shifts (derived per tile from seed and index: tiles
  // must not see different ones).
  const int W = 40, H = 31, K = 4;
  auto imgs = random_passes(K, W, H, 9);
  std::vector<PassShift> constant;
  for (Shift s : random_shifts(K, 3)) constant.push_back(s);
  for (const auto& shifts : {constant, testutil::sobol_shifts(K, 77)}) {
    auto views = views_of(imgs, shifts);
    FilterParams p;
    p.radius = 3;
    const Region image = Region::of_size(W, H);
    Out whole(image);
    filter_tile(p, views, 2, Features{}, image, whole.tile);
    for (int ts : {1, 5, 16}) {
      Out tiled(image);
      const std::vector<Region> tiles = tile_grid(W, H, ts);
      tbb::parallel_for(size_t(0), tiles.size(), [&](size_t t) {
        TileOut o = tiled.tile;
        o.region = tiles[t];
        for (int c = 0; c < 3; ++c) o.rgb[c] = tiled.p[c].data() + tiles[t].y0 * W + tiles[t].x0;
        filter_tile(p, views, 2, Features{}, image, o);
      });
      for (int c = 0; c < 3; ++c)
        ASSERT_EQ(whole.p[c], tiled.p[c])
            << "tile size " << ts << " per pixel " << shifts[0].per_pixel;
    }
  }
}

TEST(FilterKernel, ConstantTermsAndConstantColourAreLeftOutExactly) {
  // Left of x = 16 the albedo and normals are one value in every pass, and above y = 8 so is the
  // colour (sky). 8x8 tiles whose window lies there leave those terms out (or every weight);
  // one whole-image tile cannot; both give the same bits.
  const int W = 40, H = 24, K = 3;
  auto imgs = random_passes(K, W, H, 6, false);
  for (auto& img : imgs)
    for (int y = 0; y < H; ++y)
      for (int x = 0; x < 16; ++x) {
        img.at(Channel::AlbedoR, x, y) = 0.5f;
        img.at(Channel::AlbedoG, x, y) = 0.4f;
        img.at(Channel::AlbedoB, x, y) = 0.3f;
        img.at(Channel::NX, x, y) = 0.0f;
        img.at(Channel::NY, x, y) = 0.0f;
        img.at(Channel::NZ, x, y) = 1.0f;
        if (y < 8) {
          img.at(Channel::R, x, y) = 0.9f;
          img.at(Channel::G, x, y) = 0.8f;
          img.at(Channel::B, x, y) = 1.1f;
          img.at(Channel::Z, x, y) = 1e30f;
        }
      }
  for (const auto& shifts :
       {std::vector<PassShift>{Shift{0.1f, -0.3f}, Shift{}, Shift{-0.4f, 0.2f}},
        testutil::sobol_shifts(K, 5)}) {
    auto views = views_of(imgs, shifts);
    FilterParams p;
    p.radius = 2;
    const Region image = Region::of_size(W, H);
    Out whole(image), tiled(image);
    const TileWork all = filter_tile(p, views, 1, Features{}, image, whole.tile);
    EXPECT_TRUE(all.terms.albedo && all.terms.normal && all.terms.depth);
    EXPECT_FALSE(all.constant_colour);
    int dropped = 0, constant = 0;
    for (int y = 0; y < H; y += 8)
      for (int x = 0; x < W; x += 8) {
        const Region t{x, y, std::min(W, x + 8), std::min(H, y + 8)};
        TileOut o = tiled.tile;
        o.region = t;
        for (int c = 0; c < 3; ++c) o.rgb[c] = tiled.p[c].data() + t.y0 * W + t.x0;
        const TileWork w = filter_tile(p, views, 1, Features{}, image, o);
        dropped += !w.terms.albedo + !w.terms.normal;
        constant += w.constant_colour;
        if (x == 0 && y == 8) {
          EXPECT_TRUE(!w.terms.albedo && !w.terms.normal && w.terms.depth);
        }
      }
    EXPECT_EQ(constant, 0);     // the window of tile (0,0) reaches y = 10: not constant
    EXPECT_EQ(dropped, 2 * 3);  // column x = 0 of tiles (x = 8 reaches x = 18)
    for (int c = 0; c < 3; ++c) ASSERT_EQ(whole.p[c], tiled.p[c]) << c;
    // A window inside the sky: no weight at all, the pass's own colour.
    Out sky(Region{0, 0, 8, 4});
    TileOut so = sky.tile;
    const TileWork w = filter_tile(p, views, 1, Features{}, image, so);
    EXPECT_TRUE(w.constant_colour);
    EXPECT_EQ(sky.p[0][0], 0.9f);
    for (int c = 0; c < 3; ++c)
      for (int y = 0; y < 4; ++y)
        for (int x = 0; x < 8; ++x) ASSERT_EQ(sky.p[c][y * 8 + x], whole.p[c][y * W + x]);
  }
}

TEST(FilterKernel, CentreTapAloneReturnsThePixel) {
  // Radius 0 and one pass: the only tap is the centre, weight 1.
  auto imgs = random_passes(1, 8, 8, 2);
  auto views = views_of(imgs, std::vector<Shift>{{0.3f, -0.2f}});
  FilterParams p;
  p.radius = 0;
  Out o(Region::of_size(8, 8));
  filter_tile(p, views, 0, Features{}, Region::of_size(8, 8), o.tile);
  for (int i = 0; i < 64; ++i) EXPECT_EQ(o.p[0][i], imgs[0].plane(Channel::R)[i]);
}

TEST(FilterKernel, ShiftSignFollowsSamplePositions) {
  // Pass 0 unshifted is black; pass 1, shifted by +0.9 px in x (x right), has one bright column c.
  // Pass 1's sample of column c sits at c + 0.9, next to pixel c + 1 of pass 0 (distance 0.1) and
  // far from pixel c - 1 (distance 1.9): so F_0(c + 1) must take much more of it than F_0(c - 1).
  // The same holds in y (y down).
  for (int axis = 0; axis < 2; ++axis) {
    const int W = 9, H = 9, c = 4;
    std::vector<PlanarImage> imgs;
    for (int j = 0; j < 2; ++j) {
      PlanarImage img(Region::of_size(W, H), ChannelSet::of_groups({ChannelGroup::Color}));
      if (j == 1)
        for (int i = 0; i < W; ++i) {
          const int x = axis == 0 ? c : i, y = axis == 0 ? i : c;
          img.at(Channel::R, x, y) = img.at(Channel::G, x, y) = img.at(Channel::B, x, y) = 1.0f;
        }
      imgs.push_back(std::move(img));
    }
    for (float sign : {1.0f, -1.0f}) {
      const Shift s1 = axis == 0 ? Shift{0.9f * sign, 0.0f} : Shift{0.0f, 0.9f * sign};
      auto views = views_of(imgs, std::vector<Shift>{Shift{}, s1});
      FilterParams p;
      p.radius = 1;
      p.kc = 1e6f;  // colour nearly ignored: the spatial term decides
      Out o(Region::of_size(W, H));
      filter_tile(p, views, 0, Features{false, false, false}, Region::of_size(W, H), o.tile);
      const auto at = [&](int k) { return axis == 0 ? o.p[0][4 * W + k] : o.p[0][k * W + 4]; };
      const float near = sign > 0 ? at(c + 1) : at(c - 1), far = sign > 0 ? at(c - 1) : at(c + 1);
      EXPECT_GT(near, 3.0f * far) << "axis " << axis << " sign " << sign;
    }
  }
}

TEST(FilterKernel, SkyMatchesOnlySkyAndDepthIsScaleFree) {
  // Depth compared relatively: the same scene at scale 1e-3 and 1e4 filters identically.
  const int W = 16, H = 12, K = 3;
  auto a = random_passes(K, W, H, 5);
  auto b = a;
  for (auto& img : b)
    for (int i = 0; i < W * H; ++i) img.plane(Channel::Z)[i] *= 1e4f;
  auto c = a;
  for (auto& img : c)
    for (int i = 0; i < W * H; ++i) img.plane(Channel::Z)[i] *= 1e-3f;
  const auto sh = random_shifts(K, 4);
  FilterParams p;
  const Region image = Region::of_size(W, H);
  Out oa(image), ob(image), oc(image);
  filter_tile(p, views_of(a, sh), 1, Features{}, image, oa.tile);
  filter_tile(p, views_of(b, sh), 1, Features{}, image, ob.tile);
  filter_tile(p, views_of(c, sh), 1, Features{}, image, oc.tile);
  EXPECT_LE(max_diff(oa, ob), 1e-5f);
  EXPECT_LE(max_diff(oa, oc), 1e-5f);
  // A sky pixel (depth +inf) only averages sky: with sky colour 5 and surfaces < 1, it stays 5.
  auto d = a;
  for (auto& img : d)
    for (int y = 0; y < 2; ++y)
      for (int x = 0; x < W; ++x)
        if (std::isinf(img.at(Channel::Z, x, y)))
          img.at(Channel::R, x, y) = img.at(Channel::G, x, y) = img.at(Channel::B, x, y) = 5.0f;
  Out od(image);
  filter_tile(p, views_of(d, sh), 0, Features{}, image, od.tile);
  for (int x = 0; x < W; ++x)
    if (std::isinf(d[0].at(Channel::Z, x, 0))) {
      EXPECT_FLOAT_EQ(od.p[0][x], 5.0f) << x;
    }
}

// ---- adaptive weights --------------------------------------------------------------------------

namespace {
// K colour-only passes whose R, G and B are all value(j, x, y).
template <class F>
std::vector<PlanarImage> grey_passes(int K, int W, int H, F value) {
  std::vector<PlanarImage> imgs;
  for (int j = 0; j < K; ++j) {
    PlanarImage img(Region::of_size(W, H), ChannelSet::of_groups({ChannelGroup::Color}));
    for (int y = 0; y < H; ++y)
      for (int x = 0; x < W; ++x) {
        const float v = value(j, x, y);
        for (Channel c : {Channel::R, Channel::G, Channel::B}) img.at(c, x, y) = v;
      }
    imgs.push_back(std::move(img));
  }
  return imgs;
}

// Random passes with a few non-finite samples and a firefly.
std::vector<PlanarImage> hostile_passes(int K, int W, int H, unsigned seed) {
  auto imgs = random_passes(K, W, H, seed);
  std::mt19937 rng(seed + 100);
  for (int j = 0; j < K; ++j) {
    imgs[j].at(Channel::R, int(rng() % W), int(rng() % H)) = NAN;
    imgs[j].at(Channel::G, int(rng() % W), int(rng() % H)) = INFINITY;
  }
  imgs[0].at(Channel::R, W / 3, H / 2) = 500.0f;  // one pass's outlier
  return imgs;
}
float max_rel_diff(const Out& a, const Out& b) {
  float m = 0;
  for (int c = 0; c < 3; ++c)
    for (size_t i = 0; i < a.p[c].size(); ++i)
      m = std::max(m, std::abs(a.p[c][i] - b.p[c][i]) / std::max(1.0f, std::abs(b.p[c][i])));
  return m;
}
}  // namespace

TEST(AdaptiveKernel, MatchesReferenceForEveryFeatureSetPatchAndShift) {
  const int W = 21, H = 15;
  for (unsigned seed = 1; seed <= 4; ++seed)
    for (int radius : {0, 1, 3})
      for (int patch : {0, 1, 2}) {
        const int K = 1 + int(seed);
        auto imgs = hostile_passes(K, W, H, seed);
        std::vector<PassShift> shifts;
        for (Shift s : random_shifts(K, seed * 7)) shifts.push_back(s);
        if (seed % 2 == 0) shifts = testutil::sobol_shifts(K, seed * 11);
        auto views = views_of(imgs, shifts);
        FilterParams p;
        p.radius = radius;
        p.patch = patch;
        p.spatial = seed % 2 ? Spatial::Linear : Spatial::Gauss;
        p.k_var = seed == 3 ? 0.0f : 1.0f;
        p.resample = radius == 1 && patch == 1 ? 0.0f : 0.35f * float(seed);  // 0: A alone
        // brighter passes, so that the passes' estimates straddle the clamp (the median cap's
        // case); the cap at 1 for one seed
        p.exposure = seed % 2 ? 1.0f : 1.6f;
        p.fold_cap = seed == 3 ? FoldCap::One : FoldCap::Median;
        // the wide window: off, or (two feature sets of the even seeds: its reference is slow)
        // at two more than the radius from a noise level that these passes (about 0.2 / K)
        // reach in part
        p.plane = seed == 1 ? 0.5f : 3.0f;  // the plane fit's factor: two strengths
        p.wide_noise = 0.08f;
        p.wide_k_var = seed == 2 ? 0.7f : 0.0f;  // its own noise weight: on for one seed
        for (int fm = 0; fm < 8; ++fm) {
          p.wide_radius = seed % 2 == 0 && fm % 7 == 0 ? radius + 2 : 0;
          const Features f{bool(fm & 4), bool(fm & 2), bool(fm & 1)};
          const Region image = Region::of_size(W, H);
          // B as a weighted mean (order 0) and as a weighted plane (order 1; the features only
          // change candidate A, so two of their sets suffice)
          for (int order = 0; order <= (p.resample > 0.0f && fm % 7 == 0 ? 2 : 0); ++order) {
            p.resample_order = order;
            Out fast(image), ref(image);
            adaptive_tile(p, views, f, image, fast.tile);
            adaptive_tile_reference(p, views, f, image, ref.tile);
            EXPECT_LE(max_rel_diff(fast, ref), 2e-4f)
                << "seed " << seed << " r " << radius << " patch " << patch << " features " << fm
                << " order " << order;
            for (int c = 0; c < 3; ++c)
              for (float v : fast.p[c]) ASSERT_TRUE(std::isfinite(v));
          }
        }
      }
}

// Passes of a curved diffuse surface (FilterParams::normal_slopes): normals of a sphere seen from
// the front (no noise: first hits), shading that follows them, noisy colour; diffuse 1 but in a
// band of columns (glass) and on one pixel of a pass. `truth` (optional) gets the noiseless
// colour.
std::vector<PlanarImage> curved_passes(int K, int W, int H, unsigned seed,
                                       std::vector<float>* truth = nullptr) {
  std::mt19937 rng(seed);
  std::normal_distribution<float> noise(0.0f, 0.12f);
  std::vector<PlanarImage> v;
  if (truth) truth->assign(size_t(W) * H, 0.0f);
  for (int j = 0; j < K; ++j) {
    PlanarImage img(Region::of_size(W, H), ChannelSet::all());
    for (int y = 0; y < H; ++y)
      for (int x = 0; x < W; ++x) {
        const float nx = 0.9f * (x - 0.5f * W) / W, ny = 0.9f * (y - 0.5f * H) / H;
        const float nz = std::sqrt(1.0f - nx * nx - ny * ny);
        const float shade = 0.2f + 0.6f * std::max(0.0f, 0.5f * nx + 0.3f * ny + 0.8f * nz);
        if (truth) (*truth)[size_t(y) * W + x] = shade;
        for (Channel c : {Channel::R, Channel::G, Channel::B}) img.at(c, x, y) = shade + noise(rng);
        img.at(Channel::NX, x, y) = nx;
        img.at(Channel::NY, x, y) = ny;
        img.at(Channel::NZ, x, y) = nz;
        img.at(Channel::Z, x, y) = 3.0f - nz;
        for (Channel c : {Channel::AlbedoR, Channel::AlbedoG, Channel::AlbedoB})
          img.at(c, x, y) = 0.7f;
        const bool glass = x >= W - 6 && x < W - 3;
        img.at(Channel::Diffuse, x, y) = glass ? 0.0f : (j == 1 && x == 5 && y == 4 ? 0.75f : 1.0f);
      }
    v.push_back(std::move(img));
  }
  return v;
}

// The normals' slopes: the fast kernel against the reference, where they are gated in and out;
// a pixel whose diffuse channel is under 1 in some pass, and passes without the channel, as
// without the slopes, bit for bit; and on the curved surface they let the window follow it
// (lower error against the noiseless shading than the plain term gives).
TEST(AdaptiveKernel, NormalSlopesMatchReferenceAndFollowCurvedSurfaces) {
  const int W = 23, H = 17;
  const Region image = Region::of_size(W, H);
  for (unsigned seed = 1; seed <= 3; ++seed)
    for (int radius : {1, 3}) {
      const int patch = int(seed + unsigned(radius)) % 2;
      const int K = 2 + int(seed);
      auto imgs = curved_passes(K, W, H, seed);
      std::vector<PassShift> shifts;
      for (Shift s : random_shifts(K, seed * 5)) shifts.push_back(s);
      if (seed == 2) shifts = testutil::sobol_shifts(K, seed * 13);
      if (seed == 3)
        for (int j = 0; j < K; ++j) shifts[j] = pass_shift(ShiftScheme::Strata, j, K, 0);
      const auto views = views_of(imgs, shifts);
      FilterParams p;
      p.radius = radius;
      p.patch = patch;
      p.resample = seed == 1 ? 0.0f : 0.35f;
      for (int fm : {7, 2, 3}) {  // all features; normals alone; normals and depth
        const Features f{bool(fm & 4), bool(fm & 2), bool(fm & 1)};
        p.normal_slopes = true;
        Out fast(image), ref(image), plain(image);
        adaptive_tile(p, views, f, image, fast.tile);
        adaptive_tile_reference(p, views, f, image, ref.tile);
        EXPECT_LE(max_rel_diff(fast, ref), 2e-4f)
            << "seed " << seed << " r " << radius << " patch " << patch << " features " << fm;
        p.normal_slopes = false;
        adaptive_tile(p, views, f, image, plain.tile);
        // the slopes change the sphere's pixels, not those whose diffuse channel is under 1
        float changed = 0.0f;
        for (int y = 0; y < H; ++y)
          for (int x = 0; x < W; ++x)
            for (int c = 0; c < 3; ++c) {
              const size_t i = size_t(y) * W + x;
              if (x >= W - 6 && x < W - 3) {
                // (the weights at a gated-out centre are the plain ones: with radius 1 and no
                // candidate B nothing else reaches it)
                if (radius == 1 && p.resample == 0.0f) {
                  EXPECT_EQ(fast.p[c][i], plain.p[c][i]) << x << " " << y;
                }
              } else {
                changed = std::max(changed, std::abs(fast.p[c][i] - plain.p[c][i]));
              }
            }
        EXPECT_GT(changed, 1e-3f) << "seed " << seed << " r " << radius << " features " << fm;
      }
      // gated out everywhere (diffuse under 1 in one pass), or no diffuse channel: the plain
      // term, bit for bit
      auto dark = imgs;
      for (int y = 0; y < H; ++y)
        for (int x = 0; x < W; ++x) dark[0].at(Channel::Diffuse, x, y) = 0.999f;
      std::vector<PlanarImage> none;
      ChannelSet no_diffuse = ChannelSet::all();
      no_diffuse.remove(ChannelGroup::Diffuse);
      for (const auto& img : imgs) {
        PlanarImage c(image, no_diffuse);
        for (Channel ch : no_diffuse.list()) std::copy_n(img.plane(ch), size_t(W) * H, c.plane(ch));
        none.push_back(std::move(c));
      }
      const Features all{true, true, true};
      p.normal_slopes = false;
      Out plain(image);
      adaptive_tile(p, views, all, image, plain.tile);
      p.normal_slopes = true;
      for (const auto* set : {&dark, &none}) {
        Out a(image), b(image);
        adaptive_tile(p, views_of(*set, shifts), all, image, a.tile);
        adaptive_tile_reference(p, views_of(*set, shifts), all, image, b.tile);
        for (int c = 0; c < 3; ++c) {
          EXPECT_EQ(a.p[c], plain.p[c]) << "seed " << seed << " r " << radius;
          EXPECT_LE(max_rel_diff(b, plain), 2e-4f);
        }
      }
    }
  // What the slopes are for: 8 passes of the sphere, radius 5 (the default), against the
  // noiseless shading; the glass band left out of the error
  std::vector<float> truth;
  const int W2 = 48, H2 = 40;
  const Region im2 = Region::of_size(W2, H2);
  auto imgs = curved_passes(8, W2, H2, 7, &truth);
  const auto views = views_of(imgs, std::vector<Shift>(8));
  double err[2] = {0, 0};
  for (int on = 0; on < 2; ++on) {
    FilterParams p;
    p.normal_slopes = on;
    Out o(im2);
    adaptive_tile(p, views, Features{true, true, true}, im2, o.tile);
    for (int y = 0; y < H2; ++y)
      for (int x = 0; x < W2; ++x)
        if (x < W2 - 12)
          err[on] +=
              std::pow(o.p[1][size_t(y) * W2 + x] - std::min(1.0f, truth[size_t(y) * W2 + x]), 2);
  }
  EXPECT_LT(err[1], 0.85 * err[0]) << err[0] << " " << err[1];  // (0.78 when written)
}

TEST(AdaptiveKernel, TilingAndShortcutsDoNotChangeABit) {
  const int W = 40, H = 31, K = 4;
  auto imgs = hostile_passes(K, W, H, 9);
  for (auto& img : imgs)  // a sky band of one colour and a taller region of constant albedo
    for (int y = 0; y < 20; ++y)
      for (int x = 0; x < W; ++x) {
        if (y < 9) {
          img.at(Channel::R, x, y) = 0.9f;
          img.at(Channel::G, x, y) = 0.8f;
          img.at(Channel::B, x, y) = 1.1f;
        }
        img.at(Channel::AlbedoR, x, y) = img.at(Channel::AlbedoG, x, y) = 0.5f;
        img.at(Channel::AlbedoB, x, y) = 0.3f;
      }
  std::vector<PassShift> constant, cells;
  for (Shift s : random_shifts(K, 3)) constant.push_back(s);
  for (int j = 0; j < K; ++j) cells.push_back(pass_shift(ShiftScheme::Strata, j, K, 0));
  // (unshifted and strata passes: the selection's blocks too)
  for (const auto& shifts :
       {constant, testutil::sobol_shifts(K, 77), std::vector<PassShift>(K), cells})
    for (int order : {0, 1, 2}) {
      auto views = views_of(imgs, shifts);
      FilterParams p;
      p.resample_order = order;
      p.shortcuts = false;
      const Region image = Region::of_size(W, H);
      Out whole(image);
      adaptive_tile(p, views, Features{}, image, whole.tile);
      p.shortcuts = true;
      for (int ts : {1, 5, 16}) {
        Out tiled(image);
        const std::vector<Region> tiles = tile_grid(W, H, ts);
        std::atomic<int> constant_tiles{0}, albedo_left_out{0};
        tbb::parallel_for(size_t(0), tiles.size(), [&](size_t t) {
          TileOut o = tiled.tile;
          o.region = tiles[t];
          for (int c = 0; c < 3; ++c) o.rgb[c] = tiled.p[c].data() + tiles[t].y0 * W + tiles[t].x0;
          const TileWork w = adaptive_tile(p, views, Features{}, image, o);
          constant_tiles += w.constant_colour;
          albedo_left_out += !w.terms.albedo;
        });
        // (with the selection, unshifted and strata passes, a tile's work is its blocks')
        if (ts == 1 && shifts.front().cell < 0 && !(shifts.front() == shifts.back())) {
          EXPECT_GT(constant_tiles.load(), 0);
          EXPECT_GT(albedo_left_out.load(), constant_tiles.load());
        }
        for (int c = 0; c < 3; ++c)
          ASSERT_EQ(whole.p[c], tiled.p[c])
              << "tile size " << ts << " per pixel " << shifts[0].per_pixel << " order " << order;
      }
    }
}

// The range compression's log1p (kernel_common.h) against the double formula, over every 997th
// finite non-negative float and the special values.
TEST(AdaptiveKernel, Log1pIsWithinTwoTenthsOfAMillionthOfTheDoubleFormula) {
  double worst = 0.0;
  for (uint64_t b = 0; b < 0x7f800000u; b += 997) {
    const float x = std::bit_cast<float>(uint32_t(b));
    const double ref = std::log1p(double(x)), got = detail::log1p_pos(x);
    worst = std::max(worst, ref > 0.0 ? std::abs(got - ref) / ref : std::abs(got - ref));
  }
  EXPECT_LT(worst, 2e-7);
  EXPECT_EQ(detail::log1p_pos(0.0f), 0.0f);
  EXPECT_EQ(detail::log1p_pos(1e-30f), 1e-30f);
  EXPECT_EQ(detail::log1p_pos(std::numeric_limits<float>::infinity()),
            std::numeric_limits<float>::infinity());
  EXPECT_TRUE(std::isnan(detail::log1p_pos(std::nanf(""))));
  EXPECT_NEAR(detail::log1p_pos(std::numeric_limits<float>::max()), 88.7228391, 1e-5);
}

// The kernels' Scratch planes are not zero-filled (kernel_common.h): every value they read must
// have been written first. With the CLI's allocator settings, 6 MB of NaN freed onto this thread's
// heap before every call is what its scratch is carved from; each tiling must still give the bits
// of one call over the whole image.
TEST(AdaptiveKernel, UnfilledScratchIsWrittenBeforeItIsRead) {
  const int W = 37, H = 29, K = 4;
  const auto imgs = hostile_passes(K, W, H, 21);
  auto poison_heap = [] {
    std::vector<std::vector<float>> junk;
    for (int i = 0; i < 6; ++i) junk.emplace_back(size_t(1) << 18, std::nanf(""));
  };
  shiftstack::tune_allocator();
  std::vector<PassShift> constant;
  for (Shift s : random_shifts(K, 4)) constant.push_back(s);
  const Region image = Region::of_size(W, H);
  for (const auto& shifts : {constant, testutil::sobol_shifts(K, 5)})
    for (int order : {0, 2}) {
      auto views = views_of(imgs, shifts);
      FilterParams p;
      p.resample_order = order;
      Out fresh(image);
      adaptive_tile(p, views, Features{}, image, fresh.tile);
      for (int ts : {4, 13, 64}) {
        Out poisoned(image);
        for (const Region& r : tile_grid(W, H, ts)) {  // on this thread: its heap was poisoned
          TileOut o = poisoned.tile;
          o.region = r;
          for (int c = 0; c < 3; ++c) o.rgb[c] = poisoned.p[c].data() + r.y0 * W + r.x0;
          poison_heap();
          adaptive_tile(p, views, Features{}, image, o);
        }
        for (int c = 0; c < 3; ++c)
          ASSERT_EQ(fresh.p[c], poisoned.p[c])
              << "tile size " << ts << " per pixel " << shifts[0].per_pixel << " order " << order;
      }
    }
}

TEST(AdaptiveKernel, WideWindowTakesOverOnlyWhereThePassesAreVeryNoisyAndKeepsEveryBit) {
  // One grey (0.3) under heavy noise on the left (sd 0.3, clamped at 0: the noise level about 1)
  // and light noise on the right (sd 0.01: about 1e-3). The wide window must lower the left's error
  // and leave the right as it was, bit for bit, whatever the tiling.
  const int W = 48, H = 24, K = 4;
  std::mt19937 rng(11);
  std::normal_distribution<float> heavy(0.0f, 0.3f), light(0.0f, 0.01f);
  auto imgs = grey_passes(K, W, H, [&](int, int x, int) {
    return std::max(0.0f, 0.3f + (x < W / 2 ? heavy(rng) : light(rng)));
  });
  std::vector<PassShift> shifts;
  for (Shift s : random_shifts(K, 5)) shifts.push_back(s);
  auto views = views_of(imgs, shifts);
  const Region image = Region::of_size(W, H);
  FilterParams p;
  p.wide_noise = 0.2f;  // the mechanism, at a level these passes clearly pass on one side only
  std::vector<float> level(size_t(W) * H);
  noise_level(views, p.exposure, image, image, level.data());
  EXPECT_GT(level[size_t(H / 2) * W + 4], p.wide_noise);
  EXPECT_LT(level[size_t(H / 2) * W + W - 4], 0.1f * p.wide_noise);
  Out on(image), off(image);
  adaptive_tile(p, views, Features{false, false, false}, image, on.tile);
  FilterParams p0 = p;
  p0.wide_radius = 0;
  adaptive_tile(p0, views, Features{false, false, false}, image, off.tile);
  // the left's true value: the mean of max(0, 0.3 + 0.3 Z), Z standard normal (0.3250)
  const double m = 0.3 * 0.5 * std::erfc(-1.0 / std::sqrt(2.0)) +
                   0.3 * std::exp(-0.5) / std::sqrt(2.0 * 3.14159265358979);
  double err_on = 0, err_off = 0;
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x) {
      const size_t i = size_t(y) * W + x;
      if (x < W / 2 - 3) {
        err_on += (on.p[1][i] - m) * (on.p[1][i] - m);
        err_off += (off.p[1][i] - m) * (off.p[1][i] - m);
      } else if (x > W / 2 + FilterParams::kNoiseRadius) {  // beyond the noise level's reach
        for (int c = 0; c < 3; ++c) ASSERT_EQ(on.p[c][i], off.p[c][i]) << x << " " << y;
      }
    }
  EXPECT_LT(err_on, 0.75 * err_off);
  // the same bits in tiles of 5 and 16 pixels
  for (int ts : {5, 16}) {
    Out tiled(image);
    for (const Region& r : tile_grid(W, H, ts)) {
      TileOut o = tiled.tile;
      o.region = r;
      for (int c = 0; c < 3; ++c) o.rgb[c] = tiled.p[c].data() + r.y0 * W + r.x0;
      adaptive_tile(p, views, Features{false, false, false}, image, o);
    }
    for (int c = 0; c < 3; ++c) ASSERT_EQ(on.p[c], tiled.p[c]) << "tile size " << ts;
  }
}

TEST(AdaptiveKernel, TheWideWindowDoesNotDarkenMonteCarloNoise) {
  // A grey of 0.3 rendered with Monte Carlo's kind of noise: each pass's sample 0.3 times an
  // exponential variate, so bright samples have the large variances. Over 4 passes that noisy the
  // wide window takes every pixel; weighing its neighbours by their own variance (k_var) there
  // would take the bright ones out and the output would come out dark. The wide window leaves
  // that weight out (wide_k_var 0): the mean stays near 0.3.
  const int W = 64, H = 40, K = 4;
  std::mt19937 rng(5);
  std::exponential_distribution<float> ex(1.0f);
  auto imgs = grey_passes(K, W, H, [&](int, int, int) { return 0.3f * ex(rng); });
  std::vector<PassShift> shifts;
  for (Shift s : random_shifts(K, 3)) shifts.push_back(s);
  auto views = views_of(imgs, shifts);
  const Region image = Region::of_size(W, H);
  FilterParams p;
  p.wide_noise = 0.2f;
  std::vector<float> level(size_t(W) * H);
  noise_level(views, p.exposure, image, image, level.data());
  for (float l : level) ASSERT_GT(l, p.wide_noise);  // the wide window everywhere
  auto mean_and_err = [&](float wide_k_var, double* err) {
    FilterParams q = p;
    q.wide_k_var = wide_k_var;
    Out out(image);
    adaptive_tile(q, views, Features{false, false, false}, image, out.tile);
    double sum = 0, e = 0;
    int n = 0;
    for (int y = 8; y < H - 8; ++y)
      for (int x = 8; x < W - 8; ++x, ++n) {
        const double v = out.p[1][size_t(y) * W + x];
        sum += v;
        e += (v - 0.3) * (v - 0.3);
      }
    *err = e / n;
    return sum / n;
  };
  double err0 = 0, err_kv = 0;
  const double m0 = mean_and_err(0.0f, &err0), m_kv = mean_and_err(p.k_var, &err_kv);
  EXPECT_EQ(p.wide_k_var, 0.0f);  // the default
  EXPECT_LT(m_kv, 0.3 - 0.02) << "the noise weight darkens it (the test's premise)";
  EXPECT_LT(std::abs(m0 - 0.3), 0.4 * std::abs(m_kv - 0.3)) << m0 << " " << m_kv;
  EXPECT_LT(err0, err_kv);
}

TEST(AdaptiveKernel, LargeRadiusSplitsTheTileWithoutChangingABit) {
  // Radius 12 over 70 x 60 pixels: the weights of all 625 offsets would take 10.5 MB, so the
  // kernel splits the region (its working memory stays bounded, kernel_scratch_bytes); the
  // result must equal that of small tiles bit for bit.
  const int W = 70, H = 60, K = 2;
  auto imgs = hostile_passes(K, W, H, 4);
  auto views = views_of(imgs, random_shifts(K, 8));
  FilterParams p;
  p.radius = 12;
  const Region image = Region::of_size(W, H);
  Out whole(image), tiled(image);
  adaptive_tile(p, views, Features{}, image, whole.tile);
  for (int y = 0; y < H; y += 16)
    for (int x = 0; x < W; x += 16) {
      const Region t{x, y, std::min(W, x + 16), std::min(H, y + 16)};
      TileOut o = tiled.tile;
      o.region = t;
      for (int c = 0; c < 3; ++c) o.rgb[c] = tiled.p[c].data() + t.y0 * W + t.x0;
      adaptive_tile(p, views, Features{}, image, o);
    }
  for (int c = 0; c < 3; ++c) ASSERT_EQ(whole.p[c], tiled.p[c]) << c;
  EXPECT_LT(kernel_scratch_bytes(p, Mode::Full, K, W, H), size_t(16) << 20);
}

TEST(AdaptiveKernel, OutlierInOnePassLosesItsWeight) {
  // A flat noisy grey; pass 0 has a firefly of 200. With the noise term the firefly's pixel and its
  // neighbours stay near the grey; without it (k_var 0) the firefly spreads into its neighbours.
  const int W = 15, H = 15, K = 4;
  std::mt19937 rng(3);
  std::normal_distribution<float> noise(0.0f, 0.05f);
  std::vector<PlanarImage> imgs;
  for (int j = 0; j < K; ++j) {
    PlanarImage img(Region::of_size(W, H), ChannelSet::of_groups({ChannelGroup::Color}));
    for (int i = 0; i < W * H; ++i)
      for (Channel c : {Channel::R, Channel::G, Channel::B}) img.plane(c)[i] = 0.5f + noise(rng);
    imgs.push_back(std::move(img));
  }
  for (Channel c : {Channel::R, Channel::G, Channel::B}) imgs[0].at(c, 7, 7) = 200.0f;
  // On the compressed range the firefly's pixel is far from the rest already; here the noise
  // term alone must hold it, so the colour term is neutralised by a huge k_colour.
  auto views = views_of(imgs, std::vector<Shift>(K));
  const Region image = Region::of_size(W, H);
  FilterParams p;
  p.k_colour = 1e3f;
  p.exposure = 1e-3f;  // LDR = HDR / 1000, no value clamped: what the weights do shows
  Out on(image), off(image);
  adaptive_tile(p, views, Features{false, false, false}, image, on.tile);
  p.k_var = 0.0f;
  adaptive_tile(p, views, Features{false, false, false}, image, off.tile);
  EXPECT_LT(on.p[0][7 * W + 7], 2e-3f);
  EXPECT_LT(on.p[0][7 * W + 8], 0.8e-3f);
  EXPECT_GT(off.p[0][7 * W + 8], 2.0f * on.p[0][7 * W + 8]);
}

TEST(AdaptiveKernel, MedianCapHasNoLowBiasWhereThePassesStraddleOneButHoldsAnOutlier) {
  // Left half: the passes straddle 1 (passes 0 and 2 see a light, 1 and 3 the wall beside it, as
  // shifted passes do at a light's edge; their HDR mean 1.6 shows as 1). Right half: one pass's
  // outlier (50 in pass 3, 0.2 in the others). Each pass is one colour over its half, so each
  // pass's estimate is that colour.
  const int W = 16, H = 9, K = 4;
  auto imgs = grey_passes(K, W, H, [&](int j, int x, int) {
    return x < W / 2 ? (j % 2 ? 0.2f : 3.0f) : (j == 3 ? 50.0f : 0.2f);
  });
  auto views = views_of(imgs, std::vector<Shift>(K));
  const Region image = Region::of_size(W, H);
  FilterParams p;
  p.radius = 1;
  p.wide_radius = 0;  // the window stays within each half
  p.resample = 0.0f;  // candidate A alone
  p.k_colour = 1e3f;  // every neighbour of a half weighs alike (the colour cannot tell them)
  Out median(image), one(image);
  adaptive_tile(p, views, Features{false, false, false}, image, median.tile);
  p.fold_cap = FoldCap::One;
  adaptive_tile(p, views, Features{false, false, false}, image, one.tile);
  const int y = H / 2;
  // straddling: each pass clamped gives (1 + 0.2 + 1 + 0.2) / 4; capped at the median (1.6),
  // (1.6 + 0.2 + 1.6 + 0.2) / 4
  EXPECT_NEAR(one.p[1][y * W + 2], 0.6f, 1e-5f);
  EXPECT_NEAR(median.p[1][y * W + 2], 0.9f, 1e-5f);
  // the outlier: the median of (0.2, 0.2, 0.2, 50) is 0.2, so the cap stays 1 in both
  EXPECT_NEAR(one.p[1][y * W + 12], 0.4f, 1e-5f);
  EXPECT_NEAR(median.p[1][y * W + 12], 0.4f, 1e-5f);
  // two passes: the cap is the smaller estimate, so one pass's outlier is held there too
  std::vector<PlanarImage> two;
  two.push_back(imgs[0]);
  two.push_back(imgs[3]);
  auto v2 = views_of(two, std::vector<Shift>(2));
  Out m2(image);
  p.fold_cap = FoldCap::Median;
  adaptive_tile(p, v2, Features{false, false, false}, image, m2.tile);
  EXPECT_NEAR(m2.p[1][y * W + 2], 0.6f, 1e-5f);   // (min(3, 1) + 0.2) / 2
  EXPECT_NEAR(m2.p[1][y * W + 12], 0.6f, 1e-5f);  // (0.2 + min(50, 1)) / 2
  // the helper itself: odd and even counts, none above 1
  float a[5] = {5, 0.1f, 3, 0.2f, 4}, b[4] = {0.1f, 6, 0.5f, 2}, c[3] = {0.5f, 0.2f, 0.9f};
  EXPECT_FLOAT_EQ(fold_cap_median(a, 5), 3.0f);
  EXPECT_FLOAT_EQ(fold_cap_median(b, 4), 1.25f);
  EXPECT_FLOAT_EQ(fold_cap_median(c, 3), 1.0f);
}

// Strata passes (two per cell): the fast kernel against the reference, whose pooled variances,
// cells' cap, fold weights and candidate B left out are written out plainly; an odd count (its
// last pass the whole pixel, in no cell) too, and the first K of a run of more (a preview: 3 and
// 5 of 8 and 16, one pass per cell, no degree of freedom, the second with the depth fit; 6 of 8,
// two cells of two passes and two of one).
TEST(AdaptiveKernel, StrataCellsMatchReference) {
  const int W = 21, H = 15;
  for (auto [K, N] : {std::pair{4, 4}, {6, 6}, {5, 5}, {3, 8}, {5, 16}, {6, 8}})
    for (int radius : {1, 3})
      for (int patch : {1, 2}) {
        const unsigned seed = unsigned(K * 10 + N * 100 + radius + patch);
        auto imgs = hostile_passes(K, W, H, seed);
        std::vector<PassShift> shifts;
        for (int j = 0; j < K; ++j) shifts.push_back(pass_shift(ShiftScheme::Strata, j, N, 0));
        auto views = views_of(imgs, shifts);
        FilterParams p;
        p.radius = radius;
        p.patch = patch;
        p.exposure = K == 4 ? 1.6f : 1.0f;  // estimates that straddle the clamp: the cap's case
        p.wide_noise = 0.08f;
        for (int fm : {0, 7}) {
          p.wide_radius = fm == 7 && radius == 1 ? radius + 2 : 0;
          const Features f{bool(fm & 4), bool(fm & 2), bool(fm & 1)};
          const Region image = Region::of_size(W, H);
          Out fast(image), ref(image);
          adaptive_tile(p, views, f, image, fast.tile);
          adaptive_tile_reference(p, views, f, image, ref.tile);
          EXPECT_LE(max_rel_diff(fast, ref), 2e-4f) << "K " << K << " of " << N << " r " << radius
                                                    << " patch " << patch << " features " << fm;
          // B is not formed for strata cells: the same as with resample 0
          FilterParams p0 = p;
          p0.resample = 0.0f;
          Out a(image);
          adaptive_tile(p0, views, f, image, a.tile);
          for (int c = 0; c < 3; ++c) ASSERT_EQ(a.p[c], fast.p[c]) << K;
        }
      }
}

TEST(AdaptiveKernel, FirstRoundKeepsALineOneCellSeesAndTheBitsDoNotDependOnTiles) {
  // Two strata passes of four, one per cell: their spread is the pixel's noise and the detail
  // between the cells at once. A thin line (column 20) that one cell sees (0.9) and the other
  // does not (the wall, 0.3): its spread continues down the column, so it is detail, and the
  // line keeps its mean (0.6) while its neighbours stay the wall's. So does a line that ends
  // (column 30, rows 0 to 11), at its tip too, where its spread continues on one side only (with
  // the rule of both sides the tip came out 0.34, the pixel above it 0.50). A lone bright sample
  // (one pass, (8, 6)) continues along no line and keeps its variance.
  const int W = 40, H = 24, K = 2;
  std::mt19937 rng(12);
  std::normal_distribution<float> noise(0.0f, 0.01f);
  auto imgs = grey_passes(K, W, H, [&](int j, int x, int y) {
    if (x == 20 || (x == 30 && y < 12)) return (j == 0 ? 0.9f : 0.3f) + noise(rng);
    if (j == 1 && x == 8 && y == 6) return 0.95f;
    return 0.3f + noise(rng);
  });
  std::vector<PassShift> cells;
  for (int j = 0; j < K; ++j) cells.push_back(pass_shift(ShiftScheme::Strata, j, 4, 0));
  auto views = views_of(imgs, cells);
  FilterParams p;
  p.wide_radius = 0;
  const Features none{false, false, false};
  const Region image = Region::of_size(W, H);
  Out whole(image), ref(image);
  adaptive_tile(p, views, none, image, whole.tile);
  adaptive_tile_reference(p, views, none, image, ref.tile);
  EXPECT_LE(max_rel_diff(whole, ref), 2e-4f);
  for (int y = 3; y < H - 3; ++y) {
    EXPECT_NEAR(whole.p[1][size_t(y) * W + 20], 0.6f, 0.05f) << y;
    EXPECT_NEAR(whole.p[1][size_t(y) * W + 19], 0.3f, 0.03f) << y;
    EXPECT_NEAR(whole.p[1][size_t(y) * W + 21], 0.3f, 0.03f) << y;
  }
  for (int y = 3; y < 12; ++y) EXPECT_NEAR(whole.p[1][size_t(y) * W + 30], 0.6f, 0.05f) << y;
  for (int y = 12; y < H - 3; ++y) EXPECT_NEAR(whole.p[1][size_t(y) * W + 30], 0.3f, 0.03f) << y;
  EXPECT_LT(whole.p[1][size_t(6) * W + 8], 0.5f);  // the lone sample: weighed as noise
  for (int ts : {1, 5, 16}) {
    Out tiled(image);
    for (const Region& t : tile_grid(W, H, ts)) {
      TileOut o = tiled.tile;
      o.region = t;
      for (int c = 0; c < 3; ++c) o.rgb[c] = tiled.p[c].data() + t.y0 * W + t.x0;
      adaptive_tile(p, views, none, image, o);
    }
    for (int c = 0; c < 3; ++c) ASSERT_EQ(tiled.p[c], whole.p[c]) << ts;
  }
}

TEST(AdaptiveKernel, FirstRoundKeepsALineOnAWhiteJustOverOne) {
  // The first round's line rule needs every pass within the display range (a light's edge keeps
  // its energy), up to kDetailRange = 1.1: a dark line (0.5) that one cell sees on a white wall of
  // 1.05 (builtin:wires' is (1, 1, 1.05)) is detail and keeps its mean, 0.775 (1, the wall's, with
  // the top at 1); the same line on a light of 10 is left to the filter, the light's energy kept.
  const int W = 40, H = 24, K = 2;
  for (const float wall : {1.05f, 10.0f}) {
    std::mt19937 rng(7);
    std::normal_distribution<float> noise(0.0f, 0.005f);
    auto imgs = grey_passes(
        K, W, H, [&](int j, int x, int) { return (x == 20 && j == 0 ? 0.5f : wall) + noise(rng); });
    std::vector<PassShift> cells;
    for (int j = 0; j < K; ++j) cells.push_back(pass_shift(ShiftScheme::Strata, j, 4, 0));
    const auto views = views_of(imgs, cells);
    FilterParams p;
    p.wide_radius = 0;
    const Region image = Region::of_size(W, H);
    Out fast(image), ref(image);
    adaptive_tile(p, views, Features{false, false, false}, image, fast.tile);
    adaptive_tile_reference(p, views, Features{false, false, false}, image, ref.tile);
    EXPECT_LE(max_rel_diff(fast, ref), 2e-4f) << wall;
    for (int y = 3; y < H - 3; ++y) {
      const float v = fast.p[1][size_t(y) * W + 20];
      if (wall < 2.0f)
        EXPECT_NEAR(v, 0.775f, 0.03f) << y;
      else
        EXPECT_GT(v, 0.99f) << y;  // the light's mean, (0.5 + 10) / 2, clamps to 1
    }
  }
}

TEST(AdaptiveKernel, StrataCellsMeasureNoiseWithinCellsAndKeepADetailOneCellSees) {
  // Four passes in two cells (0, 2 and 1, 3). Left half: the cells see different values (a
  // bright detail covering cell 0: 1.5 in both its passes, 0.1 in cell 1's), without noise;
  // right half: one pass's outlier (50 in pass 3, 0.2 elsewhere). Each pass is one colour over
  // its half.
  const int W = 16, H = 9, K = 4;
  auto imgs = grey_passes(K, W, H, [&](int j, int x, int) {
    return x < W / 2 ? (j % 2 == 0 ? 1.5f : 0.1f) : (j == 3 ? 50.0f : 0.2f);
  });
  std::vector<PassShift> cells;
  for (int j = 0; j < K; ++j) cells.push_back(pass_shift(ShiftScheme::Strata, j, K, 0));
  ASSERT_EQ(cells[2].cell, cells[0].cell);
  ASSERT_NE(cells[1].cell, cells[0].cell);
  const std::vector<PassShift> none(K);  // the same passes, no cells
  const Region image = Region::of_size(W, H);
  // the noise level: none on the left where the cells are known (what differs is detail), the
  // spread of 1.5 against 0.1 where they are not
  std::vector<float> lc(size_t(W) * H), ln(lc.size());
  noise_level(views_of(imgs, cells), 1.0f, image, image, lc.data());
  noise_level(views_of(imgs, none), 1.0f, image, image, ln.data());
  const int y = H / 2;
  EXPECT_EQ(lc[size_t(y) * W + 1], 0.0f);
  EXPECT_GT(ln[size_t(y) * W + 1], 0.1f);
  FilterParams p;
  p.radius = 1;
  p.wide_radius = 0;  // the window stays within each half
  p.resample = 0.0f;
  p.k_colour = 1e3f;  // every neighbour of a half weighs alike
  Out with(image), without(image);
  adaptive_tile(p, views_of(imgs, cells), Features{false, false, false}, image, with.tile);
  adaptive_tile(p, views_of(imgs, none), Features{false, false, false}, image, without.tile);
  // the detail: both passes of cell 0 reach 1.5, so nothing is capped: (1.5 + 1.5 + 0.1 +
  // 0.1) / 4; the median cap (0.8, so 1) takes it down to (1 + 1 + 0.1 + 0.1) / 4
  EXPECT_NEAR(with.p[1][size_t(y) * W + 2], 0.8f, 1e-5f);
  EXPECT_NEAR(without.p[1][size_t(y) * W + 2], 0.55f, 1e-5f);
  // the outlier: its cell's other pass has 0.2, so the cap stays 1 either way
  EXPECT_NEAR(with.p[1][size_t(y) * W + 12], 0.4f, 1e-5f);
  EXPECT_NEAR(without.p[1][size_t(y) * W + 12], 0.4f, 1e-5f);
}

// K strata passes of sixteen, all on one surface. Left half: a bright detail (50) that passes
// `a` and `b` see, the wall (0.2) in the others; right half: pass 3's outlier (50). The cap must
// keep the detail (the mean clamps to 1) and cap the outlier at 1 (between 0.2 and 0.5: capped,
// not left out); the fast kernel within 2e-4 of the reference.
// K strata passes of sixteen (pass_shift's cells) filtered with every neighbour weighing alike
// (k_colour 1e3) over the radius, no wide window, no resampling; the fast kernel checked against
// the reference; its output.
Out cap_test_filtered(const std::vector<PlanarImage>& imgs, int radius, float k_var) {
  const int K = int(imgs.size());
  std::vector<PassShift> cells;
  for (int j = 0; j < K; ++j) cells.push_back(pass_shift(ShiftScheme::Strata, j, 16, 0));
  FilterParams p;
  p.radius = radius;
  p.wide_radius = 0;
  p.resample = 0.0f;
  p.k_colour = 1e3f;
  p.k_var = k_var;
  const Region image = imgs[0].region();
  const auto views = views_of(imgs, cells);
  Out fast(image), ref(image);
  adaptive_tile(p, views, Features{false, false, false}, image, fast.tile);
  adaptive_tile_reference(p, views, Features{false, false, false}, image, ref.tile);
  EXPECT_LE(max_rel_diff(fast, ref), 2e-4f) << K;
  return fast;
}

void expect_cap_keeps_detail_and_caps_outlier(int K, int a, int b) {
  const int W = 16, H = 9;
  auto imgs = grey_passes(K, W, H, [&](int j, int x, int) {
    if (x < W / 2) return j == a || j == b ? 50.0f : 0.2f;
    return j == 3 ? 50.0f : 0.2f;
  });
  // radius 1: the window stays within each half
  const Out fast = cap_test_filtered(imgs, 1, FilterParams{}.k_var);
  const int y = H / 2;
  EXPECT_GE(fast.p[1][size_t(y) * W + 2], 0.999f) << K;
  EXPECT_LT(fast.p[1][size_t(y) * W + 12], 0.5f) << K;
  EXPECT_GT(fast.p[1][size_t(y) * W + 12], 0.2f) << K;
}

TEST(AdaptiveKernel, FirstRoundCapKeepsADetailTwoCellsSeeAndCapsOnePassOutlier) {
  // Six passes, one per cell (the first round), the detail in passes 0 and 1. The cap is the
  // largest value two passes reach (with the median of the six, 0.2, as the cap the detail came
  // out 0.41).
  expect_cap_keeps_detail_and_caps_outlier(6, 0, 1);
}

TEST(AdaptiveKernel, SecondRoundCapKeepsADetailTwoSingleCellsSeeAndCapsOnePassOutlier) {
  // Nine passes (the second round: cell 0 has passes 0 and 8, cells 1-7 one each), the detail in
  // passes 1 and 2, two cells of one pass. The cap also takes a value two single cells reach
  // (capped at the one full cell's value, 1, the detail came out 0.3).
  expect_cap_keeps_detail_and_caps_outlier(9, 1, 2);
}

TEST(AdaptiveKernel, CapsHoldTwoPassesFirefliesBesideAPixelNotAtIt) {
  // Strata passes of sixteen: 6 (the first round) and 9 (the second: cell 0 has passes 0 and 8,
  // the others one each). A flat 0.2 where passes 1 and 2 each have a firefly (500) two pixels
  // to either side of the centre: each of their estimates there is a window's mean (about 20),
  // so each pass "reaches" 20 and the cap that rests on a value two passes reach let both in (the
  // centre 1.0; builtin:stiff's caustic at 640x480). What a pass's own samples reach around the
  // pixel (3x3) is 0.2: the cap holds both at 1, and the centre is under 0.6. Fast within 2e-4 of
  // the reference.
  const int W = 17, H = 9, xc = 8, yc = 4;
  for (int K : {6, 9}) {
    auto imgs = grey_passes(K, W, H, [&](int j, int x, int y) {
      return (j == 1 && x == xc - 2 && y == yc) || (j == 2 && x == xc + 2 && y == yc) ? 500.0f
                                                                                      : 0.2f;
    });
    const Out fast = cap_test_filtered(imgs, 2, 0.0f);
    EXPECT_LT(fast.p[1][size_t(yc) * W + xc], 0.6f) << K;
  }
}

TEST(AdaptiveKernel, StrataCapKeepsWhatOnePassSeesOfOtherGeometryAndCapsAnOutlier) {
  // Strata passes of sixteen: 4 (the first round, one per cell) and 9 (the second round: cell 0
  // has passes 0 and 8, the other cells one each). Left half: pass 1 sees a bright detail (50)
  // with another first hit than the other passes' (another depth, albedo or normal: a light
  // against the sky, a checker's white square, a sphere's edge); right half: pass 3's outlier (50)
  // on the same surface as the others. The detail is not capped (the mean clamps to 1; capped as
  // a one-pass outlier it came out 0.4 and 0.3); the outlier is (0.4, 0.3).
  const int W = 16, H = 9;
  for (int K : {4, 9})
    for (int which = 0; which < 3; ++which) {
      std::vector<PlanarImage> imgs;
      std::vector<PassShift> cells;
      for (int j = 0; j < K; ++j) {
        cells.push_back(pass_shift(ShiftScheme::Strata, j, 16, 0));
        PlanarImage img(Region::of_size(W, H), ChannelSet::all());
        for (int y = 0; y < H; ++y)
          for (int x = 0; x < W; ++x) {
            const bool detail = x < W / 2 && j == 1, outlier = x >= W / 2 && j == 3;
            for (Channel c : {Channel::R, Channel::G, Channel::B})
              img.at(c, x, y) = detail || outlier ? 50.0f : 0.2f;
            img.at(Channel::Z, x, y) = detail && which == 0 ? 2.0f : 10.0f;
            for (Channel c : {Channel::AlbedoR, Channel::AlbedoG, Channel::AlbedoB})
              img.at(c, x, y) = detail && which == 1 ? 0.8f : 0.1f;
            img.at(Channel::NX, x, y) = detail && which == 2 ? 0.6f : 0.0f;
            img.at(Channel::NY, x, y) = detail && which == 2 ? 0.8f : 1.0f;
            img.at(Channel::NZ, x, y) = 0.0f;
          }
        imgs.push_back(std::move(img));
      }
      FilterParams p;
      p.radius = 1;
      p.wide_radius = 0;  // the window stays within each half
      p.resample = 0.0f;
      p.k_colour = 1e3f;  // every neighbour of a half weighs alike in colour
      const Region image = Region::of_size(W, H);
      const auto views = views_of(imgs, cells);
      const Features all{true, true, true};
      Out fast(image), ref(image);
      adaptive_tile(p, views, all, image, fast.tile);
      adaptive_tile_reference(p, views, all, image, ref.tile);
      EXPECT_LE(max_rel_diff(fast, ref), 2e-4f) << K << " " << which;
      const int y = H / 2;
      EXPECT_GE(fast.p[1][size_t(y) * W + 2], 0.999f) << K << " " << which;
      EXPECT_GE(ref.p[1][size_t(y) * W + 2], 0.999f) << K << " " << which;
      EXPECT_LT(fast.p[1][size_t(y) * W + 12], 0.5f) << K << " " << which;
      EXPECT_GT(fast.p[1][size_t(y) * W + 12], 0.2f) << K << " " << which;  // capped at 1
    }
}

// The fast kernel's and the reference's green at (6, 4) of W x H passes of one colour each, every
// neighbour weighed alike (radius 1, k_colour 1e3, no features): the fold's weighted mean.
std::pair<float, float> fold_of_flat_passes(const std::vector<PlanarImage>& imgs,
                                            const std::vector<PassShift>& shifts, int W, int H) {
  FilterParams p;
  p.radius = 1;
  p.wide_radius = 0;
  p.k_colour = 1e3f;
  const Region image = Region::of_size(W, H);
  Out out(image), ref(image);
  adaptive_tile(p, views_of(imgs, shifts), Features{false, false, false}, image, out.tile);
  adaptive_tile_reference(p, views_of(imgs, shifts), Features{false, false, false}, image,
                          ref.tile);
  return {out.p[1][4 * W + 6], ref.p[1][4 * W + 6]};
}

TEST(AdaptiveKernel, StrataFoldWeighsEveryCellAlike) {
  // The first 5 passes of 8 (four cells, cell 0 twice: a preview in the second round), each one
  // colour: 1 in cell 0 (a detail it covers), 0.2 in the others. Every cell weighs the same in the
  // fold: (1 + 0.2 + 0.2 + 0.2) / 4, not the passes' mean (1 + 1 + 0.2 + 0.2 + 0.2) / 5, which
  // would weigh cell 0's part of the pixel twice. The 4 passes of one round (one each) and all 8
  // (two each) are plain means.
  const int W = 12, H = 9, N = 8;
  for (int K : {5, 4, 8}) {
    std::vector<PassShift> shifts;
    for (int j = 0; j < K; ++j) shifts.push_back(pass_shift(ShiftScheme::Strata, j, N, 0));
    auto imgs =
        grey_passes(K, W, H, [&](int j, int, int) { return shifts[j].cell == 0 ? 1.0f : 0.2f; });
    const auto [fast, ref] = fold_of_flat_passes(imgs, shifts, W, H);
    EXPECT_NEAR(fast, 0.4f, 1e-5f) << K;
    EXPECT_NEAR(ref, 0.4f, 1e-5f) << K;
  }
}

TEST(StrataCellWeights, FootprintMarginalsAsEvenAsTheCellsAllow) {
  // The first 5 of 16 strata passes: cells (0, 0), (2, 1), (1, 1), (3, 0), (0, 1) of the 4 x 2
  // grid. Column 0 holds two cells, so an even mean would give it 2/5 of the pixel for its 1/4;
  // the weights bring every column near 1/4 and both rows near 1/2, the fifth cell nearly out.
  std::vector<int> gx, gy;
  for (int j = 0; j < 5; ++j) {
    const Shift s = strata_shift(j, 16), f = strata_footprint(j, 16);
    ASSERT_FLOAT_EQ(f.x, 0.25f);
    ASSERT_FLOAT_EQ(f.y, 0.5f);
    gx.push_back(int(std::lround((s.x + 0.5) * 4 - 0.5)));
    gy.push_back(int(std::lround((s.y + 0.5) * 2 - 0.5)));
  }
  ASSERT_EQ(gx, (std::vector<int>{0, 2, 1, 3, 0}));
  ASSERT_EQ(gy, (std::vector<int>{0, 1, 1, 0, 1}));
  const std::vector<double> w = strata_cell_weights(gx, gy, 4, 2);
  ASSERT_EQ(w.size(), 5u);
  double sum = 0, col[4] = {}, row[2] = {};
  for (size_t i = 0; i < 5; ++i) {
    EXPECT_GE(w[i], 0.0);
    sum += w[i];
    col[gx[i]] += w[i];
    row[gy[i]] += w[i];
  }
  EXPECT_NEAR(sum, 1.0, 1e-12);
  for (double c : col) EXPECT_NEAR(c, 0.25, 0.03);  // even: 0.4 for column 0
  for (double r : row) EXPECT_NEAR(r, 0.5, 0.03);   // even: 0.4 and 0.6
  EXPECT_LT(w[4], 0.08);
  // six cells: columns 0 and 2 hold two each, so each of those four cells gets about 1/8
  gx.push_back(2);
  gy.push_back(0);
  const std::vector<double> w6 = strata_cell_weights(gx, gy, 4, 2);
  for (size_t i : {0u, 1u, 4u, 5u}) EXPECT_NEAR(w6[i], 0.125, 0.02) << i;
  for (size_t i : {2u, 3u}) EXPECT_NEAR(w6[i], 0.25, 0.02) << i;
  // every cell of the grid present: equal weights; one cell: all of it
  EXPECT_EQ(strata_cell_weights({0, 1, 1, 0}, {0, 0, 1, 1}, 2, 2), std::vector<double>(4, 0.25));
  EXPECT_EQ(strata_cell_weights({3}, {1}, 4, 2), std::vector<double>(1, 1.0));
  // one row of cells (a grid of 2 x 1 never misses one; 4 x 1): the missing column 3 goes to 2
  const std::vector<double> w3 = strata_cell_weights({0, 2, 1}, {0, 0, 0}, 4, 1);
  EXPECT_NEAR(w3[0], 0.25, 0.03);
  EXPECT_NEAR(w3[2], 0.25, 0.03);
  EXPECT_GT(w3[1], 0.4);
  EXPECT_THROW(strata_cell_weights({4}, {0}, 4, 2), Error);
}

TEST(StrataCellWeights, MatchTheNormalEquationsWhereNoWeightIsZero) {
  // The plain reference: where the minimum has every weight > 0, it solves (A^T A + r I) W = A^T t
  // + r u (A: one row per column and per row of the grid, 1 where the cell lies in it; t their
  // shares of the pixel; r kFootprintRidge, u equal weights), by Gaussian elimination in double,
  // the shares counted by hand for the 4 x 2 grid. The first 5, 6 and 7 cells of 16 passes' Sobol
  // order, and 3 cells of a 4 x 1 grid.
  struct Case {
    std::vector<int> gx, gy;
    int nx, ny;
    std::vector<double> tx, ty;
  };
  const std::vector<Case> cases = {
      {{0, 2, 1, 3, 0}, {0, 1, 1, 0, 1}, 4, 2, {0.25, 0.25, 0.25, 0.25}, {0.5, 0.5}},
      {{0, 2, 1, 3, 0, 2}, {0, 1, 1, 0, 1, 0}, 4, 2, {0.25, 0.25, 0.25, 0.25}, {0.5, 0.5}},
      {{0, 2, 1, 3, 0, 2, 1}, {0, 1, 1, 0, 1, 0, 0}, 4, 2, {0.25, 0.25, 0.25, 0.25}, {0.5, 0.5}},
      // columns 0, 1, 2 present: column 3's share goes to 2
      {{0, 2, 1}, {0, 0, 0}, 4, 1, {0.25, 0.25, 0.5, 0.0}, {1.0}},
  };
  for (const Case& c : cases) {
    const size_t M = c.gx.size();
    std::vector<std::vector<double>> rows;  // A's rows with their targets appended
    for (int X = 0; X < c.nx && c.nx > 1; ++X) {
      std::vector<double> r(M + 1, 0.0);
      for (size_t i = 0; i < M; ++i) r[i] = c.gx[i] == X ? 1.0 : 0.0;
      r[M] = c.tx[size_t(X)];
      rows.push_back(r);
    }
    for (int Y = 0; Y < c.ny && c.ny > 1; ++Y) {
      std::vector<double> r(M + 1, 0.0);
      for (size_t i = 0; i < M; ++i) r[i] = c.gy[i] == Y ? 1.0 : 0.0;
      r[M] = c.ty[size_t(Y)];
      rows.push_back(r);
    }
    std::vector<std::vector<double>> a(M, std::vector<double>(M + 1, 0.0));
    for (size_t i = 0; i < M; ++i) {
      for (size_t k = 0; k < M; ++k)
        for (const auto& r : rows) a[i][k] += r[i] * r[k];
      for (const auto& r : rows) a[i][M] += r[i] * r[M];
      a[i][i] += kFootprintRidge;
      a[i][M] += kFootprintRidge / double(M);
    }
    for (size_t i = 0; i < M; ++i)  // the matrix is positive definite: no pivoting needed
      for (size_t k = i + 1; k < M; ++k) {
        const double f = a[k][i] / a[i][i];
        for (size_t l = i; l <= M; ++l) a[k][l] -= f * a[i][l];
      }
    std::vector<double> w(M);
    for (size_t i = M; i-- > 0;) {
      double v = a[i][M];
      for (size_t k = i + 1; k < M; ++k) v -= a[i][k] * w[k];
      w[i] = v / a[i][i];
    }
    double sum = 0;
    for (double v : w) {
      ASSERT_GT(v, 0.0) << "the reference holds where no weight is zero";
      sum += v;
    }
    const std::vector<double> got = strata_cell_weights(c.gx, c.gy, c.nx, c.ny);
    ASSERT_EQ(got.size(), M);
    for (size_t i = 0; i < M; ++i) EXPECT_NEAR(got[i], w[i] / sum, 1e-9) << M << " cells, " << i;
  }
}

TEST(AdaptiveKernel, StrataPreviewKeepsThePixelsFootprint) {
  // The first K of 16 strata passes, K = 5, 6, 7 (cells that do not cover the 4 x 2 grid), each
  // one colour: 1 in the cells of column 0 (a detail a quarter of the pixel wide), 0.2 in the
  // others, so the pixel is 0.4; then 1 in row 0's cells (half the pixel: 0.6). The passes' even
  // mean is off by the cells' count per column or row (K = 5: column 0 holds 2 of 5 cells, 0.52);
  // the fold's footprint weights come within 0.03 of the pixel, in the fast kernel and the
  // reference alike.
  const int W = 12, H = 9, N = 16;
  for (int K : {5, 6, 7})
    for (int axis : {0, 1}) {
      std::vector<PassShift> shifts;
      for (int j = 0; j < K; ++j) shifts.push_back(pass_shift(ShiftScheme::Strata, j, N, 0));
      auto lit = [&](int j) {
        const Shift s = shifts[size_t(j)].constant;
        return axis == 0 ? s.x < -0.25f : s.y < 0.0f;
      };
      auto imgs = grey_passes(K, W, H, [&](int j, int, int) { return lit(j) ? 1.0f : 0.2f; });
      double even = 0;
      for (int j = 0; j < K; ++j) even += (lit(j) ? 1.0 : 0.2) / K;
      const float pixel = axis == 0 ? 0.4f : 0.6f;
      const auto [fast, ref] = fold_of_flat_passes(imgs, shifts, W, H);
      EXPECT_NEAR(fast, pixel, 0.03f) << K << " axis " << axis;
      EXPECT_NEAR(ref, fast, 1e-5f) << K << " axis " << axis;
      if (K == 5) {
        EXPECT_GT(std::abs(even - pixel), 0.07) << axis;  // the even mean is off
      }
    }
}

TEST(AdaptiveKernel, StrataOutlierInAPassAloneInItsCellLosesItsWeight) {
  // The first 5 passes of 8 (cell 0 twice, cells 1-3 once), a flat noisy grey; pass 2 (alone in
  // its cell) has a firefly of 200. The variance pooled within cells (cell 0's two passes) does
  // not see it; mixed with all passes' spread (CellGroups::mix) its neighbours stay near the grey.
  const int W = 15, H = 15, K = 5, N = 8;
  std::mt19937 rng(3);
  std::normal_distribution<float> noise(0.0f, 0.05f);
  std::vector<PlanarImage> imgs;
  std::vector<PassShift> shifts;
  for (int j = 0; j < K; ++j) {
    shifts.push_back(pass_shift(ShiftScheme::Strata, j, N, 0));
    PlanarImage img(Region::of_size(W, H), ChannelSet::of_groups({ChannelGroup::Color}));
    for (int i = 0; i < W * H; ++i)
      for (Channel c : {Channel::R, Channel::G, Channel::B}) img.plane(c)[i] = 0.5f + noise(rng);
    imgs.push_back(std::move(img));
  }
  ASSERT_EQ(shifts[4].cell, shifts[0].cell);
  for (Channel c : {Channel::R, Channel::G, Channel::B}) imgs[2].at(c, 7, 7) = 200.0f;
  auto views = views_of(imgs, shifts);
  const Region image = Region::of_size(W, H);
  FilterParams p;
  p.k_colour = 1e3f;  // the noise term alone holds it (as in OutlierInOnePassLosesItsWeight)
  p.exposure = 1e-3f;
  p.wide_radius = 0;
  Out out(image), ref(image);
  adaptive_tile(p, views, Features{false, false, false}, image, out.tile);
  adaptive_tile_reference(p, views, Features{false, false, false}, image, ref.tile);
  EXPECT_LT(out.p[0][7 * W + 8], 0.8e-3f);
  EXPECT_LE(max_rel_diff(out, ref), 2e-4f);
}

TEST(AdaptiveKernel, DetailThePassesDepthExplainsIsNotNoise) {
  // The first 4 passes of 8 (one per cell). Column 8 is a thin wire in front of a wall: each
  // pass's cell sees a different part of it (coverage f_j), its colour 0.1 + 0.1 f_j and its
  // depth 10 - 5 f_j (the means over the cell's samples); elsewhere the wall, 0.1, at depth 10;
  // a little noise on both. The spread of the wire's passes is its sub-pixel detail: with the
  // depth fit it is not taken for noise, so the wall does not blur into the wire; as whole-pixel
  // shifted passes (Hammersley, also apart) too; unshifted (no fit: there the passes' spread is
  // noise alone) it is, and the wire is pulled towards the wall.
  const int W = 17, H = 9, K = 4, N = 8;
  const float cover[K] = {0.0f, 1.0f, 0.1f, 0.9f};
  std::mt19937 rng(9);
  std::normal_distribution<float> noise(0.0f, 0.01f);
  std::vector<PassShift> cells;
  for (int j = 0; j < K; ++j) cells.push_back(pass_shift(ShiftScheme::Strata, j, N, 0));
  const Region image = Region::of_size(W, H);
  const auto imgs = grey_depth_passes(K, image, [&](int j, int x, int) {
    const bool wire = x == 8;
    const float v = (wire ? 0.1f + 0.1f * cover[j] : 0.1f) + noise(rng);
    return std::pair{v, wire ? 10.0f - 5.0f * cover[j] : 10.0f};
  });
  FilterParams p;
  p.radius = 2;
  p.wide_radius = 0;
  p.k_feature = 1e6f;  // the depth term itself left out of the weights: the colour's variance alone
  p.select = 0.0f;     // the default's own variance, not the feature-led candidate
  const Features f{false, false, true};
  Out fit(image), plain(image), ref(image), ham(image);
  std::vector<PassShift> shifted;
  for (int j = 0; j < K; ++j)
    shifted.push_back(pass_shift(ShiftScheme::HammersleyCentred, j, K, 0));
  adaptive_tile(p, views_of(imgs, shifted), f, image, ham.tile);
  adaptive_tile(p, views_of(imgs, cells), f, image, fit.tile);
  adaptive_tile(p, views_of(imgs, std::vector<PassShift>(K)), f, image, plain.tile);
  adaptive_tile_reference(p, views_of(imgs, cells), f, image, ref.tile);
  const float mean = 0.15f;  // 0.1 + 0.1 x the mean coverage
  const size_t at = size_t(H / 2) * W + 8;
  EXPECT_NEAR(fit.p[1][at], mean, 0.01f);
  EXPECT_NEAR(ham.p[1][at], mean, 0.01f);
  EXPECT_LT(plain.p[1][at], mean - 0.02f);
  EXPECT_LE(max_rel_diff(fit, ref), 2e-4f);
}

// Three passes (3 of 4 strata passes: a cell of two and one of one; 3 of 8: one per cell): the
// depth fit leaves one degree of freedom. A wire the cells see in part (its colour and depth both
// linear in the share of the cell it covers) is detail the fit explains, so the wire keeps the
// passes' mean as at radius 0, where unshifted passes (no fit) blur it. A firefly in one pass on a
// flat wall whose cells' depths differ by the perspective alone (0.1 %) is not: a line through
// three points would take all of it (the firefly's pass the one whose depth differs), so there the
// fit is not made, and the output is that of the same passes with one depth.
TEST(AdaptiveKernel, ThreePassesDepthFitTakesAWireNotAFirefly) {
  const int W = 17, H = 9, K = 3;
  const Region image = Region::of_size(W, H);
  FilterParams p;
  p.radius = 2;
  p.wide_radius = 0;
  p.k_feature = 1e6f;  // the depth term itself left out of the weights: the colour's variance alone
  p.select = 0.0f;
  const Features f{false, false, true};
  auto passes = [&](auto colour, auto depth) {
    std::mt19937 rng(11);
    std::normal_distribution<float> noise(0.0f, 0.01f);
    return grey_depth_passes(K, image, [&](int j, int x, int y) {
      return std::pair{colour(j, x, y) + noise(rng), depth(j, x, y)};
    });
  };
  const int fx = 8, fy = 4;  // the firefly, in pass 2, whose depth is 0.1 % farther
  auto firefly = [&](int j, int x, int y) { return j == 2 && x == fx && y == fy ? 3.0f : 0.1f; };
  const auto tilted = passes(firefly, [](int j, int, int) { return j == 2 ? 10.01f : 10.0f; });
  const auto flat = passes(firefly, [](int, int, int) { return 10.0f; });
  const size_t at = size_t(fy) * W + fx;
  for (int N : {4, 8}) {
    std::vector<PassShift> cells;
    for (int j = 0; j < K; ++j) cells.push_back(pass_shift(ShiftScheme::Strata, j, N, 0));
    // how much of each cell the wire covers (the passes of a cell see the same part)
    const float share[4] = {0.0f, 1.0f, 0.5f, 0.2f};
    auto cover = [&](int j) { return share[cells[size_t(j)].cell]; };
    const auto wire =
        passes([&](int j, int x, int) { return x == 8 ? 0.1f + 0.1f * cover(j) : 0.1f; },
               [&](int j, int x, int) { return x == 8 ? 10.0f - 5.0f * cover(j) : 10.0f; });
    Out fit(image), ref(image), plain(image), mean(image);
    adaptive_tile(p, views_of(wire, cells), f, image, fit.tile);
    adaptive_tile_reference(p, views_of(wire, cells), f, image, ref.tile);
    adaptive_tile(p, views_of(wire, std::vector<PassShift>(K)), f, image, plain.tile);
    FilterParams p0 = p;
    p0.radius = 0;
    adaptive_tile(p0, views_of(wire, cells), f, image, mean.tile);
    EXPECT_NEAR(fit.p[1][at], mean.p[1][at], 0.01f) << N;
    EXPECT_LT(plain.p[1][at], mean.p[1][at] - 0.02f) << N;
    EXPECT_LE(max_rel_diff(fit, ref), 2e-4f) << N;
    Out a(image), b(image), ra(image);
    adaptive_tile(p, views_of(tilted, cells), f, image, a.tile);
    adaptive_tile(p, views_of(flat, cells), f, image, b.tile);
    adaptive_tile_reference(p, views_of(tilted, cells), f, image, ra.tile);
    for (int c = 0; c < 3; ++c)
      for (size_t i = 0; i < size_t(W) * H; ++i)
        ASSERT_EQ(a.p[c][i], b.p[c][i]) << N << " channel " << c << " pixel " << i;
    EXPECT_LE(max_rel_diff(a, ra), 2e-4f) << N;
  }
}

// The first round (2 of 4 strata passes, one per cell): a fence of lines every other column, each
// thinner than half a pixel, so that one cell sees it and the other the wall behind (colour 0.3
// against 0.8, depth 5 against 10). Every pixel of the 5x5 around a line is a line's or a wall's
// beside it, so the median of their variances is a line's own spread, and the line rule's median
// test cannot pass. Where the passes' depths are apart, the variance is at most the lower
// quartile of the variances around whose depths are not: the wall's noise. So each line keeps
// the passes' mean (radius 0's) where with one depth (nothing apart) it blurs into the wall; also
// in front of a sky written as +inf.
TEST(AdaptiveKernel, FirstRoundFenceOfLinesKeepsItsMeanWhereTheDepthsAreApart) {
  const int W = 26, H = 12, K = 2, N = 4;
  const Region image = Region::of_size(W, H);
  std::vector<PassShift> cells;
  for (int j = 0; j < K; ++j) cells.push_back(pass_shift(ShiftScheme::Strata, j, N, 0));
  auto line_of = [](int j, int x) { return x >= 5 && x <= 20 && x % 2 == 1 && (x / 2) % 2 == j; };
  // the wall's depth behind the lines (the lines at 5 where `lines_apart`)
  auto fence = [&](bool lines_apart, float wall) {
    std::mt19937 rng(5);
    std::normal_distribution<float> noise(0.0f, 0.01f);
    return grey_depth_passes(K, image, [&](int j, int x, int) {
      const bool on = line_of(j, x);
      return std::pair{(on ? 0.3f : 0.8f) + noise(rng), on && lines_apart ? 5.0f : wall};
    });
  };
  FilterParams p;
  p.radius = 2;
  p.wide_radius = 0;
  p.k_feature = 1e6f;  // the depth term left out of the weights: the colour's variance alone
  p.select = 0.0f;
  p.coarse = 0.0f;
  const Features f{false, false, true};
  FilterParams p0 = p;
  p0.radius = 0;
  const auto flat = fence(false, 10.0f);
  Out one(image), mean(image);
  adaptive_tile(p, views_of(flat, cells), f, image, one.tile);
  adaptive_tile(p0, views_of(flat, cells), f, image, mean.tile);
  // against a wall at 10, and against a sky written as +inf (some depths infinite, the rest
  // finite: apart too)
  for (const float wall : {10.0f, INFINITY}) {
    const auto apart = fence(true, wall);
    Out out(image), ref(image);
    adaptive_tile(p, views_of(apart, cells), f, image, out.tile);
    adaptive_tile_reference(p, views_of(apart, cells), f, image, ref.tile);
    float kept = 0, blurred = 1;
    for (int x = 7; x <= 18; x += 2)
      for (int y = 4; y < H - 4; ++y) {
        const size_t at = size_t(y) * W + x;
        kept = std::max(kept, std::abs(out.p[1][at] - mean.p[1][at]));
        blurred = std::min(blurred, std::abs(one.p[1][at] - mean.p[1][at]));
      }
    EXPECT_LT(kept, 0.02f) << "wall " << wall << ", with one depth " << blurred;
    EXPECT_GT(blurred, 0.05f) << kept;
    EXPECT_LE(max_rel_diff(out, ref), 2e-4f) << wall;
  }
}

// The fast kernel against the reference where the bright structures' rule is on (two and three
// passes; the rule's effect on a render: FilterJob.TwoPassesKeepTheMirrorsLightEdgesOutOfTheDark):
// a disc of 6 (a light) on a dark ground of 0.3 seen by strata passes, each the coverage of its
// cell, so that the pixels on the disc's edge straddle it; a lone bright sample (in no
// structure) on a noisy part of the ground.
TEST(AdaptiveKernel, BrightStructuresMatchReference) {
  const int W = 22, H = 16, N = 16;
  const Region image = Region::of_size(W, H);
  const float cx = 9.3f, cy = 7.6f, rad = 4.4f;
  for (int K = 2; K <= 3; ++K) {
    std::vector<PassShift> cells;
    for (int j = 0; j < K; ++j) cells.push_back(pass_shift(ShiftScheme::Strata, j, N, 0));
    // pass j's coverage of the disc over its cell (8 x 8 samples of the cell's part of the pixel)
    auto cover = [&](int j, int x, int y) {
      const PassShift& s = cells[size_t(j)];
      int in = 0;
      for (int v = 0; v < 8; ++v)
        for (int u = 0; u < 8; ++u) {
          const float px = x + 0.5f + s.constant.x + ((u + 0.5f) / 8 - 0.5f) * s.footprint.x;
          const float py = y + 0.5f + s.constant.y + ((v + 0.5f) / 8 - 0.5f) * s.footprint.y;
          in += (px - cx) * (px - cx) + (py - cy) * (py - cy) < rad * rad;
        }
      return in / 64.0f;
    };
    std::mt19937 rng(9);
    std::normal_distribution<float> noise(0.0f, 1.0f);
    auto passes = grey_depth_passes(K, image, [&](int j, int x, int y) {
      // the ground noisier right of the disc (sigma 5 %, 40 % from x = 16), the firefly there
      const float c = cover(j, x, y), firefly = j == 0 && x == 18 && y == 3 ? 6.0f : 0.0f;
      const float e = noise(rng) * (x >= 16 ? 0.4f : 0.05f);
      return std::pair{std::max(0.0f, (6.0f * c + 0.3f * (1 - c)) * (1 + e)) + firefly, 10.0f};
    });
    for (const float exposure : {1.0f, 0.4f}) {
      FilterParams p;
      p.radius = 3;
      p.exposure = exposure;
      Out out(image), ref(image);
      const auto views = views_of(passes, cells);
      adaptive_tile(p, views, Features{false, false, true}, image, out.tile);
      adaptive_tile_reference(p, views, Features{false, false, true}, image, ref.tile);
      EXPECT_LE(max_rel_diff(out, ref), 2e-4f) << K << " passes, exposure " << exposure;
    }
  }
}

TEST(FeatureCandidate, MatchesReferenceOnHostileInputs) {
  const int W = 23, H = 13;
  for (unsigned seed = 1; seed <= 4; ++seed)
    for (int radius : {1, 3}) {
      const int K = 1 + int(seed);
      auto imgs = hostile_passes(K, W, H, seed);
      imgs[0].at(Channel::Z, 4, 5) = INFINITY;  // a sky sample beside a surface
      imgs[1].at(Channel::NX, 7, 2) = NAN;      // a feature that is not a number
      auto views = views_of(imgs, std::vector<PassShift>(size_t(K)));
      FilterParams p;
      p.radius = radius;
      p.spatial = seed % 2 ? Spatial::Linear : Spatial::Gauss;
      p.exposure = seed == 3 ? 1.6f : 1.0f;
      for (int fm = 0; fm < 8; ++fm) {
        const Features f{bool(fm & 4), bool(fm & 2), bool(fm & 1)};
        const Region image = Region::of_size(W, H);
        Out fast(image), ref(image);
        std::vector<float> sf(size_t(W) * H, -1.0f);
        std::vector<double> sr(size_t(W) * H, -1.0);
        feature_candidate(p, views, f, image, fast.tile, sf.data());
        feature_candidate_reference(p, views, f, image, ref.tile, sr.data());
        EXPECT_LE(max_rel_diff(fast, ref), 1e-5f)
            << "seed " << seed << " r " << radius << " f " << fm;
        for (size_t i = 0; i < sf.size(); ++i) {
          ASSERT_NEAR(sf[i], sr[i], 1e-5) << i;
          ASSERT_GT(sf[i], 0.0f);
          ASSERT_LE(sf[i], 1.0f);
        }
      }
    }
}

namespace {
// Unshifted passes of a wall (0.2, depth 10) with thin wires in front (every third column: 0.6,
// depth 5, or depth 10 with `flat`), Gaussian noise of sigma 0.08 per pass and channel.
std::vector<PlanarImage> wire_passes(int K, int W, int H, bool flat, std::vector<float>* truth) {
  std::mt19937 rng(21);
  std::normal_distribution<float> noise(0.0f, 0.08f);
  std::vector<PlanarImage> imgs;
  if (truth) truth->assign(size_t(W) * H, 0.0f);
  for (int j = 0; j < K; ++j) {
    PlanarImage img(Region::of_size(W, H),
                    ChannelSet::of_groups({ChannelGroup::Color, ChannelGroup::Depth}));
    for (int y = 0; y < H; ++y)
      for (int x = 0; x < W; ++x) {
        const bool wire = x % 3 == 0;
        const float v = wire ? 0.6f : 0.2f;
        if (truth) (*truth)[size_t(y) * W + x] = v;
        for (Channel c : {Channel::R, Channel::G, Channel::B}) img.at(c, x, y) = v + noise(rng);
        img.at(Channel::Z, x, y) = wire && !flat ? 5.0f : 10.0f;
      }
    imgs.push_back(std::move(img));
  }
  return imgs;
}
double mse_against(const Out& o, const std::vector<float>& truth) {
  double s = 0;
  for (int c = 0; c < 3; ++c)
    for (size_t i = 0; i < truth.size(); ++i) s += std::pow(double(o.p[c][i]) - truth[i], 2);
  return s / (3.0 * double(truth.size()));
}
}  // namespace

TEST(AdaptiveKernel, SelectionTakesTheFeatureLedCandidateWhereTheGeometryTellsTheEdges) {
  // Wires whose depth differs from the wall's: the features alone find every edge, and their
  // filter averages the noise more than the default's colour terms allow, which SURE sees; the
  // same wires at the wall's depth: the features say nothing, the feature-led filter blurs them,
  // and every block keeps the default's output.
  const int W = 140, H = 16, K = 4;  // 2 x 2 blocks of 8 x 128 (the right ones 12 wide)
  const Region image = Region::of_size(W, H);
  const Features f{false, false, true};
  for (bool flat : {false, true}) {
    std::vector<float> truth;
    auto imgs = wire_passes(K, W, H, flat, &truth);
    auto views = views_of(imgs, std::vector<PassShift>(size_t(K)));
    FilterParams p, off;
    p.wide_radius = off.wide_radius = 0;
    // the colour term out: the default's weights then hardly depend on the samples, and its SURE
    // (which counts its weight on the pixel's own samples, not how its weights follow them) is
    // close to its error; with colour-led weights it is lower than that (select favours them)
    p.k_colour = off.k_colour = 1e3f;
    off.select = 0.0f;
    Out on(image), dflt(image), feat(image), ref(image);
    // which pixels took the feature-led candidate (what the restore stage leaves out), from 2
    std::vector<unsigned char> led(size_t(image.area()), 2), led_off(led), led_ref(led);
    on.tile.feature_led = led.data();
    dflt.tile.feature_led = led_off.data();
    ref.tile.feature_led = led_ref.data();
    on.tile.feature_led_stride = dflt.tile.feature_led_stride = ref.tile.feature_led_stride = W;
    adaptive_tile(p, views, f, image, on.tile);
    adaptive_tile(off, views, f, image, dflt.tile);
    feature_candidate(p, views, f, image, feat.tile, nullptr);
    adaptive_tile_reference(p, views, f, image, ref.tile);
    EXPECT_LE(max_rel_diff(on, ref), 2e-4f) << flat;
    if (flat) {
      for (int c = 0; c < 3; ++c) ASSERT_EQ(on.p[c], dflt.p[c]) << flat;  // no share of F
    } else {
      // every block a blend A + t (F - A) of one share t (select_share) over its pixels, at
      // least half the feature-led candidate's
      constexpr int BR = FilterParams::kSelectRows, BC = FilterParams::kSelectCols;
      for (int by = 0; by < H; by += BR)
        for (int bx = 0; bx < W; bx += BC) {
          double num = 0, den = 0;
          auto each = [&](auto fn) {
            for (int y = by; y < std::min(H, by + BR); ++y)
              for (int x = bx; x < std::min(W, bx + BC); ++x)
                for (int c = 0; c < 3; ++c) fn(size_t(y) * W + size_t(x), c);
          };
          each([&](size_t i, int c) {
            const double d = double(feat.p[c][i]) - dflt.p[c][i];
            num += (double(on.p[c][i]) - dflt.p[c][i]) * d;
            den += d * d;
          });
          ASSERT_GT(den, 0.0);
          const double t = num / den;
          EXPECT_GE(t, 0.5) << bx << " " << by;
          EXPECT_LE(t, 1.0 + 1e-6) << bx << " " << by;
          each([&](size_t i, int c) {
            const double want = dflt.p[c][i] + t * (double(feat.p[c][i]) - dflt.p[c][i]);
            ASSERT_NEAR(on.p[c][i], want, 2e-6) << bx << " " << by;
          });
        }
    }
    // set on every pixel of a block that took at least half of it, left alone elsewhere (and
    // with no selection)
    for (size_t i = 0; i < led.size(); ++i) {
      ASSERT_EQ(led[i], flat ? 2 : 1) << flat << " " << i;
      ASSERT_EQ(led_ref[i], led[i]) << flat << " " << i;
      ASSERT_EQ(led_off[i], 2) << flat << " " << i;
    }
    if (!flat) {
      EXPECT_LT(mse_against(on, truth), 0.5 * mse_against(dflt, truth));
    } else {
      EXPECT_LT(mse_against(dflt, truth), 0.5 * mse_against(feat, truth));
    }
  }
}

TEST(AdaptiveKernel, SelectionShareIsARampAroundTheMarginWithoutAJump) {
  // 1 well under the margin, 0 well over it, 1/2 at it; continuous and never rising: a small
  // change of a block's estimates moves its share a little (docs/RESULTS.md, "The selection's
  // margin": the hard choice flipped a row of blocks of wires with --k-colour 1.45 against 1.5).
  const float s = 0.8f;
  const double b = FilterParams::kSelectBlend;
  EXPECT_EQ(select_share(0.0, s), 1.0);
  EXPECT_EQ(select_share(s * (1 - b), s), 1.0);
  EXPECT_NEAR(select_share(s, s), 0.5, 1e-12);
  EXPECT_EQ(select_share(s * (1 + b), s), 0.0);
  EXPECT_EQ(select_share(10.0, s), 0.0);
  EXPECT_EQ(select_share(HUGE_VAL, s), 0.0);
  EXPECT_EQ(select_share(std::nan(""), s), 0.0);
  EXPECT_EQ(select_share(0.0, 0.0f), 0.0);  // off
  const double step = 1e-4, slope = 1.0 / (2.0 * s * b);
  double last = select_share(0.0, s);
  for (double r = step; r < 2.0; r += step) {
    const double t = select_share(r, s);
    EXPECT_LE(t, last) << r;
    EXPECT_LE(last - t, slope * step * (1 + 1e-9)) << r;
    last = t;
  }
}

TEST(AdaptiveKernel, SelectionKeepsTheDefaultWhereTheFeaturesCarryTheNoise) {
  // A wall (0.2, depth 10) that each pass's pixel sees through a speck in front (0.8, depth 5)
  // one time in four, at random: the depth is as noisy as the colour and follows it (a partly
  // covered edge, what is seen through glass). The feature-led filter averages the pixels whose
  // passes saw the same specks, so it keeps the noise; its weight on the pixel alone would call
  // that averaging, and SURE would take it. Every block keeps the default's output.
  const int W = 140, H = 16, K = 4;
  const Region image = Region::of_size(W, H);
  const Features f{false, false, true};
  std::mt19937 rng(8);
  std::bernoulli_distribution speck(0.25);
  std::normal_distribution<float> noise(0.0f, 0.01f);
  const auto imgs = grey_depth_passes(K, image, [&](int, int, int) {
    const bool hit = speck(rng);
    const float v = (hit ? 0.8f : 0.2f) + noise(rng);
    return std::pair{v, hit ? 5.0f : 10.0f};
  });
  const std::vector<float> truth(size_t(image.area()), 0.2f + 0.25f * 0.6f);
  auto views = views_of(imgs, std::vector<PassShift>(size_t(K)));
  FilterParams p, off;
  p.wide_radius = off.wide_radius = 0;
  p.k_colour = off.k_colour = 1e3f;  // as where the features tell the edges (above)
  off.select = 0.0f;
  Out on(image), dflt(image), feat(image), ref(image);
  std::vector<unsigned char> led(size_t(image.area()), 2), led_ref(led);
  on.tile.feature_led = led.data();
  ref.tile.feature_led = led_ref.data();
  on.tile.feature_led_stride = ref.tile.feature_led_stride = W;
  adaptive_tile(p, views, f, image, on.tile);
  adaptive_tile(off, views, f, image, dflt.tile);
  feature_candidate(p, views, f, image, feat.tile, nullptr);
  adaptive_tile_reference(p, views, f, image, ref.tile);
  EXPECT_LE(max_rel_diff(on, ref), 2e-4f);
  for (int c = 0; c < 3; ++c) ASSERT_EQ(on.p[c], dflt.p[c]);
  for (size_t i = 0; i < led.size(); ++i) {
    ASSERT_EQ(led[i], 2) << i;
    ASSERT_EQ(led_ref[i], 2) << i;
  }
  EXPECT_LT(mse_against(dflt, truth), 0.75 * mse_against(feat, truth));
}

namespace {
// Two surfaces meeting at a crease at x = W / 2 (normals apart, so the feature terms stop the
// window there): on the left the colour ramps up towards the crease by `slope` per pixel, on the
// right it is 0.9; every pass adds Gaussian noise of `sigma`. truth: the noise-free colour.
std::vector<PlanarImage> crease_passes(int K, int W, int H, float slope, float sigma, unsigned seed,
                                       std::vector<float>* truth) {
  std::mt19937 rng(seed);
  std::normal_distribution<float> noise(0.0f, sigma);
  const Region image = Region::of_size(W, H);
  auto colour = [&](int x) { return x < W / 2 ? 0.3f + slope * float(x - W / 2) : 0.9f; };
  if (truth) {
    truth->assign(size_t(image.area()), 0.0f);
    for (int y = 0; y < H; ++y)
      for (int x = 0; x < W; ++x) (*truth)[size_t(y) * W + x] = colour(x);
  }
  std::vector<PlanarImage> imgs;
  for (int j = 0; j < K; ++j) {
    PlanarImage img(image, ChannelSet::of_groups({ChannelGroup::Color, ChannelGroup::Normal}));
    for (int y = 0; y < H; ++y)
      for (int x = 0; x < W; ++x) {
        const float v = colour(x) + noise(rng);
        for (Channel c : {Channel::R, Channel::G, Channel::B}) img.at(c, x, y) = v;
        const bool left = x < W / 2;
        img.at(Channel::NX, x, y) = left ? 1.0f : 0.0f;
        img.at(Channel::NY, x, y) = 0.0f;
        img.at(Channel::NZ, x, y) = left ? 0.0f : 1.0f;
      }
    imgs.push_back(std::move(img));
  }
  return imgs;
}
// Mean squared error over the columns [x0, x1) of every row.
double mse_columns(const Out& o, const std::vector<float>& truth, int W, int x0, int x1) {
  double s = 0;
  int n = 0;
  for (size_t i = 0; i < truth.size(); ++i) {
    const int x = int(i % size_t(W));
    if (x < x0 || x >= x1) continue;
    for (int c = 0; c < 3; ++c) s += std::pow(double(o.p[c][i]) - truth[i], 2);
    n += 3;
  }
  return s / n;
}
}  // namespace

TEST(AdaptiveKernel, PlaneTakesTheBiasOutOfAOneSidedWindowAndBoundsTheNoiseItAdds) {
  // Next to the crease a pixel's window holds only its own side: the weighted mean of a ramp
  // over a one-sided window lags the ramp, the plane's intercept does not. Where the noise is
  // large against that bias, the James-Stein factor keeps it near the mean.
  const int W = 48, H = 16, K = 4;
  const Region image = Region::of_size(W, H);
  const Features f{false, true, false};
  FilterParams on, off;
  on.wide_radius = off.wide_radius = 0;
  on.select = off.select = 0.0f;
  on.resample = off.resample = 0.0f;
  off.plane = 0.0f;
  // the errors with and without the plane over four seeds, next to the crease (3 columns) and
  // inside the left surface; the kernel against its reference on every one
  struct Errors {
    double crease_on = 0, crease_off = 0, inside_on = 0, inside_off = 0;
  };
  const auto errors = [&](float slope, float sigma) {
    Errors e;
    for (unsigned seed = 1; seed <= 4; ++seed) {
      std::vector<float> truth;
      const auto imgs = crease_passes(K, W, H, slope, sigma, seed, &truth);
      const auto views = views_of(imgs, std::vector<PassShift>(size_t(K)));
      Out a(image), b(image), ref(image);
      adaptive_tile(on, views, f, image, a.tile);
      adaptive_tile(off, views, f, image, b.tile);
      adaptive_tile_reference(on, views, f, image, ref.tile);
      EXPECT_LE(max_rel_diff(a, ref), 2e-4f) << slope << " " << seed;
      e.crease_on += mse_columns(a, truth, W, W / 2 - 3, W / 2);
      e.crease_off += mse_columns(b, truth, W, W / 2 - 3, W / 2);
      e.inside_on += mse_columns(a, truth, W, 4, W / 2 - 4);
      e.inside_off += mse_columns(b, truth, W, 4, W / 2 - 4);
    }
    return e;
  };
  // a ramp of 0.02 per pixel under noise that the colour terms do not stop at: the bias of the
  // one-sided windows next to the crease goes (0.60 here)
  const Errors ramp = errors(0.02f, 0.05f);
  EXPECT_LT(ramp.crease_on, 0.7 * ramp.crease_off) << ramp.crease_on << " " << ramp.crease_off;
  // inside the left surface the windows are whole: a symmetric window's mean has no first-order
  // bias, and the plane changes little there
  EXPECT_LT(ramp.inside_on, 1.1 * ramp.inside_off) << ramp.inside_on << " " << ramp.inside_off;
  // no ramp, heavy noise: nothing to take out. What the factor lets through where the mean
  // image's correction is large by chance is the price of the gain above: 1.26x here (without
  // the factor, lambda 0.01: 1.83x)
  const Errors flat = errors(0.0f, 0.1f);
  EXPECT_LT(flat.crease_on, 1.3 * flat.crease_off) << flat.crease_on << " " << flat.crease_off;
}

TEST(AdaptiveKernel, SelectionIsOffWhereThePassesSpreadHoldsTheirDetail) {
  // Shifted whole-pixel passes (their spread holds the pixel's detail) and strata passes whose
  // cells do not all have two: the variance SURE needs is not known, so the default's output.
  const int W = 40, H = 16, K = 4;
  const Region image = Region::of_size(W, H);
  const Features f{false, false, true};
  auto imgs = wire_passes(K, W, H, false, nullptr);
  std::vector<PassShift> ham, cells;
  for (int j = 0; j < K; ++j) {
    ham.push_back(pass_shift(ShiftScheme::HammersleyCentred, j, K, 0));
    cells.push_back(pass_shift(ShiftScheme::Strata, j, 8, 0));  // 4 of 8: one pass per cell
  }
  for (const auto& shifts : {ham, cells}) {
    auto views = views_of(imgs, shifts);
    FilterParams p, off;
    p.k_colour = off.k_colour = 1e3f;  // where unshifted passes take the feature-led candidate
    off.select = 0.0f;
    Out on(image), dflt(image);
    adaptive_tile(p, views, f, image, on.tile);
    adaptive_tile(off, views, f, image, dflt.tile);
    for (int c = 0; c < 3; ++c) ASSERT_EQ(on.p[c], dflt.p[c]);
  }
}

TEST(AdaptiveKernel, ALightsNoiseDoesNotSpreadToTheDarkSideOfItsEdge) {
  // Rows 0-1: a light that half the passes see (4, as shifted passes do at a light's edge) and
  // half do not (0.15): a huge variance. Below it a dark wall (0.16, low noise). Smoothed over
  // 3x3 pixels with the light's, the wall's variance next to the edge would be inflated, its
  // colour distances shrunk, and the light let into its window (builtin:clay's top rows).
  const int W = 20, H = 14, K = 4;
  std::mt19937 rng(5);
  std::normal_distribution<float> noise(0.0f, 0.01f);
  auto imgs = grey_passes(K, W, H, [&](int j, int, int y) {
    return (y < 2 ? (j % 2 ? 0.15f : 4.0f) : 0.16f) + noise(rng);
  });
  auto views = views_of(imgs, std::vector<Shift>(K));
  const Region image = Region::of_size(W, H);
  FilterParams p;
  Out out(image), ref(image);
  adaptive_tile(p, views, Features{false, false, false}, image, out.tile);
  for (int y = 2; y < 6; ++y)
    for (int x = 0; x < W; ++x) EXPECT_NEAR(out.p[1][y * W + x], 0.16f, 0.01f) << x << "," << y;
  // the rule is the reference's too
  adaptive_tile_reference(p, views, Features{false, false, false}, image, ref.tile);
  EXPECT_LE(max_rel_diff(out, ref), 2e-4f);
  // and the helper: a larger variance across a real difference is left out, noise is not
  EXPECT_FALSE(shares_variance(0.15f, 1e-4f, 1.0f, 0.1f));  // the light beside the wall
  EXPECT_TRUE(shares_variance(1.0f, 0.1f, 0.15f, 1e-4f));   // smaller: always in
  EXPECT_TRUE(shares_variance(0.15f, 1e-4f, 0.3f, 0.1f));   // within kVarEdge
  EXPECT_TRUE(shares_variance(0.15f, 0.05f, 0.6f, 0.1f));   // within the means' noise
  EXPECT_FALSE(shares_variance(0.15f, -1.0f, 1.0f, 0.1f));  // unknown as 0
}

TEST(AdaptiveKernel, NoisyFeaturesDoNotStopAveragingAndTrueEdgesHold) {
  // Left half: albedo that changes from pass to pass (a surface seen through glass); right half:
  // a clean albedo edge between two colours. The left must be smoothed (its feature noise is
  // measured, so it does not count as edges); the edge must not bleed. The variance is used twice
  // (subtracted from the distance, and as a floor of its scale, like the gradient): this fails
  // only when all of them go; each alone is held to the reference by the test above.
  const int W = 24, H = 16, K = 8;
  std::mt19937 rng(11);
  std::uniform_real_distribution<float> u(0.0f, 1.0f);
  std::normal_distribution<float> noise(0.0f, 0.1f);
  std::vector<PlanarImage> imgs;
  for (int j = 0; j < K; ++j) {
    PlanarImage img(Region::of_size(W, H),
                    ChannelSet::of_groups({ChannelGroup::Color, ChannelGroup::Albedo}));
    for (int y = 0; y < H; ++y)
      for (int x = 0; x < W; ++x) {
        const bool left = x < 12, dark = x >= 18;
        const float base = left ? 0.4f : (dark ? 0.1f : 0.8f);
        for (Channel c : {Channel::R, Channel::G, Channel::B}) img.at(c, x, y) = base + noise(rng);
        for (Channel c : {Channel::AlbedoR, Channel::AlbedoG, Channel::AlbedoB})
          img.at(c, x, y) = left ? u(rng) : (dark ? 0.1f : 0.8f);
      }
    imgs.push_back(std::move(img));
  }
  auto views = views_of(imgs, std::vector<Shift>(K));
  const Region image = Region::of_size(W, H);
  FilterParams p;
  Out o(image), avg(image);
  adaptive_tile(p, views, Features{true, false, false}, image, o.tile);
  average_tile(views, avg.tile);
  auto spread = [&](const Out& im) {  // RMS deviation from 0.4 over the inner left part
    double s = 0;
    int n = 0;
    for (int y = 3; y < H - 3; ++y)
      for (int x = 3; x < 9; ++x, ++n) s += std::pow(im.p[0][y * W + x] - 0.4, 2);
    return std::sqrt(s / n);
  };
  EXPECT_LT(spread(o), 0.5 * spread(avg));
  for (int y = 0; y < H; ++y) {
    EXPECT_GT(o.p[0][y * W + 17], 0.65f) << y;  // the bright side of the edge stays bright
    EXPECT_LT(o.p[0][y * W + 18], 0.25f) << y;  // the dark side stays dark
  }
}

TEST(AdaptiveKernel, ADarkPixelBesideAnAlbedoStepKeepsItsValue) {
  // A dark surface (0.002, albedo 0) beside a bright, noisy one (two passes of 0.3 and 2.7 in
  // either order, albedo 0.4) across a sharp albedo step at x = 10 (builtin:stiff's black checks
  // seen through the glass sphere). The bright side's variance shrinks its colour terms, so the
  // albedo's feature term is what keeps it out. Scaled by the central difference at x = 9 (half
  // the step), every bright neighbour came in at exp(-4) and the dark pixels there came out
  // 0.0135; the mean of the squares of the central difference and of minmod (0 on the step's
  // flat side) halves that scale (exp(-8)): under 0.004. On a ramp the two are the same.
  const int W = 20, H = 12, K = 2;
  std::mt19937 rng(7);
  std::uniform_real_distribution<float> u(0.0f, 1.0f);
  std::vector<PlanarImage> imgs;
  for (int j = 0; j < K; ++j)
    imgs.emplace_back(Region::of_size(W, H),
                      ChannelSet::of_groups({ChannelGroup::Color, ChannelGroup::Albedo}));
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x) {
      const bool bright = x >= 10, swap = u(rng) < 0.5f;
      for (int j = 0; j < K; ++j) {
        const float c = bright ? ((j == 0) == swap ? 0.3f : 2.7f) : 0.002f;
        for (Channel ch : {Channel::R, Channel::G, Channel::B}) imgs[size_t(j)].at(ch, x, y) = c;
        for (Channel ch : {Channel::AlbedoR, Channel::AlbedoG, Channel::AlbedoB})
          imgs[size_t(j)].at(ch, x, y) = bright ? 0.4f : 0.0f;
      }
    }
  auto views = views_of(imgs, std::vector<Shift>(K));
  const Region image = Region::of_size(W, H);
  FilterParams p;
  Out o(image), ref(image);
  adaptive_tile(p, views, Features{true, false, false}, image, o.tile);
  for (int y = 2; y < H - 2; ++y) EXPECT_LT(o.p[1][y * W + 9], 0.004f) << y;
  adaptive_tile_reference(p, views, Features{true, false, false}, image, ref.tile);
  EXPECT_LE(max_rel_diff(o, ref), 2e-4f);
}

TEST(AdaptiveKernel, ColourAndDepthScaleFree) {
  // Colour weights in units of the measured variance (on the range the exposure shows), depth
  // relative to the centre's: scaling the colour by 1000 and the exposure by 1/1000, or the
  // depth by 1e4, changes nothing.
  const int W = 16, H = 12, K = 3;
  auto a = random_passes(K, W, H, 5);
  auto b = a, c = a;
  for (auto& img : b)
    for (Channel ch : {Channel::R, Channel::G, Channel::B})
      for (int i = 0; i < W * H; ++i) img.plane(ch)[i] *= 1000.0f;
  for (auto& img : c)
    for (int i = 0; i < W * H; ++i) img.plane(Channel::Z)[i] *= 1e4f;
  const auto sh = random_shifts(K, 4);
  FilterParams p;
  const Region image = Region::of_size(W, H);
  Out oa(image), ob(image), oc(image);
  adaptive_tile(p, views_of(a, sh), Features{}, image, oa.tile);
  adaptive_tile(p, views_of(c, sh), Features{}, image, oc.tile);
  p.exposure = 1e-3f;
  adaptive_tile(p, views_of(b, sh), Features{}, image, ob.tile);
  EXPECT_LE(max_diff(oa, ob), 1e-5f);  // LDR outputs: the same image
  EXPECT_LE(max_diff(oa, oc), 1e-4f);
}

TEST(AdaptiveKernel, ResamplingRecoversDetailTheShiftsBlurAndLeavesNoiseAlone) {
  // A bar of 1/3 px against a dark ground, rendered as N passes with Hammersley shifts: each
  // pass's pixel is the box of the bar at its shifted position, plus a little noise. Against the
  // unshifted boxes the filtered passes alone show the shifts' blur; blending in the resampled
  // passes must remove most of it. On a flat field of strong noise the blend must leave the
  // filtered passes nearly as they are (the resampled passes are only noisier there).
  const int W = 24, H = 12;
  const double bar0 = 10.3, bar1 = 10.3 + 1.0 / 3.0;
  auto box = [&](double x0) {  // bar coverage of the pixel box [x0, x0 + 1)
    return std::max(0.0, std::min(x0 + 1.0, bar1) - std::max(x0, bar0));
  };
  for (int K : {4, 16}) {
    std::mt19937 rng(5);
    std::normal_distribution<float> small(0.0f, 0.01f), strong(0.0f, 0.15f);
    std::vector<PlanarImage> bar, flat;
    std::vector<Shift> shifts;
    for (int j = 0; j < K; ++j) {
      const Shift s = hammersley_shift(j, K);
      shifts.push_back(s);
      PlanarImage a(Region::of_size(W, H), ChannelSet::of_groups({ChannelGroup::Color}));
      PlanarImage b = a;
      for (int y = 0; y < H; ++y)
        for (int x = 0; x < W; ++x)
          for (Channel c : {Channel::R, Channel::G, Channel::B}) {
            a.at(c, x, y) = float(0.1 + 0.8 * box(x + double(s.x))) + small(rng);
            b.at(c, x, y) = 0.5f + strong(rng);
          }
      bar.push_back(std::move(a));
      flat.push_back(std::move(b));
    }
    const Region image = Region::of_size(W, H);
    auto err = [&](const Out& o, const std::function<double(int)>& truth) {
      double e = 0;
      for (int y = 2; y < H - 2; ++y)
        for (int x = 2; x < W - 2; ++x) e += std::pow(o.p[0][y * W + x] - truth(x), 2);
      return e;
    };
    for (int order : {0, 1, 2}) {
      auto filtered = [&](const std::vector<PlanarImage>& imgs, bool resample) {
        FilterParams p;
        p.resample_order = order;
        if (!resample) p.resample = 0.0f;
        Out o(image);
        adaptive_tile(p, views_of(imgs, shifts), Features{false, false, false}, image, o.tile);
        return o;
      };
      auto bar_truth = [&](int x) { return 0.1 + 0.8 * box(x); };
      const double off = err(filtered(bar, false), bar_truth),
                   on = err(filtered(bar, true), bar_truth);
      auto flat_truth = [](int) { return 0.5; };
      const double f_off = err(filtered(flat, false), flat_truth);
      const double f_on = err(filtered(flat, true), flat_truth);
      // The plane alone (order 1) is not taken here: each half's passes sample one side of the
      // pixel (Hammersley's even and odd points), so its halves' planes disagree by more than the
      // blur it would remove at this noise; order 2 falls back to the weighted mean.
      if (order == 1)
        EXPECT_LT(on, 1.01 * off) << "N " << K << ": " << on << " " << off;
      else
        EXPECT_LT(on, (K == 16 ? 0.5 : 0.8) * off)
            << "N " << K << " order " << order << ": " << on << " " << off;
      EXPECT_LT(f_on, 1.15 * f_off)
          << "N " << K << " order " << order << ": " << f_on << " " << f_off;
    }
  }
}

// Candidate B of order 1 fits a plane to the samples where they were taken: on a noiseless
// linear ramp (each shifted pixel is the ramp at its shifted centre, which is also its box mean)
// it gives the unshifted pixels exactly, and the blend takes it, where the weighted mean (order
// 0) keeps the bias of the shifts' mean position near the pixel.
TEST(AdaptiveKernel, OrderOneResamplingIsExactOnALinearRamp) {
  const int W = 20, H = 14;
  const Region image = Region::of_size(W, H);
  auto ramp = [](double x, double y) { return 0.2 + 0.03 * x + 0.02 * y; };
  for (int K : {4, 16}) {
    std::vector<PlanarImage> imgs;
    std::vector<Shift> shifts;
    for (int j = 0; j < K; ++j) {
      const Shift s = hammersley_shift(j, K);
      shifts.push_back(s);
      PlanarImage a(image, ChannelSet::of_groups({ChannelGroup::Color}));
      for (int y = 0; y < H; ++y)
        for (int x = 0; x < W; ++x)
          for (Channel c : {Channel::R, Channel::G, Channel::B})
            a.at(c, x, y) = float(ramp(x + 0.5 + double(s.x), y + 0.5 + double(s.y)));
      imgs.push_back(std::move(a));
    }
    double worst[2] = {0, 0};
    for (int order : {0, 1}) {
      FilterParams p;
      p.resample_order = order;
      Out o(image);
      adaptive_tile(p, views_of(imgs, shifts), Features{false, false, false}, image, o.tile);
      for (int y = 3; y < H - 3; ++y)
        for (int x = 3; x < W - 3; ++x)
          worst[order] =
              std::max(worst[order], std::abs(o.p[0][y * W + x] - ramp(x + 0.5, y + 0.5)));
    }
    EXPECT_LT(worst[1], 2e-5) << "N " << K;
    EXPECT_GT(worst[0], 10 * worst[1]) << "N " << K;
  }
}

TEST(AdaptiveKernel, NeedsTwoPasses) {
  auto imgs = random_passes(1, 8, 8, 2);
  auto views = views_of(imgs, std::vector<Shift>(1));
  Out o(Region::of_size(8, 8));
  FilterParams p;
  EXPECT_THROW(adaptive_tile(p, views, Features{}, Region::of_size(8, 8), o.tile), Error);
}

TEST(Ldr, ClampAndSrgb) {
  EXPECT_EQ(to_ldr(-1.0f, 1.0f), 0.0f);
  EXPECT_EQ(to_ldr(0.25f, 2.0f), 0.5f);
  EXPECT_EQ(to_ldr(3.0f, 1.0f), 1.0f);
  EXPECT_EQ(to_ldr(NAN, 1.0f), 0.0f);
  EXPECT_EQ(to_ldr(INFINITY, 1.0f), 1.0f);
  EXPECT_EQ(srgb8(0.0f), 0);
  EXPECT_EQ(srgb8(1.0f), 255);
  EXPECT_EQ(srgb8(0.5f), 188);  // 0.5 linear is 187.5 in sRGB
}

// The table gives the formula's bytes: every 61st float of [0, 1] (bit patterns), the 4096 floats
// on either side of every code step (found by bisection), and what the clamp maps (negative, > 1,
// Inf, NaN, denormal). An exhaustive run over all 1.07e9 floats of [0, 1] agreed too (RESULTS).
TEST(ToLdr, Srgb8TableMatchesFormula) {
  const uint32_t one = std::bit_cast<uint32_t>(1.0f);
  auto same = [](uint32_t b) {
    const float v = std::bit_cast<float>(b);
    return srgb8(v) == srgb8_reference(v);
  };
  long checked = 0;
  for (uint32_t b = 0; b <= one; b += 61, ++checked) ASSERT_TRUE(same(b)) << b;
  for (int k = 1; k <= 255; ++k) {
    uint32_t lo = 0, hi = one;
    while (hi - lo > 1) {
      const uint32_t mid = lo + (hi - lo) / 2;
      (srgb8_reference(std::bit_cast<float>(mid)) >= k ? hi : lo) = mid;
    }
    for (uint32_t d = hi < 4096 ? 0 : hi - 4096; d <= std::min(one, hi + 4096); ++d, ++checked)
      ASSERT_TRUE(same(d)) << d << " near code " << k;
  }
  for (float v : {-0.0f, -1.0f, 1.5f, 1e30f, INFINITY, -INFINITY, NAN, 1e-45f, 1e-40f})
    EXPECT_EQ(srgb8(v), srgb8_reference(v)) << v;
  EXPECT_GT(checked, 17000000);
}

// The row form the previews' PNGs go through: srgb8(to_ldr(v, exposure)) per value, RGB
// interleaved, for any length.
TEST(ToLdr, Srgb8RowIsSrgb8OfEachExposedValueInterleaved) {
  std::mt19937 rng(12);
  std::uniform_real_distribution<float> u(-0.5f, 2.0f);
  for (int n : {0, 1, 7, 64, 133})
    for (float E : {1.0f, 0.37f, 4.0f}) {
      std::vector<float> c[3];
      for (auto& v : c) {
        v.resize(size_t(n));
        for (auto& x : v) x = u(rng);
      }
      if (n > 3) c[0][1] = NAN, c[1][2] = INFINITY, c[2][3] = -INFINITY;
      std::vector<unsigned char> got(size_t(3) * n + 1, 0xAB);
      srgb8_row(n, c[0].data(), c[1].data(), c[2].data(), E, got.data());
      for (int x = 0; x < n; ++x)
        for (int k = 0; k < 3; ++k)
          ASSERT_EQ(got[size_t(3) * x + k], srgb8(to_ldr(c[k][size_t(x)], E)))
              << "n " << n << " E " << E << " x " << x << " channel " << k;
      EXPECT_EQ(got[size_t(3) * n], 0xAB) << "wrote past the row";
    }
}

TEST(Metrics, KnownValues) {
  RgbImage a, b;
  a.reset(16, 16);
  b.reset(16, 16);
  for (int c = 0; c < 3; ++c)
    for (auto& v : b.c[c]) v = 0.5f;
  for (int c = 0; c < 3; ++c)
    for (auto& v : a.c[c]) v = 0.6f;
  EXPECT_NEAR(rel_mse(a, b), 0.01 / 0.26, 1e-6);
  EXPECT_NEAR(smape(a, b), 0.1 / 1.11, 1e-6);
  EXPECT_NEAR(ssim8(b, b), 1.0, 1e-12);
  EXPECT_EQ(psnr8(b, b), INFINITY);
  EXPECT_LT(ssim8(a, b), 1.0);
  // A sample not finite: the largest error (relMSE +inf, SMAPE 1 for that value), never NaN; the
  // same infinity in both, none.
  RgbImage c = a;
  c.c[1][5] = NAN;
  EXPECT_EQ(rel_mse(c, b), INFINITY);
  EXPECT_NEAR(smape(c, b), (0.1 / 1.11 * (3 * 256 - 1) + 1.0) / (3 * 256), 1e-6);
  c.c[1][5] = INFINITY;
  EXPECT_EQ(rel_mse(c, b), INFINITY);
  EXPECT_NEAR(smape(c, b), (0.1 / 1.11 * (3 * 256 - 1) + 1.0) / (3 * 256), 1e-6);
  RgbImage d = b;
  d.c[1][5] = INFINITY;
  c = b;
  c.c[1][5] = INFINITY;
  EXPECT_EQ(rel_mse(c, d), 0.0);
  EXPECT_EQ(smape(c, d), 0.0);
}

TEST(FilterCheapPath, WindowAgreesOnlyWithinTheTolerance) {
  const int W = 10, H = 6;
  std::vector<PlanarImage> imgs;
  for (int j = 0; j < 3; ++j) {
    PlanarImage img(Region::of_size(W, H), ChannelSet::of_groups({ChannelGroup::Color}));
    for (Channel c : {Channel::R, Channel::G, Channel::B})
      for (int i = 0; i < W * H; ++i) img.plane(c)[i] = 1e-3f;
    imgs.push_back(std::move(img));
  }
  auto views = views_of(imgs, std::vector<Shift>(3));
  const Region win{2, 1, 8, 5};
  EXPECT_TRUE(window_agrees(views, win, 0.0f));
  EXPECT_FALSE(window_agrees(views, win, -1.0f));  // negative: the cheap path is off
  imgs[2].at(Channel::G, 4, 3) = 1e-3f + 5e-7f;
  EXPECT_TRUE(window_agrees(views, win, 1e-6f));
  EXPECT_FALSE(window_agrees(views, win, 1e-7f));
  imgs[1].at(Channel::B, 7, 4) = NAN;
  EXPECT_FALSE(window_agrees(views, win, 1.0f));
  EXPECT_TRUE(window_agrees(views, Region{0, 0, 7, 4}, 1e-6f));  // the NaN is outside
  // Relative above 1: values around 1e4 may differ by 1e4 * tol.
  for (auto& img : imgs)
    for (Channel c : {Channel::R, Channel::G, Channel::B})
      for (int i = 0; i < W * H; ++i) img.plane(c)[i] = 1e4f;
  imgs[0].at(Channel::R, 3, 2) = 1e4f + 5e-3f;
  EXPECT_TRUE(window_agrees(views, win, 1e-6f));
  // The cheap path's output is the pass's own colour.
  Out o(win);
  copy_colour(views[0], o.tile);
  EXPECT_EQ(o.p[0][(2 - 1) * win.width() + (3 - 2)], 1e4f + 5e-3f);
}

namespace {
// The separable steps of the energy put back over a whole w x h image, as the streaming sweep
// runs them (rows along x, then each output row from the rows around it).
void restore_separable(const FilterParams& p, int w, int h, const float* const mean[3],
                       const float* const pre[3], float* const out[3]) {
  const std::vector<float> g = restore_taps(p);
  const int R = p.restore_radius();
  const std::vector<float> nx = restore_norms(g, w), ny = restore_norms(g, h);
  std::vector<float> ex(size_t(w) * h), lv(size_t(w) * h), e(static_cast<size_t>(w)),
      l(static_cast<size_t>(w));
  std::vector<bool> live(static_cast<size_t>(h));
  for (int y = 0; y < h; ++y) {
    for (int x = 0; x < w; ++x) {
      const size_t i = size_t(y) * w + x;
      e[x] = l[x] = 0.0f;
      for (int c = 0; c < 3; ++c) {
        e[x] += restore_excess(mean[c][i], pre[c][i]);
        l[x] += pre[c][i];
      }
    }
    live[y] = restore_row(g, nx.data(), e.data(), w, ex.data() + size_t(y) * w);
    EXPECT_TRUE(restore_row(g, nx.data(), l.data(), w, lv.data() + size_t(y) * w));
  }
  std::vector<const float*> re(size_t(2 * R + 1)), rl(size_t(2 * R + 1));
  std::vector<float> se(static_cast<size_t>(w)), so(static_cast<size_t>(w));
  for (int y = 0; y < h; ++y) {
    for (int d = -R; d <= R; ++d) {
      const bool in = y + d >= 0 && y + d < h;
      re[d + R] = in && live[y + d] ? ex.data() + size_t(y + d) * w : nullptr;
      rl[d + R] = in ? lv.data() + size_t(y + d) * w : nullptr;
    }
    const float* p3[3] = {pre[0] + size_t(y) * w, pre[1] + size_t(y) * w, pre[2] + size_t(y) * w};
    float* o3[3] = {out[0] + size_t(y) * w, out[1] + size_t(y) * w, out[2] + size_t(y) * w};
    restore_finish_row(g, ny[y], re.data(), rl.data(), p3, w, o3, se.data(), so.data());
  }
}
}  // namespace

TEST(Restore, SeparableStepsMatchTheReference) {
  // Noise with bright specks the "filter" (pre) left out, near the borders too.
  const int w = 53, h = 41;
  std::mt19937 rng(7);
  std::uniform_real_distribution<float> u(0.0f, 1.0f);
  std::vector<float> a(3 * w * h), q(3 * w * h), o1(3 * w * h), o2(3 * w * h);
  for (size_t i = 0; i < a.size(); ++i) {
    q[i] = 0.3f * u(rng);
    a[i] = u(rng) < 0.05f ? std::min(1.0f, 0.9f * u(rng) + 4.0f * q[i]) : q[i] + 0.01f * u(rng);
  }
  a[0] = 1.0f;  // a corner
  const float* av[3] = {a.data(), a.data() + w * h, a.data() + 2 * w * h};
  const float* pv[3] = {q.data(), q.data() + w * h, q.data() + 2 * w * h};
  float* r1[3] = {o1.data(), o1.data() + w * h, o1.data() + 2 * w * h};
  float* r2[3] = {o2.data(), o2.data() + w * h, o2.data() + 2 * w * h};
  for (float sigma : {8.0f, 2.5f, 0.4f}) {
    FilterParams p;
    p.restore_sigma = sigma;
    restore_reference(p, w, h, av, pv, r1);
    restore_separable(p, w, h, av, pv, r2);
    double worst = 0.0, changed = 0.0;
    for (size_t i = 0; i < o1.size(); ++i) {
      worst = std::max(worst, double(std::abs(o1[i] - o2[i])));
      changed += o1[i] != q[i];
    }
    EXPECT_LT(worst, 2e-6) << "sigma " << sigma;
    // the spread reached most pixels (at sigma 0.4, the specks and their 8 neighbours)
    EXPECT_GT(changed, (sigma > 1.0f ? 0.5 : 0.2) * o1.size()) << "sigma " << sigma;
  }
}

TEST(Restore, LeavesOutWhereTheFeatureLedCandidateWasTaken) {
  // 4 passes of 0.05, pass 0 at 3.3 in pixel 5 (1 in LDR): the passes' mean 0.2875 against an
  // output of 0.05 is an excess the restore stage puts back, unless pixel 5's output is the
  // feature-led candidate's (a normalised mean of the passes' mean colour: it took nothing out).
  const int w = 16;
  std::vector<PlanarImage> imgs;
  for (int j = 0; j < 4; ++j) {
    PlanarImage img(Region::of_size(w, 1), ChannelSet::of_groups({ChannelGroup::Color}));
    for (Channel c : {Channel::R, Channel::G, Channel::B})
      for (int x = 0; x < w; ++x) img.at(c, x, 0) = j == 0 && x == 5 ? 3.3f : 0.05f;
    imgs.push_back(std::move(img));
  }
  const auto views = views_of(imgs, std::vector<Shift>(4));
  std::vector<float> pre(static_cast<size_t>(w), 0.05f), ex(w), lv(w), sum(w), cnt(w);
  const float* o[3] = {pre.data(), pre.data(), pre.data()};
  std::vector<unsigned char> led(static_cast<size_t>(w), 0);
  restore_inputs_row(views, 1.0f, 0, 0, w, o, led.data(), ex.data(), lv.data(), sum.data(),
                     cnt.data());
  EXPECT_NEAR(ex[5], 3.0f * (0.2875f - 0.05f), 1e-5f);
  EXPECT_EQ(ex[4], 0.0f);
  led[5] = 1;
  restore_inputs_row(views, 1.0f, 0, 0, w, o, led.data(), ex.data(), lv.data(), sum.data(),
                     cnt.data());
  EXPECT_EQ(ex[5], 0.0f);
  EXPECT_NEAR(lv[5], 0.15f, 1e-6f);  // its output still counts in the level the excess is shared by
  restore_inputs_row(views, 1.0f, 0, 0, w, o, nullptr, ex.data(), lv.data(), sum.data(),
                     cnt.data());
  EXPECT_GT(ex[5], 0.0f);  // no mask: every pixel's excess
  // The reference likewise: the image stays as it was with pixel 5 marked, gains without.
  std::vector<float> mean(static_cast<size_t>(w), 0.05f), out1(3 * w), out2(3 * w);
  mean[5] = 0.2875f;
  const float* mv[3] = {mean.data(), mean.data(), mean.data()};
  float* r1[3] = {out1.data(), out1.data() + w, out1.data() + 2 * w};
  float* r2[3] = {out2.data(), out2.data() + w, out2.data() + 2 * w};
  FilterParams p;
  restore_reference(p, w, 1, mv, o, r1, led.data());
  restore_reference(p, w, 1, mv, o, r2);
  for (int i = 0; i < 3 * w; ++i) EXPECT_EQ(out1[size_t(i)], 0.05f) << i;
  EXPECT_GT(out2[5], 0.05f);
}

TEST(Restore, PutsBackWhatTheFilterTookOutAndNothingElse) {
  // A flat 0.1 the filter kept, one pixel whose average 0.9 it took down to 0.1: the 0.8 is spread
  // around it and added, all of it (away from the borders the normalised weights sum to 1).
  const int w = 64, h = 64;
  std::vector<float> a(3 * w * h, 0.1f), q(3 * w * h, 0.1f), o(3 * w * h);
  const size_t centre = size_t(32) * w + 30;
  for (int c = 0; c < 3; ++c) a[size_t(c) * w * h + centre] = 0.9f;
  // Where the average is near the output (0.25 against 0.1: under 3 x 0.1 + 0.02), nothing.
  a[size_t(5) * w + 5] = 0.25f;
  const float* av[3] = {a.data(), a.data() + w * h, a.data() + 2 * w * h};
  const float* pv[3] = {q.data(), q.data() + w * h, q.data() + 2 * w * h};
  float* ov[3] = {o.data(), o.data() + w * h, o.data() + 2 * w * h};
  FilterParams p;
  restore_separable(p, w, h, av, pv, ov);
  for (int c = 0; c < 3; ++c) {
    double added = 0.0;
    for (int i = 0; i < w * h; ++i) added += double(ov[c][i]) - double(pv[c][i]);
    EXPECT_NEAR(added, 0.8, 1e-3);  // float sums of 0.1 + a little
    EXPECT_GT(ov[c][centre], 0.1f + 0.8f / (2.0f * 3.1416f * 64.0f) * 0.99f);
    EXPECT_EQ(ov[c][size_t(5) * w + 5], ov[c][size_t(5) * w + 6]);  // 0.25 left no mark
  }
  // Off: the output itself.
  p.restore_sigma = 0.0f;
  EXPECT_EQ(p.restore_radius(), 0);
  EXPECT_FLOAT_EQ(restore_excess(0.9f, 0.1f), 0.8f);
  EXPECT_EQ(restore_excess(0.3f, 0.1f), 0.0f);
}

namespace {
// A wall of two flat surfaces meeting at a crease (normals differ) under noise whose blotches
// are a few pixels across (white noise smoothed over (2 reach + 1)^2 pixels, per pass) and a
// little white noise; the left surface holds a checker of one-pixel squares where `detail` is set.
std::vector<PlanarImage> blotch_passes(int K, int W, int H, float blotch, float white, bool detail,
                                       unsigned seed, std::vector<float>* truth, int reach = 2) {
  std::mt19937 rng(seed);
  std::normal_distribution<float> noise(0.0f, 1.0f);
  const Region image = Region::of_size(W, H);
  auto colour = [&](int x, int y) {
    if (x >= W * 2 / 3) return 0.6f;
    return detail ? ((x + y) % 2 ? 0.2f : 0.5f) : 0.3f;
  };
  truth->assign(size_t(image.area()), 0.0f);
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x) (*truth)[size_t(y) * W + x] = colour(x, y);
  std::vector<PlanarImage> imgs;
  for (int j = 0; j < K; ++j) {
    std::vector<float> n(size_t(image.area())), s(n.size(), 0.0f);
    for (float& v : n) v = noise(rng);
    for (int y = 0; y < H; ++y)
      for (int x = 0; x < W; ++x) {
        for (int dy = -reach; dy <= reach; ++dy)
          for (int dx = -reach; dx <= reach; ++dx)
            s[size_t(y) * W + x] +=
                n[size_t(std::clamp(y + dy, 0, H - 1)) * W + size_t(std::clamp(x + dx, 0, W - 1))];
      }
    PlanarImage img(image, ChannelSet::of_groups({ChannelGroup::Color, ChannelGroup::Normal}));
    for (int y = 0; y < H; ++y)
      for (int x = 0; x < W; ++x) {
        // (the box sum of (2 reach + 1)^2 unit normals has a standard deviation of 2 reach + 1)
        const float v =
            colour(x, y) *
            (1.0f + blotch * s[size_t(y) * W + x] / float(2 * reach + 1) + white * noise(rng));
        for (Channel c : {Channel::R, Channel::G, Channel::B}) img.at(c, x, y) = v;
        const bool left = x < W * 2 / 3;
        img.at(Channel::NX, x, y) = left ? 1.0f : 0.0f;
        img.at(Channel::NY, x, y) = 0.0f;
        img.at(Channel::NZ, x, y) = left ? 0.0f : 1.0f;
      }
    imgs.push_back(std::move(img));
  }
  return imgs;
}

// The coarse level as the sweep runs it: coarse_tile over every coarse pixel (four regions: with
// p's levels below nested in it), coarse_delta_row per coarse row, coarse_compose_row per row.
void coarse_fast(const FilterParams& p, const std::vector<PassView>& views, Features f,
                 const Region& image, const Out& pre, Out& out) {
  const int W = image.width(), H = image.height();
  const Region ci = coarse_image(image);
  const size_t cn = size_t(ci.area());
  std::vector<float> planes(10 * cn);
  auto plane = [&](int k, int Y) {
    return planes.data() + size_t(k) * cn + size_t(Y) * ci.width();
  };
  CoarseOut co;
  for (int k = 0; k < 3; ++k) co.rgb[k] = plane(k, 0);
  co.var = plane(9, 0);
  co.stride = size_t(ci.width());
  // four quarters of the image as the fine regions, split at an even row and an odd column (the
  // results must not depend on it)
  const int half = (H / 4) * 2, mid = W / 2 + 1 - (W / 2) % 2;
  for (const Region r : {Region{0, 0, mid, half}, Region{mid, 0, W, half}, Region{0, half, mid, H},
                         Region{mid, half, W, H}}) {
    const Region c = coarse_of(image, r);
    CoarseOut o = co;
    for (int k = 0; k < 3; ++k) o.rgb[k] = plane(k, c.y0) + c.x0;
    o.var = plane(9, c.y0) + c.x0;
    coarse_tile(p, views, f, image, r, o);
  }
  for (int Y = 0; Y < ci.height(); ++Y) {
    const float* f0[3] = {pre.p[0].data() + size_t(2 * Y) * W, pre.p[1].data() + size_t(2 * Y) * W,
                          pre.p[2].data() + size_t(2 * Y) * W};
    const bool two = 2 * Y + 1 < H;
    const float* f1[3] = {f0[0] + W, f0[1] + W, f0[2] + W};
    const float* c[3] = {plane(0, Y), plane(1, Y), plane(2, Y)};
    float* d[3] = {plane(3, Y), plane(4, Y), plane(5, Y)};
    float* l[3] = {plane(6, Y), plane(7, Y), plane(8, Y)};
    coarse_delta_row(p, W, f0, two ? f1 : nullptr, c, plane(9, Y), d, l);
  }
  for (int y = 0; y < H; ++y) {
    int ys[2];
    coarse_around(y, H, ys);
    const float *dr[2][3], *lr[2][3];
    for (int r = 0; r < 2; ++r)
      for (int k = 0; k < 3; ++k) {
        dr[r][k] = plane(3 + k, ys[r]);
        lr[r][k] = plane(6 + k, ys[r]);
      }
    const float* in[3] = {pre.p[0].data() + size_t(y) * W, pre.p[1].data() + size_t(y) * W,
                          pre.p[2].data() + size_t(y) * W};
    float* o3[3] = {out.p[0].data() + size_t(y) * W, out.p[1].data() + size_t(y) * W,
                    out.p[2].data() + size_t(y) * W};
    coarse_compose_row(W, y, in, dr, lr, o3);
  }
}
// coarse_fast into `fast`, and its largest difference from coarse_reference on the same output.
float coarse_fast_off_reference(const FilterParams& p, const std::vector<PassView>& views,
                                Features f, const Region& image, const Out& pre, Out& fast) {
  coarse_fast(p, views, f, image, pre, fast);
  Out ref(image);
  const float* pp[3] = {pre.p[0].data(), pre.p[1].data(), pre.p[2].data()};
  float* rp[3] = {ref.p[0].data(), ref.p[1].data(), ref.p[2].data()};
  coarse_reference(p, views, f, image, pp, rp);
  return max_diff(fast, ref);
}
}  // namespace

// coarse_compose_row against its definition, pixel by pixel (the bilinear weights of the two
// coarse pixels on either side, coarse_around, each times its guide weight): the same bits at
// widths around its runs of 128 intervals (256 fine pixels) and at the ends, in place and not.
TEST(CoarseLevel, ComposeRowIsItsDefinitionAtEveryWidth) {
  std::mt19937 rng(11);
  std::uniform_real_distribution<float> u(0.0f, 1.0f), s(-0.05f, 0.05f);
  for (const int W : {1, 2, 3, 4, 5, 255, 256, 257, 258, 259, 513, 600}) {
    const int cw = (W + 1) / 2;
    for (const int fy : {0, 1}) {
      std::vector<float> pre(3 * size_t(W)), d(6 * size_t(cw)), l(6 * size_t(cw));
      for (auto& v : pre) v = u(rng);
      for (auto& v : d) v = u(rng);
      for (auto& v : l) v = s(rng);
      const float* pr[3] = {pre.data(), pre.data() + W, pre.data() + 2 * W};
      const float *dr[2][3], *lr[2][3];
      for (int r = 0; r < 2; ++r)
        for (int c = 0; c < 3; ++c) {
          dr[r][c] = d.data() + size_t(3 * r + c) * cw;
          lr[r][c] = l.data() + size_t(3 * r + c) * cw;
        }
      std::vector<float> want(3 * size_t(W));
      const float wy1 = fy % 2 == 0 ? 0.75f : 0.25f, wy0 = 1.0f - wy1;
      const float inv_s2 = 1.0f / (FilterParams::kCoarseGuide * FilterParams::kCoarseGuide);
      for (int x = 0; x < W; ++x) {
        const float wx1 = x % 2 == 0 ? 0.75f : 0.25f, wx0 = 1.0f - wx1;
        int xs[2];
        coarse_around(x, W, xs);
        float acc[3] = {0.0f, 0.0f, 0.0f};
        for (int r = 0; r < 2; ++r)
          for (int q = 0; q < 2; ++q) {
            const int X = xs[q];
            const float b = (r == 0 ? wy0 : wy1) * (q == 0 ? wx0 : wx1);
            float dist = 0.0f;
            for (int c = 0; c < 3; ++c) {
              const float dq = dr[r][c][X], e = pr[c][x] - dq;
              dist += e * e / (dq * dq + 0.01f);
            }
            const float a = dist * inv_s2, w = a < 87.0f ? b * detail::exp_neg(a) : 0.0f;
            for (int c = 0; c < 3; ++c) acc[c] += w * lr[r][c][X];
          }
        for (int c = 0; c < 3; ++c)
          want[size_t(c) * W + x] = std::clamp(pr[c][x] + acc[c], 0.0f, 1.0f);
      }
      std::vector<float> got(3 * size_t(W), -1.0f);
      float* go[3] = {got.data(), got.data() + W, got.data() + 2 * W};
      coarse_compose_row(W, fy, pr, dr, lr, go);
      ASSERT_EQ(got, want) << "W = " << W << ", row " << fy;
      std::vector<float> io = pre;  // in place, as the sweep composes
      float* io3[3] = {io.data(), io.data() + W, io.data() + 2 * W};
      const float* ioc[3] = {io3[0], io3[1], io3[2]};
      coarse_compose_row(W, fy, ioc, dr, lr, io3);
      ASSERT_EQ(io, want) << "in place, W = " << W << ", row " << fy;
      // Ranges of the row (as the second level composes a tile's columns), from pointers at
      // their first pixel and coarse column: the same bits.
      for (const int x0 : {0, 1, 2, 3, 130, 257})
        for (const int x1 : {x0 + 1, x0 + 2, x0 + 5, x0 + 260, W}) {
          if (x0 >= W || x1 > W || x1 <= x0) continue;
          int lo[2];
          coarse_around(x0, W, lo);
          const int X0 = lo[0];
          const float* rp[3] = {pr[0] + x0, pr[1] + x0, pr[2] + x0};
          const float *rd[2][3], *rl[2][3];
          for (int r = 0; r < 2; ++r)
            for (int c = 0; c < 3; ++c) {
              rd[r][c] = dr[r][c] + X0;
              rl[r][c] = lr[r][c] + X0;
            }
          std::vector<float> part(3 * size_t(x1 - x0), -1.0f);
          float* po[3] = {part.data(), part.data() + (x1 - x0), part.data() + 2 * (x1 - x0)};
          coarse_compose_range(W, fy, x0, x1, rp, X0, rd, rl, po);
          for (int c = 0; c < 3; ++c)
            for (int x = x0; x < x1; ++x)
              ASSERT_EQ(po[c][x - x0], want[size_t(c) * W + x])
                  << "W = " << W << ", range " << x0 << ".." << x1 << ", x = " << x;
        }
    }
  }
}

TEST(CoarseLevel, TakesTheBlotchesOutOfAFlatWallAndLeavesCleanDetailAlone) {
  // The radius-3 window averages over blotches as large as itself; at half resolution the same
  // window reaches twice as far. Where the passes are clean, C and D differ by more than their
  // noise explains and the output stays as it was. The fast path (two fine regions, rows) is
  // coarse_reference's on every case, whatever the image's parity.
  const int K = 4;
  const Features f{false, true, false};
  FilterParams p;
  p.restore_sigma = 0.0f;
  p.coarse_levels = 1;  // one level here; two in CoarseLevel.ASecondLevelIsItsReference
  for (const auto& [W, H] : {std::pair{60, 40}, std::pair{61, 39}}) {
    const Region image = Region::of_size(W, H);
    double flat_on = 0, flat_off = 0, crease_on = 0, crease_off = 0, det_on = 0, det_off = 0;
    for (unsigned seed = 1; seed <= 3; ++seed) {
      for (const bool detail : {false, true}) {
        std::vector<float> truth;
        const auto imgs = blotch_passes(K, W, H, detail ? 0.002f : 0.08f, detail ? 0.001f : 0.03f,
                                        detail, seed, &truth);
        const auto views = views_of(imgs, std::vector<PassShift>(size_t(K)));
        Out pre(image), fast(image);
        adaptive_tile(p, views, f, image, pre.tile);
        EXPECT_LE(coarse_fast_off_reference(p, views, f, image, pre, fast), 1e-5f)
            << W << " " << seed << " " << detail;
        const int crease = W * 2 / 3;
        if (detail) {
          det_on += mse_columns(fast, truth, W, 0, crease);
          det_off += mse_columns(pre, truth, W, 0, crease);
        } else {
          flat_on += mse_columns(fast, truth, W, 0, crease - 3);
          flat_off += mse_columns(pre, truth, W, 0, crease - 3);
          crease_on += mse_columns(fast, truth, W, crease - 3, crease + 3);
          crease_off += mse_columns(pre, truth, W, crease - 3, crease + 3);
        }
      }
    }
    // (0.65x and 0.64x here; next to the crease 0.76x and 0.89x; the checker the same bits)
    EXPECT_LT(flat_on, 0.75 * flat_off) << flat_on << " " << flat_off;
    EXPECT_LT(crease_on, 1.05 * crease_off) << crease_on << " " << crease_off;
    EXPECT_LT(det_on, 1.02 * det_off) << det_on << " " << det_off;
  }
}

TEST(CoarseLevel, TheGateMeasuresStrataPassesNoiseWithinTheirCells) {
  // 4 strata passes, two cells of two: vertical lines two pixels wide (one coarse pixel) that
  // one cell's half of the pixel sees (0.9 there, 0.5 in the other cell's passes) on a grey wall,
  // and a little noise of each pass's own. Between the cells the passes differ by the lines, which
  // is no noise: measured within the cells, the gate's variance leaves the output on the lines as
  // it was, and the fast path is coarse_reference's. Measured over all passes (the same passes
  // numbered as no cell's) it took the lines for noise and put the coarse level's blur on them.
  // After 3 of the 4 passes (one cell of two with a pair: too little of the pixel to measure its
  // noise by) and after 2, one per cell (the first round), the first round's detail rule tells
  // the lines from noise in the variance over all passes.
  const int K = 4, W = 63, H = 40;  // the last line 4 pixels from the border (the rule's reach)
  const Region image = Region::of_size(W, H);
  const Features f{false, false, false};
  FilterParams p;
  p.restore_sigma = 0.0f;
  p.coarse_levels = 1;
  std::vector<PassShift> strata, none;
  for (int j = 0; j < K; ++j) {
    strata.push_back(pass_shift(ShiftScheme::Strata, j, K, 0));
    none.push_back(strata.back());
    none.back().cell = -1;
  }
  std::map<int, int> cells;
  for (const PassShift& s : strata) ++cells[s.cell];
  ASSERT_EQ(cells, (std::map<int, int>{{0, 2}, {1, 2}}));
  ASSERT_NE(strata[0].cell, strata[1].cell);  // the first 3 passes: one cell with two
  auto line = [](int x) { return x % 8 == 2 || x % 8 == 3; };
  std::mt19937 rng(5);
  std::uniform_real_distribution<float> u(-0.002f, 0.002f);
  std::vector<float> noise(size_t(K) * W * H);
  for (float& v : noise) v = u(rng);
  const auto imgs = grey_passes(K, W, H, [&](int j, int x, int y) {
    const float n = noise[(size_t(j) * H + size_t(y)) * W + size_t(x)];
    return (line(x) && strata[size_t(j)].cell == 0 ? 0.9f : 0.5f) + n;
  });
  // the coarse level's largest and mean change of the lines' pixels (R), its fast path checked
  auto moved = [&](const std::vector<PassView>& views, double* mean) {
    Out pre(image), out(image);
    adaptive_tile(p, views, f, image, pre.tile);
    EXPECT_LE(coarse_fast_off_reference(p, views, f, image, pre, out), 1e-5f);
    double most = 0.0, sum = 0.0;
    int n = 0;
    for (int y = 0; y < H; ++y)
      for (int x = 0; x < W; ++x) {
        if (!line(x)) continue;
        const double d =
            std::abs(out.p[0][size_t(y) * W + size_t(x)] - pre.p[0][size_t(y) * W + size_t(x)]);
        most = std::max(most, d);
        sum += d;
        ++n;
      }
    *mean = sum / n;
    return most;
  };
  const auto sv = views_of(imgs, strata), nv = views_of(imgs, none);
  const std::vector<PassView> three(sv.begin(), sv.begin() + 3);
  double within = 0.0, across = 0.0, first3 = 0.0;
  EXPECT_LT(moved(sv, &within), 0.002) << within;
  moved(nv, &across);
  EXPECT_GT(across, 0.01);
  EXPECT_LT(moved(three, &first3), 0.002) << first3;
  // The first 2 passes, one per cell (the first round): the lines continue along their columns,
  // so the first round's detail rule takes their spread for detail, not noise, there too.
  const std::vector<PassView> first(sv.begin(), sv.begin() + 2),
      first_none(nv.begin(), nv.begin() + 2);
  double first2 = 0.0, first2_none = 0.0;
  EXPECT_LT(moved(first, &first2), 0.002) << first2;
  moved(first_none, &first2_none);
  EXPECT_GT(first2_none, 0.01);
}

TEST(CoarseLevel, ASecondLevelIsItsReferenceAndTakesOutMoreOfTheLowFrequencies) {
  // Strong noise per pixel with small blotches (white noise over 3x3 pixels): what the half
  // resolution's filter leaves of its low frequencies reaches further than its window, and a
  // second level at a quarter of the resolution takes out more, and leaves the crease as it is.
  // The fast path (four regions, the second level nested in coarse_tile) is coarse_reference's
  // (nested by its own recursion), whatever the image's parity.
  const int K = 4;
  const Features f{false, true, false};
  FilterParams p;
  p.restore_sigma = 0.0f;
  for (const auto& [W, H] : {std::pair{96, 64}, std::pair{97, 63}}) {
    const Region image = Region::of_size(W, H);
    double flat[3] = {0, 0, 0}, crease[3] = {0, 0, 0};
    for (unsigned seed = 1; seed <= 3; ++seed) {
      std::vector<float> truth;
      const auto imgs = blotch_passes(K, W, H, 0.1f, 0.3f, false, seed, &truth, 1);
      const auto views = views_of(imgs, std::vector<PassShift>(size_t(K)));
      Out pre(image);
      adaptive_tile(p, views, f, image, pre.tile);
      for (const int levels : {1, 2, 3}) {  // (3: the nesting twice, against the reference)
        p.coarse_levels = levels;
        Out fast(image);
        EXPECT_LE(coarse_fast_off_reference(p, views, f, image, pre, fast), 1e-5f)
            << W << " " << seed << " " << levels;
        // Over the whole image each level filters its whole coarse image, counted for the taps.
        const Region ci = coarse_image(image);
        std::vector<float> cbuf(4 * size_t(ci.area()));
        CoarseOut co;
        for (int k = 0; k < 3; ++k) co.rgb[k] = cbuf.data() + size_t(k) * ci.area();
        co.var = cbuf.data() + 3 * size_t(ci.area());
        co.stride = size_t(ci.width());
        double want = 0;
        Region level = image;
        for (int l = 0; l < levels; ++l) want += double((level = coarse_image(level)).area());
        EXPECT_EQ(coarse_tile(p, views, f, image, image, co).coarse_pixels, want) << levels;
        const int c = W * 2 / 3;
        flat[levels - 1] += mse_columns(fast, truth, W, 0, c - 3);
        crease[levels - 1] += mse_columns(fast, truth, W, c - 3, c + 3);
      }
    }
    // (0.77x and 0.78x here)
    EXPECT_LT(flat[1], 0.85 * flat[0]) << flat[1] << " " << flat[0];
    EXPECT_LT(crease[1], 1.05 * crease[0]) << crease[1] << " " << crease[0];
  }
}

TEST(CoarseLevel, PassesThatAgreeEverywhereFormNoCoarseOutputAndChangeNothing) {
  // Every pass with every pixel's colour (a region of one colour, a light that clips): V is 0, so
  // the gate leaves the output as it is and coarse_tile does not form C; without the shortcut it
  // does, and the output is the same bits.
  const int W = 40, H = 20, K = 3;
  const Region image = Region::of_size(W, H);
  std::vector<PlanarImage> imgs;
  for (int j = 0; j < K; ++j) {
    PlanarImage img(image, ChannelSet::of_groups({ChannelGroup::Color, ChannelGroup::Normal}));
    for (int y = 0; y < H; ++y)
      for (int x = 0; x < W; ++x) {
        // a ramp that every pass agrees on, and a light over 1 in the right half
        const float v = x < W / 2 ? 0.01f * float(x + y) : 3.0f + float(j);
        for (Channel c : {Channel::R, Channel::G, Channel::B}) img.at(c, x, y) = v;
        img.at(Channel::NZ, x, y) = 1.0f;
      }
    imgs.push_back(std::move(img));
  }
  const auto views = views_of(imgs, std::vector<PassShift>(size_t(K)));
  const Features f{false, true, false};
  for (const bool shortcuts : {true, false}) {
    FilterParams p;
    p.restore_sigma = 0.0f;
    p.shortcuts = shortcuts;
    Out pre(image), out(image);
    adaptive_tile(p, views, f, image, pre.tile);
    std::vector<float> c(4 * size_t(coarse_image(image).area()), -1.0f);
    CoarseOut co;
    for (int k = 0; k < 3; ++k) co.rgb[k] = c.data() + size_t(k) * coarse_image(image).area();
    co.var = c.data() + 3 * size_t(coarse_image(image).area());
    co.stride = size_t(coarse_image(image).width());
    EXPECT_EQ(coarse_tile(p, views, f, image, image, co).constant_colour, shortcuts);
    coarse_fast(p, views, f, image, pre, out);
    for (int k = 0; k < 3; ++k) EXPECT_EQ(out.p[k], pre.p[k]) << shortcuts;
  }
}
