// The one progress reporter: an atomic work counter that any thread may advance, printing a live
// line on a terminal (rate limited, built whole and written under a lock) or plain lines elsewhere.
// Also the one place that writes log lines to stderr, so lines never interleave.
#pragma once

#include <atomic>
#include <chrono>
#include <cstdint>
#include <mutex>
#include <string>

namespace shiftstack {

// Writes one whole line to stderr under the process-wide log lock.
void log_line(const std::string& line);

class ProgressReporter {
 public:
  // total: units of work (e.g. pixel rows); label: prefix of the line; quiet: print nothing.
  ProgressReporter(std::string label, int64_t total, bool quiet = false);
  ~ProgressReporter();
  void add(int64_t units);
  // Free text shown after the percentage (e.g. "pass 3/8"); thread safe.
  void set_status(const std::string& status);
  void done();
  double elapsed_seconds() const;

 private:
  void print(bool final);
  std::string label_;
  int64_t total_;
  bool quiet_, tty_;
  std::atomic<int64_t> done_units_{0};
  std::mutex mutex_;
  std::string status_;
  std::chrono::steady_clock::time_point start_, last_print_;
  bool finished_ = false;
};

}  // namespace shiftstack
