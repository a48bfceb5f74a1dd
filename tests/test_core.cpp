#include <gtest/gtest.h>

#include <algorithm>
#include <bit>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <set>
#include <string>
#include <thread>
#include <vector>

#if defined(__GLIBC__)
#include <malloc.h>
#endif

#include "core/alloc.h"
#include "core/channels.h"
#include "core/pass_meta.h"
#include "core/region.h"

using namespace shiftstack;

TEST(Hammersley, MatchesThePaperFormulaForFourPasses) {
  const Shift expect[4] = {{-0.375f, -0.5f}, {-0.125f, 0.0f}, {0.125f, -0.25f}, {0.375f, 0.25f}};
  for (int j = 0; j < 4; ++j) {
    EXPECT_FLOAT_EQ(hammersley_shift(j, 4).x, expect[j].x) << j;
    EXPECT_FLOAT_EQ(hammersley_shift(j, 4).y, expect[j].y) << j;
  }
}

TEST(Hammersley, IsStratifiedInBothAxes) {
  for (int n : {2, 4, 8, 16, 64, 256}) {
    std::set<int> xs, ys;
    for (int j = 0; j < n; ++j) {
      const Shift s = hammersley_shift(j, n);
      ASSERT_GE(s.x, -0.5f);
      ASSERT_LT(s.x, 0.5f);
      ASSERT_GE(s.y, -0.5f);
      ASSERT_LT(s.y, 0.5f);
      xs.insert(int((s.x + 0.5) * n));
      ys.insert(int((s.y + 0.5) * n));
    }
    EXPECT_EQ(int(xs.size()), n) << "x strata, n=" << n;
    EXPECT_EQ(int(ys.size()), n) << "y strata, n=" << n;
  }
}

// The centred set: the paper's points with y moved to a zero mean (within 0.005 px where N is not
// a power of 2), in the same square; for N a power of 2 each point at the centre of its y stratum
// (as x is), that is the paper's y + 1/(2N); and one pass is not shifted at all.
TEST(Hammersley, CentredSetHasZeroMeanForEveryPassCount) {
  const Shift four[4] = {
      {-0.375f, -0.375f}, {-0.125f, 0.125f}, {0.125f, -0.125f}, {0.375f, 0.375f}};
  for (int j = 0; j < 4; ++j) EXPECT_EQ(hammersley_centred_shift(j, 4), four[j]) << j;
  EXPECT_EQ(hammersley_centred_shift(0, 1), Shift{});
  for (int n = 1; n <= 4096; n += (n < 300 ? 1 : 97)) {
    double mx = 0, my = 0;
    for (int j = 0; j < n; ++j) {
      const Shift s = hammersley_centred_shift(j, n);
      ASSERT_GE(s.x, -0.5f) << n;
      ASSERT_LT(s.x, 0.5f) << n;
      ASSERT_GE(s.y, -0.5f) << n;
      ASSERT_LT(s.y, 0.5f) << n;
      EXPECT_EQ(s.x, hammersley_shift(j, n).x);
      mx += s.x;
      my += s.y;
    }
    EXPECT_NEAR(mx / n, 0.0, 1e-6) << n;
    EXPECT_NEAR(my / n, 0.0, (n & (n - 1)) == 0 ? 1e-6 : 0.005) << n;
  }
  for (int n : {2, 8, 64, 1024}) {
    double paper = 0;
    for (int j = 0; j < n; ++j) {
      EXPECT_FLOAT_EQ(hammersley_centred_shift(j, n).y, hammersley_shift(j, n).y + 0.5f / n);
      paper += hammersley_shift(j, n).y;
    }
    EXPECT_NEAR(paper / n, -0.5 / n, 1e-6) << n;  // what the centring takes away
  }
  EXPECT_EQ(pass_shift(ShiftScheme::HammersleyCentred, 3, 8, 42), hammersley_centred_shift(3, 8));
  ShiftScheme sc;
  ASSERT_TRUE(parse_shift_scheme("hammersley-centred", &sc));
  EXPECT_EQ(sc, ShiftScheme::HammersleyCentred);
  EXPECT_STREQ(shift_scheme_name(sc), "hammersley-centred");
}

