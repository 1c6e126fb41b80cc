// The field's HumanML3D evaluator (Guo et al. 2022) as ude2 runs it: the released checkpoint's layout imported,
// its embeddings equal to the reference code's (fixtures by scripts/t2m_evaluator_fixtures.py), the caption
// inputs as the evaluation dataset builds them, and bad input refused in one line.
#include <catch2/catch.hpp>

#include <filesystem>

#include <torch/torch.h>

#include "core/config.h"
#include "core/fs.h"
#include "core/sha256.h"
#include "evaluators/t2m_matching.h"
#include "helpers.h"
#include "io/npy.h"
#include "motion/skeleton.h"

using namespace ude2;
using namespace ude2::evaluators;
using Catch::Matchers::Contains;

namespace {

const std::string kFixtures = std::string(UDE2_SOURCE_DIR) + "/tests/data/t2m_evaluator";

torch::Tensor load(const Json& j, const char* key) {
  return io::read_npy(fs::join(kFixtures, j.at(key).get<std::string>()));
}

double largest_difference(const torch::Tensor& a, const torch::Tensor& b) {
  return (a.to(torch::kDouble) - b.to(torch::kDouble)).abs().max().item<double>();
}

std::vector<std::string> split(const std::string& s) {
  std::vector<std::string> out;
  std::string cur;
  for (char c : s) {
    if (c == ' ') {
      out.push_back(cur);
      cur.clear();
    } else {
      cur += c;
    }
  }
  out.push_back(cur);
  return out;
}

}  // namespace

TEST_CASE("the t2m evaluator imported from the released layout embeds motion and text as the reference code",
          "[evaluator][t2m]") {
  const Json cases = config::parse_json(fs::read_file(fs::join(kFixtures, "cases.json")), "cases.json");
  std::vector<std::string> left_out;
  auto model = load_t2m_matching(fs::join(kFixtures, "finest.tar"), &left_out);
  CHECK(left_out == std::vector<std::string>{"opt_motion_encoder", "epoch"});
  CHECK(model->sizes().motion_hidden == cases.at("widths").at("motion_hidden").get<int64_t>());
  CHECK(model->sizes().dim_pose == 263);
  model->set_statistics(io::read_npy(fs::join(kFixtures, "mean.npy")), io::read_npy(fs::join(kFixtures, "std.npy")));
  torch::NoGradGuard no_grad;
  const auto& m = cases.at("motion");
  const auto motion =
      model->embed_motion(load(m, "vectors"), torch::tensor(m.at("lengths").get<std::vector<int64_t>>()));
  const auto expected = load(m, "embeddings");
  REQUIRE(motion.sizes() == expected.sizes());
  const double motion_diff = largest_difference(motion, expected);
  WARN("motion embeddings (64, 40, 16 frames): largest difference " << motion_diff);
  CHECK(motion_diff < 1e-5);

  // Captions: ude2 builds the inputs from the "word/POS" tokens and the GloVe files; they equal the reference's.
  const auto glove = GloveVectors::load(fs::join(kFixtures, "glove"));
  const auto& t = cases.at("text");
  std::vector<torch::Tensor> words, pos;
  std::vector<int64_t> lengths;
  for (const auto& caption : t.at("captions")) {
    const auto in = t2m_text_input(split(caption.get<std::string>()), glove);
    words.push_back(in.words);
    pos.push_back(in.pos);
    lengths.push_back(in.length);
  }
  CHECK(lengths == t.at("lengths").get<std::vector<int64_t>>());  // 6, 13 and 22 (cut to 20 tokens)
  CHECK(largest_difference(torch::stack(words), load(t, "word_vectors")) == 0);
  CHECK(largest_difference(torch::stack(pos), load(t, "pos_one_hots")) == 0);
  const auto text = model->embed_text(torch::stack(words), torch::stack(pos), torch::tensor(lengths));
  const double text_diff = largest_difference(text, load(t, "embeddings"));
  WARN("text embeddings (3 captions): largest difference " << text_diff);
  CHECK(text_diff < 1e-5);
}

