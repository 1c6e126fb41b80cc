#include "cli/needs.h"
#include "cli/kinds.h"

#include <filesystem>

#include <torch/torch.h>

#include "cli/launch.h"
#include "core/checkpoint.h"
#include "core/error.h"
#include "core/fs.h"
#include "core/log.h"
#include "core/runtime.h"
#include "data/dataset.h"
#include "train/task.h"
#include "train/trainer.h"

namespace ude2 {

namespace {

std::string canonical(const std::string& path) {
  std::error_code ec;
  const auto p = std::filesystem::weakly_canonical(path, ec);
  return ec ? path : p.string();
}

std::string chain_text(const std::vector<std::string>& chain, const std::string& last) {
  std::string out;
  for (const auto& c : chain) out += c + " -> ";
  return out + last;
}

// The state of the newest checkpoint, if any.
bool latest_state(const ExperimentConfig& cfg, CheckpointState& state) {
  if (!fs::exists(cfg.run.out_dir)) return false;
  CheckpointStore store(cfg.run.out_dir);
  const auto latest = store.latest();
  if (!latest) return false;
  state = read_checkpoint_state(*latest);
  return true;
}

std::string need_path(const std::string& need, const std::string& config_path) {
  if (fs::exists(need)) return need;
  const std::string beside = fs::join(fs::parent_dir(config_path), need);
  if (fs::exists(beside)) return beside;
  throw UserError(config_path + ": needs: " + quote(need) + ": no such config file");
}

void check_cycle(const std::string& key, const std::string& need, const std::vector<std::string>& chain,
                 const std::vector<std::string>& shown) {
  for (size_t i = 0; i < chain.size(); ++i)
    if (chain[i] == key) {
      std::vector<std::string> names(shown.begin() + static_cast<long>(i), shown.end());
      throw UserError("needs: cycle: " + chain_text(names, need));
    }
}

// The whole graph, finished runs included, is checked for cycles before anything trains.
void walk(const ExperimentConfig& cfg, const std::string& config_path, std::vector<std::string>& chain,
          std::vector<std::string>& shown) {
  for (const auto& need : cfg.needs) {
    const std::string path = need_path(need, config_path);
    const std::string key = canonical(path);
    check_cycle(key, need, chain, shown);
    const config::Document doc = config::load(path);
    const ExperimentConfig need_cfg = config::parse<ExperimentConfig>(doc);
    if (!run_finished(need_cfg)) {
      plan_task(need_cfg, doc);  // every check of the need's config, now rather than after the needs before it
      check_inputs(doc);
    }
    chain.push_back(key);
    shown.push_back(need);
    walk(need_cfg, path, chain, shown);
    chain.pop_back();
    shown.pop_back();
  }
}

void build(const ExperimentConfig& cfg, const std::string& config_path, std::vector<std::string>& chain,
           std::vector<std::string>& shown, std::vector<std::string>& trained) {
  for (const auto& need : cfg.needs) {
    const std::string path = need_path(need, config_path);
    const std::string key = canonical(path);
    check_cycle(key, need, chain, shown);
    const config::Document doc = config::load(path);
    const ExperimentConfig need_cfg = config::parse<ExperimentConfig>(doc);
    if (run_finished(need_cfg)) {
      log::debug("needs", "{}: done ({})", path, need_cfg.run.out_dir);
      continue;
    }
    chain.push_back(key);
    shown.push_back(need);
    build(need_cfg, path, chain, shown, trained);
    chain.pop_back();
    shown.pop_back();

    CheckpointState state;
    const bool partial = latest_state(need_cfg, state);
    if (partial)
      log::info("needs", "training {} (unfinished {}: step {} of {})", path, need_cfg.run.out_dir, state.step,
                need_cfg.train.max_steps);
    else log::info("needs", "training {} (missing {})", path, need_cfg.run.out_dir);
    if (const int workers = cli::local_workers(0, need_cfg.run.nproc); workers > 1) {
      // Its own workers, as "ude2-train --config PATH" would start them; its needs are built above.
      log::info("needs", "{}: {} workers (run.nproc)", path, workers);
      cli::train_with_workers(workers, path, need_cfg.run.distributed.timeout_s + 30);
      log::info("needs", "trained {} ({} workers)", path, workers);
      trained.push_back(path);
      continue;
    }
    const TaskPlan plan = plan_task(need_cfg, doc);
    const Json resolved = resolved_config(need_cfg, plan);
    runtime::seed_everything(static_cast<uint64_t>(need_cfg.run.seed));  // as main does before the model exists
    auto task = plan.build();
    Trainer trainer(need_cfg, resolved, *task);
    const auto r = trainer.run();
    log::info("needs", "trained {}: {} steps, checkpoint {}", path, r.steps, r.last_checkpoint);
    trained.push_back(path);
  }
}

}  // namespace

void check_inputs(const config::Document& doc) {
  if (!doc.json.is_object() || !doc.json.contains("data")) return;
  const Json& data = doc.json["data"];
  if (!data.is_object() || !data.contains("datasets") || !data["datasets"].is_array()) return;
  size_t i = 0;
  for (const Json& d : data["datasets"]) {
    const std::string at = "data.datasets[" + std::to_string(i++) + "]";
    if (!d.is_object()) continue;
    if (d.contains("kind") && d["kind"] == "synth") {
      // Generated when missing; a world that is there must have the size the config asks for.
      if (d.contains("world")) {
        config::Document entry;
        entry.json = d;
        check_world_size(config::parse<DatasetOptions>(entry), doc.sources.of("data.datasets") + ": " + at);
      }
      continue;
    }
    for (const char* key : {"root", "index", "texts", "splits"}) {
      if (!d.contains(key) || !d[key].is_string() || d[key].get<std::string>().empty()) continue;
      const std::string path = d[key].get<std::string>();
      const bool file = std::string(key) == "index";
      if (file ? fs::exists(path) && !fs::is_directory(path) : fs::is_directory(path)) continue;
      throw UserError(doc.sources.of("data.datasets") + ": " + at + "." + key + " = \"" + path + "\": no such " +
                      (file ? "file" : "folder") + " (inputs are checked before anything trains)");
    }
  }
}

bool run_finished(const ExperimentConfig& cfg) {
  CheckpointState s;
  if (!latest_state(cfg, s)) return false;
  if (s.step >= cfg.train.max_steps) return true;
  return cfg.train.max_epochs > 0 && s.epoch >= cfg.train.max_epochs;
}

void check_needs(const ExperimentConfig& cfg, const std::string& config_path) {
  std::vector<std::string> chain{canonical(config_path)}, shown{config_path};
  walk(cfg, config_path, chain, shown);
}

std::vector<std::string> build_needs(const ExperimentConfig& cfg, const std::string& config_path) {
  std::vector<std::string> chain{canonical(config_path)}, shown{config_path}, trained;
  walk(cfg, config_path, chain, shown);
  build(cfg, config_path, chain, shown, trained);
  return trained;
}

}  // namespace ude2
