// Evaluator models: motion features, the motion VAE, the alignment and clustering losses, the loading API.
#include <cmath>

#include <catch2/catch.hpp>

#include <fstream>
#include <torch/torch.h>

#include "core/checkpoint.h"
#include "core/error.h"
#include "core/fs.h"
#include "evaluators/evaluator_models.h"
#include "evaluators/evaluators.h"
#include "evaluators/motion_features.h"
#include "helpers.h"
#include "metrics/metrics.h"
#include "motion/rotations.h"
#include "motion/skeleton.h"

using namespace ude2;
using namespace ude2::evaluators;
using namespace ude2::metrics;
using ude2::test::error_of;

namespace {

// SMPL body in its rest pose with the root at height 0.9, moving +z at `speed` m/s (30 fps).
MotionClip walking_clip(int64_t frames, double speed) {
  MotionClip c;
  c.skeleton = smpl24();
  c.fps = 30.0;
  c.rotations = torch::zeros({frames, 24, 3});
  c.root_translation = torch::zeros({frames, 3});
  for (int64_t t = 0; t < frames; ++t) {
    c.root_translation[t][1] = 0.9;
    c.root_translation[t][2] = speed * t / 30.0;
  }
  return c;
}

torch::Tensor yaw_matrix(double yaw) {
  const double cy = std::cos(yaw), sy = std::sin(yaw);
  return torch::tensor({cy, 0.0, sy, 0.0, 1.0, 0.0, -sy, 0.0, cy}, torch::kDouble).reshape({3, 3});
}

// The same clip turned by `yaw` about y (about the origin): root rotation premultiplied, trajectory rotated.
MotionClip turned(const MotionClip& c, double yaw) {
  MotionClip out = c;
  const auto r = yaw_matrix(yaw);
  out.root_translation = torch::matmul(c.root_translation.to(torch::kDouble), r.t()).to(torch::kFloat);
  auto rot = c.rotations.clone();
  const auto root = axis_angle_to_matrix(c.rotations.select(1, 0).to(torch::kDouble));
  rot.select(1, 0).copy_(matrix_to_axis_angle(torch::matmul(r.unsqueeze(0), root)).to(torch::kFloat));
  out.rotations = rot;
  return out;
}

ude2::evaluators::MotionAeOptions tiny_ae() {
  ude2::evaluators::MotionAeOptions o;
  o.d_model = 32;
  o.layers = 1;
  o.heads = 4;
  o.ff_dim = 64;
  o.dropout = 0.0;
  o.max_frames = 24;
  o.min_frames = 8;
  return o;
}

encoders::AudioEncoderOptions tiny_speech() {
  auto o = encoders::default_speech_options();
  o.transformer.d_model = 32;
  o.transformer.layers = 1;
  o.transformer.heads = 4;
  o.transformer.ff_dim = 64;
  o.transformer.dropout = 0.0;
  return o;
}

// Save `m` as a checkpoint of a run directory with evaluator.json (+ extra files); returns the run dir.
void save_run(const std::string& run, torch::nn::Module& m, const ude2::evaluators::EvaluatorMeta& meta,
              const std::function<void(const std::string&)>& extra = {}) {
  CheckpointStore store(run);
  CheckpointState s;
  s.step = 10;
  s.kind = meta.kind;
  store.save(s, Json::object(), [&](const std::string& dir) {
    save_module(m, fs::join(dir, "model.pt"));
    write_evaluator_meta(dir, meta);
    if (extra) extra(dir);
  });
}

}  // namespace

