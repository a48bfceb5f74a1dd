#include "stream/pass_io.h"

#include <Iex.h>
#include <ImfChannelList.h>
#include <ImfFrameBuffer.h>
#include <ImfHeader.h>
#include <ImfIO.h>
#include <ImfInputFile.h>
#include <ImfInputPart.h>
#include <ImfIntAttribute.h>
#include <ImfMultiPartInputFile.h>
#include <ImfOutputFile.h>
#include <ImfPartType.h>
#include <ImfStringAttribute.h>
#include <ImfVecAttribute.h>
#include <fcntl.h>
#include <libdeflate.h>
#include <openexr.h>
#include <sys/uio.h>
#include <unistd.h>

#include <algorithm>
#include <cctype>
#include <cerrno>
#include <climits>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <map>
#include <set>
#include <vector>

#include "core/error.h"
#include "exr_chunk.h"
#include "png_deflate.h"
#include "stream/atomic_file.h"

namespace shiftstack::stream {

namespace {

constexpr const char* kAttrPass = "shiftstack/pass";
constexpr const char* kAttrPasses = "shiftstack/passes";
constexpr const char* kAttrShift = "shiftstack/shift";
constexpr const char* kAttrScheme = "shiftstack/shiftScheme";
constexpr const char* kAttrSpp = "shiftstack/spp";
constexpr const char* kAttrSeed = "shiftstack/seed";
constexpr const char* kAttrScene = "shiftstack/scene";
constexpr const char* kAttrVersion = "shiftstack/version";
constexpr const char* kAttrChannels = "shiftstack/channels";
constexpr const char* kAttrConstants = "shiftstack/constants";
constexpr const char* kAttrDepthUnit = "shiftstack/depthUnit";

// An OStream over a file descriptor that remembers the first error: OpenEXR's OutputFile
// destructor writes the line-offset table and swallows exceptions, so the writer must ask.
class FdOStream : public Imf::OStream {
 public:
  explicit FdOStream(const std::string& path) : Imf::OStream(path.c_str()), path_(path) {
    fd_ = ::open(path.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644);
    if (fd_ < 0) err_ = errno;
  }
  ~FdOStream() override {
    if (fd_ >= 0) ::close(fd_);
  }
  void write(const char c[], int n) override {
    while (n > 0) {
      const ssize_t w = ::write(fd_, c, size_t(n));
      if (w < 0) {
        if (errno == EINTR) continue;
        fail(errno);
      }
      c += w;
      n -= int(w);
    }
  }
  uint64_t tellp() override {
    const off_t p = ::lseek(fd_, 0, SEEK_CUR);
    if (p < 0) fail(errno);
    return uint64_t(p);
  }
  void seekp(uint64_t pos) override {
    if (::lseek(fd_, off_t(pos), SEEK_SET) < 0) fail(errno);
  }
  int error() const { return err_; }
  int fd() const { return fd_; }
  void record(int e) {
    if (err_ == 0) err_ = e;
  }
  int close_fd() {
    if (fd_ >= 0 && ::close(fd_) != 0 && err_ == 0) err_ = errno;
    fd_ = -1;
    return err_;
  }

 private:
  [[noreturn]] void fail(int e) {
    record(e);
    throw Iex::IoExc(errno_text(e));
  }
  std::string path_;
  int fd_ = -1;
  int err_ = 0;
};

// Every compression OpenEXR has: its name and scanlines per chunk (the writer offers the first
// five, the reader accepts all).
struct CompressionInfo {
  Imf::Compression imf;
  const char* name;
  int chunk_lines;
};
constexpr CompressionInfo kCompressions[] = {
    {Imf::NO_COMPRESSION, "none", 1},    {Imf::RLE_COMPRESSION, "rle", 1},
    {Imf::ZIPS_COMPRESSION, "zips", 1},  {Imf::ZIP_COMPRESSION, "zip", 16},
    {Imf::PIZ_COMPRESSION, "piz", 32},   {Imf::PXR24_COMPRESSION, "pxr24", 16},
    {Imf::B44_COMPRESSION, "b44", 32},   {Imf::B44A_COMPRESSION, "b44a", 32},
    {Imf::DWAA_COMPRESSION, "dwaa", 32}, {Imf::DWAB_COMPRESSION, "dwab", 256}};

// Compression (our enum) is declared in the order of the first five rows.
Imf::Compression to_imf(Compression c) {
  return kCompressions[int(c)].imf;
}

const CompressionInfo* info_of(Imf::Compression c) {
  for (const auto& i : kCompressions)
    if (i.imf == c) return &i;
  return nullptr;
}
int imf_chunk_lines(Imf::Compression c) {
  return info_of(c) ? info_of(c)->chunk_lines : 1;
}
const char* imf_compression_name(Imf::Compression c) {
  return info_of(c) ? info_of(c)->name : "other";
}

bool ends_with(const std::string& s, const std::string& suffix) {
  return s.size() >= suffix.size() &&
         s.compare(s.size() - suffix.size(), suffix.size(), suffix) == 0;
}

// Finds the EXR channel for each logical channel: our names, then Blender Cycles multilayer names
// (any view layer), then pbrt-v4's. Throws if a suffix matches channels of several layers.
void find_channels(const Imf::ChannelList& list, const std::string& path, PassHeader* h) {
  struct Candidates {
    std::vector<std::string> exact, suffix;
  };
  const std::array<Candidates, kNumChannels> cand = {{
      {{"R"}, {".Combined.R"}},
      {{"G"}, {".Combined.G"}},
      {{"B"}, {".Combined.B"}},
      {{"Z"}, {".Depth.Z", ".Denoising Depth.Z"}},
      {{"N.X"}, {".Denoising Normal.X", ".Normal.X"}},
      {{"N.Y"}, {".Denoising Normal.Y", ".Normal.Y"}},
      {{"N.Z"}, {".Denoising Normal.Z", ".Normal.Z"}},
      {{"albedo.R", "Albedo.R"}, {".Denoising Albedo.R"}},
      {{"albedo.G", "Albedo.G"}, {".Denoising Albedo.G"}},
      {{"albedo.B", "Albedo.B"}, {".Denoising Albedo.B"}},
      {{"diffuse"}, {}},  // (shiftstack's own; other renderers' passes have no such channel)
  }};
  for (int c = 0; c < kNumChannels; ++c) {
    std::string found;
    for (auto& e : cand[c].exact)
      if (list.findChannel(e.c_str())) {
        found = e;
        break;
      }
    for (size_t si = 0; found.empty() && si < cand[c].suffix.size(); ++si) {
      std::vector<std::string> hits;
      for (auto it = list.begin(); it != list.end(); ++it)
        if (ends_with(it.name(), cand[c].suffix[si])) hits.push_back(it.name());
      if (hits.size() > 1)
        throw Error(path, "ambiguous channel: both '" + hits[0] + "' and '" + hits[1] +
                              "' could be " + std::string(channel_name(channel_at(c))) +
                              " (name the channels in a passes.json)");
      if (hits.size() == 1) found = hits[0];
    }
    if (found.empty()) continue;
    const Imf::Channel* ch = list.findChannel(found.c_str());
    if (ch->type == Imf::UINT)
      throw Error(path, "channel '" + found + "' has pixel type UINT; expected FLOAT or HALF");
    if (ch->xSampling != 1 || ch->ySampling != 1)
      throw Error(path, "channel '" + found + "' is subsampled; expected full resolution");
    h->names[c] = found;
    h->channels.add(channel_at(c));
  }
}

void apply_channel_map(const Imf::ChannelList& list, const std::string& path, const ChannelMap& map,
                       PassHeader* h) {
  for (auto& [canon, name] : map) {
    Channel found;
    if (!channel_from_name(canon, &found))
      throw Error(path, "unknown channel '" + canon + "' in the channel map");
    const int idx = int(found);
    const Imf::Channel* ch = list.findChannel(name.c_str());
    if (!ch)
      throw Error(path, "channel '" + name + "' (mapped to " + canon + ") is not in the file");
    if (ch->type == Imf::UINT)
      throw Error(path, "channel '" + name + "' has pixel type UINT; expected FLOAT or HALF");
    h->names[idx] = name;
    h->channels.add(channel_at(idx));
  }
}

// Reads the header alone and refuses absurd sizes before Imf::InputFile, which allocates its
// line-offset table and chunk buffers from the header's claims (a fuzzed header asked for 2 GB).
// Parses the header with OpenEXRCore first, with size limits: Imf::InputFile allocates its
// offset table and attribute values from the header's claims, and fuzzed headers made it ask for
// 2 GB; OpenEXRCore checks each claim against the file and the limits before allocating.
// Imf::Header::readFrom trusts the size field of variable-size attributes (it allocates it) and
// ignores it for fixed-size ones (it reads the type's own size): a header whose fields disagree
// makes it parse garbage as a size (a fuzzed file made it allocate 2 GB). This walks the
// attribute list the same way and refuses any attribute whose size field is not what its type
// says, or larger than the rest of the file, before OpenEXR allocates anything.
constexpr int kMaxParts = 4096;  // parts of a multi-part file, at most

// Returns the version field's flags byte (bit 4: multi-part, bit 3: deep data in some part).
int check_attribute_layout(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  f.seekg(0, std::ios::end);
  const int64_t file_size = int64_t(f.tellg());
  f.seekg(0);
  unsigned char magic[8] = {};
  if (!f.read(reinterpret_cast<char*>(magic), 8) || magic[0] != 0x76 || magic[1] != 0x2f ||
      magic[2] != 0x31 || magic[3] != 0x01)
    throw Error(path, "not an EXR file (no EXR magic number)");
  const bool multi = magic[5] & 0x10;  // headers one after another, an empty one last
  auto bad = [&](const std::string& why) { return Error(path, "corrupt EXR header: " + why); };
  auto read_name = [&](std::string* out) {
    out->clear();
    for (int i = 0; i < 256; ++i) {
      const int c = f.get();
      if (c == EOF) throw bad("truncated");
      if (c == 0) return;
      out->push_back(char(c));
    }
    throw bad("a name longer than 255 characters");
  };
  static const std::map<std::string, int> kFixed = {{"box2i", 16},      {"box2f", 16},
                                                    {"compression", 1}, {"lineOrder", 1},
                                                    {"envmap", 1},      {"deepImageState", 1},
                                                    {"int", 4},         {"float", 4},
                                                    {"double", 8},      {"v2i", 8},
                                                    {"v2f", 8},         {"v2d", 16},
                                                    {"v3i", 12},        {"v3f", 12},
                                                    {"v3d", 24},        {"m33f", 36},
                                                    {"m33d", 72},       {"m44f", 64},
                                                    {"m44d", 128},      {"chromaticities", 32},
                                                    {"keycode", 28},    {"timecode", 8},
                                                    {"rational", 8},    {"tiledesc", 9}};
  std::string name, type;
  // a header's attributes so far: OpenEXRCore and Imf take different copies of an attribute
  // given twice (a fuzzed file's second dataWindow, 71 million pixels wide, passed Core's size
  // limits and made Imf::InputFile ask for 3 GB)
  std::set<std::string> seen;
  for (int n = 0, parts = 1; n < 100000; ++n) {
    read_name(&name);
    if (name.empty()) {  // end of the header
      seen.clear();
      if (!multi) return magic[5];
      const int next = f.peek();
      if (next == EOF) throw bad("truncated");
      if (next == 0) return magic[5];  // the empty header after the last part's
      if (++parts > kMaxParts) throw bad("more than " + std::to_string(kMaxParts) + " parts");
      continue;
    }
    if (!seen.insert(name).second) throw bad("attribute '" + name + "' given twice");
    read_name(&type);
    unsigned char b[4];
    if (!f.read(reinterpret_cast<char*>(b), 4)) throw bad("truncated");
    const int64_t size =
        int32_t(uint32_t(b[0]) | uint32_t(b[1]) << 8 | uint32_t(b[2]) << 16 | uint32_t(b[3]) << 24);
    const int64_t start = int64_t(f.tellg());
    if (size < 0 || size > file_size - start)
      throw bad("attribute '" + name + "' claims " + std::to_string(size) + " bytes");
    if (auto it = kFixed.find(type); it != kFixed.end() && it->second != size)
      throw bad("attribute '" + name + "' of type " + type + " has size " + std::to_string(size));
    if (type == "chlist") {  // read until its terminating empty name, as OpenEXR does
      std::string ch;
      for (;;) {
        read_name(&ch);
        if (ch.empty()) break;
        f.seekg(16, std::ios::cur);
      }
      if (int64_t(f.tellg()) - start != size) throw bad("channel list size mismatch");
      continue;
    }
    f.seekg(size, std::ios::cur);
  }
  throw bad("too many attributes");
}

// Returns whether the file is multi-part.
bool precheck_header(const std::string& path) {
  const int flags = check_attribute_layout(path);
  const bool multi = flags & 0x10;
  exr_context_initializer_t init = EXR_DEFAULT_CONTEXT_INITIALIZER;
  init.max_image_width = 1 << 20;
  init.max_image_height = 1 << 20;
  init.max_tile_width = 1 << 16;
  init.max_tile_height = 1 << 16;
  init.flags = EXR_CONTEXT_FLAG_SILENT_HEADER_PARSE;
  exr_context_t ctx = nullptr;
  const exr_result_t rv = exr_start_read(&ctx, path.c_str(), &init);
  if (ctx) exr_finish(&ctx);
  // OpenEXRCore 3.1 wants a 'version' attribute in every part of a file with deep data, and
  // OpenEXR writes it in the deep parts alone
  if (rv == EXR_ERR_MISSING_REQ_ATTR && multi && (flags & 0x08))
    throw Error(path,
                "a multi-part file with deep and flat parts, which OpenEXR 3.1's reader refuses "
                "(no 'version' attribute in a flat part); write the flat parts to a file of their "
                "own (oiiotool FILE --subimage N -o PART.exr for each)");
  if (rv != EXR_ERR_SUCCESS)
    throw Error(path,
                rv == EXR_ERR_FILE_BAD_HEADER
                    ? std::string("not an EXR file, or a corrupt header")
                    : std::string("not a readable EXR file: ") + exr_get_default_error_message(rv));
  return multi;
}

}  // namespace

const char* compression_name(Compression c) {
  return imf_compression_name(to_imf(c));
}

bool parse_compression(const std::string& s, Compression* out) {
  for (Compression c :
       {Compression::None, Compression::Rle, Compression::Zips, Compression::Zip, Compression::Piz})
    if (s == compression_name(c)) {
      *out = c;
      return true;
    }
  return false;
}

int compression_chunk_lines(Compression c) {
  return imf_chunk_lines(to_imf(c));
}

namespace {
// is_direct_codec by the file's number for the codec (Imf's and OpenEXRCore's are the same).
bool direct_codec(int c) {
  return c == Imf::ZIP_COMPRESSION || c == Imf::ZIPS_COMPRESSION || c == Imf::RLE_COMPRESSION;
}

// PassHeader::chunk_direct, for the header and for PassReader alike: chunks of FLOAT and HALF
// channels at full resolution (`plain`) on a little-endian machine, ZIP / ZIPS / RLE or
// uncompressed, scanline or tiled (uncompressed scanline FLOAT files are read with preadv instead).
bool direct_layout(bool scanline, bool tiled, int compression, bool plain, bool all_float) {
  if (!plain || __BYTE_ORDER__ != __ORDER_LITTLE_ENDIAN__) return false;
  const bool none = compression == Imf::NO_COMPRESSION;
  return (scanline && (direct_codec(compression) || (none && !all_float))) ||
         (tiled && (direct_codec(compression) || none));
}
}  // namespace

bool is_direct_codec(Compression c) {
  return direct_codec(to_imf(c));
}

std::string pass_file_name(int index) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "pass_%04d.exr", index);
  return buf;
}

