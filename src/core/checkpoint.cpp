#include "core/checkpoint.h"

#include <unistd.h>

#include <algorithm>
#include <filesystem>
#include <mutex>
#include <set>

#include <torch/torch.h>

#include "core/config.h"
#include "core/error.h"
#include "core/fs.h"
#include "core/log.h"
#include "core/sha256.h"

namespace ude2 {

namespace stdfs = std::filesystem;

Json to_json(const CheckpointState& s) {
  Json j;
  j["format_version"] = s.format_version;
  j["step"] = s.step;
  j["epoch"] = s.epoch;
  j["step_in_epoch"] = s.step_in_epoch;
  j["stage"] = s.stage;
  j["kind"] = s.kind;
  j["rng"] = s.rng;
  if (s.world_size > 1) {
    j["world_size"] = s.world_size;
    j["rank_rngs"] = s.rank_rngs;
  }
  j["best_metric"] = s.best_metric;
  j["best_value"] = s.best_value;
  j["best_step"] = s.best_step;
  j["validated_step"] = s.validated_step;
  j["reason"] = s.reason;
  j["task"] = s.task;
  if (!s.files.empty()) {
    Json files = Json::object();
    for (const auto& [name, d] : s.files) files[name] = {{"bytes", d.bytes}, {"sha256", d.sha256}};
    j["files"] = files;
  }
  return j;
}

CheckpointState state_from_json(const Json& j, const std::string& where) {
  CheckpointState s;
  try {
    const auto integer = [&](const char* key) { return config::json_int(j.at(key), where + ": " + key); };
    s.format_version =
        static_cast<int>(config::json_int(j.at("format_version"), where + ": format_version", 0, 1 << 30));
    if (s.format_version > kCheckpointFormat)
      throw UserError(where + ": checkpoint format version " + std::to_string(s.format_version) +
                      " was written by a newer ude2; this build reads versions up to " +
                      std::to_string(kCheckpointFormat) + " (forward compatibility is not guaranteed)");
    if (s.format_version < 1)
      throw UserError(where + ": invalid checkpoint format version " + std::to_string(s.format_version));
    s.step = integer("step");
    s.epoch = integer("epoch");
    s.step_in_epoch = integer("step_in_epoch");
    s.stage = j.at("stage").get<std::string>();
    s.kind = j.at("kind").get<std::string>();
    s.rng = j.at("rng").get<std::string>();
    s.world_size = static_cast<int>(config::json_int(j, "world_size", 1, where + ": world_size", 1, 65536));
    s.rank_rngs = j.value("rank_rngs", std::vector<std::string>());
    s.best_metric = j.at("best_metric").get<std::string>();
    s.best_value = j.at("best_value").is_number() ? j.at("best_value").get<double>() : 0.0;
    s.best_step = integer("best_step");
    // Absent in checkpoints of an older ude2: no validation is known to have been logged.
    s.validated_step = config::json_int(j, "validated_step", -1, where + ": validated_step");
    s.reason = j.value("reason", "");
    s.task = j.value("task", Json::object());
    if (j.contains("files")) {
      for (const auto& [name, d] : j.at("files").items()) {
        CheckpointState::FileDigest fd;
        fd.bytes = static_cast<uint64_t>(config::json_int(d.at("bytes"), where + ": files." + name + ".bytes", 0));
        fd.sha256 = d.at("sha256").get<std::string>();
        const bool hex = fd.sha256.size() == 64 && fd.sha256.find_first_not_of("0123456789abcdef") == std::string::npos;
        if (!hex || name.empty() || name[0] == '/' || name.find("..") != std::string::npos)
          throw UserError(where + ": files." + name +
                          ": expected a relative file name and 64 hex digits of SHA-256 "
                          "(corrupt checkpoint state)");
        s.files[name] = fd;
      }
    }
  } catch (const Json::exception& e) {
    throw UserError(where + ": malformed checkpoint state: " + e.what());
  }
  // Every counter within what a run can reach (10^12 steps is weeks at a million steps per second).
  const auto range = [&](const char* key, int64_t v, int64_t lo, int64_t hi) {
    if (v < lo || v > hi)
      throw UserError(where + ": " + key + " = " + std::to_string(v) + ": expected " + std::to_string(lo) + " .. " +
                      std::to_string(hi) + " (corrupt checkpoint state)");
  };
  constexpr int64_t kMaxSteps = 1000000000000LL;
  range("step", s.step, 0, kMaxSteps);
  range("epoch", s.epoch, 0, s.step);
  range("step_in_epoch", s.step_in_epoch, 0, s.step);
  range("best_step", s.best_step, -1, s.step);
  range("validated_step", s.validated_step, -1, s.step);
  range("world_size", s.world_size, 1, 65536);
  if (static_cast<int64_t>(s.rank_rngs.size()) != s.world_size - 1)
    throw UserError(where + ": rank_rngs: " + std::to_string(s.rank_rngs.size()) + " generator states for world_size " +
                    std::to_string(s.world_size) + "; expected " + std::to_string(s.world_size - 1) +
                    " (corrupt checkpoint state)");
  return s;
}

CheckpointStore::CheckpointStore(std::string run_dir) : dir_(fs::join(run_dir, "checkpoints")) {}

std::string CheckpointStore::name_for(int64_t step) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "step-%08lld", static_cast<long long>(step));
  return buf;
}

