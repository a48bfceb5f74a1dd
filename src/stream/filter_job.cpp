// Filtering out of core: inputs checked up front, a memory plan, then sweeps down the image in
// bands through the BandCache, with the next band prefetched while the current one is filtered.
#include <tbb/global_control.h>
#include <tbb/parallel_for.h>
#include <tbb/task_arena.h>
#include <tbb/task_group.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <optional>
#include <span>

#include "block_pool.h"
#include "core/alloc.h"
#include "core/cancel.h"
#include "core/error.h"
#include "core/fp_mode.h"
#include "core/json_file.h"
#include "core/progress.h"
#include "stream/atomic_file.h"
#include "stream/band_cache.h"
#include "stream/error_log.h"
#include "stream/stream.h"

namespace shiftstack::stream {

namespace fs = std::filesystem;
using filter::Mode;

namespace {

constexpr const char* kAttrPassesIn = "shiftstack/passesIn";
constexpr const char* kAttrInputs = "shiftstack/inputs";
constexpr const char* kAttrMode = "shiftstack/mode";

// MB to a tenth; `up`: rounded up at it, for a least budget, so that it does hold what it says
// (e.g. 13.04 MB is "13.1": to the nearest, "13.0", and --mem-mb 13 would be refused again).
std::string fmt_mb(size_t bytes, bool up = false) {
  const double mb = double(bytes) / (1024.0 * 1024.0);
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.1f", up ? std::ceil(mb * 10.0) / 10.0 : mb);
  return buf;
}
std::string fmt_mb_up(size_t bytes) {
  return fmt_mb(bytes, true);
}

// " (N MB with --coarse-levels 1)" where a budget too small for `levels` coarse levels might
// hold one.
std::string fewer_levels_hint(const PreviewBuilder& b, const std::vector<PassInput>& passes,
                              int levels) {
  if (levels <= 1) return "";
  return " (" + fmt_mb_up(b.minimum_bytes(passes, 1)) + " MB with --coarse-levels 1)";
}

std::string fmt_shift(float v) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.4g", double(v));
  return buf;
}

PassInput input_from_file(const std::string& path, const ChannelMap* map,
                          const std::optional<Shift>& shift, int cell) {
  PassInput in;
  in.header = read_pass_header(path, map);
  if (shift) {
    in.shift = *shift;
    in.shift.cell = cell;
  } else if (in.header.has_meta)
    in.shift = in.header.meta.pixel_shift();
  else
    throw Error(path, "no shiftstack/shift attribute; give its shift in a passes.json");
  return in;
}

std::vector<PassInput> inputs_from_json(const std::string& path) {
  const nlohmann::json j = read_json_file(path);
  if (!j.is_object() || !j.contains("passes") || !j["passes"].is_array())
    throw Error(path, "expected an object with a \"passes\" array");
  warn_unknown_keys(j, {"passes"}, path);
  const fs::path dir = fs::path(path).parent_path();
  std::vector<PassInput> out;
  int i = 0;
  for (const auto& e : j["passes"]) {
    const std::string where = path + ": passes[" + std::to_string(i++) + "]";
    if (!e.is_object() || !e.contains("file") || !e["file"].is_string())
      throw Error(where, "needs a \"file\" string");
    warn_unknown_keys(e, {"file", "shift", "cell", "channels"}, where);
    std::optional<Shift> shift;
    if (e.contains("shift")) {
      const auto& s = e["shift"];
      if (!s.is_array() || s.size() != 2 || !s[0].is_number() || !s[1].is_number())
        throw Error(where, "\"shift\" must be [x, y] in pixels");
      shift = Shift{s[0].get<float>(), s[1].get<float>()};
      if (!std::isfinite(shift->x) || !std::isfinite(shift->y))
        throw Error(where, "\"shift\" must be finite");
    }
    int cell = -1;  // passes of one cell sample the same part of the pixel (--shift strata)
    if (e.contains("cell")) {
      if (!shift) throw Error(where, "\"cell\" needs a \"shift\"");
      if (!e["cell"].is_number_integer() || e["cell"].get<int64_t>() < 0 ||
          e["cell"].get<int64_t>() > (int64_t(1) << 30))
        throw Error(where, "\"cell\" must be an integer >= 0");
      cell = int(e["cell"].get<int64_t>());
    }
    ChannelMap map;
    if (e.contains("channels")) {
      if (!e["channels"].is_object()) throw Error(where, "\"channels\" must be an object");
      for (auto it = e["channels"].begin(); it != e["channels"].end(); ++it) {
        if (!it.value().is_string()) throw Error(where, "channel names must be strings");
        map[it.key()] = it.value().get<std::string>();
      }
    }
    fs::path file = e["file"].get<std::string>();
    if (file.is_relative()) file = dir / file;
    out.push_back(input_from_file(file.string(), map.empty() ? nullptr : &map, shift, cell));
  }
  if (out.empty()) throw Error(path, "\"passes\" is empty");
  return out;
}

std::vector<PassInput> inputs_from_folder(const std::string& dir) {
  std::vector<std::string> files;
  std::error_code ec;
  for (auto& e : fs::directory_iterator(dir, ec)) {
    const std::string name = e.path().filename().string();
    if (name.rfind("pass_", 0) == 0 && name.size() > 9 && name.substr(name.size() - 4) == ".exr")
      files.push_back(e.path().string());
  }
  if (ec) throw Error(dir, "cannot list folder: " + ec.message());
  if (files.empty()) throw Error(dir, "no pass_*.exr files in the folder");
  std::sort(files.begin(), files.end());
  std::vector<PassInput> out;
  std::map<int, std::string> by_index;
  for (auto& f : files) {
    PassInput in = input_from_file(f, nullptr, std::nullopt, -1);
    const int k = in.header.meta.index;
    if (auto it = by_index.find(k); it != by_index.end())
      throw Error(f, "claims pass index " + std::to_string(k) + ", as does " + it->second);
    by_index[k] = f;
    out.push_back(std::move(in));
  }
  std::sort(out.begin(), out.end(), [](const PassInput& a, const PassInput& b) {
    return a.header.meta.index < b.header.meta.index;
  });
  // One render's passes: its shifts, cells and noise are one set. Passes of another render (or
  // scene, or settings) put in the same folder are refused, naming what differs.
  const PassInput* first = nullptr;
  for (const PassInput& in : out) {
    const PassMeta& m = in.header.meta;
    if (m.scene_hash.empty()) continue;  // not a shiftstack pass: nothing to compare
    if (!first) {
      first = &in;
      continue;
    }
    const PassMeta& f = first->header.meta;
    if (m.scene_hash == f.scene_hash) continue;
    std::string what;
    auto differs = [&](const char* name, const std::string& a, const std::string& b) {
      if (a != b)
        what += (what.empty() ? "" : ", ") + std::string(name) + " " + a + " against " + b;
    };
    differs("size", std::to_string(m.width) + "x" + std::to_string(m.height),
            std::to_string(f.width) + "x" + std::to_string(f.height));
    differs("passes", std::to_string(m.passes), std::to_string(f.passes));
    differs("spp", std::to_string(m.spp), std::to_string(f.spp));
    differs("seed", std::to_string(m.seed), std::to_string(f.seed));
    differs("shift", shift_scheme_name(m.scheme), shift_scheme_name(f.scheme));
    differs("version", m.version, f.version);
    if (what.empty()) what = "the scene or a render setting";
    throw Error(in.header.path, "from another render than " + first->header.path + " (" + what +
                                    "): a folder holds the passes of one render");
  }
  return out;
}

std::string inputs_signature(const std::vector<PassInput>& passes, size_t k,
                             const filter::FilterParams& p, Mode mode) {
  std::string s = std::string(filter::mode_name(mode)) + " r" + std::to_string(p.radius) + " " +
                  std::to_string(p.kc) + " " + std::to_string(p.ka) + " " + std::to_string(p.zmax) +
                  " " + std::to_string(p.nmax) + " " + std::to_string(p.sigma) + " " +
                  filter::spatial_name(p.spatial) + " " + std::to_string(p.ks) + " " +
                  std::to_string(p.exposure) + " " + std::to_string(p.agree_tol);
  if (p.weights == filter::Weights::Adaptive)  // the paper's weights keep their old signature
    s += std::string(" adaptive p") + std::to_string(p.patch) + " " + std::to_string(p.k_colour) +
         " " + std::to_string(p.k_feature) + " " + std::to_string(p.tau) + " " +
         std::to_string(p.k_var) + " resample " + std::to_string(p.resample) + " " +
         std::to_string(p.blend_gamma) + " " + std::to_string(p.blend_slope) +
         (p.resample_order ? " order " + std::to_string(p.resample_order) : "") +
         (p.wide() ? " wide " + std::to_string(p.wide_radius) + " " + std::to_string(p.wide_noise) +
                         (p.wide_k_var != p.k_var ? " wkv " + std::to_string(p.wide_k_var) : "")
                   : "") +
         (p.fold_cap != filter::FoldCap::One
              ? std::string(" cap ") + filter::fold_cap_name(p.fold_cap)
              : "") +
         (p.restore_sigma > 0.0f ? " restore " + std::to_string(p.restore_sigma) : "") +
         (p.select > 0.0f ? " select " + std::to_string(p.select) : "") +
         (p.plane > 0.0f ? " plane " + std::to_string(p.plane) : "") +
         (p.coarse > 0.0f
              ? " coarse " + std::to_string(p.coarse) + " levels " + std::to_string(p.levels())
              : "");
  for (size_t i = 0; i < k && i < passes.size(); ++i) {
    const auto& h = passes[i].header;
    s += "\n" + fs::path(h.path).filename().string() + " " + passes[i].shift.str() + " " +
         h.meta.scene_hash + " " + h.data_window.str() + " " +
         std::to_string(fs::file_size(h.path));
  }
  return hex64(fnv1a64(s));
}

// The preview's channels: the running mean's hi part, and where a later sweep folds into it (the
// paper's progressive preview) its lo part too; elsewhere the lo part is 0 or not kept, and left
// out of the file.
const std::vector<std::string> kPreviewFoldChannels = {"R", "G", "B", "fold.R", "fold.G", "fold.B"};
const std::vector<std::string> kPreviewChannels = {"R", "G", "B"};

// Buffers of one band, accounted in the budget: the previous preview's rows (the paper's fold
// only) and two sets of output planes, so the writers stream band b to disk while band b+1 is
// filtered. Where a stage follows the filter (R > 0, FinishStage) the preview's rows of a band are
// final only once the R rows below them are filtered: a band's preview planes hold up to B + R
// rows, [p0, p1) of the image, while its average holds the band's own.
struct BandBuffers {
  int W = 0, B = 0, R = 0;
  // The band's outputs: preview, 6 planes (the running mean's hi R,G,B and lo R,G,B); average, 3.
  struct Out {
    PooledArray<float> preview, average;
    PooledArray<unsigned char> png_preview, png_average;
    int p0 = 0, p1 = 0;  // the preview's rows in this buffer
  };
  PooledArray<float> prev;  // 6 planes, as the preview (folds only)
  Out out[2];
  // Elements of each array (allocate() takes them, block_sizes() lists their bytes).
  struct Counts {
    size_t prev, preview, average, png_preview, png_average;
  };
  static Counts counts(int W, int B, bool folds, int R) {
    const size_t n = size_t(W) * size_t(B), np = size_t(W) * size_t(B + R);
    return {folds ? 6 * n : 0, 3 * np + 3 * n, 3 * n, 3 * np, 3 * n};
  }
  static std::vector<size_t> block_sizes(int W, int B, bool folds, int R) {
    const Counts k = counts(W, B, folds, R);
    std::vector<size_t> v;
    if (folds) v.push_back(k.prev * sizeof(float));
    for (int i = 0; i < 2; ++i)
      for (size_t b :
           {k.preview * sizeof(float), k.average * sizeof(float), k.png_preview, k.png_average})
        v.push_back(b);
    return v;
  }
  // The band's planes, what the four writers hold while the sweep streams into them, and where
  // the sweep folds, the previous preview's rows and its reader's decode buffers (the preview
  // this builder wrote, so in chunks of the same compression; bands need not line up with its
  // chunks).
  static size_t bytes_for(int W, int B, Compression previews, bool folds, int R) {
    const int preview_channels = folds ? 6 : 3;
    size_t planes = 0;
    for (size_t b : block_sizes(W, B, folds, R)) planes += block_footprint(b);
    return planes + ExrWriter::buffer_bytes(W, preview_channels, previews) +
           ExrWriter::buffer_bytes(W, 3, previews) + 2 * PngWriter::buffer_bytes(W) +
           (folds ? PassReader::buffer_bytes(W, 6, compression_chunk_lines(previews), true,
                                             is_direct_codec(previews))
                  : 0);
  }
  void allocate(BlockPool* pool, int w, int b, bool folds, int r) {
    W = w;
    B = b;
    R = r;
    const Counts k = counts(w, b, folds, r);
    if (folds) prev.assign(pool, k.prev, 0.f);
    for (Out& o : out) {
      o.preview.assign(pool, k.preview, 0.f);
      o.average.assign(pool, k.average, 0.f);
      o.png_preview.assign(pool, k.png_preview, 0);
      o.png_average.assign(pool, k.png_average, 0);
    }
  }
  float* plane(PooledArray<float>& v, int c) { return v.data() + size_t(c) * W * B; }
  // Planes 0-2, the running mean's hi part, of B + R rows; 3-5, its lo part, of the band's B (a
  // sweep that folds never puts energy back, R = 0).
  float* preview_plane(Out& o, int c) {
    return o.preview.data() + size_t(c < 3 ? c : 3) * W * (B + R) +
           size_t(c < 3 ? 0 : c - 3) * W * B;
  }
};

// The stages one band behind the filter: the coarse level's compose (FilterParams::coarse) and
// the energy put back (FilterParams::restore_sigma). The filtered LDR rows of the band and the 2R
// rows above it wait here (R = PreviewBuilder::stage_rows()), with the excess of the passes' mean
// over them and the output's level (both summed over RGB) spread along x (filter::restore_row),
// and, for the coarse level, the coarse rows of those rows: C and V as coarse_tile leaves them,
// then D and the gated difference (filter::coarse_delta_row) once the band's tiles are done.
// Once the band is filtered, every row whose R rows below are in is finished: composed with the
// coarse rows around it (filter::coarse_compose_row, in place), then given its share of the
// energy (filter::restore_finish_row) into the band's output buffer. Slot i holds image row
// base + i (coarse row cbase + i); the band's rows start at slot 2R, and before the next band
// the rows still needed move to the front. The result is that of filter::coarse_reference and
// filter::restore_reference up to the order of the sums, and the same bits whatever the bands.
struct FinishStage {
  int W = 0, B = 0, R = 0, Rr = 0, slots = 0, base = 0;
  int iy0 = 0, H = 0;                 // the image's first row and height
  int CW = 0, cslots = 0, cbase = 0;  // coarse: width, rows held, first row held
  bool restore = false, coarse = false;
  PooledArray<float> pre;            // the output, 3 planes of `slots` rows
  PooledArray<float> excess, level;  // 1 plane each: the raw sums, then spread along x
  PooledArray<float> crows;          // coarse: C, D, delta (3 planes each) and V, `cslots` rows
  std::vector<unsigned char> live;   // per slot: the excess row is not all zero
  std::vector<float> g, norm_x;
  filter::FilterParams params;
  static int coarse_slots(int B, int R) { return (B + 1) / 2 + R + 4; }
  // Floats of one plane of `slots` rows; the blocks allocate() takes (none where R = 0).
  static size_t plane_floats(int W, int B, int R) { return size_t(W) * size_t(B + 2 * R); }
  static std::vector<size_t> block_sizes(const filter::FilterParams& p, int W, int B, int R) {
    if (R == 0) return {};
    const size_t plane = plane_floats(W, B, R) * sizeof(float);
    std::vector<size_t> v = {3 * plane};
    if (p.restore_sigma > 0.0f) v.insert(v.end(), {plane, plane});
    if (p.coarse > 0.0f)
      v.push_back(10 * size_t((W + 1) / 2) * size_t(coarse_slots(B, R)) * sizeof(float));
    return v;
  }
  static size_t bytes_for(const filter::FilterParams& p, int W, int B, int R, size_t threads) {
    if (R == 0) return 0;
    size_t planes = 0;
    for (size_t b : block_sizes(p, W, B, R)) planes += block_footprint(b);
    return planes + size_t(B + 2 * R) + size_t(W) * sizeof(float) +
           threads * 2 * size_t(W) * sizeof(float);
  }
  void allocate(BlockPool* pool, const filter::FilterParams& p, const Region& image, int b, int r) {
    params = p;
    W = image.width();
    H = image.height();
    iy0 = image.y0;
    B = b;
    R = r;
    Rr = p.restore_radius();
    restore = Rr > 0;
    coarse = p.coarse > 0.0f;
    slots = B + 2 * R;
    const size_t plane = plane_floats(W, B, R);
    pre.assign(pool, 3 * plane, 0.f);
    if (restore) {
      excess.assign(pool, plane, 0.f);
      level.assign(pool, plane, 0.f);
      g = filter::restore_taps(p);
      norm_x = filter::restore_norms(g, W);
    }
    live.assign(size_t(slots), 0);
    if (coarse) {
      CW = (W + 1) / 2;
      cslots = coarse_slots(B, R);
      crows.assign(pool, 10 * size_t(CW) * size_t(cslots), 0.f);
    }
  }
  float* pre_row(int c, int y) { return pre.data() + (size_t(c) * slots + size_t(y - base)) * W; }
  float* excess_row(int y) { return excess.data() + size_t(y - base) * W; }
  float* level_row(int y) { return level.data() + size_t(y - base) * W; }
  // Coarse row Y (from the image's top) of plane k: 0-2 C, 3-5 D, 6-8 delta, 9 V.
  float* coarse_row(int k, int Y) {
    return crows.data() + (size_t(k) * cslots + size_t(Y - cbase)) * CW;
  }
  // Before the band starting at y0: rows below y0 - 2R are no longer needed (nor coarse rows
  // below the one above their centres).
  void start_band(int y0) {
    const int shift = (y0 - 2 * R) - base;
    if (shift > 0 && shift < slots) {
      auto move = [&](float* p0, int n, int by, int w) {
        std::memmove(p0, p0 + size_t(by) * w, size_t(n - by) * w * sizeof(float));
      };
      for (int c = 0; c < 3; ++c) move(pre.data() + size_t(c) * slots * W, slots, shift, W);
      if (restore) {
        move(excess.data(), slots, shift, W);
        move(level.data(), slots, shift, W);
      }
      std::memmove(live.data(), live.data() + shift, size_t(slots - shift));
      std::fill(live.begin() + (slots - shift), live.end(), 0);
    } else if (shift != 0)
      std::fill(live.begin(), live.end(), 0);
    base = y0 - 2 * R;
    if (coarse) {
      const int cb = std::max(0, (base - iy0) / 2 - 1), cs = cb - cbase;
      if (cs > 0 && cs < cslots)
        for (int k = 0; k < 10; ++k) {
          float* p0 = crows.data() + size_t(k) * cslots * CW;
          std::memmove(p0, p0 + size_t(cs) * CW, size_t(cslots - cs) * CW * sizeof(float));
        }
      cbase = cb;
    }
  }
  // Where coarse_tile writes the coarse pixels of fine region r (its first coarse row and column).
  filter::CoarseOut coarse_out(const Region& image, const Region& r) {
    const Region c = filter::coarse_of(image, r);
    filter::CoarseOut o;
    for (int k = 0; k < 3; ++k) o.rgb[k] = coarse_row(k, c.y0) + c.x0;
    o.var = coarse_row(9, c.y0) + c.x0;
    o.stride = size_t(CW);
    return o;
  }
  // The band's rows [y0, y1) hold the filter's output (pre_row), the raw excess and level sums:
  // spread those two along x; and the coarse rows whose blocks start in the band (all of their
  // rows are in it: bands of an even number of rows) get their D and delta.
  void spread_band(int y0, int y1) {
    if (restore)
      tbb::parallel_for(y0, y1, [&](int y) {
        std::vector<float> in(static_cast<size_t>(W));
        std::copy_n(excess_row(y), W, in.data());
        live[size_t(y - base)] = filter::restore_row(g, norm_x.data(), in.data(), W, excess_row(y));
        std::copy_n(level_row(y), W, in.data());
        if (!filter::restore_row(g, norm_x.data(), in.data(), W, level_row(y)))
          std::fill_n(level_row(y), W, 0.0f);
      });
    if (coarse)
      tbb::parallel_for((y0 - iy0 + 1) / 2, (y1 - iy0 + 1) / 2, [&](int Y) {
        const int f = iy0 + 2 * Y;
        const float* f0[3] = {pre_row(0, f), pre_row(1, f), pre_row(2, f)};
        const bool two = f + 1 < iy0 + H;
        const float* f1[3] = {two ? pre_row(0, f + 1) : nullptr, two ? pre_row(1, f + 1) : nullptr,
                              two ? pre_row(2, f + 1) : nullptr};
        const float* c[3] = {coarse_row(0, Y), coarse_row(1, Y), coarse_row(2, Y)};
        float* d[3] = {coarse_row(3, Y), coarse_row(4, Y), coarse_row(5, Y)};
        float* l[3] = {coarse_row(6, Y), coarse_row(7, Y), coarse_row(8, Y)};
        filter::coarse_delta_row(params, W, f0, two ? f1 : nullptr, c, coarse_row(9, Y), d, l);
      });
  }
  // Finishes rows [f0, f1) (the spread rows they reach inside the image [iy0, iy1) are in) into
  // dst(c, y), and their sRGB bytes into png(y).
  template <class Dst, class Png>
  void finish(int f0, int f1, int iy1, Dst&& dst, Png&& png) {
    tbb::parallel_for(f0, f1, [&](int y) {
      float* p3[3] = {pre_row(0, y), pre_row(1, y), pre_row(2, y)};
      if (coarse) {
        int ys[2];
        filter::coarse_around(y - iy0, H, ys);
        const float *dr[2][3], *lr[2][3];
        for (int r = 0; r < 2; ++r)
          for (int k = 0; k < 3; ++k) {
            dr[r][k] = coarse_row(3 + k, ys[r]);
            lr[r][k] = coarse_row(6 + k, ys[r]);
          }
        filter::coarse_compose_row(W, y - iy0, p3, dr, lr, p3);
      }
      float* o3[3] = {dst(0, y), dst(1, y), dst(2, y)};
      if (restore) {
        std::vector<const float*> ex(size_t(2 * Rr + 1)), lv(size_t(2 * Rr + 1));
        for (int d = -Rr; d <= Rr; ++d) {
          const int q = y + d;
          const bool in = q >= iy0 && q < iy1;
          ex[size_t(d + Rr)] = in && live[size_t(q - base)] ? excess_row(q) : nullptr;
          lv[size_t(d + Rr)] = in ? level_row(q) : nullptr;
        }
        std::vector<float> se(static_cast<size_t>(W)), so(static_cast<size_t>(W));
        const float* c3[3] = {p3[0], p3[1], p3[2]};
        filter::restore_finish_row(g, filter::restore_norm(g, y - iy0, iy1 - iy0), ex.data(),
                                   lv.data(), c3, W, o3, se.data(), so.data());
      } else
        for (int c = 0; c < 3; ++c) std::copy_n(p3[c], W, o3[c]);
      filter::srgb8_row(W, dst(0, y), dst(1, y), dst(2, y), 1.0f, png(y));
    });
  }
};

// Waits for a task group's tasks when it goes, so none is left running when a sweep throws.
struct WaitOnExit {
  tbb::task_group& g;
  ~WaitOnExit() {
    try {
      g.wait();
    } catch (...) {  // the first error is the one already propagating
    }
  }
};

// Seconds spent in f, added to total.
template <class F>
void timed(std::atomic<double>& total, F&& f) {
  const auto t = std::chrono::steady_clock::now();
  f();
  total.fetch_add(std::chrono::duration<double>(std::chrono::steady_clock::now() - t).count());
}

void verify_ends_readable(const PassHeader& h) {
  // One row of the first and of the last chunk: OpenEXR decodes (and checks) the whole chunk to
  // hand back a row, and our own buffer stays one row whatever the header claims.
  const Region dw = h.data_window;
  const size_t W = size_t(dw.width());
  std::vector<float> buf(W);
  float* dst[kNumChannels] = {};
  dst[int(Channel::R)] = buf.data();
  ChannelSet red;
  red.add(Channel::R);
  PassReader reader(h);
  for (int y : {dw.y0, dw.y1 - 1}) reader.read_rows(y, y + 1, red, dst, W);
}

}  // namespace

