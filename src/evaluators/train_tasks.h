// The planners of the four evaluator model kinds (motion_ae, text_motion, mdsc, speaker_id); the tasks
// themselves live in train_tasks.cpp and are reached only through these. The registry is cli/kinds.cpp.
#pragma once

#include "train/task.h"

namespace ude2::evaluators {

TaskPlan plan_motion_ae(const ExperimentConfig& cfg, const config::Document& doc);
TaskPlan plan_text_motion(const ExperimentConfig& cfg, const config::Document& doc);
// mdsc and speaker_id: one planner, the kind picks the audio encoder's defaults (music or speech).
TaskPlan plan_cluster(const ExperimentConfig& cfg, const config::Document& doc);

}  // namespace ude2::evaluators
