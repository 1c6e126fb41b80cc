#include <catch2/catch.hpp>

#include <filesystem>

#include <torch/torch.h>

#include "core/config.h"
#include "core/fs.h"
#include "helpers.h"
#include "io/bvh.h"
#include "motion/rotations.h"
#include "motion/skeleton.h"
#include "tokenizers/evaluate.h"
#include "tokenizers/quantizer.h"
#include "tokenizers/tokenizer.h"
#include "tokenizers/vqvae.h"

using namespace ude2;
using namespace ude2::tokenizers;
using Catch::Matchers::Contains;
using test::random_clip;

namespace {
QuantizerOptions small_quantizer(int64_t k, int64_t d) {
  QuantizerOptions q;
  q.codebook_size = k;
  q.dim = d;
  q.usage_window = 4;
  return q;
}

// Mark the codebook as initialised so the first training batch does not overwrite it.
void set_codebook(Quantizer& q, const torch::Tensor& codes) {
  torch::NoGradGuard no_grad;
  q->codebook().copy_(codes);
  for (auto& b : q->named_buffers())
    if (b.key() == "initialised") b.value().fill_(1);
}

VqVaeOptions tiny_vqvae(int64_t input_dim, bool two_stage) {
  VqVaeOptions o;
  o.input_dim = input_dim;
  o.width = 32;
  o.res_blocks = 1;
  o.two_stage = two_stage;
  o.refiner_channels = {16, 32, 64};
  o.quantizer = small_quantizer(64, 16);
  return o;
}
}  // namespace

TEST_CASE("nearest code by one matmul equals the brute-force search", "[quantizer]") {
  torch::manual_seed(3);
  Quantizer q(small_quantizer(37, 8));
  set_codebook(q, torch::randn({37, 8}));
  const auto z = torch::randn({200, 8});
  const auto ids = q->nearest(z);
  const auto book = q->codebook();
  for (int64_t i = 0; i < z.size(0); ++i) {
    int64_t best = -1;
    double best_d = 1e30;
    for (int64_t k = 0; k < 37; ++k) {
      const double d = (z[i] - book[k]).pow(2).sum().item<double>();
      if (d < best_d) {
        best_d = d;
        best = k;
      }
    }
    REQUIRE(ids[i].item<int64_t>() == best);
  }
  // The forward returns the chosen codes themselves.
  const auto out = q->forward(z.t().unsqueeze(0));
  CHECK(torch::allclose(out.quantized.squeeze(0).t(), book.index_select(0, ids)));
}

TEST_CASE("codebook start: the first training batch (data) or U(-1/K, 1/K) kept (uniform, the official code)",
          "[quantizer]") {
  for (const std::string init : {"data", "uniform"}) {
    INFO("init " << init);
    torch::manual_seed(4);
    auto o = small_quantizer(16, 3);
    o.init = init;
    Quantizer q(o);
    const auto before = q->codebook().detach().clone();
    CHECK(before.abs().max().item<double>() <= 1.0 / 16);  // both start uniform in +-1/K
    const auto z = torch::randn({2, 3, 40}) * 5 + 10;      // encoder outputs far from the uniform start
    q->train();
    q->forward(z);
    const auto after = q->codebook().detach();
    // Every code now lies within noise of some encoder output (data), or the start is untouched (uniform).
    const auto rows = z.permute({0, 2, 1}).reshape({-1, 3});
    const auto nearest_row = std::get<0>(torch::cdist(after, rows).min(1));
    if (init == "data") {
      CHECK(nearest_row.max().item<double>() < 1.0);
      CHECK_FALSE(torch::equal(after, before));
    } else {
      CHECK(torch::equal(after, before));
      CHECK(nearest_row.min().item<double>() > 5.0);
    }
  }
  const auto bad = config::from_string(R"({"init": "kmeans"})", "quantizer.json");
  CHECK_THAT(test::error_of([&] { config::parse<QuantizerOptions>(bad); }), Contains("init") && Contains("kmeans"));
}

TEST_CASE("the paper's refiner outputs the global poses; ours adds its output to the sub-optimal ones", "[vqvae]") {
  torch::manual_seed(8);
  for (const bool residual : {true, false}) {
    INFO("refiner_residual " << residual);
    auto o = tiny_vqvae(9, true);
    o.refiner_residual = residual;
    VqVae model(o);
    model->eval();
    torch::NoGradGuard no_grad;
    const auto out = model->forward(torch::randn({2, 16, 9}));
    // The residual refiner starts as the identity on the sub-optimal global poses; the paper's does not.
    if (residual) CHECK(torch::allclose(out.output, out.subglobal));
    else CHECK_FALSE(torch::allclose(out.output, out.subglobal, 1e-3, 1e-3));
  }
}

