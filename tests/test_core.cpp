#include <gtest/gtest.h>

#include <set>

#include "core/channels.h"
#include "core/pass_meta.h"
#include "core/region.h"

using namespace shiftstack;

TEST(Hammersley, MatchesThePaperFormulaForFourPasses) {
  const Shift expect[4] = {{-0.375f, -0.5f}, {-0.125f, 0.0f}, {0.125f, -0.25f}, {0.375f, 0.25f}};
  for (int j = 0; j < 4; ++j) {
    EXPECT_FLOAT_EQ(hammersley_shift(j, 4).x, expect[j].x) << j;
    EXPECT_FLOAT_EQ(hammersley_shift(j, 4).y, expect[j].y) << j;
  }
}

TEST(Hammersley, IsStratifiedInBothAxes) {
  for (int n : {2, 4, 8, 16, 64, 256}) {
    std::set<int> xs, ys;
    for (int j = 0; j < n; ++j) {
      const Shift s = hammersley_shift(j, n);
      ASSERT_GE(s.x, -0.5f);
      ASSERT_LT(s.x, 0.5f);
      ASSERT_GE(s.y, -0.5f);
      ASSERT_LT(s.y, 0.5f);
      xs.insert(int((s.x + 0.5) * n));
      ys.insert(int((s.y + 0.5) * n));
    }
    EXPECT_EQ(int(xs.size()), n) << "x strata, n=" << n;
    EXPECT_EQ(int(ys.size()), n) << "y strata, n=" << n;
  }
}

TEST(Hammersley, NoneSchemeGivesZeroShift) {
  for (int j = 0; j < 8; ++j) EXPECT_EQ(pass_shift(ShiftScheme::None, j, 8), Shift{});
}

TEST(RadicalInverse, KnownValues) {
  EXPECT_DOUBLE_EQ(radical_inverse_base2(0), 0.0);
  EXPECT_DOUBLE_EQ(radical_inverse_base2(1), 0.5);
  EXPECT_DOUBLE_EQ(radical_inverse_base2(2), 0.25);
  EXPECT_DOUBLE_EQ(radical_inverse_base2(3), 0.75);
  EXPECT_DOUBLE_EQ(radical_inverse_base2(5), 0.625);
}

TEST(Region, HalfOpenOperations) {
  Region r{2, 3, 10, 7};
  EXPECT_EQ(r.width(), 8);
  EXPECT_EQ(r.height(), 4);
  EXPECT_EQ(r.area(), 32);
  EXPECT_TRUE(r.contains(2, 3));
  EXPECT_FALSE(r.contains(10, 3));
  EXPECT_EQ(r.expand(2).intersect(Region::of_size(9, 9)), (Region{0, 1, 9, 9}));
  EXPECT_TRUE((Region{5, 5, 5, 9}).empty());
}

TEST(ChannelSet, GroupsAndNames) {
  ChannelSet s = ChannelSet::all();
  EXPECT_EQ(s.count(), kNumChannels);
  EXPECT_EQ(s.str(), "color,depth,normal,albedo");
  s.remove(ChannelGroup::Albedo);
  EXPECT_FALSE(s.has(Channel::AlbedoG));
  EXPECT_TRUE(s.has(ChannelGroup::Normal));
  EXPECT_EQ(s.count(), 7);
  EXPECT_EQ(channel_name(Channel::NY), "N.Y");
  EXPECT_EQ(channel_name(Channel::AlbedoB), "albedo.B");
}
