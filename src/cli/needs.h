// `needs`: the configs whose outputs a run needs (tokenizers, the motion prior, the previous curriculum stage).
// Before a run trains, each needed config's run directory (its run.out_dir) is checked for a finished checkpoint,
// one that reached train.max_steps (or train.max_epochs); a missing or unfinished one is trained first, in this
// process, after its own needs (depth first), and a cycle is a UserError naming the chain.
#pragma once

#include <string>
#include <vector>

#include "train/options.h"

namespace ude2 {

// True when run.out_dir holds a checkpoint that reached train.max_steps (or train.max_epochs).
bool run_finished(const ExperimentConfig& cfg);

// Train what `cfg` (read from `config_path`) needs and is missing; returns the config paths trained, in order.
// A need is a path relative to the working directory, or else to the directory of the config naming it.
std::vector<std::string> build_needs(const ExperimentConfig& cfg, const std::string& config_path);

}  // namespace ude2
