// The model kinds ude2 trains, in one table: model.kind -> the planner of its component. Adding a kind is one
// line in kinds.cpp (and its planner next to its task: tokenizers/, evaluators/, generator/, train/).
#pragma once

#include <string>
#include <vector>

#include "train/task.h"

namespace ude2 {

// Parse the model/data sections of the kind named by model.kind; `doc` gives error sources. UserError for a
// missing or unknown kind (with the closest known name).
TaskPlan plan_task(const ExperimentConfig& cfg, const config::Document& doc);

// The model kinds plan_task knows, sorted.
std::vector<std::string> task_kinds();

}  // namespace ude2
