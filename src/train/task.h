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
// config is fully checked before anything expensive (data loading) happens.
struct TaskPlan {
  std::string kind;
  Json options = Json::object();  // {"model": {...}, "data": {...}} with defaults filled in
  std::function<std::unique_ptr<Task>()> build;
};

// Parse the model/data sections of the kind named by model.kind; `doc` gives error sources.
TaskPlan plan_task(const ExperimentConfig& cfg, const config::Document& doc);

// The full resolved config: run/train/needs from `cfg` and the kind's own sections from `plan`.
Json resolved_config(const ExperimentConfig& cfg, const TaskPlan& plan);

// The model kinds plan_task knows.
std::vector<std::string> task_kinds();

// Model kinds are plug-ins: each component registers its kinds with a planner that parses the model/data
// sections (the regression kind here, "vqvae" in tokenizers/, ...). Registration happens during static
// initialisation (the library is linked as objects, so every registration is kept).
using TaskPlanner = std::function<TaskPlan(const ExperimentConfig& cfg, const config::Document& doc)>;
void register_task_kind(const std::string& kind, TaskPlanner planner);

struct TaskRegistration {
  TaskRegistration(const std::string& kind, TaskPlanner planner) { register_task_kind(kind, std::move(planner)); }
};

}  // namespace ude2