// Strata: N/2 cells, two passes each (the first N/2 passes take every cell once, the next N/2
// again in the same order; for N odd the last pass takes the whole pixel, unshifted), tile the
// pixel: their shifts are the centres of a grid of cells of the footprint's size, so the shifts
// average to 0; for a power-of-2 cell count the first 2^m cells (the first passes) spread as a
// (0,m,2)-net's points do.
TEST(Strata, CellsTileThePixelInPairsAndTheFirstOnesSpread) {
  for (int n = 1; n <= 256; ++n) {
    const int cells = strata_cells(n);
    EXPECT_EQ(cells, std::max(1, n / 2)) << n;
    const StrataGrid g = strata_grid(cells);
    ASSERT_EQ(g.nx * g.ny, cells) << n;
    ASSERT_GE(g.nx, g.ny) << n;
    const Shift fp = strata_footprint(0, n);
    EXPECT_FLOAT_EQ(fp.x, 1.0f / g.nx);
    EXPECT_FLOAT_EQ(fp.y, 1.0f / g.ny);
    std::set<std::pair<int, int>> seen;
    double mx = 0, my = 0;
    for (int j = 0; j < n; ++j) {
      const PassShift p = pass_shift(ShiftScheme::Strata, j, n, 0);
      EXPECT_EQ(p.constant, strata_shift(j, n));
      EXPECT_EQ(p.footprint, strata_footprint(j, n));
      EXPECT_EQ(p.cell, strata_cell(j, n));
      if (n >= 5 && n % 2 == 1 && j == n - 1) {  // the odd one out: the whole pixel
        EXPECT_EQ(p.cell, -1);
        EXPECT_EQ(p.constant, Shift{});
        EXPECT_EQ(p.footprint, (Shift{1.0f, 1.0f}));
        continue;
      }
      EXPECT_EQ(p.cell, cells == 1 ? 0 : j % cells);
      EXPECT_EQ(p.footprint, fp);
      // the shift is a cell's centre
      const double cx = (p.constant.x + 0.5) * g.nx - 0.5, cy = (p.constant.y + 0.5) * g.ny - 0.5;
      ASSERT_NEAR(cx, std::round(cx), 1e-4) << n << " " << j;
      ASSERT_NEAR(cy, std::round(cy), 1e-4) << n << " " << j;
      ASSERT_GE(cx, -1e-4);
      ASSERT_LT(cx, g.nx - 1 + 1e-4);
      ASSERT_GE(cy, -1e-4);
      ASSERT_LT(cy, g.ny - 1 + 1e-4);
      const auto cell = std::make_pair(int(std::lround(cx)), int(std::lround(cy)));
      if (j >= cells)  // the pair's second pass (or n <= 3's third): its first one's cell
        EXPECT_EQ(p.constant, strata_shift(j - cells, n)) << n << " " << j;
      else
        EXPECT_TRUE(seen.insert(cell).second) << "cell taken twice: n " << n << " pass " << j;
      mx += p.constant.x;
      my += p.constant.y;
    }
    EXPECT_EQ(int(seen.size()), cells) << n;
    EXPECT_NEAR(mx / n, 0.0, 1e-6) << n;
    EXPECT_NEAR(my / n, 0.0, 1e-6) << n;
  }
  // 16 cells (32 passes): the first 4 cells are one per quadrant, the first 8 one per 1/4 x 1/2
  for (int m : {2, 3}) {
    std::set<std::pair<int, int>> q;
    for (int c = 0; c < (1 << m); ++c) {
      const Shift s = strata_shift(c, 32);
      q.insert({int((s.x + 0.5) * (m == 2 ? 2 : 4)), int((s.y + 0.5) * 2)});
    }
    EXPECT_EQ(int(q.size()), 1 << m) << m;
  }
  // Grids whose sides are not powers of 2 (6 of 12 passes' 3 x 2, 24's 4 x 3, a prime count's
  // p x 1): every prefix of k cells covers at least 2/3 of min(k, nx) columns and of min(k, ny)
  // rows. The column-by-column order before covered k / ny columns (1 of 11 at 242 passes).
  for (int cells = 2; cells <= 128; ++cells) {
    const StrataGrid g = strata_grid(cells);
    std::set<int> cols, rows;
    for (int k = 1; k <= cells; ++k) {
      const Shift s = strata_shift(k - 1, 2 * cells);
      cols.insert(int(std::lround((s.x + 0.5) * g.nx - 0.5)));
      rows.insert(int(std::lround((s.y + 0.5) * g.ny - 0.5)));
      EXPECT_GE(3 * int(cols.size()), 2 * std::min(k, g.nx)) << cells << " cells, first " << k;
      EXPECT_GE(3 * int(rows.size()), 2 * std::min(k, g.ny)) << cells << " cells, first " << k;
    }
  }
  EXPECT_EQ(strata_shift(0, 2), Shift{});  // one cell: the whole pixel
  for (int j = 0; j < 3; ++j) EXPECT_EQ(strata_cell(j, 3), 0);
  EXPECT_EQ(strata_cell(4, 5), -1);
  EXPECT_EQ(strata_footprint(1, 2), (Shift{1.0f, 1.0f}));
  ShiftScheme sc;
  ASSERT_TRUE(parse_shift_scheme("strata", &sc));
  EXPECT_EQ(sc, ShiftScheme::Strata);
  EXPECT_STREQ(shift_scheme_name(sc), "strata");
  PassMeta m;
  m.scheme = ShiftScheme::Strata;
  m.passes = 8;
  m.index = 5;
  m.shift = strata_shift(5, 8);
  EXPECT_EQ(m.pixel_shift(), pass_shift(ShiftScheme::Strata, 5, 8, 0));
  m.scheme = ShiftScheme::HammersleyCentred;
  EXPECT_EQ(m.pixel_shift().cell, -1);
  EXPECT_EQ(m.pixel_shift().footprint, (Shift{1.0f, 1.0f}));
}

