// Learning-rate schedules as a pure function of the step (so resume needs no schedule state).
#pragma once

#include "train/options.h"

namespace ude2 {

// Multiplier of the peak lr for the update that follows `step` completed steps, out of `total_steps`.
double lr_factor(const ScheduleOptions& o, int64_t step, int64_t total_steps);

}  // namespace ude2
