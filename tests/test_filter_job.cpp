// The filter job end to end: budgets, determinism, foreign channel names, bad input, quality.
#include <gtest/gtest.h>

#include <atomic>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <limits>
#include <set>
#include <thread>

#include <tbb/global_control.h>

#include "core/error.h"
#include "exr_test_util.h"
#include "filter/metrics.h"
#include "render/render.h"
#include "stream/eval.h"
#include "stream/pass_io.h"
#include "stream/stream.h"
#include "test_util.h"

using namespace shiftstack;
using namespace shiftstack::stream;
using testutil::run_cli;
namespace fs = std::filesystem;

namespace {

filter::RgbImage read_rgb(const std::string& path) {
  return read_rgb_exr(path);
}

filter::RgbImage ldr(filter::RgbImage img, float exposure = 1.0f) {
  for (auto& p : img.c)
    for (auto& v : p) v = filter::to_ldr(v, exposure);
  return img;
}

// Renders once per test binary and reuses: 4 passes of a small Cornell box.
const std::string& small_passes() {
  static testutil::TempDir dir;
  static bool done = false;
  if (!done) {
    auto r = run_cli("render --out " + dir.path() +
                     " --passes 4 --spp 2 --width 96 --height 80 --quiet");
    EXPECT_EQ(r.code, 0) << r.output;
    done = true;
  }
  return dir.path();
}

}  // namespace

TEST(FilterJob, OutputsBitIdenticalAcrossBudgetsAndThreads) {
  // 400 pixels wide with one-line chunks: 8 MB (the writers' and the kernels' working memory
  // are in it) forces bands of a few rows, 900 MB takes the whole image in one band.
  static testutil::TempDir wide;
  ASSERT_EQ(run_cli("render --out " + wide.path() +
                    " --passes 3 --spp 1 --width 400 --height 120 --compression zips --quiet")
                .code,
            0);
  const std::string in = wide.path();
  // the modes at the default weights (two coarse levels, which the default takes where they fit
  // the budget: 14 MB), and the adaptive kernel at small radii (where B's reach, not A's, sets the
  // rows a band needs around it), and with one coarse level
  for (const std::string mode :
       {"progressive --coarse-levels 2", "full --coarse-levels 2", "noshift", "average",
        "full --radius 1 --patch 0 --coarse-levels 2",
        "full --radius 0 --patch 0 --coarse-levels 2",
        "full --radius 1 --patch 0 --resample-order 1 --coarse-levels 2",
        "full --coarse-levels 1"}) {
    testutil::TempDir a, b;
    const bool two = mode.find("--coarse-levels 2") != std::string::npos;
    auto ra = run_cli("filter " + in + " --out " + a.path() + " --mode " + mode + " --mem-mb " +
                      (two ? "14" : "10") + " --threads 1");
    const size_t at = ra.output.rfind("-row bands");
    ASSERT_NE(at, std::string::npos) << ra.output;
    const int band = std::stoi(ra.output.substr(ra.output.rfind(", ", at) + 2));
    EXPECT_LT(band, 120) << ra.output;  // the small budget really did split the image
    // the adaptive kernel's selection decides per 8 rows of the image: bands are whole blocks
    if (mode.rfind("progressive", 0) == 0 || mode.rfind("full", 0) == 0) {
      EXPECT_EQ(band % filter::FilterParams::kSelectRows, 0) << ra.output;
    }
    ASSERT_EQ(ra.code, 0) << ra.output;
    auto rb = run_cli("filter " + in + " --out " + b.path() + " --mode " + mode +
                      " --mem-mb 900 --threads 2 --quiet");
    ASSERT_EQ(rb.code, 0) << rb.output;
    for (const char* f : {"preview.exr", "preview.png", "average.exr", "average.png"})
      EXPECT_TRUE(testutil::read_file(a / f) == testutil::read_file(b / f)) << mode << " " << f;
  }
}

TEST(FilterJob, FirstRoundBitIdenticalAcrossBudgets) {
  // 2 of 4 strata passes, one per cell: the first round, whose detail rule reads the statistics
  // 2 pixels beyond the window's (FilterParams::kDetailRadius); without candidate B, the wide
  // window and the restore stage, that sets the rows a band needs around it.
  static testutil::TempDir first;
  ASSERT_EQ(run_cli("render --out " + first.path() +
                    " --passes 4 --pass-range 0:2 --spp 1 --width 400 --height 120 "
                    "--compression zips --quiet")
                .code,
            0);
  for (const std::string mode :
       {"full --coarse-levels 2", "full --coarse-levels 1",
        "full --resample 0 --wide-radius 0 --restore-sigma 0 --radius 1 --patch 0"}) {
    testutil::TempDir a, b;
    auto ra =
        run_cli("filter " + first.path() + " --out " + a.path() + " --mode " + mode + " --mem-mb " +
                (mode.find("levels 2") != std::string::npos ? "13" : "11") + " --threads 1");
    ASSERT_EQ(ra.code, 0) << ra.output;
    const size_t at = ra.output.rfind("-row bands");
    ASSERT_NE(at, std::string::npos) << ra.output;
    EXPECT_LT(std::stoi(ra.output.substr(ra.output.rfind(", ", at) + 2)), 120) << ra.output;
    auto rb = run_cli("filter " + first.path() + " --out " + b.path() + " --mode " + mode +
                      " --mem-mb 900 --threads 2 --quiet");
    ASSERT_EQ(rb.code, 0) << rb.output;
    for (const char* f : {"preview.exr", "preview.png"})
      EXPECT_TRUE(testutil::read_file(a / f) == testutil::read_file(b / f)) << mode << " " << f;
  }
}

TEST(FilterJob, FootprintWeightedPreviewBitIdenticalAcrossBudgets) {
  // 5 of 16 strata passes: cells that do not cover the 4 x 2 grid, so the fold weighs each by
  // strata_cell_weights. The same bytes in 8-row bands on one thread as in one band on two, and
  // the off-grid warning gives the weighted footprint's centre, within 0.02 px of the pixel's
  // (the passes' even mean is (-0.075, 0.05) px off).
  static testutil::TempDir five;
  ASSERT_EQ(run_cli("render --out " + five.path() +
                    " --passes 16 --pass-range 0:5 --spp 1 --width 300 --height 100 --quiet")
                .code,
            0);
  testutil::TempDir a, b;
  auto ra = run_cli("filter " + five.path() + " --out " + a.path() +
                    " --mode full --coarse-levels 1 --mem-mb 13 --threads 1");
  ASSERT_EQ(ra.code, 0) << ra.output;
  EXPECT_NE(ra.output.find(" 8-row bands"), std::string::npos) << ra.output;
  const std::string centred = "5 of its 8 cells: the part of the pixel they cover is centred (";
  const size_t at = ra.output.find(centred);
  ASSERT_NE(at, std::string::npos) << ra.output;
  const std::string rest = ra.output.substr(at + centred.size());
  const float cx = std::stof(rest), cy = std::stof(rest.substr(rest.find(", ") + 2));
  EXPECT_LT(std::abs(cx), 0.02f) << rest;
  EXPECT_LT(std::abs(cy), 0.02f) << rest;
  auto rb = run_cli("filter " + five.path() + " --out " + b.path() +
                    " --mode full --coarse-levels 1 --mem-mb 900 --threads 2 --quiet");
  ASSERT_EQ(rb.code, 0) << rb.output;
  for (const char* f : {"preview.exr", "preview.png"})
    EXPECT_TRUE(testutil::read_file(a / f) == testutil::read_file(b / f)) << f;
}

// builtin:stiff's mirror after the first two of 16 strata passes at 64 spp (docs/RESULTS.md,
// "The first passes: a light's edge must match at the pixel"): the mirror's dark pixels beside
// the edges of the lights it reflects keep their mean. Before the bright structures' rule, the
// patch took a pixel that straddles such an edge (one pass on the light, one off it) for a match
// of the dark pixel beside it, and the dark pixels' outputs rose by up to 0.52 above their mean
// (LDR; 10 by more than 0.2). With the rule: 0.29 and 4.
TEST(FilterJob, TwoPassesKeepTheMirrorsLightEdgesOutOfTheDark) {
  testutil::TempDir dir, out, mean;
  ASSERT_EQ(run_cli("render builtin:stiff --out " + dir.path() +
                    " --passes 16 --pass-range 0:2 --spp 64 --width 160 --height 120 --quiet")
                .code,
            0);
  for (const auto& [o, flags] : {std::pair{&out, ""}, std::pair{&mean, " --radius 0"}}) {
    const auto r = run_cli("filter " + dir.path() + " --out " + o->path() + " --mode full" + flags +
                           " --quiet");
    ASSERT_EQ(r.code, 0) << r.output;
  }
  const auto a = read_rgb(dir / "pass_0000.exr"), b = read_rgb(dir / "pass_0001.exr"),
             f = ldr(read_rgb(out / "preview.exr")), m = ldr(read_rgb(mean / "preview.exr"));
  float rise = 0;
  int dark = 0, risen = 0;
  for (size_t i = 0; i < a.c[1].size(); ++i) {
    if (!(std::max(a.c[1][i], b.c[1][i]) < 0.25f)) continue;  // both passes dark
    ++dark;
    const float d = f.c[1][i] - m.c[1][i];
    rise = std::max(rise, d);
    risen += d > 0.2f;
  }
  // the bounds halfway (another machine's render may differ in a few paths)
  EXPECT_GT(dark, 5000);
  EXPECT_LT(rise, 0.42f) << risen;
  EXPECT_LE(risen, 7) << rise;
}

