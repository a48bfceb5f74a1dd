#include <gtest/gtest.h>
#include <sys/mount.h>
#include <unistd.h>

#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <random>

#include <ImfChannelList.h>
#include <ImfFrameBuffer.h>
#include <ImfHeader.h>
#include <ImfInputFile.h>
#include <ImfMultiPartOutputFile.h>
#include <ImfOutputFile.h>
#include <ImfOutputPart.h>
#include <ImfPartType.h>
#include <ImfStdIO.h>
#include <ImfTiledOutputFile.h>
#include <half.h>
#include <openexr.h>
#include <png.h>
#include <sys/wait.h>
#include <zlib.h>

#include "block_pool.h"
#include "core/error.h"
#include "exr_chunk.h"
#include "exr_test_util.h"
#include "png_deflate.h"
#include "stream/atomic_file.h"
#include "stream/band_cache.h"
#include "stream/pass_io.h"
#include "test_util.h"

using namespace shiftstack;
using namespace shiftstack::stream;
namespace fs = std::filesystem;

namespace {

PassMeta test_meta(int w, int h) {
  PassMeta m;
  m.index = 5;
  m.passes = 16;
  m.shift = hammersley_shift(5, 16);
  m.scheme = ShiftScheme::Hammersley;
  m.spp = 32;
  m.seed = 1234567890123ull;
  m.scene_hash = "00deadbeef00cafe";
  m.width = w;
  m.height = h;
  return m;
}

PlanarImage random_image(int w, int h, unsigned seed) {
  PlanarImage img(Region::of_size(w, h), ChannelSet::all());
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> u(-100.0f, 1e6f);
  for (int c = 0; c < kNumChannels; ++c)
    for (int i = 0; i < w * h; ++i) img.plane(channel_at(c))[i] = u(rng);
  img.at(Channel::Z, 0, 0) = INFINITY;
  return img;
}

void write_pass(const std::string& path, const PassMeta& m, const PlanarImage& img,
                Compression comp, int strip) {
  PassWriter w(path, m, comp);
  for (int y0 = 0; y0 < m.height; y0 += strip) {
    const int y1 = std::min(m.height, y0 + strip);
    PlanarImage s({0, y0, m.width, y1}, ChannelSet::all());
    for (int c = 0; c < kNumChannels; ++c)
      std::copy(img.row(channel_at(c), y0), img.row(channel_at(c), y1), s.plane(channel_at(c)));
    w.write_rows(s);
  }
  w.commit();
}

int files_in(const std::string& dir) {
  int n = 0;
  for (auto& e : fs::directory_iterator(dir)) n += e.is_regular_file();
  return n;
}

// A real 1 MiB file system (tmpfs), so that writes past it fail with ENOSPC; unmounted after.
struct SmallDisk {
  testutil::TempDir dir;
  std::string path = dir / "small";
  bool mounted = false;
  SmallDisk() {
    fs::create_directory(path);
    mounted = geteuid() == 0 && mount("tmpfs", path.c_str(), "tmpfs", 0, "size=1m") == 0;
  }
  ~SmallDisk() {
    if (mounted) umount(path.c_str());
  }
};

}  // namespace

TEST(PassIo, RoundTripEveryChannelAndAttribute) {
  testutil::TempDir dir;
  for (Compression comp :
       {Compression::None, Compression::Zip, Compression::Piz, Compression::Zips}) {
    const int W = 37, H = 70;
    const PassMeta m = test_meta(W, H);
    const PlanarImage img = random_image(W, H, 3);
    const std::string path = dir / "p.exr";
    write_pass(path, m, img, comp, compression_chunk_lines(comp));
    const PassHeader h = read_pass_header(path);
    ASSERT_TRUE(h.has_meta);
    EXPECT_EQ(h.data_window, Region::of_size(W, H));
    EXPECT_EQ(h.channels, ChannelSet::all());
    EXPECT_EQ(h.meta.index, 5);
    EXPECT_EQ(h.meta.passes, 16);
    EXPECT_EQ(h.meta.shift, m.shift);
    EXPECT_EQ(h.meta.spp, 32);
    EXPECT_EQ(h.meta.seed, m.seed);
    EXPECT_EQ(h.meta.scene_hash, m.scene_hash);
    EXPECT_EQ(h.compression, compression_name(comp));
    EXPECT_EQ(h.chunk_lines, compression_chunk_lines(comp));
    EXPECT_TRUE(pass_matches(path, m));
    PassMeta other = m;
    other.scene_hash = "different";
    std::string why;
    EXPECT_FALSE(pass_matches(path, other, &why));
    EXPECT_EQ(why, "scene or settings differ");

    PlanarImage back(Region::of_size(W, H), ChannelSet::all());
    float* dst[kNumChannels];
    for (int c = 0; c < kNumChannels; ++c) dst[c] = back.plane(channel_at(c));
    PassReader reader(h);
    reader.read_rows(0, H, ChannelSet::all(), dst, W);
    for (int c = 0; c < kNumChannels; ++c)
      for (int i = 0; i < W * H; ++i)
        ASSERT_EQ(back.plane(channel_at(c))[i], img.plane(channel_at(c))[i]) << c << " " << i;
  }
}

TEST(PassIo, AbandonedWriterLeavesNothingAndKeepsTheOldFile) {
  testutil::TempDir dir;
  const PassMeta m = test_meta(16, 64);
  const std::string path = dir / "p.exr";
  write_pass(path, m, random_image(16, 64, 1), Compression::Piz, 32);
  const std::string before = testutil::read_file(path);
  {
    PassWriter w(path, m, Compression::Piz);
    PlanarImage s({0, 0, 16, 32}, ChannelSet::all());
    w.write_rows(s);
    // destroyed without commit, as when rendering throws or is interrupted
  }
  EXPECT_EQ(files_in(dir.path()), 1);
  EXPECT_TRUE(testutil::read_file(path) == before);
}

TEST(PassIo, PngWriterOfNoPixelsThrowsNamingTheFileAndLeavesNothing) {
  // An image of width 0: the error names the file, the old file stays, no temp file.
  testutil::TempDir dir;
  const std::string path = dir / "preview.png";
  std::ofstream(path) << "old";
  std::string what;
  try {
    PngWriter w(path, 0, 4, {{"Software", "shiftstack"}});
  } catch (const Error& e) {
    what = e.what();
  }
  EXPECT_NE(what.find(path), std::string::npos) << what;
  EXPECT_NE(what.find("write failed"), std::string::npos) << what;
  EXPECT_EQ(files_in(dir.path()), 1);
  EXPECT_EQ(testutil::read_file(path), "old");
  // and a good one still writes
  const std::vector<unsigned char> px(4 * 4 * 3, 200);
  PngWriter ok(path, 4, 4, {{"Software", "shiftstack"}});
  ok.write_rows(0, 4, px.data());
  ok.commit();
  EXPECT_EQ(testutil::read_file(path).substr(1, 3), "PNG");
}

TEST(PassIo, TruncatedAndForeignFilesAreRejectedNamingTheFile) {
  testutil::TempDir dir;
  const PassMeta m = test_meta(64, 64);
  const std::string path = dir / "p.exr";
  write_pass(path, m, random_image(64, 64, 2), Compression::Zip, 16);
  const std::string bytes = testutil::read_file(path);
  const std::string cut = dir / "cut.exr";
  std::ofstream(cut, std::ios::binary).write(bytes.data(), std::streamsize(bytes.size() / 2));
  bool threw = false;
  try {
    PassHeader h = read_pass_header(cut);
    PassReader r(h);
    std::vector<float> buf(64 * 64);
    float* dst[kNumChannels];
    for (auto& d : dst) d = buf.data();
    r.read_rows(0, 64, ChannelSet::of_groups({ChannelGroup::Color}), dst, 64);
  } catch (const Error& e) {
    threw = true;
    EXPECT_NE(std::string(e.what()).find(cut), std::string::npos) << e.what();
  }
  EXPECT_TRUE(threw);

  const std::string fake = dir / "fake.exr";
  std::ofstream(fake) << "this is not an EXR file\n";
  try {
    read_pass_header(fake);
    FAIL() << "no error";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find(fake), std::string::npos);
    EXPECT_NE(std::string(e.what()).find("not an EXR file"), std::string::npos) << e.what();
  }
  EXPECT_THROW(read_pass_header(dir / "missing.exr"), Error);
}

TEST(PassIo, UnwritableFolderIsAnError) {
  if (geteuid() == 0) {
    // root ignores permission bits; use a path below a regular file instead
    testutil::TempDir dir;
    std::ofstream(dir / "file") << "x";
    EXPECT_THROW(ensure_writable_dir(dir / "file/sub"), Error);
    EXPECT_THROW(PassWriter(dir / "file/p.exr", test_meta(4, 4), Compression::Piz), Error);
    return;
  }
  testutil::TempDir dir;
  fs::permissions(dir.path(), fs::perms::owner_read | fs::perms::owner_exec);
  EXPECT_THROW(ensure_writable_dir(dir.path()), Error);
}

TEST(PassIo, FullDiskFailsCleanlyAndKeepsExistingPasses) {
  SmallDisk disk;
  if (!disk.mounted) GTEST_SKIP() << "needs root to mount a 1 MiB tmpfs";
  const std::string& mnt = disk.path;
  const PassMeta small = test_meta(32, 32);
  const std::string keep = mnt + "/pass_0000.exr";
  write_pass(keep, small, random_image(32, 32, 4), Compression::None, 1);
  const std::string before = testutil::read_file(keep);
  const PassMeta big = test_meta(256, 256);  // 2.6 MB uncompressed: cannot fit
  try {
    write_pass(mnt + "/pass_0001.exr", big, random_image(256, 256, 5), Compression::None, 1);
    FAIL() << "writing past the end of the disk did not fail";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("pass_0001.exr"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find("No space left"), std::string::npos) << e.what();
  }
  EXPECT_FALSE(fs::exists(mnt + "/pass_0001.exr"));
  EXPECT_EQ(files_in(mnt), 1);
  EXPECT_TRUE(testutil::read_file(keep) == before);
}

