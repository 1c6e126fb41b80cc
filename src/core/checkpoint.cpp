#include "core/checkpoint.h"

#include <unistd.h>

#include <algorithm>
#include <filesystem>

#include <torch/torch.h>

#include "core/config.h"
#include "core/error.h"
#include "core/fs.h"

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
  j["reason"] = s.reason;
  j["task"] = s.task;
  return j;
}

CheckpointState state_from_json(const Json& j, const std::string& where) {
  CheckpointState s;
  try {
    s.format_version = j.at("format_version").get<int>();
    if (s.format_version > kCheckpointFormat)
      throw UserError(where + ": checkpoint format version " + std::to_string(s.format_version) +
                      " was written by a newer ude2; this build reads versions up to " +
                      std::to_string(kCheckpointFormat) + " (forward compatibility is not guaranteed)");
    if (s.format_version < 1) throw UserError(where + ": invalid checkpoint format version " + std::to_string(s.format_version));
    s.step = j.at("step").get<int64_t>();
    s.epoch = j.at("epoch").get<int64_t>();
    s.step_in_epoch = j.at("step_in_epoch").get<int64_t>();
    s.stage = j.at("stage").get<std::string>();
    s.kind = j.at("kind").get<std::string>();
    s.rng = j.at("rng").get<std::string>();
    s.world_size = j.value("world_size", 1);
    s.rank_rngs = j.value("rank_rngs", std::vector<std::string>());
    s.best_metric = j.at("best_metric").get<std::string>();
    s.best_value = j.at("best_value").is_number() ? j.at("best_value").get<double>() : 0.0;
    s.best_step = j.at("best_step").get<int64_t>();
    s.reason = j.value("reason", "");
    s.task = j.value("task", Json::object());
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
    fs::write_file_atomic(fs::join(tmp_dir, "state.json"), to_json(state).dump(2) + "\n");
  } catch (...) {
    stdfs::remove_all(tmp_dir, ec);
    throw;
  }
  if (fs::exists(final_dir)) {
    // Same step written again (e.g. a final save right after a periodic one): swap atomically enough.
    const std::string old_dir = fs::join(dir_, ".old-" + name_for(state.step) + "-" + std::to_string(::getpid()));
    stdfs::rename(final_dir, old_dir, ec);
    stdfs::rename(tmp_dir, final_dir, ec);
    if (ec) throw UserError(final_dir + ": cannot move checkpoint into place: " + ec.message());
    stdfs::remove_all(old_dir, ec);
  } else {
    stdfs::rename(tmp_dir, final_dir, ec);
    if (ec) {
      stdfs::remove_all(tmp_dir, ec);
      throw UserError(final_dir + ": cannot move checkpoint into place: " + ec.message());
    }
  }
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
    std::error_code ec;
    stdfs::remove_all(all[i], ec);
  }
}

void CheckpointStore::clean_temporaries() {
  std::error_code ec;
  if (!stdfs::is_directory(dir_, ec)) return;
  for (const auto& entry : stdfs::directory_iterator(dir_, ec)) {
    const std::string name = entry.path().filename().string();
    if (name.rfind(".tmp-", 0) == 0 || name.rfind(".old-", 0) == 0) stdfs::remove_all(entry.path(), ec);
  }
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

Json read_checkpoint_config(const std::string& checkpoint_dir) {
  const std::string path = fs::join(checkpoint_dir, "config.json");
  return parse_checkpoint_json(fs::read_file(path), path, "config");
}

std::string resolve_checkpoint(const std::string& path, const std::string& which) {
  if (!fs::exists(path)) throw UserError(path + ": no such checkpoint or run directory");
  if (fs::exists(fs::join(path, "state.json"))) return path;
  CheckpointStore store(path);
  auto latest = store.latest();
  if (!latest)
    throw UserError(path + ": no checkpoint found (expected a checkpoint directory with state.json, or a run "
                           "directory with checkpoints/step-*)");
  if (which == "best") {
    const CheckpointState s = read_checkpoint_state(*latest);
    if (s.best_step >= 0) {
      const std::string best = fs::join(store.dir(), CheckpointStore::name_for(s.best_step));
      if (fs::exists(fs::join(best, "state.json"))) return best;
    }
  } else if (which != "latest") {
    throw UserError("--which " + quote(which) + ": expected latest or best");
  }
  return *latest;
}

void save_module(torch::nn::Module& m, const std::string& path) {
  torch::serialize::OutputArchive archive;
  m.save(archive);
  archive.save_to(path);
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