TEST_CASE("motion features: a root at 1 m/s gives that planar velocity, height and rest offsets", "[evaluators]") {
  const auto clip = walking_clip(6, 1.0);
  const auto f = motion_features(clip, false);
  REQUIRE(f.size(0) == 6);
  REQUIRE(f.size(1) == 6 * 24 + 1);
  REQUIRE(motion_feature_dim(clip.skeleton, false) == 145);
  for (int64_t t = 0; t < 6; ++t) {
    CHECK(f[t][0].item<float>() == Approx(0.0).margin(1e-5));   // no yaw velocity
    CHECK(f[t][1].item<float>() == Approx(0.0).margin(1e-5));   // no sideways velocity
    CHECK(f[t][2].item<float>() == Approx(1.0).epsilon(1e-4));  // 1 m/s forward
    CHECK(f[t][3].item<float>() == Approx(0.9).epsilon(1e-5));  // root height
    // left_hip relative to the pelvis is its rest offset (REFERENCE.md section 2).
    CHECK(f[t][4].item<float>() == Approx(0.05858135).epsilon(1e-4));
    CHECK(f[t][5].item<float>() == Approx(-0.08228004).epsilon(1e-4));
    CHECK(f[t][6].item<float>() == Approx(-0.01766408).epsilon(1e-4));
    // every joint moves with the root: velocity (0, 0, 1) for all 24 joints
    const auto vel = f[t].narrow(0, 4 + 3 * 23, 3 * 24).reshape({24, 3});
    CHECK(torch::allclose(vel.select(1, 2), torch::ones({24}), 1e-4, 1e-4));
    CHECK(vel.select(1, 0).abs().max().item<float>() < 1e-4);
  }
}

TEST_CASE("motion features: a pure yaw rotation leaves the local features unchanged", "[evaluators]") {
  auto clip = test::random_clip(smpl24(), 20, 7, 30.0, 0.3, 0.02);
  const auto a = motion_features(clip, false);
  for (double yaw : {0.7, -2.5, 3.0}) {
    const auto b = motion_features(turned(clip, yaw), false);
    CHECK(torch::allclose(a, b, 1e-4, 1e-4));
  }
  // A root turning at a constant 0.05 rad/frame: yaw velocity 0.05 * 30 rad/s.
  auto spin = walking_clip(10, 0.0);
  for (int64_t t = 0; t < 10; ++t) spin.rotations[t][0][1] = 0.05 * t;
  const auto s = motion_features(spin, false);
  for (int64_t t = 0; t < 10; ++t) CHECK(s[t][0].item<float>() == Approx(1.5).epsilon(1e-3));
}

TEST_CASE("motion features: hands need a skeleton with hand parts; smplx55 has them", "[evaluators]") {
  CHECK(error_of([] { motion_features(walking_clip(3, 1.0), true); }) ==
        "motion features with hands: skeleton 'smpl24' has no left_hand/right_hand parts (set hands to false for it)");
  const auto c = test::random_clip(smplx55(), 5, 3);
  CHECK(motion_features(c, true).size(1) == 6 * (22 + 30) + 1);
  CHECK(motion_features(c, false).size(1) == 6 * 22 + 1);
}

TEST_CASE("InfoNCE on a hand-made 2x2 case, in both directions", "[evaluators]") {
  const auto a = torch::tensor({1.0f, 0.0f, 0.0f, 1.0f}).reshape({2, 2});
  const auto b = torch::tensor({0.6f, 0.8f, 0.0f, 1.0f}).reshape({2, 2});
  const double tau = 0.5;
  // logits a_i . b_j / tau = [[1.2, 0], [1.6, 2]]
  const double r0 = -1.2 + std::log(std::exp(1.2) + 1.0), r1 = -2.0 + std::log(std::exp(1.6) + std::exp(2.0));
  const double c0 = -1.2 + std::log(std::exp(1.2) + std::exp(1.6)), c1 = -2.0 + std::log(1.0 + std::exp(2.0));
  const double expected = 0.5 * ((r0 + r1) / 2 + (c0 + c1) / 2);
  CHECK(info_nce(a, b, tau).item<double>() == Approx(expected).epsilon(1e-5));
  // Inputs are L2-normalised inside: scaling rows changes nothing.
  CHECK(info_nce(a * 3.0, b * 0.5, tau).item<double>() == Approx(expected).epsilon(1e-5));
}

