// `shiftstack run` and `filter --watch`: equality with render + filter, resume after kill -9 and
// SIGTERM, settings mismatch, concurrent preview readers, passes arriving out of order.
#include <gtest/gtest.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <filesystem>
#include <fstream>
#include <limits>
#include <random>
#include <thread>
#include <utility>
#include <vector>

#include "exr_test_util.h"
#include "stream/atomic_file.h"
#include "stream/error_log.h"
#include "stream/eval.h"
#include "stream/pass_io.h"
#include "stream/stream.h"
#include "test_util.h"

using namespace shiftstack;
using namespace shiftstack::stream;
using testutil::run_cli;
namespace fs = std::filesystem;

namespace {

const char* kOutputs[] = {"preview.exr", "preview.png", "average.exr", "average.png"};
const std::string kSmall = " --passes 4 --spp 2 --width 64 --height 48 --quiet";

void expect_same_outputs(const std::string& a, const std::string& b) {
  for (const char* f : kOutputs)
    EXPECT_TRUE(testutil::read_file(a + "/" + f) == testutil::read_file(b + "/" + f)) << f;
}

// The relMSE (LDR) that `filter PASSES FLAGS` gives against REF, as errors.csv logs it; -1
// where a command fails (then the caller's comparison fails too).
double filtered_relmse(const std::string& passes, const std::string& flags,
                       const std::string& ref) {
  testutil::TempDir out;
  if (run_cli("filter " + passes + " --out " + out.path() + " " + flags + " --quiet").code != 0)
    return -1.0;
  const auto e = run_cli("eval " + out.path() + "/preview.exr --ref " + ref + " --ldr --json");
  const size_t at = e.output.find("\"relmse\":");
  return e.code == 0 && at != std::string::npos ? std::stod(e.output.substr(at + 9)) : -1.0;
}
// Field `col` (from 0) of errors.csv's row that starts with `prefix` ("\nfull,4,"); -1 where
// there is none.
double csv_field(const std::string& csv, const std::string& prefix, int col) {
  const size_t row = csv.find(prefix);
  if (row == std::string::npos) return -1.0;
  std::string line = csv.substr(row + 1, csv.find('\n', row + 1) - row - 1);
  for (int i = 0; i < col; ++i) line = line.substr(line.find(',') + 1);
  return std::stod(line.substr(0, line.find(',')));
}

// A reference for --ref: 2 unshifted passes of `spp` samples of the default scene.
bool render_reference(const std::string& dir, int spp, int w, int h) {
  const auto r = run_cli("render --out " + dir + " --passes 2 --spp " + std::to_string(spp) +
                         " --shift none --width " + std::to_string(w) + " --height " +
                         std::to_string(h) + " --quiet");
  EXPECT_EQ(r.code, 0) << r.output;
  return r.code == 0;
}

// The reference: one uninterrupted run, made once.
const std::string& reference_run(const std::string& settings) {
  static std::map<std::string, std::unique_ptr<testutil::TempDir>> runs;
  auto& d = runs[settings];
  if (!d) {
    d = std::make_unique<testutil::TempDir>();
    auto r = run_cli("run --out " + d->path() + settings);
    EXPECT_EQ(r.code, 0) << r.output;
  }
  return d->path();
}

}  // namespace

TEST(Run, EqualsRenderThenFilterBitForBit) {
  testutil::TempDir sep;
  const std::string ref = reference_run(kSmall);
  ASSERT_EQ(run_cli("render --out " + sep.path() + "/passes" + kSmall).code, 0);
  ASSERT_EQ(run_cli("filter " + sep.path() + "/passes --out " + sep.path() + " --quiet").code, 0);
  expect_same_outputs(ref, sep.path());
  for (int k = 0; k < 4; ++k) {
    const std::string f = "/passes/" + pass_file_name(k);
    EXPECT_TRUE(testutil::read_file(ref + f) == testutil::read_file(sep.path() + f)) << f;
  }
}

TEST(Run, SobolShiftsEqualRenderThenFilterAndDifferFromHammersley) {
  // Per-pixel shifts are not stored: the filter derives them from the header's scheme, seed and
  // index, so the separate filter must give the run's bits.
  testutil::TempDir sep;
  const std::string sobol = kSmall + " --shift sobol --seed 5";
  const std::string ref = reference_run(sobol);
  ASSERT_EQ(run_cli("render --out " + sep.path() + "/passes" + sobol).code, 0);
  ASSERT_EQ(run_cli("filter " + sep.path() + "/passes --out " + sep.path() + " --quiet").code, 0);
  expect_same_outputs(ref, sep.path());
  const auto h = read_pass_header(sep.path() + "/passes/" + pass_file_name(2));
  EXPECT_EQ(h.meta.scheme, ShiftScheme::Sobol);
  EXPECT_EQ(h.meta.seed, 5u);
  EXPECT_EQ(h.meta.pixel_shift(), PassShift::sobol(5, 2));
  const std::string ham = reference_run(kSmall + " --seed 5");
  EXPECT_FALSE(testutil::read_file(ref + "/preview.exr") ==
               testutil::read_file(ham + "/preview.exr"));
}

TEST(Run, ResumesAfterKillAtRandomMomentsBitIdentical) {
  const std::string settings = " --passes 6 --spp 4 --width 96 --height 64 --quiet";
  const std::string ref = reference_run(settings);
  std::mt19937 rng(12345);
  for (int trial = 0; trial < 4; ++trial) {
    testutil::TempDir dir;
    // Up to three kills at random moments, then a run to the end.
    for (int kill = 0; kill < 3; ++kill) {
      const pid_t pid = testutil::spawn_cli("run --out " + dir.path() + settings,
                                            dir.path() + "/log" + std::to_string(kill));
      std::this_thread::sleep_for(
          std::chrono::milliseconds(std::uniform_int_distribution<int>(20, 700)(rng)));
      ::kill(pid, SIGKILL);
      testutil::wait_exit(pid);
    }
    auto r = run_cli("run --out " + dir.path() + settings);
    ASSERT_EQ(r.code, 0) << r.output;
    expect_same_outputs(ref, dir.path());
    // No temp files left behind: the killed runs' were removed by the last one.
    for (auto& e : fs::directory_iterator(dir.path() + "/passes"))
      EXPECT_EQ(e.path().filename().string().rfind("pass_", 0), 0u) << e.path();
    for (auto& e : fs::directory_iterator(dir.path()))
      EXPECT_EQ(e.path().filename().string().find(".tmp-"), std::string::npos) << e.path();
  }
}

