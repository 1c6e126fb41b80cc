// `ude2-eval metric NAME --a A.npy [--b B.npy] [--labels L.npy] [--fps F] [--repeats R] [--seed S]`:
// one metric of metrics/metrics.h on feature files, printed one value per line ("fid: 0.4612"; repeated:
// "diversity: 14.72 ± 0.08 (20 repeats)"). Kept apart from the program so ude2-eval only wires it in.
//
// The metrics, the files each reads and the shapes it checks are one table in command.cpp (metric_table), which
// also writes the subcommand's --help; every error names the file and the expected shape. --repeats R > 1 is
// refused for the deterministic metrics (their value on fixed files cannot vary).
#pragma once

#include <cstdint>
#include <iosfwd>
#include <string>
#include <vector>

#include <CLI/CLI.hpp>

namespace ude2::cli {

struct MetricCommandArgs {
  std::string name;    // metric name (positional)
  std::string a, b;    // --a, --b: .npy files
  std::string labels;  // --labels: .npy integer labels
  double fps = 0;      // --fps: music beats in --b are seconds at this frame rate (bas); 0: frame indices
  int repeats = 1;     // --repeats: repetitions with seeds seed, seed+1, ... (random metrics only)
  uint64_t seed = 0;   // --seed: first seed
  int64_t pairs = 0;   // --pairs: pairs of diversity (default 300) / multimodality (default 10)
  int64_t batch = 32;  // --batch: R-precision batch size (1 true + batch-1 others)
};

// The names `metric` accepts.
const std::vector<std::string>& metric_names();
// Register the `metric` subcommand on `app`, filling `args`; returns it (test `->parsed()`).
CLI::App* add_metric_subcommand(CLI::App& app, MetricCommandArgs& args);
// Compute and print; UserError for any bad input (the program prints it on one line and exits 2).
int run_metric_command(const MetricCommandArgs& args, std::ostream& out);

}  // namespace ude2::cli
