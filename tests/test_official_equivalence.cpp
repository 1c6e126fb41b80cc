// The released UDE-2 model through ude2 equals the official code: the fixtures in tests/data/official were written
// by scripts/official_fixtures.py, which built the official modules (imported from a checkout of
// zixiangzhou916/UDE-2) at small widths with random weights, saved them in the released layout and recorded their
// outputs. Here ude2 imports that folder as a user would and must compute the same: equal codes, and motion
// within 1e-5 of each output's spread. Nothing of the fixtures is written below: the cases come from cases.json.
#include <catch2/catch.hpp>

#include <sstream>

#include <torch/torch.h>

#include "core/config.h"
#include "core/fs.h"
#include "encoders/clip_bpe.h"
#include "evaluators/evaluators.h"
#include "generator/generator.h"
#include "generator/sampling.h"
#include "helpers.h"
#include "io/npy.h"
#include "official/import.h"
#include "tokenizers/tokenizer.h"

using namespace ude2;
using Catch::Matchers::Contains;

namespace {

const std::string kFixtures = std::string(UDE2_SOURCE_DIR) + "/tests/data/official";

const std::map<std::string, std::string> kDomain = {{"t2m", "text"}, {"a2m", "music"}, {"s2m", "speech"}};
const std::map<std::string, std::string> kPart = {{"body", "torso"}, {"left", "left_hand"}, {"right", "right_hand"}};

// `ude2-data import-official` of the fixtures into dir/m, with the stand-in encoders the official loop called.
std::string import_with_encoders(const test::TempDir& dir) {
  const std::string enc = kFixtures + "/encoders/";
  const auto r = test::run_command(
      test::program("ude2-data") + " import-official --from " + kFixtures + "/pretrained_models --config " + kFixtures +
      "/config.yaml --out " + dir.file("m") + " --text-encoder " + enc + "text.pt --music-encoder " + enc +
      "music.pt --speech-encoder " + enc + "speech.pt --music-frame-rate 6.25 --speech-frame-rate 12.5 2>&1");
  INFO(r.output);
  REQUIRE(r.status == 0);
  return dir.file("m");
}

// The fixtures' cases (scripts/official_fixtures.py).
Json fixture_cases() { return config::parse_json(fs::read_file(fs::join(kFixtures, "cases.json")), "cases.json"); }

// Import options of the fixtures' released folder into dir/imported (no encoders).
official::ImportOptions fixture_options(const test::TempDir& dir) {
  official::ImportOptions o;
  o.from = fs::join(kFixtures, "pretrained_models");
  o.config = fs::join(kFixtures, "config.yaml");
  o.out = dir.file("imported");
  return o;
}

torch::Tensor load(const Json& c, const char* key) {
  return io::read_npy(fs::join(kFixtures, c.at(key).get<std::string>()));
}

// The largest difference, and the bound it must stay under: 1e-5 of the reference's spread (max - min), at
// least 1e-5.
void require_close(const torch::Tensor& ours, const torch::Tensor& official, const std::string& what) {
  INFO(what << ": ours " << ours.sizes() << ", official " << official.sizes());
  REQUIRE(ours.sizes() == official.sizes());
  const double diff = (ours.to(torch::kDouble) - official.to(torch::kDouble)).abs().max().item<double>();
  const double spread = (official.max() - official.min()).item<double>();
  const double bound = 1e-5 * std::max(1.0, spread);
  INFO(what << ": largest difference " << diff << ", bound " << bound << " (spread " << spread << ")");
  CHECK(diff <= bound);
  WARN(what << ": largest difference " << diff << " (spread " << spread << ")");
}

}  // namespace

