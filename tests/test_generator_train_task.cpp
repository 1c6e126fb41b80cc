// The "generator" model kind: tiny tokenizers and a tiny unified model on random clips, trained through the
// Trainer; init_from by name, plug-in heads untouched by another domain's steps, load_generator, needs.
#include <catch2/catch.hpp>

#include <algorithm>
#include <cmath>

#include <torch/torch.h>

#include "cli/kinds.h"
#include "cli/needs.h"
#include "core/config.h"
#include "core/fs.h"
#include "core/runtime.h"
#include "generator/train_task.h"
#include "generator/unified.h"
#include "helpers.h"
#include "motion/skeleton.h"
#include "tokenizers/tokenizer.h"
#include "train/trainer.h"

using namespace ude2;
using namespace ude2::generator;
using Catch::Matchers::Contains;

namespace {

tokenizers::VqVaeOptions tiny_vqvae() {
  tokenizers::VqVaeOptions o;
  o.width = 32;
  o.res_blocks = 1;
  o.two_stage = true;
  o.refiner_channels = {16, 32, 64};
  o.quantizer.codebook_size = 64;
  o.quantizer.dim = 16;
  return o;
}

// A torso tokenizer of `domain` fitted on `clips`, saved as a tokenizer directory.
void write_tokenizer(const std::string& dir, const std::string& domain, const std::vector<MotionClip>& clips) {
  const Skeleton s = smplx55();
  tokenizers::Tokenizer tok(PartSpec{"torso", std::vector<std::string>(s.joints.begin(), s.joints.begin() + 22), true,
                                     0},
                            domain, s, 30.0, tiny_vqvae());
  std::vector<torch::Tensor> raw;
  for (const auto& c : clips) raw.push_back(tok.raw_input(c));
  tok.fit_normalizers(raw);
  tok.save(dir);
}

// Random text clips (two captions each) and music windows with a waveform, in train and val splits.
struct World {
  std::shared_ptr<std::vector<Sample>> samples = std::make_shared<std::vector<Sample>>();
  std::string text_tokenizer, music_tokenizer;
};

World make_world(const test::TempDir& dir) {
  World w;
  const Skeleton s = smplx55();
  std::vector<MotionClip> text_clips, music_clips;
  for (int i = 0; i < 20; ++i) {
    Sample x;
    x.name = "t" + std::to_string(i);
    x.split = i < 16 ? "train" : "val";
    x.clip = test::random_clip(s, 32 + 4 * (i % 3), 100 + i);
    x.condition.domain = Domain::text;
    x.condition.captions = {{i % 2 ? "a person walks forward" : "someone jumps up", "", 0, 0},
                            {i % 2 ? "walking forward" : "a jump", "", 0, 0}};
    text_clips.push_back(x.clip);
    w.samples->push_back(x);
  }
  for (int i = 0; i < 8; ++i) {
    Sample x;
    x.name = "m" + std::to_string(i);
    x.split = i < 6 ? "train" : "val";
    x.clip = test::random_clip(s, 64, 300 + i);
    x.condition.domain = Domain::music;
    x.condition.genre = i % 2 ? "pop" : "jazz";
    const auto t = torch::arange(0, 64 * 16000 / 30, torch::kFloat) / 16000.0;
    x.condition.waveform = 0.3 * torch::sin(2 * M_PI * (220.0 + 40 * i) * t);
    music_clips.push_back(x.clip);
    w.samples->push_back(x);
  }
  w.text_tokenizer = dir.file("tok_text");
  w.music_tokenizer = dir.file("tok_music");
  write_tokenizer(w.text_tokenizer, "text", text_clips);
  write_tokenizer(w.music_tokenizer, "music", music_clips);
  return w;
}

// A tiny generator config; `music` adds the torso/music head and its tokenizer.
Json tiny_config(const World& w, const std::string& out_dir, bool music) {
  Json j = Json::parse(R"({
    "run": {"name": "gen", "seed": 5, "threads": 1},
    "train": {"max_steps": 30, "log_every": 5, "optimizer": {"kind": "adamw", "lr": 0.002, "weight_decay": 0.01},
              "best_metric": "val_loss"},
    "model": {"kind": "generator",
      "generator": {"transformer": {"d_model": 32, "heads": 2, "ff_dim": 64, "dropout": 0.0},
                    "encoder": {"layers": 1, "max_length": 80, "domains": ["text", "music"]},
                    "decoder": {"base_layers": 1, "head_layers": 1, "max_tokens": 32},
                    "heads": [{"part": "torso", "domain": "text", "codebook_size": 64, "code_dim": 16}],
                    "semantic": {"weight": 0.0}},
      "encoders": {"text": {"transformer": {"d_model": 32, "layers": 1, "heads": 2, "ff_dim": 64, "dropout": 0.0}},
                   "music": {"transformer": {"d_model": 32, "layers": 1, "heads": 2, "ff_dim": 64, "dropout": 0.0},
                             "front_end": {"n_fft": 512, "features": ["log_mel", "onset"], "n_mels": 16}},
                   "adapter": {"d": 32}}},
    "data": {"datasets": [{"kind": "synth", "root": "unused"}], "domains": [{"domain": "text"}],
             "batch_size": 8, "text_max_frames": 40, "window": 32, "window_stride": 16, "samples": 1,
             "load_workers": 1}
  })");
  j["run"]["out_dir"] = out_dir;
  j["model"]["tokenizers"] = {{"torso/text", w.text_tokenizer}};
  if (music) {
    j["model"]["generator"]["heads"].push_back(
        {{"part", "torso"}, {"domain", "music"}, {"codebook_size", 64}, {"code_dim", 16}});
    j["model"]["tokenizers"]["torso/music"] = w.music_tokenizer;
  }
  return j;
}

