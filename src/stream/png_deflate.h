// The previews' PNG compressor (internal to the stream library): deflate (RFC 1951) of literals
// and runs (matches at distance 1, which is what zlib's Z_RLE strategy finds), each block with
// its own Huffman code, as a zlib stream (RFC 1950), a block at a time.
//
// zlib's deflate was 8 % of a progressive sweep's samples writing preview.png and average.png
// (with the Average row filter and Z_RLE, already the fastest of its settings: docs/RESULTS.md,
// "Where a sweep's time goes"). The same tokens, coded by table lookups into a 64-bit bit buffer
// with a code per block of about 32 KiB of filtered rows, take a fraction of its time for
// about its bytes (RESULTS.md, "PNG previews without zlib"). Any inflater decodes it (tests:
// libpng reads the files back).
#pragma once

#include <cstddef>
#include <cstdint>
#include <vector>

namespace shiftstack::stream::detail {

// Huffman code lengths (at most max_len bits) for the n symbols' counts, 0 for an unused one.
// Where two or more symbols are used the code is complete; a lone used symbol gets length 1 and
// another symbol too (inflaters reject an incomplete code). Counts are flattened (halved, at
// least 1) until the lengths fit.
void huffman_lengths(const uint32_t* counts, int n, int max_len, uint8_t* lengths);

class PngDeflate {
 public:
  // The zlib header.
  void begin(std::vector<uint8_t>& out);
  // One block (not the last) coding data[0, n), n > 0, as literals and runs of a repeated byte:
  // whole bytes go to out, the rest of the bits wait for the next call.
  void block(const uint8_t* data, size_t n, std::vector<uint8_t>& out);
  // An empty last block, the stream's Adler-32: the stream is complete.
  void finish(std::vector<uint8_t>& out);

 private:
  uint64_t bits_ = 0;  // bits not yet in out, the first in the lowest
  int nbits_ = 0;
  uint32_t adler_ = 1;
  std::vector<uint16_t> tokens_;  // a block's bytes and runs
  void put(uint32_t value, int len, std::vector<uint8_t>& out);
};

}  // namespace shiftstack::stream::detail