TEST_CASE("loss.trajectory adds its weight times the L1 of the root-translation channels; 0 adds nothing", "[vqvae]") {
  torch::manual_seed(9);
  auto o = tiny_vqvae(9, true);
  VqVae model(o);
  model->eval();
  torch::NoGradGuard no_grad;
  const auto x_local = torch::randn({2, 16, 9}), x_global = torch::randn({2, 16, 9});
  auto mask = torch::ones({2, 16}, torch::kBool);
  mask[1].slice(0, 10).fill_(false);
  const auto out = model->forward(x_local, mask);
  const auto off = model->losses(out, x_local, x_global, mask);
  CHECK(off.trajectory.item<double>() == 0);
  // By hand: the mean |output - target| over the 3 translation channels of the 16 + 10 real frames.
  const auto m = mask.to(torch::kFloat).unsqueeze(-1);
  const double by_hand = ((out.output.narrow(-1, 0, 3) - x_global.narrow(-1, 0, 3)).abs() * m).sum().item<double>() /
                         (26.0 * 3);
  VqVaeOptions weighted = o;
  weighted.loss.trajectory = 2.5;
  VqVae with(weighted);
  for (size_t i = 0; i < model->parameters().size(); ++i) with->parameters()[i].copy_(model->parameters()[i]);
  for (size_t i = 0; i < model->buffers().size(); ++i) with->buffers()[i].copy_(model->buffers()[i]);
  with->eval();
  const auto out2 = with->forward(x_local, mask);
  const auto on = with->losses(out2, x_local, x_global, mask);
  CHECK(on.trajectory.item<double>() == Approx(by_hand).epsilon(1e-5));
  CHECK((on.total - off.total).item<double>() == Approx(2.5 * by_hand).epsilon(1e-4));
  const auto bad = config::from_string(R"({"trajectory": -1})", "loss.json");
  CHECK_THAT(test::error_of([&] { config::parse<LossWeights>(bad); }), Contains("trajectory"));
}

TEST_CASE("straight-through gradients pass the quantizer unchanged and reach the encoder", "[quantizer]") {
  torch::manual_seed(4);
  Quantizer q(small_quantizer(16, 4));
  set_codebook(q, torch::randn({16, 4}));
  auto z = torch::randn({2, 4, 5}, torch::requires_grad());
  const auto g = torch::randn({2, 4, 5});
  (q->forward(z).quantized * g).sum().backward();
  CHECK(torch::allclose(z.grad(), g));

  VqVae model(tiny_vqvae(12, false));
  const auto x = torch::randn({3, 16, 12});
  const auto out = model->forward(x);
  model->losses(out, x, x).total.backward();
  for (const auto& p : model->named_parameters()) {
    if (p.key().rfind("encoder.0.weight", 0) == 0) {
      REQUIRE(p.value().grad().defined());
      CHECK(p.value().grad().abs().sum().item<double>() > 0);
    }
  }
}

TEST_CASE("re-initialisation moves exactly the dead codes, next to well-used ones", "[quantizer]") {
  torch::manual_seed(5);
  auto opts = small_quantizer(8, 3);
  opts.reinit.tau = 0.05;
  opts.reinit.sigma = 1e-3;
  const auto book = torch::arange(24, torch::kFloat).view({8, 3}) * 10.0;
  for (const std::string pairing : {"paper", "official"}) {
    opts.reinit.pairing = pairing;
    Quantizer q(opts);
    q->train();
    set_codebook(q, book);
    // Use code 0 six times, code 1 three times, code 2 once: codes 3..7 are dead (rate 0 < tau).
    auto z = torch::stack({book[0], book[0], book[0], book[0], book[0], book[0], book[1], book[1], book[1], book[2]});
    q->forward(z.t().unsqueeze(0));
    std::mt19937_64 rng(1);
    auto moved = q->reinitialize(rng);
    std::sort(moved.begin(), moved.end());
    REQUIRE(moved == std::vector<int64_t>{3, 4, 5, 6, 7});
    const auto after = q->codebook().detach();
    for (int64_t k = 0; k < 3; ++k) CHECK(torch::equal(after[k], book[k]));
    // Least used first: by id among the ties, 7, 6, 5, 4, 3 (reversed stable order).
    const std::vector<int64_t> least = {7, 6, 5, 4, 3};
    for (size_t i = 0; i < least.size(); ++i) {
      // paper: sources cycle over the alive codes 0, 1, 2; official: the i-th most used (0, 1, 2, 3, 4 in order).
      const int64_t src = pairing == "paper" ? static_cast<int64_t>(i % 3) : static_cast<int64_t>(i);
      const auto diff = (after[least[i]] - book[src]).abs().max().item<double>();
      INFO(pairing << " code " << least[i] << " from " << src);
      CHECK(diff > 0);
      CHECK(diff < (pairing == "paper" ? 6e-3 : 1.001e-3));
    }
  }
}

