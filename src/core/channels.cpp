#include "core/channels.h"

namespace shiftstack {

namespace {
constexpr std::array<std::string_view, kNumChannels> kNames = {
    "R", "G", "B", "Z", "N.X", "N.Y", "N.Z", "albedo.R", "albedo.G", "albedo.B", "diffuse"};
constexpr std::array<std::string_view, kNumGroups> kGroupNames = {"color", "depth", "normal",
                                                                  "albedo", "diffuse"};
constexpr std::array<std::pair<int, int>, kNumGroups> kGroupRange = {
    std::pair{0, 3}, std::pair{3, 4}, std::pair{4, 7}, std::pair{7, 10}, std::pair{10, 11}};
}  // namespace

bool channel_from_name(std::string_view name, Channel* out) {
  for (int c = 0; c < kNumChannels; ++c)
    if (channel_name(channel_at(c)) == name) {
      *out = channel_at(c);
      return true;
    }
  return false;
}

std::string_view channel_name(Channel c) {
  return kNames[static_cast<int>(c)];
}
std::string_view group_name(ChannelGroup g) {
  return kGroupNames[static_cast<int>(g)];
}

ChannelSet ChannelSet::of_groups(std::initializer_list<ChannelGroup> groups) {
  ChannelSet s;
  for (auto g : groups) s.add(g);
  return s;
}

bool ChannelSet::has(ChannelGroup g) const {
  auto [a, b] = kGroupRange[static_cast<int>(g)];
  for (int i = a; i < b; ++i)
    if (!has(channel_at(i))) return false;
  return true;
}

void ChannelSet::add(ChannelGroup g) {
  auto [a, b] = kGroupRange[static_cast<int>(g)];
  for (int i = a; i < b; ++i) add(channel_at(i));
}

void ChannelSet::remove(ChannelGroup g) {
  auto [a, b] = kGroupRange[static_cast<int>(g)];
  for (int i = a; i < b; ++i) bits_ &= ~bit(channel_at(i));
}

std::vector<Channel> ChannelSet::list() const {
  std::vector<Channel> out;
  for (int i = 0; i < kNumChannels; ++i)
    if (has(channel_at(i))) out.push_back(channel_at(i));
  return out;
}

std::string ChannelSet::str() const {
  std::string s;
  for (int g = 0; g < kNumGroups; ++g) {
    if (!has(static_cast<ChannelGroup>(g))) continue;
    if (!s.empty()) s += ",";
    s += kGroupNames[g];
  }
  return s.empty() ? "none" : s;
}

}  // namespace shiftstack