std::string CheckpointStore::save(const CheckpointState& state, const Json& config,
                                  const std::function<void(const std::string& dir)>& write_files) {
  fs::make_directories(dir_);
  const std::string final_dir = fs::join(dir_, name_for(state.step));
  const std::string tmp_dir = fs::join(dir_, ".tmp-" + name_for(state.step) + "-" + std::to_string(::getpid()));
  std::error_code ec;
  stdfs::remove_all(tmp_dir, ec);
  fs::make_directories(tmp_dir);
  try {
    write_files(tmp_dir);
    fs::write_file_atomic(fs::join(tmp_dir, "config.json"), config.dump(2) + "\n");
    // What state.json vouches for: every file written above, read back (from the page cache) and hashed.
    CheckpointState with_files = state;
    with_files.files.clear();
    for (const auto& entry : stdfs::recursive_directory_iterator(tmp_dir)) {
      if (!entry.is_regular_file()) continue;
      const std::string rel = stdfs::relative(entry.path(), tmp_dir).generic_string();
      CheckpointState::FileDigest d;
      d.sha256 = sha256_file(entry.path().string(), &d.bytes);
      fs::sync_file(entry.path().string());  // on the disk before the rename makes the checkpoint count
      with_files.files[rel] = d;
    }
    const std::string state_path = fs::join(tmp_dir, "state.json");
    fs::write_file_atomic(state_path, to_json(with_files).dump(2) + "\n");
    fs::sync_file(state_path);
  } catch (const stdfs::filesystem_error& e) {
    stdfs::remove_all(tmp_dir, ec);
    throw UserError(file_error(tmp_dir, "cannot list the checkpoint's files: " + e.code().message()));
  } catch (...) {
    stdfs::remove_all(tmp_dir, ec);
    throw;
  }
  if (fs::exists(final_dir)) {
    // Same step written again (e.g. a final save right after a periodic one): swap atomically enough.
    const std::string old_dir = fs::join(dir_, ".old-" + name_for(state.step) + "-" + std::to_string(::getpid()));
    stdfs::rename(final_dir, old_dir, ec);
    if (!ec) stdfs::rename(tmp_dir, final_dir, ec);
    if (ec) {
      const std::string why = ec.message();
      if (!fs::exists(final_dir)) stdfs::rename(old_dir, final_dir, ec);
      stdfs::remove_all(tmp_dir, ec);
      throw UserError(final_dir + ": cannot move checkpoint into place: " + why);
    }
    stdfs::remove_all(old_dir, ec);
  } else {
    stdfs::rename(tmp_dir, final_dir, ec);
    if (ec) {
      const std::string why = ec.message();
      stdfs::remove_all(tmp_dir, ec);
      throw UserError(final_dir + ": cannot move checkpoint into place: " + why);
    }
  }
  fs::sync_directory(dir_);
  return final_dir;
}

std::vector<std::string> CheckpointStore::list() const {
  std::vector<std::pair<int64_t, std::string>> found;
  std::error_code ec;
  if (!stdfs::is_directory(dir_, ec)) return {};
  for (const auto& entry : stdfs::directory_iterator(dir_, ec)) {
    const std::string name = entry.path().filename().string();
    if (name.rfind("step-", 0) != 0 || !entry.is_directory()) continue;
    if (!fs::exists(fs::join(entry.path().string(), "state.json"))) continue;
    try {
      found.emplace_back(std::stoll(name.substr(5)), entry.path().string());
    } catch (const std::exception&) {
    }
  }
  std::sort(found.begin(), found.end());
  std::vector<std::string> out;
  for (auto& f : found) out.push_back(f.second);
  return out;
}

std::optional<std::string> CheckpointStore::latest() const {
  auto all = list();
  if (all.empty()) return std::nullopt;
  return all.back();
}