TEST(Run, SigtermStopsCleanlyAndTheRerunResumes) {
  const std::string settings = " --passes 6 --spp 16 --width 160 --height 120 --quiet";
  const std::string ref = reference_run(settings);
  testutil::TempDir dir;
  const pid_t pid = testutil::spawn_cli("run --out " + dir.path() + settings, dir.path() + "/log");
  const auto t0 = std::chrono::steady_clock::now();
  while (!fs::exists(dir.path() + "/passes/pass_0000.exr") &&
         std::chrono::steady_clock::now() - t0 < std::chrono::seconds(60))
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  const auto t_kill = std::chrono::steady_clock::now();
  ::kill(pid, SIGTERM);
  const int code = testutil::wait_exit(pid);
  const double stop_s =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t_kill).count();
  EXPECT_EQ(code, 143) << testutil::read_file(dir.path() + "/log");
  EXPECT_LT(stop_s, 5.0);
  EXPECT_NE(testutil::read_file(dir.path() + "/log").find("rerun the same command to resume"),
            std::string::npos);
  auto r =
      run_cli("run --out " + dir.path() + settings.substr(0, settings.size() - 8));  // not quiet
  ASSERT_EQ(r.code, 0) << r.output;
  EXPECT_NE(r.output.find("reused"), std::string::npos) << r.output;
  expect_same_outputs(ref, dir.path());
}

TEST(Run, OtherSettingsInTheSameFolderAreRefusedUnlessForced) {
  testutil::TempDir dir;
  ASSERT_EQ(run_cli("run --out " + dir.path() + kSmall).code, 0);
  const std::string before = testutil::read_file(dir.path() + "/preview.exr");
  auto r =
      run_cli("run --out " + dir.path() + " --passes 4 --spp 3 --width 64 --height 48 --quiet");
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.output.find("spp was 2, now 3"), std::string::npos) << r.output;
  EXPECT_EQ(testutil::count_lines(r.output), 1) << r.output;
  EXPECT_TRUE(testutil::read_file(dir.path() + "/preview.exr") == before);
  r = run_cli("run --out " + dir.path() +
              " --passes 4 --spp 3 --width 64 --height 48 --quiet --force");
  EXPECT_EQ(r.code, 0) << r.output;
  EXPECT_FALSE(testutil::read_file(dir.path() + "/preview.exr") == before);
}

// Passes that a `render` of other settings left in DIR/passes (no run.json there to compare) are
// not rendered over either: refused before anything is written, unless --force.
TEST(Run, PassesOfOtherSettingsInItsPassesFolderAreRefusedUnlessForced) {
  testutil::TempDir dir;
  const std::string passes = dir.path() + "/passes";
  ASSERT_EQ(
      run_cli("render --out " + passes + " --passes 4 --spp 3 --width 64 --height 48 --quiet").code,
      0);
  const std::string p0 = testutil::read_file(passes + "/pass_0000.exr");
  auto r = run_cli("run --out " + dir.path() + kSmall);
  EXPECT_EQ(r.code, 1) << r.output;
  EXPECT_NE(r.output.find(passes + "/pass_0000.exr: a pass of other settings is there: --spp 3 "
                                   "there, 2 asked"),
            std::string::npos)
      << r.output;
  EXPECT_EQ(testutil::count_lines(r.output), 1) << r.output;
  EXPECT_TRUE(testutil::read_file(passes + "/pass_0000.exr") == p0);
  EXPECT_FALSE(fs::exists(dir.path() + "/run.json"));
  EXPECT_FALSE(fs::exists(dir.path() + "/preview.exr"));
  r = run_cli("run --out " + dir.path() + kSmall + " --force");
  ASSERT_EQ(r.code, 0) << r.output;
  EXPECT_TRUE(testutil::read_file(dir.path() + "/preview.exr") ==
              testutil::read_file(reference_run(kSmall) + "/preview.exr"));
}

TEST(Run, ConcurrentReaderAlwaysDecodesThePreview) {
  testutil::TempDir dir;
  std::atomic<bool> stop{false};
  std::atomic<int> reads{0}, failures{0};
  std::string last_error;
  std::thread reader([&] {
    const std::string path = dir.path() + "/preview.exr";
    while (!stop) {
      if (!fs::exists(path)) continue;
      try {
        PassHeader h = read_pass_header(path);
        PassReader rd(h);
        std::vector<float> buf(size_t(h.data_window.area()) * 3);
        float* dst[kNumChannels] = {buf.data(), buf.data() + h.data_window.area(),
                                    buf.data() + 2 * h.data_window.area()};
        rd.read_rows(0, h.data_window.height(), ChannelSet::of_groups({ChannelGroup::Color}), dst,
                     size_t(h.data_window.width()));
        ++reads;
      } catch (const std::exception& e) {
        if (fs::exists(path)) {  // only a real decode failure counts
          ++failures;
          last_error = e.what();
        }
      }
    }
  });
  auto r =
      run_cli("run --out " + dir.path() + " --passes 8 --spp 1 --width 128 --height 96 --quiet");
  stop = true;
  reader.join();
  EXPECT_EQ(r.code, 0) << r.output;
  EXPECT_GT(reads.load(), 5);
  EXPECT_EQ(failures.load(), 0) << last_error;
}

TEST(Run, LogHasOneJsonObjectPerPass) {
  testutil::TempDir dir;
  auto r = run_cli("run --out " + dir.path() + kSmall + " --log " + dir.path() + "/run.jsonl");
  ASSERT_EQ(r.code, 0) << r.output;
  const std::string log = testutil::read_file(dir.path() + "/run.jsonl");
  EXPECT_EQ(testutil::count_lines(log), 4) << log;
  for (const char* key : {"\"pass\":", "\"render_s\":", "\"filter_s\":", "\"samples\":",
                          "\"peak_rss_mb\":", "\"swept\":", "\"preview_passes\":"})
    EXPECT_NE(log.find(key), std::string::npos) << key;
  // the coarse levels a sweep ran: two here (auto, with room), none over one pass (the mean)
  EXPECT_NE(log.find("\"coarse_levels\":2"), std::string::npos) << log;
  EXPECT_EQ(log.find("\"coarse_levels\":1"), std::string::npos) << log;
}

// Which preview holds each pass, from a run's JSONL log (one line per pass, in order), and
// whether the pass's record started the sweep (-1: started one and abandoned it for the last
// pass's; -2: started none, the last pass being due before it would end).
static std::vector<std::pair<int, int>> previews_of(const std::string& log) {
  std::vector<std::pair<int, int>> v;
  size_t at = 0;
  while ((at = log.find("\"swept\":", at)) != std::string::npos) {
    const bool swept = log.compare(at + 8, 4, "true") == 0;
    const size_t after = at + 8 + (swept ? 4 : 5);
    const bool abandoned = log.compare(after, 13, ",\"abandoned\":") == 0;
    const bool skipped = log.compare(after, 11, ",\"skipped\":") == 0;
    const bool deferred = log.compare(after, 12, ",\"deferred\":") == 0;
    const size_t p = log.find("\"preview_passes\":", at) + 17;
    v.push_back({std::stoi(log.substr(p)), abandoned  ? -1
                                           : skipped  ? -2
                                           : deferred ? -3
                                                      : int(swept)});
    ++at;
  }
  return v;
}

