// ude2-eval: evaluate checkpoints and print metric tables.
#include <iostream>

#include <torch/torch.h>

#include "cli/common.h"
#include "cli/metric_command.h"
#include "cli/needs.h"
#include "core/checkpoint.h"
#include "core/fs.h"
#include "core/log.h"
#include "core/runtime.h"
#include "eval/compose.h"
#include "eval/rows.h"
#include "eval/tables.h"
#include "evaluators/evaluators.h"
#include "tokenizers/report.h"
#include "train/options.h"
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
                  const ude2::tokenizers::TokenizerEvalRequest& request, const std::string& motion_ae,
                  const std::string& json_out, const std::string& log_level) {
  const std::string dir = ude2::resolve_checkpoint(checkpoint, which);
  auto e = ude2::cli::load_checkpoint_experiment(dir, sets);
  if (e.plan.kind != "vqvae")
    throw ude2::UserError(dir + ": model kind '" + e.plan.kind + "' is not a tokenizer (expected vqvae)");
  ude2::cli::apply_runtime(e.cfg, log_level.empty() ? "warn" : log_level);
  auto req = request;
  if (!motion_ae.empty()) {
    auto prior = std::make_shared<ude2::evaluators::MotionPrior>(ude2::evaluators::MotionPrior::load(motion_ae));
    req.embed = [prior](const std::vector<ude2::MotionClip>& clips) { return prior->embed_motion(clips); };
    req.embedder = motion_ae;
  }
  const auto result = ude2::tokenizers::evaluate_checkpoint(dir, e.doc, req);
  std::cout << result.markdown;
  if (!json_out.empty()) ude2::fs::write_file_atomic(json_out, result.report.dump(2) + "\n");
  return 0;
}

// --config: {"run": {...}, "eval": {...}} (eval/tables.h EvalTableOptions).
struct TableConfig {
  ude2::RunOptions run;
  std::vector<std::string> needs;  // configs trained first when their runs are missing (evaluators, generators)
  ude2::eval::EvalTableOptions eval;
};

template <class V>
void describe(V& v, TableConfig& o) {
  v.section("run", o.run);
  v.field("needs", o.needs);
  v.section("eval", o.eval);
}

// table_<domain>.{md,json,csv} in run.out_dir (the JSON with the resolved config).
void write_table_files(const TableConfig& cfg, const ude2::eval::EvalTable& table) {
  ude2::fs::make_directories(cfg.run.out_dir);
  const std::string base = ude2::fs::join(cfg.run.out_dir, "table_" + cfg.eval.domain);
  ude2::Json j = table.json;
  j["config"] = ude2::config::to_json(cfg);
  ude2::fs::write_file_atomic(base + ".json", j.dump(2) + "\n");
  ude2::fs::write_file_atomic(base + ".csv", table.csv);
  ude2::fs::write_file_atomic(base + ".md", table.markdown);
  std::cout << "\nwritten: " << base << ".{md,json,csv}\n";
}

// --config with a "compose" section: {"run": {...}, "needs": [...], "compose": {...}} (eval/compose.h).
struct ComposeConfig {
  ude2::RunOptions run;
  std::vector<std::string> needs;  // configs trained first when their runs are missing (evaluators, generators)
  ude2::eval::ComposeEvalOptions compose;
};

template <class V>
void describe(V& v, ComposeConfig& o) {
  v.section("run", o.run);
  v.field("needs", o.needs);
  v.section("compose", o.compose);
}

// The compose evaluation: its tables printed and written as table_compose.{md,json,csv} in run.out_dir.
int run_compose(const ude2::config::Document& doc, const std::string& config_path, const std::string& log_level,
                bool skip_needs) {
  auto cfg = ude2::config::parse<ComposeConfig>(doc);
  ude2::eval::check(cfg.compose);
  ude2::log::init(log_level.empty() ? cfg.run.log_level : log_level);
  if (!cfg.needs.empty() && !skip_needs) {
    ude2::ExperimentConfig needing;
    needing.run = cfg.run;
    needing.needs = cfg.needs;
    ude2::build_needs(needing, config_path);
  }
  ude2::runtime::set_threads(cfg.run.threads);
  ude2::runtime::seed_everything(static_cast<uint64_t>(cfg.run.seed));
  const auto result =
      ude2::eval::evaluate_compose(cfg.compose, [](const std::string& line) { ude2::log::info("eval", "{}", line); });
  std::cout << result.markdown;
  ude2::fs::make_directories(cfg.run.out_dir);
  const std::string base = ude2::fs::join(cfg.run.out_dir, "table_compose");
  ude2::Json j = result.json;
  j["config"] = ude2::config::to_json(cfg);
  ude2::fs::write_file_atomic(base + ".json", j.dump(2) + "\n");
  ude2::fs::write_file_atomic(base + ".csv", result.csv);
  ude2::fs::write_file_atomic(base + ".md", result.markdown);
  std::cout << "\nwritten: " << base << ".{md,json,csv}\n";
  return 0;
}