// ---- ExrWriter / PassWriter ---------------------------------------------------------------------

// None, RLE, ZIPS and ZIP files are written with OpenEXRCore, one chunk at a time (ZIP chunks
// deflated by libdeflate and RLE chunks encoded by exr_chunk.h: 2.4x zlib's speed for ZIP at the
// same size; RLE about 14x Core 3.1's speed for the same bytes), and none of
// Imf::OutputFile's per-value Xdr copies. PIZ goes through Imf::OutputFile. Both write through
// FdOStream's descriptor, which records the first I/O error.
struct ExrWriter::Impl {
  std::string path;
  std::vector<std::string> channels;
  int width, height;
  AtomicFile atomic;
  FdOStream stream;
  std::unique_ptr<Imf::OutputFile> file;  // PIZ
  exr_context_t ctx = nullptr;            // the rest
  exr_encode_pipeline_t enc = {};
  bool enc_ready = false;
  std::string last_error;  // Core's last message
  std::vector<int> order;  // Core's channel c is channels[order[c]]
  std::unique_ptr<detail::ZipChunkEncoder> zip;
  std::unique_ptr<detail::RleChunkEncoder> rle;
  std::vector<float> pending;  // the rows of a chunk begun but not complete, channel by channel
  int pending_rows = 0;
  int chunk = 1;
  int next_row = 0;
  Impl(const std::string& p, int w, int h, std::vector<std::string> ch)
      : path(p),
        channels(std::move(ch)),
        width(w),
        height(h),
        atomic(p),
        stream(atomic.temp_path()) {}
  ~Impl() {
    if (enc_ready) exr_encoding_destroy(ctx, &enc);
    if (ctx) exr_finish(&ctx);  // an abandoned file: the temp file is removed by atomic
  }
  [[noreturn]] void write_failed(const std::string& what) const {
    const int err = stream.error();
    throw Error(path, "write failed: " + (err ? errno_text(err) : what));
  }
  // Encodes and writes the chunk starting at row cy from planes (channels' order, rows of
  // `stride` floats from row cy).
  void encode_chunk(int cy, const float* const* planes, size_t stride);
};

namespace {
// The caller's side of a channel for OpenEXRCore: FLOAT values, rows of `stride` floats.
void set_float_rows(exr_coding_channel_info_t& ch, size_t stride) {
  ch.user_pixel_stride = int32_t(sizeof(float));
  ch.user_line_stride = int32_t(sizeof(float) * stride);
  ch.user_data_type = EXR_PIXEL_FLOAT;
  ch.user_bytes_per_element = int16_t(sizeof(float));
}

int64_t core_write(exr_const_context_t, void* user, const void* buffer, uint64_t size,
                   uint64_t offset, exr_stream_error_func_ptr_t) {
  auto* I = static_cast<ExrWriter::Impl*>(user);
  const char* p = static_cast<const char*>(buffer);
  uint64_t left = size;
  while (left > 0) {
    const ssize_t w = ::pwrite(I->stream.fd(), p, size_t(left), off_t(offset));
    if (w < 0) {
      if (errno == EINTR) continue;
      I->stream.record(errno);
      return -1;
    }
    p += w;
    left -= uint64_t(w);
    offset += uint64_t(w);
  }
  return int64_t(size);
}

void core_write_error(exr_const_context_t ctx, exr_result_t, const char* msg) {
  void* user = nullptr;
  if (exr_get_user_data(ctx, &user) == EXR_ERR_SUCCESS && user)
    static_cast<ExrWriter::Impl*>(user)->last_error.assign(msg ? msg : "");
}

// Core's compress step for ZIP, ZIPS and RLE chunks, through the writer's encoder (Enc:
// ZipChunkEncoder or RleChunkEncoder); the result stays the encoder's (compressed_alloc_size 0:
// Core does not free it), or the packed bytes themselves where the codec does not shrink them.
template <class Enc>
exr_result_t compress_with(exr_encode_pipeline_t* e) {
  auto* enc = static_cast<Enc*>(e->encoding_user_data);
  const size_t n = enc->encode(e->packed_buffer, e->packed_bytes);
  if (e->compressed_buffer && e->compressed_alloc_size > 0) return EXR_ERR_INVALID_ARGUMENT;
  e->compressed_alloc_size = 0;
  if (n == 0) {
    e->compressed_buffer = e->packed_buffer;
    e->compressed_bytes = e->packed_bytes;
  } else {
    e->compressed_buffer = const_cast<uint8_t*>(enc->data());
    e->compressed_bytes = n;
  }
  return EXR_ERR_SUCCESS;
}

// OpenEXRCore and Imf number the codecs as the file stores them.
static_assert(int(EXR_COMPRESSION_NONE) == int(Imf::NO_COMPRESSION) &&
              int(EXR_COMPRESSION_RLE) == int(Imf::RLE_COMPRESSION) &&
              int(EXR_COMPRESSION_ZIPS) == int(Imf::ZIPS_COMPRESSION) &&
              int(EXR_COMPRESSION_ZIP) == int(Imf::ZIP_COMPRESSION));
}  // namespace