TEST(PassIo, FileOfAKilledWriterIsIncompleteAndRefused) {
  testutil::TempDir dir;
  const std::string path = dir / "killed.exr";
  const pid_t pid = fork();
  if (pid == 0) {  // a writer that dies after half the rows, before writing the offset table
    // Noisy data, so that the written chunks leave the stream's buffer and reach the file.
    Imf::Header h(256, 256);
    h.channels().insert("R", Imf::Channel(Imf::FLOAT));
    h.channels().insert("G", Imf::Channel(Imf::FLOAT));
    h.channels().insert("B", Imf::Channel(Imf::FLOAT));
    std::vector<float> px(256 * 256);
    std::mt19937 rng(1);
    for (auto& v : px) v = std::uniform_real_distribution<float>(0, 1)(rng);
    Imf::FrameBuffer fb;
    for (const char* c : {"R", "G", "B"})
      fb.insert(c, Imf::Slice(Imf::FLOAT, (char*)px.data(), sizeof(float), 256 * sizeof(float)));
    auto* out = new Imf::OutputFile(path.c_str(), h);
    out->setFrameBuffer(fb);
    out->writePixels(128);
    _exit(0);  // no destructor: the line-offset table is never written
  }
  int status = 0;
  waitpid(pid, &status, 0);
  ASSERT_TRUE(std::filesystem::exists(path));
  try {
    read_pass_header(path);
    FAIL() << "an incomplete file was accepted";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find(path), std::string::npos);
    EXPECT_NE(std::string(e.what()).find("incomplete"), std::string::npos) << e.what();
  }
}

TEST(PassIo, UnexpectedPixelTypeIsRefused) {
  testutil::TempDir dir;
  const std::string path = dir / "uint.exr";
  {
    Imf::Header h(4, 4);
    for (const char* c : {"R", "G", "B"}) h.channels().insert(c, Imf::Channel(Imf::UINT));
    std::vector<unsigned> px(16, 1);
    Imf::FrameBuffer fb;
    for (const char* c : {"R", "G", "B"})
      fb.insert(c, Imf::Slice(Imf::UINT, (char*)px.data(), sizeof(unsigned), 4 * sizeof(unsigned)));
    Imf::OutputFile out(path.c_str(), h);
    out.setFrameBuffer(fb);
    out.writePixels(4);
  }
  try {
    read_pass_header(path);
    FAIL() << "UINT colour accepted";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("UINT"), std::string::npos) << e.what();
    EXPECT_NE(std::string(e.what()).find(path), std::string::npos) << e.what();
  }
}

TEST(PassIo, RunIntoAFullDiskFailsCleanlyAndStaysResumable) {
  SmallDisk disk;
  if (!disk.mounted) GTEST_SKIP() << "needs root to mount a 1 MiB tmpfs";
  const std::string& mnt = disk.path;
  // Each pass of 96x96 is ~250 KB with ZIP: the disk fills during the third or fourth pass.
  auto r =
      testutil::run_cli("run --out " + mnt + " --passes 8 --spp 1 --width 96 --height 96 --quiet");
  EXPECT_EQ(r.code, 1) << r.output;
  EXPECT_NE(r.output.find("No space left"), std::string::npos) << r.output;
  EXPECT_EQ(testutil::count_lines(r.output), 1) << r.output;
  int complete = 0;
  for (auto& e : fs::directory_iterator(mnt + "/passes")) {
    const std::string name = e.path().filename().string();
    ASSERT_EQ(name.rfind("pass_", 0), 0u) << "left behind: " << name;
    EXPECT_NO_THROW(read_pass_header(e.path().string())) << name;  // every named pass is complete
    ++complete;
  }
  EXPECT_GT(complete, 0);
  EXPECT_LT(complete, 8);
}

TEST(PassIo, HeaderClaimingAHugeImageIsRefusedBeforeAnyAllocation) {
  // Found by fuzz_pass_header: OpenEXR allocates its offset table from the header's data window.
  testutil::TempDir dir;
  const std::string path = dir / "huge.exr";
  {
    Imf::StdOFStream os(path.c_str());
    const char magic_version[8] = {0x76, 0x2f, 0x31, 0x01, 2, 0, 0, 0};
    os.write(magic_version, 8);
    const Imath::Box2i dw(Imath::V2i(0, 0), Imath::V2i(9, 1 << 30));
    Imf::Header h(dw, dw);
    h.channels().insert("R", Imf::Channel(Imf::FLOAT));
    h.writeTo(os);
  }
  try {
    read_pass_header(path);
    FAIL() << "accepted";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find(path), std::string::npos) << e.what();
  }
}

TEST(PassIo, MalformedConstantsAttributeIsAOneLineError) {
  testutil::TempDir dir;
  struct Case {
    const char* text;
    const char* why;
  } cases[] = {{"albedo.R=abc", "value 'abc'"},      {"albedo.R", "is not name=value"},
               {"R=1", "colour cannot be constant"}, {"Z=1", "also stored"},
               {"albedo.Q=1", "unknown channel"},    {"albedo.R=inf", "value 'inf'"}};
  for (const auto& c : cases) {
    const std::string path = dir.path() + "/bad.exr";
    ExrAttributes attrs;
    attrs.ints = {{"shiftstack/pass", 0}, {"shiftstack/passes", 1}};
    attrs.strings = {{"shiftstack/constants", c.text}};
    ExrWriter w(path, 4, 4, {"R", "G", "B", "Z"}, Compression::Zip, attrs);
    std::vector<float> z(16, 1.0f);
    const float* planes[4] = {z.data(), z.data(), z.data(), z.data()};
    w.write_rows(0, 4, planes, 4);
    w.commit();
    try {
      read_pass_header(path);
      ADD_FAILURE() << c.text << " accepted";
    } catch (const shiftstack::Error& e) {
      const std::string m = e.what();
      EXPECT_NE(m.find(path), std::string::npos) << m;
      EXPECT_NE(m.find(c.why), std::string::npos) << m;
    }
  }
}

// The reader decodes whole chunks (OpenEXRCore) straight into the caller's rows where a chunk is
// asked for whole, through scratch rows where it is not (kept for the next rows of the same chunk:
// 17..18 then 18..20): any row range, any stride and any channel subset must give the same values,
// for every compression.
TEST(PassIo, AnyRowRangeAndStrideDecodesTheSameValues) {
  testutil::TempDir dir;
  const int W = 37, H = 53;
  const PassMeta m = test_meta(W, H);
  const PlanarImage img = random_image(W, H, 7);
  for (Compression comp : {Compression::None, Compression::Rle, Compression::Zips, Compression::Zip,
                           Compression::Piz}) {
    const std::string path = dir / (std::string(compression_name(comp)) + ".exr");
    write_pass(path, m, img, comp, 11);
    PassReader r(read_pass_header(path));
    const size_t stride = W + 5;
    for (bool skip_depth : {false, true})
      for (auto [y0, y1] :
           {std::pair{0, H}, {5, 40}, {16, 32}, {17, 18}, {18, 20}, {52, 53}, {31, 49}}) {
        std::vector<float> buf(size_t(kNumChannels) * stride * size_t(y1 - y0), -7.0f);
        float* dst[kNumChannels] = {};
        // all channels, or all but the depth (a channel not asked for must be left alone)
        for (int c = 0; c < kNumChannels; ++c)
          if (!skip_depth || channel_at(c) != Channel::Z)
            dst[c] = buf.data() + size_t(c) * stride * (y1 - y0);
        r.read_rows(y0, y1, ChannelSet::all(), dst, stride);
        for (int c = 0; c < kNumChannels; ++c)
          for (int y = y0; y < y1; ++y)
            for (int x = 0; x < W; ++x) {
              const float got = buf[size_t(c) * stride * (y1 - y0) + size_t(y - y0) * stride + x];
              const float want =
                  skip_depth && channel_at(c) == Channel::Z ? -7.0f : img.at(channel_at(c), x, y);
              ASSERT_EQ(got, want) << compression_name(comp) << " rows " << y0 << ".." << y1
                                   << " channel " << c << " at " << x << "," << y;
            }
        for (int c = 0; c < kNumChannels; ++c)  // the stride's padding is not written
          for (int y = y0; y < y1; ++y)
            for (size_t x = W; x < stride; ++x)
              ASSERT_EQ(buf[size_t(c) * stride * (y1 - y0) + size_t(y - y0) * stride + x], -7.0f);
      }
  }
}

// Uncompressed files are read many lines per preadv, each line's leader checked (PassReader::Impl::
// read_raw): a tall file read whole and in bands that straddle the batches gives its values; one
// whose chunks lie in decreasing order (legal: lineOrder DECREASING_Y), so that the line after a
// chunk is not the next one, gives them too (read a line at a time once that is seen); one cut
// short is an error naming the file.
TEST(PassIo, UncompressedLinesReadManyAtOnceInAnyChunkOrder) {
  testutil::TempDir dir;
  const int W = 23, H = 203;
  std::vector<float> px(size_t(W) * H * 3);
  for (size_t i = 0; i < px.size(); ++i) px[i] = float(i) * 0.25f - 100.0f;
  const char* names[3] = {"B", "G", "R"};
  for (Imf::LineOrder order : {Imf::INCREASING_Y, Imf::DECREASING_Y}) {
    const std::string path = dir / (order == Imf::INCREASING_Y ? "inc.exr" : "dec.exr");
    {
      Imf::Header h(W, H);
      h.compression() = Imf::NO_COMPRESSION;
      h.lineOrder() = order;
      for (const char* c : names) h.channels().insert(c, Imf::Channel(Imf::FLOAT));
      Imf::FrameBuffer fb;
      for (int c = 0; c < 3; ++c)
        fb.insert(names[c], Imf::Slice(Imf::FLOAT, (char*)(px.data() + size_t(c) * W * H),
                                       sizeof(float), W * sizeof(float)));
      Imf::OutputFile out(path.c_str(), h);
      out.setFrameBuffer(fb);
      out.writePixels(H);
    }
    PassReader r(read_pass_header(path));
    // 60..131 first: in the decreasing file the line after line 60's chunk is line 59's, which
    // only its leader tells (0..H first would meet the file's end after line 0 and stop batching)
    for (auto [y0, y1] : {std::pair{60, 131}, {0, H}, {131, 203}, {0, 1}, {202, 203}}) {
      const size_t stride = W + 3;
      std::vector<float> g(stride * size_t(y1 - y0), -7.0f), b(g);
      float* dst[kNumChannels] = {};
      dst[int(Channel::G)] = g.data();  // R not asked for: read past, not written anywhere
      dst[int(Channel::B)] = b.data();
      r.read_rows(y0, y1, ChannelSet::of_groups({ChannelGroup::Color}), dst, stride);
      for (int y = y0; y < y1; ++y)
        for (int x = 0; x < W; ++x) {
          const size_t i = size_t(y - y0) * stride + x, at = size_t(y) * W + x;
          ASSERT_EQ(b[i], px[at]) << path << " rows " << y0 << ".." << y1 << " at " << x << ","
                                  << y;
          ASSERT_EQ(g[i], px[size_t(W) * H + at]) << path << " " << x << "," << y;
        }
      for (int y = y0; y < y1; ++y)
        for (size_t x = W; x < stride; ++x) ASSERT_EQ(g[size_t(y - y0) * stride + x], -7.0f);
    }
  }
  // cut inside the last line's rows: the offsets are all there, the last line's bytes are not
  const std::string bytes = testutil::read_file(dir / "inc.exr");
  const std::string cut = dir / "cut.exr";
  std::ofstream(cut, std::ios::binary).write(bytes.data(), std::streamsize(bytes.size() - 10));
  try {
    PassReader r(read_pass_header(cut));
    std::vector<float> g(size_t(W) * H);
    float* dst[kNumChannels] = {};
    dst[int(Channel::G)] = g.data();
    r.read_rows(0, H, ChannelSet::of_groups({ChannelGroup::Color}), dst, W);
    FAIL() << "a cut file read without an error";
  } catch (const Error& e) {
    const std::string msg = e.what();
    EXPECT_NE(msg.find(cut), std::string::npos) << msg;
    EXPECT_EQ(msg.find('\n'), std::string::npos) << msg;
  }
}

