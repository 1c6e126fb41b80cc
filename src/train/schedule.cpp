#include "train/schedule.h"

#include <algorithm>
#include <cmath>

namespace ude2 {

double lr_factor(const ScheduleOptions& o, int64_t step, int64_t total_steps) {
  if (o.warmup_steps > 0 && step < o.warmup_steps) return static_cast<double>(step + 1) / o.warmup_steps;
  if (o.kind == "cosine") {
    const int64_t span = std::max<int64_t>(1, total_steps - o.warmup_steps);
    const double progress = std::clamp(static_cast<double>(step - o.warmup_steps) / span, 0.0, 1.0);
    const double cosine = 0.5 * (1.0 + std::cos(M_PI * progress));
    return o.min_lr_ratio + (1.0 - o.min_lr_ratio) * cosine;
  }
  if (o.kind == "step") return std::pow(o.gamma, static_cast<double>((step - o.warmup_steps) / o.step_size));
  return 1.0;
}

int64_t schedule_horizon(const TrainOptions& t, int64_t steps_per_epoch) {
  if (t.max_epochs <= 0 || steps_per_epoch <= 0) return t.max_steps;
  // Guarded against overflow: a paper config may say 10^6 steps and 500 epochs of 10^4 steps.
  if (steps_per_epoch > t.max_steps / t.max_epochs) return t.max_steps;
  return std::min(t.max_steps, t.max_epochs * steps_per_epoch);
}

}  // namespace ude2
