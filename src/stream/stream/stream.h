// Public interface of the stream library: the jobs the CLI runs. Stream moves data between the
// renderer, the disk and the filter, and decides when; render and filter never see each other.
#pragma once

#include <functional>
#include <memory>
#include <optional>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

#include "core/pass_meta.h"
#include "core/progress.h"
#include "render/render.h"
#include "stream/pass_io.h"

namespace shiftstack::stream {

struct RenderJobOptions {
  std::string scene = "builtin:cornell";
  std::string out_dir;
  int passes = 8;
  render::RenderSettings settings;
  ShiftScheme shift = ShiftScheme::Strata;  // docs/RESULTS.md, "Strata"
  int pass_begin = 0;
  int pass_end = -1;                           // exclusive; -1 = passes
  int threads = 0;                             // 0 = all cores
  Compression compression = Compression::Zip;  // chosen by bench_pass_io (docs/RESULTS.md)
  bool quiet = false;
  // Store every AOV even where it has one value over the whole pass (for tools that expect them);
  // by default such channels are left out of the file and their value kept in its header.
  bool keep_constant_aovs = false;
  // Replace pass files of other settings in out_dir (run_render refuses them otherwise).
  bool force = false;
  render::CameraOverride camera;  // --camera-pos, --look-at, --up, --fov
  // Which of these were set by the caller; those that were not take a scene file's hints.
  struct Given {
    bool width = true, height = true, spp = true, passes = true, max_depth = true;
  } given;
};

// Loads opts.scene, applies opts.camera and, for settings not given, the scene file's render
// hints, then validates the options. Throws Error on a bad scene or option.
std::shared_ptr<const render::Scene> prepare_scene(RenderJobOptions& opts);

// Largest accepted image side, so pixel indices and EXR windows stay inside their integer types.
inline constexpr int kMaxImageSide = 1 << 20;

// Renders passes [pass_begin, pass_end) into out_dir/pass_NNNN.exr. Complete passes already there
// with matching settings are kept; a pass file of other settings there (or an EXR shiftstack did
// not write) is refused up front, before anything is rendered, naming it and the differences,
// unless opts.force (an unreadable one is rendered again). Throws shiftstack::Error on bad options,
// such a file, or I/O failure.
void run_render(const RenderJobOptions& opts);

// Throws Error, naming the file and what differs, where a pass file of [pass_begin, pass_end) is in
// out_dir with other settings than these options give it (or is an EXR shiftstack did not write):
// rendering over it would lose its samples to a mistyped option. Unreadable files pass (nothing
// in them to keep), and so does the same pass with its constant AOVs left out.
void check_existing_passes(const render::Renderer& renderer, const RenderJobOptions& opts);

// Renders passes [pass_begin, pass_end) of opts with an already built renderer (whose settings
// must be opts.settings), reusing complete matching pass files; progress may be null. Returns how
// many it rendered (not reused).
int render_passes(const render::Renderer& renderer, const RenderJobOptions& opts,
                  shiftstack::ProgressReporter* progress);

// The metadata pass k of these options is written with (settings hash, shift, what was left out).
PassMeta pass_meta(const render::Renderer& renderer, const RenderJobOptions& opts, int k);
// Rows per render strip: whole EXR chunks, and at least ~16k pixels so every core has work.
int strip_rows(const RenderJobOptions& opts);
// Rows of a pass of this height (besides its first strip) that confirm an AOV group's one value
// over the first strip before the group is left out of the file: up to kProbeRows, spread evenly
// over the rest of the pass, none when the rest is shorter than two strips.
inline constexpr int kProbeRows = 8;
std::vector<int> probe_rows(int height, int strip_h);

// Checks the options that every job shares; throws Error naming the option.
void validate_render_options(const RenderJobOptions& opts);

}  // namespace shiftstack::stream

#include "filter/filter.h"