int run_table(const std::string& config_path, const std::vector<std::string>& sets, const std::string& log_level,
              bool skip_needs, int64_t videos) {
  auto doc = ude2::config::load(config_path);
  for (const auto& a : sets) ude2::config::apply_override(doc, a);
  if (doc.json.is_object() && doc.json.contains("compose")) {
    if (videos >= 0) throw ude2::UserError("--videos: the compose evaluation (" + config_path + ") writes no videos");
    return run_compose(doc, config_path, log_level, skip_needs);
  }
  if (videos >= 0) ude2::config::apply_override(doc, "eval.videos=" + std::to_string(videos));
  auto cfg = ude2::config::parse<TableConfig>(doc);
  cfg.eval.videos_dir = ude2::fs::join(cfg.run.out_dir, "videos");
  ude2::eval::check(cfg.eval);
  ude2::log::init(log_level.empty() ? cfg.run.log_level : log_level);
  if (!cfg.needs.empty() && !skip_needs) {
    ude2::ExperimentConfig needing;
    needing.run = cfg.run;
    needing.needs = cfg.needs;
    ude2::build_needs(needing, config_path);
  }
  ude2::runtime::set_threads(cfg.run.threads);
  ude2::runtime::seed_everything(static_cast<uint64_t>(cfg.run.seed));
  const auto table = ude2::eval::evaluate_table(cfg.eval, ude2::eval::row_source,
                                                [](const std::string& line) { ude2::log::info("eval", "{}", line); });
  std::cout << table.markdown;
  write_table_files(cfg, table);
  for (const auto& f : ude2::eval::write_caption_figures(cfg.eval, cfg.run.out_dir))
    std::cout << "figure: " << f << "\n";
  for (const auto& v : table.videos) std::cout << "video: " << v << "\n";
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"ude2-eval: evaluate trained models and print metric tables (Markdown, also written as JSON)."};
  app.require_subcommand(0, 1);
  std::string log_level, table_config;
  std::vector<std::string> table_sets;
  app.add_option("--log-level", log_level, "trace, debug, info, warn, error");
  app.add_option("--config", table_config,
                 "print the paper's table for a domain (configs/eval/text.json, music.json, speech.json), or the "
                 "compose evaluation (configs/eval/compose.json)");
  app.add_option("--set", table_sets, "with --config: override a key of it (eval.repeats=5)");
  bool skip_needs = false;
  int64_t videos = -1;
  app.add_option("--videos", videos,
                 "with --config: side-by-side mp4s of N test items, every row (GT first) with "
                 "the item's audio, into run.out_dir/videos (eval.videos)")
      ->check(CLI::Range(int64_t{0}, int64_t{1000}));
  app.add_flag("--skip-needs", skip_needs, "with --config: neither check nor train its \"needs\" (the runs are yours)");

  auto* validate = app.add_subcommand("validate", "run a checkpoint's own validation on its validation split");
  std::string checkpoint, which = "latest", out;
  std::vector<std::string> sets;
  validate->add_option("--checkpoint", checkpoint, "checkpoint directory, or a run directory")->required();
  validate->add_option("--which", which, "in a run directory: latest or best")
      ->check(CLI::IsMember({"latest", "best"}));
  validate->add_option("--set", sets, "override a key of the checkpoint's config");
  validate->add_option("--out", out, "also write the metrics as JSON to this file");

  auto* tokenizer =
      app.add_subcommand("tokenizer", "reconstruction errors and code activation of a tokenizer (Table 4, Fig. 12)");
  ude2::tokenizers::TokenizerEvalRequest request;
  std::string json_out, motion_ae;
  tokenizer->add_option("--checkpoint", checkpoint, "tokenizer checkpoint directory, or its run directory")->required();
  tokenizer->add_option("--which", which, "in a run directory: latest or best")
      ->check(CLI::IsMember({"latest", "best"}));
  tokenizer->add_option("--split", request.split, "train, val or test (default test)");
  tokenizer->add_option("--window", request.window, "tile length in frames (default: the training window)");
  tokenizer->add_option("--max-clips", request.max_clips, "evaluate at most this many clips");
  tokenizer->add_option("--out", request.out_dir, "write tokenizer_eval.json and activation.png (Fig. 12) here");
  tokenizer->add_option("--json", json_out, "also write the report as JSON to this file");
  tokenizer->add_option("--motion-ae", motion_ae,
                        "a motion AE run or checkpoint: adds the reconstruction FID of the whole clips in its space");
  tokenizer->add_option("--set", sets, "override a key of the checkpoint's config (e.g. data.datasets)");

  ude2::cli::MetricCommandArgs metric_args;
  auto* metric = ude2::cli::add_metric_subcommand(app, metric_args);

  return ude2::cli::run_main(app, argc, argv, [&] {
    if (!table_config.empty()) {
      if (metric->parsed() || tokenizer->parsed() || validate->parsed())
        throw ude2::UserError("--config: prints a table on its own; give it without a subcommand");
      return run_table(table_config, table_sets, log_level, skip_needs, videos);
    }
    if (!metric->parsed() && !tokenizer->parsed() && !validate->parsed())
      throw ude2::UserError("expected --config FILE or a subcommand (validate, tokenizer, metric); see --help");
    if (metric->parsed()) return ude2::cli::run_metric_command(metric_args, std::cout);
    if (tokenizer->parsed()) return run_tokenizer(checkpoint, which, sets, request, motion_ae, json_out, log_level);
    return run_validate(checkpoint, which, sets, out, log_level);
  });
}
