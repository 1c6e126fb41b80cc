#include <catch2/catch.hpp>

#include <sys/wait.h>
#include <unistd.h>

#include <filesystem>

#include "core/checkpoint.h"
#include "core/fs.h"
#include "core/runtime.h"
#include "helpers.h"

using namespace ude2;
using Catch::Matchers::Contains;
namespace stdfs = std::filesystem;

namespace {
CheckpointState state_at(int64_t step) {
  CheckpointState s;
  s.step = step;
  s.kind = "test";
  return s;
}
void write_model(const std::string& dir, const std::string& text) { fs::write_file_atomic(dir + "/model.pt", text); }
}  // namespace

TEST_CASE("a checkpoint is a complete directory, listed in step order", "[checkpoint]") {
  test::TempDir dir("ckpt-basic");
  CheckpointStore store(dir.path());
  CHECK_FALSE(store.latest());
  store.save(state_at(20), Json{{"a", 1}}, [](const std::string& d) { write_model(d, "twenty"); });
  store.save(state_at(5), Json{{"a", 1}}, [](const std::string& d) { write_model(d, "five"); });
  const auto all = store.list();
  REQUIRE(all.size() == 2);
  CHECK(stdfs::path(all[0]).filename() == "step-00000005");
  CHECK(*store.latest() == dir.path() + "/checkpoints/step-00000020");
  CHECK(read_checkpoint_state(*store.latest()).step == 20);
  CHECK(read_checkpoint_config(*store.latest())["a"] == 1);
  CHECK(fs::read_file(*store.latest() + "/model.pt") == "twenty");
}

TEST_CASE("a failed write leaves the previous checkpoint as the latest and nothing half-written", "[checkpoint]") {
  test::TempDir dir("ckpt-atomic");
  CheckpointStore store(dir.path());
  store.save(state_at(10), Json::object(), [](const std::string& d) { write_model(d, "good"); });
  CHECK_THROWS_WITH(store.save(state_at(20), Json::object(),
                               [](const std::string& d) {
                                 write_model(d, "partial");
                                 throw UserError("disk full while writing optimizer.pt");
                               }),
                    "disk full while writing optimizer.pt");
  CHECK(*store.latest() == dir.path() + "/checkpoints/step-00000010");
  int entries = 0;
  for (const auto& e : stdfs::directory_iterator(store.dir())) entries += e.path().filename() != "step-00000010";
  CHECK(entries == 0);
}

TEST_CASE("a process killed mid-write leaves the previous checkpoint loadable", "[checkpoint]") {
  test::TempDir dir("ckpt-crash");
  CheckpointStore store(dir.path());
  store.save(state_at(10), Json::object(), [](const std::string& d) { write_model(d, "good"); });
  const pid_t pid = ::fork();
  REQUIRE(pid >= 0);
  if (pid == 0) {
    CheckpointStore child(dir.path());
    child.save(state_at(20), Json::object(), [](const std::string& d) {
      write_model(d, "partial");
      ::_exit(9);  // dies mid-checkpoint: no cleanup, no rename
    });
    ::_exit(0);
  }
  int status = 0;
  ::waitpid(pid, &status, 0);
  REQUIRE(WIFEXITED(status));
  REQUIRE(WEXITSTATUS(status) == 9);
  bool temporary_left = false;
  for (const auto& e : stdfs::directory_iterator(store.dir()))
    temporary_left |= e.path().filename().string().rfind(".tmp-", 0) == 0;
  CHECK(temporary_left);  // the crash really left debris...
  CHECK(*store.latest() == dir.path() + "/checkpoints/step-00000010");  // ...which is never taken for a checkpoint
  CHECK(read_checkpoint_state(*store.latest()).step == 10);
  CHECK(fs::read_file(*store.latest() + "/model.pt") == "good");
  store.clean_temporaries();
  int entries = 0;
  for (auto it = stdfs::directory_iterator(store.dir()); it != stdfs::directory_iterator(); ++it) ++entries;
  CHECK(entries == 1);
}

