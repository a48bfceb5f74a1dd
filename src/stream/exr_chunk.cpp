#include "exr_chunk.h"

#include <libdeflate.h>

#include <algorithm>
#include <cstring>
#include <new>

#ifdef __SSE2__
#include <emmintrin.h>
#endif
#if defined(__x86_64__) && defined(__GNUC__)
#include <cpuid.h>
#include <immintrin.h>
#endif

namespace shiftstack::stream::detail {

// Undoes ZIP's predictor in place: byte i was stored as t[i] - t[i - 1] + 128 (mod 256), so t is
// a running sum. With SSE2, 16 bytes at a time: their prefix sums in four shifted adds, plus the
// last sum before them. The running sum is a chain from block to block (the carry), so its
// latency sets the speed: AVX2 (below) carries once per 32 bytes.
void undo_predictor_sse2(uint8_t* t, size_t n) {
  if (n < 2) return;
  size_t i = 1;
#ifdef __SSE2__
  const __m128i bias = _mm_set1_epi8(char(-128));
  __m128i carry = _mm_set1_epi8(char(t[0]));
  for (; i + 16 <= n; i += 16) {
    __m128i v = _mm_add_epi8(_mm_loadu_si128(reinterpret_cast<const __m128i*>(t + i)), bias);
    v = _mm_add_epi8(v, _mm_slli_si128(v, 1));
    v = _mm_add_epi8(v, _mm_slli_si128(v, 2));
    v = _mm_add_epi8(v, _mm_slli_si128(v, 4));
    v = _mm_add_epi8(v, _mm_slli_si128(v, 8));
    v = _mm_add_epi8(v, carry);
    _mm_storeu_si128(reinterpret_cast<__m128i*>(t + i), v);
    // the last byte in every lane, without a trip through memory
    __m128i last = _mm_srli_si128(v, 15);
    last = _mm_unpacklo_epi8(last, last);
    last = _mm_unpacklo_epi16(last, last);
    carry = _mm_shuffle_epi32(last, 0);
  }
#endif
  for (; i < n; ++i) t[i] = uint8_t(t[i - 1] + t[i] - 128);
}

#if defined(__x86_64__) && defined(__GNUC__)
// 32 bytes at a time: the prefix sums within each 16-byte half (AVX2's byte shifts stay in their
// half), the first half's last sum added to the second half, then the carry, broadcast from the
// block before's last byte.
__attribute__((target("avx2"))) void undo_predictor_avx2(uint8_t* t, size_t n) {
  if (n < 2) return;
  size_t i = 1;
  const __m256i bias = _mm256_set1_epi8(char(-128)), fifteen = _mm256_set1_epi8(15);
  __m256i carry = _mm256_set1_epi8(char(t[0]));
  for (; i + 32 <= n; i += 32) {
    __m256i v = _mm256_add_epi8(_mm256_loadu_si256(reinterpret_cast<const __m256i*>(t + i)), bias);
    v = _mm256_add_epi8(v, _mm256_slli_si256(v, 1));
    v = _mm256_add_epi8(v, _mm256_slli_si256(v, 2));
    v = _mm256_add_epi8(v, _mm256_slli_si256(v, 4));
    v = _mm256_add_epi8(v, _mm256_slli_si256(v, 8));
    // (0, first half) with its byte 15 in every byte: the first half's total, into the second
    const __m256i low = _mm256_permute2x128_si256(v, v, 0x08);
    v = _mm256_add_epi8(v, _mm256_shuffle_epi8(low, fifteen));
    v = _mm256_add_epi8(v, carry);
    _mm256_storeu_si256(reinterpret_cast<__m256i*>(t + i), v);
    // byte 31 in every byte
    carry = _mm256_shuffle_epi8(_mm256_permute2x128_si256(v, v, 0x11), fifteen);
  }
  undo_predictor_sse2(t + i - 1, n - i + 1);  // the tail, from the last sum
}
#endif

void undo_predictor(uint8_t* t, size_t n) {
#if defined(__x86_64__) && defined(__GNUC__)
  static const bool avx2 = __builtin_cpu_supports("avx2");
  if (avx2) return undo_predictor_avx2(t, n);
#endif
  undo_predictor_sse2(t, n);
}

void half_to_float_scalar(const uint16_t* in, size_t n, float* out) {
  for (size_t i = 0; i < n; ++i) {
    const uint32_t h = in[i], sign = (h & 0x8000u) << 16, e = (h >> 10) & 0x1f, m = h & 0x3ff;
    uint32_t bits;
    if (e == 0x1f) {
      bits = sign | 0x7f800000u | (m << 13);  // infinity, or NaN with its payload
    } else if (e != 0) {
      bits = sign | ((e + 112) << 23) | (m << 13);  // normal: exponent bias 15 -> 127
    } else if (m == 0) {
      bits = sign;  // +-0
    } else {        // subnormal: m * 2^-24, normalised
      int shift = 0;
      uint32_t mm = m;
      while (!(mm & 0x400u)) {
        mm <<= 1;
        ++shift;
      }
      bits = sign | (uint32_t(113 - shift) << 23) | ((mm & 0x3ffu) << 13);
    }
    std::memcpy(out + i, &bits, sizeof bits);
  }
}

#if defined(__x86_64__) && defined(__GNUC__)
namespace {
__attribute__((target("avx,f16c"))) void half_to_float_f16c(const uint16_t* in, size_t n,
                                                            float* out) {
  size_t i = 0;
  for (; i + 8 <= n; i += 8)
    _mm256_storeu_ps(out + i,
                     _mm256_cvtph_ps(_mm_loadu_si128(reinterpret_cast<const __m128i*>(in + i))));
  half_to_float_scalar(in + i, n - i, out + i);
}
}  // namespace
#endif

void half_to_float(const uint16_t* in, size_t n, float* out) {
#if defined(__x86_64__) && defined(__GNUC__)
  // F16C by CPUID (leaf 1, ECX bit 29: clang's __builtin_cpu_supports does not know it); "avx"
  // also says that the OS saves the YMM state
  static const bool f16c = [] {
    unsigned a = 0, b = 0, c = 0, d = 0;
    return __builtin_cpu_supports("avx") && __get_cpuid(1, &a, &b, &c, &d) && (c & (1u << 29));
  }();
  if (f16c) return half_to_float_f16c(in, n, out);
#endif
  half_to_float_scalar(in, n, out);
}

ChunkDecoder::ChunkDecoder() : inflater_(libdeflate_alloc_decompressor()) {
  if (!inflater_) throw std::bad_alloc();
}

ChunkDecoder::~ChunkDecoder() {
  libdeflate_free_decompressor(inflater_);
}

bool ChunkDecoder::inflate(const void* packed, size_t packed_size, size_t unpacked,
                           std::vector<uint8_t>& out) {
  why_.clear();
  if (out.capacity() < unpacked) out.reserve(unpacked);  // exactly: resize() alone may double it
  out.resize(unpacked);
  size_t got = 0;
  const libdeflate_result r =
      libdeflate_zlib_decompress(inflater_, packed, packed_size, out.data(), unpacked, &got);
  if (r != LIBDEFLATE_SUCCESS || got != unpacked) {
    why_ = r == LIBDEFLATE_INSUFFICIENT_SPACE || (r == LIBDEFLATE_SUCCESS && got != unpacked)
               ? "ZIP data does not inflate to the chunk's size"
               : "corrupt ZIP data";
    return false;
  }
  undo_predictor(out.data(), unpacked);
  return true;
}

bool ChunkDecoder::unrle(const void* packed, size_t packed_size, size_t unpacked,
                         std::vector<uint8_t>& out) {
  why_.clear();
  if (out.capacity() < unpacked) out.reserve(unpacked);  // exactly, as inflate()
  out.resize(unpacked);
  const uint8_t* in = static_cast<const uint8_t*>(packed);
  uint8_t* t = out.data();
  size_t i = 0, o = 0;
  while (i < packed_size) {
    const int c = int(int8_t(in[i++]));
    const size_t len = c < 0 ? size_t(-c) : size_t(c) + 1;
    const size_t takes = c < 0 ? len : 1;  // input bytes after the count
    if (takes > packed_size - i || len > unpacked - o) {
      why_ = takes > packed_size - i ? "RLE data ends inside a run"
                                     : "RLE data expands past the chunk's size";
      return false;
    }
    if (c < 0)
      std::memcpy(t + o, in + i, len);
    else
      std::memset(t + o, in[i], len);
    i += takes;
    o += len;
  }
  if (o != unpacked) {
    why_ = "RLE data does not expand to the chunk's size";
    return false;
  }
  undo_predictor(t, unpacked);
  return true;
}

void ChunkDecoder::merge(const std::vector<uint8_t>& t, size_t offset, size_t n, void* out) {
  // Bytes 0, 2, 4, ... of the chunk were its first (size + 1) / 2, the odd ones the rest.
  const size_t i0 = offset / 2, pairs = n / 2;
  const uint8_t* a = t.data() + i0;
  const uint8_t* b = t.data() + (t.size() + 1) / 2 + i0;
  uint8_t* o = static_cast<uint8_t*>(out);
  size_t i = 0;
#ifdef __SSE2__
  for (; i + 16 <= pairs; i += 16) {
    const __m128i va = _mm_loadu_si128(reinterpret_cast<const __m128i*>(a + i));
    const __m128i vb = _mm_loadu_si128(reinterpret_cast<const __m128i*>(b + i));
    _mm_storeu_si128(reinterpret_cast<__m128i*>(o + 2 * i), _mm_unpacklo_epi8(va, vb));
    _mm_storeu_si128(reinterpret_cast<__m128i*>(o + 2 * i + 16), _mm_unpackhi_epi8(va, vb));
  }
#endif
  for (; i < pairs; ++i) {
    o[2 * i] = a[i];
    o[2 * i + 1] = b[i];
  }
}

// t[k] = s[k] - s[k - 1] + 128 for the split sequence s (even bytes of in, then odd ones), each
// s[k] read straight from in: no buffer for the split itself.
void split_and_predict(const uint8_t* in, size_t n, uint8_t* t) {
  if (n == 0) return;
  const size_t pairs = n / 2, half = (n + 1) / 2;
  uint8_t* a = t;         // s[0 .. half): in[0], in[2], ...
  uint8_t* b = t + half;  // s[half ..): in[1], in[3], ...
  a[0] = in[0];
  size_t i = 1;
#ifdef __SSE2__
  const __m128i lo = _mm_set1_epi16(0x00ff), bias = _mm_set1_epi8(char(-128));
  auto evens = [&](__m128i v0, __m128i v1) {
    return _mm_packus_epi16(_mm_and_si128(v0, lo), _mm_and_si128(v1, lo));
  };
  auto odds = [](__m128i v0, __m128i v1) {
    return _mm_packus_epi16(_mm_srli_epi16(v0, 8), _mm_srli_epi16(v1, 8));
  };
  for (; i + 16 <= pairs; i += 16) {  // in[2i - 2 .. 2i + 31], all within in[0 .. n)
    const __m128i v0 = _mm_loadu_si128(reinterpret_cast<const __m128i*>(in + 2 * i));
    const __m128i v1 = _mm_loadu_si128(reinterpret_cast<const __m128i*>(in + 2 * i + 16));
    const __m128i p0 = _mm_loadu_si128(reinterpret_cast<const __m128i*>(in + 2 * i - 2));
    const __m128i p1 = _mm_loadu_si128(reinterpret_cast<const __m128i*>(in + 2 * i + 14));
    _mm_storeu_si128(reinterpret_cast<__m128i*>(a + i),
                     _mm_sub_epi8(_mm_add_epi8(evens(v0, v1), bias), evens(p0, p1)));
    _mm_storeu_si128(reinterpret_cast<__m128i*>(b + i),
                     _mm_sub_epi8(_mm_add_epi8(odds(v0, v1), bias), odds(p0, p1)));
  }
#endif
  for (; i < pairs; ++i) {
    a[i] = uint8_t(in[2 * i] - in[2 * i - 2] + 128);
    b[i] = uint8_t(in[2 * i + 1] - in[2 * i - 1] + 128);
  }
  if ((n & 1) && pairs > 0) a[pairs] = uint8_t(in[n - 1] - in[n - 3] + 128);
  if (pairs > 0) b[0] = uint8_t(in[1] - in[2 * (half - 1)] + 128);  // after s[half - 1]
}

ZipChunkEncoder::ZipChunkEncoder() : deflater_(libdeflate_alloc_compressor(kLevel)) {
  if (!deflater_) throw std::bad_alloc();
}

ZipChunkEncoder::~ZipChunkEncoder() {
  libdeflate_free_compressor(deflater_);
}

size_t ZipChunkEncoder::encode(const void* in, size_t n) {
  if (n == 0) return 0;
  tmp_.resize(n);
  split_and_predict(static_cast<const uint8_t*>(in), n, tmp_.data());
  out_.resize(n);  // a result that does not fit in n bytes is not smaller: stored raw
  const size_t got = libdeflate_zlib_compress(deflater_, tmp_.data(), n, out_.data(), n);
  return got < n ? got : 0;
}

size_t ZipChunkEncoder::buffer_bytes(size_t n) {
  return 2 * n + (size_t(1) << 20);
}

namespace {
// The first p in [from, lim) where t[p] == t[p + 1] == t[p + 2] with p + 2 < n (where a run of 3
// begins), or lim. Noisy floats leave runs rare, so this is where RLE's time goes.
size_t next_run(const uint8_t* t, size_t from, size_t lim, size_t n) {
  size_t p = from;
#ifdef __SSE2__
  for (; p < lim && p + 18 <= n; p += 16) {
    const __m128i a = _mm_loadu_si128(reinterpret_cast<const __m128i*>(t + p));
    const __m128i b = _mm_loadu_si128(reinterpret_cast<const __m128i*>(t + p + 1));
    const __m128i c = _mm_loadu_si128(reinterpret_cast<const __m128i*>(t + p + 2));
    const int m = _mm_movemask_epi8(_mm_and_si128(_mm_cmpeq_epi8(a, b), _mm_cmpeq_epi8(b, c)));
    if (m) return std::min(lim, p + size_t(__builtin_ctz(unsigned(m))));
  }
#endif
  for (; p < lim; ++p)
    if (p + 2 < n && t[p] == t[p + 1] && t[p + 1] == t[p + 2]) return p;
  return lim;
}
}  // namespace

// OpenEXR's greedy choice: at i, the run of t[i] (at most 128 bytes) if it is 3 or longer, stored
// as (length - 1, byte); else a literal from i up to where the next run of 3 begins, at most 127
// bytes, stored as (-length, bytes).
size_t rle_runs(const uint8_t* t, size_t n, uint8_t* out, size_t cap) {
  size_t i = 0, o = 0;
  while (i < n && o <= cap) {
    const size_t run_end = std::min(n, i + 128);
    size_t j = i + 1;
    while (j < run_end && t[j] == t[i]) ++j;
    if (j - i >= 3) {
      out[o++] = uint8_t(j - i - 1);
      out[o++] = t[i];
      i = j;
      continue;
    }
    const size_t end = next_run(t, j, std::min(n, i + 127), n);
    out[o++] = uint8_t(-int(end - i));
    std::memcpy(out + o, t + i, end - i);
    o += end - i;
    i = end;
  }
  return o;
}

size_t RleChunkEncoder::encode(const void* in, size_t n) {
  if (n == 0) return 0;
  tmp_.resize(n);
  split_and_predict(static_cast<const uint8_t*>(in), n, tmp_.data());
  out_.resize(n + 129);  // rle_runs stops once past n: the chunk is then stored raw
  const size_t got = rle_runs(tmp_.data(), n, out_.data(), n);
  return got < n ? got : 0;
}

}  // namespace shiftstack::stream::detail
