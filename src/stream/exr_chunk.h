// EXR chunk codecs (internal to the stream library). ZIP / ZIPS: zlib data of the chunk's bytes
// split into even and odd halves with a delta predictor over them (OpenEXR's ImfZip), through
// libdeflate, which inflates about 2x and deflates about 2.4x faster than zlib at the same size
// (OpenEXR uses it itself from 3.2 on; Debian 12 has 3.1; docs/RESULTS.md, "Pass file
// compression"). RLE: the same split and predictor, then runs, encoded with SSE2 searches for
// where a run begins (OpenEXRCore 3.1 goes byte by byte: 6 % of a sweep's CPU writing noisy
// previews; docs/RESULTS.md, "RLE previews").
#pragma once

#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

struct libdeflate_compressor;
struct libdeflate_decompressor;

namespace shiftstack::stream::detail {

// Decodes ZIP, ZIPS and RLE chunks for merging straight into a reader's rows.
class ChunkDecoder {
 public:
  ChunkDecoder();
  ~ChunkDecoder();
  ChunkDecoder(const ChunkDecoder&) = delete;
  ChunkDecoder& operator=(const ChunkDecoder&) = delete;
  // Inflates `packed` bytes, which must give exactly `unpacked` bytes, into `out` (resized to
  // that; the caller's, so several decoders can take turns with one buffer) and undoes the
  // predictor; merge() then gives any range of the chunk's bytes. False (with why()) if the data
  // is not a zlib stream of that many bytes.
  bool inflate(const void* packed, size_t packed_size, size_t unpacked, std::vector<uint8_t>& out);
  // The same for an RLE chunk: OpenEXR's runs and literals (a signed count byte: n >= 0, a run of
  // n + 1 copies of the next byte; n < 0, -n bytes as they are) expanded into `out`, which must
  // come to exactly `unpacked` bytes, then the predictor undone. False (with why()) otherwise.
  bool unrle(const void* packed, size_t packed_size, size_t unpacked, std::vector<uint8_t>& out);
  // Bytes [offset, offset + n) (offset and n even) of the chunk `t` that inflate() or unrle()
  // gave, into out.
  static void merge(const std::vector<uint8_t>& t, size_t offset, size_t n, void* out);
  const std::string& why() const { return why_; }

 private:
  libdeflate_decompressor* inflater_ = nullptr;
  std::string why_;
};

class ZipChunkEncoder {
 public:
  // libdeflate's level 6: files no larger than zlib's default level gave.
  static constexpr int kLevel = 6;
  ZipChunkEncoder();
  ~ZipChunkEncoder();
  ZipChunkEncoder(const ZipChunkEncoder&) = delete;
  ZipChunkEncoder& operator=(const ZipChunkEncoder&) = delete;
  // Compresses n bytes; returns the size of the result at data(), or 0 where it would not be
  // smaller than n (EXR then stores the chunk raw).
  size_t encode(const void* in, size_t n);
  const uint8_t* data() const { return out_.data(); }
  // Memory held for chunks of n bytes, for memory plans: the predicted bytes, the output, and
  // libdeflate's level-6 state (668 KB by mallinfo2 around its allocation; 1 MiB counted).
  static size_t buffer_bytes(size_t n);

 private:
  libdeflate_compressor* deflater_ = nullptr;
  std::vector<uint8_t> tmp_, out_;
};

class RleChunkEncoder {
 public:
  // Encodes n bytes as an RLE chunk: the bytes OpenEXR's own encoder writes (its greedy choice of
  // runs of 3 to 128 equal bytes and literals of up to 127), returned as the size at data(), or 0
  // where that would not be smaller than n (EXR then stores the chunk raw).
  size_t encode(const void* in, size_t n);
  const uint8_t* data() const { return out_.data(); }

 private:
  std::vector<uint8_t> tmp_, out_;  // the predicted bytes and the output (ExrWriter::buffer_bytes)
};

// RLE's runs alone (exposed for its test): t's n bytes as runs and literals into out, stopping
// once more than `cap` bytes are written; returns the bytes written (out holds cap + 129).
size_t rle_runs(const uint8_t* t, size_t n, uint8_t* out, size_t cap);

// ZIP's predictor undone in place (exposed for its test): t[i] += t[i - 1] - 128, in order. With
// AVX2 where the CPU has it, else SSE2 (undo_predictor_sse2, also exposed for its test).
void undo_predictor(uint8_t* t, size_t n);
void undo_predictor_sse2(uint8_t* t, size_t n);
// The encoder's first steps (exposed for its test): the sequence s of in's even bytes, then its
// odd ones, stored as t[k] = s[k] - s[k - 1] + 128 (t[0] = s[0]).
void split_and_predict(const uint8_t* in, size_t n, uint8_t* t);

// HALF values (IEEE 754 binary16, as EXR stores them) to float, exactly (subnormals, infinities
// and NaNs included): with F16C where the CPU has it, else half_to_float_scalar (exposed for its
// test).
void half_to_float(const uint16_t* in, size_t n, float* out);
void half_to_float_scalar(const uint16_t* in, size_t n, float* out);

}  // namespace shiftstack::stream::detail
