// `needs`: the configs whose outputs a run needs (tokenizers, the motion prior, the previous curriculum stage).
// Before a run trains, each needed config's run directory (its run.out_dir) is checked for a finished checkpoint,
// one that reached train.max_steps (or train.max_epochs); a missing or unfinished one is trained first, after its
// own needs (depth first): in this process, or, when its run.nproc > 1 and this process is not a rank of a job, by
// that many local workers (ude2-train --nproc). A cycle is a UserError naming the chain.
#pragma once

#include <string>
#include <vector>

#include "core/config.h"
#include "train/options.h"

namespace ude2 {

// True when run.out_dir holds a checkpoint that reached train.max_steps (or train.max_epochs).
bool run_finished(const ExperimentConfig& cfg);

// The input folders and files a config names (data.datasets[i].root, .index, .texts, .splits; a synth dataset
// is generated, so it is exempt): a UserError naming the file, key and value when one is missing. ude2-train
// calls it for its config and for every unfinished need before anything trains.
void check_inputs(const config::Document& doc);

// The whole needs graph of `cfg` checked without training anything: every need's config exists, there is no
// cycle, and every unfinished need is planned (all its checks) with its inputs checked (check_inputs).
void check_needs(const ExperimentConfig& cfg, const std::string& config_path);

// Train what `cfg` (read from `config_path`) needs and is missing; returns the config paths trained, in order.
// Every unfinished need is planned (all its checks) and its inputs checked before the first one trains.
// A need is a path relative to the working directory, or else to the directory of the config naming it.
std::vector<std::string> build_needs(const ExperimentConfig& cfg, const std::string& config_path);

}  // namespace ude2