TEST(FilterJob, OneColourRegionsGiveTheSameBitsInBandsOfAnyHeight) {
  // builtin:stiff has regions of one colour: a tile whose window is one colour takes that
  // colour, and so must a pixel whose own window is, whatever tile it is in (before, the
  // weighted mean of equal values there was an ulp off, so 2-row bands differed from 96-row ones).
  static testutil::TempDir dir;
  ASSERT_EQ(run_cli("render builtin:stiff --out " + dir.path() +
                    " --passes 5 --spp 2 --width 203 --height 97 --quiet")
                .code,
            0);
  for (const std::string mode : {"full", "progressive"}) {
    testutil::TempDir a, b;
    auto ra = run_cli("filter " + dir.path() + " --out " + a.path() + " --mode " + mode +
                      " --mem-mb 24 --coarse-levels 2");
    ASSERT_EQ(ra.code, 0) << ra.output;
    const size_t at = ra.output.rfind("-row bands");
    ASSERT_NE(at, std::string::npos) << ra.output;
    EXPECT_LT(std::stoi(ra.output.substr(ra.output.rfind(", ", at) + 2)), 32) << ra.output;
    ASSERT_EQ(run_cli("filter " + dir.path() + " --out " + b.path() + " --mode " + mode +
                      " --mem-mb 256 --coarse-levels 2 --quiet")
                  .code,
              0);
    for (const char* f : {"preview.exr", "preview.png", "average.exr", "average.png"})
      EXPECT_TRUE(testutil::read_file(a / f) == testutil::read_file(b / f)) << mode << " " << f;
  }
}

TEST(FilterJob, BadFilterOptionsGiveOneLineErrorsAndLeaveOutputsIntact) {
  const std::string in = small_passes();
  testutil::TempDir out;
  ASSERT_EQ(run_cli("filter " + in + " --out " + out.path() + " --quiet").code, 0);
  const std::string before = testutil::read_file(out / "preview.exr");
  for (const char* bad : {"--weights bogus",
                          "--patch 9",
                          "--k-colour -1",
                          "--k-feature 0",
                          "--k-var nan",
                          "--tau 0",
                          "--preview-compression lzma",
                          "--resample -0.5",
                          "--resample 5",
                          "--resample inf",
                          "--blend-gamma 0",
                          "--blend-slope -1",
                          "--fold-cap two",
                          "--wide-k-var -1",
                          "--restore-sigma -1",
                          "--restore-sigma 40",
                          "--select -0.1",
                          "--select 2",
                          "--select nan",
                          "--plane -1",
                          "--plane nan",
                          "--coarse -1",
                          "--coarse inf",
                          "--coarse-levels -1",
                          "--coarse-levels 5"}) {
    auto r = run_cli("filter " + in + " --out " + out.path() + " " + bad);
    const std::string flag = std::string(bad).substr(0, std::string(bad).find(' '));
    EXPECT_EQ(r.code, 1) << bad << "\n" << r.output;
    EXPECT_NE(r.output.find(flag), std::string::npos) << bad << "\n" << r.output;
    EXPECT_EQ(testutil::count_lines(r.output), 1) << bad << "\n" << r.output;
    EXPECT_TRUE(testutil::read_file(out / "preview.exr") == before) << bad;
  }
}

TEST(FilterJob, CoarseLevelsThatDoNotFitTheBudgetAreLeftOutOrRefusedUpFront) {
  // The small passes on one thread: two coarse levels need 6.6 MB, one 5.6. At 6 MB the default
  // (auto) takes one and says so; asked for two, the filter refuses up front, naming both
  // minimums. At 8 MB two fit, but in bands of 8 rows: auto takes one there too (thin bands
  // recompute the level below), and two at the default budget (the image in one band).
  const std::string in = small_passes();
  testutil::TempDir autod, one, two;
  auto r = run_cli("filter " + in + " --out " + autod.path() + " --mem-mb 6 --threads 1");
  ASSERT_EQ(r.code, 0) << r.output;
  EXPECT_NE(r.output.find("coarse levels 1, not 2, with --mem-mb 6: 2 need at least"),
            std::string::npos)
      << r.output;
  ASSERT_EQ(run_cli("filter " + in + " --out " + one.path() + " --coarse-levels 1 --quiet").code,
            0);
  EXPECT_TRUE(testutil::read_file(autod / "preview.exr") ==
              testutil::read_file(one / "preview.exr"));
  r = run_cli("filter " + in + " --out " + two.path() +
              " --mem-mb 6 --coarse-levels 2 --threads 1");
  EXPECT_EQ(r.code, 1) << r.output;
  EXPECT_NE(r.output.find("MB with --coarse-levels 1"), std::string::npos) << r.output;
  EXPECT_EQ(testutil::count_lines(r.output), 1) << r.output;
  EXPECT_FALSE(fs::exists(two / "preview.exr"));
  testutil::TempDir thin;
  r = run_cli("filter " + in + " --out " + thin.path() + " --mem-mb 8 --threads 1");
  ASSERT_EQ(r.code, 0) << r.output;
  EXPECT_NE(r.output.find("with 2 its bands would be 8 rows, fewer than 32"), std::string::npos)
      << r.output;
  EXPECT_TRUE(testutil::read_file(thin / "preview.exr") ==
              testutil::read_file(one / "preview.exr"));
  ASSERT_EQ(run_cli("filter " + in + " --out " + thin.path() +
                    " --mem-mb 8 --coarse-levels 2 --threads 1 --quiet")
                .code,
            0);
  // With room for both, auto is two levels.
  testutil::TempDir roomy, explicit2;
  ASSERT_EQ(run_cli("filter " + in + " --out " + roomy.path() + " --quiet").code, 0);
  ASSERT_EQ(
      run_cli("filter " + in + " --out " + explicit2.path() + " --coarse-levels 2 --quiet").code,
      0);
  EXPECT_TRUE(testutil::read_file(roomy / "preview.exr") ==
              testutil::read_file(explicit2 / "preview.exr"));
  EXPECT_FALSE(testutil::read_file(roomy / "preview.exr") ==
               testutil::read_file(one / "preview.exr"));
}

TEST(FilterJob, PreviewCompressionChangesTheBytesNotThePixels) {
  const std::string in = small_passes();
  testutil::TempDir rle, zip;
  ASSERT_EQ(run_cli("filter " + in + " --out " + rle.path() + " --quiet").code, 0);
  ASSERT_EQ(
      run_cli("filter " + in + " --out " + zip.path() + " --preview-compression zip --quiet").code,
      0);
  for (const char* f : {"preview.exr", "average.exr"}) {
    EXPECT_FALSE(testutil::read_file(rle / f) == testutil::read_file(zip / f)) << f;
    const auto a = read_rgb_exr(rle / f), b = read_rgb_exr(zip / f);
    for (int c = 0; c < 3; ++c) EXPECT_EQ(a.c[c], b.c[c]) << f;
  }
  EXPECT_TRUE(testutil::read_file(rle / "preview.png") == testutil::read_file(zip / "preview.png"));
  // A resumed run trusts a preview whatever its compression: nothing is filtered again.
  auto r = run_cli("filter " + in + " --out " + zip.path());
  EXPECT_EQ(r.code, 0) << r.output;
  EXPECT_NE(r.output.find("resuming after pass"), std::string::npos) << r.output;
}

// preview.exr carries the running mean's low part (fold.R,G,B) only where a later sweep folds
// into it (the paper's progressive preview); elsewhere it is 0 or not kept, and left out.
TEST(FilterJob, PreviewHoldsTheFoldChannelsOnlyWhereASweepFoldsIntoIt) {
  const std::string in = small_passes();
  for (const char* args : {"", "--mode full", "--mode full --weights paper", "--mode noshift",
                           "--mode average", "--weights paper"}) {
    testutil::TempDir out;
    auto r = run_cli("filter " + in + " --out " + out.path() + " --quiet " + args);
    ASSERT_EQ(r.code, 0) << args << "\n" << r.output;
    const PassHeader h = read_pass_header(out / "preview.exr");
    EXPECT_EQ(h.file_channels, std::string(args) == "--weights paper" ? 6 : 3) << args;
  }
}

TEST(FilterJob, AccountedMemoryStaysWithinBudgetOnAnImageMuchLargerThanIt) {
  testutil::TempDir dir, out;
  // One-line chunks (zips) keep the smallest working set small.
  ASSERT_EQ(run_cli("render --out " + dir.path() +
                    " --passes 3 --spp 1 --width 640 --height 400 --compression zips --quiet")
                .code,
            0);
  auto passes = collect_inputs(dir.path());
  const size_t pass_bytes = 640 * 400 * 10 * 4;  // one pass decoded whole
  const size_t budget = 24u << 20;  // the kernels' and writers' working memory is part of it
  ASSERT_LT(budget, 3 * pass_bytes);
  PreviewBuilder builder(out.path(), filter::FilterParams{}, filter::Mode::Progressive, budget);
  for (int k = 1; k <= 3; ++k) {
    const std::vector<PassInput> first(passes.begin(), passes.begin() + k);
    const SweepStats s = builder.sweep(first);
    EXPECT_LE(s.peak_accounted_bytes, budget);
    EXPECT_LT(s.band_rows, 400);
    EXPECT_GT(s.band_rows, 0);
  }
  // Too small a budget is refused up front with the minimum that would do: the whole MB at or
  // above it runs, one MB less is refused again (the passes of the test above and smaller ones,
  // at radii whose minima lay just above a tenth of a MB when this test was written: rounded to the
  // nearest tenth, the message said "10.0" for one between 10.0 and 10.05 MB, and --mem-mb 10 was
  // refused).
  const std::pair<std::string, int> cases[] = {{small_passes(), 6},
                                               {small_passes(), 12},
                                               {small_passes(), 16},
                                               {dir.path(), 4},
                                               {dir.path(), 7}};
  for (const auto& [in, radius] : cases) {
    const std::string cmd = "filter " + in + " --mode full --radius " + std::to_string(radius);
    auto r = run_cli(cmd + " --out " + out.path() + " --mem-mb 1");
    EXPECT_EQ(r.code, 1);
    EXPECT_NE(r.output.find("--mem-mb"), std::string::npos) << r.output;
    const size_t at = r.output.find("at least ");
    ASSERT_NE(at, std::string::npos) << r.output;
    EXPECT_EQ(testutil::count_lines(r.output), 1) << r.output;
    const int least = int(std::ceil(std::stod(r.output.substr(at + 9))));
    testutil::TempDir o;
    const std::string run = cmd + " --out " + o.path() + " --quiet --mem-mb ";
    EXPECT_EQ(run_cli(run + std::to_string(least)).code, 0) << r.output;
    const auto less = run_cli(run + std::to_string(least - 1));
    EXPECT_EQ(less.code, 1) << r.output;
    EXPECT_NE(less.output.find("at least"), std::string::npos) << less.output;
  }
}