struct Run {
  config::Document doc;
  ExperimentConfig cfg;
  Json resolved;
  std::unique_ptr<GeneratorTask> task;
};

Run make_run(const World& w, const Json& j) {
  Run r;
  r.doc = config::from_string(j.dump(), "test-config");
  r.cfg = config::parse<ExperimentConfig>(r.doc);
  const TaskPlan plan = plan_task(r.cfg, r.doc);
  r.resolved = resolved_config(r.cfg, plan);
  config::Reader root(&r.doc.json, "", &r.doc.sources);
  UnifiedOptions m;
  GeneratorDataOptions d;
  root.section("model", m);
  root.section("data", d);
  runtime::seed_everything(static_cast<uint64_t>(r.cfg.run.seed));
  r.task = std::make_unique<GeneratorTask>(m, d, static_cast<uint64_t>(r.cfg.run.seed), r.cfg.run.out_dir, w.samples);
  return r;
}

std::map<std::string, torch::Tensor> snapshot(torch::nn::Module& m, const std::string& prefix) {
  std::map<std::string, torch::Tensor> out;
  for (const auto& p : m.named_parameters(true))
    if (p.key().rfind(prefix, 0) == 0) out[p.key()] = p.value().detach().clone();
  return out;
}

bool same(const std::map<std::string, torch::Tensor>& a, const std::map<std::string, torch::Tensor>& b) {
  if (a.size() != b.size() || a.empty()) return false;
  for (const auto& [k, v] : a)
    if (!b.count(k) || !torch::equal(v, b.at(k))) return false;
  return true;
}

}  // namespace

TEST_CASE("a tiny generator's token loss falls and it writes samples and a self-contained checkpoint",
          "[generator_train]") {
  test::TempDir dir("generator_train_loss");
  const World w = make_world(dir);
  Run r = make_run(w, tiny_config(w, dir.file("run"), false));
  CHECK(r.task->steps_per_epoch() == 2);  // 16 clips / batch 8
  Trainer trainer(r.cfg, r.resolved, *r.task);
  const auto res = trainer.run();
  INFO("first " << res.first_loss << " last " << res.last_loss);
  CHECK(res.first_loss > 3.0);                  // about ln(67) at the start
  CHECK(res.last_loss < 0.8 * res.first_loss);  // it learns the training tokens
  CHECK(res.last_validation.count("val_loss_text"));
  CHECK(res.last_validation.at("val_acc") > 0.0);
  CHECK(std::isfinite(res.last_validation.at("val_loss")));
  // Samples of the last validation: one BVH per domain, listed with its caption.
  CHECK(fs::exists(dir.file("run/samples/step_30/text_0.bvh")));
  CHECK_THAT(fs::read_file(dir.file("run/samples/step_30/index.txt")), Contains("text_0.bvh\tt16\t"));
  // The checkpoint carries its tokenizers and the word vocabulary.
  const std::string ckpt = resolve_checkpoint(dir.file("run"), "latest");
  CHECK(fs::exists(fs::join(ckpt, "tokenizers/tokenizers.json")));
  CHECK(fs::exists(fs::join(ckpt, "assets/text/words.txt")));
}

