// End-to-end tests of the shiftstack binary: what a user types, what a user sees.
#include <gtest/gtest.h>

#include <algorithm>
#include <filesystem>
#include <fstream>

#include "exr_test_util.h"
#include "stream/eval.h"
#include "stream/pass_io.h"
#include "stream/stream.h"
#include "test_util.h"

using testutil::run_cli;
namespace fs = std::filesystem;

TEST(CliRender, WritesOnePassFilePerPassWithItsShift) {
  testutil::TempDir dir;
  auto r = run_cli("render builtin:cornell --out " + dir.path() +
                   " --passes 4 --spp 2 --width 40 --height 30 --quiet");
  ASSERT_EQ(r.code, 0) << r.output;
  for (int k = 0; k < 4; ++k) {
    const auto h =
        shiftstack::stream::read_pass_header(dir / shiftstack::stream::pass_file_name(k));
    EXPECT_EQ(h.meta.index, k);
    EXPECT_EQ(h.meta.passes, 4);
    EXPECT_EQ(h.meta.shift, shiftstack::strata_shift(k, 4));  // the default
    EXPECT_EQ(h.meta.scheme, shiftstack::ShiftScheme::Strata);
  }
  EXPECT_FALSE(fs::exists(dir / "pass_0004.exr"));
  EXPECT_EQ(r.output.find("render: done"), std::string::npos) << r.output;  // --quiet
  // without --quiet its last line gives the passes' time (as `run` times its passes), which
  // scripts/bench_quality.sh charges its baselines; a rerun says what it reused
  testutil::TempDir other;
  r = run_cli("render builtin:cornell --out " + other.path() +
              " --passes 2 --spp 2 --width 40 --height 30");
  ASSERT_EQ(r.code, 0) << r.output;
  double s = -1;
  const size_t at = r.output.find("render: done, 2 passes in ");
  ASSERT_NE(at, std::string::npos) << r.output;
  ASSERT_EQ(std::sscanf(r.output.c_str() + at, "render: done, 2 passes in %lf s", &s), 1);
  EXPECT_GT(s, 0.0);
  EXPECT_LT(s, 60.0);
  r = run_cli("render builtin:cornell --out " + other.path() +
              " --passes 2 --spp 2 --width 40 --height 30");
  ASSERT_EQ(r.code, 0) << r.output;
  EXPECT_NE(r.output.find("render: done, 0 passes in "), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("2 complete ones reused"), std::string::npos) << r.output;
}

TEST(CliRender, PassRangeInAnotherProcessGivesIdenticalFiles) {
  testutil::TempDir a, b;
  const std::string common = " --passes 3 --spp 2 --width 33 --height 21 --seed 9 --quiet";
  ASSERT_EQ(run_cli("render --out " + a.path() + common + " --threads 1").code, 0);
  ASSERT_EQ(run_cli("render --out " + b.path() + common + " --pass-range 2:3 --threads 2").code, 0);
  ASSERT_EQ(run_cli("render --out " + b.path() + common + " --pass-range 0:2").code, 0);
  for (int k = 0; k < 3; ++k) {
    const std::string f = shiftstack::stream::pass_file_name(k);
    EXPECT_TRUE(testutil::read_file(a / f) == testutil::read_file(b / f)) << f;
  }
}

TEST(CliRender, RerunReusesCompletePasses) {
  testutil::TempDir dir;
  const std::string cmd =
      "render --out " + dir.path() + " --passes 2 --spp 1 --width 16 --height 16";
  ASSERT_EQ(run_cli(cmd).code, 0);
  auto r = run_cli(cmd);
  ASSERT_EQ(r.code, 0);
  EXPECT_NE(r.output.find("reused"), std::string::npos) << r.output;
}

