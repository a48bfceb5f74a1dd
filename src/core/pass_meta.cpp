#include "core/pass_meta.h"

#include <cstdio>

namespace shiftstack {

const char* shift_scheme_name(ShiftScheme s) {
  switch (s) {
    case ShiftScheme::Hammersley:
      return "hammersley";
    case ShiftScheme::None:
      return "none";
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
  return false;
}

double radical_inverse_base2(uint32_t i) {
  i = (i << 16) | (i >> 16);
  i = ((i & 0x00ff00ffu) << 8) | ((i & 0xff00ff00u) >> 8);
  i = ((i & 0x0f0f0f0fu) << 4) | ((i & 0xf0f0f0f0u) >> 4);
  i = ((i & 0x33333333u) << 2) | ((i & 0xccccccccu) >> 2);
  i = ((i & 0x55555555u) << 1) | ((i & 0xaaaaaaaau) >> 1);
  return double(i) * (1.0 / 4294967296.0);
}

Shift hammersley_shift(int j, int n) {
  return {float((j + 0.5) / n - 0.5), float(radical_inverse_base2(uint32_t(j)) - 0.5)};
}

Shift pass_shift(ShiftScheme scheme, int j, int n) {
  return scheme == ShiftScheme::Hammersley ? hammersley_shift(j, n) : Shift{};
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
