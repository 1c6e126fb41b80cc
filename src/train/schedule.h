// Learning-rate schedules as a pure function of the step (so resume needs no schedule state).
#pragma once

#include "train/options.h"

namespace ude2 {

// Multiplier of the peak lr for the update that follows `step` completed steps, out of `total_steps`.
double lr_factor(const ScheduleOptions& o, int64_t step, int64_t total_steps);

// The step a run stops at, which is the horizon of a schedule: train.max_steps, or the last step of
// train.max_epochs epochs of `steps_per_epoch` when that comes first.
int64_t schedule_horizon(const TrainOptions& t, int64_t steps_per_epoch);

}  // namespace ude2