namespace shiftstack::stream {

// One pass as the filter sees it: its file's header and its camera shift (per pass or per pixel).
struct PassInput {
  PassHeader header;
  PassShift shift;
};

// The mean of the passes' constant shifts where it is more than kOffGridShift px from zero in x or
// y (then the filtered image is about that far off the pixel grid: `filter` warns), else nullopt;
// per-pixel (Sobol) shifts are left out, a strata cell counts once however many of its passes
// are in, with the filter's fold weight (filter::strata_footprint_weights), and one pass is never
// off.
inline constexpr double kOffGridShift = 0.01;
std::optional<Shift> off_grid_mean(const std::vector<PassInput>& passes);

// The channels the filter reads from these passes: colour and the AOV groups the first has (all
// have the same, check_inputs sees to it); the diffuse channel only where `p` reads it (the
// adaptive weights' normal_slopes, with normals to follow).
ChannelSet common_channels(const std::vector<PassInput>& passes, const filter::FilterParams& p);

// The sweep's tile grid: each band of rows [y0, y1) of the image in tiles of kTileRows x
// kTileCols, numbered row by row. 32 rows, not 16: the resampling blend computes its first
// candidate over the tile grown by 2 pixels on every side, 1.29x the tile's pixels at 128 x 16 and
// 1.16x at 128 x 32 (5 % less CPU for a sweep of 2048^2 x 4 passes, docs/RESULTS.md).
inline constexpr int kTileRows = 32, kTileCols = 128;
int band_tiles(const Region& image, int y0, int y1);
Region band_tile(const Region& image, int y0, int y1, int t);
// The kernels' working memory of one worker thread filtering a tile of that grid: K passes of
// `channels` stored channels, `width` pixels wide, in bands of `band_rows` (with the coarse level
// where the weights and mode have one). The sweep plans this per worker, and lets it stay on
// the heap from tile to tile (core/alloc.h: keep_free_heap).
size_t tile_kernel_bytes(const filter::FilterParams& p, filter::Mode m, int K, int channels,
                         int width, int band_rows);

// The previews' EXR compression unless told otherwise: rewritten after every pass, they are
// written for speed; RLE encodes them 2.4-3.3x faster than ZIP for 4-6% more bytes with the
// adaptive weights (docs/RESULTS.md, "Where a sweep's time goes; preview compression").
inline constexpr Compression kPreviewCompression = Compression::Rle;

// Reads the inputs of `shiftstack filter`: a folder of pass_*.exr (shift from the header, ordered
// by pass index) or a passes.json ({"passes": [{"file", "shift": [x, y], "channels": {...}}]}).
// Checks every pass before any work (complete, same data window, colour channels, the same AOV
// groups) and throws Error naming the file at fault.
std::vector<PassInput> collect_inputs(const std::string& input);
// Checks a list of passes for consistency (as collect_inputs does); throws Error. The first
// `verified` passes were checked before: their chunks are not decoded again.
void check_inputs(const std::vector<PassInput>& passes, size_t verified = 0);

struct FilterJobOptions {
  std::string input;
  std::string out_dir;
  filter::FilterParams params;
  filter::Mode mode = filter::Mode::Progressive;
  int mem_mb = 512;
  int threads = 0;
  bool quiet = false;
  std::string ref_path;  // --ref: log the error of the outputs after every pass (errors.csv)
  Compression preview_compression = kPreviewCompression;  // preview.exr and average.exr
  // run and --watch: sweep after every pass even when more passes are in by the time the filter
  // is free (by default a sweep takes all of them, where the previews allow it: see
  // PreviewBuilder::folds).
  bool every_pass = false;
};

// What a sweep did, for logs, tests and benchmarks.
struct SweepStats {
  int passes = 0;  // passes in the window
  int band_rows = 0;
  int decode_lanes = 0;      // passes decoded side by side (BandCache's lanes)
  bool whole_chunks = true;  // the rings' kind (Plan::whole_chunks)
  int coarse_levels = 0;     // levels of the coarse pyramid the sweep ran (0: none)
  size_t budget_bytes = 0;
  size_t peak_accounted_bytes = 0;  // cache + band buffers, the figure held to the budget
  double taps = 0;                  // weight evaluations
  long nonfinite_samples = 0;       // NaN/Inf colour values in the inputs (treated as missing)
  long negative_samples = 0;        // negative colour values (kept as they are)
  long tiles = 0, cheap_tiles = 0;  // tiles, and those taken by the cheap path (passes agree)
  // Exact shortcuts of the kernel (filter::TileWork), counted per tile and filtered pass: windows
  // of one colour (no weight evaluated), and feature terms left out because their channels have
  // one value over the window.
  long constant_tiles = 0, terms_left_out = 0;
  double seconds = 0;
  // Where the time went: the bands' filtering (wall time, all threads on it), and the decoding of
  // pass rows and the writers' encoding on background tasks beside it (each task's time summed).
  double filter_seconds = 0, decode_seconds = 0, write_seconds = 0;
};

// Thrown by PreviewBuilder::sweep when its `abandon` predicate asked it to stop.
struct SweepAbandoned : std::runtime_error {
  SweepAbandoned() : std::runtime_error("sweep abandoned") {}
};

// Writes OUTDIR/preview.{exr,png} and OUTDIR/average.{exr,png} for passes[0..k), folding pass k
// into the running preview (progressive) or filtering all k (other modes). Outputs are atomic;
// preview.exr, the state a later sweep or a resumed run reads, is committed last.
class BlockPool;

class PreviewBuilder {
 public:
  PreviewBuilder(std::string out_dir, const filter::FilterParams& params, filter::Mode mode,
                 size_t mem_bytes, Compression previews = kPreviewCompression);
  ~PreviewBuilder();
  PreviewBuilder(const PreviewBuilder&) = delete;
  PreviewBuilder& operator=(const PreviewBuilder&) = delete;
  // Passes already folded into an existing preview made from the same inputs and settings
  // (0 if none): a rerun resumes after them.
  int resume_point(const std::vector<PassInput>& passes) const;
  // Builds the outputs for passes (all of them): progressive mode folds in the last one.
  // `abandon`, where given, is polled before every tile (from any worker thread): once it returns
  // true the sweep stops and throws SweepAbandoned, leaving every existing output as it was (run
  // abandons a preview that the last pass's sweep is about to replace).
  SweepStats sweep(const std::vector<PassInput>& passes,
                   const std::function<bool()>& abandon = nullptr);
  // How many passes the existing preview.exr holds (0 if none or unreadable).
  int preview_passes() const;
  // Smallest budget (bytes) with which a sweep over `passes` can run; with coarse_levels > 0,
  // that with so many coarse levels instead of the builder's.
  size_t minimum_bytes(const std::vector<PassInput>& passes, int coarse_levels = 0) const;
  // Where FilterParams::coarse_levels is 0 (auto, the default) and the coarse level is used: the
  // most levels, up to FilterParams::kAutoCoarseLevels, with which the plan of a sweep over
  // `passes` fits the budget in bands of at least a row of tiles (kTileRows, or the whole image;
  // each level widens the rows read around a band: docs/RESULTS.md, "A second coarse level"), or
  // else 1, set for every later sweep. Returns the levels used (0: no coarse level). `note`,
  // where given, is set to the line that says which level was left out and why, naming the
  // budget as `budget` (e.g. "--mem-mb 256"), or cleared where none was.
  int fit_coarse_levels(const std::vector<PassInput>& passes, std::string* note = nullptr,
                        const std::string& budget = "the budget");
  // The memory plan of a sweep over `passes` (the one sweep() follows): the tallest band that
  // fits the budget, up to the useful height (two rows of tiles, or as many as give every worker
  // thread 8 tiles of a band), decoded in one lane per worker thread, or in fewer where that makes
  // the band at least 1.5x as tall. With `lanes` > 0, that many lanes (at most one per worker
  // thread and pass), and band_rows 0 where not one row fits with them. Throws Error("--mem-mb")
  // naming the minimum where not one row fits in one lane.
  struct Plan {
    int band_rows = 0, lanes = 0;
    size_t bytes = 0;  // the memory it accounts for (SweepStats::peak_accounted_bytes)
    // rings of whole chunks, or (where those do not fit the budget) of the rows needed alone
    // (BandCache's whole_chunks)
    bool whole_chunks = true;
  };
  Plan plan(const std::vector<PassInput>& passes, int lanes = 0) const;
  // A sweep's large blocks (the rings, the band buffers) stay with the builder for the next
  // sweep, which takes those of the sizes it needs and frees the rest before it allocates: the
  // memory held stays within the last sweep's plan, and the next sweep does not fault its pages
  // in again. release_memory() frees them (before other work that needs the budget);
  // kept_bytes() is what is held between sweeps, block_allocations() the blocks allocated so far.
  void release_memory();
  size_t kept_bytes() const;
  long block_allocations() const;
  // True where a sweep folds its last pass into the previous preview (the paper's progressive
  // preview), so every pass must be swept in turn. Otherwise the outputs for k passes depend on
  // those k passes alone, and a sweep may go straight to the latest pass in.
  bool folds() const {
    return mode_ == filter::Mode::Progressive && params_.weights == filter::Weights::Paper;
  }
  // Rows the stages one band behind the filter reach (the coarse level's compose, the energy put
  // back: FilterParams::coarse, restore_sigma), where the weights are adaptive; 0 where both are
  // off.
  int stage_rows() const { return stage_rows(params_); }
  // Rows and columns around a tile whose passes a sweep reads: the kernel's margin, and where the
  // weights are adaptive, the coarse level's.
  int sweep_margin() const { return sweep_margin(params_); }