TEST_CASE("the EMA codebook update matches a hand computation", "[quantizer]") {
  auto opts = small_quantizer(2, 1);
  opts.ema = true;
  opts.ema_decay = 0.5;
  opts.ema_epsilon = 1e-5;
  Quantizer q(opts);
  q->train();
  {
    torch::NoGradGuard no_grad;
    for (auto& b : q->named_buffers()) {
      if (b.key() == "codebook") b.value().copy_(torch::tensor({{0.0f}, {10.0f}}));
      if (b.key() == "ema_sum") b.value().copy_(torch::tensor({{0.0f}, {10.0f}}));
      if (b.key() == "ema_size") b.value().fill_(1.0);
      if (b.key() == "initialised") b.value().fill_(1);
    }
  }
  // z = 1, 2 (nearest 0) and 9 (nearest 10).
  q->forward(torch::tensor({1.0f, 2.0f, 9.0f}).view({1, 1, 3}));
  // size = 0.5 * 1 + 0.5 * [2, 1] = [1.5, 1.0]; sum = 0.5 * [0, 10] + 0.5 * [3, 9] = [1.5, 9.5];
  // n = 2.5; smoothed size = (size + eps) / (n + 2 eps) * n; code = sum / smoothed size.
  const double eps = 1e-5, n = 2.5;
  const double s0 = (1.5 + eps) / (n + 2 * eps) * n, s1 = (1.0 + eps) / (n + 2 * eps) * n;
  const auto book = q->codebook();
  CHECK(book[0][0].item<double>() == Approx(1.5 / s0).epsilon(1e-6));
  CHECK(book[1][0].item<double>() == Approx(9.5 / s1).epsilon(1e-6));
}

TEST_CASE("windows of any length decode to their own length", "[vqvae]") {
  torch::manual_seed(6);
  for (const bool two_stage : {false, true}) {
    VqVae model(tiny_vqvae(9, two_stage));
    model->eval();
    torch::NoGradGuard no_grad;
    for (const int64_t t : {1, 3, 5, 63, 64, 65, 130}) {
      const auto x = torch::randn({2, t, 9});
      const auto out = model->forward(x);
      INFO("two_stage " << two_stage << " T " << t);
      CHECK(out.output.size(1) == t);
      CHECK(out.ids.size(1) == (t + 3) / 4);
      const auto ids = model->encode(x);
      CHECK(torch::equal(ids, out.ids));
      CHECK(model->decode(ids, t).size(1) == t);
      CHECK(torch::allclose(model->decode(ids, t), out.output, 1e-5, 1e-5));
    }
    const auto ids = model->encode(torch::randn({1, 8, 9}));
    CHECK_THAT(test::error_of([&] { model->decode(ids, 3); }), Contains("2 tokens decode to 5..8 frames, not 3"));
  }
}

