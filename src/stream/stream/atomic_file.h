// Atomic file replacement: write under a temp name in the same folder, fsync, rename over the
// final name, fsync the folder. A reader never sees a half-written file under the final name.
#pragma once

#include <string>

namespace shiftstack::stream {

class AtomicFile {
 public:
  explicit AtomicFile(std::string final_path);
  ~AtomicFile();  // removes the temp file unless commit() succeeded
  AtomicFile(const AtomicFile&) = delete;
  AtomicFile& operator=(const AtomicFile&) = delete;

  const std::string& temp_path() const { return temp_; }
  const std::string& final_path() const { return final_; }
  // fsync the temp file, rename it to the final name, fsync the folder. Throws Error on failure
  // (the final name then still holds its previous content, if any).
  void commit();
  // Starts writing what the temp file holds so far to disk, 2 MiB at a time, without waiting
  // (Linux sync_file_range), so that commit()'s fsync has only the rest to wait for: the writers
  // call it after every band of rows (docs/RESULTS.md, "First touch"). A hint; nothing where the
  // system lacks it.
  void start_writeback();

 private:
  std::string final_, temp_;
  bool committed_ = false;
  int hint_fd_ = -1;  // the temp file, opened by the first start_writeback()
  long long hinted_ = 0;
};

// Writes `data` to `path` atomically.
void write_file_atomic(const std::string& path, const std::string& data);
// Creates the folder (and parents) if needed and checks that it is writable; throws Error.
void ensure_writable_dir(const std::string& dir);
// One process at a time in an output folder: `run`, `filter` and `filter --watch` hold an
// exclusive flock on DIR/.shiftstack.lock (the holder's pid written in it) while they write there,
// so that a second one started on the same folder (a batch job relaunched while the first still
// runs) is refused, naming the pid, instead of rendering and writing the same files beside it.
// The kernel drops the lock when the process ends, however it ends (kill -9 too), so a rerun
// resumes; the file stays. Where the file system has no flock, a warning, and no lock.
class FolderLock {
 public:
  explicit FolderLock(const std::string& dir);  // throws Error if another process holds it
  ~FolderLock();
  FolderLock(const FolderLock&) = delete;
  FolderLock& operator=(const FolderLock&) = delete;

 private:
  int fd_ = -1;
};

// Temp files that a process of this machine, now gone (killed: its AtomicFile could not remove
// them), left in `dir`: removed, so that a long run killed again and again does not fill the
// disk with them (a pass at 16384^2 is gigabytes). A temp file names its writer's host and pid;
// one of a live process, of another machine sharing the folder, or of an older version's naming
// is left alone.
struct StaleTemps {
  int files = 0;
  double bytes = 0;
};
// With `who`, a log line "WHO: removed N temp files (X MB) ..." where any were.
StaleTemps remove_stale_temps(const std::string& dir, const char* who = nullptr);

// strerror(errno) as std::string.
std::string errno_text(int err);

}  // namespace shiftstack::stream
