// Pass files on disk: scanline EXR written strip by strip (atomically), headers read and checked,
// channels found by name (ours, Blender Cycles, pbrt), rows decoded chunk by chunk.
#pragma once

#include <array>
#include <map>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "core/image.h"
#include "core/pass_meta.h"

namespace shiftstack::stream {

enum class Compression { None, Rle, Zips, Zip, Piz };
const char* compression_name(Compression c);
bool parse_compression(const std::string& s, Compression* out);
// Scanlines per EXR chunk for each compression.
int compression_chunk_lines(Compression c);
// ZIP or ZIPS: the codecs whose chunks go through libdeflate (ExrWriter, PassReader).
inline bool is_zip(Compression c) {
  return c == Compression::Zip || c == Compression::Zips;
}
// ZIP, ZIPS or RLE: the codecs whose scanline FLOAT chunks PassReader merges straight into the
// caller's rows (PassHeader::chunk_direct, on a little-endian machine).
bool is_direct_codec(Compression c);

std::string pass_file_name(int index);  // "pass_0000.exr"

// Extra header attributes of an EXR file.
struct ExrAttributes {
  std::vector<std::pair<std::string, int>> ints;
  std::vector<std::pair<std::string, std::string>> strings;
  std::vector<std::pair<std::string, Shift>> v2f;
};

// Writes a FLOAT scanline EXR of the given channels, rows in order, under a temp name; commit()
// moves it into place (see AtomicFile). I/O errors (full disk) are reported, never swallowed.
class ExrWriter {
 public:
  ExrWriter(const std::string& path, int width, int height, std::vector<std::string> channels,
            Compression compression, const ExrAttributes& attrs);
  ~ExrWriter();
  int chunk_lines() const;
  // Memory the writer holds while open (OpenEXR's line buffer and compressed chunk, the
  // compressor's state): an upper bound, for memory plans.
  static size_t buffer_bytes(int width, int channels, Compression compression);
  // Rows [y0, y1) of every channel, in the order given to the constructor: planes[i] + row *
  // stride.
  void write_rows(int y0, int y1, const float* const* planes, size_t stride);
  void commit();

  struct Impl;  // public so OpenEXRCore's C callbacks can reach it

 private:
  std::unique_ptr<Impl> impl_;
};

// Writes an 8-bit RGB PNG row band by row band, atomically (its own deflate: png_deflate.h).
class PngWriter {
 public:
  PngWriter(const std::string& path, int width, int height,
            const std::vector<std::pair<std::string, std::string>>& text);
  ~PngWriter();
  void write_rows(int y0, int y1, const unsigned char* rgb);  // interleaved, width * 3 per row
  void commit();
  // Memory the writer holds while open (the row above, a block of filtered rows, its tokens and
  // coded bytes): an upper bound.
  static size_t buffer_bytes(int width);
  struct Impl;

 private:
  std::unique_ptr<Impl> impl_;
};

// Writes one pass file under a temp name; commit() moves it into place. Destroying an uncommitted
// writer removes the temp file, so a failed or interrupted pass leaves nothing under its name.
class PassWriter {
 public:
  PassWriter(const std::string& path, const PassMeta& meta, Compression compression);
  int chunk_lines() const { return exr_.chunk_lines(); }
  // Rows must arrive in order, full width, with every channel of meta.channels.
  void write_rows(const PlanarImage& rows);
  void commit() { exr_.commit(); }

