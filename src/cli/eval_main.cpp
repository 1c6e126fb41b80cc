// ude2-eval: evaluate checkpoints and print metric tables.
#include <iostream>

#include <torch/torch.h>

#include "cli/common.h"
#include "core/checkpoint.h"
#include "core/fs.h"
#include "core/log.h"
#include "train/trainer.h"

int main(int argc, char** argv) {
  CLI::App app{"ude2-eval: evaluate trained models and print metric tables (Markdown, also written as JSON)."};
  app.require_subcommand(1);
  auto* validate = app.add_subcommand("validate", "run a checkpoint's own validation on its validation split");
  std::string checkpoint, which = "latest", out, log_level;
  std::vector<std::string> sets;
  validate->add_option("--checkpoint", checkpoint, "checkpoint directory, or a run directory")->required();
  validate->add_option("--which", which, "in a run directory: latest or best")->check(CLI::IsMember({"latest", "best"}));
  validate->add_option("--set", sets, "override a key of the checkpoint's config");
  validate->add_option("--out", out, "also write the metrics as JSON to this file");
  app.add_option("--log-level", log_level, "trace, debug, info, warn, error");
  return ude2::cli::run_main(app, argc, argv, [&] {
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
  });
}
