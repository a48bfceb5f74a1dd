#include "stream/atomic_file.h"

#include <fcntl.h>
#include <signal.h>
#include <sys/file.h>
#include <sys/stat.h>
#include <unistd.h>

#include <atomic>
#include <cerrno>
#include <cstdio>
#include <cstring>
#include <filesystem>

#include "core/error.h"
#include "core/pass_meta.h"
#include "core/progress.h"

namespace shiftstack::stream {

namespace fs = std::filesystem;

std::string errno_text(int err) {
  return std::strerror(err);
}

namespace {
// This machine, as a temp file name holds it: 8 hex digits of its host name's hash (a name may
// hold dots and dashes; the hash holds neither).
const std::string& host_tag() {
  static const std::string tag = [] {
    char host[256] = {};
    if (::gethostname(host, sizeof host - 1) != 0) host[0] = 0;
    char hex[16];
    std::snprintf(hex, sizeof hex, "%08x",
                  unsigned(fnv1a64(host, std::strlen(host)) & 0xffffffffu));
    return std::string(hex);
  }();
  return tag;
}

// ".NAME.tmp-HOST-PID-N": the writer's machine and process, so that a later process can tell the
// temp file of one that was killed (remove_stale_temps).
std::string temp_name_for(const std::string& final_path) {
  static std::atomic<unsigned> counter{0};
  fs::path p(final_path);
  const std::string name = "." + p.filename().string() + ".tmp-" + host_tag() + "-" +
                           std::to_string(getpid()) + "-" + std::to_string(counter.fetch_add(1));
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
  if (hint_fd_ >= 0) ::close(hint_fd_);
  if (!committed_) ::unlink(temp_.c_str());
}

void AtomicFile::commit() {
  if (hint_fd_ >= 0) ::close(hint_fd_);
  hint_fd_ = -1;
  fsync_path(temp_, false);
  if (::rename(temp_.c_str(), final_.c_str()) != 0)
    throw Error(final_, "cannot rename into place: " + errno_text(errno));
  committed_ = true;
  std::string dir = fs::path(final_).parent_path().string();
  fsync_path(dir.empty() ? "." : dir, true);
}

void AtomicFile::start_writeback() {
#if defined(__linux__) && defined(SYNC_FILE_RANGE_WRITE)
  // Whole MiB behind what was written, 2 MiB or more at a time: the pages being appended to are not
  // put under writeback (a write to such a page can wait for the disk), and the calls stay few.
  constexpr off_t kStep = off_t(2) << 20, kAlign = off_t(1) << 20;
  if (hint_fd_ < 0) hint_fd_ = ::open(temp_.c_str(), O_RDONLY | O_CLOEXEC);
  struct stat st {};
  if (hint_fd_ < 0 || ::fstat(hint_fd_, &st) != 0) return;  // a hint: commit() reports errors
  const off_t upto = st.st_size / kAlign * kAlign;
  if (upto - hinted_ < kStep) return;
  ::sync_file_range(hint_fd_, hinted_, upto - hinted_, SYNC_FILE_RANGE_WRITE);
  hinted_ = upto;
#endif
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

FolderLock::FolderLock(const std::string& dir) {
  const std::string path = (fs::path(dir) / ".shiftstack.lock").string();
  fd_ = ::open(path.c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0644);
  if (fd_ < 0) throw Error(path, "cannot open the folder's lock: " + errno_text(errno));
  if (::flock(fd_, LOCK_EX | LOCK_NB) != 0) {
    const int err = errno;
    char pid[32] = {};
    const ssize_t n = ::pread(fd_, pid, sizeof pid - 1, 0);
    ::close(fd_);
    fd_ = -1;
    if (err != EWOULDBLOCK) {  // a file system without flock (some network ones): go on unlocked
      log_line("warning: " + dir + ": cannot lock the folder (" + errno_text(err) +
               "): a second process on it would not be refused");
      return;
    }
    std::string holder = n > 0 ? std::string(pid, size_t(n)) : std::string("unknown");
    while (!holder.empty() && (holder.back() == '\n' || holder.back() == ' ')) holder.pop_back();
    throw Error(dir, "in use by another shiftstack process (pid " + holder +
                         "); wait for it to end, or use another --out");
  }
  // The pid is for a second process's message only: the lock holds without it ("unknown").
  const std::string me = std::to_string(::getpid()) + "\n";
  if (::ftruncate(fd_, 0) == 0) (void)!::pwrite(fd_, me.data(), me.size(), 0);
}

FolderLock::~FolderLock() {
  if (fd_ >= 0) ::close(fd_);  // releases the flock
}

StaleTemps remove_stale_temps(const std::string& dir, const char* who) {
  StaleTemps removed;
  std::error_code ec;
  const std::string mine = ".tmp-" + host_tag() + "-";
  for (const auto& e : fs::directory_iterator(dir, ec)) {
    const std::string name = e.path().filename().string();
    const size_t at = name.rfind(mine);
    if (name.empty() || name[0] != '.' || at == std::string::npos) continue;
    // the pid between the host and the counter
    const size_t p0 = at + mine.size(), p1 = name.find('-', p0);
    if (p1 == std::string::npos || p1 == p0) continue;
    long pid = 0;  // -1: not a pid (not digits, or more than a pid_t holds)
    for (size_t i = p0; i < p1 && pid >= 0; ++i)
      pid = name[i] < '0' || name[i] > '9' || pid > (1L << 30) ? -1 : pid * 10 + (name[i] - '0');
    if (pid <= 0 || pid == long(::getpid())) continue;
    if (::kill(pid_t(pid), 0) == 0 || errno != ESRCH) continue;  // alive (or not ours to ask)
    std::error_code size_ec;
    const auto bytes = fs::file_size(e.path(), size_ec);
    if (::unlink(e.path().c_str()) == 0) {
      ++removed.files;
      removed.bytes += size_ec ? 0 : double(bytes);
    }
  }
  if (who && removed.files) {
    char mb[32];
    std::snprintf(mb, sizeof mb, "%.1f", removed.bytes / (1024.0 * 1024.0));
    log_line(std::string(who) + ": removed " + std::to_string(removed.files) + " temp file" +
             (removed.files == 1 ? "" : "s") + " (" + mb + " MB) that killed processes left in " +
             dir);
  }
  return removed;
}

}  // namespace shiftstack::stream
