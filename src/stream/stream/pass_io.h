// Pass files on disk: scanline EXR written strip by strip (atomically), headers read and checked,
// channels found by name (ours, Blender Cycles, pbrt), rows decoded chunk by chunk.
#pragma once

#include <array>
#include <memory>
#include <string>

#include "core/image.h"
#include "core/pass_meta.h"

namespace shiftstack::stream {

enum class Compression { None, Rle, Zips, Zip, Piz };
const char* compression_name(Compression c);
bool parse_compression(const std::string& s, Compression* out);
// Scanlines per EXR chunk for each compression.
int compression_chunk_lines(Compression c);

std::string pass_file_name(int index);  // "pass_0000.exr"

// Writes one pass file under a temp name; commit() moves it into place. Destroying an uncommitted
// writer removes the temp file, so a failed or interrupted pass leaves nothing under its name.
class PassWriter {
 public:
  PassWriter(const std::string& path, const PassMeta& meta, Compression compression);
  ~PassWriter();
  int chunk_lines() const;
  // Rows must arrive in order, full width, with every channel of meta.channels.
  void write_rows(const PlanarImage& rows);
  void commit();

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

struct PassHeader {
  std::string path;
  Region data_window;  // absolute pixel coordinates, half open
  bool has_meta = false;  // shiftstack attributes present
  PassMeta meta;          // valid when has_meta (shift, index, ...)
  ChannelSet channels;    // logical channels found
  std::array<std::string, kNumChannels> names;  // EXR channel name of each found channel
  int chunk_lines = 1;  // scanlines per chunk (tile height for tiled files)
  bool tiled = false;
  std::string compression;
};

// Opens `path`, checks that it is a complete EXR (line offsets present), finds the channels and
// reads the shiftstack attributes. Throws Error("path", reason) on any problem.
PassHeader read_pass_header(const std::string& path);

// True if `path` exists and is a complete pass of exactly `meta` (index, scene hash, shift...).
bool pass_matches(const std::string& path, const PassMeta& meta, std::string* why_not = nullptr);

// Reads rows of a pass into caller buffers, whole chunks at a time.
class PassReader {
 public:
  explicit PassReader(const PassHeader& header);
  ~PassReader();
  const PassHeader& header() const;
  // Decodes rows [y0, y1) (absolute) of the channels in `want` into dst[c] + (y - y0) * stride,
  // full data-window width. Channels absent from the file are not touched.
  void read_rows(int y0, int y1, ChannelSet want, float* const dst[kNumChannels], size_t stride);

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace shiftstack::stream