// A rerun with other settings must not render over the passes there (hours of samples lost to a
// mistyped --spp): it is refused up front, naming the file and what differs, unless --force.
TEST(CliRender, RefusesPassesOfOtherSettingsUnlessForced) {
  testutil::TempDir dir;
  const std::string out = " --out " + dir.path() + " --width 16 --height 16 --quiet";
  ASSERT_EQ(run_cli("render builtin:cornell --passes 2 --spp 1" + out).code, 0);
  const std::string p0 = testutil::read_file(dir / "pass_0000.exr"),
                    p1 = testutil::read_file(dir / "pass_0001.exr");
  struct Case {
    std::string args, file, must_contain;
  };
  const Case cases[] = {
      {"--passes 2 --spp 2", "pass_0000.exr", "--spp 1 there, 2 asked"},
      {"--passes 2 --spp 1 --seed 3", "pass_0000.exr", "--seed 0 there, 3 asked"},
      {"--passes 2 --spp 1 --shift none", "pass_0000.exr", "--shift strata there, none asked"},
      {"--passes 4 --spp 1", "pass_0000.exr", "--passes 2 there, 4 asked"},
      {"--passes 2 --spp 1 --max-depth 2", "pass_0000.exr", "the scene or a setting"},
      {"--passes 2 --spp 2 --pass-range 1:2", "pass_0001.exr", "--spp 1 there, 2 asked"},
  };
  for (const auto& c : cases) {
    auto r = run_cli("render builtin:cornell " + c.args + out);
    EXPECT_EQ(r.code, 1) << c.args << "\n" << r.output;
    EXPECT_NE(
        r.output.find(dir / c.file + ": a pass of other settings is there: " + c.must_contain),
        std::string::npos)
        << c.args << "\n"
        << r.output;
    EXPECT_NE(r.output.find("--force to replace it"), std::string::npos) << r.output;
    EXPECT_EQ(testutil::count_lines(r.output), 1) << c.args << "\n" << r.output;
    EXPECT_TRUE(testutil::read_file(dir / "pass_0000.exr") == p0) << c.args;
    EXPECT_TRUE(testutil::read_file(dir / "pass_0001.exr") == p1) << c.args;
  }
  // a pass of an older shiftstack, which wrote no depth unit (its sky at 1e30 scene units), is
  // not mixed in with the new ones
  {
    namespace st = shiftstack::stream;
    const st::PassHeader h = st::read_pass_header(dir / "pass_0001.exr");
    ASSERT_EQ(h.meta.depth_unit, 2);  // the Cornell box's extent: 2^2
    shiftstack::PassMeta meta = h.meta;
    meta.depth_unit = 0;
    st::PassWriter w(dir / "pass_0001.exr", meta, st::Compression::Zip);
    w.write_rows(testutil::read_pass(h, h.channels));
    w.commit();
    const std::string old = testutil::read_file(dir / "pass_0001.exr");
    auto r = run_cli("render builtin:cornell --passes 2 --spp 1" + out);
    EXPECT_EQ(r.code, 1) << r.output;
    EXPECT_NE(r.output.find("pass_0001.exr: a pass of other settings is there: its depth unit "
                            "differs (2^0 there, 2^2 now: an older shiftstack wrote it)"),
              std::string::npos)
        << r.output;
    EXPECT_TRUE(testutil::read_file(dir / "pass_0001.exr") == old);
  }
  // an EXR shiftstack did not write is not rendered over either
  testutil::TempDir foreign;
  testutil::write_grey_exr(foreign / "pass_0000.exr", 16, 16, std::vector<float>(256, 0.5f));
  const std::string theirs = testutil::read_file(foreign / "pass_0000.exr");
  auto r = run_cli("render builtin:cornell --passes 1 --spp 1 --out " + foreign.path() +
                   " --width 16 --height 16 --quiet");
  EXPECT_EQ(r.code, 1) << r.output;
  EXPECT_NE(r.output.find("pass_0000.exr: an EXR that shiftstack did not write is there"),
            std::string::npos)
      << r.output;
  EXPECT_TRUE(testutil::read_file(foreign / "pass_0000.exr") == theirs);
  // --force replaces them
  r = run_cli("render builtin:cornell --passes 2 --spp 2 --force" + out);
  ASSERT_EQ(r.code, 0) << r.output;
  EXPECT_EQ(shiftstack::stream::read_pass_header(dir / "pass_0000.exr").meta.spp, 2);
  EXPECT_EQ(shiftstack::stream::read_pass_header(dir / "pass_0001.exr").meta.spp, 2);
  // a file that is no EXR at all (nothing in it to keep) is rendered again
  { std::ofstream(dir / "pass_0001.exr", std::ios::trunc) << "not an EXR"; }
  r = run_cli("render builtin:cornell --passes 2 --spp 2" + out);
  ASSERT_EQ(r.code, 0) << r.output;
  EXPECT_EQ(shiftstack::stream::read_pass_header(dir / "pass_0001.exr").meta.spp, 2);
  // the same pass with its constant AOVs stored (--keep-constant-aovs) holds the same pixels: no
  // refusal (builtin:clay's albedo is one value at this size)
  testutil::TempDir clay;
  const std::string c =
      " --passes 1 --spp 1 --out " + clay.path() + " --width 16 --height 16 --quiet";
  ASSERT_EQ(run_cli("render builtin:clay" + c).code, 0);
  ASSERT_TRUE(shiftstack::stream::read_pass_header(clay / "pass_0000.exr").constant.count() > 0);
  r = run_cli("render builtin:clay --keep-constant-aovs" + c);
  ASSERT_EQ(r.code, 0) << r.output;
  EXPECT_EQ(shiftstack::stream::read_pass_header(clay / "pass_0000.exr").constant.count(), 0u);
}

