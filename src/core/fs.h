// File helpers: reading with user-facing errors, and atomic writes (temporary name + rename).
#pragma once

#include <functional>
#include <string>

namespace ude2::fs {

// Whole file as bytes; UserError naming the path if it is missing or unreadable.
std::string read_file(const std::string& path);
// At most the first `n` bytes of `path` (the same errors as read_file), for sniffing a format without reading
// the whole file.
std::string read_prefix(const std::string& path, size_t n);

// strerror(err) in the form of our messages: "no space left on device".
std::string errno_message(int err);

// A file written atomically: the bytes go to "<path>.tmp-<pid>", which commit() closes and renames over `path`
// (no fsync: a killed process loses nothing that was committed; checkpoints, which must survive a power cut
// too, are flushed by CheckpointStore::save). write() never throws (a serializer's callback may call it): the first failure is kept and
// commit() throws it as "<path>: no space left on device" (or whatever the system said), removing the temporary.
// Destroyed without commit() (an exception on the way), the temporary is removed and `path` is untouched.
class AtomicWriter {
 public:
  explicit AtomicWriter(std::string path);
  ~AtomicWriter();
  AtomicWriter(const AtomicWriter&) = delete;
  AtomicWriter& operator=(const AtomicWriter&) = delete;
  void write(const void* data, size_t n);
  void commit();

 private:
  void abandon();
  std::string path_, tmp_;
  int fd_ = -1;
  int error_ = 0;
};

// Write `bytes` to `path` atomically (AtomicWriter).
void write_file_atomic(const std::string& path, const std::string& bytes);

// Write the directory `path` through `write`, which is handed a temporary sibling (`path`.partial-<pid>, created
// empty), then rename it into place: `path` appears complete or not at all. On an exception the temporary is
// removed and the exception passes on. `path` must not exist (a UserError naming it when the rename fails).
void write_directory_atomic(const std::string& path, const std::function<void(const std::string& tmp)>& write);

// Append one line (a '\n' is added) with one write(2). On a failure (a full disk) the file is cut back to its
// length before the call, so no half line stays, and a UserError names the path and the reason.
void append_line(const std::string& path, const std::string& line);

// fsync of a directory, so the renames in it survive a power cut (best effort: errors are ignored).
void sync_directory(const std::string& path);
// fsync of a file's data (UserError naming the path when it fails: the disk did not take the bytes).
void sync_file(const std::string& path);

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