TEST(Run, ASweepTakesEveryPassInAndTheLastPreviewIsTheSame) {
  // A filter far slower than the renderer (radius 8, 12 passes of 1 spp): sweeps take several
  // passes at once, so the preview that holds a pass may be a later one, never an earlier one;
  // the last holds them all, with the bits of one sweep after every pass. (--preview-share 1:
  // a sweep whenever the filter is free; the default's share is APreviewShareHolds...'s.)
  const std::string settings =
      " --passes 12 --spp 1 --width 96 --height 64 --radius 8 --quiet --preview-share 1 --log ";
  testutil::TempDir a, b;
  ASSERT_EQ(run_cli("run --out " + a.path() + settings + a.path() + "/log.jsonl").code, 0);
  ASSERT_EQ(run_cli("run --out " + b.path() + settings + b.path() + "/log.jsonl --every-pass").code,
            0);
  expect_same_outputs(a.path(), b.path());
  const std::string la = testutil::read_file(a.path() + "/log.jsonl");
  const std::string lb = testutil::read_file(b.path() + "/log.jsonl");
  // One line per pass, in pass order (the filter and log nodes take records in order).
  for (const std::string* l : {&la, &lb}) {
    size_t at = 0;
    for (int k = 0; k < 12; ++k) {
      at = l->find("{\"pass\":", at);
      ASSERT_NE(at, std::string::npos) << k << "\n" << *l;
      EXPECT_EQ(std::stoi(l->substr(at + 8)), k) << *l;
      ++at;
    }
  }
  const auto pa = previews_of(la);
  const auto pb = previews_of(lb);
  ASSERT_EQ(pa.size(), 12u);
  ASSERT_EQ(pb.size(), 12u);
  int last = 0;
  bool abandoned = false, skipping = false;
  for (int k = 0; k < 12; ++k) {
    EXPECT_GE(pa[k].first, k + 1) << k;
    if (pa[k].second == -2) {  // the last pass due first: no sweep over fewer from here on
      EXPECT_FALSE(abandoned) << k;
      EXPECT_EQ(pa[k].first, 12) << k;
      skipping = true;
      continue;
    }
    if (skipping) {  // until the last sweep, which holds them all
      EXPECT_EQ(pa[k].first, 12) << k;
      EXPECT_NE(pa[k].second, -1) << k;
    }
    if (pa[k].second == -1) {  // abandoned once all 12 were in: a later sweep takes them
      EXPECT_FALSE(abandoned) << k;
      EXPECT_EQ(pa[k].first, 12) << k;
      abandoned = true;
      continue;
    }
    EXPECT_GE(pa[k].first, last) << k;
    if (pa[k].second == 1) {
      EXPECT_GT(pa[k].first, last) << k;  // a sweep adds passes
    }
    if (abandoned) {
      EXPECT_EQ(pa[k].second, 1) << k;  // the next record sweeps all of them
      EXPECT_EQ(pa[k].first, 12) << k;
      abandoned = false;
    }
    last = pa[k].first;
    EXPECT_EQ(pb[k].first, k + 1) << k;
    EXPECT_EQ(pb[k].second, 1) << k;  // --every-pass: never abandoned
  }
  EXPECT_FALSE(abandoned);
  EXPECT_EQ(pa.back().first, 12);
  EXPECT_EQ(pa.front().second, 1);  // the first pass finds the filter free
}

TEST(Run, APreviewShareHoldsSweepsBackAndTheFinalIsTheSame) {
  // --preview-share 0.0001: after the first sweep (never held: nothing is timed before it) the
  // sweeps have taken far more than 0.01 % of the run's time (whatever the machine), so the next
  // record waits (deferred, checked before the last-pass rule), and so does every one until the
  // last pass (or is skipped, the last pass due first); the last sweep holds all 12, with the bits
  // of the default's run. A share outside (0, 1] is refused before anything is written.
  const std::string settings =
      " --passes 12 --spp 1 --width 96 --height 64 --radius 8 --quiet --log ";
  testutil::TempDir a, b;
  ASSERT_EQ(run_cli("run --out " + a.path() + settings + a.path() + "/log.jsonl").code, 0);
  const auto r =
      run_cli("run --out " + b.path() + settings + b.path() + "/log.jsonl --preview-share 0.0001");
  ASSERT_EQ(r.code, 0) << r.output;
  expect_same_outputs(a.path(), b.path());
  const auto pb = previews_of(testutil::read_file(b.path() + "/log.jsonl"));
  ASSERT_EQ(pb.size(), 12u);
  EXPECT_EQ(pb.front(), std::make_pair(1, 1));  // the first pass's sweep
  int deferred = 0;
  for (int k = 1; k < 11; ++k) {
    EXPECT_TRUE(pb[k].second == -3 || pb[k].second == -2) << k << ": " << pb[k].second;
    deferred += pb[k].second == -3;
    if (pb[k].second == -3) {
      EXPECT_EQ(pb[k].first, 0) << k;  // its preview is a later one
    }
  }
  EXPECT_EQ(pb[1].second, -3);  // the second pass's record: deferred
  EXPECT_GT(deferred, 0);
  EXPECT_EQ(pb.back(), std::make_pair(12, 1));
  for (const char* bad : {"0", "1.5", "-1", "nan"}) {
    testutil::TempDir c;
    const auto e = run_cli("run --out " + c.path() + kSmall + " --preview-share " + bad);
    EXPECT_NE(e.code, 0) << bad;
    EXPECT_NE(e.output.find("--preview-share"), std::string::npos) << e.output;
    EXPECT_NE(e.output.find(std::string("got ") + bad), std::string::npos) << e.output;  // as given
    EXPECT_FALSE(fs::exists(fs::path(c.path()) / "passes")) << bad;
  }
}

// The next sweep's time, from the sweeps so far: a line through those over two passes or more once
// they span two pass counts (a sweep's fixed part kept, not scaled with the passes), else the last
// one's time in proportion to the passes.
TEST(Run, SweepTimesFitsALineThroughTheSweepsOverTwoPassesOrMore) {
  stream::SweepTimes t;
  EXPECT_EQ(t.estimate(4), -1.0);  // nothing timed
  t.add(1, 0.015);                 // the first sweep: the paper's path, in proportion only
  EXPECT_NEAR(t.estimate(4), 0.06, 1e-12);
  t.add(3, 0.045);  // one sweep over two or more: in proportion to it
  EXPECT_NEAR(t.estimate(8), 0.12, 1e-12);
  t.add(5, 0.055);  // two pass counts: the line 0.03 + 0.005 K, the first sweep not in it
  EXPECT_NEAR(t.estimate(8), 0.07, 1e-12);
  EXPECT_NEAR(t.estimate(16), 0.11, 1e-12);
  t.add(7, 0.065);  // on the line: the same
  EXPECT_NEAR(t.estimate(16), 0.11, 1e-12);
  t.add(9, 0.095);  // off it: least squares (K 3 5 7 9, t .045 .055 .065 .095: b 0.008, a 0.017)
  EXPECT_NEAR(t.estimate(10), 0.097, 1e-12);

  stream::SweepTimes down;  // times that fall with the passes (a busy machine): their mean
  down.add(2, 0.06);
  down.add(4, 0.04);
  EXPECT_NEAR(down.estimate(16), 0.05, 1e-12);
  stream::SweepTimes through0;  // a line whose intercept would be negative: through 0
  through0.add(2, 0.01);
  through0.add(4, 0.05);
  EXPECT_NEAR(through0.estimate(10), 10 * (2 * 0.01 + 4 * 0.05) / 20.0, 1e-12);
  stream::SweepTimes same;  // one pass count twice: in proportion to the last
  same.add(4, 0.04);
  same.add(4, 0.08);
  EXPECT_NEAR(same.estimate(8), 0.16, 1e-12);
}

