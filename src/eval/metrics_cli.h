// `ude2-eval metric NAME --a A.npy [--b B.npy] [--labels L.npy] [--fps F] [--repeats R] [--seed S]`:
// one metric of eval/metrics.h on feature files, printed one value per line ("fid: 0.4612"; repeated:
// "diversity: 14.72 ± 0.08 (20 repeats)"). Kept apart from the program so ude2-eval only wires it in.
//
// Metrics and their files (shapes checked, each error names the file and the expected shape):
//   fid             --a [N, D]  --b [M, D]
//   diversity       --a [N, D]                          (--pairs, default 300; random: --repeats applies)
//   multimodality   --a [C, G, D], or --a [N, D] --labels [N] (--pairs, default 10; random)
//   r_precision     --a text [N, D]  --b motion [N, D]  (--batch, default 32; shuffled with the seed; random)
//                   prints top-1..5 in percent and the matching score
//   matching_score  as r_precision, prints the matching score only
//   bas             --a joints [T, J, 3] or [N, T, J, 3]  --b music beats [K] or [N, K]: frame indices, or
//                   seconds when --fps is given; negative entries are padding
//   mdsc_acc, id_acc --a logits [N, C]  --labels [N]  (percent); id_acc with --b centres [C, D]: --a are
//                   embeddings [N, D] classified by their nearest centre
//   retrieval_top1  --a music [N, D]  --b dance [N, D]  (percent, cosine)
//   i2i             --a embeddings [N, D]  --labels [N]  [--b centres [C, D]]
//   simi            --a [N, D]  --b [N, D]
//   mpjpe           --a pred [B, T, J, 3]  --b gt (same shape), metres: prints MPJPE, MPJVE, MPJAE
//   activation_rate --a usage counts [K]: prints the activation rate (percent), active codes, perplexity
// --repeats R > 1 is refused for the deterministic metrics (their value on fixed files cannot vary).
#pragma once

#include <cstdint>
#include <iosfwd>
#include <string>
#include <vector>

#include <CLI/CLI.hpp>

namespace ude2::eval {

struct MetricCommandArgs {
  std::string name;      // metric name (positional)
  std::string a, b;      // --a, --b: .npy files
  std::string labels;    // --labels: .npy integer labels
  double fps = 0;        // --fps: music beats in --b are seconds at this frame rate (bas); 0: frame indices
  int repeats = 1;       // --repeats: repetitions with seeds seed, seed+1, ... (random metrics only)
  uint64_t seed = 0;     // --seed: first seed
  int64_t pairs = 0;     // --pairs: pairs of diversity (default 300) / multimodality (default 10)
  int64_t batch = 32;    // --batch: R-precision batch size (1 true + batch-1 others)
};

// The names `metric` accepts.
const std::vector<std::string>& metric_names();
// Register the `metric` subcommand on `app`, filling `args`; returns it (test `->parsed()`).
CLI::App* add_metric_subcommand(CLI::App& app, MetricCommandArgs& args);
// Compute and print; UserError for any bad input (the program prints it on one line and exits 2).
int run_metric_command(const MetricCommandArgs& args, std::ostream& out);

}  // namespace ude2::eval
