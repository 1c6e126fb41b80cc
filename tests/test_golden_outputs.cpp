// Golden outputs, as CTranslate2's tests/data models and marian's regression tests keep them: a tiny trained
// generator with the tokens it must generate and the logits of its first step, and a tiny Table 1 scored by two
// tiny trained evaluators with the numbers it must print, all under tests/data/golden/. A change that moves
// ude2's numbers fails here, before it moves a table in docs/. To write them anew on purpose (and say why in the
// commit): UDE2_GOLDEN_WRITE=1 build/bin/ude2-tests '[.golden-write]'.
#include <catch2/catch.hpp>

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <map>
#include <string>
#include <vector>

#include <torch/torch.h>

#include "cli/kinds.h"
#include "core/checkpoint.h"
#include "core/config.h"
#include "core/fs.h"
#include "core/runtime.h"
#include "eval/tables.h"
#include "generator/generator.h"
#include "helpers.h"
#include "synth/world.h"
#include "train/task.h"
#include "train/trainer.h"
#include "trainer_fixture.h"

using namespace ude2;
using namespace ude2::generator;
namespace stdfs = std::filesystem;

namespace {

std::string golden(const std::string& name) { return std::string(UDE2_SOURCE_DIR) + "/tests/data/golden/" + name; }

// ---- the generator: speech, torso and both hands on their own streams, d 32

GeneratorOptions tiny_generator() {
  GeneratorOptions o;
  o.transformer.d_model = 32;
  o.transformer.heads = 4;
  o.transformer.ff_dim = 48;
  o.transformer.dropout = 0.0;
  o.encoder.layers = 1;
  o.encoder.max_length = 16;
  o.encoder.num_speakers = 3;
  o.decoder.base_layers = 2;
  o.decoder.head_layers = 1;
  o.decoder.max_tokens = 40;
  o.decoder.part_streams = "own";
  o.heads = {{"torso", "speech", 13, 4}, {"left_hand", "speech", 7, 4}, {"right_hand", "speech", 7, 4}};
  return o;
}

const std::vector<std::string> kParts = {"torso", "left_hand", "right_hand"};

ConditionInput golden_condition() {
  torch::manual_seed(11);
  ConditionInput c;
  c.states = torch::randn({2, 6, 32});
  c.mask = torch::ones({2, 6}, torch::kBool);
  c.mask[1].narrow(0, 4, 2).fill_(false);
  c.domain = "speech";
  c.speaker = torch::tensor({0, 2}, torch::kLong);
  return c;
}

// 80 Adam steps of teacher forcing on fixed sequences (each part's tokens a function of the speaker), from seed 5:
// the losses at the first and the last step.
std::pair<double, double> train_generator(Generator& g) {
  torch::manual_seed(5);
  g = Generator(tiny_generator());
  torch::optim::Adam adam(g->parameters(), torch::optim::AdamOptions(3e-3));
  const auto c = golden_condition();
  std::map<std::string, torch::Tensor> input, target;
  for (size_t p = 0; p < kParts.size(); ++p) {
    const auto v = g->vocabulary(kParts[p], "speech");
    const auto seq = (torch::arange(10).unsqueeze(0) * (static_cast<int64_t>(p) + 1) + c.speaker.unsqueeze(1) * 3) %
                     v.codebook_size;
    input[kParts[p]] = torch::cat({torch::full({2, 1}, v.sos(), torch::kLong), seq}, 1);
    target[kParts[p]] = torch::cat({seq, torch::full({2, 1}, v.eos(), torch::kLong)}, 1);
  }
  double first = 0, last = 0;
  g->train();
  for (int step = 0; step < 80; ++step) {
    adam.zero_grad();
    const auto loss = g->losses(g->forward(c, input), target).total;
    loss.backward();
    adam.step();
    (step == 0 ? first : last) = loss.item<double>();
  }
  g->eval();
  return {first, last};
}

GenerateOptions golden_sampling() {
  GenerateOptions go;
  go.length = 12;
  go.seed = 5;
  go.sampling.kind = "semantic_aware";
  go.sampling.top_k = 0;
  go.sampling.sas_temperature = 2.0;
  return go;
}

Json tokens_json(const GenerateResult& r) {
  Json j;
  for (const auto& p : kParts) {
    const auto ids = r.ids.at(p).contiguous();
    j[p] = std::vector<int64_t>(ids.data_ptr<int64_t>(), ids.data_ptr<int64_t>() + ids.numel());
  }
  return j;
}

// Teacher-forced logits of the first step (every part from SOS), flattened.
std::vector<double> first_logits(Generator& g) {
  torch::NoGradGuard ng;
  std::map<std::string, torch::Tensor> input;
  for (const auto& p : kParts) input[p] = torch::full({2, 1}, g->vocabulary(p, "speech").sos(), torch::kLong);
  std::vector<double> out;
  for (const auto& p : kParts) {
    const auto l = g->forward(golden_condition(), input).logits.at(p).to(torch::kDouble).contiguous();
    out.insert(out.end(), l.data_ptr<double>(), l.data_ptr<double>() + l.numel());
  }
  return out;
}

// ---- the table: a 200-clip text world, a motion AE and a text-motion model of d 32

synth::SynthOptions table_world(const std::string& out) {
  synth::SynthOptions so;
  so.out = out;
  so.domains = {"text"};
  so.text_clips = 320;
  so.seed = 3;
  return so;
}

std::string world_data(const std::string& root) {
  return R"("data": {"datasets": [{"kind": "synth", "root": ")" + root + R"(", "domains": ["text"]}],
            "domains": ["text"], "batch_size": 32})";
}