// A data window that does not start at the origin (a border render of another tool): chunks are
// counted from the window's first row, and rows are asked for in absolute coordinates.
TEST(PassIo, OffsetDataWindowDecodesByAbsoluteRows) {
  testutil::TempDir dir;
  const std::string path = dir / "offset.exr";
  const Imath::Box2i dw(Imath::V2i(10, 7), Imath::V2i(45, 58));  // 36 x 52
  const int W = 36, H = 52;
  std::vector<float> px(size_t(W) * H);
  for (size_t i = 0; i < px.size(); ++i) px[i] = float(i) * 0.5f - 3.0f;
  {
    Imf::Header h(Imath::Box2i(Imath::V2i(0, 0), Imath::V2i(99, 99)), dw);
    h.compression() = Imf::ZIP_COMPRESSION;
    for (const char* c : {"R", "G", "B"}) h.channels().insert(c, Imf::Channel(Imf::FLOAT));
    Imf::FrameBuffer fb;
    // the slice's origin is the data window's corner: base pointer offset back to (0, 0)
    char* base = reinterpret_cast<char*>(px.data() - (size_t(dw.min.y) * W + size_t(dw.min.x)));
    for (const char* c : {"R", "G", "B"})
      fb.insert(c, Imf::Slice(Imf::FLOAT, base, sizeof(float), W * sizeof(float)));
    Imf::OutputFile out(path.c_str(), h);
    out.setFrameBuffer(fb);
    out.writePixels(H);
  }
  const PassHeader h = read_pass_header(path);
  ASSERT_EQ(h.data_window, (Region{10, 7, 46, 59}));
  PassReader r(h);
  for (auto [y0, y1] : {std::pair{7, 59}, {20, 23}, {23, 40}, {58, 59}}) {
    std::vector<float> g(size_t(W) * (y1 - y0), -1.0f);
    float* dst[kNumChannels] = {};
    dst[int(Channel::G)] = g.data();
    r.read_rows(y0, y1, ChannelSet::of_groups({ChannelGroup::Color}), dst, W);
    for (int y = y0; y < y1; ++y)
      for (int x = 0; x < W; ++x)
        ASSERT_EQ(g[size_t(y - y0) * W + x], px[size_t(y - 7) * W + x]) << y << " " << x;
  }
}

TEST(PassIo, HalfChannelsAndAbsentNamesDecodeToFloat) {
  testutil::TempDir dir;
  const std::string path = dir / "half.exr";
  const int W = 9, H = 20;
  std::vector<Imath::half> px(size_t(W) * H);
  for (size_t i = 0; i < px.size(); ++i) px[i] = Imath::half(0.25f * float(i) - 3.0f);
  {
    Imf::Header h(W, H);
    h.compression() = Imf::ZIP_COMPRESSION;
    for (const char* c : {"R", "G", "B"}) h.channels().insert(c, Imf::Channel(Imf::HALF));
    Imf::FrameBuffer fb;
    for (const char* c : {"R", "G", "B"})
      fb.insert(
          c, Imf::Slice(Imf::HALF, (char*)px.data(), sizeof(Imath::half), W * sizeof(Imath::half)));
    Imf::OutputFile out(path.c_str(), h);
    out.setFrameBuffer(fb);
    out.writePixels(H);
  }
  PassReader r(read_pass_header(path));
  std::vector<float> g(size_t(W) * 7), q(size_t(W) * 7, 5.0f);
  float* dst[2] = {g.data(), q.data()};
  r.read_named_rows(3, 10, {"G", "no.such"}, dst, W);
  for (int y = 3; y < 10; ++y)
    for (int x = 0; x < W; ++x) {
      ASSERT_EQ(g[size_t(y - 3) * W + x], float(px[size_t(y) * W + x]));
      ASSERT_EQ(q[size_t(y - 3) * W + x], 0.0f);
    }
}

// A complete file whose compressed data was damaged (bits flipped on disk) must give a one-line
// error naming the file, never a crash or silently wrong rows.
TEST(PassIo, DamagedChunkDataIsAnErrorNamingTheFile) {
  testutil::TempDir dir;
  const PassMeta m = test_meta(64, 64);
  // rows of 0 or a power of 2, which deflate and RLE shrink (a chunk that does not shrink is
  // stored raw, without any check that could catch a flipped bit, in OpenEXR as in any reader;
  // RLE has no check either, but flipped counts leave its runs the wrong length)
  PlanarImage img(Region::of_size(64, 64), ChannelSet::all());
  for (int c = 0; c < kNumChannels; ++c)
    for (int i = 0; i < 64 * 64; ++i)
      img.plane(channel_at(c))[i] =
          (i / 64 + c) % 4 == 0 ? 0.0f : std::ldexp(1.0f, (i / 64 + c) % 4 - 2);
  for (Compression comp : {Compression::Zip, Compression::Rle}) {
    const std::string path = dir / "p.exr";
    write_pass(path, m, img, comp, 16);
    std::string bytes = testutil::read_file(path);
    ASSERT_LT(bytes.size(), size_t(64) * 64 * kNumChannels * 4 / 2) << "stored raw";
    for (size_t i = bytes.size() / 2; i < bytes.size() / 2 + 64; ++i) bytes[i] = char(~bytes[i]);
    const std::string bad = dir / "bad.exr";
    std::ofstream(bad, std::ios::binary).write(bytes.data(), std::streamsize(bytes.size()));
    const PassHeader h = read_pass_header(bad);  // the header and the offsets are intact
    ASSERT_TRUE(h.chunk_direct) << compression_name(comp);
    PassReader r(h);
    std::vector<float> buf(size_t(64) * 64 * kNumChannels);
    float* dst[kNumChannels];
    for (int c = 0; c < kNumChannels; ++c) dst[c] = buf.data() + size_t(c) * 64 * 64;
    try {
      r.read_rows(0, 64, ChannelSet::all(), dst, 64);
      FAIL() << compression_name(comp) << ": damaged data decoded without an error";
    } catch (const Error& e) {
      const std::string msg = e.what();
      EXPECT_NE(msg.find(bad), std::string::npos) << msg;
      EXPECT_NE(msg.find("cannot decode rows"), std::string::npos) << msg;
      EXPECT_EQ(msg.find('\n'), std::string::npos) << msg;
    }
  }
}

// ZIP and ZIPS chunks that deflate shrinks go through libdeflate, RLE chunks that shrink through
// exr_chunk.cpp's expansion, and all through its predictor and merge (random floats would be
// stored raw and test none of them).
TEST(PassIo, CompressedChunksDecodeTheValuesWritten) {
  testutil::TempDir dir;
  const int W = 37, H = 53;
  const PassMeta m = test_meta(W, H);
  PlanarImage img(Region::of_size(W, H), ChannelSet::all());
  for (int c = 0; c < kNumChannels; ++c)
    for (int y = 0; y < H; ++y)
      for (int x = 0; x < W; ++x)
        // plateaus of 8 pixels of 0 or powers of 2, for RLE's runs (split and predicted, a run of
        // such equal floats is a run of equal bytes: their bytes are 00 00 {00|80} xx)
        img.plane(channel_at(c))[size_t(y) * W + x] =
            (x / 8 + y / 3 + c) % 4 == 0 ? 0.0f : std::ldexp(1.0f, (x / 8 + y / 3 + c) % 4 - 2);
  for (Compression comp : {Compression::Zips, Compression::Zip, Compression::Rle}) {
    const std::string path = dir / (std::string(compression_name(comp)) + ".exr");
    write_pass(path, m, img, comp, 11);
    const size_t raw = size_t(W) * H * kNumChannels * sizeof(float);
    ASSERT_LT(std::filesystem::file_size(path), raw / 2) << "the chunks were stored raw";
    ASSERT_TRUE(read_pass_header(path).chunk_direct);
    PassReader r(read_pass_header(path));
    for (auto [y0, y1] : {std::pair{0, H}, {3, 29}, {52, 53}}) {
      std::vector<float> buf(size_t(kNumChannels) * W * size_t(y1 - y0));
      float* dst[kNumChannels];
      for (int c = 0; c < kNumChannels; ++c) dst[c] = buf.data() + size_t(c) * W * (y1 - y0);
      r.read_rows(y0, y1, ChannelSet::all(), dst, W);
      for (int c = 0; c < kNumChannels; ++c)
        for (int y = y0; y < y1; ++y)
          for (int x = 0; x < W; ++x)
            ASSERT_EQ(buf[size_t(c) * W * (y1 - y0) + size_t(y - y0) * W + x],
                      img.at(channel_at(c), x, y))
                << compression_name(comp) << " channel " << c << " at " << x << "," << y;
    }
  }
}