TEST_CASE("the official tokenizers imported by ude2 encode, decode and long-decode as the official code does",
          "[official][tokenizer]") {
  REQUIRE(fs::exists(fs::join(kFixtures, "cases.json")));
  const Json cases = fixture_cases();
  test::TempDir dir("official-equivalence");
  const official::ImportOptions o = fixture_options(dir);
  const auto report = official::import_official(o);
  CHECK(report.files.size() == 7);  // 5 tokenizers, the generator, the motion prior
  auto set = tokenizers::TokenizerSet::load(fs::join(o.out, "tokenizers"));
  int compared = 0;
  for (const auto& c : cases.at("cases")) {
    if (c.at("kind") != "tokenizer") continue;
    const std::string name = c.at("domain").get<std::string>() + "/" + c.at("part").get<std::string>();
    auto& tok = set.at(kPart.at(c.at("part")), kDomain.at(c.at("domain")));
    auto& model = tok.model();
    const bool root = c.at("part") == "body";
    const auto motion = load(c, "motion");
    torch::NoGradGuard no_grad;
    // The body through ude2's own representation (root offsets from the raw translation); the hands are MANO PCA
    // coefficients, the encoder's input as they are.
    const auto input = root ? tok.features(motion).local : motion;
    const auto codes = model->encode(input.unsqueeze(0)).squeeze(0);
    const auto official_codes = load(c, "codes");
    INFO(name << " codes: ours " << codes << " official " << official_codes);
    CHECK(torch::equal(codes, official_codes));
    require_close(tok.decode(official_codes), load(c, "decoded"), name + " decode");
    const auto tokens = load(c, "demo_tokens");
    const auto decoded = c.at("demo_schedule") == "decode_tokens" ? model->decode(tokens.unsqueeze(0)).squeeze(0)
                                                                  : tokenizers::seqvq_decode_long(*model, tokens, root);
    require_close(tokenizers::seqvq_at_origin(decoded, root), load(c, "demo_motion"),
                  name + " demo (" + c.at("demo_schedule").get<std::string>() + ")");
    ++compared;
  }
  CHECK(compared == 5);
}

TEST_CASE("the official generator imported by ude2 encodes conditions and predicts logits as the official code does",
          "[official][generator]") {
  const Json cases = fixture_cases();
  test::TempDir dir("official-generator");
  const official::ImportOptions o = fixture_options(dir);
  const auto report = official::import_official(o);
  auto gen = official::load_imported_generator(fs::join(o.out, "generator"));
  CHECK(gen->options().decoder.architecture == "official_gpt");
  CHECK(gen->options().encoder.architecture == "official");
  int compared = 0;
  torch::NoGradGuard no_grad;
  for (const auto& c : cases.at("cases")) {
    if (c.at("kind") != "generator_logits") continue;
    const std::string task = c.at("domain");
    generator::ConditionInput in;
    in.states = load(c, "features").unsqueeze(0);
    in.mask = load(c, "mask").to(torch::kBool).unsqueeze(0);
    in.domain = kDomain.at(task);
    if (c.contains("speaker")) in.speaker = torch::tensor({c.at("speaker").get<int64_t>()});
    if (c.contains("emotion")) in.emotion = torch::tensor({c.at("emotion").get<int64_t>()});
    const auto encoded = gen->encode(in);
    // The rows the decoder reads: out of training the encoder leaves out the pads that no query may attend.
    const auto read = encoded.mask.squeeze(0).nonzero().view({-1});
    CHECK(read.size(0) < encoded.mask.size(1));  // the official encoder pads to max_length
    require_close(encoded.memory.squeeze(0).index_select(0, read), load(c, "memory").index_select(0, read),
                  task + " condition memory (" + std::to_string(read.size(0)) + " rows read)");
    require_close(encoded.aggregate.squeeze(0), load(c, "aggregate"), task + " aggregation state");
    std::map<std::string, torch::Tensor> ids;
    for (const auto& [p, pc] : c.at("parts").items()) {
      const auto codes = io::read_npy(fs::join(kFixtures, pc.at("codes").get<std::string>()));
      const int64_t k = gen->vocabulary(kPart.at(p), in.domain).codebook_size;
      ids[kPart.at(p)] = torch::cat({torch::full({1}, k, torch::kLong), codes}).unsqueeze(0);  // SOS, codes
    }
    const auto out = gen->forward(in, ids);
    for (const auto& [p, pc] : c.at("parts").items()) {
      const auto official = io::read_npy(fs::join(kFixtures, pc.at("logits").get<std::string>()));  // [T, n_tokens]
      const auto ours = out.logits.at(kPart.at(p)).squeeze(0);                                      // [T, K + 3]
      const int64_t k = ours.size(1) - 3;
      // The official rows: SOS, EOS, PAD, then the codes.
      const auto reordered = torch::cat({official.narrow(1, 3, k), official.narrow(1, 0, 3)}, 1);
      require_close(ours, reordered, task + "/" + p + " teacher-forced logits");
      ++compared;
    }
  }
  CHECK(compared == 5);
}