TEST(Run, ThePapersProgressiveFoldSweepsEveryPass) {
  testutil::TempDir dir;
  ASSERT_EQ(run_cli("run --out " + dir.path() + kSmall + " --weights paper --radius 8 --log " +
                    dir.path() + "/log.jsonl")
                .code,
            0);
  const auto p = previews_of(testutil::read_file(dir.path() + "/log.jsonl"));
  ASSERT_EQ(p.size(), 4u);
  for (int k = 0; k < 4; ++k) EXPECT_EQ(p[k], std::make_pair(k + 1, 1)) << k;
}

TEST(Watch, PassesArrivingOutOfOrderGiveTheBatchResult) {
  testutil::TempDir src, watched, out, batch;
  ASSERT_EQ(run_cli("render --out " + src.path() + kSmall).code, 0);
  const pid_t pid = testutil::spawn_cli(
      "filter " + watched.path() + " --watch --passes 4 --timeout 60 --out " + out.path(),
      out.path() + "/../watch.log");
  for (int k : {2, 0, 3, 1}) {
    std::this_thread::sleep_for(std::chrono::milliseconds(150));
    const std::string tmp = watched.path() + "/.incoming.tmp";
    fs::copy_file(src.path() + "/" + pass_file_name(k), tmp);
    fs::rename(tmp, watched.path() + "/" + pass_file_name(k));  // arrives atomically, as writers do
  }
  EXPECT_EQ(testutil::wait_exit(pid), 0);
  ASSERT_EQ(run_cli("filter " + src.path() + " --out " + batch.path() + " --quiet").code, 0);
  expect_same_outputs(batch.path(), out.path());
}

TEST(Watch, PassesAlreadyThereGoIntoOneSweep) {
  testutil::TempDir src, one, every, paper, batch, batch_paper;
  ASSERT_EQ(run_cli("render --out " + src.path() + kSmall).code, 0);
  auto count = [](const std::string& out, const std::string& what) {
    int n = 0;
    for (size_t at = 0; (at = out.find(what, at)) != std::string::npos; ++at) ++n;
    return n;
  };
  auto r = run_cli("filter " + src.path() + " --watch --timeout 60 --out " + one.path());
  ASSERT_EQ(r.code, 0) << r.output;
  EXPECT_EQ(count(r.output, "preview of "), 1) << r.output;
  EXPECT_NE(r.output.find("preview of 4/4 passes"), std::string::npos) << r.output;
  r = run_cli("filter " + src.path() + " --watch --timeout 60 --every-pass --out " + every.path());
  ASSERT_EQ(r.code, 0) << r.output;
  EXPECT_EQ(count(r.output, "preview of "), 4) << r.output;
  r = run_cli("filter " + src.path() + " --watch --timeout 60 --weights paper --out " +
              paper.path());
  ASSERT_EQ(r.code, 0) << r.output;
  EXPECT_EQ(count(r.output, "preview of "), 4) << r.output;  // a fold: every pass in turn
  ASSERT_EQ(run_cli("filter " + src.path() + " --out " + batch.path() + " --quiet").code, 0);
  ASSERT_EQ(
      run_cli("filter " + src.path() + " --weights paper --out " + batch_paper.path() + " --quiet")
          .code,
      0);
  expect_same_outputs(batch.path(), one.path());
  expect_same_outputs(batch.path(), every.path());
  expect_same_outputs(batch_paper.path(), paper.path());
}

// Once the last pass files are in, the sweep over fewer passes is abandoned (the previews stay as
// they were) and the sweep over all of them starts: the result is the batch one.
TEST(Watch, ASweepOverFewerPassesIsAbandonedOnceAllAreIn) {
  testutil::TempDir src, watched, out, one;
  // a sweep of 2 passes (at radius 6) takes about 0.7 s here: far longer than the 50 ms between
  // looks at the folder
  ASSERT_EQ(
      run_cli("render --out " + src.path() + " --passes 4 --spp 1 --width 640 --height 480 --quiet")
          .code,
      0);
  auto arrive = [&](int k) {
    const std::string tmp = watched.path() + "/.incoming.tmp";
    fs::copy_file(src.path() + "/" + pass_file_name(k), tmp);
    fs::rename(tmp, watched.path() + "/" + pass_file_name(k));
  };
  arrive(1);
  arrive(0);  // both in at the start: the first sweep is over 2 passes
  const std::string log = out.path() + "/../abandon.log";
  const pid_t pid =
      testutil::spawn_cli("filter " + watched.path() +
                              " --watch --passes 4 --timeout 120 --radius 6 --out " + out.path(),
                          log);
  // The sweep has begun once its writers' temp files are there.
  auto sweeping = [&] {
    std::error_code ec;
    for (auto& e : fs::directory_iterator(out.path(), ec))
      if (e.path().filename().string().find(".tmp") != std::string::npos) return true;
    return false;
  };
  const auto t0 = std::chrono::steady_clock::now();
  while (!sweeping() && std::chrono::steady_clock::now() - t0 < std::chrono::seconds(60))
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  ASSERT_TRUE(sweeping());
  arrive(3);
  arrive(2);
  EXPECT_EQ(testutil::wait_exit(pid), 0);
  const std::string got = testutil::read_file(log);
  EXPECT_NE(got.find("preview of 2/4 passes abandoned"), std::string::npos) << got;
  EXPECT_EQ(got.find("preview of 2/4 passes in"), std::string::npos) << got;
  EXPECT_NE(got.find("preview of 4/4 passes in"), std::string::npos) << got;
  ASSERT_EQ(
      run_cli("filter " + src.path() + " --watch --timeout 60 --radius 6 --out " + one.path()).code,
      0);
  expect_same_outputs(one.path(), out.path());
}

