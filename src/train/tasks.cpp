// plan_task: the one place that maps model.kind to a task. Later model kinds add a branch here.
#include <torch/torch.h>

#include "train/options.h"
#include "train/regression_task.h"
#include "train/task.h"

namespace ude2 {

std::vector<std::string> task_kinds() { return {"mlp_regression"}; }

namespace {
std::string kinds_list() {
  std::string list;
  for (const auto& k : task_kinds()) list += (list.empty() ? "" : ", ") + k;
  return list;
}
}  // namespace

TaskPlan plan_task(const ExperimentConfig& cfg, const config::Document& doc) {
  config::Reader root(&doc.json, "", &doc.sources);
  std::string kind;
  {
    config::Reader model = root.child("model");
    model.field("kind", kind);
  }
  if (kind.empty()) throw UserError(doc.sources.of("model") + ": model.kind: missing; expected one of " + kinds_list());
  TaskPlan plan;
  plan.kind = kind;
  if (kind == "mlp_regression") {
    RegressionModelOptions m;
    RegressionDataOptions d;
    root.section("model", m);
    root.section("data", d);
    plan.options["model"] = config::to_json(m);
    plan.options["data"] = config::to_json(d);
    plan.build = [m, d] { return std::make_unique<RegressionTask>(m, d); };
    return plan;
  }
  std::string hint;
  const std::string close = config::closest_match(kind, task_kinds());
  if (!close.empty()) hint = " (did you mean \"" + close + "\"?)";
  throw UserError(doc.sources.of("model.kind") + ": model.kind = \"" + kind + "\": unknown model kind; expected one of " +
                  kinds_list() + hint);
}

Json resolved_config(const ExperimentConfig& cfg, const TaskPlan& plan) {
  Json j = config::to_json(cfg);
  for (auto it = plan.options.begin(); it != plan.options.end(); ++it) j[it.key()] = it.value();
  return j;
}

}  // namespace ude2
