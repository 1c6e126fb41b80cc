#include "core/fs.h"

#include <fcntl.h>
#include <sys/file.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "core/error.h"

namespace ude2::fs {

namespace stdfs = std::filesystem;

namespace {
std::ifstream open_for_reading(const std::string& path) {
  std::error_code ec;
  if (!stdfs::exists(path, ec)) throw UserError(file_error(path, "no such file"));
  if (stdfs::is_directory(path, ec)) throw UserError(file_error(path, "is a directory, expected a file"));
  std::ifstream in(path, std::ios::binary);
  if (!in) throw UserError(file_error(path, "cannot open: " + errno_message(errno)));
  return in;
}
}  // namespace

std::string read_prefix(const std::string& path, size_t n) {
  std::ifstream in = open_for_reading(path);
  std::string out(n, '\0');
  in.read(out.data(), static_cast<std::streamsize>(n));
  if (in.bad()) throw UserError(file_error(path, "read failed"));
  out.resize(static_cast<size_t>(in.gcount()));
  return out;
}

std::string read_file(const std::string& path) {
  std::ifstream in = open_for_reading(path);
  std::ostringstream ss;
  ss << in.rdbuf();
  if (in.bad()) throw UserError(file_error(path, "read failed"));
  return ss.str();
}

std::string errno_message(int err) {
  std::string m = std::strerror(err);
  if (!m.empty() && m[0] >= 'A' && m[0] <= 'Z' && !(m.size() > 1 && m[1] >= 'A' && m[1] <= 'Z'))
    m[0] = static_cast<char>(m[0] - 'A' + 'a');
  return m;
}

namespace {
// write(2) of all of `n` bytes; 0 or the errno of the failure.
int write_all(int fd, const char* p, size_t n) {
  while (n > 0) {
    const ssize_t w = ::write(fd, p, n);
    if (w < 0) {
      if (errno == EINTR) continue;
      return errno;
    }
    if (w == 0) return ENOSPC;
    p += w;
    n -= static_cast<size_t>(w);
  }
  return 0;
}
}  // namespace

AtomicWriter::AtomicWriter(std::string path)
    : path_(std::move(path)), tmp_(path_ + ".tmp-" + std::to_string(::getpid())) {
  fd_ = ::open(tmp_.c_str(), O_CREAT | O_TRUNC | O_WRONLY | O_CLOEXEC, 0644);
  if (fd_ < 0) throw UserError(file_error(path_, "cannot write: " + errno_message(errno)));
}

AtomicWriter::~AtomicWriter() { abandon(); }

void AtomicWriter::abandon() {
  if (fd_ >= 0) ::close(fd_);
  if (fd_ >= 0 || error_ != 0) ::unlink(tmp_.c_str());
  fd_ = -1;
}

void AtomicWriter::write(const void* data, size_t n) {
  if (error_ != 0 || fd_ < 0) return;
  error_ = write_all(fd_, static_cast<const char*>(data), n);
}

void AtomicWriter::commit() {
  if (fd_ < 0) throw std::logic_error("AtomicWriter::commit: " + path_ + " was committed already");
  if (::close(fd_) != 0 && error_ == 0) error_ = errno;
  fd_ = -1;
  if (error_ == 0 && ::rename(tmp_.c_str(), path_.c_str()) != 0) {
    const int err = errno;
    ::unlink(tmp_.c_str());
    throw UserError(file_error(path_, "cannot rename the temporary file into place: " + errno_message(err)));
  }
  if (error_ != 0) {
    ::unlink(tmp_.c_str());
    throw UserError(file_error(path_, errno_message(error_)));
  }
}

void write_file_atomic(const std::string& path, const std::string& bytes) {
  AtomicWriter w(path);
  w.write(bytes.data(), bytes.size());
  w.commit();
}

void append_line(const std::string& path, const std::string& line) {
  const int fd = ::open(path.c_str(), O_CREAT | O_WRONLY | O_APPEND | O_CLOEXEC, 0644);
  if (fd < 0) throw UserError(file_error(path, "cannot append: " + errno_message(errno)));
  const off_t before = ::lseek(fd, 0, SEEK_END);
  const std::string bytes = line + "\n";
  const int err = write_all(fd, bytes.data(), bytes.size());
  if (err != 0 && before >= 0 && ::ftruncate(fd, before) != 0) {
    // the cut failed too: the message below still names the first failure
  }
  ::close(fd);
  if (err != 0) throw UserError(file_error(path, errno_message(err)));
}

void sync_directory(const std::string& path) {
  const int fd = ::open(path.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (fd < 0) return;
  ::fsync(fd);
  ::close(fd);
}

void sync_file(const std::string& path) {
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0) throw UserError(file_error(path, "cannot open to flush: " + errno_message(errno)));
  const int rc = ::fsync(fd);
  const int err = errno;
  ::close(fd);
  if (rc != 0) throw UserError(file_error(path, errno_message(err)));
}

bool exists(const std::string& path) {
  std::error_code ec;
  return stdfs::exists(path, ec);
}

bool is_directory(const std::string& path) {
  std::error_code ec;
  return stdfs::is_directory(path, ec);
}

void make_directories(const std::string& path) {
  if (path.empty()) return;
  std::error_code ec;
  stdfs::create_directories(path, ec);
  if (ec && !stdfs::is_directory(path)) throw UserError(file_error(path, "cannot create directory: " + ec.message()));
}

void write_directory_atomic(const std::string& path, const std::function<void(const std::string& tmp)>& write) {
  const std::string tmp = path + ".partial-" + std::to_string(::getpid());
  std::error_code ec;
  stdfs::remove_all(tmp, ec);
  make_directories(tmp);
  try {
    write(tmp);
    stdfs::rename(tmp, path, ec);
    if (ec) throw UserError(file_error(path, "cannot move the written directory into place: " + ec.message()));
  } catch (...) {
    stdfs::remove_all(tmp, ec);
    throw;
  }
}

std::string parent_dir(const std::string& path) { return stdfs::path(path).parent_path().string(); }

std::string join(const std::string& a, const std::string& b) {
  if (a.empty()) return b;
  return (stdfs::path(a) / b).string();
}

ExclusiveLock::ExclusiveLock(const std::string& path, const std::string& what, bool wait) {
  fd_ = ::open(path.c_str(), O_CREAT | O_RDWR | O_CLOEXEC, 0644);
  if (fd_ < 0) throw UserError(path + ": cannot create the lock file: " + errno_message(errno));
  if (::flock(fd_, LOCK_EX | (wait ? 0 : LOCK_NB)) != 0) {
    const int err = errno;
    std::string holder;
    char buf[512];
    const ssize_t n = ::pread(fd_, buf, sizeof buf - 1, 0);
    if (n > 0) holder.assign(buf, static_cast<size_t>(n));
    while (!holder.empty() && (holder.back() == '\n' || holder.back() == ' ')) holder.pop_back();
    ::close(fd_);
    fd_ = -1;
    if (err == EWOULDBLOCK)
      throw UserError(path + ": " + what + " is in use by process " + (holder.empty() ? "(unknown)" : holder) +
                      "; wait for it to finish or use another one");
    throw UserError(path + ": cannot lock: " + errno_message(err));
  }
  // Who holds it, for the message of the next one that tries.
  std::string cmd;
  std::ifstream in("/proc/self/cmdline", std::ios::binary);
  std::getline(in, cmd, '\0');
  const std::string me = std::to_string(::getpid()) + " (" + cmd.substr(cmd.rfind('/') + 1) + ")\n";
  if (::ftruncate(fd_, 0) == 0 && ::pwrite(fd_, me.data(), me.size(), 0) < 0) {
    // the lock holds without its note
  }
}

ExclusiveLock::~ExclusiveLock() { release(); }

void ExclusiveLock::release() {
  if (fd_ < 0) return;
  ::close(fd_);  // closing the last descriptor releases the flock
  fd_ = -1;
}

}  // namespace ude2::fs
