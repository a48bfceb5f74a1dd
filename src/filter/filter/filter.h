// Public interface of the filter library: windows of pixels from k passes (with their shifts) in,
// filtered tiles and LDR values out. Pure compute: no file I/O, no knowledge of EXR, the renderer
// or the stream. The plain reference kernels live beside the fast ones, as the tests' oracle.
#pragma once

#include <cmath>
#include <cstddef>
#include <string>
#include <vector>

#include "core/channels.h"
#include "core/pass_meta.h"
#include "core/region.h"

namespace shiftstack::filter {

enum class Mode { Progressive, Full, NoShift, Average };
const char* mode_name(Mode m);
bool parse_mode(const std::string& s, Mode* out);

// The spatial term: the paper prints exp(-d / (2 sigma^2)) with d the distance between shifted
// sample positions (Linear); the usual Gaussian is exp(-d^2 / (2 sigma^2)) (Gauss).
enum class Spatial { Linear, Gauss };
const char* spatial_name(Spatial s);
bool parse_spatial(const std::string& s, Spatial* out);

// The weights of the progressive and full modes: the paper's fixed constants (Paper), or weights
// scaled by the noise the passes measure at every pixel (Adaptive, the default; see
// adaptive_tile).
enum class Weights { Paper, Adaptive };
const char* weights_name(Weights w);
bool parse_weights(const std::string& s, Weights* out);

// Adaptive weights: where each pass's filtered estimate is capped before the passes are averaged
// (adaptive_tile). One: at 1, i.e. each pass tone-mapped before the fold, as the paper folds its
// passes. Median (the default): at the larger of 1 and the median of the passes' estimates at
// that pixel and channel (the smaller of two), the mean then clamped to 1; with strata passes the
// largest value both passes of a cell reach, or before any cell has two, two passes reach.
enum class FoldCap { One, Median };
const char* fold_cap_name(FoldCap c);
bool parse_fold_cap(const std::string& s, FoldCap* out);
// The cap of FoldCap::Median in exposure units for the m >= 1 non-negative estimates v[0..m) of
// one pixel and channel (reorders v): max(1, median), the smaller value where m = 2. Where no
// estimate exceeds 1 the cap changes nothing.
float fold_cap_median(float* v, int m);

// The fold's weight of each strata cell in a preview whose cells do not cover the pixel's grid
// (the first round at a pass count that is no power of 2: 5 of 16 passes hold cells (0, 0), (2,
// 1), (1, 1), (3, 0) and (0, 1) of the 4 x 2 grid, so an even mean weighs column 0 twice).
// grid_x, grid_y: each cell's column and row in a grid of nx by ny; the result, one weight per
// cell (summing to 1), is the W >= 0 that minimises sum_columns (W's sum over the column - t_x)^2 +
// sum_rows (... - t_y)^2 + kFootprintRidge sum_cells (W - 1 / cells)^2: the footprint's marginals
// along x and y as close as the cells allow to the pixel's (t: each column's share of the pixel,
// a missing column's split between the nearest present ones; rows alike), held toward equal
// weights, which have the least variance. Where every cell of the grid is present, equal weights.
// docs/RESULTS.md, "Strata previews: weights that keep the pixel's footprint".
constexpr double kFootprintRidge = 0.3;
std::vector<double> strata_cell_weights(const std::vector<int>& grid_x,
                                        const std::vector<int>& grid_y, int nx, int ny);
// strata_cell_weights of strata cells given by one pass each (their shifts: the cell's centre,
// and its footprint, the grid's step), in that order: what adaptive_tile's fold weighs each cell
// by, times the cell count (shared by the cell's passes). Empty where the fold weighs every cell
// alike: the cells cover the grid, or do not lie on one grid (footprints that differ or do not
// divide the pixel, a pass of no cell).
std::vector<double> strata_footprint_weights(const std::vector<PassShift>& cells);

// The window radius a command takes where none is given: kAdaptiveRadius (5) for the adaptive
// weights in the progressive and full modes, kPaperRadius (3, the paper's 7x7 window) for the
// paper's weights and the noshift and average modes, which keep the paper's behaviour. The
// parameter study chose 5 for the adaptive weights (docs/RESULTS.md, "Adaptive weights: parameter
// study": its plane fit and colour terms use the larger window; 1.5x the filter time of 3).
// FilterParams::radius itself starts at 3, for callers that set their parameters in code.
constexpr int kPaperRadius = 3, kAdaptiveRadius = 5;
int default_radius(Weights w, Mode m);

struct FilterParams {
  Weights weights = Weights::Adaptive;
  int radius = kPaperRadius;
  float kc = 0.1f;     // colour: w_c = exp(-sum_rgb (E c_i(p) - E c_j(q))^2 / kc), E = exposure
  float ka = 0.002f;   // albedo: w_a = exp(-sum_rgb (a_i(p) - a_j(q))^2 / ka)
  float zmax = 0.1f;   // depth: w_z = max(0, 1 - dz / zmax), dz = |z_p - z_q| / max(|z_p|, |z_q|)
  float nmax = 0.1f;   // normal: w_n = max(0, 1 - |n_p - n_q| / nmax)
  float sigma = 0.0f;  // spatial sigma in pixels; <= 0 means the paper's (2r + 1) / 4
  Spatial spatial = Spatial::Linear;
  float ks = 0.1f;  // no-shift mode: w_s = exp(-spread(q)^2 / ks), spread = max_rgb(max_j - min_j)
  float exposure = 1.0f;
  // Cheap path (off by default): where every colour value of every pass in a tile's window lies
  // within agree_tol * max(1, |v|) of every other (per channel), the filter's output, a convex
  // combination of them, differs from the centre's own colour by at most that much, so the
  // centre colour is output without evaluating a weight. Negative: never. Off by default because
  // its last-ulp differences would make results depend on the tile layout when a tiny budget
  // forces bands of under 32 rows, the tile height (with bands of 32k rows the tiles are a fixed
  // grid).
  float agree_tol = -1.0f;
  // Adaptive weights: colour distances averaged over (2 patch + 1)^2 pixel pairs, in units of
  // k_colour^2 times the two pixels' variances; feature distances in units of k_feature^2 times
  // the centre's feature variance or squared gradient (at least tau).
  // Defaults from scripts/study_weights.py (docs/RESULTS.md, "Adaptive weights: parameter study").
  int patch = 1;
  float k_colour = 1.5f;
  float k_feature = 1.0f;
  float tau = 1e-3f;
  // Adaptive weights: the normals' term compares a neighbour's normal with the centre's
  // extrapolated along the normals' slopes (first order), at the pixels whose diffuse channel is
  // 1 in every pass (channels.h; adaptive.cpp: wide_slopes, slopes_gate). Passes without that
  // channel keep the plain term.
  bool normal_slopes = true;
  // Adaptive weights: a neighbour q weighs vbar_p / (vbar_p + k_var v_q), v_q its variance and
  // vbar_p the centre's smoothed one, so outliers (fireflies) in one pass lose their weight.
  // 0: off.
  float k_var = 0.5f;
  // Adaptive weights, shift-aware resampling: beside the filtered passes (candidate A), candidate
  // B takes every pass's samples where they were taken (q plus the pass's shift there), weighted
  // by a Gaussian of sigma resample / N^(1/4) pixels around the pixel's centre: the nearest of
  // the N shifted samples, close to an unshifted pixel's footprint, but noisy. Per pixel the
  // output blends them by their errors estimated from two half sets of passes (even and odd
  // index; see adaptive_tile). 0: off (candidate A alone). Defaults (this and the three above)
  // from the study in docs/RESULTS.md ("Adaptive weights: parameter study").
  float resample = 0.3f;
  // How B fits the samples around the pixel's centre: 0, their Gaussian-weighted mean; 1, a
  // Gaussian-weighted plane in the sample positions (first-order regression), whose value at the
  // centre has no first-order bias from where the samples were taken, but more noise (the
  // weighted mean where the positions do not fix a plane); 2, per pixel between the two by
  // their errors estimated from the halves, as B against A.
  int resample_order = 2;
  // The blend's beta = clamp(1/2 + blend_slope (blend_gamma e_A - e_B) / (blend_gamma e_A +
  // e_B), 0, 1): gamma < 1 asks B to be clearly better before it is taken (docs/RESULTS.md,
  // "Shift-aware resampling": 1.0 ties on the study scenes and is better on the held-out one).
  float blend_gamma = 0.7f;
  float blend_slope = 2.0f;
  // Candidate A's cap before the fold (FoldCap; docs/RESULTS.md, "The cap before the fold").
  FoldCap fold_cap = FoldCap::Median;
  // Adaptive weights, the window against the noise: where the passes are very noisy (their
  // relative variance of the mean over 13x13 pixels, noise_level, at least wide_noise), the
  // output is the same filter over the wider window of wide_radius; from wide_noise / 2 up to
  // wide_noise a linear blend of the two (adaptive_tile). wide_radius <= radius: off. The
  // study's best is 0.2; 0.6 keeps its cost on 1-spp renders at 1.2x the filter time instead of
  // 2.5x (docs/RESULTS.md, "The window against the noise").
  int wide_radius = 8;
  float wide_noise = 0.6f;
  // k_var of the wide window. 0 (off): where the passes are that noisy, a neighbour's variance
  // over the N passes (N - 1 degrees of freedom) is mostly its own noise, and bright samples have
  // the larger variance, so weighing by it darkens the output (blinds, N = 4: its mean 5.7 % under
  // the reference with 0.5, 1.5 % with 0; docs/RESULTS.md, "The noise weight in the wide window").
  float wide_k_var = 0.0f;
  // Adaptive weights, the energy put back (restore_excess): where the passes' mean of LDR values
  // (each pass tone-mapped, as the fold caps them) is far above the filter's output (more than
  // kRestoreRatio times it plus kRestoreFloor), the filter took out what the passes saw: the noise
  // weight takes a caustic's fireflies out with the noise. That excess, summed over RGB, and the
  // output's own sum are spread by a Gaussian of restore_sigma pixels over 2 restore_sigma
  // around (weights normalised over the pixels inside the image), and each pixel gets its share
  // in proportion to its output: out + out * spread(excess) / max(spread(out), kRestoreMinOut),
  // capped at 1, so the energy goes back onto what is lit there, not as a haze over the dark
  // (docs/RESULTS.md, "Putting back the energy the filter took out"). Pixels that took the
  // feature-led candidate (select) add no excess: that mean took none of the passes' energy out.
  // 0: off.
  float restore_sigma = 8.0f;
  // Adaptive weights, the feature-led candidate (feature_candidate): the cross-bilateral filter of
  // the passes' mean colour by their features alone, with the paper's constants (ka, nmax, zmax)
  // and spatial term. Where the passes measure their noise without the pixel's detail in it
  // (strata passes whose every cell has two or more, or unshifted passes: select_noise_known),
  // each block of kSelectRows x kSelectCols pixels of the image takes it instead of the default
  // where its estimated error (SURE: the squared difference from the passes' mean plus twice its
  // weight on the pixel's own samples times their variance of the mean, relative, summed over the
  // block) is under `select` times the default's; near that margin a blend of the two
  // (select_share: a block's decision does not jump with a small change of the weights; docs/
  // RESULTS.md, "The selection's margin"). On a scene whose edges the geometry tells (thin
  // wires) the features alone do better; elsewhere the colour terms (docs/RESULTS.md, "The
  // feature-led candidate"). Where a pixel's features are themselves noisy at that filter's
  // scale (the feature terms two pixels of one surface expect from the noise of their features'
  // means alone under kFeatureNoiseMin: a partly covered edge, what is seen through glass), its
  // weights follow the noise, and its SURE counts its weight on the pixel as 1 (docs/RESULTS.md,
  // "Features that carry the noise"). 0: off.
  float select = 0.8f;
  // Adaptive weights, the plane fit (plane_gate, plane_correct): in the radius window, every
  // pass's estimate of candidate A moves by g D: D the difference between the intercept of the
  // weighted plane fit over the window's offsets and the weighted mean, on the passes' mean
  // image with the pass-independent weights; g = max(0, 1 - plane X s^2 / (K D^2)), a
  // James-Stein factor, X s^2 the variance such a correction has on one pass (s^2 the passes'
  // spread at the pixel, X from the weights), K the passes. Where the feature terms stop the
  // window at a crease the window is one-sided, and its mean is biased towards its centroid
  // wherever the shading has a gradient (a room's corners, a sphere's rim); a plane has no
  // first-order bias. Not in the wide window, nor with per-pixel shifts. (docs/RESULTS.md, "A
  // plane fit in A".) 0: off.
  float plane = 3.0f;
  // Adaptive weights, the coarse level (coarse_tile, coarse_delta_row, coarse_compose_row): the
  // same filter (without the wide window) over the passes averaged over 2x2 pixels, C, against
  // the output averaged alike, D; where they differ by no more than the passes' noise explains,
  // the output takes C's low frequencies: per coarse pixel L = g (C - D), g = exp(-|C - D|^2 /
  // (coarse V)), V the variance of the block's mean of the passes' LDR colour (summed over RGB),
  // and per pixel out + sum_q b_q s_q L_q over the four coarse pixels around its centre, b the
  // bilinear weights and s = exp(-|out - D_q|^2_rel / kCoarseGuide^2) (relative: over D_q^2 +
  // 0.01), so a coarse pixel across an edge adds nothing. A small window leaves the noise's
  // low frequencies (blotches of a few pixels on flat walls); at half resolution the same window
  // reaches twice as far and the colour terms see a quarter of the noise (docs/RESULTS.md, "The
  // coarse level"; 8 from the defaults rechecked against 16384 spp references, "The defaults
  // rechecked against the 16384 spp references"; 4 before, from references as noisy as the
  // differences). 0: off.
  float coarse = 8.0f;
  // Levels of that pyramid: 1 the half resolution alone; 2 the half resolution's output itself
  // given the low frequencies of the quarter resolution the same way before it is put in
  // (coarse_tile nests the levels), and so on (docs/RESULTS.md, "A second coarse level"). 0
  // (auto, the default): kAutoCoarseLevels, where a sweep fits its memory budget with them in
  // bands of a row of tiles, else fewer (PreviewBuilder::fit_coarse_levels; each level widens the
  // rows read around a band).
  int coarse_levels = 0;
  static constexpr int kMaxCoarseLevels = 4, kAutoCoarseLevels = 2;
  int levels() const { return coarse_levels > 0 ? coarse_levels : kAutoCoarseLevels; }
  static constexpr float kCoarseGuide = 0.1f;
  static constexpr int kCoarseReach = 3;  // rows around a pixel that its compose reads
  static constexpr int kSelectRows = 8, kSelectCols = 128;
  // The width of select_share's ramp, relative to `select`.
  static constexpr double kSelectBlend = 0.5;
  static constexpr float kFeatureNoiseMin = 0.1f;
  static constexpr float kRestoreRatio = 3.0f;
  static constexpr float kRestoreFloor = 0.02f;
  static constexpr float kRestoreMinOut = 3e-4f;
  int restore_radius() const {
    return restore_sigma > 0.0f ? int(std::ceil(2.0f * restore_sigma)) : 0;
  }
  bool wide() const { return wide_radius > radius; }
  // The parameters the coarse level's filter is evaluated with: the wide window, the resampling
  // candidate and the selection off (at half resolution the passes' shifts are half as large or
  // none, and neither candidate changed the study's score there: docs/RESULTS.md, "The coarse
  // level").
  FilterParams coarse_level() const {
    FilterParams c = *this;
    c.wide_radius = 0;
    c.coarse = 0.0f;
    c.resample = 0.0f;
    c.select = 0.0f;
    c.cells = false;  // the coarse passes never cover cells of the pixel (coarse_tile)
    return c;
  }
  // The parameters of the level below the coarse one (coarse_levels > 1), as coarse_tile is
  // called on the coarse passes: the coarse level's filter, the same gate, one level fewer.
  FilterParams coarse_next() const {
    FilterParams c = coarse_level();
    c.coarse = levels() > 1 ? coarse : 0.0f;
    c.coarse_levels = levels() > 1 ? levels() - 1 : 1;
    return c;
  }
  // Coarse pixels around a tile's coarse pixels that coarse_tile reads: the filter's margin, or
  // with a level below, the coarse pixels whose output that level's compose reads (two more on
  // each side, out to whole blocks: three) and what the level below reads around them.
  int coarse_reach() const {
    const int m = coarse_level().margin(Mode::Full);
    if (levels() <= 1) return m;
    const int n = coarse_next().coarse_margin();
    return 3 + (m > n ? m : n);
  }
  // Rows (and columns) around a tile whose passes the coarse level of that tile reads (0: off).
  int coarse_margin() const { return coarse > 0.0f ? 2 * coarse_reach() + 2 : 0; }
  // The parameters the wide window is evaluated with: its radius and its noise weight.
  FilterParams wide_window() const {
    FilterParams w = *this;
    w.radius = wide_radius;
    w.k_var = wide_k_var;
    w.plane = 0.0f;
    return w;
  }
  static constexpr int kSelectRadius = 2;  // the error estimates are summed over 5x5 pixels
  // The first round's detail rule (strata passes, no cell with two): the median of the variances
  // over (2 kDetailRadius + 1)^2 pixels, so the statistics reach this much further.
  static constexpr int kDetailRadius = 2;
  static constexpr int kResampleRadius = 2;  // candidate B's window (at most the kernel's reach)
  static constexpr int kNoiseRadius = 6;     // the noise level is a mean over 13x13 pixels
  // A neighbour's colour variance is left out of a pixel's 3x3 smoothed variance where it is
  // larger and its mean is farther than kVarEdge (compressed range) and than kVarEdgeZ2 times the
  // two means' variance, squared: the other side of an edge (a light beside a dark wall) would
  // inflate the pixel's noise and let that side in (shares_variance; docs/RESULTS.md, "The
  // variance across edges").
  static constexpr float kVarEdge = 0.3f;
  static constexpr float kVarEdgeZ2 = 2.0f;
  // The kernel's exact shortcuts (see filter_tile); off only to measure what they save.
  bool shortcuts = true;
  // Whether the passes may cover cells of the pixel (strata, FilterParams' users: always; the
  // coarse level's passes: never), so that the first round's detail rule may read kDetailRadius
  // beyond the statistics' window (margin()).
  bool cells = true;
  // Rows and columns around a tile that the kernel of this mode reads.
  int margin(Mode m) const {
    if (m == Mode::Average) return 0;
    if (weights == Weights::Adaptive && (m == Mode::Progressive || m == Mode::Full)) {
      // A over the tile grown by the error sums' reach (at the wider radius where that is on,
      // and then at least the noise level's reach); with order 2, B over the tile grown by
      // twice that, plus its own window
      // (strata passes form no B: there the first round's detail rule's reach instead, where
      // the passes may cover cells of the pixel)
      const int r = wide() ? wide_radius : radius;
      const int s = resample > 0.0f ? kSelectRadius : 0, d = cells ? kDetailRadius : 0;
      int a = r + patch + 1 + (s > d ? s : d);
      if (wide() && a < kNoiseRadius) a = kNoiseRadius;
      const int b = resample > 0.0f && resample_order == 2
                        ? 2 * kSelectRadius + (radius < kResampleRadius ? radius : kResampleRadius)
                        : 0;
      return a > b ? a : b;
    }
    return radius;
  }
  float sigma_value() const { return sigma > 0.0f ? sigma : (2.0f * radius + 1.0f) / 4.0f; }
  // Throws shiftstack::Error naming the option if a value is out of range.
  void validate() const;
};

// Read-only view of the window of one pass held in memory: full-width rows of the image stored
// in a ring of `ring_rows` rows (row y lives in slot (y - y_origin) mod ring_rows).
struct PassView {
  const float* base[kNumChannels] = {};  // slot 0, column x_origin of each channel (or null)
  size_t row_stride = 0;                 // floats between consecutive slots
  int ring_rows = 1;
  int y_origin = 0, x_origin = 0;
  Region rows;      // rows (and columns) of the image that are loaded now
  PassShift shift;  // the same for every pixel, or per pixel (Sobol)
  const float* row(Channel c, int y) const {
    int slot = (y - y_origin) % ring_rows;
    if (slot < 0) slot += ring_rows;
    return base[int(c)] + size_t(slot) * row_stride;
  }
  float at(Channel c, int x, int y) const { return row(c, y)[x - x_origin]; }
};

// Output of one tile: 3 colour planes, row-major over `region`, `stride` floats per row.
// feature_led (optional, `feature_led_stride` bytes per row): adaptive_tile sets 1 on each pixel
// whose output is the feature-led candidate's (the selection), leaves the others as they are.
struct TileOut {
  Region region;
  float* rgb[3] = {};
  size_t stride = 0;
  unsigned char* feature_led = nullptr;
  size_t feature_led_stride = 0;
  float* row(int c, int y) const { return rgb[c] + size_t(y - region.y0) * stride; }
};

// Which AOV weight terms to evaluate (a term is left out when its channels are absent).
struct Features {
  bool albedo = true, normal = true, depth = true;
  static Features from(ChannelSet s) {
    return {s.has(ChannelGroup::Albedo), s.has(ChannelGroup::Normal), s.has(ChannelGroup::Depth)};
  }
};

// Cross-bilateral filter of pass `target` with the 3D window over passes[0..k): F_i(p) for every
// p in out.region, HDR colour. `image` is the full image's region: taps outside it are skipped.
// Every tap inside the image must be loaded in the views. Deterministic: each pixel's sum runs
// over (pass, dy, dx) in the same order whatever the tile, so results do not depend on tiling.
// Exact shortcuts (results equal the full evaluation bit for bit): weight terms whose channels
// have one value over the tile's window in every pass are left out (their weight is exactly 1),
// and a window whose colour has one finite value gives that value without any weight. Returns
// what was evaluated.
struct TileWork {
  Features terms;                // the feature terms evaluated
  bool constant_colour = false;  // no weight evaluated: the output is the centre colour
  // coarse_tile only: the coarse pixels its levels filtered where they took weights (each
  // level's own region, margins not counted), for the sweep's count of taps.
  double coarse_pixels = 0;
};
TileWork filter_tile(const FilterParams& p, const std::vector<PassView>& passes, int target,
                     Features f, const Region& image, const TileOut& out);
void filter_tile_reference(const FilterParams& p, const std::vector<PassView>& passes, int target,
                           Features f, const Region& image, const TileOut& out);

// Adaptive weights (Weights::Adaptive): every pass filtered with weights from all passes'
// statistics, each estimate capped, the passes averaged and the mean tone-mapped:
//   out(p) = min(1, mean_j clamp(E F_j(p), 0, C(p))),
//   F_j(p) = sum_q W(p, q) S_j(p, q) c_j(q) / sum_q W S_j,
// per channel, E the exposure and C the cap of p.fold_cap: 1 (FoldCap::One: out = mean_j
// to_ldr(F_j), each pass tone-mapped before the fold, as the paper folds its passes; one pass's
// outlier cannot leak into the mean beyond 1) or max(1, median_j E F_j(p)) (FoldCap::Median:
// where the passes straddle 1 because their shifts see different sides of a light's edge, not
// because of one outlier, the per-pass clamp would bias the mean low);
// with W one weight per pixel pair, shared by the passes, from statistics of the passes (so at
// least 2 are needed):
//  - colour: per channel d = ((t_p - t_q)^2 - (v_p + min(v_p, v_q))) / (eps + k_colour^2 (v_p +
//    v_q)), t the mean over the passes on a compressed range (log(1 + E |m|), E the exposure) and
//    v the variance of t (sample variance / n times the slope squared, averaged over the 3x3
//    pixels whose variance shares_variance lets in),
//    averaged over the channels and over the (2 patch + 1)^2 pixel pairs (p + t, q + t): the
//    robust NL-means distance of Rousselle et al. 2012, on the range the LDR output shows;
//  - each feature (albedo, normal, depth relative to the centre's): ((f_p - f_q)^2 - (V_p +
//    min(V_p, V_q))) / (k_feature^2 max(tau, V_p, |grad f_p|^2)), V the variance of the mean over
//    the passes (large where what is seen through glass or in a mirror changes between passes);
//  - W = exp(-max(0, colour, features)), i.e. the minimum of the terms' weights (Rousselle et al.
//    2013);
//  - S_j: the spatial term of the distance from p's centre to where pass j sampled q (q plus the
//    pass's shift there), so shifted passes are placed where they were taken;
//  - strata passes (PassShift::cell >= 0: ShiftScheme::Strata): where two or more passes share
//    some cell, every variance above (colour, features, and noise_level's) is pooled within the
//    cells, sum_cells sum_j (x_j - mean_cell)^2 / sum_cells (n_cell - 1), since what differs
//    between cells is the pixel's own sub-pixel detail, not noise; the median cap becomes the
//    largest value both passes of some cell reach (max over cells of their smallest estimate, at
//    least 1: a bright detail within one cell is kept, one pass's outlier is not). B is never
//    formed (the passes' mean already has the pixel's footprint: nothing to resample). A preview
//    with cells of unequal counts (the second round: some cells 2 passes, some 1) folds each
//    pass's estimate with weight C / (n_c H) (C cells, H = sum_c 1 / n_c; 1 for a pass of the
//    whole pixel), so every cell weighs the same (unweighted, the first cells' part of the pixel
//    counts twice); a preview whose cells do not cover the grid (the first round at a count no
//    power of 2) weighs each cell by strata_footprint_weights instead (times the cell count, so
//    that its footprint's marginals are the pixel's as nearly as its cells allow),
//    and its colour variance is (1 - m) pooled + m over all passes, m = 0.5 x the
//    share of cells with one pass (their passes are in no pooled variance). With all N passes
//    every cell has two: weights 1, m = 0, the same bits as without either. What "over all
//    passes" takes, there and in the first round (one pass per cell, nothing to pool), is their
//    spread less what their depths explain (the depth fit, K >= 3 passes with depth): per pixel
//    the least-squares line of the colour on the passes' depths (relative to their mean), its
//    residual with K - 2 degrees of freedom, since where the cells see different geometry (a
//    wire in some, the wall behind in others) the colour differs with the depth, and that is
//    detail, not noise; where the depths do not vary (or one is not finite), the plain spread.
//    With K = 3 (one degree of freedom left) the depths must vary by about 2 % rms (the sum of
//    their squared relative deviations over 1e-3): a line through three points would take a
//    firefly's deviation where a flat wall's cells differ by the perspective alone.
//    The same fit gives the colour variance of passes of the other shifted schemes (whole-pixel
//    footprints moved by differing shifts: their spread holds the detail the shifts see), not of
//    unshifted passes (their spread is noise alone).
// With p.resample > 0 that mean (A) is blended with B(p) = L(sum_j,q G(p, q + s_j) c_j(q) /
// sum G), G a Gaussian of sigma resample / N^(1/4) over the (2 r_b + 1)^2 pixels around p (r_b =
// min(kResampleRadius, radius)), L the tone mapping (after the sum: clamping each sample first
// would lose rare bright samples, a caustic's, in both halves alike). With p.resample_order 1 the
// weighted mean is replaced by the value at p's centre of the G-weighted least-squares plane
// c ~ b0 + bx ex + by ey over the samples' positions e = q + s_j - p (b0 then has no first-order
// bias from where the samples were taken; where the positions hardly fix a plane, the weighted
// mean); with 2, B = B_mean + beta1 (B_plane - B_mean), beta1 from the errors e_mean = sum_h
// |Bmean_h - Bplane_(1-h)|^2 and e_plane = sum_h |Bplane_h - Bplane_(1-h)|^2 as beta below.
// out = A + beta (B - A). Both
// are also formed over the even and the odd passes alone (A_0, A_1, B_0, B_1), and each candidate's
// error is estimated against the other half's B, nearly free of the shifts' blur: e_A = sum_h |A_h
// - B_(1-h)|^2, e_B = sum_h |B_h - B_(1-h)|^2 (relative: over B_(1-h)^2 + 0.01, summed over RGB and
// the 5x5 pixels around p inside the image); beta = clamp(1/2 + s (g e_A - e_B) / (g e_A + e_B),
// 0, 1), g = p.blend_gamma, s = p.blend_slope. Non-finite samples are missing; exact shortcuts as
// in filter_tile. Results do not depend on the tiling (bit for bit). Reads
// out.region.expand(p.margin(Mode::Full)); writes LDR values.
// With p.wide() the whole of the above is evaluated at p.radius (out_r) and also at
// p.wide_radius (out_w) over the smallest box around the pixels whose wide_weight(noise_level) g
// is > 0, per band of 8 rows of the tile; out = out_r + g (out_w - out_r) per pixel (out_r where
// g = 0, so results still do not depend on the tiling).
TileWork adaptive_tile(const FilterParams& p, const std::vector<PassView>& passes, Features f,
                       const Region& image, const TileOut& out);
void adaptive_tile_reference(const FilterParams& p, const std::vector<PassView>& passes, Features f,
                             const Region& image, const TileOut& out);
// With p.select > 0 and passes whose spread is their noise alone (strata passes whose every cell
// has two or more, or unshifted passes), adaptive_tile evaluates the above and feature_candidate
// over the whole blocks of the image's kSelectRows x kSelectCols grid around out.region, and each
// block's output is A + t (F - A), A the above, F the feature-led candidate, t = select_share(
// e_F / e_A, p.select), e the SURE summed over the block (FilterParams::select; each pixel's
// variance its own, its 3x3 mean output taken within the block, the above as the restore stage
// will scale it, per block); results still do not depend on the tiling. out.feature_led, if set,
// gets 1 on the pixels of the blocks where t >= 1/2.
//
// The feature-led candidate's share of a block, from the ratio r of its estimated error to the
// default's: 1 where r <= s (1 - b), 0 where r >= s (1 + b), linear between (1/2 at r = s), b =
// FilterParams::kSelectBlend; 0 where r is not finite or s is not > 0.
double select_share(double r, float s);

// The feature-led candidate: the cross-bilateral filter of the passes' mean colour (finite
// samples) by the passes' mean features alone, w = spatial(dx, dy) exp(-|a_p - a_q|^2 / ka)
// max(0, 1 - |n_p - n_q| / nmax) max(0, 1 - dz / zmax) (the paper's terms and constants, the
// features on only where f says), tone-mapped; self (row-major over out.region, or null) gets
// each pixel's weight on itself over the sum. Reads out.region grown by p.radius.
void feature_candidate(const FilterParams& p, const std::vector<PassView>& passes, Features f,
                       const Region& image, const TileOut& out, float* self);
void feature_candidate_reference(const FilterParams& p, const std::vector<PassView>& passes,
                                 Features f, const Region& image, const TileOut& out, double* self);

// The window against the noise (FilterParams::wide_radius): the passes' relative variance of the
// mean, sum_rgb var_j(L_j) / (K (mean_j(L_j)^2 + 0.01)) with L_j = to_ldr of pass j's colour
// (finite samples only; 0 where fewer than 2; var pooled within the strata cells where passes
// share them, see below), averaged over the 13x13 pixels (kNoiseRadius)
// around each pixel of `region` inside `image`, into `level` (row-major over the region): large
// where a whole region is that noisy, not at one firefly or edge. Reads the region grown by
// kNoiseRadius.
void noise_level(const std::vector<PassView>& passes, float exposure, const Region& image,
                 const Region& region, float* level);
// Its weight of the wide window at one pixel: 0 up to wide_noise / 2, 1 from wide_noise, linear
// between.
inline float wide_weight(const FilterParams& p, float level) {
  const float lo = 0.5f * p.wide_noise, t = (level - lo) / (p.wide_noise - lo);
  return t > 0.0f ? (t < 1.0f ? t : 1.0f) : 0.0f;  // NaN gives 0
}

// The energy put back (FilterParams::restore_sigma): what the filter took out of one LDR value,
// mean_ldr the passes' mean of LDR values, out_ldr the filter's; 0 unless the mean is far above.
inline float restore_excess(float mean_ldr, float out_ldr) {
  return mean_ldr > FilterParams::kRestoreRatio * out_ldr + FilterParams::kRestoreFloor
             ? mean_ldr - out_ldr
             : 0.0f;
}
// The inputs of the spread along one image row y, columns [x0, x0 + w): ex[x] = sum_rgb
// restore_excess(mean_j to_ldr(c_j), pre[c][x]) over the passes' finite samples (0 where none),
// lv[x] = sum_rgb pre[c][x]; pre[c] the filter's LDR output for those columns. Where
// feature_led[x] (if not null) is set, ex[x] = 0: the feature-led candidate is a normalised mean
// of the passes' mean colour, it took none of their energy out. sum, cnt: w floats of scratch
// each.
void restore_inputs_row(const std::vector<PassView>& passes, float exposure, int x0, int y, int w,
                        const float* const pre[3], const unsigned char* feature_led, float* ex,
                        float* lv, float* sum, float* cnt);
// The spread's weights g[0..2R] (R = p.restore_radius(), g[R] the centre), exp(-d^2 / (2 sigma^2)).
std::vector<float> restore_taps(const FilterParams& p);
// 1 / sum_d g[R + d] over 0 <= x + d < n: the normalisation at x of a spread over [0, n).
float restore_norm(const std::vector<float>& g, int x, int n);
// restore_norm for every x in [0, n).
std::vector<float> restore_norms(const std::vector<float>& g, int n);
// One row of the spread along x: out[x] = norm[x] sum_d g[R + d] in[x + d] over 0 <= x + d < w
// (norm from restore_norms: the weights normalised over the image). Returns whether any input
// value is non-zero; if none is, out is left alone (the caller knows the row is zero).
bool restore_row(const std::vector<float>& g, const float* norm, const float* in, int w,
                 float* out);
// The spread along y: out[x] = norm_y sum_i g[i] rows[i][x], rows[i] the row spread along x at
// y + i - R, or null where it is outside the image or zero. Returns false (out left alone) where
// every row is null.
bool restore_column(const std::vector<float>& g, float norm_y, const float* const* rows, int w,
                    float* out);
// The share of one pixel: out = min(1, pre + pre * excess / max(level, kRestoreMinOut)), excess
// and level the spread sums of the excess and of the output there.
inline float restore_share(float pre, float excess, float level) {
  const float v =
      pre + pre * (excess /
                   (level > FilterParams::kRestoreMinOut ? level : FilterParams::kRestoreMinOut));
  return v < 1.0f ? v : 1.0f;
}
// One output row: the excess and level rows spread along y (restore_column), then restore_share
// per pixel and channel into out; where every excess row is null, out is pre. se, so: w floats
// of scratch each.
void restore_finish_row(const std::vector<float>& g, float norm_y, const float* const* excess_rows,
                        const float* const* level_rows, const float* const pre[3], int w,
                        float* const out[3], float* se, float* so);
// The plain reference of the whole step over a w x h image held in memory (3 planes each, row-
// major; mean_ldr the passes' mean of LDR values): e = sum_rgb restore_excess(mean_ldr, pre),
// o = sum_rgb pre, each spread by sum_q G(q - p) v(q) / sum_q G(q - p) over the (2R + 1)^2
// pixels q around p inside the image, in double precision; out = restore_share.
void restore_reference(const FilterParams& p, int w, int h, const float* const mean_ldr[3],
                       const float* const pre[3], float* const out[3],
                       const unsigned char* feature_led = nullptr);

// The coarse level (FilterParams::coarse). Coarse pixel (X, Y) is the block of fine pixels
// (image.x0 + 2X + {0, 1}, image.y0 + 2Y + {0, 1}) inside the image; coarse_image(image) is
// [0, ceil(W / 2)) x [0, ceil(H / 2)), and coarse_of(image, r) the coarse pixels whose block
// starts inside r.
Region coarse_image(const Region& image);
Region coarse_of(const Region& image, const Region& fine);
// Output of coarse_tile over a region of coarse pixels: C (3 planes) and V (1), `stride` floats
// per row, each pointing at the region's first pixel.
struct CoarseOut {
  float* rgb[3] = {};
  float* var = nullptr;
  size_t stride = 0;
};
// The coarse level of the coarse pixels coarse_of(image, fine): every pass averaged over each
// block (its finite samples; NaN where none), with half its shift (unshifted where the passes
// cover cells of the pixel or shift per pixel), filtered by adaptive_tile with
// p.coarse_level() into C; V the variance of the block's mean: per fine pixel sum_rgb var_j(
// to_ldr(c_j)) / n over its n >= 2 finite samples, summed over the block's m pixels, over m^2.
// Where V is 0 over the whole region (every pass has every pixel's LDR colour: a region of one
// colour, a light that clips), the gate leaves the output as it is whatever C, so C is not formed
// (0) and the TileWork says constant_colour (with p.shortcuts); else its coarse_pixels counts the
// region's coarse pixels and those of the levels below where they took weights. Reads the passes
// over `fine` grown by p.coarse_margin(). Results do not depend on the tiling.
TileWork coarse_tile(const FilterParams& p, const std::vector<PassView>& passes, Features f,
                     const Region& image, const Region& fine, const CoarseOut& out);
// Working memory of coarse_tile for a fine region of w x h pixels.
size_t coarse_scratch_bytes(const FilterParams& p, int passes, int channels, int w, int h);
// One coarse row from the output's fine rows f0 (and f1 below it, or null at an image's last odd
// row), fine_w wide, and that row's C and V: d = the output's block means, delta = g (C - d).
void coarse_delta_row(const FilterParams& p, int fine_w, const float* const f0[3],
                      const float* const f1[3], const float* const c[3], const float* var,
                      float* const d[3], float* const delta[3]);
// The same for the coarse columns [X0, X1) of that row alone: f0 and f1 point at fine column
// 2 X0, the others at coarse column X0.
void coarse_delta_range(const FilterParams& p, int fine_w, int X0, int X1, const float* const f0[3],
                        const float* const f1[3], const float* const c[3], const float* var,
                        float* const d[3], float* const delta[3]);
// The coarse pixels (columns, or rows) on either side of fine pixel f's centre, (f + 0.5) / 2 -
// 0.5, along an image of fine_n pixels: f / 2 - 1 and f / 2 (f even, the second weighing 3/4) or
// (f - 1) / 2 and (f + 1) / 2 (f odd, 1/4), clamped to the coarse image (the same one twice at
// its border).
inline void coarse_around(int f, int fine_n, int ab[2]) {
  const int a = f % 2 == 0 ? f / 2 - 1 : (f - 1) / 2, last = (fine_n + 1) / 2 - 1;
  ab[0] = a < 0 ? 0 : (a > last ? last : a);
  ab[1] = a + 1 > last ? last : a + 1;
}
// One output row fy (from the image's top), fine_w wide: out = clamp(pre + sum_q b_q s_q
// delta_q, 0, 1), the coarse rows coarse_around(fy) in d_rows[0..1] and delta_rows[0..1]. out
// may be pre.
void coarse_compose_row(int fine_w, int fy, const float* const pre[3],
                        const float* const d_rows[2][3], const float* const delta_rows[2][3],
                        float* const out[3]);
// The same for the fine pixels [x0, x1) of that row alone (the same bits as the whole row's):
// pre and out point at fine column x0, d_rows and delta_rows at coarse column X0, which is at
// most the first coarse column those pixels read (coarse_around).
void coarse_compose_range(int fine_w, int fy, int x0, int x1, const float* const pre[3], int X0,
                          const float* const d_rows[2][3], const float* const delta_rows[2][3],
                          float* const out[3]);
// The plain reference of the whole level over an image held in memory (passes over `image`,
// pre the output, 3 planes of the image, row-major): the blocks' means, C from adaptive_tile over
// the whole coarse image (the fast kernel, tested against its reference elsewhere), with the
// levels below put into C by coarse_reference itself on the coarse passes, V, the gate and the
// compose in double precision.
void coarse_reference(const FilterParams& p, const std::vector<PassView>& passes, Features f,
                      const Region& image, const float* const pre[3], float* const out[3]);

// Whether pixel q's colour variance vq joins pixel p's in p's smoothed variance, as 1 or 0 (tp,
// tq: the compressed means; vp < 0: unknown, as 0): unless q's variance is larger and its mean
// farther than FilterParams::kVarEdge and than kVarEdgeZ2 (vp + vq), squared. One condition per
// select, so the fast kernel's row loop over it vectorises.
template <class T>
inline T shares_variance(T tp, T vp, T tq, T vq) {
  const T d = tq - tp, a = vp > T(0) ? vp : T(0);
  const T larger = vq > a ? T(1) : T(0);
  const T far = (d < T(0) ? -d : d) > T(FilterParams::kVarEdge) ? T(1) : T(0);
  const T sig = d * d > T(FilterParams::kVarEdgeZ2) * (a + vq) ? T(1) : T(0);
  return T(1) - larger * far * sig;
}

// Working memory one kernel call takes for a w x h tile over `passes` passes (an upper bound:
// what the memory plan reserves per worker thread beside the cache and the band buffers).
size_t kernel_scratch_bytes(const FilterParams& p, Mode m, int passes, int w, int h);

// Paper section 6: bilateral filter of the pass average, each neighbour's weight lowered by the
// spread of its values over the passes. Shifts are ignored.
void noshift_tile(const FilterParams& p, const std::vector<PassView>& passes, Features f,
                  const Region& image, const TileOut& out);
void noshift_tile_reference(const FilterParams& p, const std::vector<PassView>& passes, Features f,
                            const Region& image, const TileOut& out);

// True if all colour values of all passes over `window` are finite and, per channel, within
// tol * max(1, max |v|) of each other (the condition of the cheap path, see FilterParams).
bool window_agrees(const std::vector<PassView>& passes, const Region& window, float tol);
// Copies the colour of one pass over out.region (the cheap path's output).
void copy_colour(const PassView& pass, const TileOut& out);

// Plain HDR average of the passes' colour over out.region.
void average_tile(const std::vector<PassView>& passes, const TileOut& out);

// Tone mapping to LDR: exposure, then clamp to [0, 1]; non-finite values map to 0.
inline float to_ldr(float v, float exposure) {
  const float x = v * exposure;
  return x > 0.0f ? (x < 1.0f ? x : 1.0f) : 0.0f;  // NaN fails x > 0 and maps to 0
}
// sRGB transfer of an LDR value in [0, 1] to 8 bits (clamped first, NaN to 0): by table, the same
// bytes as the direct formula, srgb8_reference, for every float (tested).
unsigned char srgb8(float ldr);
// srgb8(to_ldr(v, exposure)) along a row of n pixels, interleaved into rgb (3n bytes).
void srgb8_row(int n, const float* r, const float* g, const float* b, float exposure,
               unsigned char* rgb);
unsigned char srgb8_reference(float ldr);

// Running average: mean_k = mean_{k-1} + (x - mean_{k-1}) / k, k counted from 1.
inline float fold_mean(float mean, float x, int k) {
  return mean + (x - mean) / float(k);
}
// The same, with the mean kept as a float pair hi + lo updated in double precision, so that the
// error does not grow with the number of passes (test_stiff checks 10,000 folds against a long
// double sum). The previews store hi as their colour and lo in extra channels (fold.R/G/B).
inline void fold_mean2(float& hi, float& lo, float x, int k) {
  if (k <= 1) {  // the first value starts the mean; hi and lo may hold anything before it
    hi = x;
    lo = 0.0f;
    return;
  }
  double m = double(hi) + double(lo);
  m += (double(x) - m) / double(k);
  hi = float(m);
  lo = float(m - double(hi));
}

}  // namespace shiftstack::filter
