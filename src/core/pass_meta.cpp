#include "core/pass_meta.h"

#include <cstdio>

namespace shiftstack {

const char* shift_scheme_name(ShiftScheme s) {
  switch (s) {
    case ShiftScheme::Hammersley:
      return "hammersley";
    case ShiftScheme::None:
      return "none";
    case ShiftScheme::Sobol:
      return "sobol";
  }
  return "?";
}

bool parse_shift_scheme(const std::string& s, ShiftScheme* out) {
  if (s == "hammersley") {
    *out = ShiftScheme::Hammersley;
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
uint64_t mix64(uint64_t z) {  // splitmix64 finaliser
  z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
  z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
  return z ^ (z >> 31);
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

uint32_t owen_scramble(uint32_t v, uint32_t seed) {
  // In bit-reversed order a nested scramble must let each bit depend on lower bits only: adding
  // a seed and xoring with multiples by even constants do exactly that (Laine and Karras 2011,
  // with Burley's 2020 constants).
  uint32_t x = reverse_bits(v);
  x += seed;
  x ^= x * 0x6c50b47cu;
  x ^= x * 0xb82f1e52u;
  x ^= x * 0xc7afe638u;
  x ^= x * 0x8d22f6e6u;
  return reverse_bits(x);
}

Shift sobol_shift(uint64_t seed, int x, int y, int j) {
  const uint64_t h =
      mix64(mix64(seed ^ 0x5b0b5b0bull) ^ (uint64_t(uint32_t(y)) << 32 | uint32_t(x)));
  const uint32_t s0 = uint32_t(h), s1 = uint32_t(h >> 32);
  const uint32_t u = owen_scramble(sobol_dim0(uint32_t(j)), s0);
  const uint32_t v = owen_scramble(sobol_dim1(uint32_t(j)), s1);
  constexpr double k = 1.0 / 4294967296.0;
  return {float(double(u) * k - 0.5), float(double(v) * k - 0.5)};
}

std::string PassShift::str() const {
  char buf[96];
  if (per_pixel)
    std::snprintf(buf, sizeof buf, "sobol(seed %llu, point %d)",
                  static_cast<unsigned long long>(seed), index);
  else
    std::snprintf(buf, sizeof buf, "%.9g,%.9g", constant.x, constant.y);
  return buf;
}

Shift hammersley_shift(int j, int n) {
  return {float((j + 0.5) / n - 0.5), float(radical_inverse_base2(uint32_t(j)) - 0.5)};
}

PassShift pass_shift(ShiftScheme scheme, int j, int n, uint64_t seed) {
  switch (scheme) {
    case ShiftScheme::Hammersley:
      return hammersley_shift(j, n);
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
