// ude2-train: train any model kind through the one Trainer.
#include <iostream>

#include "cli/common.h"
#include "cli/launch.h"
#include "cli/needs.h"
#include "core/log.h"
#include "core/runtime.h"
#include "train/distributed.h"
#include "train/trainer.h"

int main(int argc, char** argv) {
  CLI::App app{
      "ude2-train: train a model (tokenizer, evaluator, generator, ...) from a JSON config.\n"
      "Re-running the same command in the same run directory resumes from the last checkpoint.\n"
      "Data parallel: --nproc N starts N local workers; under torchrun (or srun/mpirun with RANK, WORLD_SIZE,\n"
      "MASTER_ADDR, MASTER_PORT set) each process joins the job itself.\n"
      "Exit status: 0 done, 1 internal error, 2 user error, 3 non-finite loss, 4 another rank died or hung,\n"
      "130/143 interrupted."};
  app.set_help_all_flag("--help-all");
  ude2::cli::ConfigArgs args;
  ude2::cli::add_config_options(app, args);
  bool needs_only = false, skip_needs = false;
  app.add_flag("--needs-only", needs_only, "train what the config's \"needs\" lack, then stop (not the config itself)");
  app.add_flag("--skip-needs", skip_needs,
               "neither check nor train the config's \"needs\": their runs are yours (e.g. trained with --set "
               "overrides, which a need's own config does not know)")
      ->excludes("--needs-only");
  bool no_fallback = false;
  app.add_flag("--no-fallback", no_fallback,
               "on resume, stop with the error when the latest checkpoint is corrupt (default: report it and resume "
               "from the newest valid one)");
  int nproc = 0;
  app.add_option("--nproc", nproc,
                 "data parallel: start N local worker processes (torchrun style) and wait for them (default: the "
                 "config's run.nproc; its needs train first, in this process or with their own run.nproc)")
      ->check(CLI::Range(1, 1024));
  return ude2::cli::run_main(app, argc, argv, [&] {
    auto e = ude2::cli::load_experiment(args);
    if (args.print_config) {
      std::cout << e.resolved.dump(2) << "\n";
      return 0;
    }
    // Everything that can be checked without training, before anything trains (and before the workers start).
    ude2::check_inputs(e.doc);
    if (!skip_needs) ude2::check_needs(e.cfg, args.config);
    const int workers = ude2::cli::local_workers(nproc, e.cfg.run.nproc);
    if (workers > 1 && !needs_only) {
      // The needs first, here, once (each with its own run.nproc), then the workers for this config alone; the
      // config was checked above, and each worker loads it again itself.
      if (!skip_needs) {
        ude2::cli::apply_runtime(e.cfg, args.log_level);
        ude2::build_needs(e.cfg, args.config);
      }
      auto argv_workers = ude2::cli::without_nproc(argc, argv);
      if (!skip_needs) argv_workers.push_back("--skip-needs");
      return ude2::cli::launch_local(workers, argv_workers, e.cfg.run.distributed.timeout_s + 30);
    }
    ude2::cli::apply_runtime(e.cfg, args.log_level);
    if (const auto job = ude2::dist::env_from_environment())
      ude2::dist::init(*job, std::chrono::milliseconds(static_cast<int64_t>(e.cfg.run.distributed.timeout_s * 1000)));
    // What this run needs and lacks (tokenizers, priors, earlier stages) is trained first, in this process.
    const auto trained = skip_needs ? std::vector<std::string>() : ude2::build_needs(e.cfg, args.config);
    if (needs_only) {
      if (!ude2::dist::is_main()) return 0;  // rank 0 reports for the job
      std::cout << "needs of " << args.config << ": " << (trained.empty() ? "all finished" : "trained");
      for (const auto& t : trained) std::cout << " " << t;
      std::cout << "\n";
      return 0;
    }
    if (!trained.empty())
      ude2::runtime::seed_everything(static_cast<uint64_t>(e.cfg.run.seed));  // as if nothing ran before
    auto task = e.plan.build();
    ude2::Trainer trainer(e.cfg, e.resolved, *task);
    trainer.fallback = !no_fallback;
    const auto r = trainer.run();
    std::string val;
    for (const auto& [k, v] : r.last_validation) val += " " + k + "=" + fmt::format("{:.5g}", v);
    const std::string loss = r.steps_this_run > 0 ? fmt::format("loss {:.5g} -> {:.5g}", r.first_loss, r.last_loss)
                                                  : std::string("already finished");
    if (!ude2::dist::is_main()) return 0;  // rank 0 reports for the job
    std::cout << "trained " << r.steps << " steps (" << r.steps_this_run << " this run); " << loss << ";" << val
              << "\ncheckpoint " << r.last_checkpoint << "\n";
    return 0;
  });
}