TEST(PassIo, ZipPredictorIsARunningSumAtEveryLength) {
  std::mt19937 rng(3);
  // both paths (the dispatched one is AVX2 on a CPU with it), around their block sizes
  for (size_t n : {0, 1, 2, 15, 16, 17, 31, 32, 33, 34, 63, 64, 65, 66, 97, 100, 4099}) {
    std::vector<uint8_t> t(n);
    for (auto& b : t) b = uint8_t(rng());
    std::vector<uint8_t> want = t;
    for (size_t i = 1; i < n; ++i) want[i] = uint8_t(want[i - 1] + want[i] - 128);
    std::vector<uint8_t> t2 = t;
    shiftstack::stream::detail::undo_predictor(t.data(), n);
    ASSERT_EQ(t, want) << "n = " << n;
    shiftstack::stream::detail::undo_predictor_sse2(t2.data(), n);
    ASSERT_EQ(t2, want) << "SSE2, n = " << n;
  }
}

TEST(PassIo, ZipSplitAndPredictorMatchTheDefinitionAtEveryLength) {
  std::mt19937 rng(5);
  for (size_t n : {1, 2, 3, 4, 5, 31, 32, 33, 34, 35, 63, 64, 65, 66, 67, 100, 4099}) {
    std::vector<uint8_t> in(n), want(n), got(n, 0xAB);
    for (auto& v : in) v = uint8_t(rng());
    std::vector<uint8_t> split;  // even bytes, then odd ones
    for (size_t k = 0; k < n; k += 2) split.push_back(in[k]);
    for (size_t k = 1; k < n; k += 2) split.push_back(in[k]);
    want[0] = split[0];
    for (size_t k = 1; k < n; ++k) want[k] = uint8_t(split[k] - split[k - 1] + 128);
    shiftstack::stream::detail::split_and_predict(in.data(), n, got.data());
    ASSERT_EQ(got, want) << "n = " << n;
  }
}

// OpenEXR's RLE as its encoders (ImfRle, OpenEXRCore) write it, one byte at a time: the oracle
// for the SSE2 encoder.
std::vector<uint8_t> plain_rle(const std::vector<uint8_t>& t) {
  std::vector<uint8_t> out;
  size_t i = 0;
  const size_t n = t.size();
  while (i < n) {
    size_t j = i + 1;
    while (j < n && t[j] == t[i] && j - i < 128) ++j;
    if (j - i >= 3) {
      out.push_back(uint8_t(j - i - 1));
      out.push_back(t[i]);
      i = j;
      continue;
    }
    while (j < n && j - i < 127 && !(j + 2 < n && t[j] == t[j + 1] && t[j + 1] == t[j + 2])) ++j;
    out.push_back(uint8_t(-int(j - i)));
    out.insert(out.end(), t.begin() + long(i), t.begin() + long(j));
    i = j;
  }
  return out;
}

TEST(PassIo, RleRunsAreOpenExrsChoiceAtEveryLengthAndPattern) {
  std::mt19937 rng(9);
  std::vector<std::vector<uint8_t>> cases;
  for (size_t n : {1, 2, 3, 4, 5, 17, 18, 19, 127, 128, 129, 130, 255, 256, 257, 1000})
    for (int kind = 0; kind < 4; ++kind) {
      std::vector<uint8_t> t(n);
      for (size_t k = 0; k < n; ++k)
        t[k] = kind == 0   ? uint8_t(rng())                   // noise: literals only
               : kind == 1 ? uint8_t(7)                       // one run
               : kind == 2 ? uint8_t(rng() % 2)               // short runs everywhere
                           : uint8_t((k / (1 + k % 5)) % 3);  // runs of 1-5 around 3
      cases.push_back(t);
    }
  // Runs of every length 1-300 between noise, and runs of 3 at every offset of a 16-byte block.
  std::vector<uint8_t> t;
  for (size_t len = 1; len <= 300; ++len) {
    t.insert(t.end(), len, uint8_t(len));
    for (int k = 0; k < int(len % 37); ++k) t.push_back(uint8_t(rng()));
  }
  cases.push_back(t);
  for (size_t at = 0; at < 40; ++at) {
    std::vector<uint8_t> u(150);
    for (size_t k = 0; k < u.size(); ++k) u[k] = uint8_t(k * 2 + 1);
    u[at] = u[at + 1] = u[at + 2] = 0;
    cases.push_back(u);
    u.resize(at + 3);  // the run at the very end
    cases.push_back(u);
  }
  for (const auto& c : cases) {
    const std::vector<uint8_t> want = plain_rle(c);
    std::vector<uint8_t> got(want.size() + 129, 0xCD);
    const size_t n =
        shiftstack::stream::detail::rle_runs(c.data(), c.size(), got.data(), want.size() + 1);
    got.resize(n);
    ASSERT_EQ(got, want) << "n = " << c.size();
  }
}

// The reader's RLE expansion (ChunkDecoder::unrle) gives back what rle_runs coded, its predictor
// undone, for every case of the test above; takes the 128-byte literal that OpenEXR's decoder
// takes though no encoder writes it; and refuses data that ends inside a literal or a run, or
// expands to more or fewer bytes than the chunk's.
TEST(PassIo, RleExpansionInvertsTheRunsAndRefusesBadData) {
  using shiftstack::stream::detail::ChunkDecoder;
  std::mt19937 rng(11);
  ChunkDecoder dec;
  std::vector<uint8_t> out;
  for (size_t n : {1, 2, 3, 127, 128, 129, 130, 1000, 5000})
    for (int kind = 0; kind < 3; ++kind) {
      std::vector<uint8_t> t(n);
      for (size_t k = 0; k < n; ++k)
        t[k] = kind == 0 ? uint8_t(rng()) : kind == 1 ? uint8_t(7) : uint8_t(rng() % 2);
      std::vector<uint8_t> coded(n + 129);
      coded.resize(shiftstack::stream::detail::rle_runs(t.data(), n, coded.data(), n + 129));
      std::vector<uint8_t> want = t;
      shiftstack::stream::detail::undo_predictor(want.data(), want.size());
      ASSERT_TRUE(dec.unrle(coded.data(), coded.size(), n, out)) << n << " " << dec.why();
      ASSERT_EQ(out, want) << "n = " << n << ", kind " << kind;
      ASSERT_FALSE(dec.unrle(coded.data(), coded.size(), n + 1, out)) << "short of the size";
      if (n > 1) {
        ASSERT_FALSE(dec.unrle(coded.data(), coded.size(), n - 1, out)) << "past it";
      }
      ASSERT_FALSE(dec.unrle(coded.data(), coded.size() - 1, n, out)) << "cut";
    }
  std::vector<uint8_t> lit(129);
  lit[0] = 0x80;  // -128: 128 bytes as they are
  for (size_t k = 1; k < lit.size(); ++k) lit[k] = uint8_t(k);
  ASSERT_TRUE(dec.unrle(lit.data(), lit.size(), 128, out)) << dec.why();
  std::vector<uint8_t> want(lit.begin() + 1, lit.end());
  shiftstack::stream::detail::undo_predictor(want.data(), want.size());
  EXPECT_EQ(out, want);
  const uint8_t run_without_byte[] = {5};
  EXPECT_FALSE(dec.unrle(run_without_byte, 1, 6, out));
  EXPECT_EQ(dec.why(), "RLE data ends inside a run");
}

// The writer's RLE chunks are the bytes OpenEXR writes for the same pixels (Imf::OutputFile,
// its own encoder; compared chunk by chunk, raw), and OpenEXR decodes them to the same bits.
TEST(PassIo, RleChunksAreTheBytesOpenExrWrites) {
  testutil::TempDir dir;
  const int W = 301, H = 23;
  std::mt19937 rng(4);
  std::vector<float> px(size_t(W) * H * 3);
  for (int c = 0; c < 3; ++c)
    for (int y = 0; y < H; ++y)
      for (int x = 0; x < W; ++x) {
        float& v = px[(size_t(c) * H + size_t(y)) * W + size_t(x)];
        v = x < 100   ? 0.0f                                                // runs
            : x < 200 ? float(x / 7) * 0.5f + float(c)                      // steps
                      : std::uniform_real_distribution<float>(0, 2)(rng);   // noise
        if (y == 5) v = 1.0f;                                               // all runs
        if (y == 17) v = std::uniform_real_distribution<float>(0, 2)(rng);  // stored raw
      }
  const char* names[] = {"B", "G", "R"};  // the file's (sorted) channel order
  {
    ExrWriter w(dir / "ours.exr", W, H, {"B", "G", "R"}, Compression::Rle, {});
    const float* planes[3] = {px.data(), px.data() + size_t(W) * H, px.data() + 2 * size_t(W) * H};
    w.write_rows(0, 11, planes, W);
    const float* rest[3] = {planes[0] + 11 * W, planes[1] + 11 * W, planes[2] + 11 * W};
    w.write_rows(11, H, rest, W);
    w.commit();
  }
  {
    Imf::Header h(W, H);
    h.compression() = Imf::RLE_COMPRESSION;
    Imf::FrameBuffer fb;
    for (int c = 0; c < 3; ++c) {
      h.channels().insert(names[c], Imf::Channel(Imf::FLOAT));
      fb.insert(names[c], Imf::Slice(Imf::FLOAT, (char*)(px.data() + size_t(c) * W * H),
                                     sizeof(float), sizeof(float) * W));
    }
    Imf::OutputFile out((dir / "imf.exr").c_str(), h);
    out.setFrameBuffer(fb);
    out.writePixels(H);
  }
  auto chunks = [&](const std::string& path) {
    exr_context_t ctx = nullptr;
    exr_context_initializer_t init = EXR_DEFAULT_CONTEXT_INITIALIZER;
    EXPECT_EQ(exr_start_read(&ctx, path.c_str(), &init), EXR_ERR_SUCCESS) << path;
    std::vector<std::vector<uint8_t>> all;
    for (int y = 0; y < H; ++y) {
      exr_chunk_info_t ci;
      EXPECT_EQ(exr_read_scanline_chunk_info(ctx, 0, y, &ci), EXR_ERR_SUCCESS);
      std::vector<uint8_t> b(ci.packed_size);
      EXPECT_EQ(exr_read_chunk(ctx, 0, &ci, b.data()), EXR_ERR_SUCCESS);
      all.push_back(b);
    }
    exr_finish(&ctx);
    return all;
  };
  const auto ours = chunks(dir / "ours.exr"), imf = chunks(dir / "imf.exr");
  int raw = 0, shrunk = 0;
  for (int y = 0; y < H; ++y) {
    ASSERT_EQ(ours[size_t(y)], imf[size_t(y)]) << "row " << y;
    (ours[size_t(y)].size() < size_t(W) * 12 ? shrunk : raw) += 1;
  }
  EXPECT_GT(shrunk, 0);
  EXPECT_GT(raw, 0);
  Imf::InputFile in((dir / "ours.exr").c_str());
  std::vector<float> got(px.size(), -1.0f);
  Imf::FrameBuffer fb;
  for (int c = 0; c < 3; ++c)
    fb.insert(names[c], Imf::Slice(Imf::FLOAT, (char*)(got.data() + size_t(c) * W * H),
                                   sizeof(float), sizeof(float) * W));
  in.setFrameBuffer(fb);
  in.readPixels(0, H - 1);
  ASSERT_EQ(std::memcmp(got.data(), px.data(), px.size() * sizeof(float)), 0);
}

