// Public interface of the stream library: the jobs the CLI runs. Stream moves data between the
// renderer, the disk and the filter, and decides when; render and filter never see each other.
#pragma once

#include <string>

#include "core/pass_meta.h"
#include "render/render.h"
#include "stream/pass_io.h"

namespace shiftstack::stream {

struct RenderJobOptions {
  std::string scene = "builtin:cornell";
  std::string out_dir;
  int passes = 8;
  render::RenderSettings settings;
  ShiftScheme shift = ShiftScheme::Hammersley;
  int pass_begin = 0;
  int pass_end = -1;  // exclusive; -1 = passes
  int threads = 0;    // 0 = all cores
  Compression compression = Compression::Piz;
  bool quiet = false;
};

// Largest accepted image side, so pixel indices and EXR windows stay inside their integer types.
inline constexpr int kMaxImageSide = 1 << 20;

// Renders passes [pass_begin, pass_end) into out_dir/pass_NNNN.exr. Complete passes already there
// with matching settings are kept. Throws shiftstack::Error on bad options or I/O failure.
void run_render(const RenderJobOptions& opts);

// Checks the options that every job shares; throws Error naming the option.
void validate_render_options(const RenderJobOptions& opts);

}  // namespace shiftstack::stream