TEST(FilterJob, LaterSweepsTakeTheMemoryOfEarlierOnesAndGiveTheSameBytes) {
  const auto passes = collect_inputs(small_passes());
  const char* files[] = {"preview.exr", "preview.png", "average.exr", "average.png"};
  testutil::TempDir out, fresh;
  const size_t budget = size_t(64) << 20;  // bands of the same rows at every K
  PreviewBuilder builder(out.path(), filter::FilterParams{}, filter::Mode::Progressive, budget);
  EXPECT_EQ(builder.block_allocations(), 0);
  long before = 0;
  int rows = 0;
  for (size_t k = 1; k <= passes.size(); ++k) {
    const SweepStats s = builder.sweep({passes.begin(), passes.begin() + long(k)});
    if (k == 1) rows = s.band_rows;
    EXPECT_EQ(s.band_rows, rows);
    // between sweeps the builder holds what the sweep used, within its plan
    EXPECT_GT(builder.kept_bytes(), 0u);
    EXPECT_LE(builder.kept_bytes(), s.peak_accounted_bytes);
    const long now = builder.block_allocations();
    // From the third sweep on, the only new block is the new pass's ring (the second also
    // allocates the finishing stage's four, which the first, with the paper's weights, has not).
    if (k >= 3) {
      EXPECT_EQ(now - before, 1) << k;
    }
    before = now;
  }
  // The same sweep again allocates nothing, and writes what a fresh builder writes.
  builder.sweep(passes);
  EXPECT_EQ(builder.block_allocations(), before);
  PreviewBuilder(fresh.path(), filter::FilterParams{}, filter::Mode::Progressive, budget)
      .sweep(passes);
  for (const char* f : files)
    EXPECT_TRUE(testutil::read_file(out / f) == testutil::read_file(fresh / f)) << f;
  // Released, the next sweep allocates every block again: a ring per pass, the band buffers'
  // eight, the finishing stage's four (the output, the excess, the level, the coarse rows).
  builder.release_memory();
  EXPECT_EQ(builder.kept_bytes(), 0u);
  builder.sweep(passes);
  EXPECT_EQ(builder.block_allocations(), before + long(passes.size()) + 8 + 4);
  // A tight budget: the bands shrink as passes come in, so the kept blocks stop fitting; they are
  // freed before new ones are taken, and what is kept after a sweep is that sweep's blocks alone
  // (what a fresh builder keeps after the same sweep). (18 MB: 24-row bands for 1 and 2 passes,
  // 16 for 3 and 4.)
  testutil::TempDir small, once;
  PreviewBuilder tight(small.path(), filter::FilterParams{}, filter::Mode::Progressive,
                       size_t(18) << 20);
  std::set<int> tight_rows;
  for (size_t k = 1; k <= passes.size(); ++k) {
    const std::vector<PassInput> first(passes.begin(), passes.begin() + long(k));
    const SweepStats s = tight.sweep(first);
    tight_rows.insert(s.band_rows);
    PreviewBuilder one(once.path(), filter::FilterParams{}, filter::Mode::Progressive,
                       size_t(18) << 20);
    one.sweep(first);
    EXPECT_EQ(tight.kept_bytes(), one.kept_bytes()) << k;
    EXPECT_LE(tight.kept_bytes(), s.peak_accounted_bytes) << k;
  }
  EXPECT_GE(tight_rows.size(), 2u);
}

TEST(FilterJob, AnAbandonedSweepLeavesEveryOutputAsItWas) {
  const auto passes = collect_inputs(small_passes());
  const std::vector<PassInput> two(passes.begin(), passes.begin() + 2);
  const char* files[] = {"preview.exr", "preview.png", "average.exr", "average.png"};
  // 12 MB: bands of a few rows, so the sweep stops with writes of earlier bands in flight.
  for (const size_t budget : {size_t(12) << 20, size_t(64) << 20}) {
    testutil::TempDir out, fresh;
    PreviewBuilder builder(out.path(), filter::FilterParams{}, filter::Mode::Progressive, budget);
    builder.sweep(two);
    std::vector<std::string> before;
    for (const char* f : files) before.push_back(testutil::read_file(out / f));
    std::atomic<int> total{0};  // polls of a whole sweep
    {
      testutil::TempDir count;
      PreviewBuilder(count.path(), filter::FilterParams{}, filter::Mode::Progressive, budget)
          .sweep(passes, [&] { return ++total < 0; });
    }
    ASSERT_GE(total.load(), 4);
    // stop before the first tile, after some, at the last tile
    for (const int polls : {1, 2, total.load() / 2, total.load()}) {
      std::atomic<int> n{0};
      EXPECT_THROW(builder.sweep(passes, [&] { return ++n >= polls; }), SweepAbandoned) << polls;
      for (int i = 0; i < 4; ++i)
        EXPECT_TRUE(testutil::read_file(out / files[i]) == before[size_t(i)]) << files[i];
      // no temp file left behind
      EXPECT_EQ(std::distance(fs::directory_iterator(out.path()), fs::directory_iterator{}), 4)
          << polls;
    }
    // Not abandoned: the same outputs as a fresh builder's.
    const SweepStats s = builder.sweep(passes, [] { return false; });
    EXPECT_EQ(s.passes, 4);
    if (budget < (size_t(64) << 20)) {
      EXPECT_LT(s.band_rows, 40);
    }
    PreviewBuilder(fresh.path(), filter::FilterParams{}, filter::Mode::Progressive, budget)
        .sweep(passes);
    for (const char* f : files)
      EXPECT_TRUE(testutil::read_file(out / f) == testutil::read_file(fresh / f)) << f;
  }
}

// A passes.json entry's "cell" for a pass that has one (the default shifts, strata).
std::string cell_of(const PassInput& p) {
  return p.shift.cell >= 0 ? ", \"cell\": " + std::to_string(p.shift.cell) : "";
}

// A passes.json entry for `file` with pass p's shift and cell, its closing brace left to the
// caller (who may add a channel map).
std::string entry_of(const std::string& file, const PassInput& p) {
  char shift[96];
  std::snprintf(shift, sizeof shift, "[%.9g, %.9g]", p.shift.constant.x, p.shift.constant.y);
  return "{\"file\": \"" + file + "\", \"shift\": " + shift + cell_of(p);
}

// `path`: a ZIP EXR of `planes` (W x H) called `names`, as ExrWriter writes passes.
void write_planes(const std::string& path, int W, int H, const std::vector<std::string>& names,
                  const std::vector<const float*>& planes) {
  ExrWriter w(path, W, H, names, Compression::Zip, {});
  w.write_rows(0, H, planes.data(), size_t(W));
  w.commit();
}

TEST(FilterJob, BlenderChannelNamesAndPassesJsonGiveTheSameResult) {
  const std::string in = small_passes();
  testutil::TempDir blender, out_ours, out_blender, out_mapped;
  auto passes = collect_inputs(in);
  std::string json = "{\"passes\": [", mapped = "{\"passes\": [";
  for (size_t j = 0; j < passes.size(); ++j) {
    const PassHeader& h = passes[j].header;
    const int W = h.data_window.width(), H = h.data_window.height();
    const PlanarImage img = testutil::read_pass(h, ChannelSet::all());
    const std::vector<std::string> cycles = {
        "ViewLayer.Combined.R",         "ViewLayer.Combined.G",
        "ViewLayer.Combined.B",         "ViewLayer.Depth.Z",
        "ViewLayer.Denoising Normal.X", "ViewLayer.Denoising Normal.Y",
        "ViewLayer.Denoising Normal.Z", "ViewLayer.Denoising Albedo.R",
        "ViewLayer.Denoising Albedo.G", "ViewLayer.Denoising Albedo.B"};
    // (Cycles has no diffuse channel: its files hold the other ten)
    const std::vector<std::string> custom = {"beauty.r", "beauty.g", "beauty.b", "depth",
                                             "nrm.x",    "nrm.y",    "nrm.z",    "alb.r",
                                             "alb.g",    "alb.b",    "notspec"};
    std::vector<const float*> planes;
    for (int c = 0; c < kNumChannels; ++c) planes.push_back(img.plane(channel_at(c)));
    const std::string name = "cycles_" + std::to_string(j) + ".exr";
    const std::string cname = "custom_" + std::to_string(j) + ".exr";
    for (auto [file, names] : {std::pair{name, cycles}, std::pair{cname, custom}})
      write_planes(blender / file, W, H, names, planes);
    json += std::string(j ? "," : "") + entry_of(name, passes[j]) + "}";
    std::string map = "{";
    for (int c = 0; c < kNumChannels; ++c)
      map += std::string(c ? "," : "") + "\"" + std::string(channel_name(channel_at(c))) +
             "\": \"" + custom[c] + "\"";
    mapped +=
        std::string(j ? "," : "") + entry_of(cname, passes[j]) + ", \"channels\": " + map + "}}";
  }
  std::ofstream(blender / "passes.json") << json << "]}";
  std::ofstream(blender / "mapped.json") << mapped << "]}";
  auto js = collect_inputs(blender / "passes.json");
  ASSERT_EQ(js.size(), passes.size());
  for (size_t j = 0; j < js.size(); ++j) {
    // what the filter takes from a pass's shift (the footprint is the renderer's)
    EXPECT_EQ(js[j].shift.constant, passes[j].shift.constant);
    EXPECT_EQ(js[j].shift.cell, passes[j].shift.cell);
    ChannelSet cycles_channels = ChannelSet::all();
    cycles_channels.remove(ChannelGroup::Diffuse);
    EXPECT_EQ(js[j].header.channels, cycles_channels);
  }
  // Cycles' passes as ours without their diffuse channel (--normal-slopes false: its one use);
  // the mapped ones, which have it, as ours
  testutil::TempDir out_plain;
  for (const char* mode : {"progressive", "noshift"}) {
    ASSERT_EQ(
        run_cli("filter " + in + " --out " + out_ours.path() + " --quiet --mode " + mode).code, 0);
    ASSERT_EQ(run_cli("filter " + in + " --out " + out_plain.path() + " --quiet --mode " + mode +
                      " --normal-slopes false")
                  .code,
              0);
    auto r = run_cli("filter " + (blender / "passes.json") + " --out " + out_blender.path() +
                     " --quiet --mode " + mode);
    ASSERT_EQ(r.code, 0) << r.output;
    auto m = run_cli("filter " + (blender / "mapped.json") + " --out " + out_mapped.path() +
                     " --quiet --mode " + mode);
    ASSERT_EQ(m.code, 0) << m.output;
    const auto a = read_rgb(out_ours / "preview.exr"), b = read_rgb(out_blender / "preview.exr"),
               c = read_rgb(out_mapped / "preview.exr"), d = read_rgb(out_plain / "preview.exr");
    for (int ch = 0; ch < 3; ++ch) {
      EXPECT_EQ(d.c[ch], b.c[ch]) << mode;
      EXPECT_EQ(a.c[ch], c.c[ch]) << mode;
    }
  }
}

