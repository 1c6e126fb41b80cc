// ude2-eval: evaluate checkpoints and print metric tables.
#include <cctype>
#include <iostream>

#include <torch/torch.h>

#include "cli/common.h"
#include "core/checkpoint.h"
#include "core/fs.h"
#include "core/log.h"
#include "core/runtime.h"
#include "eval/evaluators.h"
#include "eval/figures.h"
#include "eval/metrics_cli.h"
#include "eval/tables.h"
#include "generator/synthesis.h"
#include "generator/unified.h"
#include "tokenizers/report.h"
#include "tokenizers/tokenizer.h"
#include "train/needs.h"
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
    auto prior = std::make_shared<ude2::eval::MotionPrior>(ude2::eval::MotionPrior::load(motion_ae));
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

// A tokenizer set for a tokenizer row: a set or tokenizer directory, a tokenizer run directory, or a generator
// checkpoint (its tokenizers/ folder).
ude2::tokenizers::TokenizerSet load_tokenizers(const std::string& path) {
  std::string dir = path;
  if (!ude2::fs::exists(ude2::fs::join(dir, "tokenizer.json")) && !ude2::fs::exists(ude2::fs::join(dir, "tokenizers.json"))) {
    if (ude2::fs::is_directory(ude2::fs::join(dir, "tokenizers"))) {
      dir = ude2::fs::join(dir, "tokenizers");
    } else {
      dir = ude2::resolve_checkpoint(path, "best");
      if (ude2::fs::is_directory(ude2::fs::join(dir, "tokenizers"))) dir = ude2::fs::join(dir, "tokenizers");
    }
  }
  return ude2::tokenizers::TokenizerSet::load(dir);
}

// Reconstructions of the reference clips through a tokenizer set (encode, decode to the same length, anchored at
// the clip's first root position and heading).
ude2::eval::MotionSource tokenizer_source(const std::string& path, const std::string& domain) {
  auto set = std::make_shared<ude2::tokenizers::TokenizerSet>(load_tokenizers(path));
  return [set, domain](const std::vector<const ude2::Condition*>&, const std::vector<const ude2::MotionClip*>& ref,
                       uint64_t) {
    std::vector<ude2::MotionClip> out;
    for (const auto* c : ref) {
      if (!c) throw ude2::UserError("eval: a tokenizer row needs ground-truth clips to reconstruct");
      const auto ids = set->encode(*c, domain);
      out.push_back(set->decode(ids, domain, c->num_frames(), set->anchor(*c, domain)));
    }
    return out;
  };
}

// Samples of a trained generator, one per condition: the checkpoint's "sample" section with the row's overrides;
// music and speech as long as their reference clip, text until the generator's EOS (caption 0, the caption the
// text-motion model embeds).
ude2::eval::MotionSource generator_source(const ude2::eval::EvalRowOptions& row, const std::string& domain) {
  auto loaded = std::make_shared<ude2::generator::LoadedGenerator>(ude2::generator::load_generator(row.path));
  const std::string where = "eval.rows[" + row.name + "].sample";
  auto base = ude2::generator::synthesis_options_from(loaded->config.value("sample", ude2::Json::object()),
                                                      loaded->checkpoint + "/config.json: sample");
  const auto options = ude2::generator::synthesis_options_from(row.sample, where, base);
  auto model = std::make_shared<ude2::generator::SynthesisModel>();
  model->generator = loaded->model->generator;
  model->tokenizers = loaded->tokenizers.get();
  model->encode = [loaded](const ude2::Condition& c, const std::string& d) {
    return loaded->model->encode({&c}, d, 0);
  };
  model->fps = loaded->fps;
  model->frames_per_token = loaded->factor;
  return [loaded, model, options, domain](const std::vector<const ude2::Condition*>& conditions,
                                          const std::vector<const ude2::MotionClip*>& reference, uint64_t seed) {
    std::vector<ude2::MotionClip> out;
    for (size_t i = 0; i < conditions.size(); ++i) {
      auto o = options;
      o.num_samples = 1;
      o.seed = static_cast<int64_t>((seed * 1000003ull + i) & 0x7fffffffffffull);
      o.seconds = 0.0;
      if (domain != "text" && reference[i]) {
        const auto& w = conditions[i]->waveform;
        o.seconds = reference[i]->duration();
        if (w.defined()) o.seconds = std::min(o.seconds, static_cast<double>(w.size(0)) / 16000.0);
      }
      out.push_back(std::move(ude2::generator::synthesize(*model, *conditions[i], domain, o).clips.at(0)));
    }
    return out;
  };
}

