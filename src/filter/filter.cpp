// The paper's cross-bilateral filter with a 3D window (section 5), its no-shift variant
// (section 6), and their plain reference implementations.
//
// Fast path layout: for one output row and one tap offset (pass j, dy, dx) the inner loop runs
// over contiguous x with branch-free selects and an inline exp, so the compiler vectorises it;
// each pixel still sums its taps in the fixed order (j, dy, dx), so results do not depend on the
// tile size, the tile position or the thread count.
#include "filter/filter.h"

#include <algorithm>
#include <bit>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>

#include "core/error.h"
#include "core/fp_mode.h"
#include "core/simd.h"
#include "kernel_common.h"

namespace shiftstack::filter {

const char* mode_name(Mode m) {
  switch (m) {
    case Mode::Progressive:
      return "progressive";
    case Mode::Full:
      return "full";
    case Mode::NoShift:
      return "noshift";
    case Mode::Average:
      return "average";
  }
  return "?";
}

bool parse_mode(const std::string& s, Mode* out) {
  return detail::parse_named(s, {Mode::Progressive, Mode::Full, Mode::NoShift, Mode::Average},
                             mode_name, out);
}

const char* spatial_name(Spatial s) {
  return s == Spatial::Linear ? "linear" : "gauss";
}

bool parse_spatial(const std::string& s, Spatial* out) {
  return detail::parse_named(s, {Spatial::Linear, Spatial::Gauss}, spatial_name, out);
}

int default_radius(Weights w, Mode m) {
  return w == Weights::Adaptive && (m == Mode::Progressive || m == Mode::Full) ? kAdaptiveRadius
                                                                               : kPaperRadius;
}

void FilterParams::validate() const {
  auto positive = [](float v) { return std::isfinite(v) && v > 0.0f; };
  if (radius < 0 || radius > 64) throw Error("--radius", "must be in 0..64");
  if (!positive(kc)) throw Error("--kc", "must be finite and > 0");
  if (!positive(ka)) throw Error("--ka", "must be finite and > 0");
  if (!positive(zmax)) throw Error("--zmax", "must be finite and > 0");
  if (!positive(nmax)) throw Error("--nmax", "must be finite and > 0");
  if (!positive(ks)) throw Error("--ks", "must be finite and > 0");
  if (!(std::isfinite(sigma) && sigma >= 0.0f)) throw Error("--sigma", "must be finite and >= 0");
  if (!positive(exposure)) throw Error("--exposure", "must be finite and > 0");
  if (patch < 0 || patch > 8) throw Error("--patch", "must be in 0..8");
  if (!positive(k_colour)) throw Error("--k-colour", "must be finite and > 0");
  if (!positive(k_feature)) throw Error("--k-feature", "must be finite and > 0");
  if (!positive(tau)) throw Error("--tau", "must be finite and > 0");
  if (!(std::isfinite(k_var) && k_var >= 0.0f)) throw Error("--k-var", "must be finite and >= 0");
  if (!(std::isfinite(resample) && resample >= 0.0f && resample <= 4.0f))
    throw Error("--resample", "must be in 0..4 (0: off)");
  if (resample_order < 0 || resample_order > 2)
    throw Error("--resample-order", "must be 0, 1 or 2");
  if (!(std::isfinite(blend_gamma) && blend_gamma > 0.0f && blend_gamma <= 10.0f))
    throw Error("--blend-gamma", "must be in (0, 10]");
  if (!(std::isfinite(blend_slope) && blend_slope > 0.0f && blend_slope <= 100.0f))
    throw Error("--blend-slope", "must be in (0, 100]");
  if (!std::isfinite(agree_tol)) throw Error("--agree-tol", "must be finite (negative: off)");
  if (wide_radius < 0 || wide_radius > 64) throw Error("--wide-radius", "must be in 0..64");
  if (!positive(wide_noise)) throw Error("--wide-noise", "must be finite and > 0");
  if (!(std::isfinite(wide_k_var) && wide_k_var >= 0.0f))
    throw Error("--wide-k-var", "must be finite and >= 0");
  if (!(std::isfinite(select) && select >= 0.0f && select <= 1.0f))
    throw Error("--select", "must be in 0..1 (0: off)");
  if (!(std::isfinite(plane) && plane >= 0.0f && plane <= 1e6f))
    throw Error("--plane", "must be in 0..1e6 (0: off)");
  if (!(std::isfinite(coarse) && coarse >= 0.0f && coarse <= 1e6f))
    throw Error("--coarse", "must be in 0..1e6 (0: off)");
  if (coarse_levels < 0 || coarse_levels > kMaxCoarseLevels)
    throw Error("--coarse-levels",
                "must be in 0.." + std::to_string(kMaxCoarseLevels) + " (0: auto)");
  if (!(std::isfinite(restore_sigma) && restore_sigma >= 0.0f && restore_sigma <= 32.0f))
    throw Error("--restore-sigma", "must be in 0..32 (0: off)");
}

unsigned char srgb8_reference(float ldr) {
  const float v = to_ldr(ldr, 1.0f);
  const float s = v <= 0.0031308f ? 12.92f * v : 1.055f * std::pow(v, 1.0f / 2.4f) - 0.055f;
  return static_cast<unsigned char>(std::clamp(int(s * 255.0f + 0.5f), 0, 255));
}

namespace {

// srgb8 by table, the same bytes as srgb8_reference for every float: `lower[k]` is the smallest
// value in [0, 1] whose code is >= k (found by bisection over the float bit patterns, in which
// order the reference is monotonic), and `base[b]` the code of b / kBuckets. The sRGB curve rises
// at most 0.8 codes over a bucket, so one comparison with the next bound finishes it.
struct Srgb8Table {
  static constexpr int kBuckets = 4096;
  float lower[257];
  unsigned char base[kBuckets + 1];
  Srgb8Table() {
    const uint32_t one = std::bit_cast<uint32_t>(1.0f);
    lower[0] = 0.0f;
    for (int k = 1; k <= 255; ++k) {
      uint32_t lo = 0, hi = one;  // srgb8(bits lo) < k <= srgb8(bits hi)
      while (hi - lo > 1) {
        const uint32_t mid = lo + (hi - lo) / 2;
        (srgb8_reference(std::bit_cast<float>(mid)) >= k ? hi : lo) = mid;
      }
      lower[k] = std::bit_cast<float>(hi);
    }
    lower[256] = std::numeric_limits<float>::infinity();
    for (int b = 0; b <= kBuckets; ++b) base[b] = srgb8_reference(float(b) / float(kBuckets));
  }
};
const Srgb8Table kSrgb8;

}  // namespace

namespace {
inline unsigned char srgb8_of(float ldr) {
  const float v = to_ldr(ldr, 1.0f);  // [0, 1], NaN to 0
  const int k = kSrgb8.base[int(v * float(Srgb8Table::kBuckets))];
  return static_cast<unsigned char>(k + int(v >= kSrgb8.lower[k + 1]));
}
}  // namespace

unsigned char srgb8(float ldr) {
  return srgb8_of(ldr);
}

void srgb8_row(int n, const float* r, const float* g, const float* b, float exposure,
               unsigned char* rgb) {
  // to_ldr(v, exposure) is in [0, 1], where srgb8's own to_ldr(v, 1) leaves it as it is
  for (int x = 0; x < n; ++x) {
    rgb[3 * x] = srgb8_of(to_ldr(r[x], exposure));
    rgb[3 * x + 1] = srgb8_of(to_ldr(g[x], exposure));
    rgb[3 * x + 2] = srgb8_of(to_ldr(b[x], exposure));
  }
}

namespace {

using detail::clamp_arg;
using detail::exp_neg;
using detail::kMaxArg;

// The colour constants apply to colour differences after the exposure: each difference is scaled
// by e before it is squared, not its square by e^2 (which overflows float from e = 1.8e19 and
// underflows the squares of colours 1e-20 small), so the paper's weights are scale-free over
// float's range as the adaptive ones are (FilterJob.EveryModeIsScaleFreeInColour). At e = 1 the
// same bits as the square times 1 / kc.
struct Consts {
  float e, inv_kc, inv_ka, inv_nmax, inv_zmax, inv_ks;
  explicit Consts(const FilterParams& p)
      : e(p.exposure),
        inv_kc(1.0f / p.kc),
        inv_ka(1.0f / p.ka),
        inv_nmax(1.0f / p.nmax),
        inv_zmax(1.0f / p.zmax),
        inv_ks(1.0f / p.ks) {}
};

using detail::group_constant;
using detail::spatial_weight;

struct RowPtrs {
  const float *r, *g, *b, *ar, *ag, *ab, *nx, *ny, *nz, *z;
};

RowPtrs row_ptrs(const PassView& v, int y, int xoff) {
  auto get = [&](Channel c) -> const float* {
    return v.base[int(c)] ? v.row(c, y) + xoff : nullptr;
  };
  return {get(Channel::R),       get(Channel::G),       get(Channel::B),  get(Channel::AlbedoR),
          get(Channel::AlbedoG), get(Channel::AlbedoB), get(Channel::NX), get(Channel::NY),
          get(Channel::NZ),      get(Channel::Z)};
}

// Per-pixel shifts (Sobol) for one tap offset: the centre pass's shifts along the output row and
// the neighbour pass's along the neighbour row (already offset by dx), the offset itself, and
// 1 / (2 sigma^2).
struct ShiftRows {
  const float *cx = nullptr, *cy = nullptr, *qx = nullptr, *qy = nullptr;
  float dx = 0, dy = 0, inv_2s2 = 0;
};

// Accumulates one tap offset over x in [0, n): centre row c (indexed like the accumulators) and
// neighbour row q (already offset by dx). kS: 0 = one spatial weight wg for the whole offset
// (shifts constant per pass), 1 = per-pixel shifts with the linear term, 2 = with the Gaussian.
template <bool kA, bool kN, bool kZ, int kS>
[[gnu::always_inline]] inline void accumulate(int n, float wg, const ShiftRows& sr, const Consts& k,
                                              const RowPtrs& c, const RowPtrs& q,
                                              float* __restrict nr, float* __restrict ng,
                                              float* __restrict nb, float* __restrict den) {
  for (int x = 0; x < n; ++x) {  // [vectorised]
    float qr = q.r[x], qg = q.g[x], qb = q.b[x];
    const float s = qr + qg + qb;
    const bool ok = (s - s) == 0.0f;  // false for NaN and +-Inf
    qr = ok ? qr : 0.0f;
    qg = ok ? qg : 0.0f;
    qb = ok ? qb : 0.0f;
    // A non-finite centre colour cannot be compared: its colour term is dropped, and the sums
    // are taken relative to 0 instead of the centre colour.
    const float cs = c.r[x] + c.g[x] + c.b[x];
    const bool cok = (cs - cs) == 0.0f;
    const float cr = cok ? c.r[x] : 0.0f, cg = cok ? c.g[x] : 0.0f, cb = cok ? c.b[x] : 0.0f;
    const float dr = cr - qr, dg = cg - qg, db = cb - qb;
    const float er = dr * k.e, eg = dg * k.e, eb = db * k.e;
    const float dc = (er * er + eg * eg + eb * eb) * k.inv_kc;
    float arg = cok ? dc : 0.0f;
    if constexpr (kA) {
      const float ar = c.ar[x] - q.ar[x], ag = c.ag[x] - q.ag[x], ab = c.ab[x] - q.ab[x];
      arg = arg + (ar * ar + ag * ag + ab * ab) * k.inv_ka;
    }
    float ws = wg;
    if constexpr (kS != 0) {
      const float ex = sr.cx[x] - sr.qx[x] - sr.dx, ey = sr.cy[x] - sr.qy[x] - sr.dy;
      const float d2 = ex * ex + ey * ey;
      const float d = kS == 1 ? std::sqrt(d2) : d2;
      ws = exp_neg(clamp_arg(d * sr.inv_2s2));
    }
    // Weights under exp(-kMaxArg) are 0 (no denormal products); a factor, not a select, so
    // that it vectorises.
    float w = ws * exp_neg(clamp_arg(arg)) * (arg < kMaxArg ? 1.0f : 0.0f);
    if constexpr (kN) {
      const float ex = c.nx[x] - q.nx[x], ey = c.ny[x] - q.ny[x], ez = c.nz[x] - q.nz[x];
      const float t = 1.0f - std::sqrt(ex * ex + ey * ey + ez * ez) * k.inv_nmax;
      w = w * (t > 0.0f ? t : 0.0f);
    }
    if constexpr (kZ) {
      const float zp = c.z[x], zq = q.z[x];
      const float m = std::max(std::abs(zp), std::abs(zq));
      const float t = 1.0f - std::abs(zp - zq) / m * k.inv_zmax;
      w = w * (zp == zq ? 1.0f : (t > 0.0f ? t : 0.0f));
    }
    w = w * (ok ? 1.0f : 0.0f);  // w is finite: the bits of a select, without a branch
    // Sums of w * (centre - q): the result centre - sum / den is exactly the centre colour
    // wherever every tap has the centre's colour (what makes the constant-window path exact).
    nr[x] += w * dr;
    ng[x] += w * dg;
    nb[x] += w * db;
    den[x] += w;
  }
}

// One clone per instruction set (AVX-512, AVX2, baseline SSE2), picked at load time. The clones
// run the same IEEE operations in the same order (no FMA contraction), so they agree bit for bit.
// code = feature_code | 8 * kS.
#define SS_ACC_CASE(c)                                                                           \
  case c:                                                                                        \
    return accumulate<((c)&4) != 0, ((c)&2) != 0, ((c)&1) != 0, ((c) >> 3)>(n, wg, sr, k, cc, q, \
                                                                            nr, ng, nb, den)
SHIFTSTACK_CLONES void accumulate_any(int code, int n, float wg, const ShiftRows& sr,
                                      const Consts& k, const RowPtrs& cc, const RowPtrs& q,
                                      float* nr, float* ng, float* nb, float* den) {
  switch (code) {
    SS_ACC_CASE(0);
    SS_ACC_CASE(1);
    SS_ACC_CASE(2);
    SS_ACC_CASE(3);
    SS_ACC_CASE(4);
    SS_ACC_CASE(5);
    SS_ACC_CASE(6);
    SS_ACC_CASE(7);
    SS_ACC_CASE(8);
    SS_ACC_CASE(9);
    SS_ACC_CASE(10);
    SS_ACC_CASE(11);
    SS_ACC_CASE(12);
    SS_ACC_CASE(13);
    SS_ACC_CASE(14);
    SS_ACC_CASE(15);
    SS_ACC_CASE(16);
    SS_ACC_CASE(17);
    SS_ACC_CASE(18);
    SS_ACC_CASE(19);
    SS_ACC_CASE(20);
    SS_ACC_CASE(21);
    SS_ACC_CASE(22);
    SS_ACC_CASE(23);
    default:
      return;
  }
}
#undef SS_ACC_CASE

int feature_code(Features f) {
  return (f.albedo ? 4 : 0) | (f.normal ? 2 : 0) | (f.depth ? 1 : 0);
}

// Finalises centre - sum/den into the output row (the centre colour taken as 0 where it is not
// finite); where no tap had weight (centre not finite, or its features NaN) that is the centre
// colour itself, or 0.
void finish_row(int n, const float* nr, const float* ng, const float* nb, const float* den,
                const RowPtrs& c, float* o0, float* o1, float* o2) {
  for (int x = 0; x < n; ++x) {
    const float s = c.r[x] + c.g[x] + c.b[x];
    const bool ok = (s - s) == 0.0f;
    const float cr = ok ? c.r[x] : 0.0f, cg = ok ? c.g[x] : 0.0f, cb = ok ? c.b[x] : 0.0f;
    if (den[x] > 0.0f) {
      o0[x] = cr - nr[x] / den[x];
      o1[x] = cg - ng[x] / den[x];
      o2[x] = cb - nb[x] / den[x];
    } else {
      o0[x] = cr;
      o1[x] = cg;
      o2[x] = cb;
    }
  }
}

bool finite3(float a, float b, float c) {
  const float s = a + b + c;
  return (s - s) == 0.0f;
}

}  // namespace

// ---- shifted 3D-window filter ------------------------------------------------------------------

TileWork filter_tile(const FilterParams& p, const std::vector<PassView>& passes, int target,
                     Features f, const Region& image, const TileOut& out) {
  const int R = p.radius, K = int(passes.size()), D = 2 * R + 1;
  const Consts k(p);
  const Region o = out.region;
  const int n = o.width();
  TileWork work;
  if (n <= 0 || o.height() <= 0) return work;
  const ScopedFpMode ieee(ScopedFpMode::Ieee);
  const PassView& ci = passes[target];
  // Leave out what cannot change the result (exactly, so tiling never shows): a feature term
  // whose channels have one value over the whole window weighs every tap by exactly 1, and where
  // the colour has one finite value every output is that value (the sums are relative to it).
  const Region win = o.expand(R).intersect(image);
  const bool sc = p.shortcuts;
  if (sc && f.albedo && group_constant(passes, win, ChannelGroup::Albedo)) f.albedo = false;
  if (sc && f.normal && group_constant(passes, win, ChannelGroup::Normal)) f.normal = false;
  if (sc && f.depth && group_constant(passes, win, ChannelGroup::Depth)) f.depth = false;
  work.terms = f;
  if (sc && group_constant(passes, win, ChannelGroup::Color, true)) {
    copy_colour(ci, out);
    work.constant_colour = true;
    return work;
  }
  // Constant shifts: spatial weights per (pass, dy, dx), they depend only on the offset and the
  // two shifts. Per-pixel shifts: every pass's shifts over the tile's window, derived from the
  // pass's seed and index once per tile (a 1/(2r+1)^2 fraction of the taps' work).
  const detail::ShiftPlanes planes(passes, win);
  const bool per_pixel = planes.per_pixel;
  std::vector<float> wg(size_t(K) * D * D, 1.0f);
  if (!per_pixel) {
    for (int j = 0; j < K; ++j)
      for (int dy = -R; dy <= R; ++dy)
        for (int dx = -R; dx <= R; ++dx) {
          const double ex = double(ci.shift.constant.x) - double(passes[j].shift.constant.x) - dx;
          const double ey = double(ci.shift.constant.y) - double(passes[j].shift.constant.y) - dy;
          wg[(size_t(j) * D + (dy + R)) * D + (dx + R)] = float(spatial_weight(p, ex, ey));
        }
  }
  const double sg = p.sigma_value();
  ShiftRows sr;
  sr.inv_2s2 = float(1.0 / (2.0 * sg * sg));
  std::vector<float> acc(size_t(4) * n);
  float *nr = acc.data(), *ng = nr + n, *nb = ng + n, *den = nb + n;
  const int fcode = feature_code(f) | (per_pixel ? (p.spatial == Spatial::Linear ? 8 : 16) : 0);
  for (int y = o.y0; y < o.y1; ++y) {
    std::fill(acc.begin(), acc.end(), 0.0f);
    const RowPtrs c = row_ptrs(ci, y, o.x0 - ci.x_origin);
    for (int j = 0; j < K; ++j) {
      const PassView& v = passes[j];
      for (int dy = -R; dy <= R; ++dy) {
        const int yq = y + dy;
        if (yq < image.y0 || yq >= image.y1) continue;
        for (int dx = -R; dx <= R; ++dx) {
          // x range of output pixels whose neighbour x + dx lies inside the image
          const int xa = std::max(o.x0, image.x0 - dx), xb = std::min(o.x1, image.x1 - dx);
          if (xa >= xb) continue;
          const int a = xa - o.x0;
          RowPtrs q = row_ptrs(v, yq, xa + dx - v.x_origin);
          RowPtrs cc = row_ptrs(ci, y, xa - ci.x_origin);
          if (per_pixel) {
            sr.cx = planes.x(target, xa, y);
            sr.cy = planes.y(target, xa, y);
            sr.qx = planes.x(j, xa + dx, yq);
            sr.qy = planes.y(j, xa + dx, yq);
            sr.dx = float(dx);
            sr.dy = float(dy);
          }
          accumulate_any(fcode, xb - xa, wg[(size_t(j) * D + (dy + R)) * D + (dx + R)], sr, k, cc,
                         q, nr + a, ng + a, nb + a, den + a);
        }
      }
    }
    finish_row(n, nr, ng, nb, den, c, out.row(0, y), out.row(1, y), out.row(2, y));
  }
  return work;
}

void filter_tile_reference(const FilterParams& p, const std::vector<PassView>& passes, int target,
                           Features f, const Region& image, const TileOut& out) {
  const int R = p.radius;
  const PassView& ci = passes[target];
  const double E = p.exposure;
  for (int y = out.region.y0; y < out.region.y1; ++y)
    for (int x = out.region.x0; x < out.region.x1; ++x) {
      double num[3] = {0, 0, 0}, den = 0;
      auto C = [&](const PassView& v, Channel ch, int xx, int yy) {
        return double(v.at(ch, xx, yy));
      };
      const double pc[3] = {C(ci, Channel::R, x, y), C(ci, Channel::G, x, y),
                            C(ci, Channel::B, x, y)};
      for (size_t j = 0; j < passes.size(); ++j) {
        const PassView& v = passes[j];
        for (int dy = -R; dy <= R; ++dy)
          for (int dx = -R; dx <= R; ++dx) {
            const int qx = x + dx, qy = y + dy;
            if (!image.contains(qx, qy)) continue;
            const double qc[3] = {C(v, Channel::R, qx, qy), C(v, Channel::G, qx, qy),
                                  C(v, Channel::B, qx, qy)};
            if (!std::isfinite(qc[0] + qc[1] + qc[2])) continue;  // a non-finite sample is missing
            const Shift sp = ci.shift.at(x, y), sq = v.shift.at(qx, qy);
            const double ex = double(sp.x) - sq.x - dx;
            const double ey = double(sp.y) - sq.y - dy;
            double w = spatial_weight(p, ex, ey);
            double dc = 0;
            for (int c = 0; c < 3; ++c) dc += (E * pc[c] - E * qc[c]) * (E * pc[c] - E * qc[c]);
            double arg = std::isfinite(pc[0] + pc[1] + pc[2]) ? dc / p.kc : 0.0;
            if (f.albedo) {
              double da = 0;
              for (int c = 0; c < 3; ++c) {
                const Channel ch = channel_at(int(Channel::AlbedoR) + c);
                const double d = C(ci, ch, x, y) - C(v, ch, qx, qy);
                da += d * d;
              }
              arg += da / p.ka;
            }
            w *= std::exp(-(arg < 87.0 ? arg : 87.0));  // NaN features give the floor weight too
            if (f.normal) {
              double dn = 0;
              for (int c = 0; c < 3; ++c) {
                const Channel ch = channel_at(int(Channel::NX) + c);
                const double d = C(ci, ch, x, y) - C(v, ch, qx, qy);
                dn += d * d;
              }
              const double t = 1.0 - std::sqrt(dn) / p.nmax;
              w *= std::isnan(t) ? 0.0 : std::max(0.0, t);
            }
            if (f.depth) {
              const double zp = C(ci, Channel::Z, x, y), zq = C(v, Channel::Z, qx, qy);
              double wz;
              if (zp == zq)
                wz = 1.0;  // equal, both 0 or both +inf (sky matches only sky)
              else if (std::isinf(zp) || std::isinf(zq) || std::isnan(zp) || std::isnan(zq))
                wz = 0.0;
              else
                wz = std::max(
                    0.0, 1.0 - std::abs(zp - zq) / std::max(std::abs(zp), std::abs(zq)) / p.zmax);
              w *= wz;
            }
            for (int c = 0; c < 3; ++c) num[c] += w * qc[c];
            den += w;
          }
      }
      for (int c = 0; c < 3; ++c) {
        double v = den > 0 ? num[c] / den : (std::isfinite(pc[0] + pc[1] + pc[2]) ? pc[c] : 0.0);
        out.row(c, y)[x - out.region.x0] = float(v);
      }
    }
}

// ---- no-shift variant --------------------------------------------------------------------------

namespace {

// Per-pixel statistics over the passes, for the window around a tile.
struct Stats {
  Region win;
  int w = 0;
  std::vector<float> c[3], a[3], n[3], z, spread2, valid;
  void reset(Region r) {
    win = r;
    w = r.width();
    const size_t sz = size_t(r.area());
    for (int i = 0; i < 3; ++i) {
      c[i].assign(sz, 0.f);
      a[i].assign(sz, 0.f);
      n[i].assign(sz, 0.f);
    }
    z.assign(sz, 0.f);
    spread2.assign(sz, 0.f);
    valid.assign(sz, 0.f);
  }
  size_t idx(int x, int y) const { return size_t(y - win.y0) * w + size_t(x - win.x0); }
};

// spread2: the square of the largest spread after the exposure e (scaled before it is squared).
void compute_stats(const std::vector<PassView>& passes, Features f, float e, Stats& s) {
  const int K = int(passes.size());
  for (int y = s.win.y0; y < s.win.y1; ++y)
    for (int x = s.win.x0; x < s.win.x1; ++x) {
      const size_t i = s.idx(x, y);
      float sum[3] = {0, 0, 0}, lo[3] = {INFINITY, INFINITY, INFINITY},
            hi[3] = {-INFINITY, -INFINITY, -INFINITY};
      float as[3] = {0, 0, 0}, ns[3] = {0, 0, 0}, zs = 0;
      int cnt = 0;
      for (int j = 0; j < K; ++j) {
        const PassView& v = passes[j];
        const float r = v.at(Channel::R, x, y), g = v.at(Channel::G, x, y),
                    b = v.at(Channel::B, x, y);
        if (f.albedo)
          for (int c = 0; c < 3; ++c) as[c] += v.at(channel_at(int(Channel::AlbedoR) + c), x, y);
        if (f.normal)
          for (int c = 0; c < 3; ++c) ns[c] += v.at(channel_at(int(Channel::NX) + c), x, y);
        if (f.depth) zs += v.at(Channel::Z, x, y);
        if (!finite3(r, g, b)) continue;
        const float col[3] = {r, g, b};
        for (int c = 0; c < 3; ++c) {
          sum[c] += col[c];
          lo[c] = std::min(lo[c], col[c]);
          hi[c] = std::max(hi[c], col[c]);
        }
        ++cnt;
      }
      float sp = 0;
      for (int c = 0; c < 3; ++c) {
        s.c[c][i] = cnt ? sum[c] / float(cnt) : 0.0f;
        s.a[c][i] = as[c] / float(K);
        s.n[c][i] = ns[c] / float(K);
        if (cnt) sp = std::max(sp, hi[c] - lo[c]);
      }
      s.z[i] = zs / float(K);
      sp = sp * e;
      s.spread2[i] = sp * sp;
      s.valid[i] = cnt ? 1.0f : 0.0f;
    }
}

}  // namespace

void noshift_tile(const FilterParams& p, const std::vector<PassView>& passes, Features f,
                  const Region& image, const TileOut& out) {
  const int R = p.radius, D = 2 * R + 1;
  const Consts k(p);
  const Region o = out.region;
  if (o.empty()) return;
  const ScopedFpMode ieee(ScopedFpMode::Ieee);
  Stats s;
  s.reset(o.expand(R).intersect(image));
  compute_stats(passes, f, k.e, s);
  std::vector<float> wg(size_t(D) * D);
  for (int dy = -R; dy <= R; ++dy)
    for (int dx = -R; dx <= R; ++dx) wg[(dy + R) * D + dx + R] = float(spatial_weight(p, dx, dy));
  for (int y = o.y0; y < o.y1; ++y)
    for (int x = o.x0; x < o.x1; ++x) {
      const size_t ip = s.idx(x, y);
      float num[3] = {0, 0, 0}, den = 0;
      for (int dy = -R; dy <= R; ++dy) {
        const int qy = y + dy;
        if (qy < image.y0 || qy >= image.y1) continue;
        for (int dx = -R; dx <= R; ++dx) {
          const int qx = x + dx;
          if (qx < image.x0 || qx >= image.x1) continue;
          const size_t iq = s.idx(qx, qy);
          if (s.valid[iq] == 0.0f) continue;
          float dc = 0;
          for (int c = 0; c < 3; ++c) {
            const float d = (s.c[c][ip] - s.c[c][iq]) * k.e;
            dc += d * d;
          }
          float arg = dc * k.inv_kc + s.spread2[iq] * k.inv_ks;
          if (f.albedo) {
            float da = 0;
            for (int c = 0; c < 3; ++c) da += (s.a[c][ip] - s.a[c][iq]) * (s.a[c][ip] - s.a[c][iq]);
            arg = arg + da * k.inv_ka;
          }
          float w = wg[(dy + R) * D + dx + R] * exp_neg(clamp_arg(arg));
          if (f.normal) {
            float dn = 0;
            for (int c = 0; c < 3; ++c) dn += (s.n[c][ip] - s.n[c][iq]) * (s.n[c][ip] - s.n[c][iq]);
            const float t = 1.0f - std::sqrt(dn) * k.inv_nmax;
            w = w * (t > 0.0f ? t : 0.0f);
          }
          if (f.depth) {
            const float zp = s.z[ip], zq = s.z[iq];
            const float m = std::max(std::abs(zp), std::abs(zq));
            const float t = 1.0f - std::abs(zp - zq) / m * k.inv_zmax;
            w = w * (zp == zq ? 1.0f : (t > 0.0f ? t : 0.0f));
          }
          // Summed after the exposure: where every weight is at the floor (a firefly, its spread
          // on the centre tap too), the products of the floor with colours 1e-20 small would
          // underflow to 0 (the output black), where after the exposure they do not.
          for (int c = 0; c < 3; ++c) num[c] += w * (s.c[c][iq] * k.e);
          den += w;
        }
      }
      for (int c = 0; c < 3; ++c)
        out.row(c, y)[x - o.x0] = den > 0.0f ? num[c] / den / k.e : s.c[c][ip];
    }
}

void noshift_tile_reference(const FilterParams& p, const std::vector<PassView>& passes, Features f,
                            const Region& image, const TileOut& out) {
  const int R = p.radius;
  const double E = p.exposure;
  const int K = int(passes.size());
  struct Px {
    double c[3] = {0, 0, 0}, a[3] = {0, 0, 0}, n[3] = {0, 0, 0}, z = 0, spread = 0;
    bool valid = false;
  };
  auto stats = [&](int x, int y) {
    Px s;
    int cnt = 0;
    double lo[3] = {INFINITY, INFINITY, INFINITY}, hi[3] = {-INFINITY, -INFINITY, -INFINITY};
    for (int j = 0; j < K; ++j) {
      const PassView& v = passes[j];
      const double col[3] = {v.at(Channel::R, x, y), v.at(Channel::G, x, y),
                             v.at(Channel::B, x, y)};
      for (int c = 0; c < 3; ++c) {
        if (f.albedo) s.a[c] += v.at(channel_at(int(Channel::AlbedoR) + c), x, y) / double(K);
        if (f.normal) s.n[c] += v.at(channel_at(int(Channel::NX) + c), x, y) / double(K);
      }
      if (f.depth) s.z += v.at(Channel::Z, x, y) / double(K);
      if (!std::isfinite(col[0] + col[1] + col[2])) continue;
      ++cnt;
      for (int c = 0; c < 3; ++c) {
        s.c[c] += col[c];
        lo[c] = std::min(lo[c], col[c]);
        hi[c] = std::max(hi[c], col[c]);
      }
    }
    for (int c = 0; c < 3; ++c) {
      if (cnt) s.c[c] /= cnt;
      if (cnt) s.spread = std::max(s.spread, hi[c] - lo[c]);
    }
    s.valid = cnt > 0;
    return s;
  };
  for (int y = out.region.y0; y < out.region.y1; ++y)
    for (int x = out.region.x0; x < out.region.x1; ++x) {
      const Px sp = stats(x, y);
      double num[3] = {0, 0, 0}, den = 0;
      for (int dy = -R; dy <= R; ++dy)
        for (int dx = -R; dx <= R; ++dx) {
          if (!image.contains(x + dx, y + dy)) continue;
          const Px sq = stats(x + dx, y + dy);
          if (!sq.valid) continue;
          double dc = 0, da = 0, dn = 0;
          for (int c = 0; c < 3; ++c) {
            dc += E * E * (sp.c[c] - sq.c[c]) * (sp.c[c] - sq.c[c]);
            da += (sp.a[c] - sq.a[c]) * (sp.a[c] - sq.a[c]);
            dn += (sp.n[c] - sq.n[c]) * (sp.n[c] - sq.n[c]);
          }
          double arg = dc / p.kc + E * E * sq.spread * sq.spread / p.ks;
          if (f.albedo) arg += da / p.ka;
          double w = spatial_weight(p, dx, dy) * std::exp(-std::min(arg, 87.0));
          if (f.normal) w *= std::max(0.0, 1.0 - std::sqrt(dn) / p.nmax);
          if (f.depth) {
            double wz;
            if (sp.z == sq.z)
              wz = 1.0;
            else if (!std::isfinite(sp.z) || !std::isfinite(sq.z))
              wz = 0.0;
            else
              wz = std::max(0.0, 1.0 - std::abs(sp.z - sq.z) /
                                           std::max(std::abs(sp.z), std::abs(sq.z)) / p.zmax);
            w *= wz;
          }
          for (int c = 0; c < 3; ++c) num[c] += w * sq.c[c];
          den += w;
        }
      for (int c = 0; c < 3; ++c)
        out.row(c, y)[x - out.region.x0] = float(den > 0 ? num[c] / den : sp.c[c]);
    }
}

bool window_agrees(const std::vector<PassView>& passes, const Region& window, float tol) {
  if (!(tol >= 0.0f) || passes.empty() || window.empty()) return false;
  for (Channel ch : {Channel::R, Channel::G, Channel::B}) {
    float lo = INFINITY, hi = -INFINITY;
    for (const PassView& v : passes)
      for (int y = window.y0; y < window.y1; ++y) {
        const float* row = v.row(ch, y) - v.x_origin;
        for (int x = window.x0; x < window.x1; ++x) {
          const float c = row[x];
          if (!std::isfinite(c)) return false;
          lo = std::min(lo, c);
          hi = std::max(hi, c);
        }
      }
    const float scale = std::max(1.0f, std::max(std::abs(lo), std::abs(hi)));
    if (hi - lo > tol * scale) return false;
  }
  return true;
}

void copy_colour(const PassView& pass, const TileOut& out) {
  for (int c = 0; c < 3; ++c)
    for (int y = out.region.y0; y < out.region.y1; ++y) {
      const float* src = pass.row(channel_at(c), y) + (out.region.x0 - pass.x_origin);
      std::copy(src, src + out.region.width(), out.row(c, y));
    }
}

namespace {
// average_tile's rows: each pass's finite colour samples (finite3) summed and counted, as 0/1
// selects (the sums start at +0 and so never become -0: adding +0 leaves them as skipping does),
// then the means (detail::ratio_row), 0 where there is none. Same bits as the per-pixel loop, and
// they vectorise.
SHIFTSTACK_CLONES void average_add_row(int n, const float* __restrict r, const float* __restrict g,
                                       const float* __restrict b, float* __restrict s0,
                                       float* __restrict s1, float* __restrict s2,
                                       float* __restrict cnt) {
  for (int x = 0; x < n; ++x) {  // [vectorised]
    const float t = r[x] + g[x] + b[x];
    const bool ok = (t - t) == 0.0f;
    s0[x] += ok ? r[x] : 0.0f;
    s1[x] += ok ? g[x] : 0.0f;
    s2[x] += ok ? b[x] : 0.0f;
    cnt[x] += ok ? 1.0f : 0.0f;
  }
}
}  // namespace

void average_tile(const std::vector<PassView>& passes, const TileOut& out) {
  const Region& o = out.region;
  const int n = o.width();
  if (o.empty()) return;
  std::vector<float> acc(4 * size_t(n));
  float* sum[3] = {acc.data(), acc.data() + n, acc.data() + 2 * size_t(n)};
  float* cnt = acc.data() + 3 * size_t(n);
  for (int y = o.y0; y < o.y1; ++y) {
    std::fill(acc.begin(), acc.end(), 0.0f);
    for (const PassView& v : passes) {
      const int off = o.x0 - v.x_origin;
      average_add_row(n, v.row(Channel::R, y) + off, v.row(Channel::G, y) + off,
                      v.row(Channel::B, y) + off, sum[0], sum[1], sum[2], cnt);
    }
    for (int c = 0; c < 3; ++c) detail::ratio_row(n, sum[c], cnt, 0.0f, out.row(c, y));
  }
}

}  // namespace shiftstack::filter
