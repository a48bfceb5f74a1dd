// Cooperative cancellation: a process-wide flag set by a signal handler (or a test) and polled by
// long loops at safe points (between strips, between bands). Pure data, no signal code here.
#pragma once

#include <atomic>

namespace shiftstack {

// 0 while running; the signal number once cancellation was asked for.
inline std::atomic<int>& cancel_flag() {
  static std::atomic<int> flag{0};
  return flag;
}
inline bool cancelled() {
  return cancel_flag().load(std::memory_order_relaxed) != 0;
}

}  // namespace shiftstack