// Our passes written as multi-part files (colour in part "rgba", the AOVs in part "aovs" as HALF
// tiles; a compositor's layout) and listed in a passes.json filter to the same preview as the
// passes themselves; with a tight budget too (bands of a few rows, chunks read in part).
TEST(FilterJob, MultiPartPassesGiveTheSamePreview) {
  const std::string in = small_passes();
  testutil::TempDir parts_dir, out_ours, out_parts;
  const auto passes = collect_inputs(in);
  std::string json = "{\"passes\": [";
  for (size_t j = 0; j < passes.size(); ++j) {
    const PassHeader& h = passes[j].header;
    const int W = h.data_window.width(), H = h.data_window.height();
    PlanarImage img = testutil::read_pass(h, ChannelSet::all());
    // the AOVs in HALF as such files have them: ours rounded the same way, for the reference
    for (int c = 3; c < kNumChannels; ++c)
      for (int i = 0; i < W * H; ++i) {
        float& v = img.plane(channel_at(c))[i];
        v = std::isfinite(float(half(v))) ? float(half(v)) : v;
      }
    std::vector<std::string> names;
    std::vector<const float*> planes;
    for (int c = 0; c < kNumChannels; ++c) {
      names.emplace_back(channel_name(channel_at(c)));
      planes.push_back(img.plane(channel_at(c)));
    }
    testutil::ExrPart rgba("rgba", {names.begin(), names.begin() + 3},
                           {planes.begin(), planes.begin() + 3});
    testutil::ExrPart aovs("aovs", {names.begin() + 3, names.end()},
                           {planes.begin() + 3, planes.end()}, Imf::ZIPS_COMPRESSION);
    // HALF but depth (the sky's 1e30 is past HALF's range)
    aovs.half_from = 1;
    aovs.tile_w = 32;
    aovs.tile_h = 16;
    const std::string name = "parts_" + std::to_string(j) + ".exr";
    testutil::write_multipart_exr(parts_dir / name, W, H, {rgba, aovs});
    // the reference: the same values as one part, in our layout
    write_planes(parts_dir / ("one_" + std::to_string(j) + ".exr"), W, H, names, planes);
    json += std::string(j ? "," : "") + entry_of(name, passes[j]) + "}";
  }
  std::ofstream(parts_dir / "parts.json") << json << "]}";
  std::string one_json = json;
  for (size_t p; (p = one_json.find("parts_")) != std::string::npos;)
    one_json.replace(p, 6, "one_");
  std::ofstream(parts_dir / "one.json") << one_json << "]}";
  const auto js = collect_inputs(parts_dir / "parts.json");
  ASSERT_EQ(js.size(), passes.size());
  EXPECT_EQ(js[0].header.channels, ChannelSet::all());
  EXPECT_FALSE(js[0].header.part_channels.empty());
  for (const char* budget : {"", " --mem-mb 12"}) {
    auto a = run_cli("filter " + (parts_dir / "one.json") + " --out " + out_ours.path() +
                     " --quiet" + budget);
    ASSERT_EQ(a.code, 0) << a.output;
    auto b = run_cli("filter " + (parts_dir / "parts.json") + " --out " + out_parts.path() +
                     " --quiet" + budget);
    ASSERT_EQ(b.code, 0) << b.output;
    const auto x = read_rgb(out_ours / "preview.exr"), y = read_rgb(out_parts / "preview.exr");
    for (int ch = 0; ch < 3; ++ch) EXPECT_EQ(x.c[ch], y.c[ch]) << budget;
  }
}

// The passes of `in` with their colour times `colour` and their surfaces' depth times `depth`
// (the sky, miss_depth of the passes' depth unit, kept), every channel stored, written into `dir`
// under the same names. unit_exp: the passes' depth unit times 2^unit_exp and the sky moved with
// it, as the renderer writes the scene times 2^unit_exp (depth the same power of two).
void write_scaled_passes(const std::string& in, const std::string& dir, float colour, float depth,
                         int unit_exp = 0) {
  for (const PassInput& p : collect_inputs(in)) {
    const PassHeader& h = p.header;
    ASSERT_TRUE(h.has_meta);
    PlanarImage img = testutil::read_pass(h, ChannelSet::all());
    const float sky = miss_depth(h.meta.depth_unit);
    for (int i = 0; i < img.width() * img.height(); ++i) {
      for (Channel c : {Channel::R, Channel::G, Channel::B}) img.plane(c)[i] *= colour;
      float& z = img.plane(Channel::Z)[i];
      z = z == sky ? miss_depth(h.meta.depth_unit + unit_exp) : z * depth;
    }
    PassMeta meta = h.meta;
    meta.depth_unit += unit_exp;
    meta.constant = ChannelSet();  // every channel stored, scaled
    PassWriter w((fs::path(dir) / fs::path(h.path).filename()).string(), meta, Compression::Zip);
    w.write_rows(img);
    w.commit();
  }
}

// The largest difference between two previews' values (the same size).
float most_apart(const filter::RgbImage& a, const filter::RgbImage& b) {
  float most = 0.0f;
  for (int ch = 0; ch < 3; ++ch) {
    EXPECT_EQ(a.c[ch].size(), b.c[ch].size());
    for (size_t i = 0; i < std::min(a.c[ch].size(), b.c[ch].size()); ++i)
      most = std::max(most, std::abs(a.c[ch][i] - b.c[ch][i]));
  }
  return most;
}

// The whole default sweep (strata cells, the selection, the plane fit, the coarse levels, the
// restore stage) is scale-free: colour times 1e20 or 1e-20 with the exposure divided by as much,
// or the surfaces' depth times 1e15 or 1e-15 (nanometres to light years in metres, the sky at
// 1e30), give the same preview to float rounding. Past 1e18 and under 1e-18 the depth terms'
// float squares overflow or underflow (docs/RESULTS.md, "Scale-free": the range measured).
TEST(FilterJob, ColourAndDepthScalesGiveTheSamePreview) {
  const std::string in = small_passes();
  testutil::TempDir base_out;
  ASSERT_EQ(run_cli("filter " + in + " --out " + base_out.path() + " --quiet").code, 0);
  const auto base = read_rgb(base_out / "preview.exr");
  struct Scale {
    float colour, depth;
    const char* exposure;
  };
  for (const Scale sc : {Scale{1e20f, 1.0f, "1e-20"}, Scale{1e-20f, 1.0f, "1e20"},
                         Scale{1.0f, 1e15f, "1"}, Scale{1.0f, 1e-15f, "1"}}) {
    testutil::TempDir scaled, out;
    write_scaled_passes(in, scaled.path(), sc.colour, sc.depth);
    auto r = run_cli("filter " + scaled.path() + " --out " + out.path() + " --quiet --exposure " +
                     sc.exposure);
    ASSERT_EQ(r.code, 0) << r.output;
    EXPECT_LE(most_apart(read_rgb(out / "preview.exr"), base), 1e-5f)
        << "colour x" << sc.colour << ", depth x" << sc.depth;
  }
}

// Every mode and both weights are scale-free in colour, the paper's constants too (they apply
// after the exposure): colour times 1e30 or 1e-30 with the exposure divided by as much gives the
// same preview to float rounding. Before, the paper's weights folded the exposure's square into
// their constants (overflowing float from 1.8e19) and the no-shift variant's floor weights times
// colours 1e-20 small underflowed to 0 (black pixels where a firefly's spread put every tap at
// the floor).
TEST(FilterJob, EveryModeIsScaleFreeInColour) {
  const std::string in = small_passes();
  testutil::TempDir up, down;
  write_scaled_passes(in, up.path(), 1e30f, 1.0f);
  write_scaled_passes(in, down.path(), 1e-30f, 1.0f);
  for (const char* mode : {"--mode noshift", "--weights paper", "--weights paper --mode full",
                           "--mode average", "--mode full"}) {
    testutil::TempDir base_out, up_out, down_out;
    ASSERT_EQ(run_cli("filter " + in + " --out " + base_out.path() + " --quiet " + mode).code, 0);
    const auto base = read_rgb(base_out / "preview.exr");
    auto r = run_cli("filter " + up.path() + " --out " + up_out.path() +
                     " --quiet --exposure 1e-30 " + mode);
    ASSERT_EQ(r.code, 0) << r.output;
    EXPECT_LE(most_apart(read_rgb(up_out / "preview.exr"), base), 1e-5f)
        << mode << ", colour x1e30";
    r = run_cli("filter " + down.path() + " --out " + down_out.path() +
                " --quiet --exposure 1e30 " + mode);
    ASSERT_EQ(r.code, 0) << r.output;
    EXPECT_LE(most_apart(read_rgb(down_out / "preview.exr"), base), 1e-5f)
        << mode << ", colour x1e-30";
  }
}