TEST_CASE("a music head added by config trains without touching the text head; init_from loads by name",
          "[generator_train]") {
  test::TempDir dir("generator_train_plugin");
  const World w = make_world(dir);
  // Stage A: text only.
  Json a = tiny_config(w, dir.file("stage_a"), false);
  a["train"]["max_steps"] = 6;
  a["data"]["samples"] = 0;
  {
    Run r = make_run(w, a);
    Trainer(r.cfg, r.resolved, *r.task).run();
  }
  LoadedGenerator stage_a = load_generator(dir.file("stage_a"));
  const auto text_head = snapshot(*stage_a.model, "generator.decoder.head_torso_text.");
  const auto text_encoder = snapshot(*stage_a.model, "encoder_text.");
  const auto text_modality = snapshot(*stage_a.model, "generator.encoder.modality_text");
  const auto base_a = snapshot(*stage_a.model, "generator.decoder.base");
  REQUIRE(text_head.size() > 4);
  REQUIRE(text_modality.size() == 1);

  // Stage B: the same plus a music head, trained on music only, from stage A.
  Json b = tiny_config(w, dir.file("stage_b"), true);
  b["model"]["init_from"] = dir.file("stage_a");
  b["data"]["domains"] = Json::parse(R"([{"domain": "music", "weight": 1.0}])");
  b["train"]["max_steps"] = 6;
  b["data"]["samples"] = 1;
  Run r = make_run(w, b);
  const auto& report = r.task->init_report();
  CHECK(report.mismatched.empty());
  CHECK(std::count(report.loaded.begin(), report.loaded.end(), "generator.decoder.head_torso_text.output.weight") == 1);
  bool fresh_music_head = false, fresh_music_encoder = false;
  for (const auto& n : report.fresh) {
    fresh_music_head = fresh_music_head || n.rfind("generator.decoder.head_torso_music.", 0) == 0;
    fresh_music_encoder = fresh_music_encoder || n.rfind("encoder_music.", 0) == 0;
    CHECK(n.find("torso_text") == std::string::npos);
  }
  CHECK(fresh_music_head);
  CHECK(fresh_music_encoder);
  CHECK(same(snapshot(*r.task->model(), "generator.decoder.head_torso_text."), text_head));
  const auto music_before = snapshot(*r.task->model(), "generator.decoder.head_torso_music.");
  for (int64_t i = 0; i < r.task->steps_per_epoch(); ++i) CHECK(r.task->batch_domain(i) == "music");

  const auto res = Trainer(r.cfg, r.resolved, *r.task).run();
  CHECK(res.steps == 6);
  CHECK(res.last_validation.count("val_loss_music"));
  CHECK_FALSE(res.last_validation.count("val_loss_text"));
  // Bit-identical: the text head, the text encoder and the text modality embedding; the shared base moved.
  CHECK(same(snapshot(*r.task->model(), "generator.decoder.head_torso_text."), text_head));
  CHECK(same(snapshot(*r.task->model(), "encoder_text."), text_encoder));
  CHECK(same(snapshot(*r.task->model(), "generator.encoder.modality_text"), text_modality));
  CHECK_FALSE(same(snapshot(*r.task->model(), "generator.decoder.head_torso_music."), music_before));
  CHECK_FALSE(same(snapshot(*r.task->model(), "generator.decoder.base"), base_a));
  CHECK(fs::exists(dir.file("stage_b/samples/step_6/music_0.bvh")));
}

