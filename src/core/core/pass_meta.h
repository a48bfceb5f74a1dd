// What every pass carries besides its pixels: index, count, sub-pixel camera shift and the settings
// that made it. Render computes the shift from here, stream writes/reads it as EXR attributes,
// filter receives the shifts.
#pragma once

#include <cstdint>
#include <string>

#include "core/channels.h"

namespace shiftstack {

// A sub-pixel offset in pixels, x right, y down.
struct Shift {
  float x = 0.0f, y = 0.0f;
  bool operator==(const Shift&) const = default;
};

enum class ShiftScheme { Hammersley, None };
const char* shift_scheme_name(ShiftScheme s);
bool parse_shift_scheme(const std::string& s, ShiftScheme* out);

// Van der Corput radical inverse in base 2 of a 32-bit index, in [0, 1).
double radical_inverse_base2(uint32_t i);
// The paper's 2D Hammersley shift of pass j of n: ((j + 1/2)/n - 1/2, radinv2(j) - 1/2).
Shift hammersley_shift(int j, int n);
Shift pass_shift(ShiftScheme scheme, int j, int n);

struct PassMeta {
  int index = 0;   // pass number, from 0
  int passes = 1;  // N, the number of passes in the run
  Shift shift;     // camera shift of this pass, pixels
  ShiftScheme scheme = ShiftScheme::Hammersley;
  int spp = 1;
  uint64_t seed = 0;
  std::string scene_hash;  // hash of the scene and every setting that changes the pixels
  std::string version = SHIFTSTACK_VERSION;
  ChannelSet channels = ChannelSet::all();
  int width = 0, height = 0;
  std::string left_out;  // what the renderer skipped for this scene, and why (may be empty)
};

// 64-bit FNV-1a, for settings hashes.
uint64_t fnv1a64(const void* data, size_t n, uint64_t h = 1469598103934665603ull);
inline uint64_t fnv1a64(const std::string& s, uint64_t h = 1469598103934665603ull) {
  return fnv1a64(s.data(), s.size(), h);
}
std::string hex64(uint64_t v);

}  // namespace shiftstack