TEST(CliRender, BadArgumentsGiveOneLineErrorsAndNonZeroExit) {
  testutil::TempDir dir;
  struct Case {
    std::string args, must_contain;
  };
  const Case cases[] = {
      {"render builtin:nope --out " + dir.path(), "builtin:nope"},
      {"render scene.xyz --out " + dir.path(), "scene.xyz"},
      {"render --out " + dir.path() + " --passes 0", "--passes"},
      {"render --out " + dir.path() + " --width -3", "--width"},
      {"render --out " + dir.path() + " --spp 0", "--spp"},
      {"render --out " + dir.path() + " --width 3000000 --height 2", "too large"},
      {"render --out " + dir.path() + " --pass-range 5:2", "--pass-range"},
      {"render --out " + dir.path() + " --pass-range x", "--pass-range"},
      {"render --out " + dir.path() + " --shift sideways", "--shift"},
      {"render --out " + dir.path() + " --seed -1", "--seed: must be >= 0"},  // not 2^64 - 1
      // not saturated to 2^64 - 1 (the same passes as that seed's)
      {"render --out " + dir.path() + " --seed 18446744073709551616", "past 2^64 - 1"},
      {"render --out " + dir.path() + " --spp many", "shiftstack: error: Could not convert"},
      {"rendr --out " + dir.path(),
       "shiftstack: error: rendr: unknown command (the commands: render, filter, run, eval)"},
      {"render --out /proc/shiftstack_cannot_write_here", "/proc/shiftstack_cannot_write_here"},
      // past the ray origins Embree takes (its own check aborted the process: an assertion)
      {"render --out " + dir.path() + " --camera-pos 0,1,1e30",
       "--camera-pos/--look-at/--up/--fov: camera is 2.5e+29 times the scene's size from the "
       "origin, past the 1.84e+18 the ray tracer takes: place it nearer"},
  };
  for (const auto& c : cases) {
    auto r = run_cli(c.args);
    EXPECT_NE(r.code, 0) << c.args;  // (2 where the command line does not parse, else 1)
    EXPECT_NE(r.output.find(c.must_contain), std::string::npos) << c.args << "\n" << r.output;
    EXPECT_EQ(testutil::count_lines(r.output), 1) << c.args << "\n" << r.output;
  }
  EXPECT_TRUE(fs::is_empty(dir.path()));
}

TEST(CliRender, HelpPrintsEveryDefault) {
  auto r = run_cli("render --help");
  EXPECT_EQ(r.code, 0);
  for (const char* s : {"--passes INT=8", "--spp INT=8", "--width INT=320", "--height INT=240",
                        "--shift TEXT=strata", "--compression TEXT=zip"})
    EXPECT_NE(r.output.find(s), std::string::npos) << s;
}

TEST(CliRender, SaysWhatTheSceneDoesNotNeedAndRecordsItInThePass) {
  testutil::TempDir dir;
  auto r = run_cli("render builtin:cornell --out " + dir.path() +
                   " --passes 1 --spp 1 --width 8 --height 8");
  ASSERT_EQ(r.code, 0) << r.output;
  EXPECT_NE(r.output.find("left out for builtin:cornell: environment lookups (no environment)"),
            std::string::npos)
      << r.output;
  const auto h = shiftstack::stream::read_pass_header(dir / "pass_0000.exr");
  EXPECT_EQ(h.string_attrs.at("shiftstack/leftOut"), "environment lookups (no environment)");
}

