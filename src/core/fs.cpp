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
  if (!in) throw UserError(file_error(path, std::string("cannot open: ") + std::strerror(errno)));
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

void write_file_atomic(const std::string& path, const std::string& bytes) {
  const std::string tmp = path + ".tmp-" + std::to_string(::getpid());
  {
    std::ofstream out(tmp, std::ios::binary | std::ios::trunc);
    if (!out) throw UserError(file_error(path, std::string("cannot write: ") + std::strerror(errno)));
    out.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
    out.flush();
    if (!out) {
      std::error_code ec;
      stdfs::remove(tmp, ec);
      throw UserError(file_error(path, "write failed (disk full?)"));
    }
  }
  std::error_code ec;
  stdfs::rename(tmp, path, ec);
  if (ec) {
    stdfs::remove(tmp, ec);
    throw UserError(file_error(path, "cannot rename temporary file into place: " + ec.message()));
  }
}

void append_line(const std::string& path, const std::string& line) {
  std::ofstream out(path, std::ios::binary | std::ios::app);
  if (!out) throw UserError(file_error(path, std::string("cannot append: ") + std::strerror(errno)));
  out << line << '\n';
  out.flush();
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

std::string parent_dir(const std::string& path) { return stdfs::path(path).parent_path().string(); }

std::string join(const std::string& a, const std::string& b) {
  if (a.empty()) return b;
  return (stdfs::path(a) / b).string();
}

ExclusiveLock::ExclusiveLock(const std::string& path, const std::string& what, bool wait) {
  fd_ = ::open(path.c_str(), O_CREAT | O_RDWR | O_CLOEXEC, 0644);
  if (fd_ < 0) throw UserError(path + ": cannot create the lock file: " + std::strerror(errno));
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
    throw UserError(path + ": cannot lock: " + std::strerror(err));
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
