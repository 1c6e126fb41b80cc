// The fuzzers' findings, replayed: every file under tests/fuzz/<target>/ is an input that once crashed, hung,
// ended in an internal error or took too much memory. Each must now parse or be refused with a UserError.
#include <catch2/catch.hpp>

#include <algorithm>
#include <filesystem>

#include <signal.h>

#include <cerrno>
#include <cstdlib>

#include <torch/torch.h>

#include "core/checkpoint.h"
#include "core/fs.h"
#include "helpers.h"
#include "io/audio.h"
#include "io/motion_file.h"
#include "io/npy.h"
#include "targets.h"

using namespace ude2;
namespace stdfs = std::filesystem;

TEST_CASE("every fuzz finding kept under tests/fuzz parses or is refused as the input's fault", "[fuzz][errors]") {
  const stdfs::path root = stdfs::path(UDE2_SOURCE_DIR) / "tests" / "fuzz";
  REQUIRE(stdfs::is_directory(root));
  size_t replayed = 0;
  for (const auto& dir : stdfs::directory_iterator(root)) {
    if (!dir.is_directory()) continue;
    const std::string target = dir.path().filename().string();
    const auto& names = fuzz::target_names();
    INFO("tests/fuzz/" << target << "/: a directory per target of fuzz/targets.h");
    REQUIRE(std::find(names.begin(), names.end(), target) != names.end());
    for (const auto& f : stdfs::directory_iterator(dir.path())) {
      if (f.path().filename() == "README.md") continue;
      const std::string bytes = fs::read_file(f.path().string());
      INFO(f.path().string());
      CHECK_NOTHROW(fuzz::run_one(target, reinterpret_cast<const uint8_t*>(bytes.data()), bytes.size()));
      ++replayed;
    }
  }
  CHECK(replayed > 0);
}