TEST(CliRender, ChannelsWithOneValueAreLeftOutAndTheFilterGivesTheSameBits) {
  // builtin:clay is untextured and all one white: its albedo is one value over every pass.
  testutil::TempDir lean, full, lean_out, full_out;
  const std::string common = " --passes 3 --spp 2 --width 64 --height 48 --quiet";
  ASSERT_EQ(run_cli("render builtin:clay --out " + lean.path() + common).code, 0);
  ASSERT_EQ(
      run_cli("render builtin:clay --out " + full.path() + common + " --keep-constant-aovs").code,
      0);
  for (int k = 0; k < 3; ++k) {
    const auto h =
        shiftstack::stream::read_pass_header(lean / shiftstack::stream::pass_file_name(k));
    EXPECT_TRUE(h.constant.has(shiftstack::ChannelGroup::Albedo));
    EXPECT_TRUE(h.channels.has(shiftstack::ChannelGroup::Albedo));  // logically present
    EXPECT_EQ(h.file_channels, 7);
    EXPECT_FLOAT_EQ(h.constant_value[int(shiftstack::Channel::AlbedoG)], 0.73f);
    // (and the diffuse channel: every surface is diffuse)
    EXPECT_TRUE(h.constant.has(shiftstack::ChannelGroup::Diffuse));
    EXPECT_EQ(h.constant_value[int(shiftstack::Channel::Diffuse)], 1.0f);
    EXPECT_NE(h.string_attrs.at("shiftstack/leftOut").find("albedo, diffuse channels (one value"),
              std::string::npos);
    const auto f =
        shiftstack::stream::read_pass_header(full / shiftstack::stream::pass_file_name(k));
    EXPECT_EQ(f.file_channels, 11);
    EXPECT_EQ(f.constant.count(), 0);
  }
  for (const char* mode : {"progressive", "full", "noshift"}) {
    ASSERT_EQ(run_cli("filter " + lean.path() + " --mode " + mode + " --out " + lean_out.path() +
                      " --quiet")
                  .code,
              0);
    ASSERT_EQ(run_cli("filter " + full.path() + " --mode " + mode + " --out " + full_out.path() +
                      " --quiet")
                  .code,
              0);
    // The same pixels (the files differ only in the input signature, which hashes file sizes).
    for (const char* f : {"preview.exr", "average.exr"}) {
      const auto a = shiftstack::stream::read_rgb_exr(lean_out / f),
                 b = shiftstack::stream::read_rgb_exr(full_out / f);
      for (int c = 0; c < 3; ++c) EXPECT_EQ(a.c[c], b.c[c]) << mode << " " << f;
    }
    EXPECT_TRUE(testutil::read_file(lean_out / "preview.png") ==
                testutil::read_file(full_out / "preview.png"))
        << mode;
  }
  // --keep-constant-aovs does not reuse lean files.
  auto r = run_cli("render builtin:clay --out " + lean.path() + common + " --keep-constant-aovs");
  ASSERT_EQ(r.code, 0);
  EXPECT_TRUE(testutil::read_file(lean / "pass_0001.exr") ==
              testutil::read_file(full / "pass_0001.exr"));
}

// The diffuse channel: 1 where every sample's first hit is diffuse or the sky, 0 on the glass and
// metal spheres of builtin:cornell, a fraction between on their edges; stored there, left out
// (one value, 1) where every surface is diffuse (the clay test above).
TEST(CliRender, DiffuseChannelMarksGlassAndMetal) {
  testutil::TempDir dir;
  ASSERT_EQ(run_cli("render builtin:cornell --out " + dir.path() +
                    " --passes 1 --spp 4 --width 64 --height 48 --quiet")
                .code,
            0);
  const auto h = shiftstack::stream::read_pass_header(dir / "pass_0000.exr");
  ASSERT_FALSE(h.constant.has(shiftstack::ChannelGroup::Diffuse));
  EXPECT_EQ(h.file_channels, 11);
  const auto img = testutil::read_pass(h, shiftstack::ChannelSet::all());
  const float* d = img.plane(shiftstack::Channel::Diffuse);
  const size_t n = size_t(h.data_window.area());
  size_t ones = 0, zeros = 0, between = 0;
  for (size_t i = 0; i < n; ++i) {
    ASSERT_GE(d[i], 0.0f);
    ASSERT_LE(d[i], 1.0f);
    ones += d[i] == 1.0f;
    zeros += d[i] == 0.0f;
    between += d[i] > 0.0f && d[i] < 1.0f;
  }
  EXPECT_GT(ones, n * 6 / 10);  // the box
  EXPECT_GT(zeros, n / 30);     // the spheres
  EXPECT_GT(between, 0u);       // their edges
  // the spheres' rows: the lower half of the image, where the spheres stand on the floor
  size_t low_zeros = 0;
  for (int y = h.data_window.height() / 2; y < h.data_window.height(); ++y)
    for (int x = 0; x < h.data_window.width(); ++x)
      low_zeros += d[size_t(y) * h.data_window.width() + x] == 0.0f;
  EXPECT_GT(low_zeros, zeros * 8 / 10);
}

