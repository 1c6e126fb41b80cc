// The fuzzers' findings, replayed: every file under tests/fuzz/<target>/ is an input that once crashed, hung,
// ended in an internal error or took too much memory. Each must now parse or be refused with a UserError.
#include <catch2/catch.hpp>

#include <algorithm>
#include <filesystem>

#include "core/fs.h"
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

TEST_CASE("the fuzz targets take well-formed inputs and refuse an unknown target", "[fuzz]") {
  const std::string bvh = "HIERARCHY\nROOT Hips\n{\n OFFSET 0 0 0\n CHANNELS 6 Xposition Yposition Zposition Zrotation "
                          "Xrotation Yrotation\n End Site\n {\n  OFFSET 0 1 0\n }\n}\nMOTION\nFrames: 1\nFrame Time: "
                          "0.0333\n0 0 0 0 0 0\n";
  CHECK_NOTHROW(fuzz::run_one("bvh", reinterpret_cast<const uint8_t*>(bvh.data()), bvh.size()));
  const std::string state = "{\"format_version\": 1, \"step\": 3}";  // incomplete: a UserError, swallowed
  CHECK_NOTHROW(fuzz::run_one("checkpoint_state", reinterpret_cast<const uint8_t*>(state.data()), state.size()));
  CHECK_THROWS_AS(fuzz::run_one("nope", nullptr, 0), std::invalid_argument);
  CHECK(fuzz::target_names().size() == 10);
}