TEST_CASE("InfoNCE: false negatives by caption similarity are masked out", "[evaluators]") {
  const auto sim = word_similarity({"a man walks", "A man walks.", "a man runs", "jump"});
  CHECK(sim[0][1].item<double>() == Approx(1.0));
  CHECK(sim[0][2].item<double>() == Approx(2.0 / 3.0));
  CHECK(sim[0][3].item<double>() == Approx(0.0));
  const auto exclude = sim.narrow(0, 0, 3).narrow(1, 0, 3) >= 0.85;
  CHECK(exclude[0][1].item<bool>());
  CHECK_FALSE(exclude[0][2].item<bool>());
  // Rows 0 and 1 are the same pair twice: unmasked, each is a negative of the other.
  const auto z = torch::tensor({1.0f, 0.0f, 1.0f, 0.0f, 0.0f, 1.0f}).reshape({3, 2});
  const double e = std::exp(1.0);
  const double unmasked = (2 * (-1.0 + std::log(2 * e + 1.0)) + (-1.0 + std::log(e + 2.0))) / 3.0;
  const double masked = (2 * (-1.0 + std::log(e + 1.0)) + (-1.0 + std::log(e + 2.0))) / 3.0;
  CHECK(info_nce(z, z, 1.0).item<double>() == Approx(unmasked).epsilon(1e-5));
  CHECK(info_nce(z, z, 1.0, exclude).item<double>() == Approx(masked).epsilon(1e-5));
}

TEST_CASE("clustering loss and cross-entropy over centres, hand-computed", "[evaluators]") {
  const auto z = torch::zeros({1, 2});
  const auto centres = torch::tensor({1.0f, 0.0f, 0.0f, 2.0f}).reshape({2, 2});
  const auto y = torch::tensor({int64_t{0}});
  // distances 1 (own) and 2 (other): pull 1^2; push max(0, margin - 2)^2
  auto l = cluster_losses(z, centres, y, 1.5);
  CHECK(l.clustering.item<double>() == Approx(1.0));
  l = cluster_losses(z, centres, y, 3.0);
  CHECK(l.clustering.item<double>() == Approx(2.0));
  // logits -d = [-1, -2]: CE = log(1 + e^-1)
  CHECK(l.cross_entropy.item<double>() == Approx(std::log(1.0 + std::exp(-1.0))).epsilon(1e-5));
  CHECK(l.logits[0][1].item<double>() == Approx(-2.0));
}

TEST_CASE("motion VAE: the masked reconstruction + KL loss falls on a tiny set", "[evaluators]") {
  torch::manual_seed(1);
  const int64_t f = 12;
  auto o = tiny_ae();
  MotionVae vae(f, o);
  // 8 sequences: sines of different phases per feature, some padded.
  auto t = torch::arange(20, torch::kFloat).reshape({1, 20, 1});
  auto phase = torch::linspace(0, 3, 8).reshape({8, 1, 1});
  auto x = torch::sin(t * 0.3 + phase + torch::arange(f, torch::kFloat).reshape({1, 1, f}) * 0.5);
  auto mask = torch::ones({8, 20}, torch::kBool);
  mask.narrow(0, 0, 3).narrow(1, 14, 6).fill_(false);
  x = x * mask.unsqueeze(-1).to(torch::kFloat);
  torch::optim::Adam opt(vae->parameters(), torch::optim::AdamOptions(2e-3));
  double first = 0, last = 0;
  for (int step = 0; step < 150; ++step) {
    auto out = vae->forward(x, mask);
    auto loss = masked_mse(out.reconstruction, x, mask) + 1e-4 * kl_divergence(out.mu, out.logvar);
    opt.zero_grad();
    loss.backward();
    opt.step();
    if (step == 0) first = loss.item<double>();
    last = loss.item<double>();
  }
  INFO("first " << first << " last " << last);
  CHECK(last < 0.3 * first);
  // Padding does not change an embedding: the same sequence with extra padded frames has the same mu.
  vae->eval();
  torch::NoGradGuard ng;
  auto m1 = vae->encoder(x.narrow(0, 0, 1).narrow(1, 0, 14), mask.narrow(0, 0, 1).narrow(1, 0, 14)).mu;
  auto m2 = vae->encoder(x.narrow(0, 0, 1), mask.narrow(0, 0, 1)).mu;
  CHECK(torch::allclose(m1, m2, 1e-4, 1e-5));
}

