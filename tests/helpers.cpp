#include "helpers.h"

#include <sys/wait.h>
#include <unistd.h>

#include <cstdio>
#include <filesystem>
#include <fstream>

#include <torch/torch.h>

#include "core/error.h"

namespace ude2::test {

namespace stdfs = std::filesystem;

TempDir::TempDir(const std::string& name) {
  path_ = std::string(UDE2_BIN_DIR) + "/../test-tmp/" + name + "-" + std::to_string(::getpid());
  stdfs::remove_all(path_);
  stdfs::create_directories(path_);
  path_ = stdfs::canonical(path_).string();
}

TempDir::~TempDir() {
  std::error_code ec;
  stdfs::remove_all(path_, ec);
}

std::string TempDir::write(const std::string& name, const std::string& text) const {
  const std::string p = file(name);
  stdfs::create_directories(stdfs::path(p).parent_path());
  std::ofstream(p, std::ios::binary) << text;
  return p;
}

CommandResult run_command(const std::string& command) {
  CommandResult r;
  const std::string full = "cd '" + std::string(UDE2_SOURCE_DIR) + "' && " + command + " 2>&1";
  FILE* pipe = ::popen(full.c_str(), "r");
  if (!pipe) return r;
  char buf[4096];
  size_t n;
  while ((n = std::fread(buf, 1, sizeof buf, pipe)) > 0) r.output.append(buf, n);
  const int raw = ::pclose(pipe);
  if (WIFEXITED(raw))
    r.status = WEXITSTATUS(raw);
  else if (WIFSIGNALED(raw))
    r.status = 128 + WTERMSIG(raw);
  return r;
}

std::string program(const std::string& name) { return std::string(UDE2_BIN_DIR) + "/" + name; }

std::string error_of(const std::function<void()>& f) {
  try {
    f();
  } catch (const UserError& e) {
    return e.what();
  }
  return "(no error)";
}

MotionClip random_clip(const Skeleton& s, int64_t frames, uint64_t seed, double fps, double rotation_scale,
                       double step) {
  torch::manual_seed(seed);
  MotionClip c;
  c.skeleton = s;
  c.fps = fps;
  c.root_translation = torch::cumsum(torch::randn({frames, 3}) * step, 0);
  c.rotations = torch::randn({frames, s.num_joints(), 3}) * rotation_scale;
  return c;
}

std::string shared_data() {
  const std::string p = std::string(UDE2_SOURCE_DIR) + "/../shared/data";
  return stdfs::is_directory(p) ? p : std::string();
}

}  // namespace ude2::test