// Cosine similarity [N, N] of the rows of x [N, D].
torch::Tensor cosine_matrix(const torch::Tensor& x) {
  const auto n = torch::nn::functional::normalize(x.to(torch::kFloat), torch::nn::functional::NormalizeFuncOptions().dim(1));
  return torch::matmul(n, n.t());
}

// Fig. 11: how the text-motion model and each generator row's condition encoder (e_c, the embedding the
// semantic loss shapes) see a set of captions. Returns the files written.
std::vector<std::string> write_caption_figures(const TableConfig& cfg, const std::string& dir) {
  std::vector<std::string> written;
  const auto& captions = cfg.eval.figure_captions;
  if (cfg.eval.domain != "text" || captions.size() < 2) return written;
  torch::NoGradGuard no_grad;
  std::vector<ude2::Condition> conditions(captions.size());
  std::vector<const ude2::Condition*> ptrs;
  for (size_t i = 0; i < captions.size(); ++i) {
    conditions[i].domain = ude2::Domain::text;
    conditions[i].captions = {ude2::Caption{captions[i], "", 0, 0}};
    ptrs.push_back(&conditions[i]);
  }
  auto tm = ude2::eval::Evaluator::load(cfg.eval.evaluators.text_motion);
  const std::string a = ude2::fs::join(dir, "fig11_text_motion.png");
  ude2::eval::write_similarity_matrix(cosine_matrix(tm->embed_condition(ptrs)), captions, a,
                                      "Caption similarity: text-motion alignment model");
  written.push_back(a);
  for (const auto& row : cfg.eval.rows) {
    if (row.source != "generator") continue;
    auto g = ude2::generator::load_generator(row.path);
    g.model->eval();
    const auto input = g.model->encode(ptrs, "text", 0);
    const auto e_c = g.model->generator->condition_embedding(g.model->generator->encoder->forward(input));
    std::string slug;
    for (char c : row.name) slug += std::isalnum(static_cast<unsigned char>(c)) ? static_cast<char>(std::tolower(c)) : '_';
    const std::string p = ude2::fs::join(dir, "fig11_" + slug + ".png");
    ude2::eval::write_similarity_matrix(cosine_matrix(e_c), captions, p, "Caption similarity: e_c of " + row.name);
    written.push_back(p);
  }
  return written;
}