void CheckpointStore::prune(int64_t keep_last, int64_t best_step) {
  auto all = list();
  const std::string best = best_step >= 0 ? fs::join(dir_, name_for(best_step)) : std::string();
  const int64_t n = static_cast<int64_t>(all.size());
  for (int64_t i = 0; i < n - keep_last; ++i) {
    if (all[i] == best) continue;
    // Out of the way in one rename, then deleted: a crash in between leaves a .del-* that the next start removes.
    const std::string name = stdfs::path(all[i]).filename().string();
    const std::string doomed = fs::join(dir_, ".del-" + name + "-" + std::to_string(::getpid()));
    std::error_code ec;
    stdfs::rename(all[i], doomed, ec);
    if (ec) {
      log::warn("ckpt", "cannot prune {}: {}", all[i], ec.message());
      continue;
    }
    stdfs::remove_all(doomed, ec);
  }
}

std::string CheckpointStore::move_aside(const std::string& checkpoint_dir) {
  const std::string name = stdfs::path(checkpoint_dir).filename().string();
  const std::string target = fs::join(dir_, "corrupt-" + name + "-" + std::to_string(::getpid()));
  std::error_code ec;
  stdfs::rename(checkpoint_dir, target, ec);
  if (ec)
    throw UserError(checkpoint_dir + ": cannot move the corrupt checkpoint aside to " + target + ": " + ec.message());
  fs::sync_directory(dir_);
  log::warn("ckpt", "moved the corrupt checkpoint {} aside to {}", checkpoint_dir, target);
  return target;
}

std::vector<std::string> CheckpointStore::clean_temporaries() {
  std::vector<std::string> done;
  std::error_code ec;
  const auto starts = [](const std::string& s, const char* p) { return s.rfind(p, 0) == 0; };
  const std::string run_dir = stdfs::path(dir_).parent_path().string();
  // "<file>.tmp-<pid>" of fs::AtomicWriter in the run directory (config.json, metrics.jsonl).
  if (stdfs::is_directory(run_dir, ec))
    for (const auto& entry : stdfs::directory_iterator(run_dir, ec)) {
      const std::string name = entry.path().filename().string();
      const size_t at = name.rfind(".tmp-");
      if (at == std::string::npos || at == 0 || !entry.is_regular_file()) continue;
      if (name.find_first_not_of("0123456789", at + 5) != std::string::npos || name.size() == at + 5) continue;
      stdfs::remove(entry.path(), ec);
      done.push_back("removed " + entry.path().string());
    }
  if (!stdfs::is_directory(dir_, ec)) return done;
  std::vector<stdfs::path> entries;
  for (const auto& entry : stdfs::directory_iterator(dir_, ec)) entries.push_back(entry.path());
  std::sort(entries.begin(), entries.end());
  for (const auto& path : entries) {
    const std::string name = path.filename().string();
    if (starts(name, ".old-step-")) {
      // .old-step-<8 digits>-<pid>: the replaced copy; it is the checkpoint when the replacement never arrived.
      const std::string step_name = name.substr(5, 13);
      const std::string final_dir = fs::join(dir_, step_name);
      if (!fs::exists(fs::join(final_dir, "state.json")) && fs::exists(fs::join(path.string(), "state.json"))) {
        stdfs::remove_all(final_dir, ec);
        stdfs::rename(path, final_dir, ec);
        if (!ec) {
          done.push_back("restored " + final_dir + " from " + name);
          continue;
        }
      }
      stdfs::remove_all(path, ec);
      done.push_back("removed " + path.string());
    } else if (starts(name, ".tmp-step-") || starts(name, ".del-step-")) {
      stdfs::remove_all(path, ec);
      done.push_back("removed " + path.string());
    } else if (starts(name, "step-") && stdfs::is_directory(path, ec) &&
               !fs::exists(fs::join(path.string(), "state.json"))) {
      // state.json is written before the directory gets its name: without it, this is what a deletion left.
      stdfs::remove_all(path, ec);
      done.push_back("removed " + path.string() + " (no state.json: a deletion cut short)");
    }
  }
  return done;
}

namespace {
// A JSON object from a checkpoint's file: "<path>: not a valid <what> (corrupt JSON: ...)" otherwise.
Json parse_checkpoint_json(const std::string& text, const std::string& path, const std::string& what) {
  Json j;
  try {
    j = config::parse_json(text, path);
  } catch (const UserError& e) {
    const std::string why = std::string(e.what()).substr(path.size() + 2);
    throw UserError(path + ": not a valid " + what + " (corrupt JSON: " + why + ")");
  }
  if (!j.is_object()) throw UserError(path + ": not a valid " + what + " (corrupt JSON: not an object)");
  return j;
}
}  // namespace