TEST_CASE("load_generator round-trips a trained generator and refuses other checkpoints", "[generator_train]") {
  test::TempDir dir("generator_train_load");
  const World w = make_world(dir);
  Json j = tiny_config(w, dir.file("run"), false);
  j["train"]["max_steps"] = 4;
  j["data"]["samples"] = 0;
  Run r = make_run(w, j);
  Trainer(r.cfg, r.resolved, *r.task).run();

  LoadedGenerator g = load_generator(dir.file("run"));
  CHECK(g.step == 4);
  CHECK(g.domains == std::vector<std::string>{"text"});
  CHECK(g.factor == 4);
  CHECK(g.fps == 30.0);
  CHECK(g.tokenizers->keys().size() == 1);
  CHECK_FALSE(g.model->is_training());
  // Same parameters, and the same greedy tokens for the same caption.
  const auto loaded = snapshot(*g.model, "");
  CHECK(same(snapshot(*r.task->model(), ""), loaded));
  Condition c;
  c.domain = Domain::text;
  c.captions = {{"a person walks forward", "", 0, 0}};
  GenerateOptions go;
  go.sampling.kind = "greedy";
  go.max_tokens = 8;
  {
    torch::NoGradGuard no_grad;
    r.task->model()->eval();
    const auto mine = r.task->model()->generator->generate(r.task->model()->encode({&c}, "text", 0), go);
    const auto theirs = g.model->generator->generate(g.model->encode({&c}, "text", 0), go);
    CHECK(torch::equal(mine.ids.at("torso"), theirs.ids.at("torso")));
    // The loaded tokenizer decodes what the generator makes.
    const auto ids = g.model->generator->vocabulary("torso", "text").strip(theirs.ids.at("torso")[0]);
    if (ids.numel() > 0) CHECK(g.tokenizers->decode({{"torso", ids}}, "text").num_frames() == ids.size(0) * 4);
  }  // gradients on again for the regression run below

  // A tokenizer directory is not a generator checkpoint; neither is a run of another kind.
  CHECK_THAT(test::error_of([&] { load_generator(w.text_tokenizer); }), Contains("no checkpoint found"));
  auto reg = Json::parse(R"({"run": {"seed": 1, "threads": 1}, "train": {"max_steps": 2, "log_every": 1},
                             "model": {"kind": "mlp_regression", "hidden": 8, "layers": 1},
                             "data": {"train_size": 32, "val_size": 8, "batch_size": 8}})");
  reg["run"]["out_dir"] = dir.file("regression");
  const auto doc = config::from_string(reg.dump(), "reg");
  const auto cfg = config::parse<ExperimentConfig>(doc);
  const auto plan = plan_task(cfg, doc);
  auto task = plan.build();
  Trainer(cfg, resolved_config(cfg, plan), *task).run();
  CHECK_THAT(test::error_of([&] { load_generator(dir.file("regression")); }),
             Contains("a checkpoint of model kind 'mlp_regression', not a generator"));
}

TEST_CASE("data.input_noise corrupts the training inputs, the same tokens for the same seed and step",
          "[generator_train]") {
  test::TempDir dir("generator_train_noise");
  const World w = make_world(dir);
  // Dropout and the semantic term are off in the tiny config and the caption is the first, so a step's loss is a
  // function of its inputs.
  auto first_losses = [&](double noise) {
    Json j = tiny_config(w, dir.file("run"), false);
    j["data"]["input_noise"] = noise;
    j["model"]["encoders"]["text"]["caption"] = "first";  // no caption draw between the steps
    Run r = make_run(w, j);                               // the same seed: the same initial weights
    r.task->start_epoch(0, 5);
    std::vector<double> out;
    for (int k = 0; k < 2; ++k) out.push_back(r.task->step(0).total.item<double>());  // no optimiser step between
    r.task->start_epoch(1, 5);
    out.push_back(r.task->step(0).total.item<double>());
    return out;
  };
  const auto clean = first_losses(0.0), noisy = first_losses(0.9);
  CHECK(clean[0] == clean[1]);
  CHECK(noisy[0] == noisy[1]);                               // the same step corrupts the same tokens
  CHECK(std::abs(noisy[0] - clean[0]) > 1e-6);               // and it does corrupt them
  CHECK(std::abs(noisy[2] - first_losses(0.9)[2]) < 1e-12);  // a rerun draws the same stream
}

