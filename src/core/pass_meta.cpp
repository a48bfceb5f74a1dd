#include "core/pass_meta.h"

#include <algorithm>
#include <cstdio>
#include <cstdlib>
#include <vector>

#include "core/simd.h"

namespace shiftstack {

const char* shift_scheme_name(ShiftScheme s) {
  switch (s) {
    case ShiftScheme::Hammersley:
      return "hammersley";
    case ShiftScheme::HammersleyCentred:
      return "hammersley-centred";
    case ShiftScheme::None:
      return "none";
    case ShiftScheme::Sobol:
      return "sobol";
    case ShiftScheme::Strata:
      return "strata";
  }
  return "?";
}

bool parse_shift_scheme(const std::string& s, ShiftScheme* out) {
  if (s == "hammersley") {
    *out = ShiftScheme::Hammersley;
    return true;
  }
  if (s == "hammersley-centred") {
    *out = ShiftScheme::HammersleyCentred;
    return true;
  }
  if (s == "none") {
    *out = ShiftScheme::None;
    return true;
  }
  if (s == "sobol") {
    *out = ShiftScheme::Sobol;
    return true;
  }
  if (s == "strata") {
    *out = ShiftScheme::Strata;
    return true;
  }
  return false;
}

namespace {
uint32_t reverse_bits(uint32_t i) {
  i = (i << 16) | (i >> 16);
  i = ((i & 0x00ff00ffu) << 8) | ((i & 0xff00ff00u) >> 8);
  i = ((i & 0x0f0f0f0fu) << 4) | ((i & 0xf0f0f0f0u) >> 4);
  i = ((i & 0x33333333u) << 2) | ((i & 0xccccccccu) >> 2);
  i = ((i & 0x55555555u) << 1) | ((i & 0xaaaaaaaau) >> 1);
  return i;
}
}  // namespace

double radical_inverse_base2(uint32_t i) {
  return double(reverse_bits(i)) * (1.0 / 4294967296.0);
}

uint32_t sobol_dim0(uint32_t i) {
  return reverse_bits(i);
}

uint32_t sobol_dim1(uint32_t i) {
  // Generator columns of the Pascal matrix mod 2: c_0 = 1 << 31, c_{k+1} = c_k ^ (c_k >> 1).
  uint32_t r = 0;
  for (uint32_t c = 1u << 31; i; i >>= 1, c ^= c >> 1)
    if (i & 1u) r ^= c;
  return r;
}

namespace {

inline uint32_t reverse32(uint32_t i) {
  i = (i << 16) | (i >> 16);
  i = ((i & 0x00ff00ffu) << 8) | ((i & 0xff00ff00u) >> 8);
  i = ((i & 0x0f0f0f0fu) << 4) | ((i & 0xf0f0f0f0u) >> 4);
  i = ((i & 0x33333333u) << 2) | ((i & 0xccccccccu) >> 2);
  return ((i & 0x55555555u) << 1) | ((i & 0xaaaaaaaau) >> 1);
}

// In bit-reversed order a nested scramble must let each bit depend on lower bits only: adding a
// seed and xoring with products by even constants do exactly that (Laine and Karras 2011, with
// Burley's 2020 constants).
inline uint32_t lk_permute(uint32_t x, uint32_t seed) {
  x += seed;
  x ^= x * 0x6c50b47cu;
  x ^= x * 0xb82f1e52u;
  x ^= x * 0xc7afe638u;
  x ^= x * 0x8d22f6e6u;
  return x;
}

inline uint32_t hash32(uint32_t x) {  // a 32-bit integer finaliser (two multiply-xorshift rounds)
  x ^= x >> 16;
  x *= 0x7feb352du;
  x ^= x >> 15;
  x *= 0x846ca68bu;
  x ^= x >> 16;
  return x;
}

// What depends only on the run's seed, the row and the pass: the pixel part is one hash more.
struct SobolRow {
  uint32_t row_key;  // from seed and y
  uint32_t r0, r1;   // the pass's unscrambled point, bit-reversed (the scramble's domain)
  SobolRow(uint64_t seed, int y, int j)
      : row_key(hash32(uint32_t(seed) ^
                       hash32(uint32_t(seed >> 32) ^ hash32(uint32_t(y) + 0x5b0b5b0bu)))),
        r0(uint32_t(j)),  // reverse(sobol_dim0(j)) = j
        r1(reverse32(sobol_dim1(uint32_t(j)))) {}
  // The shift of pixel x: the point truncated to 24 bits, so u / 2^32 - 1/2 is exact in a float
  // (rounding could carry a point across a stratum's edge; truncation never does) and < 1/2.
  inline void at(int x, float* sx, float* sy) const {
    const uint32_t s0 = hash32(row_key ^ uint32_t(x)), s1 = hash32(s0 ^ 0x9e3779b9u);
    const uint32_t u = reverse32(lk_permute(r0, s0)), v = reverse32(lk_permute(r1, s1));
    constexpr float k = 1.0f / 4294967296.0f;
    *sx = float(int32_t((u & 0xffffff00u) ^ 0x80000000u)) * k;
    *sy = float(int32_t((v & 0xffffff00u) ^ 0x80000000u)) * k;
  }
};

}  // namespace

uint32_t owen_scramble(uint32_t v, uint32_t seed) {
  return reverse32(lk_permute(reverse32(v), seed));
}

Shift sobol_shift(uint64_t seed, int x, int y, int j) {
  Shift s;
  SobolRow(seed, y, j).at(x, &s.x, &s.y);
  return s;
}

SHIFTSTACK_CLONES void sobol_shift_row(uint64_t seed, int y, int j, int x0, int n, float* sx,
                                       float* sy) {
  const SobolRow row(seed, y, j);
  for (int i = 0; i < n; ++i) row.at(x0 + i, sx + i, sy + i);
}

std::string PassShift::str() const {
  char buf[96];
  if (per_pixel)
    std::snprintf(buf, sizeof buf, "sobol(seed %llu, point %d)",
                  static_cast<unsigned long long>(seed), index);
  else if (cell >= 0)
    std::snprintf(buf, sizeof buf, "%.9g,%.9g cell %d", constant.x, constant.y, cell);
  else
    std::snprintf(buf, sizeof buf, "%.9g,%.9g", constant.x, constant.y);
  return buf;
}

Shift hammersley_shift(int j, int n) {
  return {float((j + 0.5) / n - 0.5), float(radical_inverse_base2(uint32_t(j)) - 0.5)};
}

Shift hammersley_centred_shift(int j, int n) {
  // The mean and the largest of radinv2(0 .. n - 1), summed in one order: the same for every j.
  double mean = 0, top = 0;
  for (int k = 0; k < n; ++k) {
    const double v = radical_inverse_base2(uint32_t(k));
    mean += v;
    top = std::max(top, v);
  }
  mean /= n;
  // Where the mean would move the largest point to 1/2 or beyond (n not a power of 2), as near
  // it as the square allows.
  const double c = std::max(mean, top - 0.5 + 0x1p-20);
  return {float((j + 0.5) / n - 0.5), float(radical_inverse_base2(uint32_t(j)) - c)};
}

int strata_cells(int n) {
  return std::max(1, n / 2);
}

int strata_cell(int j, int n) {
  const int cells = strata_cells(n);
  if (cells == 1) return 0;                 // n <= 3: one cell, the whole pixel
  if (n % 2 == 1 && j == n - 1) return -1;  // n odd: the last pass takes the whole pixel
  return j % cells;
}

StrataGrid strata_grid(int cells) {
  StrataGrid g;
  if (cells <= 1) return g;
  g.nx = cells;
  for (int d = 1; d <= cells; ++d)
    if (cells % d == 0 && int64_t(d) * d >= cells) {
      g.nx = d;
      break;
    }
  g.ny = cells / g.nx;
  return g;
}

Shift strata_footprint(int j, int n) {
  if (strata_cell(j, n) < 0) return {1.0f, 1.0f};
  const StrataGrid g = strata_grid(strata_cells(n));
  return {float(1.0 / g.nx), float(1.0 / g.ny)};
}

namespace {
int log2_exact(int v) {  // k where v == 2^k, else -1
  if (v <= 0 || (v & (v - 1))) return -1;
  return __builtin_ctz(unsigned(v));
}
}  // namespace

Shift strata_shift(int j, int n) {
  const int cells = strata_cells(n), c = strata_cell(j, n);
  if (cells <= 1 || c < 0 || c >= cells) return Shift{};
  const StrataGrid g = strata_grid(cells);
  int cx = 0, cy = 0;
  if (g.powers_of_2()) {
    const int bx = log2_exact(g.nx), by = log2_exact(g.ny);
    cx = bx ? int(sobol_dim0(uint32_t(c)) >> (32 - bx)) : 0;
    cy = by ? int(sobol_dim1(uint32_t(c)) >> (32 - by)) : 0;
  } else {
    // The c-th distinct cell that the sequence's points fall in (for sides that are powers of 2
    // that is the cell of point c, above), so that the first cells spread over the pixel as the
    // sequence's first points do; column by column, the order before, put them all in the left
    // columns. Every cell is reached within the first 4 nx' ny' points (nx', ny' the sides rounded
    // up to powers of 2): those put one point in each box of 1 / (2 nx') by 1 / (2 ny'), and each
    // cell holds such a box.
    // (The order of the last grid asked for is kept per thread: every pass of a run asks.)
    thread_local int order_of = 0;
    thread_local std::vector<int> order;  // cell k at y * nx + x = order[k]
    if (order_of != cells) {
      order.clear();
      std::vector<char> taken(size_t(cells), 0);
      for (uint32_t i = 0; int(order.size()) < cells; ++i) {
        const int x = int((uint64_t(sobol_dim0(i)) * uint64_t(g.nx)) >> 32),
                  y = int((uint64_t(sobol_dim1(i)) * uint64_t(g.ny)) >> 32);
        char& t = taken[size_t(y) * size_t(g.nx) + size_t(x)];
        if (!t) order.push_back(y * g.nx + x);
        t = 1;
      }
      order_of = cells;
    }
    cx = order[size_t(c)] % g.nx;
    cy = order[size_t(c)] / g.nx;
  }
  return {float((cx + 0.5) / g.nx - 0.5), float((cy + 0.5) / g.ny - 0.5)};
}

PassShift pass_shift(ShiftScheme scheme, int j, int n, uint64_t seed) {
  switch (scheme) {
    case ShiftScheme::Strata: {
      PassShift p(strata_shift(j, n));
      p.footprint = strata_footprint(j, n);
      p.cell = strata_cell(j, n);
      return p;
    }
    case ShiftScheme::Hammersley:
      return hammersley_shift(j, n);
    case ShiftScheme::HammersleyCentred:
      return hammersley_centred_shift(j, n);
    case ShiftScheme::Sobol:
      return PassShift::sobol(seed, j);
    case ShiftScheme::None:
      break;
  }
  return Shift{};
}

uint64_t fnv1a64(const void* data, size_t n, uint64_t h) {
  auto* p = static_cast<const unsigned char*>(data);
  for (size_t i = 0; i < n; ++i) {
    h ^= p[i];
    h *= 1099511628211ull;
  }
  return h;
}

std::string hex64(uint64_t v) {
  char buf[17];
  std::snprintf(buf, sizeof buf, "%016llx", static_cast<unsigned long long>(v));
  return buf;
}

}  // namespace shiftstack