ChannelSet common_channels(const std::vector<PassInput>& passes, const filter::FilterParams& p) {
  ChannelSet s = ChannelSet::of_groups({ChannelGroup::Color});
  for (auto g : {ChannelGroup::Depth, ChannelGroup::Normal, ChannelGroup::Albedo})
    if (passes[0].header.channels.has(g)) s.add(g);
  if (s.has(ChannelGroup::Normal) && passes[0].header.channels.has(ChannelGroup::Diffuse) &&
      p.weights == filter::Weights::Adaptive && p.normal_slopes)
    s.add(ChannelGroup::Diffuse);
  return s;
}

int band_tiles(const Region& image, int y0, int y1) {
  return (image.width() + kTileCols - 1) / kTileCols * ((y1 - y0 + kTileRows - 1) / kTileRows);
}

Region band_tile(const Region& image, int y0, int y1, int t) {
  const int tiles_x = (image.width() + kTileCols - 1) / kTileCols;
  const int tx = t % tiles_x, ty = t / tiles_x;
  return {image.x0 + tx * kTileCols, y0 + ty * kTileRows,
          std::min(image.x1, image.x0 + (tx + 1) * kTileCols),
          std::min(y1, y0 + (ty + 1) * kTileRows)};
}

// (With the coarse level, a tile of every other column and row also filters the coarse pixels of
// itself and the tiles to its right and below it.)
size_t tile_kernel_bytes(const filter::FilterParams& p, Mode m, int K, int channels, int width,
                         int band_rows) {
  const bool coarse = p.weights == filter::Weights::Adaptive &&
                      (m == Mode::Progressive || m == Mode::Full) && p.coarse > 0.0f;
  return filter::kernel_scratch_bytes(p, m, K, std::min(width, kTileCols),
                                      std::min(band_rows, kTileRows)) +
         (coarse ? filter::coarse_scratch_bytes(p, K, channels, std::min(width, 2 * kTileCols),
                                                std::min(band_rows, 2 * kTileRows))
                 : 0);
}

