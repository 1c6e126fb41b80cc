#include "cli/kinds.h"

#include <algorithm>

#include <torch/torch.h>

#include "evaluators/train_tasks.h"
#include "generator/train_task.h"
#include "tokenizers/train_task.h"
#include "train/options.h"
#include "train/regression_task.h"

namespace ude2 {

namespace {

using Planner = TaskPlan (*)(const ExperimentConfig& cfg, const config::Document& doc);

struct Kind {
  const char* name;
  Planner plan;
};

// Every model kind, by name.
constexpr Kind kKinds[] = {
    {"generator", generator::plan_generator},       // the unified generator (paper Sec. 3.3)
    {"mdsc", evaluators::plan_cluster},             // music-dance style classifier (Table 2's MDSC)
    {"mlp_regression", plan_regression},            // the trainer's smoke-test kind
    {"motion_ae", evaluators::plan_motion_ae},      // motion autoencoder (FID space, the semantic prior)
    {"speaker_id", evaluators::plan_cluster},       // speaker identifier (Table 3's ID-Acc)
    {"text_motion", evaluators::plan_text_motion},  // text-motion retrieval (R-precision, MM-Dist)
    {"vqvae", tokenizers::plan_vqvae},              // a part's VQ-VAE tokenizer (paper Sec. 3.1)
};

std::string kinds_list() {
  std::string list;
  for (const auto& k : task_kinds()) list += (list.empty() ? "" : ", ") + k;
  return list;
}

}  // namespace

std::vector<std::string> task_kinds() {
  std::vector<std::string> kinds;
  for (const auto& k : kKinds) kinds.push_back(k.name);
  std::sort(kinds.begin(), kinds.end());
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
  for (const auto& k : kKinds)
    if (kind == k.name) {
      TaskPlan plan = k.plan(cfg, doc);
      plan.kind = kind;
      const std::string& best = cfg.train.best_metric;
      if (!best.empty() && !plan.metrics.empty() &&
          std::find(plan.metrics.begin(), plan.metrics.end(), best) == plan.metrics.end()) {
        std::string names;
        for (const auto& n : plan.metrics) names += (names.empty() ? "" : ", ") + n;
        const std::string close = config::closest_match(best, plan.metrics);
        throw UserError(doc.sources.of("train.best_metric") + ": train.best_metric = \"" + best +
                        "\": validation of model kind '" + kind + "' reports " + names +
                        (close.empty() ? "" : " (did you mean \"" + close + "\"?)"));
      }
      return plan;
    }
  std::string hint;
  const std::string close = config::closest_match(kind, task_kinds());
  if (!close.empty()) hint = " (did you mean \"" + close + "\"?)";
  throw UserError(doc.sources.of("model.kind") + ": model.kind = \"" + kind +
                  "\": unknown model kind; expected one of " + kinds_list() + hint);
}

}  // namespace ude2