// The channels other tools' files have, ours without the diffuse one.
const std::vector<std::string> kOtherToolsNames = {
    "R", "G", "B", "Z", "N.X", "N.Y", "N.Z", "albedo.R", "albedo.G", "albedo.B"};

// dst[k] for each channel k that h found under the name names[c]: plane c of `got`.
void planes_by_name(const PassHeader& h, const std::vector<std::string>& names,
                    std::vector<float>& got, size_t plane, float* dst[kNumChannels]) {
  for (size_t c = 0; c < names.size(); ++c)
    for (int k = 0; k < kNumChannels; ++k)
      if (h.channels.has(channel_at(k)) && h.names[k] == names[c]) dst[k] = got.data() + c * plane;
}

// Files of other tools: FLOAT colour beside HALF depth, normals and albedo (as Blender and
// compositors write AOVs), in scanlines or in tiles (as many renderers write them; tiles that do
// not divide the image, one level or mipmapped), take the direct path in every codec it serves
// (Core reads the chunks, exr_chunk.h inflates or expands them and converts HALF to float), PIZ
// through Imf::InputFile: every row range gives the values Imf::InputFile itself gives, and the
// plan counts no more than for the same scanline file all FLOAT: a chunk's buffers at the size
// it is stored at (2 bytes a HALF value, a tile's width), which the buffers lent to the reader
// never outgrow.
TEST(PassIo, OtherToolsFilesTakeTheDirectPathInEveryCodec) {
  testutil::TempDir dir;
  const int W = 1100, H = 45;  // wider than the decoder's 512-value pieces of a HALF row
  const std::vector<std::string>& names = kOtherToolsNames;
  const size_t C = names.size(), plane = size_t(W) * H;
  std::vector<float> px(C * plane);
  std::mt19937 rng(3);
  std::uniform_real_distribution<float> u(-4, 4);
  const float special[] = {0.0f, -0.0f, 6e-8f, -3e-5f, 65504.0f, 1e-3f, 0.5f, 1.0f};
  for (size_t c = 0; c < C; ++c)
    for (int y = 0; y < H; ++y)
      for (int x = 0; x < W; ++x) {
        // runs in every third row (ZIP and RLE shrink those chunks), noise and specials elsewhere
        float v = y % 3 == 0 ? float(c) + 0.25f * float(x / 64) : u(rng);
        if (y % 7 == 1 && x % 5 == 0) v = special[size_t(x / 5) % 8];
        px[c * plane + size_t(y) * W + x] = c >= 3 ? float(half(v)) : v;
      }
  std::vector<half> hp(px.size());
  for (size_t i = 0; i < px.size(); ++i) hp[i] = half(px[i]);
  // tiles: 0 scanlines; else width x height and level mode
  struct Layout {
    int tw, th;
    Imf::LevelMode level;
  };
  const Layout layouts[] = {
      {0, 0, Imf::ONE_LEVEL}, {32, 16, Imf::ONE_LEVEL}, {100, 7, Imf::MIPMAP_LEVELS}};
  auto write = [&](const std::string& path, Imf::Compression comp, bool halves, Layout t) {
    Imf::Header h(W, H);
    h.compression() = comp;
    Imf::FrameBuffer fb;
    for (size_t c = 0; c < C; ++c) {
      const Imf::PixelType type = halves && c >= 3 ? Imf::HALF : Imf::FLOAT;
      h.channels().insert(names[c], Imf::Channel(type));
      char* base =
          type == Imf::HALF ? (char*)(hp.data() + c * plane) : (char*)(px.data() + c * plane);
      const size_t sz = type == Imf::HALF ? sizeof(half) : sizeof(float);
      fb.insert(names[c], Imf::Slice(type, base, sz, sz * W));
    }
    if (t.tw == 0) {
      Imf::OutputFile out(path.c_str(), h);
      out.setFrameBuffer(fb);
      out.writePixels(H);
      return;
    }
    h.setTileDescription(Imf::TileDescription(t.tw, t.th, t.level, Imf::ROUND_UP));
    Imf::TiledOutputFile out(path.c_str(), h);
    out.setFrameBuffer(fb);
    out.writeTiles(0, out.numXTiles(0) - 1, 0, out.numYTiles(0) - 1, 0);
    for (int l = 1; l < out.numLevels(); ++l) {  // the smaller levels: any values will do
      std::vector<float> f(size_t(out.levelWidth(l)) * out.levelHeight(l), 0.5f);
      std::vector<half> g(f.size(), half(0.5f));
      Imf::FrameBuffer lf;
      for (size_t c = 0; c < C; ++c) {
        const bool hc = halves && c >= 3;
        lf.insert(names[c],
                  Imf::Slice(hc ? Imf::HALF : Imf::FLOAT, hc ? (char*)g.data() : (char*)f.data(),
                             hc ? sizeof(half) : sizeof(float),
                             (hc ? sizeof(half) : sizeof(float)) * out.levelWidth(l)));
      }
      out.setFrameBuffer(lf);
      out.writeTiles(0, out.numXTiles(l) - 1, 0, out.numYTiles(l) - 1, l);
    }
  };
  const ChannelSet every = ChannelSet::all();
  for (const Layout& t : layouts)
    for (Imf::Compression comp : {Imf::NO_COMPRESSION, Imf::RLE_COMPRESSION, Imf::ZIPS_COMPRESSION,
                                  Imf::ZIP_COMPRESSION, Imf::PIZ_COMPRESSION}) {
      const std::string tag =
          std::to_string(t.tw) + "x" + std::to_string(t.th) + "_" + std::to_string(int(comp));
      const std::string hpath = dir / ("half" + tag + ".exr"), fpath = dir / "float.exr";
      write(hpath, comp, true, t);
      write(fpath, comp, false, Layout{0, 0, Imf::ONE_LEVEL});
      const PassHeader h = read_pass_header(hpath), f = read_pass_header(fpath);
      EXPECT_EQ(h.tiled, t.tw > 0) << hpath;
      EXPECT_EQ(h.chunk_direct, comp != Imf::PIZ_COMPRESSION) << hpath;
      if (t.tw == 0 || t.th <= f.chunk_lines) {
        EXPECT_LE(BandCache::bytes_for({h}, every, 3, 16, 1),
                  BandCache::bytes_for({f}, every, 3, 16, 1))
            << hpath;
      }
      // a chunk's buffers as stored: the HALF channels' 2 bytes, a tile's width
      EXPECT_EQ(h.chunk_width, t.tw > 0 ? t.tw : W) << hpath;
      EXPECT_EQ(h.chunk_pixel_bytes, int(3 * 4 + (C - 3) * 2)) << hpath;
      EXPECT_EQ(f.chunk_pixel_bytes, int(C * 4));
      if (h.chunk_direct) {
        EXPECT_EQ(ChunkBuffers::bytes_for(h),
                  2 * size_t(h.chunk_lines) * size_t(h.chunk_width) * size_t(h.chunk_pixel_bytes))
            << hpath;
      }
      // the oracle: Imf::InputFile's own HALF to FLOAT
      std::vector<float> want(px.size());
      {
        Imf::InputFile in(hpath.c_str());
        Imf::FrameBuffer fb;
        for (size_t c = 0; c < C; ++c)
          fb.insert(names[c], Imf::Slice(Imf::FLOAT, (char*)(want.data() + c * plane),
                                         sizeof(float), sizeof(float) * W));
        in.setFrameBuffer(fb);
        in.readPixels(0, H - 1);
      }
      ASSERT_TRUE(want == px) << hpath;
      PassReader r(h);
      for (auto [y0, y1] :
           {std::pair{0, H}, std::pair{3, 20}, std::pair{17, 18}, std::pair{31, H}}) {
        std::vector<float> got(C * plane, -1.0f);
        float* dst[kNumChannels] = {};
        planes_by_name(h, names, got, plane, dst);
        // (every channel but the diffuse one, which other renderers do not write)
        for (int k = 0; k < kNumChannels; ++k)
          ASSERT_EQ(dst[k] != nullptr, channel_at(k) != Channel::Diffuse) << k;
        // the chunk buffers lent to the reader (as the band cache's lanes lend them) grow to no
        // more than the plan counts
        ChunkBuffers lent;
        r.read_rows(y0, y1, every, dst, size_t(W), h.chunk_direct ? &lent : nullptr);
        EXPECT_LE(lent.packed.capacity() + lent.inflated.capacity(), ChunkBuffers::bytes_for(h))
            << hpath << " reading rows " << y0 << ".." << y1;
        for (size_t c = 0; c < C; ++c)
          for (int y = y0; y < y1; ++y)
            for (int x = 0; x < W; ++x)
              ASSERT_EQ(got[c * plane + size_t(y - y0) * W + x],
                        want[c * plane + size_t(y) * W + x])
                  << hpath << " channel " << names[c] << " at " << x << "," << y << " reading rows "
                  << y0 << ".." << y1;
      }
    }
}

// f() throws an Error of one line that names `path` and says `why`.
template <class F>
void expect_one_line_error(F&& f, const std::string& path, const std::string& why) {
  std::string msg;
  try {
    f();
  } catch (const Error& e) {
    msg = e.what();
  }
  EXPECT_NE(msg.find(path), std::string::npos) << msg;
  EXPECT_NE(msg.find(why), std::string::npos) << msg;
  EXPECT_EQ(msg.find('\n'), std::string::npos) << msg;
}

