// Building small real runs of the mlp_regression kind in-process, as ude2-train does.
#pragma once

#include <memory>
#include <string>

#include "cli/kinds.h"
#include "core/config.h"
#include "core/runtime.h"
#include "train/options.h"
#include "train/task.h"
#include "train/trainer.h"

namespace ude2::test {

struct RunSetup {
  config::Document doc;
  ExperimentConfig cfg;
  TaskPlan plan;
  Json resolved;
  std::unique_ptr<Task> task;
};

// A regression run in `out_dir`; `extra` is merged over the defaults (JSON text).
inline RunSetup make_run(const std::string& out_dir, const std::string& extra = "{}") {
  Json base = Json::parse(R"({
    "run": {"name": "test", "seed": 3, "threads": 1},
    "train": {"max_steps": 40, "log_every": 10, "optimizer": {"kind": "adamw", "lr": 0.003}},
    "model": {"kind": "mlp_regression", "hidden": 32, "layers": 2, "dropout": 0.1},
    "data": {"train_size": 256, "val_size": 64, "batch_size": 32}
  })");
  base["run"]["out_dir"] = out_dir;
  config::deep_merge(base, Json::parse(extra));
  RunSetup r;
  r.doc = config::from_string(base.dump(), "test-config");
  r.cfg = config::parse<ExperimentConfig>(r.doc);
  r.plan = plan_task(r.cfg, r.doc);
  r.resolved = resolved_config(r.cfg, r.plan);
  runtime::seed_everything(static_cast<uint64_t>(r.cfg.run.seed));  // as main does, before the model exists
  r.task = r.plan.build();
  return r;
}

// Train one whole config (JSON text) in-process, as ude2-train does with --skip-needs.
inline TrainResult train_config(const std::string& json) {
  auto doc = config::from_string(json, "test-config");
  const auto cfg = config::parse<ExperimentConfig>(doc);
  auto plan = plan_task(cfg, doc);
  const auto resolved = resolved_config(cfg, plan);
  runtime::seed_everything(static_cast<uint64_t>(cfg.run.seed));
  auto task = plan.build();
  Trainer trainer(cfg, resolved, *task);
  return trainer.run();
}

inline TrainResult train(RunSetup& r) {
  Trainer trainer(r.cfg, r.resolved, *r.task);
  return trainer.run();
}

// All parameters flattened into one tensor.
inline torch::Tensor flat_parameters(Task& task) {
  std::vector<torch::Tensor> parts;
  for (const auto& p : task.module().parameters()) parts.push_back(p.detach().reshape({-1}));
  return torch::cat(parts);
}

}  // namespace ude2::test
