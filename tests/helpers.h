// Test helpers: scratch directories and running the programs as a user would.
#pragma once

#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "motion/clip.h"

namespace ude2::test {

// A fresh empty directory under build/test-tmp, removed at destruction.
class TempDir {
 public:
  explicit TempDir(const std::string& name);
  ~TempDir();
  const std::string& path() const { return path_; }
  std::string file(const std::string& name) const { return path_ + "/" + name; }
  // Write `text` to `name` inside the directory; returns the full path.
  std::string write(const std::string& name, const std::string& text) const;

 private:
  std::string path_;
};

struct CommandResult {
  int status = -1;     // exit status, or 128+signal when killed
  std::string output;  // stdout and stderr together
};

// Run `command` with /bin/sh from the source directory.
CommandResult run_command(const std::string& command);
// Path of a built program ("ude2-train").
std::string program(const std::string& name);
// The message of the UserError `f` throws, or "(no error)".
std::string error_of(const std::function<void()>& f);
// A random clip of `s`: root translation a random walk (steps N(0, step^2) per axis), rotations
// N(0, rotation_scale^2) per axis-angle component; seeded through torch's global generator.
MotionClip random_clip(const Skeleton& s, int64_t frames, uint64_t seed, double fps = 30.0, double rotation_scale = 0.3,
                       double step = 0.01);
// ../shared/data, or "" when absent.
std::string shared_data();
// An input a test case needs (../shared/data, Python's torch, a tmpfs): true when `present`. When it is missing
// the case FAILS naming `what`, because CI always has it; under UDE2_ALLOW_SKIP=1 the case is skipped instead,
// explicitly: a SUCCEED with the reason, and the skip is counted in the summary the test program prints last.
bool have_input(bool present, const std::string& what);
// The skips have_input recorded in this process (for the summary).
const std::vector<std::string>& skipped_inputs();
// A skeleton in BEAT v0.2.1's BVH layout (REFERENCE section 6): its 75 joints by name and in file order (Hips,
// spine, neck and head, then per side R then L the shoulder, arm, forearm, hand and 23 finger joints, then the
// legs), an End Site under each leaf; centimetre offsets of a plausible body (BEAT's own are not published here).
Skeleton beat_skeleton();

}  // namespace ude2::test
