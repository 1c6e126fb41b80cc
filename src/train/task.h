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
};

using Metrics = std::map<std::string, double>;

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
  // Validation metrics; the trainer wraps it in NoGradGuard + eval() and an isolated RNG stream.
  virtual Metrics validate() = 0;

  // State beyond parameters, saved in state.json and extra files in the checkpoint directory.
  virtual Json state() const { return Json::object(); }
  virtual void load_state(const Json& state) {}
  virtual void save_files(const std::string& dir) {}
  virtual void load_files(const std::string& dir) {}
};

// A parsed model kind: its resolved options (for config.json and --print-config) and a builder, so a
// config is fully checked before anything expensive (data loading) happens. Made by plan_kind.
struct TaskPlan {
  std::string kind;
  Json options = Json::object();  // {"model": {...}, "data": {...}} with defaults filled in
  std::function<std::unique_ptr<Task>()> build;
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
