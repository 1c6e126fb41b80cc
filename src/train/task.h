// The interface a model kind implements to be trained by the one Trainer: build from config,
// step(batch index) -> losses, validate() -> metrics, and state beyond parameters.
#pragma once

#include <functional>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include <torch/nn/module.h>
#include <torch/types.h>

#include "core/config.h"

namespace ude2 {

struct ExperimentConfig;

// Losses of one step: `total` is back-propagated; `parts` (already detached or not) are logged.
struct Losses {
  torch::Tensor total;
  std::map<std::string, torch::Tensor> parts;
  int64_t examples = 0;  // the examples this rank's step read (0: not reported); the trainer logs their sum over the
                         // ranks as train/examples, which equals the global batch only when the ranks' parts are
                         // disjoint and complete
};

using Metrics = std::map<std::string, double>;

// Which part of every global batch (and of the validation set) this process handles: rank `rank` of `world`
// data parallel processes (0 of 1 in a plain run).
struct Shard {
  int rank = 0;
  int world = 1;
};

// The contiguous part [begin, end) of n items that belongs to `s` (sizes differ by at most one).
inline std::pair<int64_t, int64_t> shard_range(int64_t n, const Shard& s) {
  return {n * s.rank / s.world, n * (s.rank + 1) / s.world};
}

[[noreturn]] void throw_small_batch(int64_t n, const Shard& s);

// This rank's part of one global batch, in order: the W parts together are exactly the batch that one process
// would take. A batch smaller than the world is a UserError (on every rank alike, so none waits for the others).
template <class T>
std::vector<T> local_part(const std::vector<T>& batch, const Shard& s) {
  if (s.world == 1) return batch;
  const auto n = static_cast<int64_t>(batch.size());
  if (n < s.world) throw_small_batch(n, s);
  const auto [b, e] = shard_range(n, s);
  return std::vector<T>(batch.begin() + b, batch.begin() + e);
}

class Task {
 public:
  virtual ~Task() = default;
  virtual std::string kind() const = 0;
  // The module whose parameters are trained and saved as model.pt.
  virtual torch::nn::Module& module() = 0;
  virtual std::vector<torch::Tensor> trainable_parameters() { return module().parameters(); }

  // Batches per epoch, and the epoch's data order (a pure function of epoch and seed, for exact resume).
  virtual int64_t steps_per_epoch() const = 0;
  virtual void start_epoch(int64_t epoch, uint64_t seed) = 0;
  // Forward the batch at `index` of the current epoch and return its losses (the trainer does backward).
  virtual Losses step(int64_t index) = 0;
  // Called after the optimizer step (codebook re-initialisation and the like); returns metrics to log.
  virtual Metrics after_step(int64_t step) { return {}; }
  // Validation metrics; the trainer wraps it in NoGradGuard + eval() and an isolated RNG stream. A task may
  // validate only its shard of the validation set (its shard_) and say how many items that was in
  // validation_items(): the trainer then takes the item-weighted mean of every metric over the ranks. A task
  // that validates everything on every rank (the default weight 1 each) gets its own figures back.
  virtual Metrics validate() = 0;
  virtual int64_t validation_items() const { return 1; }

  // Set by the trainer before the first step; (0, 1) in a plain run.
  void set_shard(const Shard& s) { shard_ = s; }

  // State beyond parameters, saved in state.json and extra files in the checkpoint directory.
  virtual Json state() const { return Json::object(); }
  virtual void load_state(const Json& state) {}
  virtual void save_files(const std::string& dir) {}
  virtual void load_files(const std::string& dir) {}

 protected:
  Shard shard_;
};

// A parsed model kind: its resolved options (for config.json and --print-config) and a builder, so a
// config is fully checked before anything expensive (data loading) happens. Made by plan_kind.
struct TaskPlan {
  std::string kind;
  Json options = Json::object();  // {"model": {...}, "data": {...}} with defaults filled in
  std::function<std::unique_ptr<Task>()> build;
  // The names validate() reports, known from the options alone (train.best_metric is checked against them
  // when the config is planned, not after the training); empty: not known in advance.
  std::vector<std::string> metrics;
};

// The full resolved config: run/train/needs from `cfg` and the kind's own sections from `plan`.
Json resolved_config(const ExperimentConfig& cfg, const TaskPlan& plan);

// UserError "data.datasets: empty; expected at least one dataset" (named by its source in `doc`) when n == 0.
void require_datasets(size_t n, const config::Document& doc);

// The planner every model kind shares: read the model and data sections of `doc` into `m` and `d` (which
// come in with the kind's defaults; unknown keys and bad values are UserErrors naming the key), apply the
// kind's cross-field rules `check(m, d)` (which may fill derived defaults and throws UserError naming the key),
// and keep the resolved options and a builder `build(m, d, model_json)` that makes the task later. The
// registry of kinds (cli/kinds.cpp) maps model.kind to each kind's planner.
template <class M, class D, class Check, class Build>
TaskPlan plan_kind(const config::Document& doc, M m, D d, Check check, Build build) {
  config::Reader root(&doc.json, "", &doc.sources);
  root.section("model", m);
  root.section("data", d);
  check(m, d);
  TaskPlan plan;
  plan.options["model"] = config::to_json(m);
  plan.options["data"] = config::to_json(d);
  Json model_json = plan.options["model"];
  plan.build = [m = std::move(m), d = std::move(d), model_json = std::move(model_json), build = std::move(build)] {
    return build(m, d, model_json);
  };
  return plan;
}

}  // namespace ude2
