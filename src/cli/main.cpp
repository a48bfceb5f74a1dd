// The thin CLI: parses options into one options struct per command and calls stream.
#include <CLI/CLI.hpp>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <string>

#include "core/alloc.h"
#include "core/error.h"
#include "stream/eval.h"
#include "stream/stream.h"

namespace ss = shiftstack;

namespace {

void parse_range(const std::string& s, int* a, int* b) {
  const auto colon = s.find(':');
  try {
    if (colon == std::string::npos) throw std::invalid_argument("no colon");
    size_t used = 0;
    *a = std::stoi(s.substr(0, colon), &used);
    if (used != colon) throw std::invalid_argument("junk");
    const std::string rest = s.substr(colon + 1);
    *b = std::stoi(rest, &used);
    if (used != rest.size()) throw std::invalid_argument("junk");
  } catch (const std::exception&) {
    throw ss::Error("--pass-range", "expected A:B (passes A..B-1), got '" + s + "'");
  }
}

// Camera flags, as typed.
struct CameraArgs {
  std::string position, look_at, up;
  float fov = 0.0f;
};

glm::vec3 parse_vec3(const std::string& flag, const std::string& s) {
  float v[3];
  char tail = 0;
  if (std::sscanf(s.c_str(), "%f,%f,%f%c", &v[0], &v[1], &v[2], &tail) != 3 ||
      !std::isfinite(v[0]) || !std::isfinite(v[1]) || !std::isfinite(v[2]))
    throw ss::Error(flag, "expected X,Y,Z (three finite numbers), got '" + s + "'");
  return {v[0], v[1], v[2]};
}

void add_render_options(CLI::App* app, ss::stream::RenderJobOptions& o, std::string& shift,
                        std::string& range, std::string& compression, CameraArgs& cam) {
  app->add_option("--camera-pos", cam.position, "camera position X,Y,Z (replaces the scene's)");
  app->add_option("--look-at", cam.look_at, "point the camera looks at, X,Y,Z");
  app->add_option("--up", cam.up, "camera up vector X,Y,Z");
  app->add_option("--fov", cam.fov, "vertical field of view, degrees");
  app->add_option("--texture-cache-mb", o.settings.texture_cache_mb,
                  "memory for image textures (OpenImageIO cache)")
      ->capture_default_str();
  app->add_option("--passes", o.passes, "number of passes N")->capture_default_str();
  app->add_option("--spp", o.settings.spp, "samples per pixel in each pass")->capture_default_str();
  app->add_option("--width", o.settings.width, "image width")->capture_default_str();
  app->add_option("--height", o.settings.height, "image height")->capture_default_str();
  app->add_option("--shift", shift,
                  "camera shift of each pass: strata (one cell of the pixel per pair of "
                  "passes)|hammersley-centred|hammersley|sobol (per pixel)|none")
      ->capture_default_str();
  app->add_option("--seed", o.settings.seed, "random seed, an integer in 0 .. 2^64 - 1")
      ->check(CLI::Validator(
          // "-1" would wrap to 2^64 - 1, and CLI11 saturates a number past 2^64 - 1 there, so two
          // different large seeds would give the same passes
          [](std::string& v) {
            if (v.rfind('-', 0) == 0) return std::string("must be >= 0");
            char* end = nullptr;
            errno = 0;
            std::strtoull(v.c_str(), &end, 10);
            if (errno == ERANGE) return "'" + v + "' is past 2^64 - 1 (18446744073709551615)";
            return std::string();
          },
          ""))
      ->capture_default_str();
  app->add_option("--pass-range", range, "render only passes A..B-1, as A:B (default: all)");
  app->add_option("--threads", o.threads, "worker threads, 0 = all cores")->capture_default_str();
  app->add_option("--max-depth", o.settings.max_depth, "path vertices after the camera")
      ->capture_default_str();
  app->add_option("--compression", compression, "pass file compression: none|rle|zips|zip|piz")
      ->capture_default_str();
  app->add_flag("--quiet", o.quiet, "no progress output");
  app->add_flag("--keep-constant-aovs", o.keep_constant_aovs,
                "store depth/normal/albedo even where one value covers the whole pass (default: "
                "left out, the value kept in the header)");
}

void finish_render_options(CLI::App* app, ss::stream::RenderJobOptions& o, const std::string& shift,
                           const std::string& range, const std::string& compression,
                           const CameraArgs& cam) {
  o.given = {app->count("--width") > 0, app->count("--height") > 0, app->count("--spp") > 0,
             app->count("--passes") > 0, app->count("--max-depth") > 0};
  if (!cam.position.empty()) {
    o.camera.has_position = true;
    o.camera.position = parse_vec3("--camera-pos", cam.position);
  }
  if (!cam.look_at.empty()) {
    o.camera.has_look_at = true;
    o.camera.look_at = parse_vec3("--look-at", cam.look_at);
  }
  if (!cam.up.empty()) {
    o.camera.has_up = true;
    o.camera.up = parse_vec3("--up", cam.up);
  }
  if (app->count("--fov")) {
    if (!(cam.fov > 0.0f && cam.fov < 180.0f)) throw ss::Error("--fov", "must be in (0, 180)");
    o.camera.has_fov = true;
    o.camera.fov_degrees = cam.fov;
  }
  if (!(o.settings.texture_cache_mb >= 1.0f && std::isfinite(o.settings.texture_cache_mb)))
    throw ss::Error("--texture-cache-mb", "must be at least 1");
  if (!ss::parse_shift_scheme(shift, &o.shift))
    throw ss::Error(
        "--shift",
        "expected strata, hammersley-centred, hammersley, sobol or none, got '" + shift + "'");
  if (!ss::stream::parse_compression(compression, &o.compression))
    throw ss::Error("--compression",
                    "expected none, rle, zips, zip or piz, got '" + compression + "'");
  if (!range.empty()) parse_range(range, &o.pass_begin, &o.pass_end);
}

struct FilterChoices {
  std::string mode = "progressive", spatial = "linear", weights = "adaptive", fold_cap = "median";
  CLI::Option* radius = nullptr;  // not given: ss::filter::default_radius of the weights and mode
  std::string preview_compression = ss::stream::compression_name(ss::stream::kPreviewCompression);
};

void add_filter_options(CLI::App* app, ss::stream::FilterJobOptions& o, FilterChoices& ch,
                        bool common = true) {
  auto& p = o.params;
  std::string& mode = ch.mode;
  std::string& spatial = ch.spatial;
  app->add_option("--weights", ch.weights,
                  "adaptive (scaled by the noise the passes measure) | paper (fixed constants)")
      ->capture_default_str();
  app->add_option("--patch", p.patch, "adaptive: colour distance over (2f+1)^2 pixel pairs")
      ->capture_default_str();
  app->add_option("--k-colour", p.k_colour, "adaptive: colour distances in units of k^2 variance")
      ->capture_default_str();
  app->add_option("--k-feature", p.k_feature,
                  "adaptive: feature distances in units of k^2 max(tau, variance, gradient^2)")
      ->capture_default_str();
  app->add_option("--k-var", p.k_var,
                  "adaptive: neighbour weight vbar_p / (vbar_p + k v_q) for its noise (0: off)")
      ->capture_default_str();
  app->add_option("--tau", p.tau, "adaptive: floor of the feature scale")->capture_default_str();
  app->add_option("--normal-slopes", p.normal_slopes,
                  "adaptive: a neighbour's normal against the centre's extrapolated along the "
                  "normals' slopes, where the passes' diffuse channel is 1 (true / false)")
      ->capture_default_str();
  app->add_option("--resample", p.resample,
                  "adaptive: blend in the passes resampled where they were taken, sigma = r / "
                  "N^(1/4) px, by errors estimated from two halves of the passes (0: off)")
      ->capture_default_str();
  app->add_option("--resample-order", p.resample_order,
                  "adaptive: the resampled passes' fit around each pixel: 0 weighted mean, 1 "
                  "weighted plane (no first-order bias from the sample positions), 2 either, "
                  "per pixel by their estimated errors")
      ->capture_default_str();
  app->add_option("--blend-gamma", p.blend_gamma,
                  "adaptive: the resampled passes are taken where e_B < g e_A (softly)")
      ->capture_default_str();
  app->add_option("--blend-slope", p.blend_slope,
                  "adaptive: beta = clamp(1/2 + s (g e_A - e_B) / (g e_A + e_B), 0, 1)")
      ->capture_default_str();
  app->add_option("--fold-cap", ch.fold_cap,
                  "adaptive: each pass's estimate capped before the passes are averaged, at 1 "
                  "(one: tone-mapped before the fold, as the paper) or at max(1, the passes' "
                  "median) (median: no low bias where the passes straddle 1)")
      ->capture_default_str();
  app->add_option("--wide-radius", p.wide_radius,
                  "adaptive: where the passes are very noisy, the filter over this wider radius "
                  "(<= --radius: off)")
      ->capture_default_str();
  app->add_option("--wide-noise", p.wide_noise,
                  "adaptive: the passes' relative variance of the mean (over 13x13 pixels) from "
                  "which the wide radius is used (blended in from half of it)")
      ->capture_default_str();
  app->add_option("--wide-k-var", p.wide_k_var,
                  "adaptive: --k-var within the wide window (0: off; there one pixel's variance "
                  "over the passes is too noisy to weigh it by)")
      ->capture_default_str();
  app->add_option(
         "--select", p.select,
         "adaptive: per block of 8x128 pixels, the cross-bilateral filter by the features "
         "alone where its estimated error (SURE) is under this times the default's, a blend "
         "of the two near that margin (only where the passes measure their noise apart from "
         "the pixel's detail; 0: off)")
      ->capture_default_str();
  app->add_option("--plane", p.plane,
                  "adaptive: each pass's estimate moved towards a weighted plane fit over the "
                  "window where that removes more bias than the noise it adds (James-Stein "
                  "factor with this lambda; 0: off)")
      ->capture_default_str();
  app->add_option("--coarse", p.coarse,
                  "adaptive: the same filter at half resolution; its low frequencies are put in "
                  "where they differ from the output's by under this times the passes' noise "
                  "(0: off)")
      ->capture_default_str();
  app->add_option("--coarse-levels", p.coarse_levels,
                  "adaptive: levels of that pyramid: 1 half resolution alone, 2 also a quarter "
                  "(put into the half's output the same way), ... up to 4; 0: 2 where they fit "
                  "--mem-mb in bands of 32 rows or more, else 1")
      ->capture_default_str();
  app->add_option("--restore-sigma", p.restore_sigma,
                  "adaptive: where the passes' mean is far above the output (> 3x + 0.02, LDR), "
                  "the difference is spread by a Gaussian of this sigma (px) and put back in "
                  "proportion to the output there (0: off)")
      ->capture_default_str();
  ch.radius =
      app->add_option("--radius", p.radius,
                      "filter radius r: window (2r+1)^2 per pass (default: " +
                          std::to_string(ss::filter::kAdaptiveRadius) +
                          " with the adaptive weights in the progressive and full modes, " +
                          std::to_string(ss::filter::kPaperRadius) + ", the paper's, otherwise)");
  app->add_option("--mem-mb", o.mem_mb,
                  "memory budget of the filter (cache, band buffers, writers, kernels), MB")
      ->capture_default_str();
  app->add_option("--mode", mode, "progressive|full|noshift|average")->capture_default_str();
  app->add_option("--kc", p.kc, "colour constant k_c")->capture_default_str();
  app->add_option("--ka", p.ka, "albedo constant k_a")->capture_default_str();
  app->add_option("--zmax", p.zmax, "relative depth threshold")->capture_default_str();
  app->add_option("--nmax", p.nmax, "normal distance threshold")->capture_default_str();
  app->add_option("--sigma", p.sigma, "spatial sigma in pixels (0: (2r+1)/4)")
      ->capture_default_str();
  app->add_option("--spatial", spatial, "spatial term: linear (as printed) | gauss")
      ->capture_default_str();
  app->add_option("--ks", p.ks, "no-shift spread constant")->capture_default_str();
  app->add_option("--agree-tol", p.agree_tol,
                  "skip the filter on tiles whose passes agree within this (relative); <0: never")
      ->capture_default_str();
  app->add_flag_callback(
      "--no-shortcuts", [&p] { p.shortcuts = false; },
      "evaluate every weight even where one value over a window makes it exactly 1 (same output; "
      "to measure what the shortcuts save)");
  app->add_option("--ref", o.ref_path,
                  "reference EXR or folder of unshifted passes: log errors per pass to errors.csv");
  app->add_option("--exposure", p.exposure, "exposure before the clamp to [0,1]")
      ->capture_default_str();
  app->add_option("--preview-compression", ch.preview_compression,
                  "compression of preview.exr and average.exr, rewritten after every pass: "
                  "none|rle|zips|zip|piz")
      ->capture_default_str();
  if (!common) return;
  app->add_option("--threads", o.threads, "worker threads, 0 = all cores")->capture_default_str();
  app->add_flag("--quiet", o.quiet, "no progress output");
}

void finish_filter_options(ss::stream::FilterJobOptions& o, const FilterChoices& ch) {
  const std::string &mode = ch.mode, &spatial = ch.spatial;
  if (!ss::filter::parse_weights(ch.weights, &o.params.weights))
    throw ss::Error("--weights", "expected adaptive or paper, got '" + ch.weights + "'");
  if (!ss::filter::parse_mode(mode, &o.mode))
    throw ss::Error("--mode", "expected progressive, full, noshift or average, got '" + mode + "'");
  if (ch.radius && ch.radius->count() == 0)
    o.params.radius = ss::filter::default_radius(o.params.weights, o.mode);
  if (!ss::filter::parse_spatial(spatial, &o.params.spatial))
    throw ss::Error("--spatial", "expected linear or gauss, got '" + spatial + "'");
  if (!ss::filter::parse_fold_cap(ch.fold_cap, &o.params.fold_cap))
    throw ss::Error("--fold-cap", "expected median or one, got '" + ch.fold_cap + "'");
  if (!ss::stream::parse_compression(ch.preview_compression, &o.preview_compression))
    throw ss::Error("--preview-compression",
                    "expected none, rle, zips, zip or piz, got '" + ch.preview_compression + "'");
}

}  // namespace

