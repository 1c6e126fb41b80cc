// plan_task: model.kind -> the planner its component registered (register_task_kind).
#include <torch/torch.h>

#include "train/options.h"
#include "train/regression_task.h"
#include "train/task.h"

namespace ude2 {

namespace {
std::map<std::string, TaskPlanner>& registry() {
  static std::map<std::string, TaskPlanner> planners;
  return planners;
}

std::string kinds_list() {
  std::string list;
  for (const auto& k : task_kinds()) list += (list.empty() ? "" : ", ") + k;
  return list;
}

TaskPlan plan_regression(const ExperimentConfig& cfg, const config::Document& doc) {
  config::Reader root(&doc.json, "", &doc.sources);
  RegressionModelOptions m;
  RegressionDataOptions d;
  root.section("model", m);
  root.section("data", d);
  TaskPlan plan;
  plan.kind = m.kind;
  plan.options["model"] = config::to_json(m);
  plan.options["data"] = config::to_json(d);
  plan.build = [m, d] { return std::make_unique<RegressionTask>(m, d); };
  return plan;
}

const TaskRegistration kRegression("mlp_regression", plan_regression);
}  // namespace

void register_task_kind(const std::string& kind, TaskPlanner planner) { registry()[kind] = std::move(planner); }

std::vector<std::string> task_kinds() {
  std::vector<std::string> kinds;
  for (const auto& kv : registry()) kinds.push_back(kv.first);
  return kinds;
}

TaskPlan plan_task(const ExperimentConfig& cfg, const config::Document& doc) {
  config::Reader root(&doc.json, "", &doc.sources);
  std::string kind;
  {
    config::Reader model = root.child("model");
    model.field("kind", kind);
  }
  if (kind.empty()) throw UserError(doc.sources.of("model") + ": model.kind: missing; expected one of " + kinds_list());
  const auto it = registry().find(kind);
  if (it != registry().end()) {
    TaskPlan plan = it->second(cfg, doc);
    plan.kind = kind;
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