TEST_CASE("a newer checkpoint format is refused with a clear message", "[checkpoint]") {
  test::TempDir dir("ckpt-version");
  CheckpointStore store(dir.path());
  auto s = state_at(3);
  const std::string path = store.save(s, Json::object(), [](const std::string& d) { write_model(d, "x"); });
  Json j = Json::parse(fs::read_file(path + "/state.json"));
  j["format_version"] = kCheckpointFormat + 1;
  fs::write_file_atomic(path + "/state.json", j.dump());
  CHECK_THROWS_WITH(read_checkpoint_state(path),
                    Contains("checkpoint format version 2 was written by a newer ude2") &&
                        Contains("reads versions up to 1"));
  fs::write_file_atomic(path + "/state.json", "{not json");
  CHECK_THROWS_WITH(read_checkpoint_state(path), Contains("state.json: not a valid checkpoint state"));
}

TEST_CASE("every counter of state.json is range-checked, naming the field", "[checkpoint][errors]") {
  test::TempDir dir("ckpt-ranges");
  CheckpointStore store(dir.path());
  auto s = state_at(30);
  s.epoch = 2;
  s.step_in_epoch = 5;
  const std::string path = store.save(s, Json::object(), [](const std::string& d) { write_model(d, "x"); });
  const Json good = Json::parse(fs::read_file(path + "/state.json"));
  CHECK(read_checkpoint_state(path).step == 30);
  const auto with = [&](const std::string& key, const Json& value) {
    Json j = good;
    j[key] = value;
    fs::write_file_atomic(path + "/state.json", j.dump());
    return test::error_of([&] { read_checkpoint_state(path); });
  };
  CHECK_THAT(with("step", 1000000000000000000LL), Contains("state.json: step = 1000000000000000000: expected 0 .. "));
  CHECK_THAT(with("step", -4), Contains("step = -4"));
  CHECK_THAT(with("epoch", -3), Contains("epoch = -3: expected 0 .. 30"));
  CHECK_THAT(with("step_in_epoch", -1), Contains("step_in_epoch = -1: expected 0 .. 30"));
  CHECK_THAT(with("best_step", 31), Contains("best_step = 31: expected -1 .. 30"));
  CHECK_THAT(with("world_size", 0), Contains("world_size = 0"));
  CHECK_THAT(with("world_size", 2), Contains("rank_rngs: 0 generator states for world_size 2; expected 1"));
  CHECK_THAT(with("step", "ten"), Contains("malformed checkpoint state"));
}

TEST_CASE("resolve_checkpoint accepts checkpoint and run directories", "[checkpoint]") {
  test::TempDir dir("ckpt-resolve");
  CHECK_THROWS_WITH(resolve_checkpoint(dir.path() + "/nope"), Contains("no such checkpoint or run directory"));
  CHECK_THROWS_WITH(resolve_checkpoint(dir.path()), Contains("no checkpoint found"));
  CheckpointStore store(dir.path());
  const auto p = store.save(state_at(7), Json::object(), [](const std::string& d) { write_model(d, "x"); });
  CHECK(resolve_checkpoint(dir.path()) == p);
  CHECK(resolve_checkpoint(p) == p);
}

TEST_CASE("RNG state round-trips through base64", "[checkpoint]") {
  CHECK(runtime::base64_decode(runtime::base64_encode("")) == "");
  CHECK(runtime::base64_encode("Man") == "TWFu");
  CHECK(runtime::base64_encode("Ma") == "TWE=");
  CHECK(runtime::base64_encode("M") == "TQ==");
  const std::string bytes("\x00\xff\x10 binary\x7f", 11);
  CHECK(runtime::base64_decode(runtime::base64_encode(bytes)) == bytes);
  runtime::seed_everything(11);
  const std::string saved = runtime::rng_state();
  const auto a = torch::rand({4});
  runtime::set_rng_state(runtime::base64_decode(runtime::base64_encode(saved)));
  CHECK(torch::equal(a, torch::rand({4})));
}