int main(int argc, char** argv) {
  ss::tune_allocator();
  CLI::App app{"shiftstack: out-of-core multi-image filtering of Monte Carlo renders"};
  app.require_subcommand(1);
  app.set_version_flag("--version", SHIFTSTACK_VERSION);

  ss::stream::RenderJobOptions render_opts;
  std::string r_shift = "strata", r_range, r_comp = "zip";
  auto* render = app.add_subcommand("render", "render N shifted passes with AOVs to EXR files");
  render
      ->add_option("scene", render_opts.scene,
                   "scene: builtin:NAME, FILE.obj, FILE.gltf, FILE.glb or FILE.json")
      ->capture_default_str();
  render->add_option("--out", render_opts.out_dir, "output folder")->required();
  CameraArgs r_cam, u_cam;
  add_render_options(render, render_opts, r_shift, r_range, r_comp, r_cam);
  render->add_flag("--force", render_opts.force,
                   "replace pass files of other settings in --out (refused otherwise)");

  ss::stream::FilterJobOptions filter_opts;
  FilterChoices f_choices;
  auto* filt =
      app.add_subcommand("filter", "filter N passes out of core into progressive previews");
  filt->add_option("input", filter_opts.input, "folder of pass_*.exr, or a passes.json")
      ->required();
  filt->add_option("--out", filter_opts.out_dir, "output folder")->required();
  add_filter_options(filt, filter_opts, f_choices);

  bool watch = false;
  int watch_passes = 0;
  double watch_timeout = 3600, watch_share = 0.5;
  auto* watch_flag =
      filt->add_flag("--watch", watch, "keep running and fold in pass files as they appear");
  filt->add_option("--passes", watch_passes,
                   "with --watch: passes to wait for (0: from the headers)")
      ->capture_default_str();
  filt->add_option("--timeout", watch_timeout, "with --watch: give up after this many seconds")
      ->capture_default_str();
  const char* every_pass_help =
      "sweep after every pass, even when later passes are in by the time the filter is free "
      "(default: one sweep takes them all; always with --weights paper --mode progressive)";
  filt->add_flag("--every-pass", filter_opts.every_pass,
                 std::string("with --watch: ") + every_pass_help);
  const char* share_help =
      "the share of the wall time the previews before the last may take (1: a sweep whenever a "
      "pass is in and the filter is free; less: fewer previews, the cores left to the renderer, "
      "the final sooner; its bits the same)";
  filt->add_option("--preview-share", watch_share, std::string("with --watch: ") + share_help)
      ->needs(watch_flag)
      ->capture_default_str();

  ss::stream::RunJobOptions run_opts;
  std::string u_shift = "strata", u_range, u_comp = "zip";
  FilterChoices u_choices;
  auto* run = app.add_subcommand("run", "render and filter in one flow graph; rerun to resume");
  run->add_option("scene", run_opts.render.scene,
                  "scene: builtin:NAME, FILE.obj, FILE.gltf, FILE.glb or FILE.json")
      ->capture_default_str();
  run->add_option("--out", run_opts.out_dir, "output folder (passes/ and the previews)")
      ->required();
  add_render_options(run, run_opts.render, u_shift, u_range, u_comp, u_cam);
  add_filter_options(run, run_opts.filter, u_choices, false);
  run->add_option("--log", run_opts.log_path, "append one JSON object per pass to this file");
  run->add_flag("--force", run_opts.force, "replace a run of other settings in --out");
  run->add_flag("--every-pass", run_opts.filter.every_pass, every_pass_help);
  run->add_option("--preview-share", run_opts.preview_share, share_help)->capture_default_str();

  ss::stream::EvalOptions eval_opts;
  auto* eval = app.add_subcommand("eval", "error of an image against a reference, also on edges");
  eval->add_option("image", eval_opts.image, "EXR to measure")->required();
  eval->add_option(
          "--ref", eval_opts.ref,
          "reference: an EXR, or a folder or passes.json of >= 2 unshifted passes (their halves "
          "estimate its noise and, with --ldr, its tone-mapped bias); its depth/normal AOVs "
          "give the edge mask")
      ->required();
  eval->add_flag("--ldr", eval_opts.ldr, "tone-map both (exposure, clamp) before relMSE and SMAPE");
  eval->add_option("--exposure", eval_opts.exposure, "exposure of the tone mapping")
      ->capture_default_str();
  eval->add_flag("--json", eval_opts.json, "print one JSON object");
  eval->add_option("--edges", eval_opts.edges,
                   "EXR whose depth/normal AOVs give the edge mask (default: the reference)");

  if (argc > 1 && argv[1][0] != '-') {  // a first word that names no command: say so
    std::string names;
    bool known = false;
    for (const CLI::App* sub : app.get_subcommands([](const CLI::App*) { return true; })) {
      known = known || sub->get_name() == argv[1];
      names += (names.empty() ? "" : ", ") + sub->get_name();
    }
    if (!known) {
      std::fprintf(stderr, "shiftstack: error: %s: unknown command (the commands: %s)\n", argv[1],
                   names.c_str());
      return 2;
    }
  }
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    if (e.get_exit_code() == 0) return app.exit(e);  // --help and --version: printed, exit 0
    // a usage error: one line, as every other error, and exit 2
    std::fprintf(stderr, "shiftstack: error: %s (--help lists the options)\n", e.what());
    return 2;
  }

  try {
    if (render->parsed()) {
      finish_render_options(render, render_opts, r_shift, r_range, r_comp, r_cam);
      ss::stream::run_render(render_opts);
    }
    if (filt->parsed()) {
      finish_filter_options(filter_opts, f_choices);
      if (watch) {
        ss::stream::install_signal_handlers();
        ss::stream::run_watch(filter_opts, watch_passes, watch_timeout, watch_share);
      } else {
        ss::stream::run_filter(filter_opts);
      }
    }
    if (eval->parsed()) {
      const auto r = ss::stream::evaluate(eval_opts);
      std::fputs(ss::stream::format_eval(r, eval_opts.json).c_str(), stdout);
    }
    if (run->parsed()) {
      if (!u_range.empty()) throw ss::Error("--pass-range", "not supported by run (use render)");
      finish_render_options(run, run_opts.render, u_shift, u_range, u_comp, u_cam);
      finish_filter_options(run_opts.filter, u_choices);
      run_opts.filter.threads = run_opts.render.threads;
      run_opts.filter.quiet = run_opts.render.quiet;
      ss::stream::install_signal_handlers();
      ss::stream::run_all(run_opts);
    }
  } catch (const ss::Interrupted& e) {
    std::fprintf(stderr, "shiftstack: interrupted by signal %d; rerun the same command to resume\n",
                 e.signal());
    return 128 + e.signal();
  } catch (const std::exception& e) {
    std::fprintf(stderr, "shiftstack: error: %s\n", e.what());
    return 1;
  }
  return 0;
}