TEST_CASE("the fuzz targets parse well-formed inputs of every format and refuse an unknown target", "[fuzz]") {
  // Each input must PARSE (run_one true): a target that refused everything would otherwise pass the replay test.
  test::TempDir dir("fuzz-well-formed");
  const auto parses = [](const std::string& target, const std::string& bytes) {
    std::string refusal;
    const bool ok = fuzz::run_one(target, reinterpret_cast<const uint8_t*>(bytes.data()), bytes.size(), &refusal);
    INFO(target << " refused a well-formed input: " << refusal);
    CHECK(ok);
  };
  parses("bvh", "HIERARCHY\nROOT Hips\n{\n OFFSET 0 0 0\n CHANNELS 6 Xposition Yposition Zposition Zrotation "
                "Xrotation Yrotation\n End Site\n {\n  OFFSET 0 1 0\n }\n}\nMOTION\nFrames: 1\nFrame Time: "
                "0.0333\n0 0 0 0 0 0\n");
  parses("npy", io::encode_npy(torch::arange(6, torch::kFloat).view({2, 3})));
  io::write_npz(dir.file("a.npz"), {{"poses", torch::zeros({4, 3})}, {"trans", torch::ones({4})}});
  parses("npz", fs::read_file(dir.file("a.npz")));
  parses("pickle", std::string("\x80\x02}X\x01\x00\x00\x00"
                               "aK\x01s.",
                               14));  // {'a': 1}, protocol 2
  io::write_wav(dir.file("a.wav"), torch::zeros({1600}), 16000);
  parses("audio", fs::read_file(dir.file("a.wav")));
  parses("textgrid", "File type = \"ooTextFile\"\nObject class = \"TextGrid\"\n\nxmin = 0\nxmax = 1\ntiers? <exists>\n"
                     "size = 1\nitem []:\n    item [1]:\n        class = \"IntervalTier\"\n        name = \"words\"\n"
                     "        xmin = 0\n        xmax = 1\n        intervals: size = 1\n        intervals [1]:\n"
                     "            xmin = 0\n            xmax = 1\n            text = \"hello\"\n");
  parses("config", "run.seed=3\n{\"model\": {\"kind\": \"mlp_regression\"}}");
  parses("checkpoint_state", to_json(CheckpointState{}).dump());
  parses("yaml", "model:\n  vqvae:\n    t2m: {body: [1, 2.5, x]}\n");
  parses("torch_file", fs::read_file(std::string(UDE2_SOURCE_DIR) + "/tests/data/official/bad/missing.pth"));
  MotionClip stick;
  stick.skeleton.name = "stick";
  stick.skeleton.joints = {"root", "tip"};
  stick.skeleton.parents = {-1, 0};
  stick.skeleton.offsets = torch::tensor({0.0f, 0.0f, 0.0f, 0.0f, 1.0f, 0.0f}).reshape({2, 3});
  stick.root_translation = torch::zeros({3, 3});
  stick.rotations = torch::zeros({3, 2, 3});
  io::write_motion(dir.file("a.glb"), stick);
  parses("gltf", fs::read_file(dir.file("a.glb")));
  const std::string shared = test::shared_data();
  if (test::have_input(!shared.empty(), "../shared/data")) {
    parses("clip_vocab", fs::read_file(shared + "/clip/bpe_simple_vocab_16e6.txt.gz"));
    parses("clip_text", "a person walks forward, then waves with the left hand");
  }
  // Refusals are still refusals, with the input's fault named.
  const std::string state = "{\"format_version\": 1, \"step\": 3}";  // incomplete
  std::string refusal;
  CHECK_FALSE(fuzz::run_one("checkpoint_state", reinterpret_cast<const uint8_t*>(state.data()), state.size(),
                            &refusal));
  CHECK_THAT(refusal, Catch::Matchers::Contains("state.json"));
  CHECK_THROWS_AS(fuzz::run_one("nope", nullptr, 0), std::invalid_argument);
  parses("serve_request", "application/json\n{\"text\": \"a person waves\", \"formats\": [\"glb\"]}");
  CHECK_FALSE(fuzz::run_one("serve_request", reinterpret_cast<const uint8_t*>("text/plain\nx"), 12, &refusal));
  CHECK_THAT(refusal, Catch::Matchers::Contains("expected application/json or multipart/form-data"));
  CHECK(fuzz::target_names().size() == 14);
}

TEST_CASE("the fuzz harness leaves no scratch directory behind", "[fuzz]") {
  // On 61b5dd4 each process left /dev/shm/ude2-fuzz-<pid> (or /tmp/...). A child test process that parses an npz
  // must remove its own at exit, and directories of dead processes are swept.
  const std::string root = stdfs::is_directory("/dev/shm") ? "/dev/shm" : "/tmp";
  const auto dead_dirs = [&] {
    int n = 0;
    for (const auto& e : stdfs::directory_iterator(root)) {
      const std::string name = e.path().filename().string();
      if (name.rfind("ude2-fuzz-", 0) != 0) continue;
      const long pid = std::strtol(name.c_str() + 10, nullptr, 10);
      if (pid > 0 && ::kill(static_cast<pid_t>(pid), 0) != 0 && errno != EPERM) ++n;
    }
    return n;
  };
  fuzz::remove_stale_scratch();
  REQUIRE(dead_dirs() == 0);
  const auto child =
      test::run_command(test::program("ude2-tests") +
                        " 'every fuzz finding kept under tests/fuzz parses or is refused as the input*' 2>&1");
  INFO(child.output);
  CHECK(child.status == 0);
  CHECK(dead_dirs() == 0);
  // A directory of a process that is gone (a crash, a kill -9) is swept by the next harness.
  const auto gone = test::run_command("sh -c 'echo $$'");
  const std::string stale = root + "/ude2-fuzz-" + gone.output.substr(0, gone.output.find('\n'));
  fs::make_directories(stale);
  fs::write_file_atomic(stale + "/fuzz.npz", "x");
  CHECK(dead_dirs() == 1);
  CHECK(fuzz::remove_stale_scratch() == 1);
  CHECK_FALSE(stdfs::exists(stale));
}