// The memory plan counts a direct file's chunk at the size its header says (a tile's width, 2
// bytes a HALF value): a file replaced between the header's reading and its reader's opening by
// one whose chunks are wider or hold more bytes is refused, not read into buffers the plan did
// not count.
TEST(PassIo, AFileWhoseChunksOutgrewItsHeaderIsRefused) {
  testutil::TempDir dir;
  const int W = 40, H = 20;
  const std::vector<std::string>& names = kOtherToolsNames;
  auto write = [&](const std::string& path, Imf::PixelType aovs, int tile_w) {
    Imf::Header h(W, H);
    h.compression() = Imf::ZIP_COMPRESSION;
    h.setTileDescription(Imf::TileDescription(tile_w, 16));  // 16 lines: the chunks' count
    std::vector<float> f(size_t(W) * H, 0.5f);
    std::vector<half> g(f.size(), half(0.5f));
    Imf::FrameBuffer fb;
    for (size_t c = 0; c < names.size(); ++c) {
      const Imf::PixelType t = c >= 4 ? aovs : Imf::FLOAT;
      h.channels().insert(names[c], Imf::Channel(t));
      fb.insert(names[c], t == Imf::HALF ? Imf::Slice(Imf::HALF, (char*)g.data(), sizeof(half),
                                                      sizeof(half) * W)
                                         : Imf::Slice(Imf::FLOAT, (char*)f.data(), 4, 4 * W));
    }
    Imf::TiledOutputFile out(path.c_str(), h);
    out.setFrameBuffer(fb);
    out.writeTiles(0, out.numXTiles() - 1, 0, out.numYTiles() - 1);
  };
  const std::string path = dir / "pass.exr";
  write(path, Imf::HALF, 16);
  const PassHeader h = read_pass_header(path);
  ASSERT_TRUE(h.chunk_direct);
  EXPECT_EQ(h.chunk_width, 16);
  EXPECT_NO_THROW(PassReader{h});
  for (auto [aovs, tile_w] : {std::pair{Imf::FLOAT, 16}, std::pair{Imf::HALF, 32}}) {
    write(path, aovs, tile_w);
    expect_one_line_error([&] { PassReader r(h); }, path,
                          "the file changed since its header was read");
  }
}

// A multi-part file (colour in one part, the AOVs in others, as compositors and some renderers
// write them) is read part by part, each through the path its layout takes: PIZ through
// Imf::InputPart, uncompressed FLOAT lines with preadv (their leaders carry the part's number),
// ZIP / RLE scanlines and ZIP tiles of HALF channels straight into the rows; every row range the
// values written, with and without lent chunk buffers. A file with a deep part too is refused.
TEST(PassIo, MultiPartFilesAreReadPartByPart) {
  testutil::TempDir dir;
  const int W = 70, H = 37;
  const std::vector<std::string>& names = kOtherToolsNames;
  const size_t C = names.size(), plane = size_t(W) * H;
  std::vector<float> px(C * plane);
  std::mt19937 rng(11);
  std::uniform_real_distribution<float> u(-4, 4);
  for (size_t i = 0; i < px.size(); ++i) px[i] = (i / 97) % 3 == 0 ? float(i / plane) : u(rng);
  auto planes = [&](size_t c0, size_t c1) {
    std::vector<const float*> p;
    for (size_t c = c0; c < c1; ++c) p.push_back(px.data() + c * plane);
    return p;
  };
  auto names_of = [&](size_t c0, size_t c1) {
    return std::vector<std::string>(names.begin() + long(c0), names.begin() + long(c1));
  };
  struct Case {
    Imf::Compression beauty, geometry, shading;
    bool direct;  // every part on the direct path (the plan lends chunk buffers then)
  };
  for (const Case k :
       {Case{Imf::PIZ_COMPRESSION, Imf::NO_COMPRESSION, Imf::ZIP_COMPRESSION, false},
        Case{Imf::ZIP_COMPRESSION, Imf::RLE_COMPRESSION, Imf::ZIP_COMPRESSION, true},
        Case{Imf::ZIPS_COMPRESSION, Imf::PIZ_COMPRESSION, Imf::RLE_COMPRESSION, false}}) {
    const std::string path = dir / ("parts" + std::to_string(int(k.beauty)) + ".exr");
    std::vector<testutil::ExrPart> parts(4);
    parts[0] = {"rgba", names_of(0, 3), planes(0, 3), k.beauty};
    parts[1] = {"geometry", names_of(3, 7), planes(3, 7), k.geometry};
    parts[2] = {"shading", names_of(7, 10), planes(7, 10), k.shading};
    parts[2].half_from = 0;  // HALF tiles
    parts[2].tile_w = 16;
    parts[2].tile_h = 8;
    // a deep part beside them: the file refused in one line (OpenEXRCore 3.1 refuses it)
    parts[3] = {"deep", names_of(0, 4), planes(4, 8), Imf::ZIPS_COMPRESSION};
    parts[3].deep = true;
    testutil::write_multipart_exr(path, W, H, parts);
    expect_one_line_error([&] { read_pass_header(path); }, path, "deep and flat parts");
    parts.pop_back();
    testutil::write_multipart_exr(path, W, H, parts);
    const PassHeader h = read_pass_header(path);
    EXPECT_EQ(h.channels, [] {
      ChannelSet s = ChannelSet::all();
      s.remove(ChannelGroup::Diffuse);
      return s;
    }()) << path;
    EXPECT_EQ(h.data_window, Region::of_size(W, H));
    EXPECT_EQ(h.part_channels.size(), C);
    EXPECT_EQ(h.part_channels.at("N.Y"), (std::pair<int, std::string>{1, "N.Y"}));
    EXPECT_EQ(h.file_channels, int(C));
    EXPECT_EQ(h.chunk_direct, k.direct) << path;
    EXPECT_TRUE(h.tiled);
    EXPECT_GE(h.chunk_lines, 8);
    PassReader r(h);
    ChunkBuffers lent;
    for (const bool lend : {false, true})
      for (auto [y0, y1] :
           {std::pair{0, H}, std::pair{3, 20}, std::pair{17, 18}, std::pair{31, H}}) {
        std::vector<float> got(C * plane, -1.0f);
        float* dst[kNumChannels] = {};
        planes_by_name(h, names, got, plane, dst);
        r.read_rows(y0, y1, h.channels, dst, size_t(W), lend && h.chunk_direct ? &lent : nullptr);
        for (size_t c = 0; c < C; ++c)
          for (int y = y0; y < y1; ++y)
            for (int x = 0; x < W; ++x) {
              const float v = px[c * plane + size_t(y) * W + x];
              ASSERT_EQ(got[c * plane + size_t(y - y0) * W + x], c >= 7 ? float(half(v)) : v)
                  << path << " " << names[c] << " at " << x << "," << y << " rows " << y0 << ".."
                  << y1 << (lend ? " lent" : "");
            }
      }
    // by name too, one absent (zeros)
    std::vector<float> a(plane * 2, -1.0f);
    float* two[2] = {a.data(), a.data() + plane};
    r.read_named_rows(0, H, {"albedo.G", "no.such"}, two, size_t(W));
    for (size_t i = 0; i < plane; ++i) {
      ASSERT_EQ(a[i], float(half(px[8 * plane + i])));
      ASSERT_EQ(a[plane + i], 0.0f);
    }
  }
}

// Names two parts share are known by "part.name" (a channel map picks them), a part of another
// data window among those read is refused, and so is a truncated file: in one line naming the
// file and the reason; parts whose channels are not used may have any window.
TEST(PassIo, MultiPartSharedNamesDataWindowsAndTruncation) {
  testutil::TempDir dir;
  const int W = 24, H = 18;
  std::vector<float> beauty(size_t(W) * H * 3), diffuse(beauty.size()), z(size_t(W) * H);
  for (size_t i = 0; i < beauty.size(); ++i) {
    beauty[i] = float(i);
    diffuse[i] = -float(i);
  }
  for (size_t i = 0; i < z.size(); ++i) z[i] = 1.0f + float(i % 7);
  const size_t P = size_t(W) * H;
  const std::vector<std::string> rgb = {"R", "G", "B"};
  auto thirds = [&](const std::vector<float>& v) {
    return std::vector<const float*>{v.data(), v.data() + P, v.data() + 2 * P};
  };
  const std::string shared = dir / "shared.exr";
  testutil::write_multipart_exr(
      shared, W, H, {{"beauty", rgb, thirds(beauty)}, {"diffuse", rgb, thirds(diffuse)}});
  // "R" alone names no channel: refused, the names to map given
  expect_one_line_error([&] { read_pass_header(shared); }, shared,
                        "beauty.B, beauty.G, beauty.R, diffuse.B");
  const ChannelMap map = {{"R", "diffuse.R"}, {"G", "diffuse.G"}, {"B", "diffuse.B"}};
  const PassHeader h = read_pass_header(shared, &map);
  ASSERT_TRUE(h.channels.has(Channel::R) && h.channels.has(Channel::B));
  EXPECT_EQ(h.names[int(Channel::R)], "diffuse.R");
  const PlanarImage img = testutil::read_pass(h, ChannelSet::of_groups({ChannelGroup::Color}));
  for (size_t i = 0; i < P; ++i) {
    ASSERT_EQ(img.plane(Channel::R)[i], diffuse[i]);
    ASSERT_EQ(img.plane(Channel::B)[i], diffuse[2 * P + i]);
  }
  // depth in a part of other pixels: refused; a part of other pixels whose channels are not
  // used (a matte) is not read
  const std::string windows = dir / "windows.exr", matte = dir / "matte.exr";
  std::vector<testutil::ExrPart> parts = {{"beauty", rgb, thirds(beauty)},
                                          {"depth", {"Z"}, {z.data()}}};
  parts[1].data_window = Imath::Box2i({2, 3}, {10, 12});
  testutil::write_multipart_exr(windows, W, H, parts);
  expect_one_line_error([&] { read_pass_header(windows); }, windows, "data window");
  parts[1].channels = {"matte.A"};
  testutil::write_multipart_exr(matte, W, H, parts);
  const PassHeader m = read_pass_header(matte);
  EXPECT_EQ(m.data_window, Region::of_size(W, H));
  EXPECT_TRUE(m.channels.has(Channel::G));
  EXPECT_EQ(testutil::read_pass(m, m.channels).plane(Channel::G)[5], beauty[P + 5]);
  // truncated: refused when its header is read or its rows are
  const std::string cut = dir / "cut.exr";
  testutil::write_multipart_exr(cut, W, H,
                                {{"beauty", rgb, thirds(beauty), Imf::NO_COMPRESSION},
                                 {"depth", {"Z"}, {z.data()}, Imf::NO_COMPRESSION}});
  fs::resize_file(cut, fs::file_size(cut) * 3 / 5);
  expect_one_line_error(
      [&] {
        const PassHeader c = read_pass_header(cut);
        testutil::read_pass(c, c.channels);
      },
      cut, "");
}