TEST(Hammersley, NoneSchemeGivesZeroShift) {
  for (int j = 0; j < 8; ++j) EXPECT_EQ(pass_shift(ShiftScheme::None, j, 8, 7), PassShift());
}

TEST(Sobol, FirstPointsOfTheUnscrambledSequence) {
  // (0,2)-sequence: (vdC(i), Pascal(i)); values as fractions of 2^32.
  const double k = 4294967296.0;
  const double expect[8][2] = {{0, 0},         {0.5, 0.5},     {0.25, 0.75},   {0.75, 0.25},
                               {0.125, 0.625}, {0.625, 0.125}, {0.375, 0.375}, {0.875, 0.875}};
  for (int i = 0; i < 8; ++i) {
    EXPECT_EQ(sobol_dim0(uint32_t(i)) / k, expect[i][0]) << i;
    EXPECT_EQ(sobol_dim1(uint32_t(i)) / k, expect[i][1]) << i;
  }
}

TEST(Sobol, OwenScrambleIsNested) {
  // Two values that share their top b bits still share exactly their top b bits after the
  // scramble: each output bit depends on the same and higher input bits only.
  uint32_t state = 12345;
  auto next = [&] { return state = state * 1664525u + 1013904223u; };
  for (int t = 0; t < 2000; ++t) {
    const uint32_t seed = next(), u = next();
    const int b = int(next() % 31);
    const uint32_t v =
        u ^ (1u << (31 - b)) ^ (next() >> (b + 1));  // same top b bits, bit b differs
    const uint32_t su = owen_scramble(u, seed), sv = owen_scramble(v, seed);
    EXPECT_EQ(std::countl_zero(su ^ sv), b) << "seed " << seed << " u " << u << " b " << b;
  }
}

TEST(Sobol, FirstPowerOfTwoPointsOfEveryPixelAreAZeroMTwoNet) {
  // For every pixel and m, the first 2^m shifts put exactly one point in each elementary
  // interval of area 2^-m: 2^a columns by 2^(m-a) rows, for every a = 0..m.
  for (uint64_t seed : {0ull, 1ull, 0xdeadbeefull, 0x123456789abcdefull})
    for (int y = 0; y < 10; ++y)
      for (int x = 0; x < 10; ++x)
        for (int m = 1; m <= 10; ++m) {
          const int n = 1 << m;
          for (int a = 0; a <= m; ++a) {
            std::set<std::pair<int, int>> cells;
            for (int j = 0; j < n; ++j) {
              const Shift s = sobol_shift(seed, x, y, j);
              ASSERT_GE(s.x, -0.5f);
              ASSERT_LT(s.x, 0.5f);
              ASSERT_GE(s.y, -0.5f);
              ASSERT_LT(s.y, 0.5f);
              const int cx = std::min((1 << a) - 1, int((double(s.x) + 0.5) * (1 << a)));
              const int cy =
                  std::min((1 << (m - a)) - 1, int((double(s.y) + 0.5) * (1 << (m - a))));
              cells.insert({cx, cy});
            }
            ASSERT_EQ(int(cells.size()), n)
                << "seed " << seed << " pixel " << x << "," << y << " m " << m << " a " << a;
          }
        }
}

