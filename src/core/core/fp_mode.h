// The floating-point mode of the calling thread (x86 MXCSR), set for a scope and restored after.
// The renderer flushes denormals while tracing (Embree's advice); everything that must give the
// same bits whatever thread runs it (the filter kernels and the sweep around them: `run` filters
// on workers that traced before, and Embree's own tasks leave them flushing) computes with IEEE
// denormals.
#pragma once

#include <xmmintrin.h>

#include <algorithm>
#include <cmath>

namespace shiftstack {

// k of the power of two 2^k nearest v (round(log2 v)), within [-100, 100]; 0 where v is not a
// positive finite number. The exact rescalings that keep float arithmetic near 1 take it: the
// renderer's scene units (v the scene's extent), the sweep's display units (v the exposure).
inline int nearest_power_of_two_exponent(double v) {
  if (!(v > 0.0) || !std::isfinite(v)) return 0;
  return std::clamp(int(std::lround(std::log2(v))), -100, 100);
}

class ScopedFpMode {
 public:
  enum Denormals { Ieee, Flush };
  explicit ScopedFpMode(Denormals d) : saved_(_mm_getcsr()) {
    constexpr unsigned int kFtzDaz = 0x8040u;  // flush-to-zero (bit 15), denormals-are-zero (6)
    _mm_setcsr(d == Flush ? (saved_ | kFtzDaz) : (saved_ & ~kFtzDaz));
  }
  ~ScopedFpMode() { _mm_setcsr(saved_); }
  ScopedFpMode(const ScopedFpMode&) = delete;
  ScopedFpMode& operator=(const ScopedFpMode&) = delete;

 private:
  unsigned int saved_;
};

}  // namespace shiftstack