TEST_CASE("t2m evaluator inputs: parts of speech, VIP words, unknown words, and bad input in one line",
          "[evaluator][t2m][errors]") {
  CHECK(t2m_pos_tags().size() == 15);
  CHECK(t2m_pos_of("left", "ADJ") == "Loc_VIP");
  CHECK(t2m_pos_of("kick", "VERB") == "Act_VIP");
  CHECK(t2m_pos_of("person", "NOUN") == "NOUN");
  CHECK(t2m_pos_of("and", "CCONJ") == "OTHER");  // a tag outside the evaluator's 15
  const auto glove = GloveVectors::load(fs::join(kFixtures, "glove"));
  const auto in = t2m_text_input({"a/DET", "zzz/NOUN"}, glove);
  CHECK(in.length == 4);
  CHECK(torch::equal(in.words[2], glove.vector("unk")));  // out of the vocabulary: unk, OTHER
  CHECK(in.pos[2][14].item<float>() == 1.0f);
  CHECK_THAT(test::error_of([&] {
               t2m_text_input({"a/DET", "person"}, glove);
             }),
             Contains("caption token 'person': expected word/POS"));

  test::TempDir dir("t2m-bad");
  SECTION("GloVe files that disagree in length") {
    const std::string g = dir.file("glove");
    std::filesystem::copy(fs::join(kFixtures, "glove"), g);
    io::write_npy(fs::join(g, "our_vab_data.npy"), torch::zeros({5, 8}));
    CHECK_THAT(test::error_of([&] { GloveVectors::load(g); }),
               Contains("our_vab_idx.pkl: 'a' -> ") || Contains("past the 5 vectors"));
    io::write_npy(fs::join(g, "our_vab_data.npy"), torch::zeros({40, 8}));
    CHECK_THAT(test::error_of([&] { GloveVectors::load(g); }), Contains("40 vectors, but") && Contains("18 words"));
    std::filesystem::remove(fs::join(g, "our_vab_words.pkl"));
    CHECK_THAT(test::error_of([&] { GloveVectors::load(g); }), Contains("our_vab_words.pkl: no such file"));
  }
  SECTION("a checkpoint with a renamed tensor, or none") {
    const auto r = test::run_command(
        "/usr/bin/python3 -c \"import torch; c = torch.load('" + fs::join(kFixtures, "finest.tar") +
        "'); s = c['text_encoder']; s['gru.weight_ih_l0_renamed'] = s.pop('gru.weight_ih_l0'); torch.save(c, '" +
        dir.file("renamed.tar") + "')\"");
    REQUIRE(r.status == 0);
    CHECK_THAT(test::error_of([&] { load_t2m_matching(dir.file("renamed.tar")); }),
               Contains("renamed.tar: text_encoder.gru.weight_ih_l0_renamed: no such tensor in the t2m evaluator"));
    CHECK_THAT(test::error_of([&] { load_t2m_matching(dir.file("none.tar")); }), Contains("none.tar: no such file"));
  }
  auto model = load_t2m_matching(fs::join(kFixtures, "finest.tar"));
  CHECK_THAT(test::error_of([&] {
               model->embed_motion(torch::zeros({1, 8, 262}), torch::tensor({8}));
             }),
             Contains("expected [B, T, 263]"));
  CHECK_THAT(test::error_of([&] {
               model->embed_motion(torch::zeros({1, 8, 263}), torch::tensor({3}));
             }),
             Contains("fewer than 4 frames"));
}

TEST_CASE("import-t2m-evaluator writes an evaluator directory that scores clips and captions", "[evaluator][t2m]") {
  if (!ude2::test::have_input(!test::shared_data().empty(), "../shared/data")) return;
  test::TempDir dir("t2m-import");
  T2mImportOptions o;
  o.checkpoint = fs::join(kFixtures, "finest.tar");
  o.glove = fs::join(kFixtures, "glove");
  o.mean = fs::join(kFixtures, "mean.npy");
  o.std = fs::join(kFixtures, "std.npy");
  o.target = test::shared_data() + "/humanml3d/new_joints/012314.npy";
  o.out = dir.file("t2m");
  CHECK_THAT(import_t2m_evaluator(o), Contains("wrote " + o.out) && Contains("18 GloVe words"));
  const Json j = config::parse_json(fs::read_file(fs::join(o.out, "evaluator.json")), "evaluator.json");
  CHECK(j.at("files").at("checkpoint").at("sha256").get<std::string>() == sha256_file(o.checkpoint));
  CHECK_THAT(test::error_of([&] { import_t2m_evaluator(o); }), Contains(": exists"));
  auto e = T2mEvaluator::load(o.out);
  CHECK_THAT(e.describe(), Contains("finest.tar sha256 " + sha256_file(o.checkpoint)));
  // A clip of SMPL's skeleton and a tagged caption land in the 12-D space of the fixture's evaluator.
  MotionClip clip;
  clip.skeleton = smpl24();
  clip.fps = 20;
  torch::manual_seed(2);
  clip.rotations = torch::randn({30, 24, 3}) * 0.2;
  clip.root_translation = torch::zeros({30, 3});
  clip.root_translation.select(1, 1).fill_(0.9);
  const auto m = e.embed_clips({clip, clip});
  REQUIRE(m.sizes() == torch::IntArrayRef({2, 12}));
  CHECK(torch::allclose(m[0], m[1]));
  const auto many = e.embed_clips(std::vector<MotionClip>(130, clip));  // three batches of at most 64
  REQUIRE(many.sizes() == torch::IntArrayRef({130, 12}));
  CHECK(torch::allclose(many, m[0].expand({130, 12}), 1e-5, 1e-6));
  Condition c;
  c.captions.push_back({"a person walks", "a/DET person/NOUN walks/VERB", 0, 0});
  CHECK(e.embed_captions({&c}).sizes() == torch::IntArrayRef({1, 12}));
  Condition untagged;
  untagged.captions.push_back({"a person walks", "", 0, 0});
  CHECK_THAT(test::error_of([&] { e.embed_captions({&untagged}); }),
             Contains("caption 'a person walks' has no word/POS tokens"));
  MotionClip short_clip = clip;
  short_clip.rotations = clip.rotations.narrow(0, 0, 3).clone();
  short_clip.root_translation = clip.root_translation.narrow(0, 0, 3).clone();
  CHECK_THAT(test::error_of([&] { e.embed_clips({short_clip}); }), Contains("shorter than 4 vectors at 20 fps"));
  o.out = dir.file("t2m2");
  o.target = fs::join(kFixtures, "mean.npy");
  CHECK_THAT(test::error_of([&] { import_t2m_evaluator(o); }),
             Contains("--target " + o.target + ": shape [263], expected [T, 22, 3] (a HumanML3D new_joints file)"));
  CHECK_FALSE(fs::exists(o.out));
}
