#include "stream/atomic_file.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <atomic>
#include <cerrno>
#include <cstdio>
#include <cstring>
#include <filesystem>

#include "core/error.h"

namespace shiftstack::stream {

namespace fs = std::filesystem;

std::string errno_text(int err) {
  return std::strerror(err);
}

namespace {
std::string temp_name_for(const std::string& final_path) {
  static std::atomic<unsigned> counter{0};
  fs::path p(final_path);
  const std::string name = "." + p.filename().string() + ".tmp" + std::to_string(getpid()) + "_" +
                           std::to_string(counter.fetch_add(1));
  return (p.parent_path() / name).string();
}

void fsync_path(const std::string& path, bool dir) {
  const int fd = ::open(path.c_str(), dir ? (O_RDONLY | O_DIRECTORY) : O_RDONLY);
  if (fd < 0) throw Error(path, "cannot open for fsync: " + errno_text(errno));
  const int rc = ::fsync(fd);
  const int err = errno;
  ::close(fd);
  if (rc != 0 && !(dir && (err == EINVAL || err == EROFS)))
    throw Error(path, "fsync failed: " + errno_text(err));
}
}  // namespace

AtomicFile::AtomicFile(std::string final_path)
    : final_(std::move(final_path)), temp_(temp_name_for(final_)) {}

AtomicFile::~AtomicFile() {
  if (!committed_) ::unlink(temp_.c_str());
}

void AtomicFile::commit() {
  fsync_path(temp_, false);
  if (::rename(temp_.c_str(), final_.c_str()) != 0)
    throw Error(final_, "cannot rename into place: " + errno_text(errno));
  committed_ = true;
  std::string dir = fs::path(final_).parent_path().string();
  fsync_path(dir.empty() ? "." : dir, true);
}

void write_file_atomic(const std::string& path, const std::string& data) {
  AtomicFile af(path);
  FILE* f = std::fopen(af.temp_path().c_str(), "wb");
  if (!f) throw Error(path, "cannot write: " + errno_text(errno));
  const size_t n = std::fwrite(data.data(), 1, data.size(), f);
  const int err = errno;
  if (std::fclose(f) != 0 || n != data.size())
    throw Error(path, "write failed: " + errno_text(n != data.size() ? err : errno));
  af.commit();
}

void ensure_writable_dir(const std::string& dir) {
  std::error_code ec;
  fs::create_directories(dir, ec);
  if (ec) throw Error(dir, "cannot create output folder: " + ec.message());
  if (!fs::is_directory(dir)) throw Error(dir, "not a folder");
  if (::access(dir.c_str(), W_OK | X_OK) != 0)
    throw Error(dir, "output folder is not writable: " + errno_text(errno));
}

}  // namespace shiftstack::stream