TEST_CASE("generator config errors name the key", "[generator_train]") {
  World w;
  w.text_tokenizer = "tok_text";
  w.music_tokenizer = "tok_music";
  auto plan_error = [&](const Json& j) {
    return test::error_of([&] {
      const auto doc = config::from_string(j.dump(), "test-config");
      plan_task(config::parse<ExperimentConfig>(doc), doc);
    });
  };
  Json j = tiny_config(w, "unused", false);
  j["data"]["domains"] = Json::parse(R"([{"domain": "dance"}])");
  CHECK_THAT(plan_error(j), Contains("data.domains[0].domain: 'dance' has no heads in model.generator.heads "
                                     "(domains with heads: text)"));
  j = tiny_config(w, "unused", true);
  j["data"]["domains"] = Json::parse(R"([{"domain": "music"}])");
  j["model"]["tokenizers"].erase("torso/music");
  CHECK_THAT(plan_error(j),
             Contains("model.tokenizers: no tokenizer for head 'torso/music' (model.generator.heads[1])"));
  j = tiny_config(w, "unused", false);
  j["model"]["tokenizers"]["left_hand/speech"] = "x";
  CHECK_THAT(plan_error(j), Contains("model.tokenizers.left_hand/speech: no head 'left_hand/speech'"));
  j = tiny_config(w, "unused", false);
  j["data"]["domains"] = Json::parse(R"([{"domain": "text", "weight": 0}])");
  CHECK_THAT(plan_error(j), Contains("data.domains[0].weight"));
  // The sample section is checked when the config is planned, not at the first generation.
  j = tiny_config(w, "unused", false);
  j["sample"] = Json::parse(R"({"kind": "semantic_aware", "sas_temprature": 4.0})");
  CHECK_THAT(plan_error(j), Contains("sample.sas_temprature: unknown key") && Contains("sas_temperature"));
  j["sample"] = Json::parse(R"({"top_k": -1})");
  CHECK_THAT(plan_error(j), Contains("sample.top_k"));
  j = tiny_config(w, "unused", false);
  j["data"]["input_noise"] = 1.5;
  CHECK_THAT(plan_error(j), Contains("data.input_noise") && Contains("1.5"));

  // At build: a tokenizer path that does not exist, and a head whose codebook differs from its tokenizer's.
  test::TempDir dir("generator_train_errors");
  const World real = make_world(dir);
  j = tiny_config(real, dir.file("run"), false);
  j["model"]["tokenizers"]["torso/text"] = dir.file("nowhere");
  CHECK_THAT(test::error_of([&] { make_run(real, j); }), Contains("model.tokenizers.torso/text: "));
  j = tiny_config(real, dir.file("run"), false);
  j["model"]["generator"]["heads"][0]["codebook_size"] = 32;
  CHECK_THAT(test::error_of([&] { make_run(real, j); }),
             Contains("model.generator.heads[0].codebook_size: 32, but the tokenizer"));
}

TEST_CASE("needs: a missing needed run is trained first, a finished one is not retrained, a cycle is an error",
          "[generator_train]") {
  test::TempDir dir("generator_train_needs");
  auto reg = [&](const std::string& name, const std::vector<std::string>& needs) {
    Json j = Json::parse(R"({"run": {"seed": 2, "threads": 1}, "train": {"max_steps": 3, "log_every": 1},
                             "model": {"kind": "mlp_regression", "hidden": 8, "layers": 1},
                             "data": {"train_size": 32, "val_size": 8, "batch_size": 8}})");
    j["run"]["out_dir"] = dir.file("runs/" + name);
    j["needs"] = needs;
    return dir.write(name + ".json", j.dump());
  };
  const std::string leaf = reg("leaf", {});
  const std::string top = reg("top", {leaf});
  const auto top_cfg = config::parse<ExperimentConfig>(config::load(top));
  CHECK_FALSE(run_finished(config::parse<ExperimentConfig>(config::load(leaf))));
  CHECK(build_needs(top_cfg, top) == std::vector<std::string>{leaf});
  CHECK(run_finished(config::parse<ExperimentConfig>(config::load(leaf))));
  CHECK(build_needs(top_cfg, top).empty());  // finished: not retrained
  // A longer max_steps makes the same run unfinished: it resumes.
  Json longer = Json::parse(fs::read_file(leaf));
  longer["train"]["max_steps"] = 5;
  dir.write("leaf.json", longer.dump());
  CHECK(build_needs(top_cfg, top) == std::vector<std::string>{leaf});
  CHECK(read_checkpoint_state(resolve_checkpoint(dir.file("runs/leaf"))).step == 5);

  // A needs B needs A, relative to the config's directory.
  reg("cycle_a", {"cycle_b.json"});
  const std::string b = reg("cycle_b", {"cycle_a.json"});
  CHECK_THAT(test::error_of([&] { build_needs(config::parse<ExperimentConfig>(config::load(b)), b); }),
             Contains("needs: cycle: " + b + " -> cycle_a.json -> cycle_b.json"));
  CHECK_THAT(test::error_of([&] {
               build_needs(config::parse<ExperimentConfig>(config::load(reg("lost", {"none.json"}))), "lost.json");
             }),
             Contains("needs: 'none.json': no such config file"));
}