// --preview-share with --watch, as in `run`: after the first sweep, one over fewer than N waits
// while the sweeps so far took more than that share of the watch's time; the last is made, and the
// previews are the batch filter's bits. Refused without --watch and outside (0, 1]. The share is
// 0.0001 so that the rule holds whatever the machine: at 0.01 a CI run's first sweep (under 6 ms)
// fell under 1 % of the third pass's arrival (0.6 s), and that preview was made.
TEST(Watch, APreviewShareDefersSweepsAndTheFinalIsTheSame) {
  testutil::TempDir src, watched, out, batch;
  ASSERT_EQ(run_cli("render --out " + src.path() + kSmall).code, 0);
  const std::string log = out.path() + "/../share.log";
  const pid_t pid = testutil::spawn_cli("filter " + watched.path() +
                                            " --watch --passes 4 --timeout 60 --preview-share "
                                            "0.0001 --out " +
                                            out.path(),
                                        log);
  for (int k = 0; k < 4; ++k) {
    std::this_thread::sleep_for(std::chrono::milliseconds(200));
    const std::string tmp = watched.path() + "/.incoming.tmp";
    fs::copy_file(src.path() + "/" + pass_file_name(k), tmp);
    fs::rename(tmp, watched.path() + "/" + pass_file_name(k));
  }
  EXPECT_EQ(testutil::wait_exit(pid), 0);
  const std::string got = testutil::read_file(log);
  EXPECT_NE(got.find("preview of 1/4 passes in"), std::string::npos) << got;  // never held
  EXPECT_NE(got.find("pass 2/4 in, its preview deferred"), std::string::npos) << got;
  EXPECT_NE(got.find("pass 3/4 in, its preview deferred"), std::string::npos) << got;
  EXPECT_EQ(got.find("preview of 2/4"), std::string::npos) << got;
  EXPECT_NE(got.find("preview of 4/4 passes in"), std::string::npos) << got;  // never held
  ASSERT_EQ(run_cli("filter " + src.path() + " --out " + batch.path() + " --quiet").code, 0);
  expect_same_outputs(batch.path(), out.path());
  testutil::TempDir c;
  auto r = run_cli("filter " + src.path() + " --preview-share 0.5 --out " + c.path());
  EXPECT_NE(r.code, 0);
  EXPECT_NE(r.output.find("--watch"), std::string::npos) << r.output;
  r = run_cli("filter " + src.path() + " --watch --timeout 5 --preview-share 2 --out " + c.path());
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.output.find("--preview-share"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("got 2"), std::string::npos) << r.output;
  EXPECT_FALSE(fs::exists(fs::path(c.path()) / "preview.exr"));
}

TEST(Watch, TimesOutWithAClearError) {
  testutil::TempDir watched, out;
  auto r =
      run_cli("filter " + watched.path() + " --watch --passes 2 --timeout 0.3 --out " + out.path());
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.output.find("timed out"), std::string::npos) << r.output;
}

TEST(Run, WithARefLogsErrorAgainstTimeForEveryPassAndMode) {
  testutil::TempDir ref, dir;
  ASSERT_TRUE(render_reference(ref.path(), 128, 64, 48));
  auto r = run_cli("run --out " + dir.path() + kSmall + " --ref " + ref.path() +
                   " --every-pass --log " + dir.path() + "/log.jsonl");
  ASSERT_EQ(r.code, 0) << r.output;
  const std::string csv = testutil::read_file(dir.path() + "/errors.csv");
  EXPECT_EQ(testutil::count_lines(csv), 1 + 4 + 4 + 4)
      << csv;  // header, average and progressive per pass, full, paper, paper_full, noshift
  for (const char* m : {"\naverage,4,", "\nprogressive,4,", "\nfull,4,", "\npaper,4,",
                        "\npaper_full,4,", "\nnoshift,4,"})
    EXPECT_NE(csv.find(m), std::string::npos) << m << "\n" << csv;
  // relMSE of the 4-pass average (6th field) against the 4-pass progressive preview.
  auto field = [&](const std::string& prefix, int col) { return csv_field(csv, prefix, col); };
  EXPECT_LT(field("\nprogressive,4,", 5), field("\naverage,4,", 5));
  EXPECT_LT(field("\naverage,4,", 5), field("\naverage,1,", 5));
  EXPECT_GT(field("\nprogressive,4,", 4), field("\nprogressive,1,", 4));  // wall time grows
  EXPECT_NE(testutil::read_file(dir.path() + "/log.jsonl").find("\"progressive_relmse\":"),
            std::string::npos);
  EXPECT_FALSE(fs::exists(dir / ".errors_pending"));  // the outputs kept for it are gone
  // The paper's variants at the paper's radius (3; the run's adaptive weights take 5): the same
  // error as `filter --weights paper --mode full` over the run's passes.
  const double want =
      filtered_relmse(dir.path() + "/passes", "--weights paper --mode full", ref.path());
  EXPECT_NEAR(field("\npaper_full,4,", 5), want, 1e-6 * want) << csv;
}

// A reference of another size is refused before anything is rendered or filtered (it had been
// found at the first evaluation, after the whole render); a --log that cannot be opened before
// run.json or the passes' folder is written.
TEST(Run, ABadRefOrLogIsRefusedBeforeAnythingIsWritten) {
  testutil::TempDir ref, dir;
  ASSERT_TRUE(render_reference(ref.path(), 2, 16, 12));
  auto r = run_cli("run --out " + dir.path() + "/run --passes 2 --spp 1 --width 32 --height 24 " +
                   "--quiet --ref " + ref.path());
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.output.find(ref.path() + ": reference size 16x12 differs from the image's 32x24"),
            std::string::npos)
      << r.output;
  EXPECT_FALSE(fs::exists(dir.path() + "/run/passes/pass_0000.exr"));
  EXPECT_FALSE(fs::exists(dir.path() + "/run/preview.exr"));
  ASSERT_EQ(run_cli("render --out " + dir.path() +
                    "/p --passes 2 --spp 1 --width 32 --height 24 "
                    "--quiet")
                .code,
            0);
  r = run_cli("filter " + dir.path() + "/p --out " + dir.path() + "/f --quiet --ref " + ref.path());
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.output.find("reference size 16x12 differs from the image's 32x24"), std::string::npos)
      << r.output;
  EXPECT_FALSE(fs::exists(dir.path() + "/f/preview.exr"));
  EXPECT_FALSE(fs::exists(dir.path() + "/f/errors.csv"));  // not begun either
  EXPECT_FALSE(fs::exists(dir.path() + "/run/errors.csv"));
  r = run_cli("run --out " + dir.path() + "/run2" + kSmall + " --log " + dir.path() +
              "/no_such_folder/log.jsonl");
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.output.find("log.jsonl: cannot open log file for appending"), std::string::npos)
      << r.output;
  EXPECT_FALSE(fs::exists(dir.path() + "/run2/run.json"));
  EXPECT_FALSE(fs::exists(dir.path() + "/run2/passes"));
}

// One process at a time in an output folder: a second `run` or `filter` on a folder that another
// holds is refused at once, naming its pid, and touches nothing; once the holder is gone the same
// command runs (and a holder killed with -9 leaves no lock behind: the resume tests).
TEST(Run, ASecondProcessOnTheSameFolderIsRefused) {
  testutil::TempDir dir;
  const std::string out = dir.path() + "/o";
  fs::create_directories(out);
  {
    const FolderLock held(out);  // as a running shiftstack holds it
    const std::string pid = "(pid " + std::to_string(::getpid()) + ")";
    auto r = run_cli("run --out " + out + kSmall);
    EXPECT_EQ(r.code, 1);
    EXPECT_NE(r.output.find(out + ": in use by another shiftstack process " + pid),
              std::string::npos)
        << r.output;
    EXPECT_EQ(testutil::count_lines(r.output), 1) << r.output;
    EXPECT_FALSE(fs::exists(out + "/passes/pass_0000.exr"));
    EXPECT_FALSE(fs::exists(out + "/run.json"));
    ASSERT_EQ(run_cli("render --out " + dir.path() +
                      "/p --passes 2 --spp 1 --width 16 --height 8 "
                      "--quiet")
                  .code,
              0);
    r = run_cli("filter " + dir.path() + "/p --out " + out + " --quiet");
    EXPECT_EQ(r.code, 1);
    EXPECT_NE(r.output.find("in use by another shiftstack process " + pid), std::string::npos)
        << r.output;
    EXPECT_FALSE(fs::exists(out + "/preview.exr"));
  }
  const auto r = run_cli("run --out " + out + kSmall);
  EXPECT_EQ(r.code, 0) << r.output;
}

