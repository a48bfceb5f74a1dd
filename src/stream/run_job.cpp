// The product's main job: a oneTBB flow graph
//
//   input_node(pass index) -> limiter(2) -> render -> validate -> sequencer -> collect
//                                 ^------------------- decrement ---------------------'|
//                                    log <- sequencer <- filter <- sequencer <----------'
//
// Render and filter each run one sweep or pass at a time (their inner loops are TBB-parallel),
// so rendering goes on while a sweep runs, on the shared cores without oversubscription; the
// limiter keeps at most two passes in rendering; the sequencer restores index order, and collect
// appends each validated pass to the list of passes in. A serial function_node does not keep its
// outputs in order (oneTBB spawns the next queued body before it hands the current output on), so
// a sequencer sits in front of the filter and the log node too, and both pull (rejecting policy)
// records in pass order. A sweep takes every pass in by the time
// it starts (where the previews allow it, PreviewBuilder::folds): a filter slower than the
// renderer skips previews instead of holding the renderer back, and the last sweep is the same
// whatever was skipped; once every pass is in, a sweep over fewer is abandoned for the final one.
// Every pass yields a record, failed or not, so the sequencer never waits.
#include <signal.h>
#include <sys/resource.h>
#include <tbb/flow_graph.h>
#include <tbb/global_control.h>
#include <unistd.h>
#include <cstdio>

#include <atomic>
#include <chrono>
#include <filesystem>
#include <fstream>
#include <mutex>
#include <nlohmann/json.hpp>
#include <numeric>
#include <optional>
#include <thread>

#include "core/cancel.h"
#include "core/error.h"
#include "core/progress.h"
#include "stream/atomic_file.h"
#include "stream/error_log.h"
#include "stream/stream.h"

