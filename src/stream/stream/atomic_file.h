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

 private:
  std::string final_, temp_;
  bool committed_ = false;
};

// Writes `data` to `path` atomically.
void write_file_atomic(const std::string& path, const std::string& data);
// Creates the folder (and parents) if needed and checks that it is writable; throws Error.
void ensure_writable_dir(const std::string& dir);
// strerror(errno) as std::string.
std::string errno_text(int err);

}  // namespace shiftstack::stream