// Every HALF value converts to the float Imath gives (NaNs to NaNs), with F16C and without.
TEST(PassIo, HalfToFloatIsImathsForEveryValue) {
  std::vector<uint16_t> all(65536);
  for (size_t i = 0; i < all.size(); ++i) all[i] = uint16_t(i);
  std::vector<float> a(all.size()), b(all.size());
  // odd offsets and lengths: the vector loop's tail too
  shiftstack::stream::detail::half_to_float(all.data(), 3, a.data());
  shiftstack::stream::detail::half_to_float(all.data() + 3, all.size() - 3, a.data() + 3);
  shiftstack::stream::detail::half_to_float_scalar(all.data(), all.size(), b.data());
  for (size_t i = 0; i < all.size(); ++i) {
    half h;
    h.setBits(uint16_t(i));
    const float want = float(h);
    if (std::isnan(want)) {
      ASSERT_TRUE(std::isnan(a[i]) && std::isnan(b[i])) << i;
      continue;
    }
    uint32_t wb, ab, bb;
    std::memcpy(&wb, &want, 4);
    std::memcpy(&ab, &a[i], 4);
    std::memcpy(&bb, &b[i], 4);
    ASSERT_EQ(ab, wb) << "half bits " << i;
    ASSERT_EQ(bb, wb) << "half bits " << i << " (scalar)";
  }
}

// The band cache decodes its passes in `lanes` lanes, each lending one set of chunk buffers to
// the ZIP readers it serves: the rows are the same whatever the number of lanes, and each lane
// beyond the first costs exactly one chunk's buffers in the plan (readers that keep their own,
// PIZ here, cost the same in any number of lanes). The same rows in rings of whole chunks and in
// rings of the rows needed alone (the ZIP passes then read chunks in part).
TEST(PassIo, BandCacheGivesTheSameRowsInAnyNumberOfDecodingLanes) {
  testutil::TempDir dir;
  const int W = 37, H = 53, radius = 3, band = 8;
  const PassMeta m = test_meta(W, H);
  std::vector<PlanarImage> imgs;
  std::vector<PassHeader> zip, piz, all;
  for (int j = 0; j < 4; ++j) {
    imgs.push_back(random_image(W, H, 20 + j));
    if (j % 2)  // a run of equal values in every other row: ZIP shrinks (and inflates) those
      for (int c = 0; c < kNumChannels; ++c)
        for (int y = 0; y < H; y += 2) std::fill_n(imgs.back().row(channel_at(c), y), W, float(c));
    const bool z = j < 3;
    const std::string path = dir / ("p" + std::to_string(j) + ".exr");
    write_pass(path, m, imgs.back(), z ? Compression::Zip : Compression::Piz, 9);
    all.push_back(read_pass_header(path));
    (z ? zip : piz).push_back(all.back());
  }
  ASSERT_TRUE(zip[0].chunk_direct);
  ASSERT_FALSE(piz[0].chunk_direct);
  const ChannelSet every = ChannelSet::all();
  const size_t lent = ChunkBuffers::bytes_for(zip[0]);
  for (int l = 2; l <= 4; ++l)
    EXPECT_EQ(BandCache::bytes_for(all, every, radius, band, l),
              BandCache::bytes_for(all, every, radius, band, 1) + size_t(l - 1) * lent);
  EXPECT_EQ(BandCache::bytes_for(piz, every, radius, band, 2),
            BandCache::bytes_for(piz, every, radius, band, 1));
  // More lanes than passes hold no more than one lane per pass.
  EXPECT_EQ(BandCache::bytes_for(zip, every, radius, band, 9),
            BandCache::bytes_for(zip, every, radius, band, 3));
  const std::vector<PassShift> shifts(all.size());
  // Rings of the rows needed alone (where memory is short of whole chunks: the ZIP passes', read
  // in part; the PIZ pass keeps its chunks whole) are smaller and hold the same rows.
  EXPECT_LT(BandCache::bytes_for(all, every, radius, band, 1, false),
            BandCache::bytes_for(all, every, radius, band, 1));
  EXPECT_EQ(BandCache::bytes_for(piz, every, radius, band, 1, false),
            BandCache::bytes_for(piz, every, radius, band, 1));
  // Rings of its own, then rings from a pool: each cache after the first takes the rings the one
  // before gave back, still holding its rows from the bottom of the image; whole chunks, then
  // rows alone.
  BlockPool pool, rows_pool;
  for (int lanes : {1, 2, 3, 4, -1, -2, -3, -4, 10, 20, 30, 40, -10, -20, -30, -40}) {
    const bool whole = std::abs(lanes) < 10;
    const int l = whole ? std::abs(lanes) : std::abs(lanes) / 10;
    BandCache cache(all, shifts, every, radius, band, l,
                    lanes < 0 ? (whole ? &pool : &rows_pool) : nullptr, 1.0f, whole);
    EXPECT_EQ(cache.bytes(), BandCache::bytes_for(all, every, radius, band, l, whole));
    for (int y0 = 0; y0 < H; y0 += band) {
      const int y1 = std::min(H, y0 + band);
      cache.load(y0, y1);
      const auto views = cache.views();
      for (size_t j = 0; j < all.size(); ++j)
        for (int c = 0; c < kNumChannels; ++c)
          for (int y = std::max(0, y0 - radius); y < std::min(H, y1 + radius); ++y)
            for (int x = 0; x < W; ++x)
              ASSERT_EQ(views[j].at(channel_at(c), x, y), imgs[j].at(channel_at(c), x, y))
                  << lanes << " lanes, pass " << j << " channel " << c << " at " << x << "," << y;
    }
  }
  EXPECT_EQ(pool.allocations(), 4);  // one ring per pass, taken again by every later cache
  EXPECT_EQ(rows_pool.allocations(), 4);
  size_t rings = 0, rows_rings = 0;
  for (size_t b : BandCache::block_sizes(all, every, radius, band)) rings += block_footprint(b);
  for (size_t b : BandCache::block_sizes(all, every, radius, band, false))
    rows_rings += block_footprint(b);
  EXPECT_EQ(pool.kept_bytes(), rings);
  EXPECT_EQ(rows_pool.kept_bytes(), rows_rings);
  // A reader decodes in the buffers it is lent (and in its own without them), the same values.
  PassReader r(zip[1]);
  ChunkBuffers buffers;
  std::vector<float> a(size_t(kNumChannels) * W * H), b(a.size());
  float* da[kNumChannels] = {};
  float* db[kNumChannels] = {};
  for (int c = 0; c < kNumChannels; ++c) {
    da[c] = a.data() + size_t(c) * W * H;
    db[c] = b.data() + size_t(c) * W * H;
  }
  r.read_rows(0, H, every, da, size_t(W), &buffers);
  EXPECT_GT(buffers.inflated.size(), 0u);
  EXPECT_LE(buffers.packed.capacity() + buffers.inflated.capacity(), lent);
  r.read_rows(0, H, every, db, size_t(W));
  EXPECT_TRUE(a == b);
}

// The band cache counts the colour samples that are not finite and those that are negative as it
// reads them (the sweep's report of bad input): every one once, over bands and wide rows, the
// feature channels not counted.
TEST(PassIo, BandCacheCountsNonFiniteAndNegativeColourSamples) {
  testutil::TempDir dir;
  const int W = 301, H = 40;
  const PassMeta m = test_meta(W, H);
  PlanarImage img(Region::of_size(W, H), ChannelSet::all());
  long bad = 0, neg = 0;
  for (int c = 0; c < kNumChannels; ++c)
    for (int i = 0; i < W * H; ++i) {
      const bool colour =
          channel_at(c) == Channel::R || channel_at(c) == Channel::G || channel_at(c) == Channel::B;
      float v = 0.5f + float(i % 7);
      if (i % 97 == c) v = NAN;
      if (i % 101 == c) v = i % 2 ? INFINITY : -INFINITY;
      if (i % 13 == c && std::isfinite(v)) v = -0.25f;
      if (i % 211 == 5) v = -0.0f;  // not negative
      img.plane(channel_at(c))[i] = v;
      if (colour) {
        bad += !std::isfinite(v);
        neg += v < 0.0f;
      }
    }
  ASSERT_GT(bad, 0);
  ASSERT_GT(neg, bad);
  for (Compression comp : {Compression::None, Compression::Zip}) {
    const std::string path = dir / (std::string(compression_name(comp)) + ".exr");
    write_pass(path, m, img, comp, 16);
    const std::vector<PassHeader> h{read_pass_header(path)};
    BandCache cache(h, std::vector<PassShift>(1), ChannelSet::all(), 2, 8, 1, nullptr);
    for (int y0 = 0; y0 < H; y0 += 8) cache.load(y0, std::min(H, y0 + 8));
    EXPECT_EQ(cache.nonfinite_samples(), bad) << compression_name(comp);
    EXPECT_EQ(cache.negative_samples(), neg) << compression_name(comp);
    EXPECT_EQ(cache.nonfinite_samples(0), bad) << compression_name(comp);  // its one pass's
    EXPECT_EQ(cache.negative_samples(0), neg) << compression_name(comp);
  }
}

TEST(PassIo, BlockPoolKeepsTheBlocksTheNextSweepTakesAndFreesTheRest) {
  EXPECT_EQ(block_footprint(1000), 1000u);
  EXPECT_EQ(block_footprint((8u << 20) + 1), 10u << 20);  // 8 MiB and more: whole 2 MiB pages
  BlockPool pool;
  void* a = nullptr;
  {
    BlockPool::Lease x = pool.take(1000), y = pool.take(1000), z = pool.take(5000);
    a = x.get();
    std::memset(x.get(), 1, 1000);
    std::memset(z.get(), 2, 5000);
    EXPECT_EQ(pool.kept_bytes(), 0u);
    BlockPool::Lease moved = std::move(y);
    EXPECT_EQ(y.get(), nullptr);
    EXPECT_EQ(moved.bytes(), 1000u);
  }
  EXPECT_EQ(pool.allocations(), 3);
  EXPECT_EQ(pool.kept_bytes(), 7000u);
  {  // exactly the size asked for, or new
    BlockPool::Lease x = pool.take(5000), y = pool.take(4000);
    EXPECT_EQ(static_cast<unsigned char*>(x.get())[4999], 2);
    EXPECT_EQ(pool.allocations(), 4);
  }
  // reserve keeps one block per size listed (a multiset) and frees the others
  pool.reserve({1000, 4000, 123});
  EXPECT_EQ(pool.kept_bytes(), 5000u);
  {
    BlockPool::Lease x = pool.take(1000);
    EXPECT_EQ(pool.allocations(), 4);
    EXPECT_TRUE(x.get() == a || pool.kept_bytes() == 4000u);
    BlockPool::Lease own = BlockPool::own(64);  // no pool keeps it
    EXPECT_EQ(pool.kept_bytes(), 4000u);
  }
  EXPECT_EQ(pool.kept_bytes(), 5000u);
  pool.release();
  EXPECT_EQ(pool.kept_bytes(), 0u);
  PooledArray<float> f;
  f.assign(&pool, 10, 0.5f);
  EXPECT_EQ(f.size(), 10u);
  EXPECT_EQ(f[9], 0.5f);
  f.assign(&pool, 10, 0.25f);  // gives its block back and takes it again
  EXPECT_EQ(pool.allocations(), 5);
  EXPECT_EQ(f[0], 0.25f);
}