void ExrWriter::Impl::encode_chunk(int cy, const float* const* planes, size_t stride) {
  last_error.clear();
  exr_chunk_info_t ci;
  exr_result_t rv = exr_write_scanline_chunk_info(ctx, 0, cy, &ci);
  if (rv == EXR_ERR_SUCCESS)
    rv = enc_ready ? exr_encoding_update(ctx, 0, &ci, &enc)
                   : exr_encoding_initialize(ctx, 0, &ci, &enc);
  if (rv != EXR_ERR_SUCCESS) write_failed(last_error);
  enc_ready = true;
  if (size_t(enc.channel_count) != order.size())
    throw Error(path, "internal: channel count differs between the header and the encoder");
  for (int c = 0; c < enc.channel_count; ++c) {
    exr_coding_channel_info_t& ch = enc.channels[c];
    ch.encode_from_ptr = reinterpret_cast<const uint8_t*>(planes[order[size_t(c)]]);
    set_float_rows(ch, stride);
  }
  rv = exr_encoding_choose_default_routines(ctx, 0, &enc);
  if (rv == EXR_ERR_SUCCESS && enc.compress_fn && (zip || rle)) {
    enc.compress_fn =
        zip ? &compress_with<detail::ZipChunkEncoder> : &compress_with<detail::RleChunkEncoder>;
    enc.encoding_user_data = zip ? static_cast<void*>(zip.get()) : rle.get();
  }
  if (rv == EXR_ERR_SUCCESS) rv = exr_encoding_run(ctx, 0, &enc);
  if (rv != EXR_ERR_SUCCESS) write_failed(last_error);
}

ExrWriter::ExrWriter(const std::string& path, int width, int height,
                     std::vector<std::string> channels, Compression compression,
                     const ExrAttributes& attrs)
    : impl_(std::make_unique<Impl>(path, width, height, std::move(channels))) {
  auto& I = *impl_;
  if (I.stream.error()) throw Error(path, "cannot create file: " + errno_text(I.stream.error()));
  I.chunk = imf_chunk_lines(to_imf(compression));
  if (compression == Compression::Piz) {  // through Imf::OutputFile (see above)
    Imf::Header header(width, height);
    header.compression() = to_imf(compression);
    header.lineOrder() = Imf::INCREASING_Y;
    for (auto& c : I.channels) header.channels().insert(c, Imf::Channel(Imf::FLOAT));
    for (auto& [k, v] : attrs.ints) header.insert(k, Imf::IntAttribute(v));
    for (auto& [k, v] : attrs.strings) header.insert(k, Imf::StringAttribute(v));
    for (auto& [k, v] : attrs.v2f) header.insert(k, Imf::V2fAttribute(Imath::V2f(v.x, v.y)));
    try {
      I.file = std::make_unique<Imf::OutputFile>(I.stream, header, 0);
    } catch (const std::exception& e) {
      throw Error(path, std::string("cannot start EXR file: ") + e.what());
    }
    return;
  }
  exr_context_initializer_t init = EXR_DEFAULT_CONTEXT_INITIALIZER;
  init.user_data = &I;
  init.write_fn = &core_write;
  init.error_handler_fn = &core_write_error;
  init.max_image_width = 1 << 20;
  init.max_image_height = 1 << 20;
  exr_result_t rv =
      exr_start_write(&I.ctx, I.atomic.temp_path().c_str(), EXR_WRITE_FILE_DIRECTLY, &init);
  int part = 0;
  if (rv == EXR_ERR_SUCCESS) rv = exr_add_part(I.ctx, nullptr, EXR_STORAGE_SCANLINE, &part);
  if (rv == EXR_ERR_SUCCESS)
    rv = exr_initialize_required_attr_simple(I.ctx, part, width, height,
                                             exr_compression_t(to_imf(compression)));
  for (auto& c : I.channels)
    if (rv == EXR_ERR_SUCCESS)
      rv = exr_add_channel(I.ctx, part, c.c_str(), EXR_PIXEL_FLOAT, EXR_PERCEPTUALLY_LOGARITHMIC, 1,
                           1);
  for (auto& [k, v] : attrs.ints)
    if (rv == EXR_ERR_SUCCESS) rv = exr_attr_set_int(I.ctx, part, k.c_str(), v);
  for (auto& [k, v] : attrs.strings)
    if (rv == EXR_ERR_SUCCESS) rv = exr_attr_set_string(I.ctx, part, k.c_str(), v.c_str());
  for (auto& [k, v] : attrs.v2f)
    if (rv == EXR_ERR_SUCCESS) {
      const exr_attr_v2f_t xy{{{v.x, v.y}}};
      rv = exr_attr_set_v2f(I.ctx, part, k.c_str(), &xy);
    }
  const exr_attr_chlist_t* list = nullptr;
  if (rv == EXR_ERR_SUCCESS) rv = exr_get_channels(I.ctx, part, &list);
  if (rv == EXR_ERR_SUCCESS) rv = exr_write_header(I.ctx);
  if (rv != EXR_ERR_SUCCESS || !list) {
    const int err = I.stream.error();
    throw Error(path, "cannot start EXR file: " + (err ? errno_text(err) : I.last_error));
  }
  for (int c = 0; c < list->num_channels; ++c)
    for (size_t i = 0; i < I.channels.size(); ++i)
      if (I.channels[i] == list->entries[c].name.str) I.order.push_back(int(i));
  if (I.order.size() != I.channels.size()) throw Error(path, "internal: duplicate channel names");
  if (is_zip(compression)) I.zip = std::make_unique<detail::ZipChunkEncoder>();
  if (compression == Compression::Rle) I.rle = std::make_unique<detail::RleChunkEncoder>();
}

ExrWriter::~ExrWriter() {
  if (impl_ && impl_->file) {
    try {
      impl_->file.reset();
    } catch (...) {
    }
  }
}

int ExrWriter::chunk_lines() const {
  return impl_->chunk;
}

size_t ExrWriter::buffer_bytes(int width, int channels, Compression compression) {
  const size_t chunk = size_t(imf_chunk_lines(to_imf(compression))) * size_t(width) *
                       size_t(channels) * sizeof(float);
  // Core: a chunk begun in one band and ended in the next, the packed chunk, and RLE's reordered
  // bytes and compressed chunk (RleChunkEncoder's); for ZIP the encoder's predicted and compressed
  // bytes and libdeflate's state instead of the last two. Imf (PIZ): its line buffer, the
  // compressed chunk and the compressor's tables (within the same bound).
  if (is_zip(compression)) return 2 * chunk + detail::ZipChunkEncoder::buffer_bytes(chunk);
  return 4 * chunk + (size_t(264) << 10);
}

void ExrWriter::write_rows(int y0, int y1, const float* const* planes, size_t stride) {
  auto& I = *impl_;
  if (y0 != I.next_row || y1 > I.height || y1 <= y0)
    throw Error(I.path, "internal: rows " + std::to_string(y0) + ".." + std::to_string(y1) +
                            " out of order");
  if (I.file) {
    Imf::FrameBuffer fb;
    for (size_t i = 0; i < I.channels.size(); ++i)
      fb.insert(I.channels[i], Imf::Slice::Make(Imf::FLOAT, planes[i], Imath::V2i(0, y0), I.width,
                                                y1 - y0, sizeof(float), sizeof(float) * stride));
    try {
      I.file->setFrameBuffer(fb);
      I.file->writePixels(y1 - y0);
    } catch (const std::exception& e) {
      I.write_failed(e.what());
    }
    I.next_row = y1;
    return;
  }
  const size_t W = size_t(I.width), C = I.channels.size(), L = size_t(I.chunk);
  std::vector<const float*> at(C);
  int y = y0;
  while (y < y1) {
    const int cs = y - I.pending_rows;  // the chunk's first row
    const int ce = std::min(I.height, cs + I.chunk);
    if (I.pending_rows == 0 && ce <= y1) {  // a whole chunk in this band: straight from planes
      for (size_t i = 0; i < C; ++i) at[i] = planes[i] + size_t(y - y0) * stride;
      I.encode_chunk(cs, at.data(), stride);
      y = ce;
      continue;
    }
    // Rows of a chunk that this band does not complete, or completes: through pending.
    I.pending.resize(C * L * W);
    const int take = std::min(y1, ce) - y;
    for (size_t i = 0; i < C; ++i)
      for (int r = 0; r < take; ++r)
        std::copy_n(planes[i] + size_t(y - y0 + r) * stride, W,
                    I.pending.data() + (i * L + size_t(I.pending_rows + r)) * W);
    I.pending_rows += take;
    y += take;
    if (cs + I.pending_rows == ce) {
      for (size_t i = 0; i < C; ++i) at[i] = I.pending.data() + i * L * W;
      I.encode_chunk(cs, at.data(), W);
      I.pending_rows = 0;
    }
  }
  I.next_row = y1;
  I.atomic.start_writeback();
}

void ExrWriter::commit() {
  auto& I = *impl_;
  if (I.next_row != I.height) throw Error(I.path, "internal: commit before all rows were written");
  if (I.file) {
    try {
      I.file.reset();  // writes the line-offset table; errors land in the stream
    } catch (...) {
    }
  } else {
    if (I.enc_ready) exr_encoding_destroy(I.ctx, &I.enc);
    I.enc_ready = false;
    I.last_error.clear();
    const exr_result_t rv = exr_finish(&I.ctx);  // the line-offset table
    I.ctx = nullptr;
    if (rv != EXR_ERR_SUCCESS && !I.stream.error())
      throw Error(I.path, "write failed: " + I.last_error);
  }
  const int err = I.stream.close_fd();
  if (err) throw Error(I.path, "write failed: " + errno_text(err));
  I.atomic.commit();
}

namespace {
std::string format_constants(const PassMeta& m) {
  std::string s;
  for (Channel c : m.constant.list()) {
    char buf[48];
    std::snprintf(buf, sizeof buf, "%s=%.9g", std::string(channel_name(c)).c_str(),
                  double(m.constant_value[int(c)]));
    s += (s.empty() ? "" : " ") + std::string(buf);
  }
  return s;
}

// Parses "name=value ..." of shiftstack/constants into h (channels and constant); a name must be
// a canonical channel not stored in the file, a value a finite float.
void parse_constants(const std::string& text, const std::string& path, PassHeader* h) {
  auto bad = [&](const std::string& why) {
    return Error(path, std::string("malformed ") + kAttrConstants + " attribute: " + why);
  };
  size_t i = 0;
  while (i < text.size()) {
    if (text[i] == ' ') {
      ++i;
      continue;
    }
    const size_t end = std::min(text.find(' ', i), text.size());
    const std::string item = text.substr(i, end - i);
    i = end;
    const size_t eq = item.find('=');
    if (eq == std::string::npos) throw bad("'" + item + "' is not name=value");
    const std::string name = item.substr(0, eq), value = item.substr(eq + 1);
    Channel c;
    if (!channel_from_name(name, &c)) throw bad("unknown channel '" + name + "'");
    if (int(c) <= int(Channel::B)) throw bad("colour cannot be constant");
    if (h->channels.has(c) && !h->constant.has(c))
      throw bad("channel '" + name + "' is also stored");
    char* e = nullptr;
    const float v = std::strtof(value.c_str(), &e);
    if (value.empty() || *e != '\0' || !std::isfinite(v)) throw bad("value '" + value + "'");
    h->channels.add(c);
    h->constant.add(c);
    h->constant_value[int(c)] = v;
  }
}

std::vector<std::string> channel_names_of(ChannelSet s) {
  std::vector<std::string> v;
  for (Channel c : s.list()) v.emplace_back(channel_name(c));
  return v;
}
ExrAttributes pass_attributes(const PassMeta& m) {
  ExrAttributes a;
  a.ints = {{kAttrPass, m.index}, {kAttrPasses, m.passes}, {kAttrSpp, m.spp}};
  a.v2f = {{kAttrShift, m.shift}};
  a.strings = {{kAttrScheme, shift_scheme_name(m.scheme)},
               {kAttrSeed, std::to_string(m.seed)},
               {kAttrScene, m.scene_hash},
               {kAttrVersion, m.version},
               {kAttrChannels, m.channels.str()}};
  if (!m.left_out.empty()) a.strings.emplace_back("shiftstack/leftOut", m.left_out);
  if (m.depth_unit != 0) a.ints.emplace_back(kAttrDepthUnit, m.depth_unit);
  if (m.constant.count()) a.strings.emplace_back(kAttrConstants, format_constants(m));
  return a;
}
// The channels stored in the file: the logical ones less those with one value.
ChannelSet stored_channels(const PassMeta& m) {
  ChannelSet s;
  for (Channel c : m.channels.list())
    if (!m.constant.has(c)) s.add(c);
  return s;
}
}  // namespace