TEST_CASE("the reverse R sums decoded offsets into window-relative translation", "[vqvae]") {
  // With identity statistics, R's root is the cumulative sum of the local root and the rotations pass through.
  Skeleton s = smpl24();
  const auto clip = random_clip(s, 12, 7);
  Tokenizer tok(PartSpec{"torso", s.joints, true, 0}, "text", s, 30.0, tiny_vqvae(75, true));
  tok.fit_normalizers({tok.raw_input(clip)});
  const auto f = tok.features(clip);
  const auto raw = tok.raw_input(clip);
  // Offsets restart at the window: the local root of frame 0 is 0, the global root of frame 0 is 0.
  const auto off = tok.local_normalizer().denormalize(f.local);
  CHECK(off[0].narrow(0, 0, 3).abs().max().item<double>() < 1e-5);
  // Canonical facing turns the window about +y: the summed offsets are the relative translation turned, so
  // heights and horizontal lengths agree.
  const auto summed = off.narrow(1, 0, 3).cumsum(0), relative = raw.narrow(1, 0, 3) - raw[0].narrow(0, 0, 3);
  CHECK(torch::allclose(summed.select(1, 1), relative.select(1, 1), 1e-4, 1e-4));
  CHECK(torch::allclose(summed.norm(2, 1), relative.norm(2, 1), 1e-4, 1e-4));
  // raw_output re-anchors the decoded global representation at the first frame, heading included.
  REQUIRE(f.anchor.numel() == 4);
  CHECK(torch::allclose(tok.raw_output(f.global, f.anchor), raw, 1e-4, 1e-4));
  // Without canonical facing (the paper's world-frame windows) the sum is the relative translation itself.
  auto world = tiny_vqvae(75, true);
  world.canonical_facing = false;
  Tokenizer plain(PartSpec{"torso", s.joints, true, 0}, "text", s, 30.0, world);
  plain.fit_normalizers({plain.raw_input(clip)});
  const auto fw = plain.features(clip);
  CHECK(torch::allclose(plain.local_normalizer().denormalize(fw.local).narrow(1, 0, 3).cumsum(0), relative, 1e-4,
                        1e-4));
  CHECK(fw.anchor[3].item<double>() == 0.0);
  CHECK(torch::allclose(plain.raw_output(fw.global, fw.anchor), raw, 1e-4, 1e-4));
}

TEST_CASE("canonical facing: a clip turned about +y gives the same features and tokens", "[vqvae]") {
  Skeleton s = smpl24();
  const auto clip = random_clip(s, 16, 11);
  Tokenizer tok(PartSpec{"torso", s.joints, true, 0}, "text", s, 30.0, tiny_vqvae(75, true));
  tok.fit_normalizers({tok.raw_input(clip)});
  // The same motion facing 1.2 rad further left: translation and root orientation turned about +y.
  const double a = 1.2;
  const auto r =
      torch::tensor({std::cos(a), 0.0, std::sin(a), 0.0, 1.0, 0.0, -std::sin(a), 0.0, std::cos(a)}, torch::kDouble)
          .view({3, 3});
  MotionClip turned = clip;
  turned.root_translation =
      torch::matmul(clip.root_translation.to(torch::kDouble), r.t()).to(clip.root_translation.dtype());
  turned.rotations = clip.rotations.clone();
  turned.rotations.select(1, 0).copy_(
      matrix_to_axis_angle(torch::matmul(r, axis_angle_to_matrix(clip.rotations.select(1, 0).to(torch::kDouble))))
          .to(clip.rotations.dtype()));
  const auto f = tok.features(clip), g = tok.features(turned);
  CHECK(torch::allclose(f.global, g.global, 1e-4, 1e-4));
  CHECK(torch::allclose(f.local, g.local, 1e-4, 1e-4));
  CHECK(torch::equal(tok.encode(clip), tok.encode(turned)));
  double dyaw = g.anchor[3].item<double>() - f.anchor[3].item<double>();
  dyaw = std::remainder(dyaw, 2 * M_PI);
  CHECK(dyaw == Approx(a).margin(1e-4));
  // Decoding onto the turned clip's anchor gives the turned clip back.
  CHECK(torch::allclose(tok.raw_output(g.global, g.anchor), tok.raw_input(turned), 1e-4, 1e-4));
  CHECK_THAT(test::error_of([&] { tok.raw_output(g.global, torch::zeros({2})); }),
             Contains("an anchor has 3 values (position) or 4 (position, yaw), got 2"));
}