// Colour times a power of two with the exposure divided by it gives the same preview, bit for
// bit, in every mode, and average.exr exactly as much brighter: the sweep hands the filter colour
// in display units (stream::colour_scale_for), whatever units the passes are in. The case of
// fuzz_pass_values that found it (its seed regression_scale_weight_floor): three Sobol-shifted
// passes of 7 x 6 with colour and normal and albedo, pass 0's first red values NaN, 0.5 and
// -1e8-odd, the rest a plain scene; in full mode at radius 3, pixel (4, 0)'s pass 0 has no sample
// of its own and its neighbours' weights sum to 2^-121, so its weighted colour sums, near float's
// smallest normal, lost bits to denormals at colour x 2^-20: 0.39975 against 0.4 at exposure
// 2^20.
TEST(FilterJob, PowerOfTwoColourScalesGiveTheSameBits) {
  testutil::TempDir floor_in;
  {
    constexpr int K = 3, W = 7, H = 6;
    const ChannelSet channels =
        ChannelSet::of_groups({ChannelGroup::Color, ChannelGroup::Normal, ChannelGroup::Albedo});
    const float nan = std::numeric_limits<float>::quiet_NaN();
    const float red0[] = {0.2f,          0.2f,          nan,           nan,
                          nan,           0.49999997f,   -107606624.0f, 0.19999808f,
                          -107898472.0f, -107606624.0f, -428329344.0f, -199544000.0f};
    for (int k = 0; k < K; ++k) {
      PassMeta m;
      m.index = k;
      m.passes = K;
      m.scheme = ShiftScheme::Sobol;
      m.shift = pass_shift(ShiftScheme::Sobol, k, K, 7).constant;
      m.seed = 7;
      m.spp = 1;
      m.scene_hash = "floor";
      m.channels = channels;
      m.width = W;
      m.height = H;
      PlanarImage img(Region::of_size(W, H), channels);
      for (Channel c : channels.list())
        for (int i = 0; i < W * H; ++i)
          img.plane(c)[i] = c == Channel::NZ                         ? 1.0f
                            : (c == Channel::NX || c == Channel::NY) ? 0.0f
                                                                     : 0.5f;
      if (k == 0) std::copy(std::begin(red0), std::end(red0), img.plane(Channel::R));
      PassWriter w(floor_in / ("pass_000" + std::to_string(k) + ".exr"), m, Compression::None);
      w.write_rows(img);
      w.commit();
    }
  }
  struct Case {
    std::string in, args;
    float colour;
    const char* exposure;
  };
  const std::string small = small_passes();
  std::vector<Case> cases = {{floor_in.path(), "--mode full --radius 3", 0x1p-20f, "1048576"}};
  for (const char* mode :
       {"", "--mode full", "--mode noshift", "--weights paper", "--mode average"})
    for (auto [colour, exposure] :
         {std::pair{0x1p-40f, "1099511627776"}, std::pair{0x1p33f, "1.1641532182693481e-10"}})
      cases.push_back({small, mode, colour, exposure});
  for (const Case& c : cases) {
    testutil::TempDir scaled, base_out, out;
    write_scaled_passes(c.in, scaled.path(), c.colour, 1.0f);
    ASSERT_EQ(run_cli("filter " + c.in + " --out " + base_out.path() + " --quiet " + c.args).code,
              0);
    auto r = run_cli("filter " + scaled.path() + " --out " + out.path() + " --quiet " + c.args +
                     " --exposure " + c.exposure);
    ASSERT_EQ(r.code, 0) << r.output;
    const auto base = read_rgb(base_out / "preview.exr"), got = read_rgb(out / "preview.exr");
    EXPECT_EQ(most_apart(got, base), 0.0f) << c.in << " " << c.args << ", colour x" << c.colour;
    const auto base_avg = read_rgb(base_out / "average.exr"), avg = read_rgb(out / "average.exr");
    for (int ch = 0; ch < 3; ++ch)
      for (size_t i = 0; i < base_avg.c[ch].size(); ++i) {
        const float a = base_avg.c[ch][i], b = avg.c[ch][i] / c.colour;
        ASSERT_TRUE(a == b || (std::isnan(a) && std::isnan(b)))
            << c.args << ": average " << b << " against " << a << " at " << i;
      }
  }
}

// Depth in any units filters to the same bits where the passes say their unit: the sweep reads
// depth in the passes' depth unit (stream::depth_scale_for), which the renderer records as the
// power of two nearest the scene's extent, so the scene times 2^j (its depth and unit 2^j times,
// the sky with them; where the sky's 1e30 units pass float, in scenes past 1e8 units, it is
// written as FLT_MAX, which the sweep reads as the sky) gives the filter the same numbers.
// Before, the adaptive weights' float squares of depth overflowed past 1e18 units and underflowed
// under 1e-18: a box room at 2^70 (1.2e21) units filtered 1.5e-4 relMSE away from the same room
// at 1 unit, at 2^110 6.6e-4, at 2^-110 6.9e-5 (docs/RESULTS.md, "Depth in the scene's unit").
TEST(FilterJob, DepthInItsUnitGivesTheSameBitsAtAnyScale) {
  static testutil::TempDir stiff;
  ASSERT_EQ(run_cli("render builtin:stiff --out " + stiff.path() +
                    " --passes 4 --spp 2 --width 64 --height 48 --quiet")
                .code,
            0);
  struct Case {
    std::string in;
    int j;
    const char* args;
  };
  const std::string cornell = small_passes();  // depth unit 2^2 (stiff 2^3); both see the sky
  for (const Case& c : {Case{cornell, 24, ""}, Case{cornell, -100, ""},
                        Case{cornell, 24, "--mode full"}, Case{cornell, -60, "--weights paper"},
                        Case{stiff.path(), 24, ""}, Case{stiff.path(), -100, ""},
                        Case{stiff.path(), -100, "--mode noshift"}, Case{cornell, 60, ""},
                        Case{stiff.path(), 97, ""}, Case{stiff.path(), 97, "--weights paper"}}) {
    testutil::TempDir scaled, base_out, out;
    write_scaled_passes(c.in, scaled.path(), 1.0f, std::ldexp(1.0f, c.j), c.j);
    ASSERT_EQ(run_cli("filter " + c.in + " --out " + base_out.path() + " --quiet " + c.args).code,
              0);
    auto r = run_cli("filter " + scaled.path() + " --out " + out.path() + " --quiet " + c.args);
    ASSERT_EQ(r.code, 0) << r.output;
    EXPECT_EQ(most_apart(read_rgb(out / "preview.exr"), read_rgb(base_out / "preview.exr")), 0.0f)
        << c.in << " " << c.args << ", depth x 2^" << c.j;
  }
}

// Every numeric filter option at the ends of float's range (the smallest denormal and 3.4e38,
// where the option allows them) gives a preview of numbers in [0, 1], or a one-line error naming
// the option: no weight overflows into NaN or underflows into an empty sum. The default sweep
// for every option, the no-shift variant and the paper's weights for the paper's constants.
TEST(FilterJob, ExtremeParametersGiveAPreviewInRangeOrAOneLineError) {
  const std::string in = small_passes();
  const char* adaptive[] = {"--k-colour",      "--k-feature",   "--tau",      "--k-var",
                            "--wide-noise",    "--wide-k-var",  "--plane",    "--coarse",
                            "--blend-gamma",   "--blend-slope", "--resample", "--select",
                            "--restore-sigma", "--agree-tol"};
  const char* paper[] = {"--kc", "--ka", "--zmax", "--nmax", "--ks", "--sigma", "--exposure"};
  struct Case {
    std::string option, mode;
  };
  std::vector<Case> cases;
  for (const char* o : adaptive) cases.push_back({o, ""});
  for (const char* o : paper)
    for (const char* m : {"", " --mode noshift", " --weights paper"}) cases.push_back({o, m});
  int previews = 0;
  for (const Case& c : cases)
    for (const char* v : {"1e-45", "3.4e38"}) {
      testutil::TempDir out;
      const std::string args = c.option + " " + v + c.mode;
      auto r = run_cli("filter " + in + " --out " + out.path() + " --quiet " + args);
      if (r.code != 0) {
        EXPECT_EQ(testutil::count_lines(r.output), 1) << args << "\n" << r.output;
        EXPECT_NE(r.output.find(c.option), std::string::npos) << args << "\n" << r.output;
        continue;
      }
      ++previews;
      const auto img = read_rgb(out / "preview.exr");
      for (int ch = 0; ch < 3; ++ch)
        for (float x : img.c[ch]) ASSERT_TRUE(x >= 0.0f && x <= 1.0f) << args << ": " << x;
    }
  EXPECT_GT(previews, int(cases.size()));  // most of them are allowed (at least one end each)
}

// Passes whose depth units differ are refused up front, naming the pass (the sweep reads depth
// in one unit).
TEST(FilterJob, PassesOfDifferentDepthUnitsAreRefused) {
  testutil::TempDir mixed, out;
  write_scaled_passes(small_passes(), mixed.path(), 1.0f, 1.0f);
  const fs::path last = fs::path(mixed.path()) / "pass_0003.exr";
  {
    PassHeader h = read_pass_header(last.string());
    PlanarImage img = testutil::read_pass(h, ChannelSet::all());
    PassMeta meta = h.meta;
    meta.depth_unit += 1;
    PassWriter w(last.string(), meta, Compression::Zip);
    w.write_rows(img);
    w.commit();
  }
  auto r = run_cli("filter " + mixed.path() + " --out " + out.path() + " --quiet");
  EXPECT_NE(r.code, 0);
  EXPECT_NE(r.output.find("pass_0003.exr"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("depth unit"), std::string::npos) << r.output;
  EXPECT_FALSE(fs::exists(out / "preview.exr"));
}

// NaN / Inf colour samples (from another renderer) are missing samples and negative ones are
// kept; the log counts them and names the passes that hold them; the preview stays finite.
TEST(FilterJob, NonFiniteSamplesAreMissingAndTheLogNamesTheirPasses) {
  testutil::TempDir dir;
  constexpr int W = 24, H = 16;
  std::vector<std::string> files;
  for (int j = 0; j < 3; ++j) {
    std::vector<float> plane(size_t(W) * H);
    for (size_t i = 0; i < plane.size(); ++i) plane[i] = 0.3f + 0.01f * float((i * 7 + j) % 5);
    if (j == 1) {
      plane[size_t(3) * W + 4] = std::numeric_limits<float>::quiet_NaN();
      plane[size_t(9) * W + 20] = std::numeric_limits<float>::infinity();
      plane[size_t(5) * W + 5] = -0.5f;
    }
    files.push_back("p" + std::to_string(j) + ".exr");
    testutil::write_grey_exr(dir / files.back(), W, H, plane);
  }
  testutil::write_passes_json(dir / "passes.json", files, {-0.25, 0.0, 0.25});
  const auto r = run_cli("filter " + dir / "passes.json" + " --out " + dir / "out --mode full");
  ASSERT_EQ(r.code, 0) << r.output;
  EXPECT_NE(r.output.find("6 NaN/Inf colour values treated as missing samples, 3 negative values "
                          "kept, in 3 passes (" +
                          dir / "p1.exr: 6 and 3)"),
            std::string::npos)
      << r.output;
  const filter::RgbImage out = read_rgb(dir / "out/preview.exr");
  for (int c = 0; c < 3; ++c)
    for (float v : out.c[c]) ASSERT_TRUE(std::isfinite(v));
}

// A passes.json key that is not known (a typo) is a warning naming where it is; the run goes on.
TEST(FilterJob, PassesJsonUnknownKeysAreWarnedAbout) {
  testutil::TempDir dir;
  constexpr int W = 8, H = 6;
  for (const char* f : {"p0.exr", "p1.exr"})
    testutil::write_grey_exr(dir / f, W, H, std::vector<float>(size_t(W) * H, 0.4f));
  std::ofstream(dir / "passes.json") << R"({"passes": [{"file": "p0.exr", "shift": [-0.25, 0]},
                        {"file": "p1.exr", "shift": [0.25, 0], "shfit": [0.1, 0]}],
             "chanels": {}})";
  const auto r = run_cli("filter " + dir / "passes.json" + " --out " + dir / "out --quiet");
  ASSERT_EQ(r.code, 0) << r.output;
  EXPECT_NE(r.output.find("warning: " + dir / "passes.json" +
                          ": passes[1]: unknown key \"shfit\" (ignored)"),
            std::string::npos)
      << r.output;
  EXPECT_NE(r.output.find(dir / "passes.json" + ": unknown key \"chanels\" (ignored)"),
            std::string::npos)
      << r.output;
  EXPECT_TRUE(fs::exists(dir / "out/preview.exr"));
}