PassWriter::PassWriter(const std::string& path, const PassMeta& meta, Compression compression)
    : meta_(meta),
      exr_(path, meta.width, meta.height, channel_names_of(stored_channels(meta)), compression,
           pass_attributes(meta)) {}

void PassWriter::write_rows(const PlanarImage& rows) {
  const Region r = rows.region();
  if (r.x0 != 0 || r.x1 != meta_.width)
    throw Error("pass writer", "internal: strip " + r.str() + " is not full width");
  std::vector<const float*> planes;
  for (Channel c : stored_channels(meta_).list()) {
    if (!rows.channels().has(c)) throw Error("pass writer", "internal: strip lacks a channel");
    planes.push_back(rows.row(c, r.y0));
  }
  exr_.write_rows(r.y0, r.y1, planes.data(), size_t(r.width()));
}

// ---- PngWriter ---------------------------------------------------------------------------------
// Written here (the chunks, the Average filter) with png_deflate.h's compressor, not through
// OpenImageIO: linking OpenImageIO costs every process about 120 MB of RSS at start-up (its
// libraries and string table), which a tool for small-memory machines cannot spend on writing a
// preview; libpng with zlib took 2.4x the CPU (docs/RESULTS.md, "PNG previews without zlib").

struct PngWriter::Impl {
  std::string path;
  AtomicFile atomic;
  FILE* file = nullptr;
  int width, height, next_row = 0;
  std::vector<uint8_t> prev, block, out;  // the row above (raw), filtered rows, the zlib stream
  detail::PngDeflate deflate;
  Impl(const std::string& p, int w, int h) : path(p), atomic(p), width(w), height(h) {}
  ~Impl() {
    if (file) std::fclose(file);
  }
  void write(const void* data, size_t n) {
    if (n && std::fwrite(data, 1, n, file) != n)
      throw Error(path, "write failed: " + errno_text(errno ? errno : EIO));
  }
  // A chunk: length, type, data, CRC-32 of type and data (big-endian).
  void chunk(const char* type, const uint8_t* data, size_t n) {
    auto be32 = [](uint32_t v, uint8_t* b) {
      for (int i = 0; i < 4; ++i) b[i] = uint8_t(v >> (24 - 8 * i));
    };
    uint8_t head[8], tail[4];
    be32(uint32_t(n), head);
    std::memcpy(head + 4, type, 4);
    uint32_t crc = uint32_t(libdeflate_crc32(0, head + 4, 4));
    if (n) crc = uint32_t(libdeflate_crc32(crc, data, n));  // (a null buffer restarts the CRC)
    be32(crc, tail);
    write(head, 8);
    write(data, n);
    write(tail, 4);
  }
  // Filtered rows to the stream as one block; the stream's complete bytes in an IDAT chunk.
  void flush_block() {
    if (!block.empty()) deflate.block(block.data(), block.size(), out);
    block.clear();
    if (!out.empty()) chunk("IDAT", out.data(), out.size());
    out.clear();
  }
  // Rows of a block: about kBlockBytes of filtered rows, at least one; blocks start at row 0
  // whatever the bands, so the file's bytes depend on the image alone.
  static constexpr size_t kBlockBytes = size_t(32) << 10;
  static size_t block_rows(int w) { return std::max<size_t>(1, kBlockBytes / (size_t(w) * 3 + 1)); }
};

PngWriter::PngWriter(const std::string& path, int width, int height,
                     const std::vector<std::pair<std::string, std::string>>& text)
    : impl_(std::make_unique<Impl>(path, width, height)) {
  Impl* I = impl_.get();
  if (width <= 0 || height <= 0 || width > (1 << 24) || height > (1 << 30))
    throw Error(path, "write failed: no PNG of " + std::to_string(width) + "x" +
                          std::to_string(height) + " pixels");
  I->file = std::fopen(I->atomic.temp_path().c_str(), "wb");
  if (!I->file) throw Error(path, "cannot create file: " + errno_text(errno));
  static const uint8_t signature[8] = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1a, '\n'};
  I->write(signature, 8);
  uint8_t ihdr[13];
  for (int i = 0; i < 4; ++i) {
    ihdr[i] = uint8_t(uint32_t(width) >> (24 - 8 * i));
    ihdr[4 + i] = uint8_t(uint32_t(height) >> (24 - 8 * i));
  }
  ihdr[8] = 8;   // bits per sample
  ihdr[9] = 2;   // RGB
  ihdr[10] = 0;  // deflate
  ihdr[11] = 0;  // adaptive filtering (every row: Average)
  ihdr[12] = 0;  // not interlaced
  I->chunk("IHDR", ihdr, 13);
  for (const auto& [key, value] : text) {
    if (key.empty() || key.size() > 79) throw Error(path, "internal: bad PNG text keyword");
    std::vector<uint8_t> t(key.begin(), key.end());
    t.push_back(0);
    t.insert(t.end(), value.begin(), value.end());
    I->chunk("tEXt", t.data(), t.size());
  }
  I->prev.assign(size_t(width) * 3, 0);
  I->block.reserve(Impl::block_rows(width) * (size_t(width) * 3 + 1));
  I->deflate.begin(I->out);
}

PngWriter::~PngWriter() = default;

size_t PngWriter::buffer_bytes(int width) {
  // the row above, a block of filtered rows, its tokens (2 bytes a byte), its coded bytes (at
  // most 3 a token), the encoder's tables
  const size_t row = size_t(width) * 3 + 1, block = Impl::block_rows(width) * row;
  return row + block + 2 * block + 3 * block + (size_t(8) << 10);
}

void PngWriter::write_rows(int y0, int y1, const unsigned char* rgb) {
  Impl* I = impl_.get();
  if (y0 != I->next_row || y1 > I->height) throw Error(I->path, "internal: rows out of order");
  const size_t n = size_t(I->width) * 3, per_block = Impl::block_rows(I->width);
  for (int y = y0; y < y1; ++y) {
    const uint8_t* raw = rgb + size_t(y - y0) * n;
    const size_t at = I->block.size();
    I->block.resize(at + 1 + n);
    uint8_t* f = I->block.data() + at;
    f[0] = 3;  // the Average filter: raw - floor((left + up) / 2)
    const uint8_t* up = I->prev.data();
    for (size_t x = 0; x < 3 && x < n; ++x) f[1 + x] = uint8_t(raw[x] - (up[x] >> 1));
    for (size_t x = 3; x < n; ++x) f[1 + x] = uint8_t(raw[x] - ((raw[x - 3] + up[x]) >> 1));
    std::memcpy(I->prev.data(), raw, n);
    if (I->block.size() >= per_block * (n + 1)) I->flush_block();
  }
  I->next_row = y1;
  I->atomic.start_writeback();
}

void PngWriter::commit() {
  Impl* I = impl_.get();
  if (I->next_row != I->height)
    throw Error(I->path, "internal: commit before all rows were written");
  I->flush_block();
  I->deflate.finish(I->out);
  I->chunk("IDAT", I->out.data(), I->out.size());
  I->chunk("IEND", nullptr, 0);
  const int rc = std::fclose(I->file);
  I->file = nullptr;
  if (rc != 0) throw Error(I->path, "write failed: " + errno_text(errno));
  I->atomic.commit();
}

// ---- headers -----------------------------------------------------------------------------------