 private:
  PassMeta meta_;
  ExrWriter exr_;
};

struct PassHeader {
  std::string path;
  Region data_window;     // absolute pixel coordinates, half open
  bool has_meta = false;  // shiftstack attributes present
  PassMeta meta;          // valid when has_meta (shift, index, ...)
  ChannelSet channels;    // logical channels found (stored or constant)
  ChannelSet constant;    // those not stored: one value over the pass
  std::array<float, kNumChannels> constant_value{};
  std::array<std::string, kNumChannels> names;  // EXR channel name of each found channel
  int chunk_lines = 1;                          // scanlines per chunk (tile height for tiled files)
  bool tiled = false;
  std::string compression;
  int file_channels = 0;  // channels in the file, found or not (decoder buffers scale with it)
  // The widest chunk in pixels (a tiled file's tile width, at most the data window's; else the
  // data window's width) and a pixel's bytes over every channel as stored (2 a HALF value, 4 a
  // FLOAT or UINT one): with chunk_lines, what a chunk_direct chunk holds
  // (ChunkBuffers::bytes_for). Of a multi-part file, the used parts' widest chunk and their
  // channels together (an upper bound, as chunk_lines). 0: not read from a file (counted as
  // file_channels FLOAT values over the data window's width).
  int chunk_width = 0;
  int chunk_pixel_bytes = 0;
  // ZIP / ZIPS / RLE, scanline or tiled, every channel FLOAT or HALF at full resolution, on a
  // little-endian machine (and uncompressed files so, but for scanline ones all FLOAT):
  // PassReader merges its inflated (expanded) chunks straight into the caller's rows, HALF
  // converted to float (its buffer_bytes' `direct`); other files go through OpenEXR's own
  // unpacking (uncompressed scanline FLOAT ones through preadv, straight into the rows too).
  bool chunk_direct = false;
  // A multi-part file (OpenEXR 2.0): each channel of the parts read (those holding a channel
  // found), by the name it is found by (its own, or "part.channel" where two parts have one of
  // that name: `names` above are these), -> its part and its name there. Empty for one part.
  std::map<std::string, std::pair<int, std::string>> part_channels;
  std::map<std::string, int> int_attrs;             // every int attribute
  std::map<std::string, std::string> string_attrs;  // every string attribute
};

// Explicit channel names (canonical name -> EXR channel name), e.g. from a passes.json.
using ChannelMap = std::map<std::string, std::string>;

// Opens `path`, checks that it is a complete EXR (line offsets present), finds the channels and
// reads the shiftstack attributes. Throws Error("path", reason) on any problem.
PassHeader read_pass_header(const std::string& path, const ChannelMap* channel_map = nullptr);

// True if `path` exists and is a complete pass of exactly `meta` (index, scene hash, shift...);
// with all_stored, also one that stores every channel (none left out as constant).
bool pass_matches(const std::string& path, const PassMeta& meta, std::string* why_not = nullptr,
                  bool all_stored = false);
// The same for a header already read.
bool pass_matches(const PassHeader& h, const PassMeta& meta, std::string* why_not = nullptr,
                  bool all_stored = false);

// The decoder's copies of one chunk (as stored and as inflated) for the files PassReader merges
// straight into the caller's rows (PassHeader::chunk_direct). Every reader holds its own set; a
// caller that decodes several such files, a chunk of one at a time per thread, can lend one set
// per thread to all of them instead (read_rows' `lent`; BandCache does).
struct ChunkBuffers {
  std::vector<uint8_t> packed, inflated;
  // What one set holds for the chunks of the file `h` (chunk_lines, chunk_width and
  // chunk_pixel_bytes: its largest chunk as stored and as inflated, each at most that): exact for
  // one part, an upper bound for multi-part files; for memory plans.
  static size_t bytes_for(const PassHeader& h);
};

// Reads rows of a pass into caller buffers, whole chunks at a time.
class PassReader {
 public:
  explicit PassReader(const PassHeader& header);
  ~PassReader();
  const PassHeader& header() const;
  // Memory a reader holds while decoding a file `width` wide with `channels` channels in chunks of
  // `chunk_lines` lines: the decoder's copies of one chunk (as read and inflated or expanded for
  // scanline ZIP, ZIPS and RLE, `direct` (PassHeader::chunk_direct), which are merged straight
  // into the caller's rows, the rows asked for alone where a chunk is asked for in part; as read,
  // inflated and unpacked for the rest) and for those, where rows asked for cover a chunk only in
  // part, one more chunk of the channels asked for (at most `channels`). An upper bound, for
  // memory plans. With `lent`, the `direct` chunk copies are the lender's
  // (ChunkBuffers), not counted here.
  static size_t buffer_bytes(int width, int channels, int chunk_lines, bool partial_chunks,
                             bool direct, bool lent = false);
  // Decodes rows [y0, y1) (absolute) of the channels in `want` into dst[c] + (y - y0) * stride,
  // full data-window width; constant channels are filled with their value. Channels absent from
  // the file are not touched. Where the file is chunk_direct and `lent` is given, its chunks are
  // decoded in those buffers, which no other read may use meanwhile.
  void read_rows(int y0, int y1, ChannelSet want, float* const dst[kNumChannels], size_t stride,
                 ChunkBuffers* lent = nullptr);
  // Decodes rows [y0, y1) of channels named exactly `names` into dst[i]; a name absent from the
  // file fills its rows with 0.
  void read_named_rows(int y0, int y1, const std::vector<std::string>& names, float* const* dst,
                       size_t stride);

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace shiftstack::stream