TEST(Sobol, ScramblesDifferPerPixelAndSeedAndAreDeterministic) {
  // Pass 0 over 32x32 pixels: spread evenly over [-1/2, 1/2)^2 (4x4 bins of 64 expected), so
  // the pixels do not share one shift; the same inputs give the same bits.
  int bins[16] = {};
  std::set<std::pair<float, float>> distinct;
  for (int y = 0; y < 32; ++y)
    for (int x = 0; x < 32; ++x) {
      const Shift s = sobol_shift(42, x, y, 0);
      EXPECT_EQ(s, sobol_shift(42, x, y, 0));
      distinct.insert({s.x, s.y});
      bins[std::min(3, int((s.x + 0.5f) * 4)) * 4 + std::min(3, int((s.y + 0.5f) * 4))]++;
    }
  EXPECT_EQ(distinct.size(), 1024u);
  for (int b = 0; b < 16; ++b) {
    EXPECT_GT(bins[b], 30) << b;
    EXPECT_LT(bins[b], 100) << b;
  }
  // The row function (vectorised) gives the same bits as the single-pixel one.
  std::vector<float> rx(37), ry(37);
  sobol_shift_row(42, 11, 6, 5, 37, rx.data(), ry.data());
  for (int i = 0; i < 37; ++i) {
    EXPECT_EQ(rx[i], sobol_shift(42, 5 + i, 11, 6).x) << i;
    EXPECT_EQ(ry[i], sobol_shift(42, 5 + i, 11, 6).y) << i;
  }
  int same = 0;
  for (int x = 0; x < 100; ++x) same += sobol_shift(42, x, 3, 5) == sobol_shift(43, x, 3, 5);
  EXPECT_EQ(same, 0);
  // The pass shift of the scheme is per pixel and carries seed and index.
  const PassShift ps = pass_shift(ShiftScheme::Sobol, 5, 16, 42);
  EXPECT_TRUE(ps.per_pixel);
  EXPECT_EQ(ps.at(7, 9), sobol_shift(42, 7, 9, 5));
  EXPECT_EQ(pass_shift(ShiftScheme::Hammersley, 5, 16, 42).at(7, 9), hammersley_shift(5, 16));
  ShiftScheme sc;
  ASSERT_TRUE(parse_shift_scheme("sobol", &sc));
  EXPECT_EQ(sc, ShiftScheme::Sobol);
  EXPECT_STREQ(shift_scheme_name(ShiftScheme::Sobol), "sobol");
}

TEST(RadicalInverse, KnownValues) {
  EXPECT_DOUBLE_EQ(radical_inverse_base2(0), 0.0);
  EXPECT_DOUBLE_EQ(radical_inverse_base2(1), 0.5);
  EXPECT_DOUBLE_EQ(radical_inverse_base2(2), 0.25);
  EXPECT_DOUBLE_EQ(radical_inverse_base2(3), 0.75);
  EXPECT_DOUBLE_EQ(radical_inverse_base2(5), 0.625);
}

TEST(Region, HalfOpenOperations) {
  Region r{2, 3, 10, 7};
  EXPECT_EQ(r.width(), 8);
  EXPECT_EQ(r.height(), 4);
  EXPECT_EQ(r.area(), 32);
  EXPECT_TRUE(r.contains(2, 3));
  EXPECT_FALSE(r.contains(10, 3));
  EXPECT_EQ(r.expand(2).intersect(Region::of_size(9, 9)), (Region{0, 1, 9, 9}));
  EXPECT_TRUE((Region{5, 5, 5, 9}).empty());
}