// This case collapsed about 1 run in 5 before ops::gelu: LibTorch 1.13's gelu backward returned garbage for the
// audio convolutions' transposed gradients (src/core/ops.h). Since the fix it passed 8 runs of 8.
TEST_CASE("a tiny speaker_id model beats chance on separable data", "[evaluators]") {
  torch::manual_seed(2);
  const int64_t f = 10, classes = 3;
  MotionVae vae(f, tiny_ae());
  auto speech = encoders::make_audio_encoder(Domain::speech, tiny_speech(), "model.audio");
  Json model = {{"kind", "speaker_id"}, {"d", 16}, {"adapter_hidden", 32}};
  AlignNet net = make_align_net("speaker_id", vae, speech, model, classes);
  for (auto& p : vae->parameters()) p.requires_grad_(false);  // the motion encoder is frozen, as in the paper
  std::vector<torch::Tensor> params;
  for (auto& p : net->parameters())
    if (p.requires_grad()) params.push_back(p);
  torch::optim::Adam opt(params, torch::optim::AdamOptions(2e-3));
  // Class k: motion features centred at a class pattern; speech a tone at 200 * 4^k Hz.
  auto patterns = torch::randn({classes, f}) * 2.0;
  auto make = [&](int64_t n, std::vector<Condition>& conds, torch::Tensor& x, torch::Tensor& y) {
    y = torch::randint(classes, {n}, torch::kLong);
    x = patterns.index_select(0, y).unsqueeze(1).expand({n, 16, f}) + torch::randn({n, 16, f}) * 0.5;
    conds.assign(static_cast<size_t>(n), Condition());
    auto time = torch::arange(8000, torch::kFloat) / 16000.0;
    for (int64_t i = 0; i < n; ++i) {
      conds[static_cast<size_t>(i)].domain = Domain::speech;
      const double hz = 200.0 * std::pow(4.0, static_cast<double>(y[i].item<int64_t>()));
      conds[static_cast<size_t>(i)].waveform = torch::sin(time * (2 * M_PI * hz)) * 0.5 + torch::randn({8000}) * 0.05;
    }
  };
  const auto mask = torch::ones({24, 16}, torch::kBool);
  for (int step = 0; step < 200; ++step) {
    std::vector<Condition> conds;
    torch::Tensor x, y;
    make(24, conds, x, y);
    std::vector<const Condition*> ptrs;
    for (const auto& c : conds) ptrs.push_back(&c);
    auto lm = cluster_losses(net->embed_motion(x, mask), net->centres, y, 1.0);
    auto la = cluster_losses(net->embed_condition(ptrs), net->centres, y, 1.0);
    auto loss = lm.clustering + la.clustering + lm.cross_entropy + la.cross_entropy;
    opt.zero_grad();
    loss.backward();
    opt.step();
  }
  net->eval();
  torch::NoGradGuard ng;
  std::vector<Condition> conds;
  torch::Tensor x, y;
  make(24, conds, x, y);
  std::vector<const Condition*> ptrs;
  for (const auto& c : conds) ptrs.push_back(&c);
  const double motion_acc = nearest_centre_accuracy(net->embed_motion(x, mask), net->centres, y);
  const double speech_acc = nearest_centre_accuracy(net->embed_condition(ptrs), net->centres, y);
  INFO("motion acc " << motion_acc << " speech acc " << speech_acc << " (chance 1/3)");
  CHECK(motion_acc > 0.8);
  CHECK(speech_acc > 0.8);
  CHECK(i2i(net->embed_motion(x, mask), y, net->centres) < 0.7);
}

