#include <catch2/catch.hpp>

#include <sys/wait.h>
#include <unistd.h>

#include <filesystem>

#include "core/checkpoint.h"
#include "core/fs.h"
#include "core/log.h"
#include "core/runtime.h"
#include "core/sha256.h"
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
  CHECK(temporary_left);                                                // the crash really left debris...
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
  CHECK_THROWS_WITH(read_checkpoint_state(path), Contains("checkpoint format version 2 was written by a newer ude2") &&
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
  CHECK_THAT(with("step", "ten"), Contains("state.json: step = \"ten\": expected an integer"));
  CHECK_THAT(with("kind", 3), Contains("malformed checkpoint state"));
  // A float where an integer belongs: refused by value, not cast (2e76 to int64 is undefined behaviour).
  CHECK_THAT(with("step", 2.2e76), Contains("state.json: step = 2.2e+76: expected an integer"));
  CHECK_THAT(with("epoch", 1.5), Contains("epoch = 1.5: expected an integer"));
  CHECK(read_checkpoint_state([&] {
          with("step", 30.0);
          return path;
        }())
            .step == 30);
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

TEST_CASE("SHA-256 gives the FIPS 180-4 digests, in one piece or in any chunks", "[checkpoint]") {
  CHECK(sha256_hex("") == "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855");
  CHECK(sha256_hex("abc") == "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad");
  CHECK(sha256_hex("abcdbcdecdefdefgefghfghighijhijkijkljklmklmnlmnomnopnopq") ==
        "248d6a61d20638b8e5c026930c3e6039a33ce45964ff2167f6ecedd419db06c1");
  const std::string million(1000000, 'a');
  CHECK(sha256_hex(million) == "cdc76e5c9914fb9281a1c7e284d73e67f1809a48a497200e046d39ccc7112cd0");
  for (size_t chunk : {1, 7, 63, 64, 65, 4096}) {
    Sha256 h;
    for (size_t at = 0; at < million.size(); at += chunk)
      h.update(million.data() + at, std::min(chunk, million.size() - at));
    CHECK(h.hex_digest() == "cdc76e5c9914fb9281a1c7e284d73e67f1809a48a497200e046d39ccc7112cd0");
  }
  // The CPU's SHA extensions (where this machine has them) and the portable path agree on every length.
  std::string text;
  for (int i = 0; i < 300; ++i) text += static_cast<char>((i * 131 + 7) & 0xff);
  for (size_t n = 0; n <= text.size(); n += 13) {
    const std::string fast = sha256_hex(text.substr(0, n));
    sha256_force_portable(true);
    const std::string portable = sha256_hex(text.substr(0, n));
    sha256_force_portable(false);
    CHECK(fast == portable);
  }
  test::TempDir dir("sha256");
  uint64_t bytes = 0;
  CHECK(sha256_file(dir.write("m", million), &bytes) == sha256_hex(million));
  CHECK(bytes == 1000000);
  CHECK_THROWS_WITH(sha256_file(dir.file("none")), dir.file("none") + ": no such file or directory");
}

TEST_CASE("state.json vouches for every file by size and SHA-256; a flipped byte is found", "[checkpoint][errors]") {
  test::TempDir dir("ckpt-digest");
  CheckpointStore store(dir.path());
  const std::string path = store.save(state_at(4), Json{{"a", 1}}, [](const std::string& d) {
    write_model(d, std::string(5000, 'w'));
    fs::make_directories(d + "/assets");
    fs::write_file_atomic(d + "/assets/extra.bin", "extra");
  });
  const auto s = verify_checkpoint(path);
  REQUIRE(s.files.size() == 3);  // model.pt, config.json, assets/extra.bin; state.json itself is not listed
  CHECK(s.files.at("model.pt").bytes == 5000);
  CHECK(s.files.at("model.pt").sha256 == sha256_hex(std::string(5000, 'w')));
  CHECK(s.files.count("assets/extra.bin") == 1);
  std::string flipped(5000, 'w');
  flipped[2500] = 'x';
  fs::write_file_atomic(path + "/model.pt", flipped);
  CHECK_THAT(test::error_of([&] { verify_checkpoint(path); }),
             Contains(path + "/model.pt: SHA-256 ") && Contains("in state.json (corrupt checkpoint)"));
  CHECK_THAT(test::error_of([&] { resolve_checkpoint(dir.path()); }), Contains("model.pt: SHA-256"));
  fs::write_file_atomic(path + "/model.pt", "short");
  CHECK_THAT(test::error_of([&] { verify_checkpoint(path); }),
             Contains("model.pt: 5 bytes where state.json says 5000 (truncated or corrupt checkpoint)"));
  stdfs::remove(path + "/assets/extra.bin");
  fs::write_file_atomic(path + "/model.pt", std::string(5000, 'w'));
  CHECK_THAT(test::error_of([&] { verify_checkpoint(path); }),
             Contains("assets/extra.bin: missing (state.json lists it; the checkpoint is incomplete)"));
  Json j = Json::parse(fs::read_file(path + "/state.json"));
  j["files"]["../../etc/passwd"] = {{"bytes", 1}, {"sha256", std::string(64, '0')}};
  fs::write_file_atomic(path + "/state.json", j.dump());
  CHECK_THAT(test::error_of([&] { read_checkpoint_state(path); }),
             Contains("files.../../etc/passwd: expected a relative"));
}

TEST_CASE("pruning renames before it deletes; start-up removes exactly a crash's leftovers", "[checkpoint]") {
  test::TempDir dir("ckpt-leftovers");
  CheckpointStore store(dir.path());
  for (int64_t step : {10, 20, 30, 40})
    store.save(state_at(step), Json::object(), [](const std::string& d) { write_model(d, "m"); });
  store.prune(2, 10);  // keeps 30, 40 and the best, 10
  std::vector<std::string> names;
  for (const auto& e : stdfs::directory_iterator(store.dir())) names.push_back(e.path().filename().string());
  std::sort(names.begin(), names.end());
  CHECK(names == std::vector<std::string>{"step-00000010", "step-00000030", "step-00000040"});
  // What kill -9 leaves at each point: mid-prune (.del-*), mid-save (.tmp-*), a half-deleted step-* of an older
  // ude2, a replaced checkpoint's .old-* copy whose replacement never arrived, a run directory's temporary file.
  const std::string d = store.dir();
  fs::make_directories(d + "/.del-step-00000020-77");
  fs::write_file_atomic(d + "/.del-step-00000020-77/optimizer.pt", "o");
  fs::make_directories(d + "/.tmp-step-00000050-78");
  fs::make_directories(d + "/step-00000005");
  fs::write_file_atomic(d + "/step-00000005/model.pt", "m");
  stdfs::rename(d + "/step-00000040", d + "/.old-step-00000040-79");
  fs::write_file_atomic(dir.file("config.json.tmp-80"), "{");
  fs::write_file_atomic(dir.file("notes.tmp-mine"), "kept: not a pid");
  const auto done = store.clean_temporaries();
  CHECK(done.size() == 5);
  names.clear();
  for (const auto& e : stdfs::directory_iterator(store.dir())) names.push_back(e.path().filename().string());
  std::sort(names.begin(), names.end());
  CHECK(names == std::vector<std::string>{"step-00000010", "step-00000030", "step-00000040"});
  CHECK(verify_checkpoint(d + "/step-00000040").step == 40);
  CHECK_FALSE(fs::exists(dir.file("config.json.tmp-80")));
  CHECK(fs::exists(dir.file("notes.tmp-mine")));
  CHECK(store.clean_temporaries().empty());
}

TEST_CASE("a write that fails is the system's reason, with nothing half-written", "[checkpoint][errors]") {
  // /dev/full fails every write with ENOSPC, as a full disk does.
  CHECK_THROWS_WITH(fs::append_line("/dev/full", "{\"step\": 1}"), "/dev/full: no space left on device");
  // The log file: spdlog swallows a sink's exceptions, so the failure is kept and the trainer throws it.
  log::add_file("/dev/full");
  log::warn("test", "a line that cannot be written");
  CHECK(log::file_failure() == "/dev/full: no space left on device");
  CHECK_THROWS_WITH(log::throw_if_file_failed(), "/dev/full: no space left on device");
  log::remove_files();
  CHECK(log::file_failure().empty());
  test::TempDir dir("write-fail");
  CHECK_THROWS_WITH(fs::write_file_atomic(dir.file("no/such/dir/f.json"), "x"),
                    dir.file("no/such/dir/f.json") + ": cannot write: no such file or directory");
  fs::make_directories(dir.file("taken"));
  fs::write_file_atomic(dir.file("taken/x"), "x");
  CHECK_THROWS_WITH(fs::write_file_atomic(dir.file("taken"), "x"),
                    Contains("taken: cannot rename the temporary file into place: ") && !Contains("Success"));
  int left = 0;
  for (const auto& e : stdfs::directory_iterator(dir.path()))
    left += e.path().filename().string().find(".tmp-") != std::string::npos;
  CHECK(left == 0);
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

TEST_CASE("a checkpoint whose state.json lists no files is loaded with one warning naming it", "[checkpoint]") {
  // An older ude2's checkpoint: model.pt without a digest. On 61b5dd4 its files were not checked, without a word.
  test::TempDir dir("ckpt-nofiles");
  const std::string ckpt = dir.file("old");
  fs::make_directories(ckpt);
  CheckpointState s;
  s.step = 3;
  fs::write_file_atomic(ckpt + "/state.json", to_json(s).dump());
  fs::write_file_atomic(ckpt + "/model.pt", "weights");
  log::add_file(dir.file("log.txt"));
  CHECK(verify_checkpoint(ckpt).step == 3);
  CHECK(verify_checkpoint(ckpt).step == 3);  // once per checkpoint and process
  log::remove_files();
  const std::string text = fs::read_file(dir.file("log.txt"));
  const std::string line = ckpt + ": state.json lists no files (an older ude2 wrote it): its files' sizes and SHA-256 "
                                  "are not checked";
  CHECK(text.find(line) != std::string::npos);
  CHECK(text.find(line) == text.rfind(line));
  // A state alone has nothing to check: no warning.
  const std::string bare = dir.file("bare");
  fs::make_directories(bare);
  fs::write_file_atomic(bare + "/state.json", to_json(s).dump());
  log::add_file(dir.file("log2.txt"));
  CHECK(verify_checkpoint(bare).step == 3);
  log::remove_files();
  CHECK(fs::read_file(dir.file("log2.txt")).find("lists no files") == std::string::npos);
}
