#include "png_deflate.h"

#include <libdeflate.h>

#include <algorithm>
#include <cstring>

namespace shiftstack::stream::detail {

namespace {
// Depths of the leaves of a Huffman tree over the used symbols (sorted by count), two queues.
void tree_depths(const std::vector<std::pair<uint64_t, int>>& leaves, std::vector<int>& depth) {
  const size_t m = leaves.size();
  // nodes 0..m-1 are the leaves, m.. the merged ones; parent[] links every node to its parent
  std::vector<uint64_t> w(2 * m);
  std::vector<int> parent(2 * m, -1);
  for (size_t i = 0; i < m; ++i) w[i] = leaves[i].first;
  size_t leaf = 0, inner = m, next = m;
  auto take = [&] {
    if (leaf < m && (inner >= next || w[leaf] <= w[inner])) return leaf++;
    return inner++;
  };
  while (next < 2 * m - 1) {
    const size_t a = take(), b = take();
    w[next] = w[a] + w[b];
    parent[a] = parent[b] = int(next);
    ++next;
  }
  std::vector<int> d(2 * m, 0);
  for (size_t i = 2 * m - 1; i-- > 0;)
    if (parent[i] >= 0) d[i] = d[size_t(parent[i])] + 1;
  depth.assign(d.begin(), d.begin() + long(m));
}
}  // namespace

void huffman_lengths(const uint32_t* counts, int n, int max_len, uint8_t* lengths) {
  std::fill_n(lengths, n, uint8_t(0));
  std::vector<uint64_t> c(counts, counts + n);
  std::vector<std::pair<uint64_t, int>> leaves;
  std::vector<int> depth;
  for (;;) {
    leaves.clear();
    for (int s = 0; s < n; ++s)
      if (c[size_t(s)]) leaves.push_back({c[size_t(s)], s});
    if (leaves.empty()) return;
    if (leaves.size() == 1) {  // one symbol: two codes of one bit, one unused
      lengths[leaves[0].second] = 1;
      lengths[leaves[0].second == 0 ? 1 : 0] = 1;
      return;
    }
    std::sort(leaves.begin(), leaves.end());
    tree_depths(leaves, depth);
    if (*std::max_element(depth.begin(), depth.end()) <= max_len) break;
    for (auto& v : c)
      if (v) v = std::max<uint64_t>(1, v >> 1);
  }
  for (size_t i = 0; i < leaves.size(); ++i) lengths[leaves[i].second] = uint8_t(depth[i]);
}

namespace {
// Canonical codes (RFC 1951 3.2.2), bit-reversed for the LSB-first stream.
void canonical_codes(const uint8_t* len, int n, uint16_t* code) {
  int bl_count[16] = {};
  for (int s = 0; s < n; ++s) ++bl_count[len[s]];
  bl_count[0] = 0;
  int next[16] = {};
  for (int b = 1, c = 0; b < 16; ++b) next[b] = c = (c + bl_count[b - 1]) << 1;
  for (int s = 0; s < n; ++s) {
    if (!len[s]) continue;
    unsigned v = unsigned(next[len[s]]++), r = 0;
    for (int b = 0; b < len[s]; ++b) r |= ((v >> b) & 1u) << (len[s] - 1 - b);
    code[s] = uint16_t(r);
  }
}
constexpr int kCodeLengthOrder[19] = {16, 17, 18, 0, 8,  7, 9,  6, 10, 5,
                                      11, 4,  12, 3, 13, 2, 14, 1, 15};
}  // namespace

void PngDeflate::put(uint32_t value, int len, std::vector<uint8_t>& out) {
  bits_ |= uint64_t(value) << nbits_;
  nbits_ += len;
  while (nbits_ >= 8) {
    out.push_back(uint8_t(bits_));
    bits_ >>= 8;
    nbits_ -= 8;
  }
}

void PngDeflate::begin(std::vector<uint8_t>& out) {
  out.push_back(0x78);  // deflate, 32 KiB window
  out.push_back(0x01);  // no dictionary, (0x78 << 8 | 0x01) % 31 == 0
  bits_ = 0;
  nbits_ = 0;
  adler_ = 1;
}

namespace {
// Length codes 257..285 (RFC 1951 3.2.5): for a match of `len` bytes (3..258), its symbol, the
// extra bits and their value.
struct LengthCode {
  uint16_t symbol;
  uint8_t extra_bits;
  uint8_t extra;
};
struct LengthTable {
  LengthCode of[259];
  LengthTable() {
    static const int base[29] = {3,  4,  5,  6,  7,  8,  9,  10, 11,  13,  15,  17,  19,  23, 27,
                                 31, 35, 43, 51, 59, 67, 83, 99, 115, 131, 163, 195, 227, 258};
    static const int extra[29] = {0, 0, 0, 0, 0, 0, 0, 0, 1, 1, 1, 1, 2, 2, 2,
                                  2, 3, 3, 3, 3, 4, 4, 4, 4, 5, 5, 5, 5, 0};
    for (int c = 0; c < 29; ++c) {
      const int last = c == 28 ? 258 : (c == 27 ? 257 : base[c + 1] - 1);
      for (int l = base[c]; l <= last; ++l)
        of[l] = {uint16_t(257 + c), uint8_t(extra[c]), uint8_t(l - base[c])};
    }
  }
};
const LengthTable& length_table() {
  static const LengthTable t;
  return t;
}
}  // namespace

void PngDeflate::block(const uint8_t* data, size_t n, std::vector<uint8_t>& out) {
  adler_ = uint32_t(libdeflate_adler32(adler_, data, n));
  const LengthTable& lt = length_table();
  // Tokens: a byte (0..255), or 256 + the length of a run repeating the byte before it
  // (a match at distance 1, 3..258 bytes): the filtered rows of flat regions are runs of 0.
  tokens_.resize(n);
  uint32_t counts[286] = {};
  size_t t = 0;
  bool any_match = false;
  for (size_t i = 0; i < n;) {
    const uint8_t b = data[i];
    tokens_[t++] = b;
    ++counts[b];
    size_t j = i + 1;
    while (j < n && data[j] == b) ++j;
    size_t run = j - i - 1;
    while (run >= 3) {
      size_t l = std::min<size_t>(run, 258);
      if (run - l > 0 && run - l < 3) l -= 3 - (run - l);  // leave a match of 3 for the rest
      tokens_[t++] = uint16_t(256 + l);
      ++counts[lt.of[l].symbol];
      any_match = true;
      run -= l;
    }
    for (; run > 0; --run) {
      tokens_[t++] = b;
      ++counts[b];
    }
    i = j;
  }
  counts[256] = 1;   // end of block
  uint8_t len[287];  // 286 literal/length codes, then the one distance code (distance 1)
  huffman_lengths(counts, 286, 15, len);
  int hlit = 286;
  while (hlit > 257 && len[hlit - 1] == 0) --hlit;
  uint16_t code[286] = {};
  canonical_codes(len, hlit, code);
  // One distance code: where it is used, one bit (RFC 1951: a single code of length one, one
  // unused); where not, none (a single length of zero).
  len[hlit] = any_match ? 1 : 0;
  const int nlen = hlit + 1;
  uint32_t cl_counts[19] = {};
  for (int s = 0; s < nlen; ++s) ++cl_counts[len[s]];
  uint8_t cl_len[19];
  huffman_lengths(cl_counts, 19, 7, cl_len);
  uint16_t cl_code[19] = {};
  canonical_codes(cl_len, 19, cl_code);
  int hclen = 19;
  while (hclen > 4 && cl_len[kCodeLengthOrder[hclen - 1]] == 0) --hclen;

  put(2u << 1, 3, out);  // BFINAL 0, BTYPE 2 (dynamic Huffman)
  put(uint32_t(hlit - 257), 5, out);
  put(0, 5, out);  // HDIST: 1 code
  put(uint32_t(hclen - 4), 4, out);
  for (int k = 0; k < hclen; ++k) put(cl_len[kCodeLengthOrder[k]], 3, out);
  for (int s = 0; s < nlen; ++s) put(cl_code[len[s]], cl_len[len[s]], out);

  // The tokens: 8 bytes of the bit buffer stored after every code, advanced by whole bytes. A
  // literal is one code (at most 15 bits); a run its length code, extra bits and the distance's
  // one bit (code 0), at most 21 bits.
  uint32_t table[256];
  for (int s = 0; s < 256; ++s) table[s] = uint32_t(code[s]) | uint32_t(len[s]) << 16;
  const size_t at = out.size();
  out.resize(at + t * 3 + 16);
  uint8_t* p = out.data() + at;
  uint64_t bits = bits_;
  int nbits = nbits_;
  for (size_t k = 0; k < t; ++k) {
    const uint16_t tok = tokens_[k];
    if (tok < 256) {
      const uint32_t e = table[tok];
      bits |= uint64_t(e & 0xffff) << nbits;
      nbits += int(e >> 16);
    } else {
      const LengthCode& c = lt.of[tok - 256];
      bits |= uint64_t(code[c.symbol]) << nbits;
      nbits += len[c.symbol];
      bits |= uint64_t(c.extra) << nbits;
      nbits += c.extra_bits;
      nbits += 1;  // distance code 0: the one-bit code 0
    }
    std::memcpy(p, &bits, 8);  // little-endian: the first bits in the first byte
    p += nbits >> 3;
    bits >>= nbits & ~7;
    nbits &= 7;
  }
  out.resize(size_t(p - out.data()));
  bits_ = bits;
  nbits_ = nbits;
  put(code[256], len[256], out);
}

void PngDeflate::finish(std::vector<uint8_t>& out) {
  put(1u | 1u << 1, 3, out);  // BFINAL 1, BTYPE 1 (fixed codes)
  put(0, 7, out);             // end of block: 256 is the 7-bit code 0000000
  if (nbits_ > 0) put(0, 8 - nbits_, out);
  for (int b = 3; b >= 0; --b) out.push_back(uint8_t(adler_ >> (8 * b)));
}

}  // namespace shiftstack::stream::detail
