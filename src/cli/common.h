// What every program shares: exception -> exit status mapping, the config options
// (--config, --set, --print-config, --log-level) and loading an experiment config.
#pragma once

#include <functional>
#include <string>
#include <utility>
#include <vector>

#include <CLI/CLI.hpp>

#include "core/config.h"
#include "train/options.h"
#include "train/task.h"

namespace ude2::cli {

// Parse the command line with CLI11 and run `body`, mapping errors to statuses:
// 0 ok, 1 internal error, 2 user error (one line "error: ..."), 3 diverged, 128+signal when interrupted.
int run_main(CLI::App& app, int argc, char** argv, const std::function<int()>& body);

struct ConfigArgs {
  std::string config;             // --config FILE
  std::vector<std::string> sets;  // --set KEY=VALUE, repeatable
  bool print_config = false;      // --print-config
  std::string log_level;          // --log-level (overrides run.log_level)
};

void add_config_options(CLI::App& app, ConfigArgs& args, bool config_required = true);

// A number option's check: finite (nan and inf are refused) and at least `min` (above it when `exclusive`), with at
// most `max` when given. The message names the value and the rule in a few words ("expected a finite number >= 0").
CLI::Validator finite_number(double min, bool exclusive = false, double max = 0, bool has_max = false);

// "WIDTHxHEIGHT" (e.g. 640x480) as {width, height}; UserError naming `option` otherwise.
std::pair<int, int> parse_size(const std::string& size, const std::string& option);

struct Experiment {
  config::Document doc;
  ExperimentConfig cfg;
  TaskPlan plan;
  Json resolved;
};

// Load --config with its extends chain, apply --set, parse and check everything.
Experiment load_experiment(const ConfigArgs& args);
// The same from a checkpoint's saved config.json (plus --set overrides).
Experiment load_checkpoint_experiment(const std::string& checkpoint_dir, const std::vector<std::string>& sets);

// Log level, threads and seed from the config, logged once.
void apply_runtime(const ExperimentConfig& cfg, const std::string& log_level_override);

}  // namespace ude2::cli