 private:
  bool adaptive_modes() const {
    return params_.weights == filter::Weights::Adaptive &&
           (mode_ == filter::Mode::Progressive || mode_ == filter::Mode::Full);
  }
  int stage_rows(const filter::FilterParams& p) const {
    if (!adaptive_modes()) return 0;
    const int r = p.restore_radius();
    return p.coarse > 0.0f ? std::max(r, filter::FilterParams::kCoarseReach) : r;
  }
  int sweep_margin(const filter::FilterParams& p) const {
    const int m = p.margin(mode_);
    return adaptive_modes() ? std::max(m, p.coarse_margin()) : m;
  }
  std::string out_dir_;
  filter::FilterParams params_;
  filter::Mode mode_;
  size_t mem_bytes_;
  Compression previews_;
  std::unique_ptr<BlockPool> pool_;
};

// The `shiftstack filter` command.
void run_filter(const FilterJobOptions& opts);

}  // namespace shiftstack::stream

namespace shiftstack::stream {

struct RunJobOptions {
  RenderJobOptions render;  // out_dir unused: passes go to out_dir/passes
  FilterJobOptions filter;  // input unused
  std::string out_dir;
  std::string log_path;  // --log FILE.jsonl (empty: none)
  bool force = false;    // replace a run of other settings in out_dir
  // The share of the run's wall time that the sweeps before the last may take (--preview-share;
  // 1: a sweep whenever a pass is in and the filter is free). Below 1 a sweep over fewer than N
  // passes waits while the sweeps so far took more than that share of the run's time so far:
  // fewer previews, each holding more passes, and the render slowed less, so the final comes
  // sooner. Not with every pass swept (--every-pass, the paper's fold); the final image is the
  // same bits whatever it is.
  double preview_share = 0.5;
};

// The seconds a sweep over K passes is expected to take, from the sweeps so far (run's rule
// that leaves out sweeps the last pass would come before). A sweep's time is a part per pass (the
// taps) and a part that is not (the statistics, the coarse levels, the preview files), which at
// small sizes is most of it (docs/RESULTS.md, "The last pass due first: a line through the
// sweeps' times"). So: the least-squares line t = a + b K (a, b >= 0) through the sweeps over two
// passes or more, once they span two pass counts; before that the last such sweep's time scaled
// in proportion to K (an upper estimate where a part is fixed); before any, the first sweep's
// (over one pass, by the paper's weights: another path) scaled so. -1 before any sweep.
class SweepTimes {
 public:
  void add(int passes, double seconds);
  double estimate(int passes) const;
  bool empty() const { return sweeps_.empty(); }  // no sweep timed yet

 private:
  std::vector<std::pair<int, double>> sweeps_;  // (passes, seconds), in the order swept
};

// `shiftstack run`: a oneTBB flow graph renders passes into out_dir/passes, validates each, and
// folds it into the progressive previews in out_dir, rendering pass k+1 while pass k is filtered.
// Rerunning resumes. Throws Error (bad options, failed pass) or Interrupted (signal).
void run_all(const RunJobOptions& opts);

// `shiftstack filter --watch`: folds passes into the previews as they appear in `dir`, in index
// order, until `passes` are in (0: the count their headers give) or `timeout_s` pass.
// preview_share (--preview-share, 0.5 as in `run`) as RunJobOptions::preview_share, of the
// watch's wall time: where the renderer is another process on the same cores it keeps them.
void run_watch(const FilterJobOptions& opts, int passes, double timeout_s,
               double preview_share = 0.5);

// Installs SIGINT/SIGTERM handlers that set cancel_flag() (a second signal kills at once).
void install_signal_handlers();

}  // namespace shiftstack::stream
