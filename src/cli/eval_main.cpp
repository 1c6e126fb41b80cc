// ude2-eval: evaluate checkpoints and print metric tables.
#include <iostream>

#include <torch/torch.h>

#include "cli/common.h"
#include "core/checkpoint.h"
#include "core/fs.h"
#include "core/log.h"
#include "eval/metrics_cli.h"
#include "tokenizers/report.h"
#include "train/trainer.h"

namespace {

// A checkpoint's own validation, as one Markdown row.
int run_validate(const std::string& checkpoint, const std::string& which, const std::vector<std::string>& sets,
                 const std::string& out, const std::string& log_level) {
  const std::string dir = ude2::resolve_checkpoint(checkpoint, which);
  const auto state = ude2::read_checkpoint_state(dir);
  auto e = ude2::cli::load_checkpoint_experiment(dir, sets);
  ude2::cli::apply_runtime(e.cfg, log_level.empty() ? "warn" : log_level);
  auto task = e.plan.build();
  ude2::load_module(task->module(), ude2::fs::join(dir, "model.pt"));
  task->load_files(dir);
  task->load_state(state.task);
  ude2::Metrics m;
  {
    torch::NoGradGuard no_grad;
    task->module().eval();
    m = task->validate();
  }
  std::cout << "| checkpoint | step |";
  for (const auto& kv : m) std::cout << " " << kv.first << " |";
  std::cout << "\n|---|---|";
  for (size_t i = 0; i < m.size(); ++i) std::cout << "---|";
  std::cout << "\n| " << dir << " | " << state.step << " |";
  for (const auto& kv : m) std::cout << " " << fmt::format("{:.5g}", kv.second) << " |";
  std::cout << "\n";
  if (!out.empty()) {
    ude2::Json j;
    j["checkpoint"] = dir;
    j["step"] = state.step;
    j["metrics"] = m;
    ude2::fs::write_file_atomic(out, j.dump(2) + "\n");
  }
  return 0;
}

// A tokenizer checkpoint on a split of its datasets: MPJPE/MPJVE/MPJAE, code activation, Fig. 12.
int run_tokenizer(const std::string& checkpoint, const std::string& which, const std::vector<std::string>& sets,
                  const ude2::tokenizers::TokenizerEvalRequest& request, const std::string& json_out,
                  const std::string& log_level) {
  const std::string dir = ude2::resolve_checkpoint(checkpoint, which);
  auto e = ude2::cli::load_checkpoint_experiment(dir, sets);
  if (e.plan.kind != "vqvae")
    throw ude2::UserError(dir + ": model kind '" + e.plan.kind + "' is not a tokenizer (expected vqvae)");
  ude2::cli::apply_runtime(e.cfg, log_level.empty() ? "warn" : log_level);
  const auto result = ude2::tokenizers::evaluate_checkpoint(dir, e.doc, request);
  std::cout << result.markdown;
  if (!json_out.empty()) ude2::fs::write_file_atomic(json_out, result.report.dump(2) + "\n");
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"ude2-eval: evaluate trained models and print metric tables (Markdown, also written as JSON)."};
  app.require_subcommand(1);
  std::string log_level;
  app.add_option("--log-level", log_level, "trace, debug, info, warn, error");

  auto* validate = app.add_subcommand("validate", "run a checkpoint's own validation on its validation split");
  std::string checkpoint, which = "latest", out;
  std::vector<std::string> sets;
  validate->add_option("--checkpoint", checkpoint, "checkpoint directory, or a run directory")->required();
  validate->add_option("--which", which, "in a run directory: latest or best")->check(CLI::IsMember({"latest", "best"}));
  validate->add_option("--set", sets, "override a key of the checkpoint's config");
  validate->add_option("--out", out, "also write the metrics as JSON to this file");

  auto* tokenizer = app.add_subcommand("tokenizer", "reconstruction errors and code activation of a tokenizer (Table 4, Fig. 12)");
  ude2::tokenizers::TokenizerEvalRequest request;
  std::string json_out;
  tokenizer->add_option("--checkpoint", checkpoint, "tokenizer checkpoint directory, or its run directory")->required();
  tokenizer->add_option("--which", which, "in a run directory: latest or best")->check(CLI::IsMember({"latest", "best"}));
  tokenizer->add_option("--split", request.split, "train, val or test (default test)");
  tokenizer->add_option("--window", request.window, "tile length in frames (default: the training window)");
  tokenizer->add_option("--max-clips", request.max_clips, "evaluate at most this many clips");
  tokenizer->add_option("--out", request.out_dir, "write tokenizer_eval.json and activation.png (Fig. 12) here");
  tokenizer->add_option("--json", json_out, "also write the report as JSON to this file");
  tokenizer->add_option("--set", sets, "override a key of the checkpoint's config (e.g. data.datasets)");

  ude2::eval::MetricCommandArgs metric_args;
  auto* metric = ude2::eval::add_metric_subcommand(app, metric_args);

  return ude2::cli::run_main(app, argc, argv, [&] {
    if (metric->parsed()) return ude2::eval::run_metric_command(metric_args, std::cout);
    if (tokenizer->parsed()) return run_tokenizer(checkpoint, which, sets, request, json_out, log_level);
    return run_validate(checkpoint, which, sets, out, log_level);
  });
}