TEST_CASE("ude2-generate on the official schedule draws the official loop's greedy tokens",
          "[official][generator][cli]") {
  const Json cases = fixture_cases();
  test::TempDir dir("official-greedy");
  import_with_encoders(dir);
  int compared = 0;
  for (const auto& c : cases.at("cases")) {
    if (c.at("kind") != "greedy" && c.at("kind") != "greedy_text") continue;
    const std::string task = c.at("domain");
    const bool text = c.at("kind") == "greedy_text";
    if (text) {  // the fixture's Python BPE and ude2's give the same CLIP ids
      const encoders::ClipTokenizer clip(encoders::default_clip_vocab());
      CHECK(clip.tokenize(c.at("caption").get<std::string>()) == c.at("ids").get<std::vector<int64_t>>());
    }
    const std::string input = text ? "'" + c.at("caption").get<std::string>() + "'"
                                   : fs::join(kFixtures, c.at("audio").get<std::string>());
    std::string command = test::program("ude2-generate") + " --checkpoint " + dir.file("m") + " --" + kDomain.at(task) +
                          " " + input + " --sampling greedy --schedule official --threads 1 --tokens-out " +
                          dir.file(task + ".json") + " --demo-npy " + dir.file(task + ".npy") + " --out " +
                          dir.file(task + ".bvh");
    if (c.contains("speaker"))
      command += " --speaker " + std::to_string(c.at("speaker").get<int64_t>()) + " --emotion " +
                 std::to_string(c.at("emotion").get<int64_t>());
    const auto r = test::run_command(command + " 2>&1");
    INFO(r.output);
    REQUIRE(r.status == 0);
    const Json ours = config::parse_json(fs::read_file(dir.file(task + ".json")), task + ".json");
    for (const auto& [p, file] : c.at("parts").items()) {
      const auto official = io::read_npy(fs::join(kFixtures, file.get<std::string>()));
      const auto mine = torch::tensor(ours.at("samples").at(0).at(kPart.at(p)).get<std::vector<int64_t>>());
      INFO(task << "/" << p << ": " << mine.numel() << " tokens, official " << official.numel());
      CHECK(torch::equal(mine, official));
      WARN(task << "/" << p << ": " << mine.numel() << " greedy tokens, equal: " << torch::equal(mine, official));
      ++compared;
    }
    // demo.py's npy: the same keys, and each part's "pred" as the official demo computed it.
    std::string check = "import numpy as np; d = np.load('" + dir.file(task + ".npy") +
                        "', allow_pickle=True).item(); print(sorted(d), d['caption'], " +
                        (text ? std::string("'no audio'") : std::string("d['audio'].shape")) + ")";
    for (const auto& [p, file] : c.at("demo_pred").items())
      check += "; r = np.load('" + fs::join(kFixtures, file.get<std::string>()) + "'); o = d['pred']['" + p +
               "']; print('" + p + "', o.shape == r.shape, float(abs(o - r).max()), float(r.max() - r.min()))";
    const auto py = test::run_command("/usr/bin/python3 -c \"" + check + "\"");
    INFO(py.output);
    REQUIRE(py.status == 0);
    if (text)
      CHECK_THAT(py.output, Contains("['caption', 'pred'] ['" + c.at("caption").get<std::string>() + "'] no audio"));
    else CHECK_THAT(py.output, Contains("['audio', 'caption', 'pred'] " + task + "_audio (1, 1, "));
    std::istringstream lines(py.output);
    for (std::string line; std::getline(lines, line);) {
      std::istringstream in(line);
      std::string name, same;
      double diff = 0, spread = 0;
      if (!(in >> name >> same >> diff >> spread) || (name != "body" && name != "left" && name != "right")) continue;
      INFO(task << "/" << name << " demo pred: largest difference " << diff << " (spread " << spread << ")");
      CHECK(same == "True");
      CHECK(diff <= 1e-5 * std::max(1.0, spread));
      WARN(task << "/" << name << " demo pred: largest difference " << diff << " (spread " << spread << ")");
      ++compared;
    }
  }
  CHECK(compared == 10);  // 5 token sequences (t2m, a2m, s2m x 3), 5 demo preds
}

TEST_CASE("ude2-generate's teacher-forced logits equal the official decoder's over the first window",
          "[official][generator][cli]") {
  const Json cases = fixture_cases();
  test::TempDir dir("official-teacher-forced");
  import_with_encoders(dir);
  int compared = 0;
  for (const auto& c : cases.at("cases")) {
    if (c.at("kind") != "teacher_forced") continue;
    const std::string task = c.at("domain");
    Json tokens = Json::object();
    for (const auto& [p, ids] : c.at("tokens").items()) tokens[kPart.at(p)] = ids;
    const std::string in = dir.write(task + "_tokens.json", tokens.dump());
    std::string command = test::program("ude2-generate") + " --checkpoint " + dir.file("m") + " --" + kDomain.at(task) +
                          " " + fs::join(kFixtures, c.at("audio").get<std::string>()) + " --tokens-in " + in +
                          " --logits-out " + dir.file(task + "_logits.npz");
    if (c.contains("speaker"))
      command += " --speaker " + std::to_string(c.at("speaker").get<int64_t>()) + " --emotion " +
                 std::to_string(c.at("emotion").get<int64_t>());
    const auto r = test::run_command(command + " 2>&1");
    INFO(r.output);
    REQUIRE(r.status == 0);
    const auto ours = io::read_npz(dir.file(task + "_logits.npz"));
    for (const auto& [p, file] : c.at("logits").items()) {
      const auto official = io::read_npy(fs::join(kFixtures, file.get<std::string>()));  // [T, n_tokens]
      const auto& mine = ours.at(kPart.at(p));                                           // [T, K + 3]
      const int64_t k = mine.size(1) - 3;
      require_close(mine, torch::cat({official.narrow(1, 3, k), official.narrow(1, 0, 3)}, 1),
                    task + "/" + p + " teacher-forced logits through ude2-generate");
      ++compared;
    }
  }
  CHECK(compared == 4);
}