void check_inputs(const std::vector<PassInput>& passes, size_t verified) {
  if (passes.empty()) throw Error("filter", "no passes");
  const PassHeader& first = passes[0].header;
  for (const auto& p : passes) {
    const PassHeader& h = p.header;
    if (!h.channels.has(ChannelGroup::Color))
      throw Error(h.path, "missing colour channels (R, G, B or <layer>.Combined.R/G/B)");
    if (!(h.data_window == first.data_window))
      throw Error(h.path, "data window " + h.data_window.str() + " differs from " +
                              first.data_window.str() + " of " + first.path);
    for (auto g :
         {ChannelGroup::Depth, ChannelGroup::Normal, ChannelGroup::Albedo, ChannelGroup::Diffuse})
      if (h.channels.has(g) != first.channels.has(g))
        throw Error(h.channels.has(g) ? first.path : h.path,
                    std::string("missing the ") + std::string(group_name(g)) +
                        " channels that other passes have");
    if (h.data_window.width() > (1 << 20) || h.data_window.height() > (1 << 20))
      throw Error(h.path, "image too large (each side at most 1048576 pixels)");
    if (h.meta.depth_unit != first.meta.depth_unit)  // (the sweep reads depth in one unit)
      throw Error(h.path, "depth unit 2^" + std::to_string(h.meta.depth_unit) + " (" +
                              "shiftstack/depthUnit) differs from 2^" +
                              std::to_string(first.meta.depth_unit) + " of " + first.path);
  }
  // A file truncated after it was completed still has its offset table: decoding its first and
  // last chunks (whichever order it was written in, truncation cuts one of them) finds it now,
  // before any output is touched.
  for (size_t j = verified; j < passes.size(); ++j) verify_ends_readable(passes[j].header);
}