TEST_CASE("Evaluator::load round trip: same embeddings; windows for long clips; errors", "[evaluators]") {
  test::TempDir tmp("eval_models_load");
  torch::manual_seed(3);
  auto o = tiny_ae();
  o.hands = false;
  const int64_t f = motion_feature_dim(smpl24(), false);
  MotionVae vae(f, o);
  vae->set_statistics(torch::randn({f}) * 0.1, torch::rand({f}) + 0.5);
  EvaluatorMeta meta;
  meta.kind = "motion_ae";
  meta.feature_dim = f;
  meta.ae = o;
  save_run(tmp.file("ae"), *vae, meta);

  const auto ev = Evaluator::load(tmp.file("ae"));
  CHECK(ev->kind() == "motion_ae");
  CHECK(ev->dim() == 32);
  CHECK(ev->max_frames() == 24);
  std::vector<MotionClip> clips = {test::random_clip(smpl24(), 20, 1), test::random_clip(smpl24(), 13, 2)};
  const auto e = ev->embed_motion(clips);
  REQUIRE(e.sizes() == std::vector<int64_t>({2, 32}));
  vae->eval();
  {
    torch::NoGradGuard ng;
    const auto raw = motion_features(clips[0], false).unsqueeze(0);
    const auto direct = vae->encoder(vae->normalize(raw), torch::ones({1, 20}, torch::kBool)).mu;
    CHECK(torch::allclose(e[0], direct[0], 1e-4, 1e-5));
  }
  // embed_features on padded raw features gives the same as embed_motion.
  auto feats = torch::zeros({2, 20, f});
  auto mask = torch::zeros({2, 20}, torch::kBool);
  feats[0].copy_(motion_features(clips[0], false));
  feats[1].narrow(0, 0, 13).copy_(motion_features(clips[1], false));
  mask[0].fill_(true);
  mask[1].narrow(0, 0, 13).fill_(true);
  CHECK(torch::allclose(ev->embed_features(feats, mask), e, 1e-4, 1e-5));
  // A clip of 50 frames (max 24) is the mean over 3 consecutive windows of 17, 17 and 16 frames.
  const auto long_clip = test::random_clip(smpl24(), 50, 4);
  const auto whole = ev->embed_motion({long_clip});
  const auto w = ev->embed_motion({slice(long_clip, 0, 17), slice(long_clip, 17, 34), slice(long_clip, 34, 50)});
  // (window features are computed on the whole clip, so the last frame's velocity of a slice differs a little)
  const auto raw = motion_features(long_clip, false);
  auto wf = torch::zeros({3, 17, f});
  auto wm = torch::zeros({3, 17}, torch::kBool);
  for (int k = 0; k < 3; ++k) {
    const int64_t b = 17 * k, l = std::min<int64_t>(17, 50 - b);
    wf[k].narrow(0, 0, l).copy_(raw.narrow(0, b, l));
    wm[k].narrow(0, 0, l).fill_(true);
  }
  CHECK(torch::allclose(whole[0], ev->embed_features(wf, wm).mean(0), 1e-4, 1e-5));
  CHECK(w.size(0) == 3);

  CHECK(error_of([&] { ev->embed_condition({}); }).find("a motion_ae evaluator has no condition encoder") !=
        std::string::npos);
  CHECK(error_of([&] { ev->centres(); }).find("has no cluster centres") != std::string::npos);
  CHECK(error_of([&] {
          ev->embed_motion({test::random_clip(smplx55(), 5, 1)});
        }).find("values per frame; the evaluator") != std::string::npos);
  Condition c;
  CHECK(ev->class_of(c) == -1);

  // A checkpoint that is not an evaluator's.
  {
    CheckpointStore store(tmp.file("other"));
    CheckpointState s;
    s.step = 1;
    store.save(s, Json::object(), [&](const std::string& dir) { save_module(*vae, fs::join(dir, "model.pt")); });
  }
  CHECK(error_of([&] { Evaluator::load(tmp.file("other")); }).find("not an evaluator checkpoint (no evaluator.json") !=
        std::string::npos);
  CHECK(error_of([&] { Evaluator::load(tmp.file("missing")); }) ==
        tmp.file("missing") + ": no such evaluator checkpoint or run directory");
  // MotionPrior is the same embedding.
  auto prior = MotionPrior::load(tmp.file("ae"));
  CHECK(torch::allclose(prior.embed_motion(clips), e));
}

