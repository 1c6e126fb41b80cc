// What every model kind's planner shares (train/task.h); the registry of kinds is cli/kinds.cpp.
#include <torch/torch.h>

#include "train/options.h"
#include "train/task.h"

namespace ude2 {

Json resolved_config(const ExperimentConfig& cfg, const TaskPlan& plan) {
  Json j = config::to_json(cfg);
  for (auto it = plan.options.begin(); it != plan.options.end(); ++it) j[it.key()] = it.value();
  return j;
}

void require_datasets(size_t n, const config::Document& doc) {
  if (n == 0) throw UserError(doc.sources.of("data") + ": data.datasets: empty; expected at least one dataset");
}

}  // namespace ude2