namespace {
bool is_deep(const Imf::Header& hd) {
  const std::string type = hd.hasType() ? hd.type() : std::string();
  return type == Imf::DEEPSCANLINE || type == Imf::DEEPTILE;
}

// The layout of one part (or a single-part file) for the memory plan and the reader's path.
struct PartLayout {
  bool tiled = false;
  int chunk_lines = 1;
  int chunk_width = 0;  // PassHeader::chunk_width
  int channels = 0;
  int pixel_bytes = 0;  // PassHeader::chunk_pixel_bytes
  bool direct = false;  // PassHeader::chunk_direct
};

PartLayout layout_of(const Imf::Header& hd) {
  PartLayout l;
  l.tiled = hd.hasTileDescription();
  l.chunk_lines = l.tiled ? int(hd.tileDescription().ySize) : imf_chunk_lines(hd.compression());
  const Imath::Box2i dw = hd.dataWindow();
  const int64_t width = int64_t(dw.max.x) - dw.min.x + 1;
  l.chunk_width = int(l.tiled ? std::min<int64_t>(hd.tileDescription().xSize, width) : width);
  bool plain = true, all_float = true;
  for (auto it = hd.channels().begin(); it != hd.channels().end(); ++it) {
    ++l.channels;
    const Imf::Channel& ch = it.channel();
    l.pixel_bytes += ch.type == Imf::HALF ? 2 : 4;
    plain = plain && (ch.type == Imf::FLOAT || ch.type == Imf::HALF) && ch.xSampling == 1 &&
            ch.ySampling == 1;
    all_float = all_float && ch.type == Imf::FLOAT;
  }
  const bool deep = is_deep(hd);
  l.direct = direct_layout(!l.tiled && !deep, l.tiled && !deep, hd.compression(), plain, all_float);
  return l;
}

// Every int and string attribute of `hd`, and the shiftstack ones, into h.
void read_attributes(const Imf::Header& hd, const std::string& path, PassHeader* h) {
  for (auto it = hd.begin(); it != hd.end(); ++it) {
    if (auto* ia = dynamic_cast<const Imf::IntAttribute*>(&it.attribute()))
      h->int_attrs[it.name()] = ia->value();
    else if (auto* sa = dynamic_cast<const Imf::StringAttribute*>(&it.attribute()))
      h->string_attrs[it.name()] = sa->value();
  }
  auto* a = hd.findTypedAttribute<Imf::IntAttribute>(kAttrPass);
  if (!a) return;
  h->has_meta = true;
  PassMeta& m = h->meta;
  m.index = a->value();
  if (auto* b = hd.findTypedAttribute<Imf::IntAttribute>(kAttrPasses)) m.passes = b->value();
  // (the shifts of a run are computed from its pass count: a fuzzed 1.7e9 took minutes and GBs)
  if (m.passes < 1 || m.passes > kMaxPasses || m.index < 0 || m.index >= m.passes)
    throw Error(path, "pass " + std::to_string(m.index) + " of " + std::to_string(m.passes) +
                          " in " + kAttrPass + " / " + kAttrPasses + ": expected 1.." +
                          std::to_string(kMaxPasses) + " passes and an index below their count");
  if (auto* b = hd.findTypedAttribute<Imf::V2fAttribute>(kAttrShift)) {
    m.shift = {b->value().x, b->value().y};
    // every scheme's shifts lie within the pixel (a NaN one was filtered as if it were one)
    if (!(std::abs(m.shift.x) <= 1.0f && std::abs(m.shift.y) <= 1.0f))
      throw Error(path, "shift (" + std::to_string(m.shift.x) + ", " + std::to_string(m.shift.y) +
                            ") in " + kAttrShift + ": expected finite, within the pixel");
  }
  if (auto* b = hd.findTypedAttribute<Imf::StringAttribute>(kAttrScheme))
    if (!parse_shift_scheme(b->value(), &m.scheme))
      throw Error(path, "unknown shift scheme '" + b->value() + "' in " + kAttrScheme);
  if (auto* b = hd.findTypedAttribute<Imf::IntAttribute>(kAttrSpp)) m.spp = b->value();
  if (auto* b = hd.findTypedAttribute<Imf::StringAttribute>(kAttrSeed)) {
    const std::string& v = b->value();
    char* end = nullptr;
    errno = 0;
    m.seed = std::strtoull(v.c_str(), &end, 10);
    if (v.empty() || !std::isdigit(static_cast<unsigned char>(v[0])) || *end || errno == ERANGE)
      throw Error(path, "seed '" + v + "' in " + kAttrSeed + ": expected a decimal integer");
  }
  if (auto* b = hd.findTypedAttribute<Imf::StringAttribute>(kAttrScene)) m.scene_hash = b->value();
  if (auto* b = hd.findTypedAttribute<Imf::IntAttribute>(kAttrDepthUnit)) {
    m.depth_unit = b->value();
    if (m.depth_unit < -kMaxDepthUnit || m.depth_unit > kMaxDepthUnit)
      throw Error(path, "depth unit 2^" + std::to_string(m.depth_unit) + " in " + kAttrDepthUnit +
                            ": expected 2^-" + std::to_string(kMaxDepthUnit) + " .. 2^" +
                            std::to_string(kMaxDepthUnit));
  }
  if (auto* b = hd.findTypedAttribute<Imf::StringAttribute>(kAttrVersion)) m.version = b->value();
  if (auto* b = hd.findTypedAttribute<Imf::StringAttribute>(kAttrConstants))
    parse_constants(b->value(), path, h);
  m.channels = h->channels;
  m.constant = h->constant;
  m.constant_value = h->constant_value;
  m.width = h->data_window.width();
  m.height = h->data_window.height();
}

std::string part_label(const Imf::Header& hd, int p) {
  return "part " + std::to_string(p) + (hd.hasName() ? " ('" + hd.name() + "')" : std::string());
}

// A multi-part file (OpenEXR 2.0, as compositors and some renderers write AOVs, a part each):
// the channels of its flat parts (deep ones are left out) are found as in one part, each by its
// own name, or by "part.name" where two parts have a channel of that name; the parts holding a
// channel found must be complete and share one data window (the others are not read).
void read_multipart_header(const std::string& path, const ChannelMap* channel_map, PassHeader* h) {
  Imf::MultiPartInputFile in(path.c_str(), 0);
  const int np = in.parts();
  std::map<std::string, int> shared;  // a channel's own name -> flat parts that have one
  for (int p = 0; p < np; ++p)
    if (!is_deep(in.header(p)))
      for (auto it = in.header(p).channels().begin(); it != in.header(p).channels().end(); ++it)
        ++shared[it.name()];
  Imf::ChannelList merged;
  for (int p = 0; p < np; ++p) {
    const Imf::Header& hd = in.header(p);
    if (is_deep(hd)) continue;
    for (auto it = hd.channels().begin(); it != hd.channels().end(); ++it) {
      std::string name = it.name();
      if (shared[name] > 1) {
        if (!hd.hasName())
          throw Error(path, "two parts have a channel '" + name + "' and " + part_label(hd, p) +
                                " has no name to tell them apart");
        name = hd.name() + "." + name;
      }
      if (h->part_channels.count(name))
        throw Error(path, "two parts have a channel that can only be called '" + name +
                              "' (rename one, or join the parts with oiiotool --chappend)");
      merged.insert(name, it.channel());
      h->part_channels[name] = {p, it.name()};
    }
  }
  find_channels(merged, path, h);
  if (channel_map) apply_channel_map(merged, path, *channel_map, h);
  if (!h->channels.has(ChannelGroup::Color)) {  // the names to map, as this reader knows them
    std::string names;
    int listed = 0;
    for (auto it = merged.begin(); it != merged.end() && listed < 16; ++it, ++listed)
      names += (listed ? ", " : "") + std::string(it.name());
    if (h->part_channels.size() > 16) names += ", ...";
    throw Error(path,
                "missing colour channels (R, G, B or <layer>.Combined.R/G/B) among this "
                "multi-part file's " +
                    names + " (name them in a passes.json \"channels\" map)");
  }
  std::vector<int> used;  // the parts that hold a channel found, in the file's order
  for (int c = 0; c < kNumChannels; ++c)
    if (h->channels.has(channel_at(c))) used.push_back(h->part_channels.at(h->names[c]).first);
  std::sort(used.begin(), used.end());
  used.erase(std::unique(used.begin(), used.end()), used.end());
  const Imath::Box2i dw = in.header(used[0]).dataWindow();
  h->data_window = {dw.min.x, dw.min.y, dw.max.x + 1, dw.max.y + 1};
  h->chunk_direct = true;
  std::vector<std::string> codecs;
  for (int p : used) {
    const Imf::Header& hd = in.header(p);
    if (!in.partComplete(p))
      throw Error(path, "incomplete EXR file: " + part_label(hd, p) +
                            " was not finished by its writer (delete it or re-render)");
    if (hd.dataWindow() != dw)
      throw Error(path, part_label(hd, p) + " has another data window than " +
                            part_label(in.header(used[0]), used[0]) +
                            " (their channels must cover the same pixels)");
    const PartLayout l = layout_of(hd);
    h->tiled = h->tiled || l.tiled;
    h->chunk_lines = std::max(h->chunk_lines, l.chunk_lines);
    h->chunk_width = std::max(h->chunk_width, l.chunk_width);
    h->file_channels += l.channels;
    h->chunk_pixel_bytes += l.pixel_bytes;
    h->chunk_direct = h->chunk_direct && l.direct;
    const std::string codec = imf_compression_name(hd.compression());
    if (std::find(codecs.begin(), codecs.end(), codec) == codecs.end()) codecs.push_back(codec);
  }
  for (size_t i = 0; i < codecs.size(); ++i) h->compression += (i ? "+" : "") + codecs[i];
  // the names found that are in no part read stay out of the reader's map
  for (auto it = h->part_channels.begin(); it != h->part_channels.end();)
    it = std::find(used.begin(), used.end(), it->second.first) == used.end()
             ? h->part_channels.erase(it)
             : std::next(it);
  read_attributes(in.header(used[0]), path, h);
}
}  // namespace

PassHeader read_pass_header(const std::string& path, const ChannelMap* channel_map) {
  PassHeader h;
  h.path = path;
  std::error_code ec;
  if (!std::filesystem::is_regular_file(path, ec)) throw Error(path, "no such file");
  try {
    if (precheck_header(path)) {
      read_multipart_header(path, channel_map, &h);
      return h;
    }
    Imf::InputFile in(path.c_str(), 0);
    if (!in.isComplete())
      throw Error(path, "incomplete EXR file (its writer did not finish; delete it or re-render)");
    const Imf::Header& hd = in.header();
    const Imath::Box2i dw = hd.dataWindow();
    h.data_window = {dw.min.x, dw.min.y, dw.max.x + 1, dw.max.y + 1};
    const PartLayout l = layout_of(hd);
    h.tiled = l.tiled;
    h.chunk_lines = l.chunk_lines;
    h.chunk_width = l.chunk_width;
    h.compression = imf_compression_name(hd.compression());
    find_channels(hd.channels(), path, &h);
    h.file_channels = l.channels;
    h.chunk_pixel_bytes = l.pixel_bytes;
    h.chunk_direct = l.direct;
    if (channel_map) apply_channel_map(hd.channels(), path, *channel_map, &h);
    read_attributes(hd, path, &h);
  } catch (const Error&) {
    throw;
  } catch (const std::exception& e) {
    throw Error(path, std::string("not a readable EXR file: ") + e.what());
  }
  return h;
}

bool pass_matches(const std::string& path, const PassMeta& meta, std::string* why_not,
                  bool all_stored) {
  auto no = [&](const std::string& w) {
    if (why_not) *why_not = w;
    return false;
  };
  std::error_code ec;
  if (!std::filesystem::exists(path, ec)) return no("missing");
  PassHeader h;
  try {
    h = read_pass_header(path);
  } catch (const Error& e) {
    return no(e.what());
  }
  return pass_matches(h, meta, why_not, all_stored);
}

bool pass_matches(const PassHeader& h, const PassMeta& meta, std::string* why_not,
                  bool all_stored) {
  auto no = [&](const std::string& w) {
    if (why_not) *why_not = w;
    return false;
  };
  if (!h.has_meta) return no("not written by shiftstack");
  if (h.meta.scene_hash != meta.scene_hash) return no("scene or settings differ");
  if (h.meta.index != meta.index || h.meta.passes != meta.passes) return no("pass index differs");
  if (!(h.meta.shift == meta.shift)) return no("shift differs");
  if (h.meta.depth_unit != meta.depth_unit) return no("depth unit differs");
  if (h.data_window != Region::of_size(meta.width, meta.height)) return no("size differs");
  if (!(h.channels == meta.channels)) return no("channels differ");
  if (all_stored && h.constant.count()) return no("constant channels left out of the file");
  return true;
}

