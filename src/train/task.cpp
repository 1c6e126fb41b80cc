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

void throw_small_batch(int64_t n, const Shard& s) {
  throw UserError("a batch of " + std::to_string(n) + " items cannot be split over " + std::to_string(s.world) +
                  " data parallel processes; raise the data section's batch_size to at least " +
                  std::to_string(s.world) + " or run fewer processes");
}

void require_datasets(size_t n, const config::Document& doc) {
  if (n == 0) throw UserError(doc.sources.of("data") + ": data.datasets: empty; expected at least one dataset");
}

}  // namespace ude2