TEST(FilterJob, BadInputIsRefusedNamingTheFileAndKeepsOutputs) {
  const std::string in = small_passes();
  testutil::TempDir out, bad;
  ASSERT_EQ(run_cli("filter " + in + " --out " + out.path() + " --quiet").code, 0);
  const std::string before = testutil::read_file(out / "preview.exr");
  auto copy_passes = [&](const std::string& dst) {
    fs::create_directories(dst);
    for (int k = 0; k < 4; ++k)
      fs::copy_file(in + "/" + pass_file_name(k), dst + "/" + pass_file_name(k),
                    fs::copy_options::overwrite_existing);
  };
  struct Case {
    std::string name, input, must_contain;
  };
  std::vector<Case> cases;
  {  // truncated pass
    const std::string d = bad / "truncated";
    copy_passes(d);
    fs::resize_file(d + "/pass_0002.exr", fs::file_size(d + "/pass_0002.exr") / 3);
    cases.push_back({"truncated", d, "pass_0002.exr"});
  }
  // The passes with pass k taken from another render, `render ARGS --out bad/OTHER --passes 4`.
  auto with_foreign_pass = [&](const std::string& name, const std::string& other,
                               const std::string& args, int k) {
    const std::string d = bad / name;
    copy_passes(d);
    const auto r = run_cli("render " + args + " --out " + (bad / other) + " --passes 4 --quiet");
    EXPECT_EQ(r.code, 0) << r.output;
    fs::copy_file(bad / (other + "/" + pass_file_name(k)), d + "/" + pass_file_name(k),
                  fs::copy_options::overwrite_existing);
    return d;
  };
  {  // a pass of another size
    const std::string d = with_foreign_pass("size", "other", "--spp 1 --width 50 --height 40", 3);
    cases.push_back({"size", d, "pass_0003.exr: from another render than"});
    cases.push_back({"size", d, "(size 50x40 against 96x80, spp 1 against 2)"});
  }
  // passes of two sizes listed in a passes.json: the data windows' check names them
  std::ofstream(bad / "sizes.json")
      << R"({"passes": [{"file": "size/pass_0000.exr", "shift": [0, 0]},)"
      << R"( {"file": "other/pass_0003.exr", "shift": [0, 0]}]})";
  cases.push_back({"sizes in a json", bad / "sizes.json", "data window"});
  {  // a pass of another scene, rendered with the same settings
    const std::string d =
        with_foreign_pass("scene", "clay", "builtin:clay --spp 2 --width 96 --height 80", 2);
    cases.push_back({"scene", d, "pass_0002.exr: from another render than"});
    cases.push_back(
        {"scene", d, "(the scene or a render setting): a folder holds the passes of one render"});
  }
  {  // not an EXR
    const std::string d = bad / "fake";
    copy_passes(d);
    std::ofstream(d + "/pass_0001.exr") << "hello";
    cases.push_back({"fake", d, "pass_0001.exr"});
  }
  {  // two files claim the same pass index
    const std::string d = bad / "dup";
    copy_passes(d);
    fs::copy_file(d + "/pass_0001.exr", d + "/pass_0009.exr");
    cases.push_back({"duplicate", d, "claims pass index 1"});
  }
  {  // missing channel
    const std::string d = bad / "nochan";
    fs::create_directories(d);
    const float zero[16] = {};
    const float* planes[3] = {zero, zero, zero};
    ExrWriter w(d + "/x.exr", 4, 4, {"R", "G", "Z"}, Compression::None, {});
    for (int y = 0; y < 4; ++y) w.write_rows(y, y + 1, planes, 4);
    w.commit();
    std::ofstream(d + "/passes.json") << R"({"passes": [{"file": "x.exr", "shift": [0, 0]}]})";
    cases.push_back({"missing channel", d + "/passes.json", "x.exr: missing colour"});
  }
  fs::create_directories(bad / "empty");
  cases.push_back({"empty folder", bad / "empty", "no pass_*.exr"});
  std::ofstream(bad / "broken.json") << "{\"passes\": [";
  cases.push_back({"malformed json", bad / "broken.json", "broken.json: malformed JSON"});
  std::ofstream(bad / "noshift.json") << R"({"passes": [{"file": "../x.exr"}]})";
  cases.push_back({"json without file", bad / "noshift.json", "x.exr"});
  std::ofstream(bad / "badcell.json")
      << R"({"passes": [{"file": "x.exr", "shift": [0, 0], "cell": -2}]})";
  cases.push_back({"negative cell", bad / "badcell.json", "\"cell\" must be an integer >= 0"});
  cases.push_back({"missing input", bad / "nothing_here", "nothing_here: no such file"});
  for (const auto& c : cases) {
    auto r = run_cli("filter " + c.input + " --out " + out.path());
    EXPECT_EQ(r.code, 1) << c.name << "\n" << r.output;
    EXPECT_NE(r.output.find(c.must_contain), std::string::npos) << c.name << "\n" << r.output;
    EXPECT_EQ(testutil::count_lines(r.output), 1) << c.name << "\n" << r.output;
    EXPECT_TRUE(testutil::read_file(out / "preview.exr") == before) << c.name;
  }
  auto r = run_cli("filter " + in + " --out " + out.path() + " --radius -1");
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.output.find("--radius"), std::string::npos);
  EXPECT_TRUE(testutil::read_file(out / "preview.exr") == before);
}

TEST(FilterJob, RerunWithMorePassesResumesAndMatchesAFreshRun) {
  testutil::TempDir dir, resumed, fresh;
  const std::string common = " --passes 4 --spp 2 --width 64 --height 48 --quiet";
  ASSERT_EQ(run_cli("render --out " + dir.path() + common + " --pass-range 0:2").code, 0);
  ASSERT_EQ(run_cli("filter " + dir.path() + " --out " + resumed.path() + " --quiet").code, 0);
  ASSERT_EQ(run_cli("render --out " + dir.path() + common).code, 0);
  auto r = run_cli("filter " + dir.path() + " --out " + resumed.path());
  ASSERT_EQ(r.code, 0);
  EXPECT_NE(r.output.find("resuming after pass 2"), std::string::npos) << r.output;
  ASSERT_EQ(run_cli("filter " + dir.path() + " --out " + fresh.path() + " --quiet").code, 0);
  for (const char* f : {"preview.exr", "preview.png", "average.exr", "average.png"})
    EXPECT_TRUE(testutil::read_file(resumed / f) == testutil::read_file(fresh / f)) << f;
}

TEST(FilterJob, ARerunWithOtherWeightsIsFilteredAgainNotResumed) {
  // The preview's state names every weight parameter: one of them changed (here the resampling
  // blend), the rerun must not trust the old preview.
  const std::string in = small_passes();
  testutil::TempDir out, fresh;
  ASSERT_EQ(run_cli("filter " + in + " --out " + out.path() + " --quiet").code, 0);
  const std::string before = testutil::read_file(out / "preview.exr");
  auto r = run_cli("filter " + in + " --out " + out.path() + " --resample 0");
  ASSERT_EQ(r.code, 0) << r.output;
  EXPECT_EQ(r.output.find("resuming"), std::string::npos) << r.output;
  EXPECT_FALSE(testutil::read_file(out / "preview.exr") == before);
  ASSERT_EQ(run_cli("filter " + in + " --out " + fresh.path() + " --resample 0 --quiet").code, 0);
  EXPECT_TRUE(testutil::read_file(out / "preview.exr") ==
              testutil::read_file(fresh / "preview.exr"));
}

