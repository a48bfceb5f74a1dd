// The channel schema of a pass: which channels exist, their canonical EXR names, and a small set
// type for "which channels does this pass carry". Shared by render (what it computes), stream
// (what it writes and reads) and filter (which weight terms it evaluates).
#pragma once

#include <array>
#include <cstdint>
#include <string>
#include <string_view>
#include <vector>

namespace shiftstack {

enum class Channel : int { R, G, B, Z, NX, NY, NZ, AlbedoR, AlbedoG, AlbedoB, Diffuse };
inline constexpr int kNumChannels = 11;

// Canonical names written by `shiftstack render`: R,G,B, Z, N.X,N.Y,N.Z,
// albedo.R,albedo.G,albedo.B, diffuse. diffuse: the fraction of the pixel's samples whose first
// hit is not glass, a mirror or a metal (a diffuse surface, or a miss that sees the environment):
// where it is 1 the radiance can follow the first hit's normals, which tells the filter where it
// may follow the normals' slopes (filter.h: FilterParams::normal_slopes).
std::string_view channel_name(Channel c);
inline Channel channel_at(int i) {
  return static_cast<Channel>(i);
}
// The channel whose canonical name is `name`; false if there is none.
bool channel_from_name(std::string_view name, Channel* out);

// Groups of channels that are present or absent together.
enum class ChannelGroup : int { Color, Depth, Normal, Albedo, Diffuse };
inline constexpr int kNumGroups = 5;
std::string_view group_name(ChannelGroup g);

class ChannelSet {
 public:
  constexpr ChannelSet() = default;
  static ChannelSet all() { return ChannelSet((1u << kNumChannels) - 1u); }
  static ChannelSet of_groups(std::initializer_list<ChannelGroup> groups);
  bool has(Channel c) const { return bits_ & bit(c); }
  bool has(ChannelGroup g) const;
  void add(Channel c) { bits_ |= bit(c); }
  void add(ChannelGroup g);
  void remove(ChannelGroup g);
  int count() const { return __builtin_popcount(bits_); }
  std::vector<Channel> list() const;
  uint32_t bits() const { return bits_; }
  bool operator==(const ChannelSet&) const = default;
  // Comma-separated group names, e.g. "color,depth,normal,albedo".
  std::string str() const;

 private:
  explicit constexpr ChannelSet(uint32_t b) : bits_(b) {}
  static uint32_t bit(Channel c) { return 1u << static_cast<int>(c); }
  uint32_t bits_ = 0;
};

}  // namespace shiftstack