eval::EvalTable golden_table(const std::string& world, const std::string& ae, const std::string& tm) {
  auto doc = config::from_string(R"({"eval": {"domain": "text", "datasets": [{"kind": "synth", "root": ")" + world +
                                     R"(", "domains": ["text"]}], "evaluators": {"motion_ae": ")" + ae +
                                     R"(", "text_motion": ")" + tm + R"("}, "repeats": 4, "diversity_pairs": 20,
                                     "rows": [{"name": "GT", "source": "ground_truth"},
                                              {"name": "Shuffled", "source": "shuffled"}]}})",
                                 "golden-table");
  config::Reader r(&doc.json, "", &doc.sources);
  eval::EvalTableOptions o;
  r.section("eval", o);
  r.finish();
  return eval::evaluate_table(o, [](const eval::EvalRowOptions&, const std::string&) -> eval::RowSource {
    throw UserError("the golden table has no made rows");
  });
}

const std::vector<std::string> kColumns = {"R-Top1", "R-Top3", "MM-Dist", "FID", "Diversity"};

// The golden numbers' tolerance: 1e-4 relative (and 1e-6 absolute), far above the rounding of another summation
// order, far below any change of a model or a metric.
void check_close(double got, double want, const std::string& what) {
  INFO(what << ": " << got << " against the golden " << want);
  CHECK(std::abs(got - want) <= 1e-6 + 1e-4 * std::abs(want));
}

}  // namespace

TEST_CASE("golden: a tiny trained generator generates its tokens and first-step logits", "[golden][generator]") {
  REQUIRE(fs::exists(golden("generator.json")));
  const Json want = Json::parse(fs::read_file(golden("generator.json")));
  Generator g(tiny_generator());
  load_module(*g, golden("generator.pt"));
  g->eval();
  const auto logits = first_logits(g);
  const auto expected = want.at("first_logits").get<std::vector<double>>();
  REQUIRE(logits.size() == expected.size());
  for (size_t i = 0; i < logits.size(); ++i)
    check_close(logits[i], expected[i], "first-step logit " + std::to_string(i));
  // The same tokens on every decode path of fp32 (the packed path, the modules with the cache, recompute).
  const auto c = golden_condition();
  for (const auto& [name, cache, fast] : std::vector<std::tuple<std::string, bool, bool>>{
           {"packed fp32", true, true}, {"modules fp32", true, false}, {"recompute fp32", false, true}}) {
    auto go = golden_sampling();
    go.use_cache = cache;
    go.fast = fast;
    const auto r = g->generate(c, go);
    INFO(name);
    CHECK(r.path.label() == name);
    CHECK(tokens_json(r) == want.at("tokens"));
  }
  // Training it again from its seed gives its losses.
  Generator again{nullptr};
  const auto [first, last] = train_generator(again);
  check_close(first, want.at("train_loss_first").get<double>(), "loss at step 1");
  check_close(last, want.at("train_loss_last").get<double>(), "loss at step 80");
  CHECK(last < 0.5 * first);  // it learned
}

