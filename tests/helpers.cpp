#include "helpers.h"

#include <catch2/catch.hpp>

#include <array>
#include <cstdlib>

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
  if (WIFEXITED(raw)) r.status = WEXITSTATUS(raw);
  else if (WIFSIGNALED(raw)) r.status = 128 + WTERMSIG(raw);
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

Skeleton beat_skeleton() {
  Skeleton s;
  s.name = "beat";
  s.metres_per_unit = 0.01;
  std::vector<std::array<float, 3>> offsets;
  auto add = [&](const std::string& name, int64_t parent, std::array<float, 3> off, bool end_site = false) {
    s.joints.push_back(name);
    s.parents.push_back(parent);
    offsets.push_back(off);
    s.end_sites.push_back(end_site);
    return static_cast<int64_t>(s.joints.size()) - 1;
  };
  // An End Site under a leaf joint, named as BVH writers do.
  auto leaf = [&](int64_t j, std::array<float, 3> off) {
    add(s.joints[static_cast<size_t>(j)] + "_end", j, off, true);
  };
  const int64_t hips = add("Hips", -1, {0, 95, 0});
  int64_t p = hips;
  for (const char* n : {"Spine", "Spine1", "Spine2", "Spine3"}) p = add(n, p, {0, 10, 0});
  const int64_t spine3 = p;
  const int64_t neck = add("Neck", spine3, {0, 12, 0});
  const int64_t neck1 = add("Neck1", neck, {0, 5, 0});
  const int64_t head = add("Head", neck1, {0, 8, 0});
  leaf(add("HeadEnd", head, {0, 15, 0}), {0, 5, 0});
  for (const char side : {'R', 'L'}) {
    const float x = side == 'R' ? -1.0f : 1.0f;
    const std::string c(1, side);
    const int64_t shoulder = add(c + "Shoulder", spine3, {x * 4, 8, 0});
    const int64_t arm = add(c + "Arm", shoulder, {x * 14, 0, 0});
    const int64_t arm1 = add(c + "Arm1", arm, {x * 28, 0, 0});
    const int64_t hand = add(c + "Hand", arm1, {x * 25, 0, 0});
    // Middle M1-M4 (no metacarpal joint), then ring, pinky and index with a metacarpal (R, P, I), thumb T1-T4.
    const std::array<std::pair<const char*, float>, 5> fingers = {
        {{"M", 0.0f}, {"R", -1.5f}, {"P", -3.0f}, {"I", 1.5f}, {"T", 3.0f}}};
    for (const auto& [f, z] : fingers) {
      const std::string base = c + "Hand" + f;
      const bool metacarpal = std::string(f) == "R" || std::string(f) == "P" || std::string(f) == "I";
      int64_t q = metacarpal ? add(base, hand, {x * 3, 0, z}) : hand;
      for (int k = 1; k <= 4; ++k) {
        const std::array<float, 3> off = k == 1 && !metacarpal ? std::array<float, 3>{x * 6, 0, z}
                                                               : std::array<float, 3>{x * 3, 0, 0};
        q = add(base + std::to_string(k), q, off);
      }
      leaf(q, {x * 2, 0, 0});
    }
  }
  for (const char side : {'R', 'L'}) {
    const float x = side == 'R' ? -1.0f : 1.0f;
    const std::string c(1, side);
    const int64_t up = add(c + "UpLeg", hips, {x * 9, -5, 0});
    const int64_t leg = add(c + "Leg", up, {0, -42, 0});
    const int64_t foot = add(c + "Foot", leg, {0, -42, 0});
    const int64_t footf = add(c + "FootF", foot, {0, -5, 5});
    const int64_t toe = add(c + "ToeBase", footf, {0, -2, 8});
    leaf(add(c + "ToeBaseEnd", toe, {0, 0, 4}), {0, 0, 2});
  }
  auto t = torch::empty({static_cast<int64_t>(offsets.size()), 3});
  for (size_t i = 0; i < offsets.size(); ++i)
    for (int k = 0; k < 3; ++k) t[static_cast<int64_t>(i)][k] = offsets[i][static_cast<size_t>(k)];
  s.offsets = t;
  s.validate();
  return s;
}

std::string shared_data() {
  const std::string p = std::string(UDE2_SOURCE_DIR) + "/../shared/data";
  return stdfs::is_directory(p) ? p : std::string();
}

namespace {
std::vector<std::string>& skips() {
  static std::vector<std::string> s;
  return s;
}
}  // namespace

bool have_input(bool present, const std::string& what) {
  if (present) return true;
  const char* allow = std::getenv("UDE2_ALLOW_SKIP");
  const std::string test = Catch::getResultCapture().getCurrentTestName();
  if (allow && std::string(allow) == "1") {
    skips().push_back(test + ": " + what);
    SUCCEED("SKIPPED (UDE2_ALLOW_SKIP=1): " << what << " is missing");
    return false;
  }
  FAIL(what << " is missing: this test needs it (CI always has it; set UDE2_ALLOW_SKIP=1 to skip explicitly)");
  return false;
}

const std::vector<std::string>& skipped_inputs() { return skips(); }

}  // namespace ude2::test
