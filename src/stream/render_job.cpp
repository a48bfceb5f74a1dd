#include <tbb/global_control.h>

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
  if (o.passes > 65536) throw Error("--passes", "at most 65536 passes");
  const int end = o.pass_end < 0 ? o.passes : o.pass_end;
  if (o.pass_begin < 0 || end > o.passes || o.pass_begin >= end)
    throw Error("--pass-range", "must satisfy 0 <= A < B <= passes (" + std::to_string(o.passes) +
                                    "), got " + std::to_string(o.pass_begin) + ":" +
                                    std::to_string(end));
  if (o.threads < 0) throw Error("--threads", "must be >= 0");
  if (o.out_dir.empty()) throw Error("--out", "an output folder is required");
}

void run_render(const RenderJobOptions& o) {
  validate_render_options(o);
  auto scene = render::load_scene(o.scene);
  ensure_writable_dir(o.out_dir);
  std::optional<tbb::global_control> limit;
  if (o.threads > 0) limit.emplace(tbb::global_control::max_allowed_parallelism, o.threads);
  render::Renderer renderer(scene, o.settings);
  const std::string left_out = render::left_out_summary(renderer.features());
  if (!o.quiet && !left_out.empty()) log_line("render: left out for " + o.scene + ": " + left_out);
  const int end = o.pass_end < 0 ? o.passes : o.pass_end;
  ProgressReporter progress("render", int64_t(end - o.pass_begin) * o.settings.height, o.quiet);
  render_passes(renderer, o, &progress);
  progress.done();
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
  return m;
}

int strip_rows(const RenderJobOptions& o) {
  const int W = o.settings.width, H = o.settings.height;
  const int chunk = compression_chunk_lines(o.compression);
  return std::min(H, chunk * std::max(1, (16384 + W * chunk - 1) / (W * chunk)));
}

void render_passes(const render::Renderer& renderer, const RenderJobOptions& o,
                   ProgressReporter* progress_or_null) {
  ProgressReporter quiet("render", 1, true);
  ProgressReporter& progress = progress_or_null ? *progress_or_null : quiet;
  const int W = o.settings.width, H = o.settings.height;
  const int end = o.pass_end < 0 ? o.passes : o.pass_end;

  const PassMeta base = pass_meta(renderer, o, 0);
  const int strip_h = strip_rows(o);

  for (int k = o.pass_begin; k < end; ++k) {
    PassMeta meta = base;
    meta.index = k;
    const PassShift shift = pass_shift(o.shift, k, o.passes, o.settings.seed);
    meta.shift = shift.constant;  // the rest is the same for every pass
    const std::string path = (fs::path(o.out_dir) / pass_file_name(k)).string();
    std::string why;
    if (pass_matches(path, meta, &why)) {
      progress.add(H);
      progress.set_status("pass " + std::to_string(k + 1) + "/" + std::to_string(o.passes) +
                          " reused (complete, same settings)");
      continue;
    }
    progress.set_status("pass " + std::to_string(k + 1) + "/" + std::to_string(o.passes));
    PassWriter writer(path, meta, o.compression);
    // Double buffer: strip i is encoded and written on a helper thread while strip i+1 renders.
    PlanarImage strips[2];
    std::future<void> pending;
    int cur = 0;
    try {
      for (int y0 = 0; y0 < H; y0 += strip_h) {
        if (cancelled()) throw Interrupted(cancel_flag().load());
        const int y1 = std::min(H, y0 + strip_h);
        strips[cur].reset({0, y0, W, y1}, meta.channels);
        renderer.render_rows(k, shift, strips[cur]);
        if (pending.valid()) pending.get();
        pending =
            std::async(std::launch::async, [&writer, &s = strips[cur]] { writer.write_rows(s); });
        progress.add(y1 - y0);
        cur ^= 1;
      }
      pending.get();
    } catch (...) {
      if (pending.valid()) pending.wait();
      throw;
    }
    writer.commit();
  }
}

}  // namespace shiftstack::stream