TEST_CASE("golden: a tiny Table 1 prints its numbers", "[golden][eval_tables]") {
  REQUIRE(fs::exists(golden("table.json")));
  const Json want = Json::parse(fs::read_file(golden("table.json")));
  test::TempDir dir("golden-table");
  synth::write_synth_world(table_world(dir.file("world")));
  const auto t = golden_table(dir.file("world"), golden("table/ae"), golden("table/tm"));
  REQUIRE(t.rows.size() == 2);
  for (const auto& row : t.rows)
    for (const auto& c : kColumns) {
      const auto& w = want.at(row.name).at(c);
      check_close(row.metrics.at(c).mean, w.at("mean").get<double>(), row.name + " " + c + " mean");
      check_close(row.metrics.at(c).ci95, w.at("ci95").get<double>(), row.name + " " + c + " ci95");
    }
  // And what the numbers mean: the ground truth far above chance, shuffled conditions near it.
  CHECK(t.rows[0].metrics.at("R-Top3").mean > 3 * 3.0 / 32);
  CHECK(t.rows[1].metrics.at("R-Top3").mean < 2 * 3.0 / 32);
}

TEST_CASE("golden: write tests/data/golden anew", "[.golden-write]") {
  const char* on = std::getenv("UDE2_GOLDEN_WRITE");
  if (!on || std::string(on) != "1") {
    SUCCEED("not asked: UDE2_GOLDEN_WRITE=1 writes the golden files");  // selected by the file's tag in CTest
    return;
  }
  fs::make_directories(golden("table"));
  Generator g{nullptr};
  const auto [first, last] = train_generator(g);
  save_module(*g, golden("generator.pt"));
  Json j;
  j["first_logits"] = first_logits(g);
  j["tokens"] = tokens_json(g->generate(golden_condition(), golden_sampling()));
  j["train_loss_first"] = first;
  j["train_loss_last"] = last;
  fs::write_file_atomic(golden("generator.json"), j.dump(1) + "\n");

  test::TempDir dir("golden-write");
  const auto so = table_world(dir.file("world"));
  synth::write_synth_world(so);
  const std::string train = R"("train": {"max_steps": 200, "log_every": 100, "keep_last": 1,
                                "optimizer": {"kind": "adamw", "lr": 0.001}})";
  stdfs::remove_all(golden("table/ae"));
  stdfs::remove_all(golden("table/tm"));
  test::train_config(R"({"run": {"name": "golden_ae", "seed": 1, "threads": 1, "log_level": "warn", "out_dir": ")" +
                     golden("table/ae") + R"("}, )" + train +
                     R"(, "model": {"kind": "motion_ae", "d_model": 32, "layers": 1,
               "heads": 2, "ff_dim": 64, "max_frames": 196, "min_frames": 40, "hands": false}, )" +
                     world_data(so.out) + "}");
  test::train_config(R"({"run": {"name": "golden_tm", "seed": 1, "threads": 1, "log_level": "warn", "out_dir": ")" +
                     golden("table/tm") + R"("}, )" + train + R"(, "model": {"kind": "text_motion", "motion_ae": ")" +
                     golden("table/ae") +
                     R"(", "d": 32, "adapter_hidden": 64, "text": {"kind": "builtin", "max_words": 24,
               "transformer": {"d_model": 32, "layers": 1, "heads": 2, "ff_dim": 64}}}, )" +
                     world_data(so.out) + "}");
  // Only the checkpoints are golden: the logs and metrics of the runs are not kept.
  for (const std::string run : {"table/ae", "table/tm"})
    for (const auto& e : stdfs::directory_iterator(golden(run)))
      if (e.path().filename() != "checkpoints") stdfs::remove_all(e.path());
  const auto t = golden_table(so.out, golden("table/ae"), golden("table/tm"));
  Json table;
  for (const auto& row : t.rows)
    for (const auto& c : kColumns)
      table[row.name][c] = {{"mean", row.metrics.at(c).mean}, {"ci95", row.metrics.at(c).ci95}};
  fs::write_file_atomic(golden("table.json"), table.dump(1) + "\n");
  CHECK(last < first);
}