TEST_CASE("semantic-aware sampling with the cosine kernel gives the official step's distribution",
          "[official][sampling]") {
  const Json cases = fixture_cases();
  test::TempDir dir("official-sas");
  const official::ImportOptions o = fixture_options(dir);
  official::import_official(o);
  auto set = tokenizers::TokenizerSet::load(fs::join(o.out, "tokenizers"));
  int compared = 0;
  for (const auto& c : cases.at("cases")) {
    if (c.at("kind") != "sas") continue;
    const auto official_logits = load(c, "logits");  // [K + 3]: SOS, EOS, PAD, then the codes
    const int64_t k = official_logits.size(0) - 3;
    const auto logits = torch::cat({official_logits.narrow(0, 3, k), official_logits.narrow(0, 0, 3)}).unsqueeze(0);
    generator::SamplingOptions s;
    s.kind = "semantic_aware";
    s.sas_kernel = "cosine";
    s.sas_temperature = c.at("temperature").get<double>();
    s.top_k = 0;  // the official SaS draws over all codes
    auto allowed = torch::ones({1, k + 3}, torch::kBool);
    allowed.narrow(1, k, 3).fill_(false);
    const auto codes = set.at("torso", "text").model()->quantizer()->codebook().detach();
    const auto dist = generator::step_distribution(logits, allowed, codes, generator::Vocabulary{k}, s);
    const auto ours = (dist.narrow(1, 0, k) / dist.narrow(1, 0, k).sum()).squeeze(0).to(torch::kFloat);
    require_close(ours, load(c, "weights"), "SaS (cosine, t 2) distribution of one step");
    CHECK(dist.narrow(1, k, 3).sum().item<double>() == 0.0);
    ++compared;
  }
  CHECK(compared == 1);
}

TEST_CASE("the released motion prior imported by ude2 embeds motion as the official encoder does",
          "[official][evaluator]") {
  const Json cases = fixture_cases();
  test::TempDir dir("official-prior");
  const official::ImportOptions o = fixture_options(dir);
  const auto report = official::import_official(o);
  REQUIRE(report.prior == fs::join(o.out, "prior"));
  auto prior = evaluators::MotionPrior::load(report.prior);
  CHECK(prior.evaluator().kind() == "motion_ae");
  int compared = 0;
  for (const auto& c : cases.at("cases")) {
    if (c.at("kind") != "prior") continue;
    const auto features = load(c, "features");  // [B, T, 75]
    const auto mask = load(c, "mask").to(torch::kBool);
    REQUIRE(prior.dim() == load(c, "mu").size(1));
    require_close(prior.embed_features(features, mask), load(c, "mu"), "motion prior mu (two padded sequences)");
    ++compared;
  }
  CHECK(compared == 1);
  // The official body vector of a clip: root translation, then SMPL's 24 axis-angles; on SMPL-X SMPL's two hand
  // joints read as the identity; a skeleton without SMPL's joints is refused in one line.
  MotionClip clip;
  clip.skeleton = smplx55();
  clip.fps = 30;
  torch::manual_seed(3);
  clip.rotations = torch::randn({4, clip.skeleton.num_joints(), 3}) * 0.3;
  clip.root_translation = torch::randn({4, 3});
  const auto body = prior.features(clip);
  REQUIRE(body.sizes() == torch::IntArrayRef({4, 75}));
  CHECK(torch::equal(body.narrow(1, 0, 3), clip.root_translation));
  CHECK(torch::allclose(body.narrow(1, 3, 66), clip.rotations.narrow(1, 0, 22).reshape({4, 66})));
  CHECK(torch::equal(body.narrow(1, 69, 6), torch::zeros({4, 6})));
  CHECK(prior.embed_motion({clip}).size(1) == prior.dim());
  MotionClip other = clip;
  other.skeleton.joints[3] = "chest";
  CHECK_THAT(test::error_of([&] { prior.features(other); }), Contains("has no joint 'spine1'"));
}