// Passes a and b hold the same pixels in every channel (a constant one as its value) and differ
// in their file at most by the channels that a leaves out as one value: `left_out` of them.
void expect_same_pass(const fs::path& a, const fs::path& b, int left_out) {
  const auto ha = shiftstack::stream::read_pass_header(a.string()),
             hb = shiftstack::stream::read_pass_header(b.string());
  EXPECT_EQ(ha.file_channels + left_out, hb.file_channels);
  const auto pa = testutil::read_pass(ha, shiftstack::ChannelSet::all()),
             pb = testutil::read_pass(hb, shiftstack::ChannelSet::all());
  const size_t n = size_t(ha.data_window.area());
  for (int c = 0; c < shiftstack::kNumChannels; ++c) {
    const float *x = pa.plane(shiftstack::channel_at(c)), *y = pb.plane(shiftstack::channel_at(c));
    EXPECT_TRUE(std::equal(x, x + n, y)) << a << " " << c;
  }
}

TEST(CliRender, ProbeRowsCatchAFirstStripOfSky) {
  // At 1024 wide a strip is 16 rows: builtin:wires' first strip is all sky (one depth, normal and
  // albedo), the rest is not. The probe rows spread over the rest see the wires, so the pass is
  // rendered once, with the channels stored: the pixels that --keep-constant-aovs writes, and the
  // same file but for the diffuse channel (every surface diffuse: one value, left out).
  EXPECT_EQ(shiftstack::stream::probe_rows(96, 16), (std::vector<int>{24, 40, 56, 72, 88}));
  EXPECT_TRUE(shiftstack::stream::probe_rows(120, 112).empty());
  testutil::TempDir a, b;
  const std::string common = " --passes 1 --spp 1 --width 1024 --height 96 --seed 3";
  auto r = run_cli("render builtin:wires --out " + a.path() + common);
  ASSERT_EQ(r.code, 0) << r.output;
  EXPECT_EQ(r.output.find("not one value over the whole pass"), std::string::npos) << r.output;
  ASSERT_EQ(
      run_cli("render builtin:wires --out " + b.path() + common + " --keep-constant-aovs --quiet")
          .code,
      0);
  expect_same_pass(a / "pass_0000.exr", b / "pass_0000.exr", 1);
  EXPECT_EQ(shiftstack::stream::read_pass_header(a / "pass_0000.exr").file_channels, 10);
}

TEST(CliRender, AWrongGuessIsRenderedAgainWithTheChannels) {
  // One small triangle against the sky, seen only on rows 29-33 of 96: neither the first strip
  // (rows 0-15) nor a probe row (24, 40, ...) sees it, so depth, normal and albedo are guessed to
  // have one value; strip 16-31 breaks the guess and the pass is rendered again with them,
  // giving the pixels that --keep-constant-aovs writes (the diffuse channel, 1, left out).
  testutil::TempDir dir, a, b;
  {
    std::ofstream f(dir / "tri.obj");
    f << "v -1 0.26 -10\nv 1 0.26 -10\nv 0 0.34 -10\nf 1 2 3\n";
  }
  const std::string common =
      " --passes 1 --spp 1 --width 1024 --height 96 --seed 3 "
      "--camera-pos 0,0,0 --look-at 0,0,-1 --fov 10";
  auto r = run_cli("render " + dir / "tri.obj" + " --out " + a.path() + common);
  ASSERT_EQ(r.code, 0) << r.output;
  EXPECT_NE(r.output.find("depth, normal, albedo not one value over the whole pass"),
            std::string::npos)
      << r.output;  // all three found in one strip: one second try, not three
  ASSERT_EQ(run_cli("render " + dir / "tri.obj" + " --out " + b.path() + common +
                    " --keep-constant-aovs --quiet")
                .code,
            0);
  expect_same_pass(a / "pass_0000.exr", b / "pass_0000.exr", 1);
  EXPECT_EQ(shiftstack::stream::read_pass_header(a / "pass_0000.exr").file_channels, 10);
}