TEST(FilterQuality, DefaultPreviewBeatsThePlainAverageAndThePapersWeights) {
  testutil::TempDir ref, out;
  const std::string size = " --width 80 --height 60 --quiet";
  ASSERT_EQ(
      run_cli("render --out " + ref.path() + size + " --passes 1 --spp 2048 --shift none --seed 99")
          .code,
      0);
  const auto reference = ldr(read_rgb(ref / "pass_0000.exr"));
  for (int n : {4, 16}) {
    testutil::TempDir passes;
    ASSERT_EQ(
        run_cli("render --out " + passes.path() + size + " --spp 4 --passes " + std::to_string(n))
            .code,
        0);
    ASSERT_EQ(run_cli("filter " + passes.path() + " --out " + out.path() + " --quiet").code, 0);
    const auto preview = read_rgb(out / "preview.exr");
    const auto average = ldr(read_rgb(out / "average.exr"));
    testutil::TempDir paper_out;
    ASSERT_EQ(run_cli("filter " + passes.path() + " --out " + paper_out.path() +
                      " --weights paper --quiet")
                  .code,
              0);
    const auto paper = read_rgb(paper_out / "preview.exr");
    const double e_f = filter::rel_mse(preview, reference),
                 e_a = filter::rel_mse(average, reference), e_p = filter::rel_mse(paper, reference);
    const double s_f = filter::ssim8(preview, reference), s_a = filter::ssim8(average, reference),
                 s_p = filter::ssim8(paper, reference);
    std::printf(
        "N=%d relMSE adaptive %.5f paper %.5f average %.5f; SSIM adaptive %.4f paper %.4f "
        "average %.4f\n",
        n, e_f, e_p, e_a, s_f, s_p, s_a);
    EXPECT_LT(e_f, e_a) << "N=" << n;
    EXPECT_GT(s_f, s_a) << "N=" << n;
    // The default (adaptive) weights against the paper's on the default scene (docs/RESULTS.md:
    // 2-3x lower relMSE at 160x120); a regression of the weights shows here first.
    EXPECT_LT(e_f, 0.8 * e_p) << "N=" << n;
    EXPECT_GT(s_f, s_p) << "N=" << n;
  }
}

namespace {
// The passes of folder `in` converted by `oiiotool IN ARGS -o OUT` into folder `to`, listed with
// their shifts and cells in to/passes.json (oiiotool keeps no shiftstack attribute it does not
// know to keep, so the list gives them).
void convert_passes(const std::string& in, const std::string& args, const testutil::TempDir& to) {
  const auto passes = collect_inputs(in);
  std::string json = "{\"passes\": [";
  for (size_t j = 0; j < passes.size(); ++j) {
    const std::string name = "converted_" + std::to_string(j) + ".exr";
    const std::string cmd =
        "oiiotool " + passes[j].header.path + " " + args + " -o " + (to / name) + " 2>&1";
    ASSERT_EQ(std::system(cmd.c_str()), 0) << cmd;
    char shift[96];
    std::snprintf(shift, sizeof shift, "[%.9g, %.9g]", passes[j].shift.constant.x,
                  passes[j].shift.constant.y);
    json += std::string(j ? "," : "") + "{\"file\": \"" + name + "\", \"shift\": " + shift +
            cell_of(passes[j]) + "}";
  }
  std::ofstream(to / "passes.json") << json << "]}";
}
}  // namespace

TEST(FilterJob, TiledPassFilesGiveTheSameResult) {
  const std::string in = small_passes();
  testutil::TempDir tiled, a, b;
  convert_passes(in, "--tile 32 32", tiled);
  const auto t = collect_inputs(tiled / "passes.json");
  EXPECT_TRUE(t[0].header.tiled);
  EXPECT_EQ(t[0].header.chunk_lines, 32);
  ASSERT_EQ(
      run_cli("filter " + in + " --out " + a.path() + " --quiet --mem-mb 16 --coarse-levels 2")
          .code,
      0);
  auto r = run_cli("filter " + (tiled / "passes.json") + " --out " + b.path() +
                   " --quiet --mem-mb 16 --coarse-levels 2");
  ASSERT_EQ(r.code, 0) << r.output;
  const auto pa = read_rgb(a / "preview.exr"), pb = read_rgb(b / "preview.exr");
  for (int c = 0; c < 3; ++c) EXPECT_EQ(pa.c[c], pb.c[c]);
}

// Where rings of whole chunks do not fit the budget (a row of 64-line tiles in every pass's
// ring), the sweep keeps the rows its bands need alone and decodes a chunk for each band it
// meets: the least budget a refusal states is that one, and at it the previews are those of a
// roomy budget (the same coarse levels; --coarse-levels auto may take fewer in a tight one).
TEST(FilterJob, ATightBudgetReadsChunksInPartAndGivesTheSamePreviews) {
  testutil::TempDir in, tiled, roomy, tight;
  ASSERT_EQ(
      run_cli("render --out " + in.path() + " --passes 4 --spp 1 --width 256 --height 80 --quiet")
          .code,
      0);
  convert_passes(
      in.path(),
      "-d half -d R=float -d G=float -d B=float -d Z=float --compression zip --tile 64 64", tiled);
  const std::string cmd = "filter " + (tiled / "passes.json") + " --coarse-levels 1 --out ";
  auto r = run_cli(cmd + roomy.path() + " --mem-mb 256");
  ASSERT_EQ(r.code, 0) << r.output;
  EXPECT_EQ(r.output.find("rings of the rows needed"), std::string::npos) << r.output;
  r = run_cli(cmd + tight.path() + " --mem-mb 1");
  const size_t at = r.output.find("at least ");
  ASSERT_NE(at, std::string::npos) << r.output;
  const int least = int(std::ceil(std::stod(r.output.substr(at + 9))));
  r = run_cli(cmd + tight.path() + " --mem-mb " + std::to_string(least));
  ASSERT_EQ(r.code, 0) << r.output;
  EXPECT_NE(r.output.find("rings of the rows needed"), std::string::npos) << r.output;
  for (const char* f : {"preview.exr", "average.exr"}) {
    const auto a = read_rgb(roomy / f), b = read_rgb(tight / f);
    for (int c = 0; c < 3; ++c) EXPECT_EQ(a.c[c], b.c[c]) << f;
  }
}

TEST(FilterJob, CheapPathOnAgreeingTilesStaysWithinItsTolerance) {
  // builtin:stiff has a uniform sky above its back wall: those tiles agree in every pass.
  testutil::TempDir dir, full, cheap, cheap_small;
  ASSERT_EQ(
      run_cli("render builtin:stiff --out " + dir.path() + " --passes 4 --spp 2 --quiet").code, 0);
  ASSERT_EQ(run_cli("filter " + dir.path() + " --out " + full.path() + " --quiet").code, 0);
  auto r = run_cli("filter " + dir.path() + " --out " + cheap.path() + " --agree-tol 1e-6");
  ASSERT_EQ(r.code, 0) << r.output;
  const size_t at = r.output.rfind(" passes agree");
  ASSERT_NE(at, std::string::npos) << r.output;
  const int left_out = std::stoi(r.output.substr(r.output.rfind(", ", at) + 2));
  EXPECT_GT(left_out, 0) << r.output;
  const auto a = read_rgb(full / "preview.exr"), b = read_rgb(cheap / "preview.exr");
  double worst = 0;
  for (int c = 0; c < 3; ++c)
    for (size_t i = 0; i < a.c[c].size(); ++i)
      worst = std::max(worst, double(std::abs(a.c[c][i] - b.c[c][i])));
  EXPECT_LE(worst, 1e-6);  // LDR values in [0, 1]: the tolerance is absolute there
  // With bands that are whole multiples of the tile height the decisions are budget-independent.
  ASSERT_EQ(run_cli("filter " + dir.path() + " --out " + cheap_small.path() +
                    " --agree-tol 1e-6 --mem-mb 24 --coarse-levels 2 --quiet")
                .code,
            0);
  EXPECT_TRUE(testutil::read_file(cheap / "preview.exr") ==
              testutil::read_file(cheap_small / "preview.exr"));
}

TEST(FilterJob, ExactShortcutsGiveTheFullPathsBits) {
  // builtin:wires has a sky (tiles of one colour) and builtin:clay one albedo: with and without
  // the kernel's shortcuts the previews hold the same bits, in every mode that has them.
  for (const char* scene : {"builtin:wires", "builtin:clay"}) {
    testutil::TempDir dir;
    ASSERT_EQ(run_cli(std::string("render ") + scene + " --out " + dir.path() +
                      " --passes 3 --spp 1 --quiet")
                  .code,
              0);
    for (const char* mode : {"progressive", "full"}) {
      testutil::TempDir with, without;
      auto r = run_cli("filter " + dir.path() + " --mode " + mode + " --out " + with.path());
      ASSERT_EQ(r.code, 0) << r.output;
      if (std::string(scene) == "builtin:wires")
        EXPECT_EQ(r.output.find(" 0 of one colour"), std::string::npos) << r.output;
      else
        EXPECT_EQ(r.output.find(" 0 feature terms left out"), std::string::npos) << r.output;
      ASSERT_EQ(run_cli("filter " + dir.path() + " --mode " + mode + " --out " + without.path() +
                        " --no-shortcuts --quiet")
                    .code,
                0);
      const auto a = read_rgb(with / "preview.exr"), b = read_rgb(without / "preview.exr");
      for (int c = 0; c < 3; ++c) EXPECT_EQ(a.c[c], b.c[c]) << scene << " " << mode;
    }
  }
}

// `filter IN --out OUT FLAGS --quiet` succeeded.
testing::AssertionResult filtered(const std::string& in, const std::string& out,
                                  const std::string& flags) {
  const auto r = run_cli("filter " + in + " --out " + out + " " + flags + " --quiet");
  if (r.code == 0) return testing::AssertionSuccess();
  return testing::AssertionFailure() << r.output;
}

TEST(FilterJob, TheRadiusNotGivenIsTheAdaptiveWeightsOwnAndThePapersElsewhere) {
  // No --radius: 5 with the adaptive weights in the progressive and full modes (the parameter
  // study's), 3 (the paper's 7x7 window) with the paper's weights and in the noshift mode.
  const std::string in = small_passes();
  auto preview = [&](const std::string& flags) {
    testutil::TempDir out;
    EXPECT_TRUE(filtered(in, out.path(), flags));
    return testutil::read_file(out / "preview.exr");
  };
  for (const std::string mode : {"full", "progressive"}) {
    SCOPED_TRACE(mode);
    const std::string given = preview("--mode " + mode);
    EXPECT_EQ(given, preview("--mode " + mode + " --radius 5"));
    EXPECT_NE(given, preview("--mode " + mode + " --radius 3"));
  }
  EXPECT_EQ(preview("--mode full --weights paper"),
            preview("--mode full --weights paper --radius 3"));
  EXPECT_EQ(preview("--mode noshift"), preview("--mode noshift --radius 3"));
  EXPECT_NE(preview("--mode noshift"), preview("--mode noshift --radius 5"));
}