int run_table(const std::string& config_path, const std::vector<std::string>& sets, const std::string& log_level,
              bool skip_needs) {
  auto doc = ude2::config::load(config_path);
  for (const auto& a : sets) ude2::config::apply_override(doc, a);
  const auto cfg = ude2::config::parse<TableConfig>(doc);
  ude2::eval::validate(cfg.eval);
  ude2::log::init(log_level.empty() ? cfg.run.log_level : log_level);
  if (!cfg.needs.empty() && !skip_needs) {
    ude2::ExperimentConfig needing;
    needing.run = cfg.run;
    needing.needs = cfg.needs;
    ude2::build_needs(needing, config_path);
  }
  ude2::runtime::set_threads(cfg.run.threads);
  ude2::runtime::seed_everything(static_cast<uint64_t>(cfg.run.seed));
  ude2::eval::SourceFactory factory = [](const ude2::eval::EvalRowOptions& row, const std::string& domain) {
    if (row.source == "tokenizer") return tokenizer_source(row.path, domain);
    return generator_source(row, domain);
  };
  const auto table = ude2::eval::evaluate_table(cfg.eval, factory, [](const std::string& line) {
    ude2::log::info("eval", "{}", line);
  });
  std::cout << table.markdown;
  ude2::fs::make_directories(cfg.run.out_dir);
  const std::string base = ude2::fs::join(cfg.run.out_dir, "table_" + cfg.eval.domain);
  ude2::Json j = table.json;
  j["config"] = ude2::config::to_json(cfg);
  ude2::fs::write_file_atomic(base + ".json", j.dump(2) + "\n");
  ude2::fs::write_file_atomic(base + ".csv", table.csv);
  ude2::fs::write_file_atomic(base + ".md", table.markdown);
  std::cout << "\nwritten: " << base << ".{md,json,csv}\n";
  for (const auto& f : write_caption_figures(cfg, cfg.run.out_dir)) std::cout << "figure: " << f << "\n";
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
                 "print the paper's table for a domain (configs/eval/text.json, music.json, speech.json)");
  app.add_option("--set", table_sets, "with --config: override a key of it (eval.repeats=5)");
  bool skip_needs = false;
  app.add_flag("--skip-needs", skip_needs, "with --config: neither check nor train its \"needs\" (the runs are yours)");

  auto* validate = app.add_subcommand("validate", "run a checkpoint's own validation on its validation split");
  std::string checkpoint, which = "latest", out;
  std::vector<std::string> sets;
  validate->add_option("--checkpoint", checkpoint, "checkpoint directory, or a run directory")->required();
  validate->add_option("--which", which, "in a run directory: latest or best")->check(CLI::IsMember({"latest", "best"}));
  validate->add_option("--set", sets, "override a key of the checkpoint's config");
  validate->add_option("--out", out, "also write the metrics as JSON to this file");

  auto* tokenizer = app.add_subcommand("tokenizer", "reconstruction errors and code activation of a tokenizer (Table 4, Fig. 12)");
  ude2::tokenizers::TokenizerEvalRequest request;
  std::string json_out, motion_ae;
  tokenizer->add_option("--checkpoint", checkpoint, "tokenizer checkpoint directory, or its run directory")->required();
  tokenizer->add_option("--which", which, "in a run directory: latest or best")->check(CLI::IsMember({"latest", "best"}));
  tokenizer->add_option("--split", request.split, "train, val or test (default test)");
  tokenizer->add_option("--window", request.window, "tile length in frames (default: the training window)");
  tokenizer->add_option("--max-clips", request.max_clips, "evaluate at most this many clips");
  tokenizer->add_option("--out", request.out_dir, "write tokenizer_eval.json and activation.png (Fig. 12) here");
  tokenizer->add_option("--json", json_out, "also write the report as JSON to this file");
  tokenizer->add_option("--motion-ae", motion_ae,
                        "a motion AE run or checkpoint: adds the reconstruction FID of the whole clips in its space");
  tokenizer->add_option("--set", sets, "override a key of the checkpoint's config (e.g. data.datasets)");

  ude2::eval::MetricCommandArgs metric_args;
  auto* metric = ude2::eval::add_metric_subcommand(app, metric_args);

  return ude2::cli::run_main(app, argc, argv, [&] {
    if (!table_config.empty()) {
      if (metric->parsed() || tokenizer->parsed() || validate->parsed())
        throw ude2::UserError("--config: prints a table on its own; give it without a subcommand");
      return run_table(table_config, table_sets, log_level, skip_needs);
    }
    if (!metric->parsed() && !tokenizer->parsed() && !validate->parsed())
      throw ude2::UserError("expected --config FILE or a subcommand (validate, tokenizer, metric); see --help");
    if (metric->parsed()) return ude2::eval::run_metric_command(metric_args, std::cout);
    if (tokenizer->parsed()) return run_tokenizer(checkpoint, which, sets, request, motion_ae, json_out, log_level);
    return run_validate(checkpoint, which, sets, out, log_level);
  });
}