// ---- PassReader --------------------------------------------------------------------------------

// Scanline FLOAT files compressed with NONE, RLE, ZIPS or ZIP (every pass shiftstack writes) are
// decoded with OpenEXRCore, chunk by chunk, straight into the caller's planes: Imf::InputFile
// (3.1) copies every value out of its line buffer through a per-value Xdr call, ~40 % of the
// decode in perf. Core reads them 1.6x (ZIP) to 6x (NONE) faster, PIZ 1.6x slower (both readers
// in one process on one pass of `shiftstack render --compression X` at 1024^2). Files of other
// tools in those codecs, with HALF channels (as Blender and compositors write AOVs) or in tiles
// (as many renderers write), take the same direct path, Core reading each chunk (a tile: its
// level 0) and exr_chunk.h decoding it and converting HALF to float (F16C), never Core's own
// unpacking: OpenEXRCore 3.1 picks a 3- or 4-channel HALF-to-FLOAT unpacker that writes through
// the null pointer of a channel not asked for (it crashed on an RGB HALF file read for G alone).
// Everything else goes through Imf::InputFile: PIZ and the lossy codecs, deep files, and files
// with UINT or subsampled channels.
struct PassReader::Impl {
  PassHeader header;
  int part = 0;  // the part this reads of a multi-part file (Core's and Imf's number), else 0
  std::unique_ptr<Imf::InputFile> file;  // the files OpenEXRCore does not decode (see above)
  std::unique_ptr<Imf::MultiPartInputFile> mfile;  // the same for a part of a multi-part file...
  std::unique_ptr<Imf::InputPart> ipart;           // ...through its file
  // A multi-part file: a reader of each part that holds a channel found (header.part_channels),
  // in the file's order; this one sends each read's channels to theirs.
  std::vector<std::unique_ptr<Impl>> parts;
  // Opens part `part` of the file: the checks against the header (a part of a multi-part file:
  // that the plan, its most lines a chunk and its all-direct decision, still holds), the path.
  void open(bool multi);
  exr_context_t ctx = nullptr;
  exr_decode_pipeline_t dec{};  // all zero, as EXR_DECODE_PIPELINE_INITIALIZER ({0}) makes it
  bool dec_ready = false;
  int chunk_lines = 1;
  int file_channels = 0;
  std::string last_error;      // the context's last message (its error handler)
  std::vector<float> scratch;  // one chunk of the channels asked for, for chunks partly asked for
  int scratch_chunk = INT32_MIN;  // the chunk (first row) scratch holds, for scratch_index
  std::vector<int> scratch_index;
  // ZIP, ZIPS and RLE chunks: read whole by Core, inflated by libdeflate (exr_chunk.h; 2x Core's
  // zlib) or expanded by exr_chunk.h (RLE; Core 3.1 goes byte by byte, its predictor too) and
  // merged straight into the caller's rows, without Core's unpacked copy of the chunk
  // (docs/RESULTS.md, "Pass file compression", "RLE passes decoded by exr_chunk.h"). Null for
  // the other compressions.
  std::unique_ptr<detail::ChunkDecoder> codec;
  bool rle = false;     // codec's chunks are RLE, not ZIP
  bool direct = false;  // PassHeader::chunk_direct: decode_direct_chunk for every chunk
  // for direct files, per channel in the file's order: its bytes a value (2 HALF, 4 FLOAT), and
  // their sum, a pixel's bytes over every channel
  std::vector<uint8_t> value_bytes;
  size_t pixel_bytes = 0;
  ChunkBuffers own;            // the chunk as stored and as inflated...
  ChunkBuffers* chunk = &own;  // ...or a caller's (read_rows' `lent`), for the current read
  // One chunk of a direct file, its first row y0 (a scanline chunk, or a tile `width` pixels
  // wide whose first column goes to dst[c] + x), its values at full resolution: its rows [r0,
  // r1) (within the chunk) to dst[c] + (y - r0) * stride + x.
  void decode_direct_chunk(const exr_chunk_info_t& ci, int y0, const std::vector<float*>& dst,
                           size_t stride, size_t x, size_t width, int r0, int r1);
  int tile_w = 0, tiles_x = 0;  // a tiled direct file's tile width and tiles per row of tiles
  // Uncompressed chunks (one line each: a leader of y and size, then each channel's row) are read
  // with preadv on a descriptor of our own straight into the caller's rows, up to kRawLines lines
  // in one call, leaders and all: Core's decode reads every channel's row with a pread of its own
  // and copies it again (11 reads a line for 10 channels; docs/RESULTS.md, "Uncompressed passes
  // read with preadv"). -1 for the other compressions.
  int raw_fd = -1;
  bool raw_contiguous = true;  // false once a file's chunks were found not to follow each other
  std::vector<float> discard;  // the row of a channel not asked for
  std::vector<int32_t> leaders;
  int leader_ints = 2;  // a line's leader: y and size; the part's number before them in multi-part
  std::vector<iovec> iov;
  static constexpr int kRawLines = 64;
  void read_raw(int y0, int y1, const std::vector<int>& index, float* const* dst, size_t stride);

  ~Impl() {
    if (dec_ready) exr_decoding_destroy(ctx, &dec);
    if (ctx) exr_finish(&ctx);
    if (raw_fd >= 0) ::close(raw_fd);
  }
  // The context's message for rv, or the library's generic one.
  std::string why(exr_result_t rv) const {
    return last_error.empty() ? std::string(exr_get_default_error_message(rv)) : last_error;
  }
  [[noreturn]] void wrong_chunk(int y, int c0, int c1) const {
    throw Error(header.path, "corrupt EXR: chunk of row " + std::to_string(y) + " holds rows " +
                                 std::to_string(c0) + ".." + std::to_string(c1 - 1));
  }
  [[noreturn]] void fail(int y0, int y1, exr_result_t rv) const {
    throw Error(header.path, "cannot decode rows " + std::to_string(y0) + ".." +
                                 std::to_string(y1 - 1) + ": " + why(rv));
  }
  // Decodes the chunk holding row y; channel i of the file's list goes to dst[i] (rows of
  // `stride` floats from the chunk's first row), or nowhere where dst[i] is null. The chunk's rows
  // are returned in [*c0, *c1).
  // [r0, r1): the chunk's rows asked for; a direct file's rows asked for alone go to dst[i] + (y -
  // r0) * stride (the rest is inflated but not kept, so a chunk asked for in part needs no rows
  // of its own), the other files' chunks are decoded whole.
  void decode_chunk(int y, const std::vector<float*>& dst, size_t stride, int* c0, int* c1, int r0,
                    int r1);
  // Index in the file's channel list (Core's order) of each name; -1 where absent.
  std::vector<int> file_index(const std::vector<std::string>& names) const;
  void read(int y0, int y1, const std::vector<int>& index, float* const* dst, size_t stride);
  // Rows [y0, y1) of the channels called `names` into dst[i], through Core or Imf; a name absent
  // from the file is an error, or else its rows are filled with 0.
  void read_names(int y0, int y1, const std::vector<std::string>& names, float* const* dst,
                  size_t stride, bool absent_is_error);
};

namespace {
void core_error(exr_const_context_t ctx, exr_result_t, const char* msg) {
  void* user = nullptr;
  if (exr_get_user_data(ctx, &user) == EXR_ERR_SUCCESS && user)
    static_cast<std::string*>(user)->assign(msg ? msg : "");
}

}  // namespace

void PassReader::Impl::decode_chunk(int y, const std::vector<float*>& dst, size_t stride, int* c0,
                                    int* c1, int r0, int r1) {
  last_error.clear();
  exr_chunk_info_t ci;
  exr_result_t rv;
  if (tiles_x > 0) {  // a tiled direct file: the row of tiles holding y, tile by tile
    const int ty = (y - header.data_window.y0) / chunk_lines;
    *c0 = header.data_window.y0 + ty * chunk_lines;
    *c1 = std::min(header.data_window.y1, *c0 + chunk_lines);
    for (int tx = 0; tx < tiles_x; ++tx) {
      rv = exr_read_tile_chunk_info(ctx, part, tx, ty, 0, 0, &ci);
      if (rv != EXR_ERR_SUCCESS) fail(*c0, *c1, rv);
      const size_t x = size_t(tx) * size_t(tile_w);
      if (ci.height != *c1 - *c0 ||
          size_t(ci.width) != std::min(size_t(tile_w), size_t(header.data_window.width()) - x))
        throw Error(header.path, "corrupt EXR: tile " + std::to_string(tx) + "," +
                                     std::to_string(ty) + " has the wrong size");
      decode_direct_chunk(ci, *c0, dst, stride, x, size_t(ci.width), r0, r1);
    }
    return;
  }
  rv = exr_read_scanline_chunk_info(ctx, part, y, &ci);
  if (rv != EXR_ERR_SUCCESS) fail(y, y + 1, rv);
  *c0 = ci.start_y;
  *c1 = ci.start_y + ci.height;
  if (direct) {
    if (r0 < *c0 || r1 > *c1) wrong_chunk(y, *c0, *c1);  // before a row is merged (read: the rest)
    return decode_direct_chunk(ci, *c0, dst, stride, 0, size_t(header.data_window.width()), r0, r1);
  }
  rv = dec_ready ? exr_decoding_update(ctx, part, &ci, &dec)
                 : exr_decoding_initialize(ctx, part, &ci, &dec);
  if (rv != EXR_ERR_SUCCESS) fail(*c0, *c1, rv);
  dec_ready = true;
  if (size_t(dec.channel_count) != dst.size())
    throw Error(header.path, "internal: channel count differs between the header and the decoder");
  for (int c = 0; c < dec.channel_count; ++c) {
    exr_coding_channel_info_t& ch = dec.channels[c];
    ch.decode_to_ptr = reinterpret_cast<uint8_t*>(dst[size_t(c)]);
    set_float_rows(ch, stride);
  }
  rv = exr_decoding_choose_default_routines(ctx, part, &dec);
  if (rv == EXR_ERR_SUCCESS) rv = exr_decoding_run(ctx, part, &dec);
  if (rv != EXR_ERR_SUCCESS) fail(*c0, *c1, rv);
}

