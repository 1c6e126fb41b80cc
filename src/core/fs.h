// File helpers: reading with user-facing errors, and atomic writes (temporary name + rename).
#pragma once

#include <string>

namespace ude2::fs {

// Whole file as bytes; UserError naming the path if it is missing or unreadable.
std::string read_file(const std::string& path);
// At most the first `n` bytes of `path` (the same errors as read_file), for sniffing a format without reading
// the whole file.
std::string read_prefix(const std::string& path, size_t n);

// Write `bytes` to `path` atomically: to "<path>.tmp-<pid>" first, then rename over `path`.
void write_file_atomic(const std::string& path, const std::string& bytes);

// Append one line (a '\n' is added) and flush.
void append_line(const std::string& path, const std::string& line);

bool exists(const std::string& path);
bool is_directory(const std::string& path);
void make_directories(const std::string& path);

// An exclusive advisory lock (flock) on the file `path` (created if missing), held until destruction or release;
// the holder's pid and command line are written into it. wait = false: a UserError when another process holds
// it, "<path>: <what> is in use by process <pid> (<command>)"; wait = true: block until it is free.
class ExclusiveLock {
 public:
  ExclusiveLock(const std::string& path, const std::string& what, bool wait);
  ~ExclusiveLock();
  ExclusiveLock(const ExclusiveLock&) = delete;
  ExclusiveLock& operator=(const ExclusiveLock&) = delete;
  void release();

 private:
  int fd_ = -1;
};

// Directory part of a path ("" for a bare file name) and path joining.
std::string parent_dir(const std::string& path);
std::string join(const std::string& a, const std::string& b);

}  // namespace ude2::fs
