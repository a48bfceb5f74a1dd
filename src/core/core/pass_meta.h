// What every pass carries besides its pixels: index, count, sub-pixel camera shift and the settings
// that made it. Render computes the shift from here, stream writes/reads it as EXR attributes,
// filter receives the shifts.
#pragma once

#include <algorithm>
#include <array>
#include <cfloat>
#include <cmath>
#include <cstdint>
#include <string>

#include "core/channels.h"

namespace shiftstack {

// A sub-pixel offset in pixels, x right, y down.
struct Shift {
  float x = 0.0f, y = 0.0f;
  bool operator==(const Shift&) const = default;
};

// Hammersley: one shift per pass, the paper's formula. HammersleyCentred (the default): the same
// points with y moved so that the shifts average to zero (the paper's average (0, -1/(2N)) for N
// a power of 2: the mean of its passes is that far off the pixel grid). None: unshifted. Sobol:
// one shift per pass and pixel, point `pass` of a (0,2)-sequence scrambled per pixel (the paper's
// proposed fix for thin objects that appear in some passes only: the artifact becomes noise).
// Strata: the pixel cut into cells, each sampled by two passes (c and c + n/2 share cell c, so the
// first n/2 passes already cover the pixel once; n odd: the last pass samples the whole pixel,
// unshifted; n <= 3: one cell, the whole pixel, all passes in it): a pass's samples cover only its
// cell and its shift is the cell's centre, so each pass keeps the sub-pixel detail of a smaller
// footprint, the passes together cover the pixel evenly (their plain mean has the box pixel's
// footprint, as unshifted passes do, where the other schemes widen it by the shifts), and the two
// passes of a cell measure the noise apart from what differs between cells (the filter's variances;
// docs/RESULTS.md, "Strata").
enum class ShiftScheme { Hammersley, None, Sobol, HammersleyCentred, Strata };
const char* shift_scheme_name(ShiftScheme s);
bool parse_shift_scheme(const std::string& s, ShiftScheme* out);

// Van der Corput radical inverse in base 2 of a 32-bit index, in [0, 1).
double radical_inverse_base2(uint32_t i);
// The paper's 2D Hammersley shift of pass j of n: ((j + 1/2)/n - 1/2, radinv2(j) - 1/2).
Shift hammersley_shift(int j, int n);
// The same point set moved to a zero mean: ((j + 1/2)/n - 1/2, radinv2(j) - c), c the mean of
// radinv2(k), k = 0 .. n - 1, or where that would move the largest point out of [-1/2, 1/2) (n
// not a power of 2), the nearest c that does not (the mean then within 0.005 px of 0 up to n =
// 4096, tested). For n a power of 2, radinv2(j) + 1/(2n) - 1/2: each point at the centre of its y
// stratum, as x is. n = 1 gives no shift.
Shift hammersley_centred_shift(int j, int n);

// The strata of n passes: strata_cells(n) cells (n / 2, at least 1) in a grid of nx
// columns by ny rows, nx the smallest divisor of the cell count that is at least its square root
// (2^k cells: 2^ceil(k/2) by 2^floor(k/2)). Cell c of a power-of-2 count is the one holding point
// c of the Sobol (0,2)-sequence (its first 2^k points put one in each cell), so the first passes
// already spread over the pixel (the progressive previews); for other grids cell c is the c-th
// distinct cell the sequence's points fall in (each prefix of k cells then covers at least 2/3
// of min(k, nx) columns and of min(k, ny) rows, tested up to 128 cells).
struct StrataGrid {
  int nx = 1, ny = 1;
  // Both sides powers of 2: cell c is then the one holding point c of the sequence.
  bool powers_of_2() const { return !(nx & (nx - 1)) && !(ny & (ny - 1)); }
};
int strata_cells(int n);
// The cell of pass j of n: j mod (n / 2); -1 for the last pass of an odd n >= 5 (the whole pixel,
// unshifted; for n <= 3 the one cell is the whole pixel and holds every pass).
int strata_cell(int j, int n);
StrataGrid strata_grid(int cells);
// Pass j's shift (its cell's centre, in [-1/2, 1/2)^2) and footprint (the cell's size; the whole
// pixel, unshifted, for cell -1).
Shift strata_shift(int j, int n);
Shift strata_footprint(int j, int n);

// The first two dimensions of the Sobol sequence, a (0,2)-sequence in base 2, as 32-bit fixed
// point: dimension 0 is the van der Corput sequence, dimension 1 the Pascal-matrix dimension.
uint32_t sobol_dim0(uint32_t i);
uint32_t sobol_dim1(uint32_t i);
// Hash-based nested uniform (Owen) scramble of a 32-bit fixed-point coordinate: output bit b
// depends on input bits b and above only, so every elementary interval of the sequence keeps its
// point count (the first 2^m points of each pixel stay a (0,m,2)-net).
uint32_t owen_scramble(uint32_t v, uint32_t seed);
// Point j of pixel (x, y)'s scrambled Sobol set (to 24 bits), minus 1/2: in [-1/2, 1/2)^2. The
// scramble seeds come from the run's seed and the pixel only, so any process, thread or strip
// layout gives the same shift for the same pixel and pass.
Shift sobol_shift(uint64_t seed, int x, int y, int j);
// The same for pixels x0 .. x0 + n - 1 of row y (bit for bit), vectorised: what the filter calls.
void sobol_shift_row(uint64_t seed, int y, int j, int x0, int n, float* sx, float* sy);

// The shift of one pass at every pixel: either the same for the whole pass (`constant`:
// Hammersley, none, or given by the user in a passes.json), or per pixel (Sobol, from seed and
// index; nothing per pixel is stored: the filter derives it from the pass header).
struct PassShift {
  Shift constant;
  // The size of the part of the pixel the pass's samples cover, centred on the shift: (1, 1) but
  // for Strata. The renderer samples it.
  Shift footprint{1.0f, 1.0f};
  // Strata: the pass's cell (passes of the same cell sample the same part of the pixel, so their
  // differences are noise alone: the filter's variances); -1 for every other scheme.
  int cell = -1;
  bool per_pixel = false;
  uint64_t seed = 0;
  int index = 0;
  PassShift() = default;
  PassShift(Shift s) : constant(s) {}  // NOLINT: a constant shift is a PassShift
  static PassShift sobol(uint64_t seed, int index) {
    PassShift p;
    p.per_pixel = true;
    p.seed = seed;
    p.index = index;
    return p;
  }
  Shift at(int x, int y) const { return per_pixel ? sobol_shift(seed, x, y, index) : constant; }
  bool operator==(const PassShift&) const = default;
  std::string str() const;  // "0.125,-0.25", "0.25,-0.25 cell 2" or "sobol(seed 7, point 3)"
};

// The shift of pass j of n for a scheme; seed is the run's seed (Sobol only).
PassShift pass_shift(ShiftScheme scheme, int j, int n, uint64_t seed);

// The largest |depth_unit| (2^-126 .. 2^126: a normal float either way).
constexpr int kMaxDepthUnit = 126;

// Depth (Z) the renderer writes for a pixel whose samples all miss, in its tracing units (the depth
// unit): far beyond any scene yet finite, so pass files hold no Inf (the filter's relative depth
// test still tells sky from surfaces), and the same number to the filter, which reads depth in the
// depth unit, whatever the scene's units.
inline constexpr float kMissDepth = 1e30f;
// What a pass of depth unit 2^u holds there: kMissDepth times 2^u, or FLT_MAX where that is
// larger (scenes past 1e8 units; the sweep reads FLT_MAX in such a pass as kMissDepth units).
inline float miss_depth(int u) {
  return float(std::min(double(kMissDepth) * std::ldexp(1.0, u), double(FLT_MAX)));
}

// The most passes a run has (the renderer's --passes, and what a pass file may claim).
constexpr int kMaxPasses = 65536;

struct PassMeta {
  int index = 0;   // pass number, from 0
  int passes = 1;  // N, the number of passes in the run
  Shift shift;     // camera shift of this pass, pixels (0 for Sobol: per pixel, from seed)
  ShiftScheme scheme = ShiftScheme::HammersleyCentred;
  int spp = 1;
  uint64_t seed = 0;
  std::string scene_hash;  // hash of the scene and every setting that changes the pixels
  std::string version = SHIFTSTACK_VERSION;
  ChannelSet channels = ChannelSet::all();  // logical channels (stored or constant)
  // Channels with one value over the whole pass: not stored in the file, their value is in the
  // header (shiftstack/constants). A subset of `channels`.
  ChannelSet constant;
  std::array<float, kNumChannels> constant_value{};
  int width = 0, height = 0;
  std::string left_out;  // what the renderer skipped for this scene, and why (may be empty)
  // The depth (Z, in the scene's units) is best read in units of 2^depth_unit: the renderer's
  // tracing unit, the power of two nearest the scene's extent (0 where unknown, as for other
  // tools' passes). The filter reads depth times 2^-depth_unit, so that its float arithmetic on
  // depth (squared differences and variances) works near 1 whatever the scene's units, and a
  // scene times 2^j filters to the same bits. Within [-kMaxDepthUnit, kMaxDepthUnit].
  int depth_unit = 0;
  // The scheme's PassShift for this pass (footprint, cell), with the shift the header stores.
  PassShift pixel_shift() const {
    PassShift p = pass_shift(scheme, index, passes, seed);
    if (!p.per_pixel) p.constant = shift;
    return p;
  }
};

// 64-bit FNV-1a, for settings hashes.
uint64_t fnv1a64(const void* data, size_t n, uint64_t h = 1469598103934665603ull);
inline uint64_t fnv1a64(const std::string& s, uint64_t h = 1469598103934665603ull) {
  return fnv1a64(s.data(), s.size(), h);
}
std::string hex64(uint64_t v);

}  // namespace shiftstack