// A scanline chunk (or a tile) holds, line by line, each channel's values in the file's channel
// order (FLOAT or HALF, little-endian, no subsampling: the constructor's conditions for this path).
void PassReader::Impl::decode_direct_chunk(const exr_chunk_info_t& ci, int y0,
                                           const std::vector<float*>& dst, size_t stride, size_t x0,
                                           size_t W, int r0, int r1) {
  const int y1 = y0 + ci.height;
  const size_t C = dst.size();
  if (value_bytes.size() != C)
    throw Error(header.path, "internal: channel count differs between the header and the reader");
  const size_t line = W * pixel_bytes;  // bytes of one line of every channel
  const size_t size = size_t(ci.height) * line;
  if (ci.unpacked_size != size || ci.packed_size > size || ci.packed_size == 0)
    throw Error(header.path, "corrupt EXR: chunk of rows " + std::to_string(y0) + ".." +
                                 std::to_string(y1 - 1) + " has the wrong size");
  std::vector<uint8_t>& packed = chunk->packed;
  // Room for the largest chunk at once: resize() alone grows a vector to twice its size, and the
  // packed sizes vary from chunk to chunk (the plan counts one chunk, ChunkBuffers::bytes_for).
  if (packed.capacity() < size) packed.reserve(size);
  packed.resize(size_t(ci.packed_size));
  const exr_result_t rv = exr_read_chunk(ctx, part, &ci, packed.data());
  if (rv != EXR_ERR_SUCCESS) fail(y0, y1, rv);
  const bool raw = ci.packed_size == size;  // the codec did not shrink it: stored as it is
  if (!raw && !codec)                       // uncompressed, so it must be stored whole
    throw Error(header.path, "corrupt EXR: chunk of rows " + std::to_string(y0) + ".." +
                                 std::to_string(y1 - 1) + " has the wrong size");
  if (!raw && !(rle ? codec->unrle(packed.data(), packed.size(), size, chunk->inflated)
                    : codec->inflate(packed.data(), packed.size(), size, chunk->inflated)))
    throw Error(header.path, "cannot decode rows " + std::to_string(y0) + ".." +
                                 std::to_string(y1 - 1) + ": " + codec->why());
  for (int l = r0 - y0; l < r1 - y0; ++l) {
    size_t at = size_t(l) * line;
    for (size_t c = 0; c < C; at += W * value_bytes[c], ++c) {
      if (!dst[c]) continue;
      float* to = dst[c] + size_t(l - (r0 - y0)) * stride + x0;
      if (value_bytes[c] == 4) {
        if (raw)
          std::memcpy(to, packed.data() + at, W * sizeof(float));
        else
          detail::ChunkDecoder::merge(chunk->inflated, at, W * sizeof(float), to);
        continue;
      }
      // HALF: a piece of the row at a time through a buffer on the stack, then to float
      uint16_t h[512];
      for (size_t x = 0; x < W; x += 512) {
        const size_t n = std::min<size_t>(512, W - x);
        if (raw)
          std::memcpy(h, packed.data() + at + 2 * x, 2 * n);
        else
          detail::ChunkDecoder::merge(chunk->inflated, at + 2 * x, 2 * n, h);
        detail::half_to_float(h, n, to + x);
      }
    }
  }
}

// Rows [y0, y1) of an uncompressed file (chunks of one line): per call of preadv, from the
// first line's data (its offset from Core's chunk table, its leader checked by Core) through as
// many lines after it as fit, each one's leader read beside its rows and checked here. Files whose
// chunks do not follow each other in the order of their lines (legal, if no writer we know of
// does it) are read one line a call from then on, each placed by Core.
void PassReader::Impl::read_raw(int y0, int y1, const std::vector<int>& index, float* const* dst,
                                size_t stride) {
  const size_t W = size_t(header.data_window.width()), row = W * sizeof(float);
  const size_t C = size_t(file_channels), size = C * row;
  std::vector<float*> to(C, nullptr);
  for (size_t i = 0; i < index.size(); ++i)
    if (index[i] >= 0 && size_t(index[i]) < C && dst[i]) to[size_t(index[i])] = dst[i];
  if (std::count(to.begin(), to.end(), nullptr) > 0) discard.resize(W);
  const int per = std::max(1, std::min(kRawLines, int(IOV_MAX / (C + 1))));
  for (int y = y0; y < y1;) {
    const int n = raw_contiguous ? std::min(per, y1 - y) : 1;
    last_error.clear();
    exr_chunk_info_t ci;
    const exr_result_t rv = exr_read_scanline_chunk_info(ctx, part, y, &ci);
    if (rv != EXR_ERR_SUCCESS) fail(y, y + 1, rv);
    if (ci.start_y != y || ci.height != 1 || ci.packed_size != size || ci.unpacked_size != size)
      throw Error(header.path,
                  "corrupt EXR: chunk of row " + std::to_string(y) + " has the wrong rows or size");
    const size_t L = size_t(leader_ints), lead = L * sizeof(int32_t);
    leaders.resize(L * size_t(n));
    iov.clear();
    for (int l = 0; l < n; ++l) {
      if (l > 0) iov.push_back({&leaders[L * size_t(l)], lead});
      for (size_t c = 0; c < C; ++c) {
        float* r = to[c] ? to[c] + size_t(y - y0 + l) * stride : discard.data();
        iov.push_back({r, row});
      }
    }
    // preadv may read less than asked (a signal, the file's end): go on from there; the file may
    // end after a line that is not its last (chunks in another order), not inside the first
    off_t at = off_t(ci.data_offset);
    size_t first = 0, total = 0;
    while (first < iov.size()) {
      const ssize_t got = ::preadv(raw_fd, iov.data() + first, int(iov.size() - first), at);
      if (got < 0 && errno == EINTR) continue;
      if (got < 0)
        throw Error(header.path, "cannot read rows " + std::to_string(y) + ".." +
                                     std::to_string(y + n - 1) + ": " + errno_text(errno));
      if (got == 0) break;
      at += got;
      total += size_t(got);
      for (size_t left = size_t(got); left > 0;) {
        const size_t take = std::min(left, iov[first].iov_len);
        iov[first].iov_base = static_cast<char*>(iov[first].iov_base) + take;
        iov[first].iov_len -= take;
        left -= take;
        if (iov[first].iov_len == 0) ++first;
      }
    }
    if (total < size)
      throw Error(header.path,
                  "truncated EXR: row " + std::to_string(y) + " lies past the file's end");
    // the lines read whole whose leaders say they are the next line, of the right size
    const int whole = int(std::min<size_t>(size_t(n), 1 + (total - size) / (size + lead)));
    int good = 1;
    while (good < whole && (L == 2 || leaders[L * size_t(good)] == part) &&
           leaders[L * size_t(good) + L - 2] == y + good &&
           leaders[L * size_t(good) + L - 1] == int32_t(size))
      ++good;
    if (good < n) raw_contiguous = false;  // the rest again, each line placed by Core
    y += good;
  }
}

std::vector<int> PassReader::Impl::file_index(const std::vector<std::string>& names) const {
  const exr_attr_chlist_t* list = nullptr;
  if (exr_get_channels(ctx, part, &list) != EXR_ERR_SUCCESS || !list)
    throw Error(header.path, "cannot read the channel list");
  std::vector<int> index(names.size(), -1);
  for (size_t i = 0; i < names.size(); ++i)
    for (int c = 0; c < list->num_channels; ++c)
      if (names[i] == list->entries[c].name.str) index[i] = c;
  return index;
}

void PassReader::Impl::read(int y0, int y1, const std::vector<int>& index, float* const* dst,
                            size_t stride) {
  if (raw_fd >= 0) return read_raw(y0, y1, index, dst, stride);
  const size_t W = size_t(header.data_window.width());
  std::vector<float*> to(size_t(file_channels), nullptr);
  for (int y = y0; y < y1;) {
    // The chunk holding y, its rows [r0, r1) asked for: decoded straight into dst where all of it
    // is asked for or the file is direct (decode_chunk merges the rows asked for alone), else into
    // the scratch rows and copied from there.
    const int cs = header.data_window.y0 + (y - header.data_window.y0) / chunk_lines * chunk_lines;
    const int ce = std::min(header.data_window.y1, cs + chunk_lines);
    const int r0 = std::max(y0, cs), r1 = std::min(y1, ce);
    const bool straight = direct || (r0 == cs && r1 == ce);
    // A chunk read in part into scratch is kept there, so the next rows of it (a caller going
    // down the file in bands that do not line up with its chunks) are not decoded again.
    const bool cached = !straight && scratch_chunk == cs && scratch_index == index;
    if (!cached) {
      if (!straight) {
        scratch.resize(index.size() * size_t(chunk_lines) * W);
        scratch_chunk = INT32_MIN;  // until the decode succeeds
      }
      std::fill(to.begin(), to.end(), nullptr);
      for (size_t i = 0; i < index.size(); ++i)
        if (index[i] >= 0 && index[i] < int(to.size()) && dst[i])
          to[size_t(index[i])] = straight ? dst[i] + size_t(r0 - y0) * stride
                                          : scratch.data() + i * size_t(chunk_lines) * W;
      int c0 = 0, c1 = 0;
      if (straight)
        decode_chunk(y, to, stride, &c0, &c1, r0, r1);
      else
        decode_chunk(y, to, W, &c0, &c1, cs, ce);
      if (c0 != cs || c1 != ce) wrong_chunk(y, c0, c1);
      if (!straight) {
        scratch_chunk = cs;
        scratch_index = index;
      }
    }
    if (!straight)
      for (size_t i = 0; i < index.size(); ++i) {
        if (index[i] < 0 || !dst[i]) continue;
        for (int r = r0; r < r1; ++r)
          std::copy_n(scratch.data() + i * size_t(chunk_lines) * W + size_t(r - cs) * W, W,
                      dst[i] + size_t(r - y0) * stride);
      }
    y = ce;
  }
}

PassReader::PassReader(const PassHeader& header) : impl_(std::make_unique<Impl>()) {
  auto& I = *impl_;
  I.header = header;
  if (header.part_channels.empty()) {
    I.open(false);
    return;
  }
  std::vector<int> used;
  for (const auto& [name, where] : header.part_channels) used.push_back(where.first);
  std::sort(used.begin(), used.end());
  used.erase(std::unique(used.begin(), used.end()), used.end());
  for (int p : used) {
    I.parts.push_back(std::make_unique<Impl>());
    Impl& sub = *I.parts.back();
    sub.header = header;
    sub.header.part_channels.clear();
    sub.part = p;
    sub.open(true);
  }
}