// The temp files of a killed process (kill -9 leaves its writers no time to remove them) are
// removed by the next process in the folder: a long run killed again and again does not fill the
// disk. Those of a live process, or of another machine sharing the folder, stay.
TEST(Run, TempFilesOfKilledProcessesAreRemoved) {
  testutil::TempDir dir;
  const std::string out = dir.path() + "/o";
  fs::create_directories(out + "/passes");
  const AtomicFile probe(out + "/x.exr");  // a temp name of this (live) process
  const std::string live = probe.temp_path(), me = "-" + std::to_string(::getpid()) + "-";
  const pid_t child = ::fork();  // a pid that is gone
  if (child == 0) ::_exit(0);
  ASSERT_GT(child, 0);
  ::waitpid(child, nullptr, 0);
  const size_t at = live.rfind(me);
  ASSERT_NE(at, std::string::npos) << live;
  const std::string host_and = live.substr(live.rfind(".tmp-"), at - live.rfind(".tmp-"));
  const std::string dead = out + "/.preview.exr" + host_and + "-" + std::to_string(child) + "-0",
                    dead_pass = out + "/passes/.pass_0001.exr" + host_and + "-" +
                                std::to_string(child) + "-3",
                    other_host = out + "/.average.exr.tmp-zzzzzzzz-" + std::to_string(child) + "-0",
                    not_a_pid = out + "/.a.exr" + host_and + "-99999999999999999999-0",
                    not_digits = out + "/.b.exr" + host_and + "-12ab-0";
  for (const std::string& f : {live, dead, dead_pass, other_host, not_a_pid, not_digits})
    std::ofstream(f) << std::string(1000, 'x');
  const auto r = run_cli("run --out " + out + kSmall);
  ASSERT_EQ(r.code, 0) << r.output;
  EXPECT_NE(r.output.find("run: removed 1 temp file (0.0 MB) that killed processes left in " + out),
            std::string::npos)
      << r.output;
  EXPECT_NE(r.output.find("left in " + out + "/passes"), std::string::npos) << r.output;
  EXPECT_FALSE(fs::exists(dead));
  EXPECT_FALSE(fs::exists(dead_pass));
  EXPECT_TRUE(fs::exists(live));
  EXPECT_TRUE(fs::exists(other_host));
  EXPECT_TRUE(fs::exists(not_a_pid));
  EXPECT_TRUE(fs::exists(not_digits));
}

TEST(Run, AtItsModesDefaultRadiusComparesEachModeAtItsOwn) {
  // A noshift run (the paper's radius, 3) logs the adaptive full mode at the adaptive weights'
  // radius (5): the same error as `filter --mode full` over the run's passes.
  testutil::TempDir ref, dir;
  ASSERT_TRUE(render_reference(ref.path(), 64, 64, 48));
  auto r = run_cli("run --out " + dir.path() + kSmall + " --mode noshift --ref " + ref.path());
  ASSERT_EQ(r.code, 0) << r.output;
  const std::string csv = testutil::read_file(dir.path() + "/errors.csv");
  const double want = filtered_relmse(dir.path() + "/passes", "--mode full", ref.path());
  EXPECT_NEAR(csv_field(csv, "\nfull,4,", 5), want, 1e-6 * want) << csv;
}

TEST(Eval, ReferenceFolderReportsItsOwnNoise) {
  testutil::TempDir ref, img;
  ASSERT_TRUE(render_reference(ref.path(), 16, 40, 30));
  auto r = run_cli("eval " + ref.path() + "/pass_0000.exr --ref " + ref.path() + " --json");
  ASSERT_EQ(r.code, 0) << r.output;
  EXPECT_NE(r.output.find("\"ref_noise_relmse\":"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("\"edge_pixels\":"), std::string::npos) << r.output;
  ASSERT_EQ(
      run_cli("render --out " + img.path() + " --passes 2 --spp 16 --width 40 --height 30 --quiet")
          .code,
      0);
  r = run_cli("eval " + img.path() + "/pass_0000.exr --ref " + img.path());  // shifted: refused
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.output.find("unshifted"), std::string::npos) << r.output;
  r = run_cli("eval " + img.path() + "/pass_0000.exr --ref /nonexistent/ref.exr");
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.output.find("/nonexistent/ref.exr"), std::string::npos) << r.output;
  // An RGB-only reference has no edge mask of its own; --edges takes it from a pass file, and
  // a file of another size is refused.
  testutil::TempDir rgb;
  ASSERT_EQ(
      run_cli("filter " + img.path() + " --mode average --out " + rgb.path() + " --quiet").code, 0);
  r = run_cli("eval " + img.path() + "/pass_0001.exr --ref " + rgb.path() + "/average.exr --json");
  ASSERT_EQ(r.code, 0) << r.output;
  EXPECT_NE(r.output.find("\"edge_pixels\":0"), std::string::npos) << r.output;
  r = run_cli("eval " + img.path() + "/pass_0001.exr --ref " + rgb.path() +
              "/average.exr --edges " + ref.path() + "/pass_0000.exr --json");
  ASSERT_EQ(r.code, 0) << r.output;
  EXPECT_NE(r.output.find("\"edge_relmse\":"), std::string::npos) << r.output;
  EXPECT_EQ(r.output.find("\"edge_pixels\":0"), std::string::npos) << r.output;
  testutil::TempDir other;
  ASSERT_EQ(
      run_cli("render --out " + other.path() + " --passes 1 --spp 1 --width 8 --height 8 --quiet")
          .code,
      0);
  r = run_cli("eval " + img.path() + "/pass_0001.exr --ref " + rgb.path() +
              "/average.exr --edges " + other.path() + "/pass_0000.exr");
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.output.find("size differs"), std::string::npos) << r.output;
}

