#include "core/progress.h"

#include <unistd.h>

#include <cstdio>

namespace shiftstack {

namespace {
std::mutex& log_mutex() {
  static std::mutex m;
  return m;
}
std::string fmt_seconds(double s) {
  char buf[32];
  if (s < 60)
    std::snprintf(buf, sizeof buf, "%.1fs", s);
  else if (s < 3600)
    std::snprintf(buf, sizeof buf, "%dm%02ds", int(s) / 60, int(s) % 60);
  else
    std::snprintf(buf, sizeof buf, "%dh%02dm", int(s) / 3600, (int(s) / 60) % 60);
  return buf;
}
}  // namespace

void log_line(const std::string& line) {
  std::lock_guard<std::mutex> lock(log_mutex());
  std::fprintf(stderr, "%s\n", line.c_str());
  std::fflush(stderr);
}

ProgressReporter::ProgressReporter(std::string label, int64_t total, bool quiet)
    : label_(std::move(label)),
      total_(total > 0 ? total : 1),
      quiet_(quiet),
      tty_(isatty(STDERR_FILENO) != 0),
      start_(std::chrono::steady_clock::now()),
      last_print_(start_) {}

ProgressReporter::~ProgressReporter() {
  done();
}

void ProgressReporter::add(int64_t units) {
  done_units_.fetch_add(units, std::memory_order_relaxed);
  if (quiet_ || !tty_) return;
  auto now = std::chrono::steady_clock::now();
  std::unique_lock<std::mutex> lock(mutex_, std::try_to_lock);
  if (!lock.owns_lock()) return;
  if (now - last_print_ < std::chrono::milliseconds(200)) return;
  last_print_ = now;
  print(false);
}

void ProgressReporter::set_status(const std::string& status) {
  std::lock_guard<std::mutex> lock(mutex_);
  status_ = status;
  if (!quiet_ && !tty_ && !status.empty()) {
    char buf[64];
    std::snprintf(buf, sizeof buf, " (%.1fs)", elapsed_seconds());
    log_line(label_ + ": " + status + buf);
  }
}

double ProgressReporter::elapsed_seconds() const {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - start_).count();
}

void ProgressReporter::print(bool final) {
  const int64_t d = done_units_.load(std::memory_order_relaxed);
  const double frac = std::min(1.0, double(d) / double(total_));
  const double el = elapsed_seconds();
  std::string line = "\r" + label_;
  if (!status_.empty()) line += " " + status_;
  char buf[128];
  std::snprintf(buf, sizeof buf, " %5.1f%% elapsed %s", 100.0 * frac, fmt_seconds(el).c_str());
  line += buf;
  if (!final && frac > 0.001) line += " eta " + fmt_seconds(el * (1.0 - frac) / frac);
  line += "\x1b[K";
  if (final) line += "\n";
  std::lock_guard<std::mutex> lock(log_mutex());
  std::fputs(line.c_str(), stderr);
  std::fflush(stderr);
}

void ProgressReporter::done() {
  std::lock_guard<std::mutex> lock(mutex_);
  if (finished_) return;
  finished_ = true;
  if (!quiet_ && tty_) print(true);
}

}  // namespace shiftstack