std::optional<Shift> off_grid_mean(const std::vector<PassInput>& passes) {
  double x = 0, y = 0, n = 0;
  int count = 0;
  std::vector<PassShift> cell_shifts;  // strata: each cell once, weighed as the fold weighs it
  for (const PassInput& p : passes) {
    if (p.shift.per_pixel) continue;  // scrambled per pixel: zero mean by construction
    ++count;
    if (p.shift.cell >= 0) {
      if (std::none_of(cell_shifts.begin(), cell_shifts.end(),
                       [&](const PassShift& s) { return s.cell == p.shift.cell; }))
        cell_shifts.push_back(p.shift);
      continue;
    }
    x += p.shift.constant.x;
    y += p.shift.constant.y;
    n += 1;
  }
  if (count < 2) return std::nullopt;
  const std::vector<double> w = filter::strata_footprint_weights(cell_shifts);
  for (size_t i = 0; i < cell_shifts.size(); ++i) {
    const double c = w.empty() ? 1.0 : w[i] * double(cell_shifts.size());
    x += c * cell_shifts[i].constant.x;
    y += c * cell_shifts[i].constant.y;
    n += c;
  }
  x /= n;
  y /= n;
  if (std::abs(x) <= kOffGridShift && std::abs(y) <= kOffGridShift) return std::nullopt;
  return Shift{float(x), float(y)};
}

std::vector<PassInput> collect_inputs(const std::string& input) {
  std::error_code ec;
  std::vector<PassInput> v;
  if (fs::is_directory(input, ec))
    v = inputs_from_folder(input);
  else if (input.size() > 5 && input.substr(input.size() - 5) == ".json")
    v = inputs_from_json(input);
  else if (!fs::exists(input, ec))
    throw Error(input, "no such file or folder");
  else
    throw Error(input, "expected a folder of pass_*.exr files or a passes.json");
  check_inputs(v);
  return v;
}

PreviewBuilder::PreviewBuilder(std::string out_dir, const filter::FilterParams& params, Mode mode,
                               size_t mem_bytes, Compression previews)
    : out_dir_(std::move(out_dir)),
      params_(params),
      mode_(mode),
      mem_bytes_(mem_bytes),
      previews_(previews),
      pool_(std::make_unique<BlockPool>()) {}

PreviewBuilder::~PreviewBuilder() = default;

void PreviewBuilder::release_memory() {
  pool_->release();
}

size_t PreviewBuilder::kept_bytes() const {
  return pool_->kept_bytes();
}

long PreviewBuilder::block_allocations() const {
  return pool_->allocations();
}

namespace {
// What an existing preview.exr says about itself; nullopt if absent or unreadable.
struct PreviewState {
  int passes_in = 0;
  std::string signature;
  Region data_window;
};
std::optional<PreviewState> read_preview_state(const std::string& out_dir) {
  const std::string path = (fs::path(out_dir) / "preview.exr").string();
  std::error_code ec;
  if (!fs::exists(path, ec)) return std::nullopt;
  try {
    const PassHeader h = read_pass_header(path);
    PreviewState st;
    st.data_window = h.data_window;
    if (auto n = h.int_attrs.find(kAttrPassesIn); n != h.int_attrs.end()) st.passes_in = n->second;
    if (auto g = h.string_attrs.find(kAttrInputs); g != h.string_attrs.end())
      st.signature = g->second;
    return st;
  } catch (const Error&) {
    return std::nullopt;  // unreadable or half-written by a foreign tool: rebuild
  }
}
}  // namespace

int PreviewBuilder::resume_point(const std::vector<PassInput>& passes) const {
  const auto st = read_preview_state(out_dir_);
  if (!st) return 0;
  const int k = st->passes_in;
  if (k < 1 || k > int(passes.size())) return 0;
  if (st->signature != inputs_signature(passes, size_t(k), params_, mode_)) return 0;
  const Region& dw = passes[0].header.data_window;
  if (st->data_window != Region::of_size(dw.width(), dw.height())) return 0;
  return k;
}