TEST_CASE("tokenizer save/load gives identical tokens and decodes", "[tokenizer]") {
  test::TempDir dir("tokenizer_roundtrip");
  Skeleton s = smplx55();
  const auto clip = random_clip(s, 50, 8);
  auto torso = std::make_unique<Tokenizer>(
      PartSpec{"torso", std::vector<std::string>(s.joints.begin(), s.joints.begin() + 22), true, 0}, "speech", s, 30.0,
      tiny_vqvae(0, true));
  auto hand = std::make_unique<Tokenizer>(
      PartSpec{"left_hand", std::vector<std::string>(s.joints.begin() + 25, s.joints.begin() + 40), false, 12},
      "speech", s, 30.0, tiny_vqvae(0, true));
  CHECK_FALSE(hand->options().two_stage);  // a part without a root is single-stage
  CHECK(hand->options().input_dim == 12);  // PCA components
  torso->fit_normalizers({torso->raw_input(clip)});
  hand->fit_normalizers({hand->raw_input(clip)});
  const auto ids = torso->encode(clip);
  const auto hand_ids = hand->encode(clip);
  // A hand's windows get zero anchors of the batch's shape, like a torso's, so evaluation treats them alike.
  const auto hand_batch = hand->features(torch::stack({hand->raw_input(clip), hand->raw_input(clip)}));
  CHECK(hand_batch.anchor.sizes() == torch::IntArrayRef({2, 4}));
  const auto report = evaluate_tokenizer(*hand, {clip}, 16, 4);
  CHECK(report.frames == 50);
  CHECK(report.errors.mpjpe > 0);
  CHECK(report.whole.mpjpe > 0);
  CHECK(report.reconstructions.empty());
  // A hand moves no root: the trajectory error is 0 and the pose error is the MPJPE; the joints' own MPJPEs
  // average to it (every joint counts the same frames).
  CHECK(report.split.root == 0);
  CHECK(report.split.pose == Approx(report.errors.mpjpe).epsilon(1e-6));
  REQUIRE(report.joint_mpjpe.size() == hand->part().joints.size());
  CHECK(report.joint_names == hand->part().joints);
  double mean_joint = 0;
  for (double e : report.joint_mpjpe) mean_joint += e / static_cast<double>(report.joint_mpjpe.size());
  CHECK(mean_joint == Approx(report.errors.mpjpe).epsilon(1e-6));
  // A clip that is exactly one tile: the whole-clip figures are the tiled ones; kept reconstructions span the clip.
  const MotionClip tile = slice(clip, 0, 48);
  const auto one = evaluate_tokenizer(*torso, {tile}, 48, 4, true);
  CHECK(one.whole.mpjpe == Approx(one.errors.mpjpe).epsilon(1e-6));
  CHECK(one.whole.mpjae == Approx(one.errors.mpjae).epsilon(1e-6));
  // The torso's error splits into trajectory and pose, which bound it (triangle inequality), both non-zero.
  CHECK(one.split.root > 0);
  CHECK(one.split.pose > 0);
  CHECK(one.split.root + one.split.pose >= one.errors.mpjpe * (1 - 1e-9));
  CHECK(one.whole_split.root == Approx(one.split.root).epsilon(1e-6));
  REQUIRE(one.reconstructions.size() == 1);
  CHECK(one.reconstructions[0].num_frames() == 48);
  CHECK(ids.size(0) == 13);
  torso->save(dir.file("torso"));

  auto loaded = Tokenizer::load(dir.file("torso"));
  CHECK(torch::equal(loaded->encode(clip), ids));
  CHECK(torch::allclose(loaded->decode(ids, 50), torso->decode(ids, 50)));
  CHECK(loaded->skeleton().joints == s.joints);
  CHECK(torch::allclose(loaded->skeleton().offsets, s.offsets));

  TokenizerSet set;
  set.add(std::move(torso));
  set.add(std::move(hand));
  set.save(dir.file("set"));
  auto again = TokenizerSet::load(dir.file("set"));
  CHECK(again.keys().size() == 2);
  const auto tokens = again.encode(clip, "speech");
  CHECK(torch::equal(tokens.at("torso"), ids));
  CHECK(torch::equal(tokens.at("left_hand"), hand_ids));
  const auto decoded = again.decode(tokens, "speech", 50, clip.root_translation[0]);
  CHECK(decoded.num_frames() == 50);
  CHECK(decoded.skeleton.num_joints() == 55);
  PartTokens uneven = tokens;
  uneven["left_hand"] = tokens.at("left_hand").narrow(0, 0, 10);
  CHECK_THAT(test::error_of([&] { again.decode(uneven, "speech"); }),
             Contains("parts decode to different lengths (left_hand 40, torso 52 frames)"));
  CHECK_THAT(test::error_of([&] { again.at("right_hand", "speech"); }),
             Contains("no tokenizer for part 'right_hand' and domain 'speech'; it has left_hand/speech, torso/speech"));
}