// `filter IN FLAGS` in bands of at most max_rows rows (mem_mb, one thread) writes the bytes that
// the same command wrote into `whole`.
void expect_same_bytes_in_small_bands(const std::string& in, const std::string& whole,
                                      const std::string& flags, int max_rows, int mem_mb = 6) {
  testutil::TempDir tiny;
  auto r = run_cli("filter " + in + " --out " + tiny.path() + " " + flags + " --mem-mb " +
                   std::to_string(mem_mb) + " --threads 1");
  ASSERT_EQ(r.code, 0) << r.output;
  const size_t at = r.output.rfind("-row bands");
  ASSERT_NE(at, std::string::npos) << r.output;
  EXPECT_LE(std::stoi(r.output.substr(r.output.rfind(", ", at) + 2)), max_rows) << r.output;
  for (const char* f : {"preview.exr", "preview.png", "average.exr", "average.png"})
    EXPECT_TRUE(testutil::read_file(fs::path(whole) / f) == testutil::read_file(tiny / f)) << f;
}

TEST(FilterJob, TheEnergyPutBackIsTheReferenceStepOnTheFiltersOutput) {
  // The small Cornell box's 2-spp passes: the glass sphere's caustic comes as fireflies that the
  // noise weight takes out. The sweep's preview is filter::restore_reference over the preview of
  // the same sweep without it (--restore-sigma 0) and the passes' mean of LDR values, whatever
  // the bands. (The coarse level off: it comes before this step, which measures the excess
  // against the filter's own output;
  // FilterJob.TheCoarseLevelIsTheReferenceStepOnTheFiltersOutput.)
  const std::string in = small_passes();
  testutil::TempDir off, on;
  ASSERT_TRUE(filtered(in, off.path(), "--restore-sigma 0 --coarse 0"));
  ASSERT_TRUE(filtered(in, on.path(), "--coarse 0"));
  const auto pre = read_rgb(off / "preview.exr");
  filter::RgbImage avg;  // the passes' mean of LDR values
  avg.reset(pre.width, pre.height);
  for (int j = 0; j < 4; ++j) {
    char name[32];
    std::snprintf(name, sizeof name, "/pass_%04d.exr", j);
    const auto pass = ldr(read_rgb(in + name));
    for (int c = 0; c < 3; ++c)
      for (size_t i = 0; i < pass.c[c].size(); ++i) avg.c[c][i] += pass.c[c][i] / 4.0f;
  }
  const auto got = read_rgb(on / "preview.exr");
  filter::RgbImage want;
  want.reset(pre.width, pre.height);
  const float* a[3] = {avg.c[0].data(), avg.c[1].data(), avg.c[2].data()};
  const float* p[3] = {pre.c[0].data(), pre.c[1].data(), pre.c[2].data()};
  float* w[3] = {want.c[0].data(), want.c[1].data(), want.c[2].data()};
  filter::restore_reference(filter::FilterParams{}, pre.width, pre.height, a, p, w);
  double worst = 0.0, added = 0.0;
  size_t changed = 0;
  for (int c = 0; c < 3; ++c)
    for (size_t i = 0; i < pre.c[c].size(); ++i) {
      worst = std::max(worst, double(std::abs(got.c[c][i] - want.c[c][i])));
      changed += got.c[c][i] != pre.c[c][i];
      added += double(got.c[c][i]) - double(pre.c[c][i]);
    }
  EXPECT_LT(worst, 1e-5);
  EXPECT_GT(changed, pre.c[0].size() / 10) << "the scene has no excess to put back";
  EXPECT_GT(added, 0.0);
  // Bands of fewer rows than the spread's reach (16) give the same bytes.
  expect_same_bytes_in_small_bands(in, on.path(), "--coarse 0", 15);
}

TEST(FilterJob, TheCoarseLevelIsTheReferenceStepOnTheFiltersOutput) {
  // The small Cornell box's 2-spp passes: the sweep's preview (the energy put back off) is
  // filter::coarse_reference over the preview of the same sweep without the coarse level and the
  // passes, whatever the bands, with one coarse level and with two (nested in coarse_tile, and
  // in coarse_reference by its own recursion).
  const std::string in = small_passes();
  testutil::TempDir off;
  ASSERT_TRUE(filtered(in, off.path(), "--restore-sigma 0 --coarse 0"));
  const auto pre = read_rgb(off / "preview.exr");
  const auto passes = collect_inputs(in);
  const ChannelSet want = common_channels(passes, filter::FilterParams{});
  std::vector<PlanarImage> imgs;
  std::vector<filter::PassView> views;
  for (const PassInput& p : passes) imgs.push_back(testutil::read_pass(p.header, want));
  for (size_t j = 0; j < passes.size(); ++j) {
    filter::PassView v;
    for (int c = 0; c < kNumChannels; ++c) v.base[c] = imgs[j].plane(channel_at(c));
    v.row_stride = size_t(imgs[j].width());
    v.ring_rows = imgs[j].height();
    v.y_origin = imgs[j].region().y0;
    v.x_origin = imgs[j].region().x0;
    v.rows = imgs[j].region();
    v.shift = passes[j].shift;
    views.push_back(v);
  }
  std::vector<float> first_level;  // the one-level result, which the second must change
  for (const int levels : {1, 2}) {
    SCOPED_TRACE(levels);
    const std::string flags = "--restore-sigma 0 --coarse-levels " + std::to_string(levels);
    testutil::TempDir on;
    ASSERT_TRUE(filtered(in, on.path(), flags));
    filter::FilterParams params;
    params.radius = filter::default_radius(params.weights, filter::Mode::Progressive);  // the CLI's
    params.restore_sigma = 0.0f;
    params.coarse_levels = levels;
    const auto got = read_rgb(on / "preview.exr");
    filter::RgbImage want_img;
    want_img.reset(pre.width, pre.height);
    const float* p[3] = {pre.c[0].data(), pre.c[1].data(), pre.c[2].data()};
    float* w[3] = {want_img.c[0].data(), want_img.c[1].data(), want_img.c[2].data()};
    filter::coarse_reference(params, views, filter::Features::from(want),
                             passes[0].header.data_window, p, w);
    double worst = 0.0;
    size_t changed = 0, changed_by_second = 0;
    for (int c = 0; c < 3; ++c)
      for (size_t i = 0; i < pre.c[c].size(); ++i) {
        worst = std::max(worst, double(std::abs(got.c[c][i] - want_img.c[c][i])));
        changed += got.c[c][i] != pre.c[c][i];
        if (levels == 2) changed_by_second += got.c[c][i] != first_level[c * pre.c[0].size() + i];
      }
    EXPECT_LT(worst, 1e-5);
    EXPECT_GT(changed, pre.c[0].size() / 10) << "the coarse level changed next to nothing";
    if (levels == 1)
      for (int c = 0; c < 3; ++c)
        first_level.insert(first_level.end(), got.c[c].begin(), got.c[c].end());
    else
      EXPECT_GT(changed_by_second, pre.c[0].size() / 10)
          << "the second level changed next to nothing";
    // Bands of 8 rows (4 coarse rows; the compose reads 3 rows around; the second level's
    // blocks of 4 x 4 pixels straddle them) give the same bytes.
    expect_same_bytes_in_small_bands(in, on.path(), flags, 8, levels == 2 ? 8 : 6);
  }
}

// Short of memory, a sweep decodes its passes in fewer lanes (each holds a chunk's buffers) where
// that makes its band at least 1.5x as tall, else in one per worker thread; the outputs are the
// same bytes whatever the plan.
TEST(FilterJob, ShortOfMemoryASweepTradesDecodingLanesForATallerBand) {
  if (std::thread::hardware_concurrency() < 2) GTEST_SKIP() << "one core: one lane only";
  tbb::global_control two(tbb::global_control::max_allowed_parallelism, 2);
  testutil::TempDir dir, big;
  // ZIP's 16-line chunks: one lane's buffers are 2 x 16 rows of 10 channels, 500 KB at 400 wide
  ASSERT_EQ(run_cli("render --out " + dir.path() +
                    " --passes 3 --spp 1 --width 400 --height 120 --compression zip --quiet")
                .code,
            0);
  const auto passes = collect_inputs(dir.path());
  const filter::FilterParams params;
  const auto mode = filter::Mode::Progressive;
  const SweepStats whole =
      PreviewBuilder(big.path(), params, mode, size_t(900) << 20).sweep(passes);
  EXPECT_EQ(whole.decode_lanes, 2);
  const size_t lo = PreviewBuilder(big.path(), params, mode, 0).minimum_bytes(passes);
  int fewer = 0, both = 0;
  for (size_t budget = lo; budget < lo + (size_t(12) << 20); budget += 128 << 10) {
    const PreviewBuilder b(big.path(), params, mode, budget);
    const auto p = b.plan(passes), p1 = b.plan(passes, 1), p2 = b.plan(passes, 2);
    ASSERT_GT(p.band_rows, 0) << budget;
    EXPECT_LE(p.bytes, budget);
    EXPECT_EQ(p1.lanes, 1);
    EXPECT_EQ(p2.lanes, 2);
    EXPECT_GE(p1.band_rows, p2.band_rows) << budget;
    const bool taller = p1.band_rows > p2.band_rows && 2 * p1.band_rows >= 3 * p2.band_rows;
    EXPECT_EQ(p.lanes, taller ? 1 : 2) << budget;
    EXPECT_EQ(p.band_rows, taller ? p1.band_rows : p2.band_rows) << budget;
    if (p.lanes == 1 && fewer++ == 0) {  // the first such plan: a sweep follows it
      testutil::TempDir out;
      const SweepStats s = PreviewBuilder(out.path(), params, mode, budget).sweep(passes);
      EXPECT_EQ(s.decode_lanes, 1);
      EXPECT_EQ(s.band_rows, p.band_rows);
      EXPECT_EQ(s.peak_accounted_bytes, p.bytes);
      for (const char* f : {"preview.exr", "preview.png", "average.exr", "average.png"})
        EXPECT_TRUE(testutil::read_file(out / f) == testutil::read_file(big / f)) << f;
    }
    both += p.lanes == 2 && p.band_rows < 120;
  }
  EXPECT_GT(fewer, 0);  // the rule took fewer lanes somewhere in this range...
  EXPECT_GT(both, 0);   // ...and kept both somewhere short of the whole image
}