int PreviewBuilder::preview_passes() const {
  const auto st = read_preview_state(out_dir_);
  return st ? std::max(0, st->passes_in) : 0;
}

namespace {
// Worker threads that may run kernels at once (tbb::global_control caps the arena).
size_t worker_threads() {
  return std::min(size_t(tbb::this_task_arena::max_concurrency()),
                  tbb::global_control::active_value(tbb::global_control::max_allowed_parallelism));
}
// The kernels' working memory for a sweep over K passes with bands of b rows: one tile's worth
// per worker thread.
size_t kernels_bytes(const filter::FilterParams& p, Mode m, int K, int channels, int W, int b) {
  return worker_threads() * tile_kernel_bytes(p, m, K, channels, W, b);
}
}  // namespace

namespace {
// The memory a sweep over `headers` holds with bands of b rows decoded in `lanes` lanes.
size_t sweep_bytes(const std::vector<PassHeader>& headers, ChannelSet want,
                   const filter::FilterParams& params, Mode mode, Compression previews, bool folds,
                   int margin, int stage_rows, int b, int lanes, bool whole_chunks) {
  const int W = headers[0].data_window.width();
  return BandCache::bytes_for(headers, want, margin, b, lanes, whole_chunks) +
         BandBuffers::bytes_for(W, b, previews, folds, stage_rows) +
         FinishStage::bytes_for(params, W, b, stage_rows, worker_threads()) +
         kernels_bytes(params, mode, int(headers.size()), int(want.list().size()), W, b);
}
}  // namespace

namespace {
// The fewest rows a band may have: the adaptive kernel's selection decides per block of
// kSelectRows rows of the image, so bands are whole blocks of rows (or the whole image); the
// coarse level's blocks of 2x2 pixels must not straddle two bands, so its bands are of an even
// number of rows.
int least_band_rows(const filter::FilterParams& p, Mode m, int H) {
  const bool adaptive =
      p.weights == filter::Weights::Adaptive && (m == Mode::Progressive || m == Mode::Full);
  if (adaptive && p.select > 0.0f) return std::min(H, filter::FilterParams::kSelectRows);
  return std::min(H, adaptive && p.coarse > 0.0f ? 2 : 1);
}
}  // namespace

size_t PreviewBuilder::minimum_bytes(const std::vector<PassInput>& passes,
                                     int coarse_levels) const {
  std::vector<PassHeader> headers;
  for (auto& p : passes) headers.push_back(p.header);
  filter::FilterParams q = params_;
  if (coarse_levels > 0) q.coarse_levels = coarse_levels;
  // with rings of the rows needed alone (never larger than rings of whole chunks: plan takes them
  // where those do not fit)
  return sweep_bytes(headers, common_channels(passes, q), q, mode_, previews_, folds(),
                     sweep_margin(q), stage_rows(q),
                     least_band_rows(q, mode_, headers[0].data_window.height()), 1, false);
}

int PreviewBuilder::fit_coarse_levels(const std::vector<PassInput>& passes, std::string* note,
                                      const std::string& budget) {
  if (note) note->clear();
  if (!adaptive_modes() || !(params_.coarse > 0.0f)) return 0;
  if (params_.coarse_levels > 0) return params_.coarse_levels;
  // Bands of at least a row of tiles: in thinner ones the levels below are computed over margins
  // several times their own rows (4 passes of 2048^2 with two levels: 8-row bands 1.30x the time
  // of one level's 24-row bands at the same budget, 16-row 1.18x, 32-row 1.08x; docs/RESULTS.md,
  // "A second coarse level").
  const int H = passes[0].header.data_window.height(), want = std::min(H, kTileRows);
  int l = filter::FilterParams::kAutoCoarseLevels;
  std::string why;
  for (; l > 1; --l) {
    params_.coarse_levels = l;
    const size_t least = minimum_bytes(passes);
    if (least > mem_bytes_) {
      why = std::to_string(l) + " need at least " + fmt_mb_up(least) + " MB";
      continue;
    }
    const int rows = plan(passes).band_rows;
    if (rows >= want) break;
    why = "with " + std::to_string(l) + " its bands would be " + std::to_string(rows) +
          " rows, fewer than " + std::to_string(want) + " (thin bands recompute the level below)";
  }
  params_.coarse_levels = l;
  if (note && l < filter::FilterParams::kAutoCoarseLevels)
    *note = "coarse levels " + std::to_string(l) + ", not " +
            std::to_string(filter::FilterParams::kAutoCoarseLevels) + ", with " + budget + ": " +
            why;
  return l;
}

PreviewBuilder::Plan PreviewBuilder::plan(const std::vector<PassInput>& passes, int lanes) const {
  std::vector<PassHeader> headers;
  for (auto& p : passes) headers.push_back(p.header);
  const ChannelSet want = common_channels(passes, params_);
  const int W = headers[0].data_window.width(), H = headers[0].data_window.height();
  // Rings of whole chunks where they fit the budget; where they do not, rings of the rows the
  // bands need alone (BandCache: whole_chunks; a chunk two bands share is then decoded for each,
  // so only where memory is that short: tall chunks, a row of 64-line tiles, at a tight budget).
  bool whole = true;
  auto need = [&](int b, int l) {
    return sweep_bytes(headers, want, params_, mode_, previews_, folds(), sweep_margin(),
                       stage_rows(), b, l, whole);
  };
  const int least = least_band_rows(params_, mode_, H);
  if (need(least, 1) > mem_bytes_) whole = false;
  if (need(least, 1) > mem_bytes_)
    throw Error("--mem-mb", "budget of " + fmt_mb(mem_bytes_) + " MB is too small for " +
                                std::to_string(passes.size()) + " passes of " + std::to_string(W) +
                                " pixels width at radius " + std::to_string(sweep_margin()) +
                                ": at least " + fmt_mb_up(need(least, 1)) + " MB needed");
  // The tallest band for l lanes (0 where none fits), in whole rows of tiles from kTileRows rows
  // on (the cheap path needs them), up to the useful height: two rows of tiles, or as many as
  // give every worker thread kTilesPerWorker tiles of a band. A taller band keeps no core busier
  // and its rings are memory that a sweep must first touch: 4 passes of 2048^2, one sweep, took
  // 1.77 s in 64-row bands (97 MB) against 1.86-1.91 s in 224-row ones (236 MB), 4 progressive
  // sweeps 6.22-6.30 s against 6.46-6.47 s (docs/RESULTS.md, "First touch").
  constexpr int kTilesPerWorker = 8;
  const int across = (W + kTileCols - 1) / kTileCols;
  const int useful =
      kTileRows * std::max(2, (kTilesPerWorker * int(worker_threads()) + across - 1) / across);
  auto tallest = [&](int l) {
    int b = std::min({H, 256, useful});
    while (b > least && need(b, l) > mem_bytes_) --b;
    if (need(b, l) > mem_bytes_) return 0;
    if (b == H) return b;  // the whole image in one band: its tiles are the grid's all the same
    if (b >= kTileRows) return b - b % kTileRows;
    return b - b % least;  // whole blocks of the selection's rows
  };
  // One lane per worker thread, or fewer where that makes the band at least 1.5x as tall: at
  // 16384 wide, 4 passes, --mem-mb 256, two lanes were ~10 % faster than one at equal bands, and
  // bands of 3, 11, 19 and 32 rows took 17.3, 10.3, 8.6 and 7.6 s (docs/RESULTS.md, "Gigapixel").
  Plan best;
  const int most = int(std::min(worker_threads(), passes.size()));
  if (lanes > 0) {
    best.lanes = std::min(lanes, most);
    best.band_rows = tallest(best.lanes);
  } else
    for (int l = most; l >= 1; --l)
      if (const int b = tallest(l); b > best.band_rows && 2 * b >= 3 * best.band_rows) {
        best.band_rows = b;
        best.lanes = l;
      }
  best.bytes = best.band_rows > 0 ? need(best.band_rows, best.lanes) : 0;
  best.whole_chunks = whole;
  return best;
}