// The tone-mapped reference's own bias, from its halves: 0 where every pixel's halves lie under
// the clamp (the clamp is linear there), and where one half has a firefly the other lacks (a
// caustic not converged) the LDR of the mean is above the mean of the halves' LDRs: that gap is
// what is reported, with the block it is largest in.
TEST(Eval, ReferenceBiasInLdrFromItsHalves) {
  testutil::TempDir dir;
  constexpr int W = 48, H = 32;
  auto write = [&](const std::string& name, bool fireflies, int half) {
    std::vector<float> plane(size_t(W) * H);
    for (int y = 0; y < H; ++y)
      for (int x = 0; x < W; ++x) {
        float v = 0.3f + 0.2f * float((x * 7 + y * 3 + half * 5) % 11) / 11.0f;  // under 1
        // The caustic: the block x in [32, 48), y in [16, 32); every other pixel's half 0 holds
        // a firefly of 40 (mean 20.15: LDR 1), half 1 none (0.3): the halves' LDRs average 0.65.
        if (fireflies && x >= 32 && y >= 16 && (x + y) % 2 == 0) v = half == 0 ? 40.0f : 0.3f;
        plane[size_t(y) * W + x] = v;
      }
    testutil::write_grey_exr(dir.path() + "/" + name, W, H, plane);
  };
  for (bool ff : {false, true}) {
    const std::string tag = ff ? "ff" : "calm";
    write(tag + "_0.exr", ff, 0);
    write(tag + "_1.exr", ff, 1);
    testutil::write_passes_json(dir.path() + "/" + tag + ".json", {tag + "_0.exr", tag + "_1.exr"});
  }
  const Reference calm = load_reference(dir.path() + "/calm.json", 1.0f),
                  ff = load_reference(dir.path() + "/ff.json", 1.0f);
  EXPECT_EQ(calm.ldr_bias_relmse, 0.0);
  // 128 of the 1536 pixels, each channel g = 1 - 0.65 over y = 1.
  const double want = 128.0 * 0.35 * 0.35 / 1.01 / (W * H);
  EXPECT_NEAR(ff.ldr_bias_relmse, want, 1e-4 * want);
  EXPECT_EQ(ff.ldr_bias_x, 40);
  EXPECT_EQ(ff.ldr_bias_y, 24);
  // evaluate carries it for the LDR metrics only; the text warns where it is a notable part of
  // the error, the JSON always has it.
  const filter::RgbImage img = read_rgb_exr(dir.path() + "/calm_0.exr");
  const EvalResult e = evaluate(img, ff, true, 1.0f), hdr = evaluate(img, ff, false, 1.0f),
                   c = evaluate(img, calm, true, 1.0f);
  EXPECT_EQ(e.ref_bias_relmse, ff.ldr_bias_relmse);
  EXPECT_EQ(hdr.ref_bias_relmse, -1.0);
  EXPECT_TRUE(notable_ref_bias(e));
  EXPECT_FALSE(notable_ref_bias(c));
  EXPECT_NE(format_eval(e, false).find("reference not converged in LDR"), std::string::npos);
  EXPECT_NE(format_eval(e, false).find("pixel (40, 24)"), std::string::npos);
  // the reference measured against itself: no error to compare the bias with
  EXPECT_NE(format_eval(evaluate(ff.hdr, ff, true, 1.0f), false).find("(the error measured is 0)"),
            std::string::npos);
  EXPECT_EQ(format_eval(c, false).find("not converged"), std::string::npos);
  EXPECT_NE(format_eval(c, true).find("\"ref_bias_relmse\":0"), std::string::npos);
  EXPECT_EQ(format_eval(c, true).find("ref_bias_at"), std::string::npos);  // nowhere to name
  EXPECT_NE(format_eval(e, true).find("\"ref_bias_at\":[40,24]"), std::string::npos);
  const auto cli =
      run_cli("eval " + dir.path() + "/calm_0.exr --ref " + dir.path() + "/ff.json --ldr");
  ASSERT_EQ(cli.code, 0) << cli.output;
  EXPECT_NE(cli.output.find("reference not converged in LDR"), std::string::npos) << cli.output;

  // errors.csv: the column, and the warning once; a log an older version began keeps its columns.
  const std::string csv = dir.path() + "/errors.csv";
  {
    ErrorLog log(dir.path() + "/ff.json", csv, 1.0f);
    log.add("a", dir.path() + "/calm_0.exr", 1, 0, 0, 0);
  }
  std::string text = testutil::read_file(csv);
  EXPECT_TRUE(text.substr(0, text.find('\n')).ends_with(",ref_bias_relmse")) << text;
  EXPECT_NEAR(csv_field(text, "\na,1,", 14), ff.ldr_bias_relmse, 1e-5 * want) << text;
  const std::string old_header =
      "method,passes,render_s,filter_s,wall_s,relmse,smape,psnr,ssim,edge_relmse,edge_smape,"
      "edge_psnr,edge_ssim,ref_noise_relmse\n";
  std::ofstream(csv) << old_header;
  {
    ErrorLog log(dir.path() + "/ff.json", csv, 1.0f);
    log.add("a", dir.path() + "/calm_0.exr", 1, 0, 0, 0);
  }
  text = testutil::read_file(csv);
  const std::string row = text.substr(old_header.size());
  EXPECT_EQ(std::count(row.begin(), row.end(), ','), 13) << text;
}

// A NaN or Inf in a reference makes every figure against it wrong: refused, naming the file and
// the first such pixel, for a reference file and for one of a reference's passes. In the image
// measured they are counted and reported (the LDR metrics would take them as 0 or 1 silently).
TEST(Eval, NonFiniteReferenceIsRefusedAndNonFiniteImageSamplesReported) {
  testutil::TempDir dir;
  constexpr int W = 20, H = 10;
  auto write = [&](const std::string& name, int bad_x, int bad_y, float bad) {
    std::vector<float> plane(size_t(W) * H, 0.4f);
    if (bad_x >= 0) plane[size_t(bad_y) * W + bad_x] = bad;
    testutil::write_grey_exr(dir.path() + "/" + name, W, H, plane);
  };
  write("good_0.exr", -1, 0, 0);
  write("good_1.exr", -1, 0, 0);
  write("nan.exr", 7, 3, std::numeric_limits<float>::quiet_NaN());
  write("inf.exr", 2, 5, std::numeric_limits<float>::infinity());
  auto json = [&](const std::string& name, const std::string& a, const std::string& b) {
    testutil::write_passes_json(dir.path() + "/" + name, {a, b});
    return dir.path() + "/" + name;
  };
  const std::string good = json("good.json", "good_0.exr", "good_1.exr"),
                    bad = json("bad.json", "good_0.exr", "inf.exr");
  const std::string img = " " + dir.path() + "/good_0.exr --ref ";
  auto r = run_cli("eval" + img + dir.path() + "/nan.exr");
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.output.find("nan.exr: 3 non-finite colour samples (NaN or Inf), the first at pixel "
                          "(7, 3): a reference must be finite"),
            std::string::npos)
      << r.output;
  r = run_cli("eval" + img + bad + " --ldr");
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.output.find("inf.exr: 3 non-finite colour samples (NaN or Inf), the first at pixel "
                          "(2, 5)"),
            std::string::npos)
      << r.output;
  // `run --ref` loads it before rendering anything: refused up front, nothing written.
  testutil::TempDir out;
  r = run_cli("run --out " + out.path() + "/o --passes 1 --spp 1 --width 8 --height 8 --ref " +
              bad);
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.output.find("inf.exr: 3 non-finite"), std::string::npos) << r.output;
  EXPECT_FALSE(fs::exists(out.path() + "/o/passes/pass_0000.exr"));
  // The image measured: counted, the first named, in the text and the JSON.
  r = run_cli("eval " + dir.path() + "/nan.exr --ref " + good + " --ldr");
  ASSERT_EQ(r.code, 0) << r.output;
  EXPECT_NE(r.output.find("warning: the image has 3 non-finite colour samples (NaN or Inf), the "
                          "first at pixel (7, 3)"),
            std::string::npos)
      << r.output;
  r = run_cli("eval " + dir.path() + "/nan.exr --ref " + good + " --json");
  ASSERT_EQ(r.code, 0) << r.output;
  EXPECT_NE(r.output.find("\"nonfinite\":3"), std::string::npos) << r.output;
  // HDR: an infinite relMSE (JSON's "inf", not null), SMAPE a number (1 for those samples)
  EXPECT_NE(r.output.find("\"relmse\":\"inf\""), std::string::npos) << r.output;
  EXPECT_EQ(r.output.find("null"), std::string::npos) << r.output;
  r = run_cli("eval " + dir.path() + "/good_1.exr --ref " + good + " --json");
  EXPECT_NE(r.output.find("\"nonfinite\":0"), std::string::npos) << r.output;
}