TEST_CASE("an EMA tokenizer saves its trained codebook and EMA state, and loads to the same tokens", "[tokenizer]") {
  test::TempDir dir("tokenizer_ema_roundtrip");
  Skeleton s = smplx55();
  const auto clip = random_clip(s, 48, 3);
  auto o = tiny_vqvae(0, true);
  o.quantizer.ema = true;
  Tokenizer torso(PartSpec{"torso", std::vector<std::string>(s.joints.begin(), s.joints.begin() + 22), true, 0}, "text",
                  s, 30.0, o);
  torso.fit_normalizers({torso.raw_input(clip)});
  // Two training passes: the first initialises the codebook from the batch, the second moves it by EMA.
  const auto w = torso.features(torso.raw_input(clip).unsqueeze(0));
  torso.model()->train();
  torch::Tensor after_init;
  {
    torch::NoGradGuard no_grad;
    torso.model()->forward(w.local);
    after_init = torso.model()->quantizer()->codebook().clone();
    torso.model()->forward(w.local);
  }
  const auto book = torso.model()->quantizer()->codebook().clone();
  CHECK_FALSE(torch::equal(book, after_init));  // EMA moved the codes it assigned
  torso.model()->eval();
  const auto ids = torso.encode(clip);
  torso.save(dir.file("torso"));

  auto loaded = Tokenizer::load(dir.file("torso"));
  CHECK(loaded->options().quantizer.ema);
  CHECK(torch::equal(loaded->model()->quantizer()->codebook(), book));
  CHECK(torch::equal(loaded->encode(clip), ids));
  const auto saved = torso.model()->quantizer()->named_buffers(), read = loaded->model()->quantizer()->named_buffers();
  for (const auto* name : {"ema_size", "ema_sum"}) {
    INFO(name);
    REQUIRE(saved.find(name) != nullptr);
    REQUIRE(read.find(name) != nullptr);
    CHECK(torch::equal(*saved.find(name), *read.find(name)));
  }
}

TEST_CASE("tokenizer loading names the missing or newer file", "[tokenizer]") {
  test::TempDir dir("tokenizer_errors");
  CHECK_THAT(test::error_of([&] { Tokenizer::load(dir.path()); }), Contains("tokenizer.json: no such file"));
  dir.write("tokenizer.json", R"({"format": 9, "part": {}, "model": {}, "skeleton": {}})");
  CHECK_THAT(test::error_of([&] { Tokenizer::load(dir.path()); }), Contains("tokenizer format 9 is newer"));
  dir.write("tokenizer.json", "{not json");
  CHECK_THAT(test::error_of([&] { Tokenizer::load(dir.path()); }),
             Contains("tokenizer.json: invalid JSON: parse error at line 1"));
}

TEST_CASE("the loss of a tokenizer falls on a real batch of mocap", "[tokenizer]") {
  const std::string data = test::shared_data();
  if (!ude2::test::have_input(!data.empty(), "../shared/data")) return;
  torch::manual_seed(9);
  std::vector<torch::Tensor> raws;
  std::unique_ptr<Tokenizer> tok;
  for (const char* name :
       {"walk_normal_001", "raise-up-both-hands_active_001", "run_youthful_002", "wave-left-hand_feminine_003"}) {
    const auto clip = fold_root_motion(io::read_bvh(data + "/bandai-namco-2/data/dataset-2_" + name + ".bvh"));
    if (!tok) {
      auto parts = default_parts(clip.skeleton);
      tok = std::make_unique<Tokenizer>(parts[0], "text", clip.skeleton, clip.fps, tiny_vqvae(0, true));
    }
    raws.push_back(tok->raw_input(clip).narrow(0, 0, 32));
  }
  tok->fit_normalizers(raws);
  const auto f = tok->features(torch::stack(raws));
  auto& model = tok->model();
  model->train();
  torch::optim::Adam opt(model->parameters(), torch::optim::AdamOptions(2e-3));
  double first = 0, last = 0;
  for (int step = 0; step < 60; ++step) {
    opt.zero_grad();
    const auto out = model->forward(f.local);
    const auto l = model->losses(out, f.local, f.global);
    l.total.backward();
    opt.step();
    if (step == 0) first = l.rec_global.item<double>();
    last = l.rec_global.item<double>();
  }
  INFO("reconstruction L1 " << first << " -> " << last);
  CHECK(last < 0.6 * first);
}