SweepStats PreviewBuilder::sweep(const std::vector<PassInput>& passes,
                                 const std::function<bool()>& abandon) {
  const auto t0 = std::chrono::steady_clock::now();
  const int K = int(passes.size());
  const Region image = passes[0].header.data_window;
  const int W = image.width(), H = image.height();
  const ChannelSet want = common_channels(passes, params_);
  const filter::Features feat = filter::Features::from(want);
  const int R = sweep_margin();  // rows and columns the kernels read around a tile
  const int Rw = mode_ == Mode::Average ? 0 : params_.radius;  // the window's radius
  // Adaptive weights need the spread of at least 2 passes: the first preview uses the paper's.
  const bool adaptive = params_.weights == filter::Weights::Adaptive &&
                        (mode_ == Mode::Progressive || mode_ == Mode::Full) && K >= 2;
  std::vector<PassHeader> headers;
  std::vector<PassShift> shifts;
  for (auto& p : passes) {
    headers.push_back(p.header);
    shifts.push_back(p.shift);
  }

  // The stages one band behind the filter: their rows (planned for whenever the weights are
  // adaptive, so that the first progressive sweep, with the paper's weights, has the plan of the
  // others).
  const int Rr = stage_rows();
  const bool stage_on = adaptive && Rr > 0;
  const bool restore = stage_on && params_.restore_sigma > 0.0f;
  const bool coarse = stage_on && params_.coarse > 0.0f;

  // The kernels' parameters: colour in display units (BandCache's colour_scale_for; the average's
  // HDR values put back in the files' units before they are written), the exposure with it.
  const float scale = colour_scale_for(params_.exposure);
  filter::FilterParams kp = params_;
  kp.exposure = params_.exposure / scale;

  const Plan plan_ = plan(passes);
  const int B = plan_.band_rows, lanes = plan_.lanes;
  const size_t kernel_bytes = tile_kernel_bytes(params_, mode_, K, int(want.list().size()), W, B);
  SweepStats st;
  st.passes = K;
  st.band_rows = B;
  st.budget_bytes = mem_bytes_;
  {  // the pool keeps only what this sweep takes (the memory held stays within the plan)
    std::vector<size_t> sizes = BandCache::block_sizes(headers, want, R, B, plan_.whole_chunks);
    for (size_t b : BandBuffers::block_sizes(W, B, folds(), Rr)) sizes.push_back(b);
    if (stage_on)
      for (size_t b : FinishStage::block_sizes(params_, W, B, Rr)) sizes.push_back(b);
    pool_->reserve(sizes);
    // This thread allocates the new blocks under the mmap threshold below, and may take tiles:
    // their first touch in huge pages (core/alloc.h), the advice kept until they are allocated.
    size_t heap_blocks = 0;
    for (size_t b : sizes)
      if (block_from_heap(b)) heap_blocks += b;
    keep_free_heap(heap_blocks + kernel_bytes);
    advise_thread_heap(heap_blocks + kernel_bytes);
  }
  BandCache cache(headers, shifts, want, R, B, lanes, pool_.get(), scale, plan_.whole_chunks);
  std::atomic<double> filter_s{0}, decode_s{0}, write_s{0};
  auto load = [&](int l0, int l1) { timed(decode_s, [&] { cache.load(l0, l1); }); };
  // The first band's decode starts now, on the other workers, while this thread sets up the
  // buffers and the writers (where their pages are first touched, a tenth of a second at 2048
  // wide on the dev VM).
  tbb::task_group first_load;
  WaitOnExit wait_first{first_load};
  first_load.run([&] { load(image.y0, std::min(image.y1, image.y0 + B)); });
  BandBuffers buf;
  buf.allocate(pool_.get(), W, B, folds(), Rr);
  FinishStage stage;
  if (stage_on) stage.allocate(pool_.get(), kp, image, B, Rr);
  keep_free_heap(kernel_bytes);  // one worker's tile scratch stays on the heap from tile to tile
  st.decode_lanes = lanes;
  st.whole_chunks = plan_.whole_chunks;
  st.coarse_levels = coarse ? params_.levels() : 0;
  st.peak_accounted_bytes = plan_.bytes;  // cache.bytes() is BandCache::bytes_for's, as planned

  // The paper's progressive preview is the running mean of each pass filtered as it came in; the
  // adaptive one is all passes so far filtered together (nothing to fold).
  const bool fold = folds() && K > 1;
  const fs::path dir(out_dir_);
  std::unique_ptr<PassReader> prev;
  if (fold) {
    const PassHeader ph = read_pass_header((dir / "preview.exr").string());
    if (ph.data_window != Region::of_size(W, H))
      throw Error(ph.path, "previous preview has another size");
    prev = std::make_unique<PassReader>(ph);
  }
  ExrAttributes attrs;
  attrs.ints = {{kAttrPassesIn, K}};
  attrs.strings = {{kAttrMode, filter::mode_name(mode_)},
                   {kAttrInputs, inputs_signature(passes, size_t(K), params_, mode_)}};
  const std::vector<std::pair<std::string, std::string>> text = {
      {"shiftstack:passes", std::to_string(K)}, {"shiftstack:mode", filter::mode_name(mode_)}};
  const int preview_planes = folds() ? 6 : 3;
  ExrWriter preview_exr((dir / "preview.exr").string(), W, H,
                        folds() ? kPreviewFoldChannels : kPreviewChannels, previews_, attrs);
  ExrWriter average_exr((dir / "average.exr").string(), W, H, {"R", "G", "B"}, previews_, attrs);
  PngWriter preview_png((dir / "preview.png").string(), W, H, text);
  PngWriter average_png((dir / "average.png").string(), W, H, text);

  const float E = kp.exposure;
  std::atomic<double> taps{0};
  std::atomic<long> cheap_tiles{0}, all_tiles{0}, constant_tiles{0}, terms_left_out{0};
  const int feat_terms = int(feat.albedo) + int(feat.normal) + int(feat.depth);
  // Streams band [w0, w1) of output set o (its preview's rows [o->p0, o->p1)) to the four
  // files, each on its own task.
  auto write_band = [&](tbb::task_group& g, BandBuffers::Out* o, int w0, int w1) {
    const int r0 = w0 - image.y0, r1 = w1 - image.y0;
    const int q0 = o->p0 - image.y0, q1 = o->p1 - image.y0;
    if (q1 > q0) {
      g.run([&, o, q0, q1] {
        const float* pp[6];
        for (int c = 0; c < preview_planes; ++c) pp[c] = buf.preview_plane(*o, c);
        timed(write_s, [&] { preview_exr.write_rows(q0, q1, pp, size_t(W)); });
      });
      g.run([&, o, q0, q1] {
        timed(write_s, [&] { preview_png.write_rows(q0, q1, o->png_preview.data()); });
      });
    }
    g.run([&, o, r0, r1] {
      const float* ap[3] = {buf.plane(o->average, 0), buf.plane(o->average, 1),
                            buf.plane(o->average, 2)};
      timed(write_s, [&] { average_exr.write_rows(r0, r1, ap, size_t(W)); });
    });
    g.run([&, o, r0, r1] {
      timed(write_s, [&] { average_png.write_rows(r0, r1, o->png_average.data()); });
    });
  };
  tbb::task_group background;  // the next band's decode and the previous band's writes
  WaitOnExit wait_on_exit{background};
  first_load.wait();
  int band = 0;
  int finished = image.y0;             // the energy put back: rows before this one are final
  std::atomic<bool> abandoned{false};  // set by the first poll that finds `abandon` true
  auto stop = [&] {
    if (!abandoned.load(std::memory_order_relaxed) && abandon && abandon())
      abandoned.store(true, std::memory_order_relaxed);
    return abandoned.load(std::memory_order_relaxed);
  };
  for (int y0 = image.y0; y0 < image.y1; y0 += B, ++band) {
    if (cancelled()) throw Interrupted(cancel_flag().load());
    if (stop()) throw SweepAbandoned();
    const int y1 = std::min(image.y1, y0 + B);
    BandBuffers::Out& out = buf.out[band % 2];
    out.p0 = out.p1 = y0;  // without the restore stage, the band's own rows
    if (stage_on) stage.start_band(y0);
    const std::vector<filter::PassView> views = cache.views();
    if (y1 < image.y1) background.run([&, y1] { load(y1, std::min(image.y1, y1 + B)); });
    if (y0 > image.y0) write_band(background, &buf.out[(band + 1) % 2], y0 - B, y0);
    if (prev) {
      float* dst[6];
      for (int c = 0; c < 6; ++c) dst[c] = buf.plane(buf.prev, c);
      prev->read_named_rows(y0 - image.y0, y1 - image.y0, kPreviewFoldChannels, dst, size_t(W));
    }
    const int tiles = band_tiles(image, y0, y1);
    all_tiles.fetch_add(tiles);
    auto tile_work = [&](int t) {
      if (stop()) return;                           // the band is thrown away below
      advise_thread_heap(kernel_bytes);             // once per thread and size
      const ScopedFpMode ieee(ScopedFpMode::Ieee);  // the same bits on every worker
      const Region tile = band_tile(image, y0, y1, t);
      auto band_out = [&](PooledArray<float>& v, int first_plane) {
        filter::TileOut o;
        o.region = tile;
        o.stride = size_t(W);
        for (int c = 0; c < 3; ++c)
          o.rgb[c] =
              buf.plane(v, first_plane + c) + size_t(tile.y0 - y0) * W + size_t(tile.x0 - image.x0);
        return o;
      };
      filter::TileOut pre, pre_lo;
      for (int c = 0; c < 3; ++c) {
        const size_t at = size_t(tile.y0 - y0) * W + size_t(tile.x0 - image.x0);
        pre.rgb[c] = stage_on ? stage.pre_row(c, tile.y0) + (tile.x0 - image.x0)
                              : buf.preview_plane(out, c) + at;
        pre_lo.rgb[c] = buf.preview_plane(out, 3 + c) + at;
      }
      pre.region = pre_lo.region = tile;
      pre.stride = pre_lo.stride = size_t(W);
      // which pixels took the feature-led candidate: the restore stage puts nothing back there
      const bool marks = restore && params_.select > 0.0f;
      std::vector<unsigned char> feature_led(marks ? size_t(tile.area()) : 0, 0);
      if (marks) {
        pre.feature_led = feature_led.data();
        pre.feature_led_stride = size_t(tile.width());
      }
      const filter::TileOut avg = band_out(out.average, 0);
      for (int c = 0; c < 3; ++c)
        for (int y = tile.y0; y < tile.y1; ++y) std::fill_n(pre_lo.row(c, y), tile.width(), 0.0f);
      filter::average_tile(views, avg);
      const double tile_px = double(tile.area()), win = double((2 * Rw + 1) * (2 * Rw + 1));
      auto count = [&](const filter::TileWork& w, double tile_taps) {
        terms_left_out.fetch_add(feat_terms - int(w.terms.albedo) - int(w.terms.normal) -
                                 int(w.terms.depth));
        if (w.constant_colour)
          constant_tiles.fetch_add(1);
        else
          taps.fetch_add(tile_taps);
      };
      // Tiles are a fixed grid of the image when bands are whole multiples of kTileRows rows (or
      // the whole image); only then is the cheap path taken, so its decisions do not depend on
      // the budget.
      const bool cheap =
          (mode_ == Mode::Progressive || mode_ == Mode::Full) && (B % kTileRows == 0 || B == H) &&
          // (the views' colour is in display units: the tolerance's floor of 1 is one such unit)
          filter::window_agrees(views, tile.expand(Rw).intersect(image), params_.agree_tol);
      if (cheap) cheap_tiles.fetch_add(1);
      bool in_ldr = false;  // pre already holds LDR values (full mode's mean of LDR outputs)
      if (adaptive) {
        if (cheap) {
          filter::copy_colour(views[K - 1], pre);
        } else {
          count(filter::adaptive_tile(kp, views, feat, image, pre), tile_px * K * win);
          in_ldr = true;
        }
      } else
        switch (mode_) {
          case Mode::Progressive:
            if (cheap) {
              filter::copy_colour(views[K - 1], pre);
              break;
            }
            count(filter::filter_tile(kp, views, K - 1, feat, image, pre), tile_px * K * win);
            break;
          case Mode::NoShift:
            filter::noshift_tile(kp, views, feat, image, pre);
            taps.fetch_add(tile_px * win);
            break;
          case Mode::Average:
            for (int c = 0; c < 3; ++c)
              for (int y = tile.y0; y < tile.y1; ++y)
                std::copy(avg.row(c, y), avg.row(c, y) + tile.width(), pre.row(c, y));
            break;
          case Mode::Full: {
            std::vector<float> tmp(3 * size_t(tile.area()));
            filter::TileOut f;
            f.region = tile;
            f.stride = size_t(tile.width());
            for (int c = 0; c < 3; ++c) f.rgb[c] = tmp.data() + size_t(c) * tile.area();
            for (int i = 0; i < K; ++i) {
              if (cheap)
                filter::copy_colour(views[i], f);
              else
                count(filter::filter_tile(kp, views, i, feat, image, f), tile_px * K * win);
              for (int c = 0; c < 3; ++c)
                for (int y = tile.y0; y < tile.y1; ++y)
                  for (int x = 0; x < tile.width(); ++x)
                    filter::fold_mean2(pre.row(c, y)[x], pre_lo.row(c, y)[x],
                                       filter::to_ldr(f.row(c, y)[x], E), i + 1);
            }
            in_ldr = true;
            break;
          }
        }
      // To LDR, fold into the running preview, and 8-bit sRGB.
      for (int y = tile.y0; y < tile.y1; ++y)
        for (int x = 0; x < tile.width(); ++x) {
          const size_t band_i = size_t(y - y0) * W + size_t(tile.x0 - image.x0 + x);
          for (int c = 0; c < 3; ++c) {
            float& v = pre.row(c, y)[x];
            if (!in_ldr) v = filter::to_ldr(v, E);
            if (fold) {
              float hi = buf.plane(buf.prev, c)[band_i], lo = buf.plane(buf.prev, 3 + c)[band_i];
              filter::fold_mean2(hi, lo, v, K);
              v = hi;
              pre_lo.row(c, y)[x] = lo;
            }
          }
        }
      // 8-bit sRGB of the preview (here unless the restore stage changes it) and of the average
      for (int y = tile.y0; y < tile.y1; ++y) {
        const size_t band_i = size_t(y - y0) * W + size_t(tile.x0 - image.x0);
        if (!stage_on)
          filter::srgb8_row(tile.width(), pre.row(0, y), pre.row(1, y), pre.row(2, y), 1.0f,
                            out.png_preview.data() + band_i * 3);
        filter::srgb8_row(tile.width(), avg.row(0, y), avg.row(1, y), avg.row(2, y), E,
                          out.png_average.data() + band_i * 3);
        if (scale != 1.0f)  // average.exr in the files' units (exact: a power of two)
          for (int c = 0; c < 3; ++c)
            for (float& v : std::span(avg.row(c, y), size_t(tile.width()))) v /= scale;
      }
      // The energy put back: the excess of the passes' mean of LDR values over the output, and
      // the output's level, each summed over RGB (FinishStage spreads them). Non-finite samples
      // are missing, as in the kernels.
      if (restore) {
        const int tw = tile.width(), dx = tile.x0 - image.x0;
        std::vector<float> sum(static_cast<size_t>(tw)), cnt(static_cast<size_t>(tw));
        for (int y = tile.y0; y < tile.y1; ++y) {
          const float* o[3] = {pre.row(0, y), pre.row(1, y), pre.row(2, y)};
          filter::restore_inputs_row(
              views, E, tile.x0, y, tw, o,
              marks ? feature_led.data() + size_t(y - tile.y0) * size_t(tw) : nullptr,
              stage.excess_row(y) + dx, stage.level_row(y) + dx, sum.data(), cnt.data());
        }
      }
      // The coarse level: a tile of an even column and row of the band filters the coarse pixels
      // of itself and of the tiles to its right and below it (fewer, larger coarse tiles: less of
      // their margins computed twice).
      if (coarse && (tile.x0 - image.x0) / kTileCols % 2 == 0 &&
          (tile.y0 - y0) / kTileRows % 2 == 0) {
        const Region fr{tile.x0, tile.y0, std::min(image.x1, tile.x0 + 2 * kTileCols),
                        std::min(y1, tile.y0 + 2 * kTileRows)};
        const filter::TileWork w =
            filter::coarse_tile(kp, views, feat, image, fr, stage.coarse_out(image, fr));
        taps.fetch_add(w.coarse_pixels * K * win);  // every level's
      }
    };
    timed(filter_s, [&] { tbb::parallel_for(0, tiles, tile_work); });
    if (abandoned) throw SweepAbandoned();  // nothing committed: the outputs stay as they were
    if (stage_on)
      timed(filter_s, [&] {
        stage.spread_band(y0, y1);
        const int f1 = y1 == image.y1 ? image.y1 : y1 - Rr;
        if (f1 > finished) {
          stage.finish(
              finished, f1, y1,
              [&](int c, int y) { return buf.preview_plane(out, c) + size_t(y - finished) * W; },
              [&](int y) { return out.png_preview.data() + size_t(y - finished) * W * 3; });
          out.p0 = finished;
          out.p1 = finished = f1;
        } else
          out.p1 = out.p0 = finished;
      });
    else
      out.p1 = y1;
    background.wait();
  }
  {
    const int last0 = image.y0 + (band - 1) * B;
    write_band(background, &buf.out[(band - 1) % 2], last0, image.y1);
    background.wait();
  }
  average_exr.commit();
  average_png.commit();
  preview_png.commit();
  preview_exr.commit();  // last: it is the state a resumed run trusts
  st.taps = taps;
  st.cheap_tiles = cheap_tiles;
  st.constant_tiles = constant_tiles;
  st.terms_left_out = terms_left_out;
  st.tiles = all_tiles;
  st.nonfinite_samples = cache.nonfinite_samples();
  st.negative_samples = cache.negative_samples();
  if (st.nonfinite_samples || st.negative_samples) {
    // the passes that hold them, so that a user can find the file: the first three by name
    std::string where;
    int named = 0, more = 0;
    for (size_t j = 0; j < size_t(K); ++j) {
      const long b = cache.nonfinite_samples(j), n = cache.negative_samples(j);
      if (!b && !n) continue;
      if (named == 3) {
        ++more;
        continue;
      }
      where += std::string(named++ ? "; " : "") + passes[j].header.path + ": " + std::to_string(b) +
               " and " + std::to_string(n);
    }
    if (more)
      where += "; and " + std::to_string(more) + (more == 1 ? " more pass" : " more passes");
    log_line("filter: " + std::to_string(st.nonfinite_samples) +
             " NaN/Inf colour values treated as missing samples, " +
             std::to_string(st.negative_samples) + " negative values kept, in " +
             std::to_string(K) + (K == 1 ? " pass (" : " passes (") + where + ")");
  }
  st.filter_seconds = filter_s;
  st.decode_seconds = decode_s;
  st.write_seconds = write_s;
  st.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return st;
}