// A reference rendered by another tool comes as a passes.json (shifts [0, 0]): read through the
// pass headers, so a channel map applies, and the same figures as our own folder of its passes.
TEST(Eval, ReferenceFromAPassesJsonWithAChannelMap) {
  testutil::TempDir ref, img, other;
  ASSERT_TRUE(render_reference(ref.path(), 8, 40, 30));
  ASSERT_EQ(
      run_cli("render --out " + img.path() + " --passes 2 --spp 4 --width 40 --height 30 --quiet")
          .code,
      0);
  // The reference's passes under other channel names, listed with a map.
  const char* names[] = {"beauty.r", "beauty.g", "beauty.b", "z", "n.x", "n.y", "n.z"};
  const Channel chans[] = {Channel::R,  Channel::G,  Channel::B, Channel::Z,
                           Channel::NX, Channel::NY, Channel::NZ};
  std::string json = "{\"passes\": [", shifted = json;
  for (int j = 0; j < 2; ++j) {
    const PassHeader h = read_pass_header(ref.path() + "/pass_000" + std::to_string(j) + ".exr");
    ASSERT_TRUE(h.channels.has(ChannelGroup::Depth) && h.channels.has(ChannelGroup::Normal));
    const int W = h.data_window.width(), H = h.data_window.height();
    std::vector<std::vector<float>> planes(7, std::vector<float>(size_t(W) * H));
    float* dst[kNumChannels] = {};
    for (int c = 0; c < 7; ++c) dst[int(chans[c])] = planes[c].data();
    ChannelSet want;
    for (auto g : {ChannelGroup::Color, ChannelGroup::Depth, ChannelGroup::Normal}) want.add(g);
    PassReader(h).read_rows(0, H, want, dst, size_t(W));
    const std::string file = "other_" + std::to_string(j) + ".exr";
    ExrWriter w(other.path() + "/" + file, W, H, {std::begin(names), std::end(names)},
                Compression::Zip, {});
    std::vector<const float*> src;
    for (auto& p : planes) src.push_back(p.data());
    w.write_rows(0, H, src.data(), size_t(W));
    w.commit();
    std::string map = "{";
    for (int c = 0; c < 7; ++c)
      map += std::string(c ? "," : "") + "\"" + std::string(channel_name(chans[c])) + "\": \"" +
             names[c] + "\"";
    const std::string sep = j ? "," : "";
    json += sep + "{\"file\": \"" + file + "\", \"shift\": [0, 0], \"channels\": " + map + "}}";
    shifted +=
        sep + "{\"file\": \"" + file + "\", \"shift\": [0.25, 0], \"channels\": " + map + "}}";
  }
  std::ofstream(other.path() + "/ref.json") << json << "]}";
  std::ofstream(other.path() + "/shifted.json") << shifted << "]}";
  const std::string image = " " + img.path() + "/pass_0000.exr --json --ref ";
  const auto a = run_cli("eval" + image + ref.path()),
             b = run_cli("eval" + image + other.path() + "/ref.json");
  ASSERT_EQ(a.code, 0) << a.output;
  ASSERT_EQ(b.code, 0) << b.output;
  EXPECT_EQ(a.output, b.output);  // the same reference, noise estimate and edge mask
  EXPECT_NE(b.output.find("\"ref_noise_relmse\":"), std::string::npos) << b.output;
  EXPECT_EQ(b.output.find("\"edge_pixels\":0"), std::string::npos) << b.output;
  const auto c = run_cli("eval" + image + other.path() + "/shifted.json");
  EXPECT_EQ(c.code, 1);
  EXPECT_NE(c.output.find("other_0.exr: a reference pass must be unshifted"), std::string::npos)
      << c.output;
}

// Passes whose shifts do not average to zero (the paper's formula, or another tool's) get a
// warning naming the offset; the default's zero-mean shifts and one pass do not.
TEST(FilterWarnings, OffGridShiftsAreNamed) {
  testutil::TempDir paper, centred, out, out2;
  const std::string common = " --passes 4 --spp 1 --width 24 --height 16 --quiet";
  ASSERT_EQ(run_cli("render --out " + paper.path() + common + " --shift hammersley").code, 0);
  ASSERT_EQ(run_cli("render --out " + centred.path() + common).code, 0);
  auto r = run_cli("filter " + paper.path() + " --out " + out.path() + " --mode full --quiet");
  ASSERT_EQ(r.code, 0) << r.output;
  EXPECT_NE(r.output.find("warning: the passes' shifts average (0, -0.125) px"), std::string::npos)
      << r.output;
  r = run_cli("filter " + centred.path() + " --out " + out2.path() + " --mode full --quiet");
  ASSERT_EQ(r.code, 0) << r.output;
  EXPECT_EQ(r.output.find("warning"), std::string::npos) << r.output;
  std::vector<PassInput> one = {collect_inputs(paper.path())[0]};
  EXPECT_FALSE(off_grid_mean(one));
  auto all = collect_inputs(paper.path());
  ASSERT_TRUE(off_grid_mean(all));
  EXPECT_FLOAT_EQ(off_grid_mean(all)->y, -0.125f);
  // the first 3 of 8 strata passes (cells 0-2 of 4): named as a run's passes not all in; the
  // first 4 (one round) and 5 (cell 0 twice, each cell once in the mean) are centred
  testutil::TempDir strata, part, out3;
  ASSERT_EQ(run_cli("render --out " + strata.path() +
                    " --passes 8 --spp 1 --width 24 --height 16 --quiet")
                .code,
            0);
  for (int j = 0; j < 3; ++j) {
    const std::string f = "pass_000" + std::to_string(j) + ".exr";
    std::filesystem::copy_file(strata.path() + "/" + f, part.path() + "/" + f);
  }
  r = run_cli("filter " + part.path() + " --out " + out3.path() + " --mode full --quiet");
  ASSERT_EQ(r.code, 0) << r.output;
  EXPECT_NE(r.output.find("warning: 3 of the 8 strata passes of a run, 3 of its 4 cells"),
            std::string::npos)
      << r.output;
  EXPECT_EQ(r.output.find("zero-mean shifts avoid it"), std::string::npos) << r.output;
  auto eight = collect_inputs(strata.path());
  const std::vector<PassInput> four(eight.begin(), eight.begin() + 4),
      five(eight.begin(), eight.begin() + 5);
  EXPECT_FALSE(off_grid_mean(four));
  EXPECT_FALSE(off_grid_mean(five));  // cell 0's second pass does not count again
}