CheckpointState read_checkpoint_state(const std::string& checkpoint_dir) {
  const std::string path = fs::join(checkpoint_dir, "state.json");
  const Json j = parse_checkpoint_json(fs::read_file(path), path, "checkpoint state");
  return state_from_json(j, path);
}

CheckpointState verify_checkpoint(const std::string& checkpoint_dir) {
  CheckpointState s = read_checkpoint_state(checkpoint_dir);
  // Files beside state.json that no digest covers: an older ude2's checkpoint (a state alone has nothing to check).
  bool unlisted = false;
  std::error_code ec;
  if (s.files.empty())
    for (const auto& e : stdfs::directory_iterator(checkpoint_dir, ec))
      unlisted = unlisted || (e.is_regular_file() && e.path().filename() != "state.json");
  if (unlisted) {
    static std::mutex m;
    static std::set<std::string> warned;
    std::lock_guard<std::mutex> lock(m);
    if (warned.insert(stdfs::absolute(checkpoint_dir).lexically_normal().string()).second)
      log::warn("ckpt",
                "{}: state.json lists no files (an older ude2 wrote it): its files' sizes and SHA-256 "
                "are not checked",
                checkpoint_dir);
  }
  for (const auto& [name, want] : s.files) {
    const std::string path = fs::join(checkpoint_dir, name);
    if (!fs::exists(path)) throw UserError(path + ": missing (state.json lists it; the checkpoint is incomplete)");
    uint64_t bytes = 0;
    const std::string got = sha256_file(path, &bytes);
    if (bytes != want.bytes)
      throw UserError(path + ": " + std::to_string(bytes) + " bytes where state.json says " +
                      std::to_string(want.bytes) + " (truncated or corrupt checkpoint)");
    if (got != want.sha256)
      throw UserError(path + ": SHA-256 " + got.substr(0, 12) + "... differs from " + want.sha256.substr(0, 12) +
                      "... in state.json (corrupt checkpoint)");
  }
  return s;
}

Json read_checkpoint_config(const std::string& checkpoint_dir) {
  const std::string path = fs::join(checkpoint_dir, "config.json");
  return parse_checkpoint_json(fs::read_file(path), path, "config");
}

std::string resolve_checkpoint(const std::string& path, const std::string& which) {
  if (!fs::exists(path)) throw UserError(path + ": no such checkpoint or run directory");
  if (fs::exists(fs::join(path, "state.json"))) {
    verify_checkpoint(path);
    return path;
  }
  CheckpointStore store(path);
  auto latest = store.latest();
  if (!latest)
    throw UserError(path + ": no checkpoint found (expected a checkpoint directory with state.json, or a run "
                           "directory with checkpoints/step-*)");
  if (which == "best") {
    const CheckpointState s = read_checkpoint_state(*latest);
    if (s.best_step >= 0) {
      const std::string best = fs::join(store.dir(), CheckpointStore::name_for(s.best_step));
      if (!fs::exists(fs::join(best, "state.json")))
        throw UserError(best + ": the best checkpoint (" + s.best_metric + ", named by " + *latest +
                        "/state.json) is missing; pass the checkpoint directory you want, or --which latest");
      verify_checkpoint(best);
      return best;
    }
    // A run that tracks no best (no train.best_metric): its latest checkpoint is its result.
    log::debug("ckpt", "{}: no best checkpoint tracked (train.best_metric unset): using the latest, {}", path, *latest);
  } else if (which != "latest") {
    throw UserError("--which " + quote(which) + ": expected latest or best");
  }
  verify_checkpoint(*latest);
  return *latest;
}

void save_archive(torch::serialize::OutputArchive& archive, const std::string& path) {
  fs::AtomicWriter out(path);
  // The writer reports every byte as written, so torch's stream never fails inside its destructor; the
  // first failure is kept and commit() throws it.
  archive.save_to([&out](const void* data, size_t n) -> size_t {
    out.write(data, n);
    return n;
  });
  out.commit();
}

void save_module(torch::nn::Module& m, const std::string& path) {
  torch::serialize::OutputArchive archive;
  m.save(archive);
  save_archive(archive, path);
}

void load_module(torch::nn::Module& m, const std::string& path) {
  if (!fs::exists(path)) throw UserError(path + ": no such file (expected the model parameters of a checkpoint)");
  torch::serialize::InputArchive archive;
  try {
    archive.load_from(path);
    m.load(archive);
  } catch (const c10::Error& e) {
    throw UserError(path + ": cannot load model parameters (corrupt file or a different model): " +
                    e.what_without_backtrace());
  }
}

}  // namespace ude2