TEST(ChannelSet, GroupsAndNames) {
  ChannelSet s = ChannelSet::all();
  EXPECT_EQ(s.count(), kNumChannels);
  EXPECT_EQ(s.str(), "color,depth,normal,albedo,diffuse");
  s.remove(ChannelGroup::Albedo);
  EXPECT_FALSE(s.has(Channel::AlbedoG));
  EXPECT_TRUE(s.has(ChannelGroup::Normal));
  EXPECT_TRUE(s.has(ChannelGroup::Diffuse));
  EXPECT_EQ(s.count(), 8);
  EXPECT_EQ(channel_name(Channel::Diffuse), "diffuse");
  EXPECT_EQ(channel_name(Channel::NY), "N.Y");
  EXPECT_EQ(channel_name(Channel::AlbedoB), "albedo.B");
}

#if defined(__has_feature)
#if __has_feature(address_sanitizer)
#define SHIFTSTACK_ASAN 1
#endif
#endif
#if defined(__SANITIZE_ADDRESS__)
#define SHIFTSTACK_ASAN 1
#endif
#if defined(__GLIBC__) && !defined(SHIFTSTACK_ASAN)  // ASan has its own allocator
// The free heap top an arena keeps after a tile's blocks are freed: tune_allocator's 8 MiB at
// least, and with keep_free_heap as much as asked (so the next tile does not fault it in again).
// Blocks of 1 MiB (under the mmap threshold: from the heap), 12 MiB of them, freed in reverse.
TEST(Allocator, KeepFreeHeapKeepsATilesScratchResident) {
  auto freed_top = [] {
    std::vector<void*> blocks;
    blocks.reserve(12);  // allocated before the blocks, not between them
    for (int i = 0; i < 12; ++i) {
      blocks.push_back(std::malloc(size_t(1) << 20));
      std::memset(blocks.back(), 1, size_t(1) << 20);
    }
    for (auto it = blocks.rbegin(); it != blocks.rend(); ++it) std::free(*it);
    return mallinfo2().keepcost;  // the releasable top of the main arena
  };
  const size_t MiB = size_t(1) << 20;
  shiftstack::tune_allocator();
  EXPECT_LT(freed_top(), 8 * MiB);  // over 8 MiB free at the top: trimmed
  shiftstack::keep_free_heap(16 * MiB);
  EXPECT_GE(freed_top(), 12 * MiB);
  shiftstack::keep_free_heap(0);  // back to the least
  EXPECT_LT(freed_top(), 8 * MiB);
  shiftstack::tune_allocator();
}

// Whether the mapping that holds address a is advised for transparent huge pages ("hg" among
// its VmFlags in /proc/self/smaps).
static bool advised_huge(const void* a) {
  std::ifstream f("/proc/self/smaps");
  const auto at = reinterpret_cast<uintptr_t>(a);
  bool inside = false;
  for (std::string line; std::getline(f, line);) {
    unsigned long lo = 0, hi = 0;
    if (std::sscanf(line.c_str(), "%lx-%lx ", &lo, &hi) == 2 && line.find(':') > line.find(' '))
      inside = at >= lo && at < hi;
    else if (inside && line.rfind("VmFlags:", 0) == 0)
      return (line + " ").find(" hg ") != std::string::npos;
  }
  return false;
}

// advise_thread_heap marks the free top of the calling thread's arena for huge pages, where the
// next blocks under the mmap threshold are carved from; a thread that does not call it gets
// ordinary pages there. Only where the kernel gives huge pages on advice ("madvise" mode).
TEST(Allocator, AdviseThreadHeapAsksForHugePagesWhereTheThreadsNextBlocksGo) {
  std::ifstream mode("/sys/kernel/mm/transparent_hugepage/enabled");
  std::string m;
  std::getline(mode, m);
  if (m.find("[madvise]") == std::string::npos)
    GTEST_SKIP() << "transparent huge pages not in madvise mode here: " << m;
  const size_t MiB = size_t(1) << 20;
  shiftstack::tune_allocator();
  shiftstack::keep_free_heap(32 * MiB);
  auto block_advised = [&](bool advise) {
    bool r = false;
    std::thread t([&] {
      if (advise) shiftstack::advise_thread_heap(24 * MiB);
      char* p = static_cast<char*>(std::malloc(6 * MiB));
      std::memset(p, 1, 6 * MiB);
      r = advised_huge(p + 3 * MiB);  // a whole 2 MiB page of it
      std::free(p);
    });
    t.join();
    return r;
  };
  EXPECT_FALSE(block_advised(false));
  EXPECT_TRUE(block_advised(true));
  shiftstack::keep_free_heap(0);
  shiftstack::tune_allocator();
}
#endif