void PassReader::Impl::open(bool multi) {
  Impl& I = *this;
  exr_context_initializer_t init = EXR_DEFAULT_CONTEXT_INITIALIZER;
  init.max_image_width = 1 << 20;
  init.max_image_height = 1 << 20;
  init.flags = EXR_CONTEXT_FLAG_SILENT_HEADER_PARSE | EXR_CONTEXT_FLAG_DISABLE_CHUNK_RECONSTRUCTION;
  init.error_handler_fn = &core_error;
  init.user_data = &I.last_error;
  exr_result_t rv = exr_start_read(&I.ctx, header.path.c_str(), &init);
  exr_storage_t storage = EXR_STORAGE_LAST_TYPE;
  exr_compression_t comp = EXR_COMPRESSION_LAST_TYPE;
  exr_attr_box2i_t box{};
  const exr_attr_chlist_t* list = nullptr;
  if (rv == EXR_ERR_SUCCESS) rv = exr_get_storage(I.ctx, I.part, &storage);
  if (rv == EXR_ERR_SUCCESS) rv = exr_get_compression(I.ctx, I.part, &comp);
  if (rv == EXR_ERR_SUCCESS) rv = exr_get_data_window(I.ctx, I.part, &box);
  if (rv == EXR_ERR_SUCCESS) rv = exr_get_channels(I.ctx, I.part, &list);
  if (rv != EXR_ERR_SUCCESS || !list) throw Error(header.path, "cannot open: " + I.why(rv));
  if (Region{box.min.x, box.min.y, box.max.x + 1, box.max.y + 1} != header.data_window)
    throw Error(header.path, "the file changed since its header was read");
  // every channel FLOAT or HALF at full resolution: the direct paths' rows
  bool plain = true, all_float = true;
  for (int c = 0; c < list->num_channels; ++c) {
    const exr_attr_chlist_entry_t& e = list->entries[c];
    plain = plain && (e.pixel_type == EXR_PIXEL_FLOAT || e.pixel_type == EXR_PIXEL_HALF) &&
            e.x_sampling == 1 && e.y_sampling == 1;
    all_float = all_float && e.pixel_type == EXR_PIXEL_FLOAT;
  }
  const bool direct = direct_layout(storage == EXR_STORAGE_SCANLINE, storage == EXR_STORAGE_TILED,
                                    int(comp), plain, all_float);
  // Core's own unpacking (the rest of this path) only for FLOAT channels (see above)
  const bool core = direct || (storage == EXR_STORAGE_SCANLINE && all_float &&
                               (comp == EXR_COMPRESSION_NONE || comp == EXR_COMPRESSION_RLE ||
                                comp == EXR_COMPRESSION_ZIPS || comp == EXR_COMPRESSION_ZIP));
  // the memory plan counted on the header's decision (a multi-part file's: every part direct)
  if (multi ? header.chunk_direct && !direct : direct != header.chunk_direct)
    throw Error(header.path, "the file changed since its header was read");
  if (core) {
    int32_t lines = 0;
    if (storage == EXR_STORAGE_TILED) {  // direct: its level 0 (full resolution) row of tiles
      uint32_t xs = 0, ys = 0;
      exr_tile_level_mode_t level{};
      exr_tile_round_mode_t round{};
      rv = exr_get_tile_descriptor(I.ctx, I.part, &xs, &ys, &level, &round);
      if (rv == EXR_ERR_SUCCESS && (xs == 0 || ys == 0 || xs > (1u << 16) || ys > (1u << 16)))
        rv = EXR_ERR_INVALID_ATTR;
      lines = int32_t(ys);
      I.tile_w = int(xs);
      I.tiles_x = int((uint64_t(header.data_window.width()) + xs - 1) / xs);
    } else {
      rv = exr_get_scanlines_per_chunk(I.ctx, I.part, &lines);
    }
    if (rv != EXR_ERR_SUCCESS) throw Error(header.path, "cannot open: " + I.why(rv));
    if (multi ? lines > header.chunk_lines || lines < 1 : lines != header.chunk_lines)
      throw Error(header.path, "the file changed since its header was read");
    I.chunk_lines = std::max(1, int(lines));
    I.header.chunk_lines = I.chunk_lines;  // a part's own
    I.file_channels = list->num_channels;
    if (direct) {
      I.direct = true;
      if (comp != EXR_COMPRESSION_NONE) I.codec = std::make_unique<detail::ChunkDecoder>();
      for (int c = 0; c < list->num_channels; ++c) {
        I.value_bytes.push_back(list->entries[c].pixel_type == EXR_PIXEL_HALF ? 2 : 4);
        I.pixel_bytes += I.value_bytes.back();
      }
      // the plan's chunk (ChunkBuffers::bytes_for) holds this one's
      const int width = I.tiles_x > 0 ? std::min(I.tile_w, header.data_window.width())
                                      : header.data_window.width();
      if ((header.chunk_width > 0 && width > header.chunk_width) ||
          (header.chunk_pixel_bytes > 0 && I.pixel_bytes > size_t(header.chunk_pixel_bytes)))
        throw Error(header.path, "the file changed since its header was read");
    }
    I.rle = comp == EXR_COMPRESSION_RLE;
    const bool raw = !direct && plain && __BYTE_ORDER__ == __ORDER_LITTLE_ENDIAN__ &&
                     comp == EXR_COMPRESSION_NONE && lines == 1 && list->num_channels > 0 &&
                     list->num_channels < IOV_MAX;
    if (raw) {
      I.raw_fd = ::open(header.path.c_str(), O_RDONLY | O_CLOEXEC);
      if (I.raw_fd < 0) throw Error(header.path, "cannot open: " + errno_text(errno));
      I.leader_ints = multi ? 3 : 2;
    }
    return;
  }
  exr_finish(&I.ctx);  // the rest goes through Imf::InputFile (see above)
  try {
    if (multi) {
      I.mfile = std::make_unique<Imf::MultiPartInputFile>(header.path.c_str(), 0);
      I.ipart = std::make_unique<Imf::InputPart>(*I.mfile, part);
    } else {
      I.file = std::make_unique<Imf::InputFile>(header.path.c_str(), 0);
    }
  } catch (const std::exception& e) {
    throw Error(header.path, std::string("cannot open: ") + e.what());
  }
}

PassReader::~PassReader() = default;

size_t ChunkBuffers::bytes_for(const PassHeader& h) {
  const size_t width = size_t(h.chunk_width > 0 ? h.chunk_width : h.data_window.width());
  const size_t pixel = h.chunk_pixel_bytes > 0 ? size_t(h.chunk_pixel_bytes)
                                               : size_t(h.file_channels) * sizeof(float);
  return 2 * size_t(std::max(1, h.chunk_lines)) * width * pixel;
}

size_t PassReader::buffer_bytes(int width, int channels, int chunk_lines, bool partial_chunks,
                                bool direct, bool lent) {
  const size_t chunk = size_t(std::max(1, chunk_lines)) * size_t(width) * size_t(channels) * 4;
  // (a direct file's chunk asked for in part is merged into the caller's rows as a whole one)
  return ((direct ? (lent ? 0 : 2) : 3) + (partial_chunks && !direct ? 1 : 0)) * chunk;
}

const PassHeader& PassReader::header() const {
  return impl_->header;
}

void PassReader::Impl::read_names(int y0, int y1, const std::vector<std::string>& names,
                                  float* const* dst, size_t stride, bool absent_is_error) {
  const Region dw = header.data_window;
  if (y0 < dw.y0 || y1 > dw.y1 || y0 >= y1)
    throw Error(header.path, "internal: rows outside the data window");
  if (names.empty()) return;
  if (!parts.empty()) {  // a multi-part file: each name to its part's reader, by its name there
    for (size_t i = 0; i < names.size(); ++i) {
      if (header.part_channels.count(names[i])) continue;
      if (absent_is_error) throw Error(header.path, "channel '" + names[i] + "' not in the file");
      for (int y = y0; y < y1; ++y) std::fill_n(dst[i] + size_t(y - y0) * stride, dw.width(), 0.0f);
    }
    std::vector<std::string> own;
    std::vector<float*> to;
    for (auto& sub : parts) {
      own.clear();
      to.clear();
      for (size_t i = 0; i < names.size(); ++i) {
        auto it = header.part_channels.find(names[i]);
        if (it == header.part_channels.end() || it->second.first != sub->part) continue;
        own.push_back(it->second.second);
        to.push_back(dst[i]);
      }
      sub->read_names(y0, y1, own, to.data(), stride, true);
    }
    return;
  }
  if (!file && !ipart) {
    const std::vector<int> index = file_index(names);
    for (size_t i = 0; i < names.size(); ++i) {
      if (index[i] >= 0) continue;
      if (absent_is_error) throw Error(header.path, "channel '" + names[i] + "' not in the file");
      for (int y = y0; y < y1; ++y) std::fill_n(dst[i] + size_t(y - y0) * stride, dw.width(), 0.0f);
    }
    read(y0, y1, index, dst, stride);
    return;
  }
  Imf::FrameBuffer fb;  // a name absent from the file gets the slice's fill value, 0
  for (size_t i = 0; i < names.size(); ++i)
    fb.insert(names[i],
              Imf::Slice::Make(Imf::FLOAT, dst[i], Imath::V2i(dw.x0, y0), dw.width(), y1 - y0,
                               sizeof(float), sizeof(float) * stride, 1, 1, 0.0));
  try {
    if (file) {
      file->setFrameBuffer(fb);
      file->readPixels(y0, y1 - 1);
    } else {
      ipart->setFrameBuffer(fb);
      ipart->readPixels(y0, y1 - 1);
    }
  } catch (const std::exception& e) {
    throw Error(header.path, std::string("cannot decode rows ") + std::to_string(y0) + ".." +
                                 std::to_string(y1 - 1) + ": " + e.what());
  }
}

void PassReader::read_rows(int y0, int y1, ChannelSet want, float* const dst[kNumChannels],
                           size_t stride, ChunkBuffers* lent) {
  auto& I = *impl_;
  struct Lend {  // the lent buffers for this read only
    Impl& I;
    Lend(Impl& i, ChunkBuffers* b) : I(i) {
      if (!b) return;
      I.chunk = b;
      for (auto& p : I.parts) p->chunk = b;  // a multi-part file's parts, one after another
    }
    ~Lend() {
      I.chunk = &I.own;
      for (auto& p : I.parts) p->chunk = &p->own;
    }
  } lend{I, lent};
  const Region dw = I.header.data_window;
  if (y0 < dw.y0 || y1 > dw.y1 || y0 >= y1)
    throw Error(I.header.path, "internal: rows outside the data window");
  std::vector<std::string> names;
  std::vector<float*> to;
  for (Channel c : want.list()) {
    if (!I.header.channels.has(c) || !dst[int(c)]) continue;
    if (I.header.constant.has(c)) {
      for (int y = y0; y < y1; ++y)
        std::fill_n(dst[int(c)] + size_t(y - y0) * stride, dw.width(),
                    I.header.constant_value[int(c)]);
      continue;
    }
    names.push_back(I.header.names[int(c)]);
    to.push_back(dst[int(c)]);
  }
  I.read_names(y0, y1, names, to.data(), stride, true);
}

void PassReader::read_named_rows(int y0, int y1, const std::vector<std::string>& names,
                                 float* const* dst, size_t stride) {
  impl_->read_names(y0, y1, names, dst, stride, false);
}

}  // namespace shiftstack::stream
