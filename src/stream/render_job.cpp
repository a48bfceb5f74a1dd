#include <tbb/global_control.h>

#include <algorithm>
#include <array>
#include <cstdio>
#include <filesystem>
#include <future>
#include <memory>
#include <optional>

#include "core/cancel.h"
#include "core/error.h"
#include "core/progress.h"
#include "stream/atomic_file.h"
#include "stream/stream.h"

namespace shiftstack::stream {

namespace fs = std::filesystem;

void validate_render_options(const RenderJobOptions& o) {
  const auto& s = o.settings;
  if (s.width <= 0 || s.height <= 0)
    throw Error("--width/--height", "image size must be positive, got " + std::to_string(s.width) +
                                        "x" + std::to_string(s.height));
  if (s.width > kMaxImageSide || s.height > kMaxImageSide)
    throw Error("--width/--height",
                "image " + std::to_string(s.width) + "x" + std::to_string(s.height) +
                    " too large: each side at most " + std::to_string(kMaxImageSide) + " pixels");
  if (s.spp <= 0) throw Error("--spp", "samples per pixel must be positive");
  if (s.spp > (1 << 24)) throw Error("--spp", "at most 16777216 samples per pixel");
  if (s.max_depth < 1 || s.max_depth > 1024) throw Error("--max-depth", "must be in 1..1024");
  if (o.passes <= 0) throw Error("--passes", "must be positive");
  if (o.passes > kMaxPasses)
    throw Error("--passes", "at most " + std::to_string(kMaxPasses) + " passes");
  const int end = o.pass_end < 0 ? o.passes : o.pass_end;
  if (o.pass_begin < 0 || end > o.passes || o.pass_begin >= end)
    throw Error("--pass-range", "must satisfy 0 <= A < B <= passes (" + std::to_string(o.passes) +
                                    "), got " + std::to_string(o.pass_begin) + ":" +
                                    std::to_string(end));
  if (o.threads < 0) throw Error("--threads", "must be >= 0");
  if (o.out_dir.empty()) throw Error("--out", "an output folder is required");
}

std::shared_ptr<const render::Scene> prepare_scene(RenderJobOptions& o) {
  auto loaded = render::load_scene(o.scene);
  const render::RenderHints& h = loaded->hints;
  if (!o.given.width && h.width > 0) o.settings.width = h.width;
  if (!o.given.height && h.height > 0) o.settings.height = h.height;
  if (!o.given.spp && h.spp > 0) o.settings.spp = h.spp;
  if (!o.given.passes && h.passes > 0) o.passes = h.passes;
  if (!o.given.max_depth && h.max_depth > 0) o.settings.max_depth = h.max_depth;
  validate_render_options(o);
  if (!o.camera.any()) return loaded;
  auto scene = std::make_shared<render::Scene>(*loaded);
  render::apply_camera(o.camera, scene.get());
  scene->validate("--camera-pos/--look-at/--up/--fov");
  return scene;
}

namespace {

// What differs between a pass file's header h and the pass these options would write (meta), for
// the refusal's message (pass_matches decides whether they differ): the settings the header
// names, else its version, else what only the settings hash tells.
std::string pass_differences(const PassHeader& h, const PassMeta& meta) {
  std::string d;
  auto add = [&](const std::string& what, const std::string& was, const std::string& now) {
    if (was != now) d += (d.empty() ? "" : ", ") + what + " " + was + " there, " + now + " asked";
  };
  const PassMeta& m = h.meta;
  add("--spp", std::to_string(m.spp), std::to_string(meta.spp));
  add("--passes", std::to_string(m.passes), std::to_string(meta.passes));
  add("--seed", std::to_string(m.seed), std::to_string(meta.seed));
  add("--shift", shift_scheme_name(m.scheme), shift_scheme_name(meta.scheme));
  add("size", std::to_string(h.data_window.width()) + "x" + std::to_string(h.data_window.height()),
      std::to_string(meta.width) + "x" + std::to_string(meta.height));
  add("pass index", std::to_string(m.index), std::to_string(meta.index));
  if (d.empty()) add("shiftstack", m.version, meta.version);  // another sampler, other pixels
  if (d.empty() && !(h.channels == meta.channels)) d = "its channels differ";
  // the same scene and settings: a shiftstack before the depth unit (0) wrote it
  if (d.empty() && m.scene_hash == meta.scene_hash && m.depth_unit != meta.depth_unit)
    d = "its depth unit differs (2^" + std::to_string(m.depth_unit) + " there, 2^" +
        std::to_string(meta.depth_unit) + " now: an older shiftstack wrote it)";
  if (d.empty())
    d = "the scene or a setting that changes its pixels differs (--max-depth, the camera, the "
        "scene's content)";
  return d;
}

}  // namespace

void check_existing_passes(const render::Renderer& renderer, const RenderJobOptions& o) {
  const int end = o.pass_end < 0 ? o.passes : o.pass_end;
  for (int k = o.pass_begin; k < end; ++k) {
    const std::string path = (fs::path(o.out_dir) / pass_file_name(k)).string();
    std::error_code ec;
    if (!fs::exists(path, ec)) continue;
    PassHeader h;
    try {
      h = read_pass_header(path);
    } catch (const Error&) {
      continue;  // unreadable: nothing in it to keep; rendered again
    }
    const std::string use = " (use another --out, or --force to replace it)";
    if (!h.has_meta) throw Error(path, "an EXR that shiftstack did not write is there" + use);
    // the same pass, whichever AOVs it left out as constant (--keep-constant-aovs renders it again
    // with them: the same pixels)
    const PassMeta meta = pass_meta(renderer, o, k);
    if (!pass_matches(h, meta))
      throw Error(path, "a pass of other settings is there: " + pass_differences(h, meta) + use);
  }
}

void run_render(const RenderJobOptions& opts) {
  RenderJobOptions o = opts;
  auto scene = prepare_scene(o);
  ensure_writable_dir(o.out_dir);
  remove_stale_temps(o.out_dir, "render");
  std::optional<tbb::global_control> limit;
  if (o.threads > 0) limit.emplace(tbb::global_control::max_allowed_parallelism, o.threads);
  render::Renderer renderer(scene, o.settings);
  if (!o.force) check_existing_passes(renderer, o);
  const std::string left_out = render::left_out_summary(renderer.features());
  if (!o.quiet && !left_out.empty()) log_line("render: left out for " + o.scene + ": " + left_out);
  const int end = o.pass_end < 0 ? o.passes : o.pass_end;
  ProgressReporter progress("render", int64_t(end - o.pass_begin) * o.settings.height, o.quiet);
  const int n = render_passes(renderer, o, &progress);
  const double seconds = progress.elapsed_seconds();  // since just above: after the scene's build,
  progress.done();                                    // as `run` times its passes
  if (!o.quiet) {
    char took[32];
    std::snprintf(took, sizeof took, "%.4f", seconds);
    const int reused = end - o.pass_begin - n;
    log_line("render: done, " + std::to_string(n) + (n == 1 ? " pass" : " passes") + " in " + took +
             " s (the scene's build before them not counted" +
             (reused > 0 ? ", " + std::to_string(reused) + " complete ones reused" : "") +
             "); passes in " + o.out_dir);
  }
}

PassMeta pass_meta(const render::Renderer& renderer, const RenderJobOptions& o, int k) {
  PassMeta m;
  m.index = k;
  m.passes = o.passes;
  m.shift = pass_shift(o.shift, k, o.passes, o.settings.seed).constant;
  m.scheme = o.shift;
  m.spp = o.settings.spp;
  m.seed = o.settings.seed;
  m.scene_hash = renderer.settings_hash(o.shift, o.passes);
  m.channels = ChannelSet::all();
  m.width = o.settings.width;
  m.height = o.settings.height;
  m.left_out = render::left_out_summary(renderer.features());
  m.depth_unit = renderer.depth_unit();
  return m;
}

int strip_rows(const RenderJobOptions& o) {
  const int W = o.settings.width, H = o.settings.height;
  const int chunk = compression_chunk_lines(o.compression);
  return std::min(H, chunk * std::max(1, (16384 + W * chunk - 1) / (W * chunk)));
}

namespace {

// The value of every channel of group g if it has one value (same bits up to the sign of zero)
// over the strip, else nullopt.
std::optional<std::array<float, kNumChannels>> one_value(const PlanarImage& strip, ChannelGroup g) {
  std::array<float, kNumChannels> v{};
  const size_t n = size_t(strip.region().area());
  for (Channel c : ChannelSet::of_groups({g}).list()) {
    const float* p = strip.plane(c);
    const float v0 = p[0];
    if (!(v0 == v0)) return std::nullopt;
    bool same = true;
    for (size_t i = 0; i < n; ++i) same &= p[i] == v0;
    if (!same) return std::nullopt;
    v[int(c)] = v0;
  }
  return v;
}

// True if every channel of group g is meta's constant value over the whole strip.
bool has_value(const PlanarImage& strip, ChannelGroup g, const PassMeta& meta) {
  const size_t n = size_t(strip.region().area());
  for (Channel c : ChannelSet::of_groups({g}).list()) {
    const float* p = strip.plane(c);
    const float v = meta.constant_value[int(c)];
    bool same = true;
    for (size_t i = 0; i < n; ++i) same &= p[i] == v;
    if (!same) return false;
  }
  return true;
}

}  // namespace

std::vector<int> probe_rows(int height, int strip_h) {
  const int rest = height - strip_h;
  const int n = rest > 0 ? std::min(kProbeRows, rest / strip_h) : 0;
  std::vector<int> rows;
  for (int i = 0; i < n; ++i) rows.push_back(strip_h + int(int64_t(2 * i + 1) * rest / (2 * n)));
  return rows;
}

namespace {

// Renders and writes one pass. Groups among `candidates` with one value over the first strip and
// the same value on the probe rows spread over the rest (a first strip of sky or ceiling is
// common at large sizes) are left out of the file (their value goes in the header); if a later
// strip breaks that, the partial file is dropped and the groups it broke returned, for the caller
// to render the pass again with them stored (empty: the pass is written).
std::vector<ChannelGroup> render_pass_once(const render::Renderer& renderer,
                                           const RenderJobOptions& o, const PassShift& shift,
                                           int strip_h, const std::vector<ChannelGroup>& candidates,
                                           const std::string& path, PassMeta meta,
                                           ProgressReporter& progress) {
  const int W = o.settings.width, H = o.settings.height, k = meta.index;
  PlanarImage strips[2];
  strips[0].reset({0, 0, W, std::min(H, strip_h)}, ChannelSet::all());
  renderer.render_rows(k, shift, strips[0]);
  std::vector<ChannelGroup> guess;
  for (ChannelGroup g : candidates)
    if (const auto v = one_value(strips[0], g)) {
      for (Channel c : ChannelSet::of_groups({g}).list()) {
        meta.constant.add(c);
        meta.constant_value[int(c)] = (*v)[int(c)];
      }
      guess.push_back(g);
    }
  if (!guess.empty()) {
    ChannelSet probe;
    for (ChannelGroup g : guess) probe.add(g);
    PlanarImage row;
    for (int y : probe_rows(H, strip_h)) {
      row.reset({0, y, W, y + 1}, probe);
      renderer.render_rows(k, shift, row);
      for (ChannelGroup g : guess)
        if (meta.constant.has(g) && !has_value(row, g, meta)) {
          meta.constant.remove(g);
          for (Channel c : ChannelSet::of_groups({g}).list()) meta.constant_value[int(c)] = 0.0f;
        }
    }
  }
  std::string left;
  for (ChannelGroup g : guess)
    if (meta.constant.has(g)) {
      if (!left.empty()) left += ", ";
      left += group_name(g);
    }
  if (!left.empty())  // meta.left_out holds what the renderer skipped for the scene
    meta.left_out += std::string(meta.left_out.empty() ? "" : "; ") + left +
                     " channels (one value over the whole pass, kept in shiftstack/constants)";
  std::optional<PassWriter> writer(std::in_place, path, meta, o.compression);
  // Double buffer: strip i is encoded and written on a helper thread while strip i+1 renders.
  std::future<void> pending;
  int cur = 0, rows = 0;
  try {
    for (int y0 = 0; y0 < H; y0 += strip_h) {
      if (cancelled()) throw Interrupted(cancel_flag().load());
      const int y1 = std::min(H, y0 + strip_h);
      if (y0 > 0) {
        strips[cur].reset({0, y0, W, y1}, ChannelSet::all());
        renderer.render_rows(k, shift, strips[cur]);
        std::vector<ChannelGroup> broken;
        for (ChannelGroup g : candidates)
          if (meta.constant.has(g) && !has_value(strips[cur], g, meta)) broken.push_back(g);
        if (!broken.empty()) {
          if (pending.valid()) pending.get();
          writer.reset();  // removes the partial file
          progress.add(-rows);
          return broken;
        }
      }
      if (pending.valid()) pending.get();
      pending =
          std::async(std::launch::async, [&w = *writer, &s = strips[cur]] { w.write_rows(s); });
      progress.add(y1 - y0);
      rows += y1 - y0;
      cur ^= 1;
    }
    pending.get();
  } catch (...) {
    if (pending.valid()) pending.wait();
    throw;
  }
  writer->commit();
  if (!left.empty())
    progress.set_status("pass " + std::to_string(k + 1) + "/" + std::to_string(o.passes) + ": " +
                        left + " left out (one value over the pass)");
  return {};
}

}  // namespace

int render_passes(const render::Renderer& renderer, const RenderJobOptions& o,
                  ProgressReporter* progress_or_null) {
  ProgressReporter quiet("render", 1, true);
  ProgressReporter& progress = progress_or_null ? *progress_or_null : quiet;
  const int H = o.settings.height;
  const int end = o.pass_end < 0 ? o.passes : o.pass_end;

  const int strip_h = strip_rows(o);
  int rendered = 0;

  for (int k = o.pass_begin; k < end; ++k) {
    // what check_existing_passes compares with too
    const PassMeta meta = pass_meta(renderer, o, k);
    const PassShift shift = pass_shift(o.shift, k, o.passes, o.settings.seed);
    const std::string path = (fs::path(o.out_dir) / pass_file_name(k)).string();
    if (pass_matches(path, meta, nullptr, o.keep_constant_aovs)) {
      progress.add(H);
      progress.set_status("pass " + std::to_string(k + 1) + "/" + std::to_string(o.passes) +
                          " reused (complete, same settings)");
      continue;
    }
    progress.set_status("pass " + std::to_string(k + 1) + "/" + std::to_string(o.passes));
    // AOV groups that may turn out to have one value over the whole pass (then they are not
    // stored). Predicted from the first strip, verified on every later one; a group that breaks
    // the prediction is kept and the pass rendered again, so the file depends only on the pass.
    std::vector<ChannelGroup> candidates;
    if (!o.keep_constant_aovs)
      candidates = {ChannelGroup::Depth, ChannelGroup::Normal, ChannelGroup::Albedo,
                    ChannelGroup::Diffuse};
    for (;;) {
      const std::vector<ChannelGroup> broken =
          render_pass_once(renderer, o, shift, strip_h, candidates, path, meta, progress);
      if (broken.empty()) break;
      std::string names;
      for (ChannelGroup g : broken) {
        names += (names.empty() ? "" : ", ") + std::string(group_name(g));
        candidates.erase(std::find(candidates.begin(), candidates.end(), g));
      }
      log_line("render: pass " + std::to_string(k + 1) + ": " + names +
               " not one value over the whole pass after all; rendering the pass again with "
               "them stored");
    }
    ++rendered;
  }
  return rendered;
}

}  // namespace shiftstack::stream