namespace shiftstack::stream {

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

namespace {

double seconds_since(Clock::time_point t) {
  return std::chrono::duration<double>(Clock::now() - t).count();
}

double peak_rss_mb() {
  rusage ru{};
  getrusage(RUSAGE_SELF, &ru);
  return double(ru.ru_maxrss) / 1024.0;
}

void on_signal(int sig) {
  cancel_flag().store(sig);
}

// The settings that make a run; a rerun in the same folder must match them.
nlohmann::ordered_json run_settings(const RunJobOptions& o, const std::string& scene_hash) {
  const auto& r = o.render;
  const auto& p = o.filter.params;
  nlohmann::ordered_json j;
  j["scene"] = r.scene;
  j["scene_hash"] = scene_hash;
  j["passes"] = r.passes;
  j["spp"] = r.settings.spp;
  j["width"] = r.settings.width;
  j["height"] = r.settings.height;
  j["shift"] = shift_scheme_name(r.shift);
  j["seed"] = std::to_string(r.settings.seed);
  j["max_depth"] = r.settings.max_depth;
  j["compression"] = compression_name(r.compression);
  j["mode"] = filter::mode_name(o.filter.mode);
  j["radius"] = p.radius;
  j["kc"] = p.kc;
  j["ka"] = p.ka;
  j["zmax"] = p.zmax;
  j["nmax"] = p.nmax;
  j["sigma"] = p.sigma;
  j["spatial"] = filter::spatial_name(p.spatial);
  j["ks"] = p.ks;
  j["exposure"] = p.exposure;
  j["agree_tol"] = p.agree_tol;
  j["weights"] = filter::weights_name(p.weights);
  if (p.weights == filter::Weights::Adaptive) {
    j["patch"] = p.patch;
    j["k_colour"] = p.k_colour;
    j["k_feature"] = p.k_feature;
    j["tau"] = p.tau;
    j["normal_slopes"] = p.normal_slopes;
    j["k_var"] = p.k_var;
    j["resample"] = p.resample;
    j["resample_order"] = p.resample_order;
    j["blend_gamma"] = p.blend_gamma;
    j["blend_slope"] = p.blend_slope;
    j["fold_cap"] = filter::fold_cap_name(p.fold_cap);
    j["wide_radius"] = p.wide_radius;
    j["wide_noise"] = p.wide_noise;
    j["wide_k_var"] = p.wide_k_var;
    j["restore_sigma"] = p.restore_sigma;
    j["select"] = p.select;
    j["plane"] = p.plane;
    j["coarse"] = p.coarse;
    j["coarse_levels"] = p.coarse_levels;
  }
  return j;
}

void check_run_settings(const std::string& path, const nlohmann::ordered_json& now, bool force) {
  std::error_code ec;
  if (!fs::exists(path, ec)) return;
  nlohmann::json before;
  try {
    std::ifstream f(path);
    before = nlohmann::json::parse(f);
  } catch (const std::exception& e) {
    if (force) return;
    throw Error(
        path, std::string("unreadable run settings (") + e.what() + "); use --force to start over");
  }
  std::string diff;
  for (auto it = now.begin(); it != now.end(); ++it) {
    if (it.key() == "scene_hash") continue;
    const auto b = before.find(it.key());
    if (b == before.end() || b->dump() != it.value().dump())
      diff += (diff.empty() ? "" : ", ") + it.key() + " was " +
              (b == before.end() ? std::string("unset") : b->dump()) + ", now " + it.value().dump();
  }
  if (diff.empty() && before.value("scene_hash", "") != now["scene_hash"].get<std::string>())
    diff = "the scene content changed (same name, other hash)";
  if (!diff.empty() && !force)
    throw Error(path, "this folder holds a run with other settings: " + diff +
                          " (use another --out, or --force to replace it)");
}

struct PassRecord {
  int index = 0;
  bool ok = true;
  bool reused = false;
  std::string error;
  double render_s = 0, filter_s = 0;
  double samples = 0;
  std::optional<PassInput> input;
  bool swept = false;      // this pass's record started a sweep
  bool abandoned = false;  // ... and stopped it: the last pass came in (see the filter node)
  bool skipped = false;    // no sweep: the last pass is due before it would end (the last
                           // sweep holds this pass; see the filter node)
  bool deferred = false;   // no sweep: the previews had their share of the run's time
                           // (--preview-share; a later sweep holds this pass)
  int preview_passes = 0;  // passes in the preview that holds this one (0: none)
  SweepStats sweep;
};

// Runs a node's work; an exception becomes a failure record, never an exception in the graph
// (which would cancel it) and never a missing record (the sequencer would wait forever).
template <class F>
void guarded(PassRecord& rec, F body) {
  try {
    body();
  } catch (const Interrupted&) {
    rec.ok = false;
    rec.error = "interrupted";
  } catch (const std::exception& e) {
    rec.ok = false;
    rec.error = e.what();
  }
}

// --preview-share (run's and the watch's): a share in (0, 1], refused as given (1.5, 0.25).
void check_preview_share(double v) {
  if (v > 0.0 && v <= 1.0) return;
  char buf[32];
  std::snprintf(buf, sizeof buf, "%g", v);
  throw Error("--preview-share", std::string("expected a share in (0, 1], got ") + buf);
}

}  // namespace

void install_signal_handlers() {
  struct sigaction sa {};
  sa.sa_handler = on_signal;
  sigemptyset(&sa.sa_mask);
  sa.sa_flags = SA_RESETHAND;  // a second signal terminates at once
  sigaction(SIGINT, &sa, nullptr);
  sigaction(SIGTERM, &sa, nullptr);
}

void SweepTimes::add(int passes, double seconds) {
  sweeps_.push_back({passes, seconds});
}

double SweepTimes::estimate(int passes) const {
  if (sweeps_.empty()) return -1.0;
  // the fit's points: the sweeps over two passes or more
  double n = 0, sk = 0, st = 0, skk = 0, skt = 0;
  int k_lo = 0, k_hi = 0;
  for (const auto& [k, t] : sweeps_) {
    if (k < 2) continue;
    k_lo = n == 0 ? k : std::min(k_lo, k);
    k_hi = n == 0 ? k : std::max(k_hi, k);
    n += 1;
    sk += k;
    st += t;
    skk += double(k) * k;
    skt += k * t;
  }
  if (k_hi == k_lo) {  // one pass count (or none) over two passes: in proportion to the last
    auto last = sweeps_.rbegin();
    while (n > 0 && last->first < 2) ++last;
    return last->second * double(passes) / double(std::max(1, last->first));
  }
  const double det = n * skk - sk * sk;  // > 0: two pass counts at least
  double b = (n * skt - sk * st) / det, a = (st - b * sk) / n;
  if (b < 0) {  // no part per pass: their mean
    b = 0;
    a = st / n;
  } else if (a < 0) {  // no fixed part: the line through 0
    a = 0;
    b = skt / skk;
  }
  return a + b * double(passes);
}

void run_all(const RunJobOptions& o) {
  RenderJobOptions ro = o.render;
  ro.out_dir = (fs::path(o.out_dir) / "passes").string();
  ro.pass_begin = 0;
  ro.pass_end = -1;
  ro.quiet = true;
  o.filter.params.validate();
  if (o.filter.mem_mb <= 0) throw Error("--mem-mb", "must be positive");
  check_preview_share(o.preview_share);
  auto scene = prepare_scene(ro);
  ensure_writable_dir(o.out_dir);
  const FolderLock lock(o.out_dir);
  std::ofstream log;  // opened first: a bad --log path is refused before anything is written
  if (!o.log_path.empty()) {
    log.open(o.log_path, std::ios::app);
    if (!log) throw Error(o.log_path, "cannot open log file for appending");
  }
  ensure_writable_dir(ro.out_dir);
  remove_stale_temps(o.out_dir, "run");
  remove_stale_temps(ro.out_dir, "run");
  std::optional<tbb::global_control> limit;
  if (ro.threads > 0) limit.emplace(tbb::global_control::max_allowed_parallelism, ro.threads);

  render::Renderer renderer(scene, ro.settings);
  const std::string scene_hash = renderer.settings_hash(ro.shift, ro.passes);
  if (!o.filter.quiet && !render::left_out_summary(renderer.features()).empty())
    log_line("run: left out for " + ro.scene + ": " +
             render::left_out_summary(renderer.features()));
  RunJobOptions effective = o;  // with the scene file's render hints applied
  effective.render.settings = ro.settings;
  effective.render.passes = ro.passes;
  const auto settings = run_settings(effective, scene_hash);
  const std::string settings_path = (fs::path(o.out_dir) / "run.json").string();
  check_run_settings(settings_path, settings, o.force);
  if (!o.force) check_existing_passes(renderer, ro);  // passes a `render` left in DIR/passes
  if (o.force) {
    std::error_code ec;
    for (const char* f : {"preview.exr", "preview.png", "average.exr", "average.png"})
      fs::remove(fs::path(o.out_dir) / f, ec);
  }
  write_file_atomic(settings_path, settings.dump(2) + "\n");

  // Memory: the renderer holds two strips; the filter gets the rest of the budget.
  const int W = ro.settings.width, H = ro.settings.height, N = ro.passes;
  const int chunk = compression_chunk_lines(ro.compression);
  const size_t render_bytes = 2 * size_t(strip_rows(ro)) * size_t(W) * kNumChannels * sizeof(float);
  const size_t budget = size_t(o.filter.mem_mb) * 1024 * 1024;
  if (render_bytes >= budget)
    throw Error("--mem-mb", "budget too small: rendering alone needs " +
                                std::to_string(render_bytes / (1024 * 1024) + 1) + " MB");
  PreviewBuilder builder(o.out_dir, o.filter.params, o.filter.mode, budget - render_bytes,
                         o.filter.preview_compression);
  {  // refuse up front, not after the first pass, if the filter cannot fit what is left
    PassInput probe;
    probe.header.data_window = Region::of_size(W, H);
    probe.header.chunk_lines = chunk;
    probe.header.chunk_direct = is_direct_codec(ro.compression);  // as the render's will be
    probe.header.file_channels = kNumChannels;
    probe.header.channels = ChannelSet::all();
    const std::vector<PassInput> probes(size_t(N), probe);
    std::string note;
    const int levels = builder.fit_coarse_levels(
        probes, &note,
        "--mem-mb " + std::to_string(o.filter.mem_mb) + " (the filter's part: " +
            std::to_string((budget - render_bytes) / (1024 * 1024)) + " MB)");
    const size_t need = builder.minimum_bytes(probes) + render_bytes;
    auto mb = [](size_t b) { return std::to_string(b / (1024 * 1024) + 1); };
    if (need > budget)
      throw Error("--mem-mb",
                  "budget of " + std::to_string(o.filter.mem_mb) + " MB is too small for " +
                      std::to_string(N) + " passes of " + std::to_string(W) +
                      " pixels width: at least " + mb(need) + " MB needed" +
                      (levels > 1 ? " (" + mb(builder.minimum_bytes(probes, 1) + render_bytes) +
                                        " MB with --coarse-levels 1)"
                                  : ""));
    if (!note.empty() && !o.filter.quiet) log_line("run: " + note);
  }

  std::unique_ptr<ErrorLog> elog;
  if (!o.filter.ref_path.empty())
    elog =
        std::make_unique<ErrorLog>(o.filter.ref_path, (fs::path(o.out_dir) / "errors.csv").string(),
                                   o.filter.params.exposure, W, H);
  double filter_total = 0;  // touched by the serial filter node only
  // With --ref the outputs of every sweep are evaluated after the run, not between sweeps, so the
  // times logged are those of a run without --ref: each sweep's average.exr and preview.exr are
  // kept (hard links, or copies) in a hidden folder until then, with the times they came at.
  struct Snapshot {
    int passes;
    double render_s, filter_s, wall_s;
    std::string average, preview;
  };
  std::vector<Snapshot> snapshots;  // filter node only, until the graph is done
  const fs::path pending = fs::path(o.out_dir) / ".errors_pending";
  struct RemoveOnExit {
    fs::path dir;
    ~RemoveOnExit() {
      std::error_code ec;
      fs::remove_all(dir, ec);
    }
  } remove_pending{pending};
  if (elog) {
    std::error_code ec;
    fs::remove_all(pending, ec);  // a killed run's
    fs::create_directories(pending, ec);
    if (ec) throw Error(pending.string(), "cannot create folder: " + ec.message());
  }
  auto keep = [&](const std::string& name, int k) {
    const fs::path from = fs::path(o.out_dir) / name;
    const fs::path to = pending / (std::to_string(k) + "_" + name);
    std::error_code ec;
    fs::create_hard_link(from, to, ec);
    if (ec) {
      ec.clear();
      fs::copy_file(from, to, fs::copy_options::overwrite_existing, ec);
      if (ec) throw Error(to.string(), "cannot keep for --ref: " + ec.message());
    }
    return to.string();
  };

  // Which passes the previews already hold (resume): only a prefix of complete, matching passes.
  int resume = 0;
  {
    std::vector<PassInput> have;
    for (int k = 0; k < N; ++k) {
      const PassMeta m = pass_meta(renderer, ro, k);
      const std::string path = (fs::path(ro.out_dir) / pass_file_name(k)).string();
      if (!pass_matches(path, m, nullptr, ro.keep_constant_aovs)) break;
      have.push_back({read_pass_header(path), m.pixel_shift()});
    }
    resume = have.empty() ? 0 : builder.resume_point(have);
  }

  ProgressReporter progress("run", int64_t(N) * 2, o.filter.quiet);
  const auto t_start = Clock::now();
  std::atomic<bool> failed{false};  // read by the source, set by the log node
  std::string first_error;          // written once, by the (serial) log node

  tbb::flow::graph g;
  int next = 0;
  tbb::flow::input_node<int> source(g, [&](tbb::flow_control& fc) -> int {
    if (next >= N || cancelled() || failed) {
      fc.stop();
      return 0;
    }
    return next++;
  });
  tbb::flow::limiter_node<int> limiter(g, 2);
  tbb::flow::function_node<int, PassRecord> render_node(g, 1, [&](int k) {
    PassRecord rec;
    rec.index = k;
    const auto t0 = Clock::now();
    guarded(rec, [&] {
      const PassMeta m = pass_meta(renderer, ro, k);
      const std::string path = (fs::path(ro.out_dir) / pass_file_name(k)).string();
      if (pass_matches(path, m, nullptr, ro.keep_constant_aovs)) {
        rec.reused = true;
      } else {
        RenderJobOptions one = ro;
        one.pass_begin = k;
        one.pass_end = k + 1;
        render_passes(renderer, one, nullptr);
        rec.samples = double(W) * H * ro.settings.spp;
      }
    });
    rec.render_s = seconds_since(t0);
    return rec;
  });
  tbb::flow::function_node<PassRecord, PassRecord> validate_node(g, 1, [&](PassRecord rec) {
    if (!rec.ok) return rec;
    guarded(rec, [&] {
      const std::string path = (fs::path(ro.out_dir) / pass_file_name(rec.index)).string();
      PassInput in{read_pass_header(path), pass_shift(ro.shift, rec.index, N, ro.settings.seed)};
      check_inputs({in});
      rec.input = std::move(in);
    });
    return rec;
  });
  const auto by_index = [](const PassRecord& r) { return size_t(r.index); };
  tbb::flow::sequencer_node<PassRecord> sequencer(g, by_index);
  // The passes in so far, in index order: appended by the collect node (up to the first failed
  // pass), read by the filter node.
  std::mutex in_mu;
  std::vector<PassInput> in_passes;
  std::vector<double> in_render_s;
  double rendered_s = 0;          // render seconds of the passes in that were rendered, not reused
  int rendered = 0;               // ... and their number
  Clock::time_point last_in{};    // when the last pass came in
  bool broken = false;            // collect node only
  std::atomic<int> passes_in{0};  // in_passes.size(), for the filter node's sweeps to poll
  tbb::flow::function_node<PassRecord, PassRecord> collect_node(g, 1, [&](PassRecord rec) {
    if (!rec.ok) broken = true;
    if (broken) return rec;
    std::lock_guard<std::mutex> lock(in_mu);
    in_passes.push_back(*rec.input);
    in_render_s.push_back(rec.render_s);
    if (!rec.reused) {
      rendered_s += rec.render_s;
      ++rendered;
    }
    last_in = Clock::now();
    passes_in.store(int(in_passes.size()));
    return rec;
  });
  tbb::flow::function_node<PassRecord, tbb::flow::continue_msg> rendered_node(
      g, tbb::flow::unlimited, [](const PassRecord&) { return tbb::flow::continue_msg(); });
  const bool every_pass = o.filter.every_pass || builder.folds();
  int in_preview = resume;  // passes the preview holds (filter node only)
  SweepTimes sweep_times;   // the sweeps' passes and seconds, to estimate the next's (filter node)
  bool final_only = false;  // no more sweeps over fewer than N: the last pass is due first
  tbb::flow::sequencer_node<PassRecord> to_filter(g, by_index);
  tbb::flow::function_node<PassRecord, PassRecord, tbb::flow::rejecting> filter_node(
      g, 1, [&](PassRecord rec) {
        if (!rec.ok || failed) return rec;
        std::vector<PassInput> inputs;  // the passes this sweep takes
        double render_total = 0, render_left = -1;
        {
          std::lock_guard<std::mutex> lock(in_mu);
          const size_t L =
              std::min(in_passes.size(), every_pass ? size_t(rec.index) + 1 : in_passes.size());
          if (int(L) > in_preview) {
            inputs.assign(in_passes.begin(), in_passes.begin() + L);
            render_total = std::accumulate(in_render_s.begin(), in_render_s.begin() + L, 0.0);
          }
          // the render's time left: the passes not in at the mean time of those rendered, less
          // what the one rendering now has had (-1: not known)
          if (rendered > 0)
            render_left = double(N - int(in_passes.size())) * (rendered_s / rendered) -
                          seconds_since(last_in);
        }
        if (inputs.empty()) {  // in the preview already (or before the restart)
          rec.preview_passes = in_preview;
          return rec;
        }
        const bool fewer = !every_pass && int(inputs.size()) < N;
        // --preview-share S < 1: a sweep over fewer than N passes only where the sweeps so far
        // (abandoned ones too) took at most S of the run's wall time so far; else its passes wait
        // for a later sweep, and the render keeps the cores meanwhile. So the previews overrun
        // their share by one sweep at most, with no estimate of the next one's time. Never the
        // first sweep nor the last. Before the rule below, which holds for good once it holds.
        if (fewer && !final_only && o.preview_share < 1.0 && !sweep_times.empty() &&
            filter_total > o.preview_share * seconds_since(t_start)) {
          rec.deferred = true;
          rec.preview_passes = 0;  // a later preview's, not known yet
          return rec;
        }
        // Where the last pass is due before a sweep over these passes would end (its time as
        // SweepTimes estimates it from the sweeps so far, against the render's time left), this
        // sweep and every later one over fewer than N are left out: each would be abandoned for
        // the last pass's, or end just before it, and meanwhile take the cores from the render (a
        // filter slower than the renderer's passes, near the end of a run). The last sweep holds
        // these passes. Not with every pass swept, nor before a sweep is timed.
        if (fewer && (final_only || (!sweep_times.empty() && render_left >= 0 &&
                                     sweep_times.estimate(int(inputs.size())) > render_left))) {
          final_only = true;
          rec.skipped = true;
          rec.preview_passes = N;  // the last sweep's
          return rec;
        }
        const auto t0 = Clock::now();
        // Once every pass is in, a sweep over fewer is abandoned: the next record's sweep over
        // all of them replaces its preview anyway, and starts now instead of after it. Not where
        // every pass is to be swept (--every-pass, the paper's fold).
        const auto superseded = [&] { return fewer && passes_in.load() == N; };
        guarded(rec, [&] {
          try {
            rec.sweep = builder.sweep(inputs, superseded);
          } catch (const SweepAbandoned&) {
            rec.abandoned = true;    // not swept: it made no preview
            rec.preview_passes = N;  // the next record's sweep holds this pass
            filter_total += seconds_since(t0);
            return;
          }
          rec.swept = true;
          in_preview = rec.preview_passes = int(inputs.size());
          filter_total += rec.sweep.seconds;
          sweep_times.add(int(inputs.size()), rec.sweep.seconds);
          if (elog) {  // here, before the next sweep replaces the previews
            const int k = int(inputs.size());
            const double wall = seconds_since(t_start);
            snapshots.push_back({k, render_total, filter_total, wall, keep("average.exr", k),
                                 keep("preview.exr", k)});
          }
        });
        rec.filter_s = seconds_since(t0);
        return rec;
      });
  tbb::flow::sequencer_node<PassRecord> to_log(g, by_index);
  tbb::flow::function_node<PassRecord, tbb::flow::continue_msg, tbb::flow::rejecting> log_node(
      g, 1, [&](const PassRecord& rec) {
        if (!rec.ok && !failed && rec.error != "interrupted") {
          first_error = rec.error;
          failed = true;
        }
        progress.add(2);
        char buf[256];
        const double el = seconds_since(t_start);
        if (rec.ok) {
          char prev[96];
          if (rec.abandoned)
            std::snprintf(prev, sizeof prev, "its preview abandoned after %.2fs for the last's",
                          rec.filter_s);
          else if (rec.skipped)
            std::snprintf(prev, sizeof prev,
                          "for the last preview (due before a sweep over fewer would end)");
          else if (rec.deferred)
            std::snprintf(prev, sizeof prev, "for a later preview (--preview-share)");
          else if (rec.swept)
            std::snprintf(prev, sizeof prev, "preview of %d passes in %.2fs", rec.preview_passes,
                          rec.filter_s);
          else
            std::snprintf(prev, sizeof prev, "in the preview of %d passes", rec.preview_passes);
          std::snprintf(
              buf, sizeof buf, "pass %d/%d %s %.2fs%s, %s", rec.index + 1, N,
              rec.reused ? "reused" : "rendered", rec.render_s,
              rec.reused
                  ? ""
                  : (" (" + std::to_string(int(rec.samples / std::max(rec.render_s, 1e-9) / 1e3)) +
                     " ksamples/s)")
                        .c_str(),
              prev);
        } else
          std::snprintf(buf, sizeof buf, "pass %d/%d failed: %s", rec.index + 1, N,
                        rec.error.c_str());
        progress.set_status(buf);
        if (log.is_open()) {
          nlohmann::ordered_json j;
          j["pass"] = rec.index;
          j["ok"] = rec.ok;
          if (!rec.ok) j["error"] = rec.error;
          j["reused"] = rec.reused;
          j["render_s"] = rec.render_s;
          j["filter_s"] = rec.filter_s;
          j["swept"] = rec.swept;
          if (rec.abandoned) j["abandoned"] = true;
          if (rec.skipped) j["skipped"] = true;
          if (rec.deferred) j["deferred"] = true;
          j["preview_passes"] = rec.preview_passes;
          j["samples"] = rec.samples;
          j["taps"] = rec.sweep.taps;
          j["filter_bytes"] = rec.sweep.peak_accounted_bytes;
          j["nonfinite_samples"] = rec.sweep.nonfinite_samples;
          j["tiles_left_out"] = rec.sweep.cheap_tiles;
          j["tiles_one_colour"] = rec.sweep.constant_tiles;
          j["terms_left_out"] = rec.sweep.terms_left_out;
          if (rec.swept) j["coarse_levels"] = rec.sweep.coarse_levels;
          if (rec.input && rec.input->header.constant.count())
            j["channels_left_out"] = rec.input->header.constant.str();
          j["negative_samples"] = rec.sweep.negative_samples;
          j["peak_rss_mb"] = peak_rss_mb();
          j["elapsed_s"] = el;
          log << j.dump() << "\n";
          log.flush();
        }
        return tbb::flow::continue_msg();
      });
  tbb::flow::make_edge(source, limiter);
  tbb::flow::make_edge(limiter, render_node);
  tbb::flow::make_edge(render_node, validate_node);
  tbb::flow::make_edge(validate_node, sequencer);
  tbb::flow::make_edge(sequencer, collect_node);
  tbb::flow::make_edge(collect_node, rendered_node);
  tbb::flow::make_edge(rendered_node, limiter.decrementer());
  tbb::flow::make_edge(collect_node, to_filter);
  tbb::flow::make_edge(to_filter, filter_node);
  tbb::flow::make_edge(filter_node, to_log);
  tbb::flow::make_edge(to_log, log_node);
  source.activate();
  g.wait_for_all();
  progress.done();
  builder.release_memory();  // the sweeps are over: what follows gets the budget

  if (cancelled()) throw Interrupted(cancel_flag().load());
  // The error of every sweep's outputs, at the times they came (also when a pass failed).
  for (const Snapshot& sn : snapshots) {
    const auto a = elog->add("average", sn.average, sn.passes, sn.render_s, 0, sn.render_s);
    const auto p =
        elog->add("progressive", sn.preview, sn.passes, sn.render_s, sn.filter_s, sn.wall_s);
    if (log.is_open())
      log << "{\"errors_after_passes\":" << sn.passes << "," << ErrorLog::json_fields(a) << ","
          << ErrorLog::json_fields(p) << "}\n";
  }
  if (log.is_open()) log.flush();
  if (!first_error.empty()) throw Error(first_error);
  if (in_preview < N) throw Error("run", "internal: not every pass was folded");
  if (elog)  // the collect node has every pass's header, in order
    elog->add_final_modes(in_passes, o.filter.params, o.filter.mode, budget - render_bytes,
                          o.out_dir, std::accumulate(in_render_s.begin(), in_render_s.end(), 0.0));
  char took[32];
  std::snprintf(took, sizeof took, "%.2f", seconds_since(t_start));
  log_line("run: done, " + std::to_string(N) + (N == 1 ? " pass" : " passes") + " in " + took +
           " s; previews in " + o.out_dir);
}

namespace {
// Whether pass files [first, n) are all in `dir` now, for a predicate that worker threads poll
// before every tile: the folder is looked at most every 50 ms (by one thread at a time; the
// others get the last answer), from the first file not seen yet, and once all are in it says so
// without looking again.
class AllPassesIn {
 public:
  AllPassesIn(std::string dir, int first, int n) : dir_(std::move(dir)), next_(first), n_(n) {}
  bool operator()() {
    if (all_.load(std::memory_order_relaxed)) return true;
    std::unique_lock lock(mutex_, std::try_to_lock);
    if (!lock.owns_lock()) return false;
    const auto now = std::chrono::steady_clock::now();
    if (now - last_ < std::chrono::milliseconds(50)) return false;
    last_ = now;
    std::error_code ec;
    while (next_ < n_ && fs::exists(fs::path(dir_) / pass_file_name(next_), ec)) ++next_;
    if (next_ < n_) return false;
    all_.store(true, std::memory_order_relaxed);
    return true;
  }