TEST(PassIo, AtomicFileWithWritebackHintsCommitsWhatWasWritten) {
  testutil::TempDir dir;
  const std::string path = dir / "out.bin";
  std::ofstream(path) << "old";
  std::string data(size_t(7) << 20, '\0');
  for (size_t i = 0; i < data.size(); ++i) data[i] = char(i * 2654435761u >> 24);
  {
    AtomicFile af(path);
    af.start_writeback();  // before the temp file exists: nothing to do, no error
    std::FILE* f = std::fopen(af.temp_path().c_str(), "wb");
    ASSERT_NE(f, nullptr);
    for (size_t at = 0; at < data.size(); at += size_t(1) << 20) {  // 1 MiB at a time
      ASSERT_EQ(std::fwrite(data.data() + at, 1, size_t(1) << 20, f), size_t(1) << 20);
      std::fflush(f);
      af.start_writeback();
    }
    std::fclose(f);
    EXPECT_EQ(testutil::read_file(path), "old");  // not in place before commit
    af.commit();
  }
  EXPECT_TRUE(testutil::read_file(path) == data);
  {  // not committed: the temp file goes, the old content stays
    AtomicFile af(path);
    std::ofstream(af.temp_path()) << "new";
    af.start_writeback();
  }
  EXPECT_TRUE(testutil::read_file(path) == data);
  EXPECT_EQ(std::distance(fs::directory_iterator(dir.path()), fs::directory_iterator{}), 1);
}

TEST(PassIo, HuffmanLengthsAreCompleteCodesWithinTheirLimit) {
  std::mt19937 rng(5);
  for (int trial = 0; trial < 200; ++trial) {
    const int n = trial % 3 == 0 ? 19 : 257, limit = n == 19 ? 7 : 15;
    std::vector<uint32_t> counts(static_cast<size_t>(n), 0);
    const int used = 1 + int(rng() % uint32_t(n));
    for (int k = 0; k < used; ++k) {
      const size_t s = rng() % size_t(n);
      // Fibonacci-like counts on some trials: the unlimited Huffman tree would be too deep
      counts[s] = trial % 2 ? uint32_t(1u << (k % 30)) : 1 + rng() % 1000;
    }
    std::vector<uint8_t> len(static_cast<size_t>(n));
    detail::huffman_lengths(counts.data(), n, limit, len.data());
    double kraft = 0;
    int nonzero = 0;
    for (int s = 0; s < n; ++s) {
      EXPECT_LE(len[size_t(s)], limit);
      if (counts[size_t(s)]) {
        EXPECT_GT(len[size_t(s)], 0) << trial << " " << s;
      }
      if (len[size_t(s)]) {
        kraft += std::ldexp(1.0, -len[size_t(s)]);
        ++nonzero;
      }
    }
    EXPECT_GE(nonzero, 2) << trial;
    EXPECT_EQ(kraft, 1.0) << trial;  // complete: every inflater takes it
  }
}

TEST(PassIo, PngWriterFilesDecodeToTheirPixels) {
  testutil::TempDir dir;
  std::mt19937 rng(9);
  // noise, one colour (a single byte value after the filter), gradients, a width whose rows
  // exceed a block, bands that cross the blocks
  struct Case {
    int w, h, band, kind;
  };
  for (const Case c : {Case{37, 23, 5, 0}, Case{300, 50, 5, 1}, Case{1, 1, 1, 2}, Case{1, 40, 3, 0},
                       Case{2000, 50, 7, 2}, Case{50000, 3, 2, 0}, Case{64, 64, 64, 3}}) {
    std::vector<unsigned char> px(size_t(c.w) * c.h * 3);
    for (size_t i = 0; i < px.size(); ++i)
      px[i] = c.kind == 0   ? uint8_t(rng())
              : c.kind == 1 ? 77
              : c.kind == 2 ? uint8_t(i / 3 % 251 + i % 3)
                            : uint8_t(rng() % 4 ? 128 : rng());  // sparse noise
    const std::string path = dir / ("t" + std::to_string(c.w) + "x" + std::to_string(c.h) + ".png");
    {
      PngWriter w(path, c.w, c.h, {{"shiftstack:passes", "4"}, {"Software", "shiftstack"}});
      for (int y = 0; y < c.h; y += c.band) {
        const int y1 = std::min(c.h, y + c.band);
        w.write_rows(y, y1, px.data() + size_t(y) * c.w * 3);
      }
      w.commit();
    }
    png_image img{};
    img.version = PNG_IMAGE_VERSION;
    ASSERT_TRUE(png_image_begin_read_from_file(&img, path.c_str())) << path << " " << img.message;
    EXPECT_EQ(int(img.width), c.w);
    EXPECT_EQ(int(img.height), c.h);
    img.format = PNG_FORMAT_RGB;
    std::vector<unsigned char> back(PNG_IMAGE_SIZE(img));
    ASSERT_TRUE(png_image_finish_read(&img, nullptr, back.data(), 0, nullptr)) << img.message;
    EXPECT_TRUE(back == px) << path;
    // every chunk's CRC, by zlib's crc32, and the chunks in order, IEND last
    const std::string bytes = testutil::read_file(path);
    std::string types;
    for (size_t at = 8; at + 12 <= bytes.size();) {
      auto be32 = [&](size_t i) {
        return uint32_t(uint8_t(bytes[i])) << 24 | uint32_t(uint8_t(bytes[i + 1])) << 16 |
               uint32_t(uint8_t(bytes[i + 2])) << 8 | uint32_t(uint8_t(bytes[i + 3]));
      };
      const uint32_t n = be32(at);
      ASSERT_LE(at + 12 + n, bytes.size()) << path;
      const uLong crc = crc32(0, reinterpret_cast<const Bytef*>(bytes.data() + at + 4), n + 4);
      EXPECT_EQ(crc, be32(at + 8 + n)) << path << " " << bytes.substr(at + 4, 4);
      types += bytes.substr(at + 4, 4) + " ";
      at += 12 + n;
    }
    EXPECT_EQ(types.substr(0, 5), "IHDR ") << types;
    EXPECT_EQ(types.substr(types.size() - 5), "IEND ") << types;
    if (c.kind == 1) {  // one colour: runs (45,000 bytes of rows; as literals, 1 bit each at best)
      EXPECT_LT(fs::file_size(path), 45000u / 8 / 4);
    }
  }
}

// A pass whose count or index is out of range (1..kMaxPasses, an index below the count), or
// whose shift is not finite or not within the pixel, or whose seed is not a number, is refused in
// one line naming the file: its
// shifts are computed from the count (a fuzzed count of 1.7e9 strata passes took minutes and GBs),
// and its index picks one of them.
TEST(PassIo, PassCountsAndShiftsOutOfRangeAreRefused) {
  testutil::TempDir dir;
  const std::string path = dir / "pass_0000.exr";
  // a 4x3 pass with these attributes is refused, the error saying `why`
  auto refused = [&](const ExrAttributes& a, const std::string& why) {
    testutil::write_grey_exr(path, 4, 3, std::vector<float>(12, 0.5f), a);
    expect_one_line_error([&] { read_pass_header(path); }, path, why);
  };
  for (const auto& [index, passes] : {std::pair{0, 1660944385}, std::pair{0, 0}, std::pair{3, 3},
                                      std::pair{-1, 4}, std::pair{0, kMaxPasses + 1}}) {
    ExrAttributes a;
    a.ints = {{"shiftstack/pass", index}, {"shiftstack/passes", passes}};
    a.strings = {{"shiftstack/shiftScheme", "strata"}};
    refused(a, "passes");
  }
  // and so is a shift that is not finite or beyond the pixel (every scheme's lie within it)
  for (const Shift shift : {Shift{std::nanf(""), 0.0f}, Shift{0.0f, INFINITY}, Shift{5.0f, 0.0f}}) {
    ExrAttributes a;
    a.ints = {{"shiftstack/pass", 0}, {"shiftstack/passes", 4}};
    a.v2f = {{"shiftstack/shift", shift}};
    refused(a, "shiftstack/shift");
  }
  // a seed that is not a decimal integer
  for (const char* seed : {"abc", "-1", "12x", "99999999999999999999999"}) {
    ExrAttributes a;
    a.ints = {{"shiftstack/pass", 0}, {"shiftstack/passes", 4}};
    a.strings = {{"shiftstack/seed", seed}};
    refused(a, "shiftstack/seed");
  }
}

// A header that gives an attribute twice is refused before OpenEXR reads it: OpenEXRCore and
// Imf take different copies (a fuzzed file's second dataWindow, 71 million pixels wide, passed
// Core's size limits and made Imf::InputFile ask for 3 GB).
TEST(PassIo, AnAttributeGivenTwiceIsRefused) {
  testutil::TempDir dir;
  const std::string good = dir / "good.exr", bad = dir / "pass_0000.exr";
  const std::vector<float> plane(12, 0.5f);
  testutil::write_grey_exr(good, 4, 3, plane);
  std::string bytes = testutil::read_file(good);
  const std::string attr = std::string("compression\0compression\0", 24);
  const size_t at = bytes.find(attr);
  ASSERT_NE(at, std::string::npos);
  const std::string copy = bytes.substr(at, attr.size() + 4 + 1);  // its size (1) and value
  bytes.insert(at + copy.size(), copy);
  std::ofstream(bad, std::ios::binary) << bytes;
  expect_one_line_error([&] { read_pass_header(bad); }, bad, "'compression' given twice");
  EXPECT_NO_THROW(read_pass_header(good));
}