namespace {
VqVaeOptions tiny_seqvq(int64_t features, const std::string& decoder) {
  VqVaeOptions o;
  o.architecture = "seqvq";
  o.input_dim = features;
  o.canonical_facing = false;
  o.two_stage = decoder != "v1";
  o.quantizer = small_quantizer(32, 16);
  o.seqvq.encoder_channels = {24, 16};
  o.seqvq.decoder = decoder;
  o.seqvq.decoder_channels = {24, 20, features};
  o.seqvq.decoder_res_blocks = 1;
  o.seqvq.unet_channels = {8, 12, 16};
  o.seqvq.transformer_ffn = 32;
  o.seqvq.transformer_heads = 4;
  o.seqvq.position_table = 64;
  return o;
}
}  // namespace

TEST_CASE("the official seqvq tokenizers (V1, V2, V3) learn: their reconstruction loss falls", "[vqvae][tokenizer]") {
  for (const std::string decoder : {"v1", "v2", "v3"}) {
    INFO("decoder " << decoder);
    torch::manual_seed(4);
    const int64_t c = decoder == "v1" ? 12 : 15;
    VqVae model(tiny_seqvq(c, decoder));
    // Smooth windows: a root walk (offsets) and slowly varying rotations, the kind of signal motion is.
    const auto t = torch::linspace(0, 6.28, 32).view({1, 32, 1});
    const auto phase = torch::rand({8, 1, c}) * 6.28;
    auto x = torch::sin(t + phase) * 0.5;
    if (decoder != "v1") x.narrow(2, 0, 3).mul_(0.05);
    torch::optim::Adam opt(model->parameters(), torch::optim::AdamOptions(3e-3));
    double first = 0, last = 0;
    for (int step = 0; step < 60; ++step) {
      const auto out = model->forward(x);
      auto target = x;
      if (decoder != "v1") target = torch::cat({seqvq_subglobal(x), x.narrow(2, 3, c - 3)}, 2).narrow(2, 0, c);
      const auto l = model->losses(out, x, target);
      opt.zero_grad();
      l.total.backward();
      opt.step();
      (step == 0 ? first : last) = l.rec_global.item<double>();
    }
    CHECK(last < 0.6 * first);
  }
}

TEST_CASE("seqvq widths that do not chain are refused naming the key", "[vqvae][errors]") {
  auto o = tiny_seqvq(15, "v2");
  o.seqvq.encoder_channels = {24, 12};
  CHECK_THAT(test::error_of([&] { VqVae m(o); }),
             Contains("model.seqvq.encoder_channels: the last width of [24, 12] is the code width and must equal "
                      "model.quantizer.dim (16)"));
  o = tiny_seqvq(15, "v2");
  o.seqvq.decoder_channels = {24, 15};
  CHECK_THAT(test::error_of([&] { VqVae m(o); }),
             Contains("model.seqvq.decoder_channels: [24, 15] has 2 widths; expected model.down_layers + 1 (3)"));
  o = tiny_seqvq(15, "v2");
  o.seqvq.unet_channels = {8, 12};
  CHECK_THAT(test::error_of([&] { VqVae m(o); }), Contains("model.seqvq.unet_channels: [8, 12]; the official U-Net has "
                                                           "three levels"));
  o = tiny_seqvq(15, "v3");
  o.two_stage = false;
  CHECK_THAT(test::error_of([&] { VqVae m(o); }),
             Contains("model.two_stage: false with model.seqvq.decoder v3; v2 and v3 are two-stage, v1 is not"));
  o = tiny_seqvq(2, "v1");
  o.seqvq.decoder = "v2";
  o.two_stage = true;
  CHECK_THAT(test::error_of([&] { VqVae m(o); }), Contains("model.seqvq.decoder: v2 decodes a root translation"));
}

TEST_CASE("the official sub-global poses start at the origin and sum the offsets after the first", "[vqvae]") {
  // Offsets (1, 0, 0), (2, 0, 0), (3, 0, 0): sg = 0, 2, 5 (the first offset is dropped), rotations unchanged.
  auto local = torch::zeros({1, 3, 5});
  local.select(2, 0).copy_(torch::tensor({1.0f, 2.0f, 3.0f}).view({1, 3}));
  local.select(2, 4).fill_(0.7f);
  const auto sg = seqvq_subglobal(local);
  CHECK(torch::equal(sg.select(2, 0), torch::tensor({0.0f, 2.0f, 5.0f}).view({1, 3})));
  CHECK(torch::equal(sg.select(2, 4), local.select(2, 4)));
}
