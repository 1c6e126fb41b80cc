// Errors: a UserError is the user's to fix (bad config, missing or corrupt file, wrong shape);
// the programs print its message on one line and exit with status 2. Anything else is internal (status 1).
#pragma once

#include <stdexcept>
#include <string>

namespace ude2 {

class UserError : public std::runtime_error {
 public:
  explicit UserError(const std::string& message) : std::runtime_error(message) {}
};

// Training stopped because the loss became non-finite; the last good checkpoint is kept.
class DivergedError : public std::runtime_error {
 public:
  explicit DivergedError(const std::string& message) : std::runtime_error(message) {}
};

// Training stopped by SIGINT/SIGTERM after a checkpoint was saved.
class InterruptedError : public std::runtime_error {
 public:
  InterruptedError(const std::string& message, int signal_number)
      : std::runtime_error(message), signal(signal_number) {}
  int signal;
};

// A data parallel collective failed: a rank died, hung past the timeout, or the rendezvous did not complete.
class DistributedError : public std::runtime_error {
 public:
  explicit DistributedError(const std::string& message) : std::runtime_error(message) {}
};

// Exit statuses shared by every program.
enum ExitStatus : int {
  kExitOk = 0,
  kExitInternal = 1,
  kExitUser = 2,
  kExitDiverged = 3,
  kExitDistributed = 4,  // another rank of a data parallel job died or hung
};

// "path: message", the form every file error takes.
std::string file_error(const std::string& path, const std::string& what);

// Quote a value for an error message ("'x'").
std::string quote(const std::string& s);

}  // namespace ude2