 private:
  std::string dir_;
  int next_, n_;
  std::mutex mutex_;
  std::chrono::steady_clock::time_point last_{};
  std::atomic<bool> all_{false};
};
}  // namespace

void run_watch(const FilterJobOptions& o, int passes, double timeout_s, double preview_share) {
  o.params.validate();
  if (o.mem_mb <= 0) throw Error("--mem-mb", "must be positive");
  if (!(timeout_s > 0)) throw Error("--timeout", "must be positive");
  check_preview_share(preview_share);
  if (passes < 0) throw Error("--passes", "must be >= 0");
  if (o.mode != filter::Mode::Progressive)
    throw Error("--watch", "works with --mode progressive only");
  std::error_code ec;
  if (!fs::is_directory(o.input, ec)) throw Error(o.input, "--watch needs a folder of pass files");
  ensure_writable_dir(o.out_dir);
  const FolderLock lock(o.out_dir);
  remove_stale_temps(o.out_dir, "watch");
  std::optional<tbb::global_control> limit;
  if (o.threads > 0) limit.emplace(tbb::global_control::max_allowed_parallelism, o.threads);
  PreviewBuilder builder(o.out_dir, o.params, o.mode, size_t(o.mem_mb) * 1024 * 1024,
                         o.preview_compression);
  const int held = builder.preview_passes();  // what an earlier run left in the preview
  const bool every_pass = o.every_pass || builder.folds();
  int swept = 0;            // passes of `inputs` the preview holds
  double filter_total = 0;  // the sweeps' seconds so far (abandoned ones too)
  bool timed = false;       // a sweep made here (the share holds none back before it)
  const auto t0 = Clock::now();
  std::vector<PassInput> inputs;
  int N = passes;
  ProgressReporter progress("watch", std::max(1, N), o.quiet);
  // Sweeps the first k passes. Unless every pass must be swept, a sweep over fewer than N is
  // abandoned (false; the previews stay as they were) once all N pass files are in: the sweep
  // over all of them can start at once (as in `run`).
  auto fold = [&](size_t k) {
    const std::vector<PassInput> first(inputs.begin(), inputs.begin() + k);
    AllPassesIn all_in(o.input, int(k), N);
    std::function<bool()> abandon;
    if (!every_pass && int(k) < N) abandon = std::ref(all_in);
    const auto t = Clock::now();
    char buf[160];
    try {
      const SweepStats s = builder.sweep(first, abandon);
      filter_total += s.seconds;
      timed = true;
      std::snprintf(buf, sizeof buf, "preview of %zu/%d passes in %.2fs", k, N, s.seconds);
      progress.set_status(buf);
      return true;
    } catch (const SweepAbandoned&) {
      filter_total += seconds_since(t);
      std::snprintf(buf, sizeof buf,
                    "preview of %zu/%d passes abandoned after %.2fs: all %d passes are in", k, N,
                    seconds_since(t), N);
      progress.set_status(buf);
      return false;
    }
  };
  while (N == 0 || int(inputs.size()) < N) {
    if (cancelled()) throw Interrupted(cancel_flag().load());
    const int k = int(inputs.size());
    // Passes are folded in index order (the result then equals the batch filter); a pass under
    // its final name is complete, since writers rename it into place.
    const std::string path = (fs::path(o.input) / pass_file_name(k)).string();
    if (!fs::exists(path, ec)) {
      if (seconds_since(t0) > timeout_s)
        throw Error(o.input, "timed out after " + std::to_string(timeout_s) + "s with " +
                                 std::to_string(k) + " of " + (N ? std::to_string(N) : "?") +
                                 " passes folded in (the previews hold them)");
      std::this_thread::sleep_for(std::chrono::milliseconds(100));
      continue;
    }
    PassHeader h = read_pass_header(path);
    if (!h.has_meta)
      throw Error(path, "no shiftstack attributes; --watch needs shiftstack pass files");
    if (N == 0) N = h.meta.passes;
    inputs.push_back({h, h.meta.pixel_shift()});
    check_inputs(inputs, inputs.size() - 1);  // consistency with all, decode checks of the new one
    if (k == 0) {  // the coarse levels that a sweep over all N passes fits (before any resume)
      std::string note;
      builder.fit_coarse_levels(std::vector<PassInput>(size_t(N), inputs[0]), &note,
                                "--mem-mb " + std::to_string(o.mem_mb));
      if (!note.empty() && !o.quiet) log_line("watch: " + note);
    }
    progress.add(1);
    const int n = int(inputs.size());
    if (n < held) continue;  // catching up with what the existing preview may already hold
    if (n == held && builder.resume_point(inputs) == held) {
      progress.set_status("resuming after pass " + std::to_string(held) + " (preview.exr)");
      swept = held;
      continue;
    }
    // The next pass is in already: one sweep will take both (where the previews allow it).
    if (!every_pass && n != N && fs::exists(fs::path(o.input) / pass_file_name(n), ec)) continue;
    // Every pass the preview does not hold yet (from the first if it was of other inputs), or
    // straight to the latest.
    if (every_pass) {
      for (int j = swept + 1; j <= n; ++j) fold(size_t(j));
      swept = n;
    } else if (n != N && timed && preview_share < 1.0 &&
               filter_total > preview_share * seconds_since(t0)) {
      // as in `run`: over its share, a sweep over fewer than N waits for a later pass, and the
      // cores stay with the renderer; never the first sweep nor the last
      progress.set_status("pass " + std::to_string(n) + "/" + std::to_string(N) +
                          " in, its preview deferred (--preview-share)");
    } else if (fold(size_t(n)))
      swept = n;
  }
  progress.done();
}

}  // namespace shiftstack::stream