void run_filter(const FilterJobOptions& o) {
  o.params.validate();
  if (o.mem_mb <= 0) throw Error("--mem-mb", "must be positive");
  if (o.threads < 0) throw Error("--threads", "must be >= 0");
  if (o.out_dir.empty()) throw Error("--out", "an output folder is required");
  std::vector<PassInput> passes = collect_inputs(o.input);
  if (const auto m = off_grid_mean(passes)) {
    const std::string at = "(" + fmt_shift(m->x) + ", " + fmt_shift(m->y) + ") px";
    std::vector<int> cells;
    for (const PassInput& p : passes)
      if (p.shift.cell >= 0 && std::find(cells.begin(), cells.end(), p.shift.cell) == cells.end())
        cells.push_back(p.shift.cell);
    if (!cells.empty()) {  // strata passes of a run not all in: the cells they cover are
      const int N = passes[0].header.meta.passes;
      log_line("filter: warning: " + std::to_string(passes.size()) + " of the " +
               std::to_string(N) + " strata passes of a run, " + std::to_string(cells.size()) +
               " of its " + std::to_string(strata_cells(N)) +
               " cells: the part of the pixel they cover is centred " + at +
               " off it, so the result is that far off the pixel grid until the rest are in");
    } else {
      log_line("filter: warning: the passes' shifts average " + at +
               ", so the result is that far off the pixel grid (zero-mean shifts avoid it: "
               "shiftstack's default, strata)");
    }
  }
  ensure_writable_dir(o.out_dir);
  const FolderLock lock(o.out_dir);
  remove_stale_temps(o.out_dir, "filter");
  std::optional<tbb::global_control> limit;
  if (o.threads > 0) limit.emplace(tbb::global_control::max_allowed_parallelism, o.threads);

  PreviewBuilder builder(o.out_dir, o.params, o.mode, size_t(o.mem_mb) * 1024 * 1024,
                         o.preview_compression);
  std::string note;
  const int levels =
      builder.fit_coarse_levels(passes, &note, "--mem-mb " + std::to_string(o.mem_mb));
  const size_t min_bytes = builder.minimum_bytes(passes);
  if (min_bytes > size_t(o.mem_mb) * 1024 * 1024)
    throw Error("--mem-mb", "budget of " + std::to_string(o.mem_mb) + " MB is too small for " +
                                std::to_string(passes.size()) + " passes: at least " +
                                fmt_mb_up(min_bytes) + " MB needed" +
                                fewer_levels_hint(builder, passes, levels));
  if (!note.empty() && !o.quiet) log_line("filter: " + note);
  const int N = int(passes.size());
  ProgressReporter progress("filter", o.mode == Mode::Progressive ? N : 1, o.quiet);
  auto report = [&](const SweepStats& s, int k) {
    char buf[512];
    std::snprintf(
        buf, sizeof buf,
        "pass %d/%d in %.2fs, %.1f Mtaps/s, %d-row bands%s, %s of %s MB; %ld tiles: %ld of "
        "one colour (no weights), %ld feature terms left out (one value over the "
        "window), %ld passes agree; filtering %.2fs, beside it decoding %.2fs and "
        "writing %.2fs; %d decoding lanes; %d coarse levels",
        k, N, s.seconds, s.taps / std::max(1e-9, s.seconds) / 1e6, s.band_rows,
        s.whole_chunks ? "" : " (rings of the rows needed: chunks decoded per band)",
        fmt_mb(s.peak_accounted_bytes).c_str(), fmt_mb(s.budget_bytes).c_str(), s.tiles,
        s.constant_tiles, s.terms_left_out, s.cheap_tiles, s.filter_seconds, s.decode_seconds,
        s.write_seconds, s.decode_lanes, s.coarse_levels);
    progress.set_status(buf);
  };
  std::unique_ptr<ErrorLog> elog;
  if (!o.ref_path.empty())
    elog = std::make_unique<ErrorLog>(o.ref_path, (fs::path(o.out_dir) / "errors.csv").string(),
                                      o.params.exposure, passes[0].header.data_window.width(),
                                      passes[0].header.data_window.height());
  double filter_s = 0;
  auto log_errors = [&](int k, const char* method) {
    if (!elog) return;
    elog->add("average", (fs::path(o.out_dir) / "average.exr").string(), k, 0, 0, 0);
    elog->add(method, (fs::path(o.out_dir) / "preview.exr").string(), k, 0, filter_s, filter_s);
  };
  if (o.mode == Mode::Progressive) {
    const int done = builder.resume_point(passes);
    if (done > 0) {
      progress.add(done);
      progress.set_status("resuming after pass " + std::to_string(done) + " (preview.exr)");
    }
    for (int k = done + 1; k <= N; ++k) {
      const std::vector<PassInput> first(passes.begin(), passes.begin() + k);
      const SweepStats s = builder.sweep(first);
      filter_s += s.seconds;
      report(s, k);
      log_errors(k, "progressive");
      progress.add(1);
    }
    builder.release_memory();  // the final modes' builders get the whole budget
    if (elog)
      elog->add_final_modes(passes, o.params, o.mode, size_t(o.mem_mb) * 1024 * 1024, o.out_dir, 0);
  } else {
    const SweepStats s = builder.sweep(passes);
    filter_s += s.seconds;
    report(s, N);
    log_errors(N, filter::mode_name(o.mode));
    progress.add(1);
  }
  progress.done();
}

}  // namespace shiftstack::stream