TEST_CASE("a corrupt best evaluator stops the table naming the file; latest only when asked, and said",
          "[evaluators][errors]") {
  // On 61b5dd4 a best checkpoint that failed its SHA-256 check was replaced by latest without a word.
  test::TempDir tmp("eval_models_fallback");
  auto o = tiny_ae();
  o.hands = false;
  const int64_t f = motion_feature_dim(smpl24(), false);
  MotionVae vae(f, o);
  EvaluatorMeta meta;
  meta.kind = "motion_ae";
  meta.feature_dim = f;
  meta.ae = o;
  CheckpointStore store(tmp.file("ae"));
  for (const int64_t step : {10, 20}) {
    CheckpointState s;
    s.step = step;
    s.kind = meta.kind;
    s.best_metric = "val_recon";
    s.best_value = 0.5;
    s.best_step = 10;
    store.save(s, Json::object(), [&](const std::string& dir) {
      save_module(*vae, fs::join(dir, "model.pt"));
      write_evaluator_meta(dir, meta);
    });
  }
  const std::string best = tmp.file("ae/checkpoints/step-00000010");
  CHECK(Evaluator::load(tmp.file("ae"))->checkpoint() == best);
  CHECK(Evaluator::load(tmp.file("ae"))->source() == best);
  {
    std::fstream model(best + "/model.pt", std::ios::in | std::ios::out | std::ios::binary);
    model.seekg(40);
    const char c = static_cast<char>(model.get() ^ 0xff);
    model.seekp(40);
    model.put(c);
  }
  const std::string err = error_of([&] { Evaluator::load(tmp.file("ae")); });
  CHECK_THAT(err, Catch::Matchers::Contains(best + "/model.pt: SHA-256") &&
                      Catch::Matchers::Contains("set eval.evaluators.fallback=latest"));
  CHECK_THAT(error_of([&] { MotionPrior::load(tmp.file("ae")); }), Catch::Matchers::Contains(best + "/model.pt"));
  CHECK_THAT(error_of([&] { Evaluator::load(best); }), Catch::Matchers::Contains(best + "/model.pt: SHA-256"));
  const auto fell = Evaluator::load(tmp.file("ae"), /*fallback=*/true);
  CHECK(fell->checkpoint() == tmp.file("ae/checkpoints/step-00000020"));
  CHECK_THAT(fell->source(), Catch::Matchers::StartsWith(tmp.file("ae/checkpoints/step-00000020") +
                                                         " (FALLBACK to latest: best checkpoint failed: " + best));
}

TEST_CASE("Evaluator::load of a speaker_id checkpoint: centres, classes, condition embeddings", "[evaluators]") {
  test::TempDir tmp("eval_models_speaker");
  torch::manual_seed(4);
  auto o = tiny_ae();
  const int64_t f = motion_feature_dim(smplx55(), true);
  MotionVae vae(f, o);
  auto speech = encoders::make_audio_encoder(Domain::speech, tiny_speech(), "model.audio");
  auto cfg = cluster_options(Json{{"kind", "speaker_id"}, {"d", 16}, {"adapter_hidden", 0}}, "test");
  cfg.audio = tiny_speech();
  const Json model = config::to_json(cfg);
  AlignNet net = make_align_net("speaker_id", vae, speech, model, 2);
  EvaluatorMeta meta;
  meta.kind = "speaker_id";
  meta.feature_dim = f;
  meta.ae = o;
  meta.model = model;
  meta.classes = {"3", "7"};
  save_run(tmp.file("sid"), *net, meta);

  const auto ev = Evaluator::load(tmp.file("sid"));
  CHECK(ev->kind() == "speaker_id");
  CHECK(ev->dim() == 16);
  CHECK(ev->classes() == std::vector<std::string>({"3", "7"}));
  CHECK(torch::allclose(ev->centres(), net->centres.detach()));
  Condition c;
  c.domain = Domain::speech;
  c.speaker = 7;
  CHECK(ev->class_of(c) == 1);
  c.speaker = 5;
  CHECK(ev->class_of(c) == -1);
  c.waveform = torch::randn({8000}) * 0.1;
  const auto a = ev->embed_condition({&c});
  net->eval();
  torch::NoGradGuard ng;
  CHECK(torch::allclose(a[0], net->embed_condition({&c})[0], 1e-4, 1e-5));
  const auto m = ev->embed_motion({test::random_clip(smplx55(), 10, 5)});
  CHECK(m.sizes() == std::vector<int64_t>({1, 16}));
}
