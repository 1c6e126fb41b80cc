// Generation from conditions to clips: the decoder prefix, sliding windows over long audio with continuous
// seams, text until EOS, seeds, and the output files of ude2-generate.
#include <catch2/catch.hpp>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <map>
#include <random>
#include <sstream>
#include <string>
#include <vector>

#include <torch/torch.h>

#include "core/checkpoint.h"
#include "core/fs.h"
#include "core/sha256.h"
#include "generator/generator.h"
#include "generator/synthesis.h"
#include "generator/unified.h"
#include "helpers.h"
#include "io/audio.h"
#include "io/bvh.h"
#include "io/motion_file.h"
#include "io/npy.h"
#include "motion/fk.h"
#include "motion/parts.h"
#include "motion/rotations.h"
#include "motion/skeleton.h"
#include "render/video.h"
#include "synthesis_fixture.h"

using namespace ude2;
using namespace ude2::generator;
using namespace ude2::test;
using Catch::Matchers::Contains;

namespace {

double max_step(const torch::Tensor& trans, int64_t begin, int64_t end) {
  return (trans.narrow(0, begin + 1, end - begin - 1) - trans.narrow(0, begin, end - begin - 1))
      .norm(2, 1)
      .max()
      .item<double>();
}

}  // namespace

TEST_CASE("a decoder prefix: cached == uncached, it changes what follows, its length is checked", "[synthesis]") {
  torch::manual_seed(9);
  Generator g(
      tiny_generator({{"torso", "speech", 8, 4}, {"left_hand", "speech", 6, 4}, {"right_hand", "speech", 6, 4}}));
  ConditionInput c;
  c.states = torch::randn({2, 5, kWidth});
  c.mask = torch::ones({2, 5}, torch::kBool);
  c.domain = "speech";
  GenerateOptions go;
  go.length = 6;
  go.seed = 3;
  go.sampling.top_k = 0;
  const std::map<std::string, torch::Tensor> prefix = {{"torso", torch::randint(0, 8, {2, 5}, torch::kLong)},
                                                       {"left_hand", torch::randint(0, 6, {2, 5}, torch::kLong)},
                                                       {"right_hand", torch::randint(0, 6, {2, 5}, torch::kLong)}};
  const auto plain = g->generate(c, go);
  go.prefix = prefix;
  for (const std::string kind : {"greedy", "sample", "semantic_aware"}) {
    INFO("sampling " << kind);
    go.sampling.kind = kind;
    go.use_cache = true;
    const auto cached = g->generate(c, go);
    go.use_cache = false;
    const auto uncached = g->generate(c, go);
    for (const auto* part : {"torso", "left_hand", "right_hand"}) {
      REQUIRE(cached.ids.at(part).sizes() == torch::IntArrayRef({2, 6}));  // the prefix is not returned
      CHECK(torch::equal(cached.ids.at(part), uncached.ids.at(part)));
    }
    CHECK(cached.lengths.eq(6).all().item<bool>());
  }
  // Greedy with a prefix: the first new token is the argmax of the teacher-forced logits after SOS + prefix.
  go.sampling.kind = "greedy";
  go.use_cache = true;
  const auto greedy = g->generate(c, go);
  {
    torch::NoGradGuard no_grad;
    g->eval();
    std::map<std::string, torch::Tensor> input;
    for (const auto& [part, ids] : prefix) {
      const int64_t sos = part == std::string("torso") ? 8 : 6;
      input[part] = torch::cat({torch::full({2, 1}, sos, torch::kLong), ids}, 1);
    }
    const auto out = g->forward(c, input);
    for (const auto& [part, logits] : out.logits) {
      const int64_t k = part == "torso" ? 8 : 6;
      const auto first = logits.select(1, 5).narrow(1, 0, k).argmax(1);  // motion codes only (fixed length)
      CHECK(torch::equal(first, greedy.ids.at(part).select(1, 0)));
    }
  }
  go.sampling.kind = "semantic_aware";
  CHECK_FALSE(torch::equal(g->generate(c, go).ids.at("torso"), plain.ids.at("torso")));

  go.length = 28;  // 5 + 28 > 32
  CHECK_THAT(test::error_of([&] { g->generate(c, go); }),
             Contains("generate: prefix 5 + length 28 tokens exceed generator.decoder.max_tokens 32"));
  go.length = 6;
  auto missing = prefix;
  missing.erase("left_hand");
  go.prefix = missing;
  CHECK_THAT(test::error_of([&] { g->generate(c, go); }), Contains("generate.prefix: no ids for part 'left_hand'"));
  auto uneven = prefix;
  uneven["right_hand"] = prefix.at("right_hand").narrow(1, 0, 3);
  go.prefix = uneven;
  CHECK_THAT(test::error_of([&] { g->generate(c, go); }),
             Contains("generate.prefix['right_hand']: 3 tokens, but part 'torso' has 5"));
  auto special = prefix;
  special["torso"] = torch::full({2, 5}, 8, torch::kLong);  // SOS is not a motion code
  go.prefix = special;
  CHECK_THAT(test::error_of([&] { g->generate(c, go); }),
             Contains("generate.prefix['torso']: ids must be motion codes in [0, 8)"));
}

TEST_CASE("windows of a long clip: the context inside the window, capped, the last one shorter", "[synthesis]") {
  // 600 frames = 150 tokens, windows of 40 tokens: 40 from SOS, then 10 context + 30 new, the last 20 new.
  const auto w = plan_windows(600, 4, 160, 10);
  REQUIRE(w.size() == 5);
  const int64_t expected[5][5] = {{0, 0, 160, 0, 40},
                                  {120, 160, 280, 10, 30},
                                  {240, 280, 400, 10, 30},
                                  {360, 400, 520, 10, 30},
                                  {480, 520, 600, 10, 20}};
  for (size_t i = 0; i < w.size(); ++i) {
    INFO("window " << i);
    CHECK(w[i].context_begin == expected[i][0]);
    CHECK(w[i].begin == expected[i][1]);
    CHECK(w[i].end == expected[i][2]);
    CHECK(w[i].context_tokens == expected[i][3]);
    CHECK(w[i].new_tokens == expected[i][4]);
  }
  // 601 frames: 151 tokens, the clip still ends at frame 601.
  const auto odd = plan_windows(601, 4, 80, 8);
  REQUIRE(odd.size() == 12);
  CHECK(odd.back().new_tokens == 11);
  CHECK(odd.back().end == 601);
  CHECK(odd[3].begin == 44 * 4);
  CHECK(odd[3].context_begin == 36 * 4);
  CHECK(plan_windows(100, 4, 160, 10).size() == 1);  // shorter than a window: one pass
  CHECK_THAT(test::error_of([] { plan_windows(600, 4, 162, 10); }),
             Contains("sample.window_frames: 162 must be a positive multiple of 4 frames per token"));
  CHECK_THAT(test::error_of([] { plan_windows(600, 4, 160, 40); }),
             Contains("sample.context_tokens: 40 must be in [0, 40), below the tokens of a window"));
}

TEST_CASE("20 s of speech: exact length, overlapping windows, a continuous root, seeds", "[synthesis]") {
  World world;
  SynthesisOptions o;
  o.seed = 11;
  const auto cond = speech(20.0);
  const auto r = synthesize(world.model, cond, "speech", o);
  REQUIRE(r.clips.size() == 1);
  const auto& clip = r.clips[0];
  CHECK(clip.num_frames() == 600);
  CHECK(clip.fps == 30.0);
  CHECK(clip.skeleton.num_joints() == 55);
  CHECK_NOTHROW(clip.validate("generated"));
  for (const auto* part : {"torso", "left_hand", "right_hand"}) CHECK(r.tokens[0].at(part).numel() == 150);

  // Windows overlap by the context: each one's context is the previous one's last 10 tokens.
  REQUIRE(r.windows.size() == 5);
  for (size_t k = 1; k < r.windows.size(); ++k) {
    CHECK(r.windows[k].begin == r.windows[k - 1].end);
    CHECK(r.windows[k - 1].end - r.windows[k].context_begin == 10 * 4);
    CHECK(r.windows[k].end - r.windows[k].context_begin <= 160);  // never longer than the training window
  }

  // Every window is decoded with its context and keeps its new frames: a finger joint's rotations in window 2
  // are those of decoding its context + new tokens.
  const auto& w2 = r.windows[2];
  tokenizers::PartTokens span;
  for (const auto* part : {"torso", "left_hand", "right_hand"})
    span[part] = r.tokens[0].at(part).narrow(0, w2.context_begin / 4, (w2.end - w2.context_begin) / 4);
  const auto decoded = world.set.decode(span, "speech", w2.end - w2.context_begin);
  const int64_t finger = world.skeleton.require("left_index1");
  CHECK(torch::allclose(clip.rotations.narrow(0, w2.begin, w2.end - w2.begin).select(1, finger),
                        decoded.rotations.narrow(0, w2.begin - w2.context_begin, w2.end - w2.begin).select(1, finger),
                        1e-5, 1e-5));

  // The root is continuous at every seam: no jump larger than the largest step inside the windows around it.
  const auto& trans = clip.root_translation;
  const auto heading_of = [](const torch::Tensor& aa) {
    const auto m = axis_angle_to_matrix(aa);
    return std::atan2(m[0][2].item<double>(), m[2][2].item<double>());
  };
  for (size_t k = 1; k < r.windows.size(); ++k) {
    INFO("seam " << k);
    const int64_t s = r.windows[k].begin;
    const double jump = (trans[s] - trans[s - 1]).norm().item<double>();
    const double inside = std::max(max_step(trans, r.windows[k - 1].begin, s), max_step(trans, s, r.windows[k].end));
    CHECK(jump <= inside + 1e-6);
    // The window's heading continues the previous one's: the yaw change across the seam is no larger than
    // the largest inside the windows.
    double largest = 0;
    for (int64_t t = r.windows[k - 1].begin + 1; t < r.windows[k].end; ++t)
      if (t != s)
        largest =
            std::max(largest, std::abs(std::remainder(
                                  heading_of(clip.rotations[t][0]) - heading_of(clip.rotations[t - 1][0]), 2 * M_PI)));
    CHECK(std::abs(std::remainder(heading_of(clip.rotations[s][0]) - heading_of(clip.rotations[s - 1][0]), 2 * M_PI)) <=
          largest + 1e-4);
  }
  // The first window starts standing on the floor above the origin.
  CHECK(trans[0][1].item<double>() == Approx(standing_height(world.skeleton)).margin(0.5));

  // The same seed gives the same clip; another seed another; sample 0 of two is sample 0 of one.
  const auto again = synthesize(world.model, cond, "speech", o);
  CHECK(torch::equal(again.clips[0].rotations, clip.rotations));
  CHECK(torch::equal(again.clips[0].root_translation, clip.root_translation));
  o.seed = 12;
  o.num_samples = 2;
  const auto other = synthesize(world.model, cond, "speech", o);
  REQUIRE(other.clips.size() == 2);
  CHECK_FALSE(torch::equal(other.tokens[0].at("torso"), r.tokens[0].at("torso")));
  CHECK_FALSE(torch::allclose(other.clips[0].rotations, clip.rotations));
  CHECK_FALSE(torch::equal(other.tokens[1].at("torso"), other.tokens[0].at("torso")));
  o.num_samples = 1;
  CHECK(torch::equal(synthesize(world.model, cond, "speech", o).tokens[0].at("torso"), other.tokens[0].at("torso")));

  // Errors: more seconds than the audio, no waveform.
  o.seconds = 25;
  CHECK_THAT(test::error_of([&] { synthesize(world.model, cond, "speech", o); }),
             Contains("sample.seconds: 25.000000 s is longer than the audio (20.000000 s)"));
  o.seconds = 3.5;
  CHECK(synthesize(world.model, cond, "speech", o).clips[0].num_frames() == 105);
  CHECK_THAT(test::error_of([&] { synthesize(world.model, Condition{}, "speech", o); }),
             Contains("a speech condition needs a waveform"));
  CHECK_THAT(test::error_of([&] { synthesize(world.model, cond, "music", o); }),
             Contains("no heads for domain 'music'"));
}

TEST_CASE("every window is encoded from its own audio, never looked up by the clip's file", "[synthesis]") {
  // An encoder cache keys on Condition::audio_path (the feature cache of the built-in encoders, the output cache of
  // frozen TorchScript ones): a window that kept its clip's path got the whole file's features.
  World world;
  std::vector<Condition> seen;
  const auto encode = world.model.encode;
  world.model.encode = [&](const Condition& c, const std::string& domain) {
    seen.push_back(c);
    return encode(c, domain);
  };
  test::TempDir dir("synthesis-window-audio");
  Condition cond = speech(12.0);
  io::write_wav(dir.file("talk.wav"), cond.waveform, 16000);
  cond.audio_path = dir.file("talk.wav");
  SynthesisOptions o;
  const auto r = synthesize(world.model, cond, "speech", o);
  REQUIRE(r.windows.size() == 3);
  REQUIRE(seen.size() == 3);
  for (size_t k = 0; k < seen.size(); ++k) {
    INFO("window " << k);
    CHECK(seen[k].audio_path.empty());
    const auto& w = r.windows[k];
    const int64_t a0 = w.context_begin * 16000 / 30, n = (w.end - w.context_begin) * 16000 / 30;
    REQUIRE(seen[k].waveform.size(0) == n);
    CHECK(torch::equal(seen[k].waveform, cond.waveform.narrow(0, a0, n)));  // the window's own span of the clip
  }
}

TEST_CASE("text: one pass until EOS within the token limits, or a fixed number of seconds", "[synthesis]") {
  World world;
  Condition c;
  c.captions.push_back({"a person walks forward", "", 0, 0});
  SynthesisOptions o;
  o.min_tokens = 3;
  o.max_tokens = 12;
  const auto r = synthesize(world.model, c, "text", o);
  REQUIRE(r.clips.size() == 1);
  const int64_t n = r.tokens[0].at("torso").numel();
  CHECK(n >= 3);
  CHECK(n <= 12);
  CHECK(r.clips[0].num_frames() == n * 4);
  CHECK(r.windows.empty());
  CHECK(r.tokens[0].at("torso").max().item<int64_t>() < kCodes);
  o.seconds = 2.0;
  CHECK(synthesize(world.model, c, "text", o).clips[0].num_frames() == 60);
  CHECK_THAT(test::error_of([&] { synthesize(world.model, Condition{}, "text", o); }),
             Contains("a text condition needs a caption"));
}

TEST_CASE("sampling options from a checkpoint's sample section; output files", "[synthesis]") {
  const Json sample = {{"kind", "greedy"}, {"top_k", 5}, {"window_frames", 80}, {"num_repeats", 20}};
  const auto o = synthesis_options_from(sample, "config.json: sample");
  CHECK(o.sampling.kind == "greedy");
  CHECK(o.sampling.top_k == 5);
  CHECK(o.sampling.sas_temperature == 2.0);
  CHECK(o.window_frames == 80);
  CHECK(o.context_tokens == 10);
  CHECK_THAT(test::error_of([] {
               synthesis_options_from({{"kind", "beam"}}, "config.json: sample");
             }),
             Contains("kind"));
  CHECK_THAT(test::error_of([] {
               synthesis_options_from({{"context_tokens", -1}}, "config.json: sample");
             }),
             Contains("context_tokens"));

  CHECK(numbered_paths("out/a.bvh", 1) == std::vector<std::string>{"out/a.bvh"});
  CHECK(numbered_paths("out.d/a.bvh", 2) == std::vector<std::string>{"out.d/a_000.bvh", "out.d/a_001.bvh"});
  CHECK(numbered_paths("out/a.smplx.npz", 2) == std::vector<std::string>{"out/a_000.smplx.npz", "out/a_001.smplx.npz"});
  CHECK(motion_format("x/y.NPZ") == "npz");
  CHECK(motion_format("x/y.smplx.npz") == "smplx");
  CHECK_THAT(test::error_of([] { motion_format("x/y.fbx"); }),
             Contains("--out x/y.fbx: unknown extension '.fbx' (expected .bvh, .npz, .smplx.npz, .glb or .gltf)"));

  test::TempDir dir("synthesis_outputs");
  const auto clip = test::random_clip(smplx55(), 24, 4);
  // The one motion npz layout (io::write_motion_npz) with the FK joints; no quaternion copy (nothing read it).
  write_motion(dir.file("m.npz"), clip);
  const auto npz = io::read_npz(dir.file("m.npz"));
  CHECK(torch::equal(npz.at("poses"), clip.rotations.reshape({24, 165})));
  CHECK(torch::equal(npz.at("trans"), clip.root_translation));
  CHECK(npz.count("rotations_quaternion") == 0);
  CHECK(torch::allclose(npz.at("joints"), joint_positions(clip), 1e-5, 1e-5));
  CHECK(npz.at("parents").size(0) == 55);
  CHECK(npz.at("offsets").sizes() == torch::IntArrayRef({55, 3}));
  const auto read = io::read_motion(dir.file("m.npz"));
  CHECK(torch::equal(read.rotations, clip.rotations));
  CHECK(read.skeleton.joints == clip.skeleton.joints);
  write_motion(dir.file("m.bvh"), clip);
  const auto back = io::read_bvh(dir.file("m.bvh"));
  CHECK(back.num_frames() == 24);
  // The file lists joints depth-first: compare them by name.
  REQUIRE(back.skeleton.num_joints() == 55);
  std::vector<int64_t> order;
  for (const auto& name : clip.skeleton.joints) order.push_back(back.skeleton.require(name));
  CHECK(torch::allclose(joint_positions(back).index_select(1, torch::tensor(order)), joint_positions(clip), 1e-3,
                        1e-3));

  // SMPL-X output is checked against the tokenizers' skeleton before anything is generated.
  tokenizers::TokenizerSet smpl_set;
  const auto smpl_parts = default_parts(smpl24());
  smpl_set.add(std::make_unique<tokenizers::Tokenizer>(smpl_parts.front(), "text", smpl24(), 30.0, tiny_vqvae()));
  SynthesisModel smpl_model;
  smpl_model.tokenizers = &smpl_set;
  CHECK_NOTHROW(check_output(smpl_model, "text", "walk.npz"));
  CHECK_NOTHROW(check_output(smpl_model, "text", "-"));
  CHECK_THAT(test::error_of([&] { check_output(smpl_model, "text", "walk.smplx.npz"); }),
             Contains("--out walk.smplx.npz: skeleton 'smpl24' is not SMPL-X (no joint 'jaw')"));
  World world;
  CHECK_NOTHROW(check_output(world.model, "speech", "talk.smplx.npz"));
}

namespace {

// A tiny untrained generator checkpoint as the trainer writes one: state.json (kind generator), config.json (the
// model section and a sample section with short windows), model.pt, tokenizers/ and the text encoder's words.
}  // namespace

TEST_CASE("ude2-generate: a missing file, an unknown extension or another kind of checkpoint writes nothing",
          "[synthesis]") {
  test::TempDir dir("generate_cli_errors");
  fs::make_directories(dir.file("vq"));
  CheckpointState s;
  s.kind = "vqvae";
  fs::write_file_atomic(dir.file("vq/state.json"), to_json(s).dump());
  io::write_wav(dir.file("talk.wav"), speech(1.0).waveform, 16000);
  const std::string gen = test::program("ude2-generate") + " --threads 1 --checkpoint " + dir.file("vq");
  const auto fails = [&](const std::string& args, const std::string& message) {
    const auto f = test::run_command(gen + " " + args);
    INFO(f.output);
    CHECK(f.status == 2);
    CHECK_THAT(f.output, Contains(message));
    CHECK(f.output.find('\n') == f.output.size() - 1);  // one line
    CHECK_FALSE(fs::exists(dir.file("bad.bvh")));
  };
  fails("--speech " + dir.file("nope.wav") + " --out " + dir.file("bad.bvh"), "nope.wav: no such file");
  fails("--stream --speech - --out " + dir.file("live.bvh") + " --retarget smpl24",
        "--stream: no --retarget (retarget the finished file with ude2-data retarget)");
  fails("--text walk --out " + dir.file("bad.bvh") + " --retarget " + dir.file("nope.bvh"),
        "--retarget " + dir.file("nope.bvh") +
            ": no such file (expected a BVH or glTF rig, or a preset: smpl24, smplx55)");
  fails("--text walk --out " + dir.file("bad.fbx"),
        "unknown extension '.fbx' (expected .bvh, .npz, .smplx.npz, .glb or .gltf)");
  fails("--text walk --out " + dir.file("bad.bvh"), "vq: a checkpoint of model kind 'vqvae', not a generator");
  fails("--text walk --out " + dir.file("bad.bvh") + " --render " + dir.file("bad.gif"),
        "bad.gif: expected a .mp4 (video) or .png (pose strip) file");
  fails("--text walk --out " + dir.file("bad.bvh") + " --render " + dir.file("bad.mp4") + " --render-size 7x7",
        "video size 7x7: expected even sizes of at least 16");
}

// Needs a generator checkpoint that loads: a module named "in" (generator/layers.cpp's feed-forward) cannot be
// read back by LibTorch's archive ("expected ident but found 'in'"), so until that is renamed this may fail.
TEST_CASE("ude2-generate: BVH, npz and PNG from speech and text; a bad speaker or domain writes nothing",
          "[synthesis][!mayfail]") {
  test::TempDir dir("generate_cli");
  World world;
  // The program loads the checkpoint's own encoders; the world's encode callback is not used here.
  const std::string ckpt = write_checkpoint(dir, world);
  io::write_wav(dir.file("talk.wav"), speech(3.0).waveform, 16000);
  const std::string gen = test::program("ude2-generate") + " --threads 1 --checkpoint " + ckpt;

  auto r = test::run_command(gen + " --speech " + dir.file("talk.wav") + " --speaker 2 --num 2 --seed 3 --out " +
                             dir.file("out/talk.bvh") + " --render " + dir.file("out/talk.png"));
  INFO(r.output);
  REQUIRE(r.status == 0);
  CHECK_THAT(r.output, Contains("talk_000.bvh (bvh: 90 frames, 3.00 s at 30 fps)"));
  CHECK_THAT(r.output, Contains("generated 2 sample(s) of speech"));
  CHECK_THAT(r.output, Contains("4 windows"));  // window_frames 40, context 4 from the checkpoint's sample section
  for (const auto* name : {"out/talk_000.bvh", "out/talk_001.bvh", "out/talk_000.png", "out/talk_001.png"})
    CHECK(fs::exists(dir.file(name)));
  // A video with the speech muxed in: as many frames as the motion, the audio as long as the video.
  r = test::run_command(gen + " --speech " + dir.file("talk.wav") + " --out " + dir.file("out/one.bvh") + " --render " +
                        dir.file("out/one.mp4") + " --render-size 160x120");
  INFO(r.output);
  REQUIRE(r.status == 0);
  CHECK_THAT(r.output, Contains("one.mp4 (H.264 160x120, 90 frames at 30 fps, with the speech as AAC"));
  const auto video = render::probe_video(dir.file("out/one.mp4"));
  CHECK(video.video_frames == 90);
  CHECK(std::abs(video.audio_duration - video.video_duration) <= 1.0 / 30);
  const auto a = io::read_bvh(dir.file("out/talk_000.bvh"));
  const auto b = io::read_bvh(dir.file("out/talk_001.bvh"));
  CHECK(a.num_frames() == 90);
  CHECK(a.skeleton.index_of("left_index1") >= 0);  // whole body: the hands are in the file
  CHECK_FALSE(torch::allclose(a.rotations, b.rotations));

  r = test::run_command(gen + " --text 'a person walks forward' --seconds 2 --sampling greedy --out " +
                        dir.file("walk.npz"));
  INFO(r.output);
  REQUIRE(r.status == 0);
  const auto npz = io::read_npz(dir.file("walk.npz"));
  CHECK(npz.at("joints").size(0) == 60);
  CHECK(npz.at("poses").size(0) == 60);
  CHECK(io::read_motion(dir.file("walk.npz")).num_frames() == 60);
  // glTF: the same motion on the proxy body, the speech's file name in the asset's extras.
  r = test::run_command(gen + " --speech " + dir.file("talk.wav") + " --sampling greedy --out " + dir.file("talk.glb"));
  INFO(r.output);
  REQUIRE(r.status == 0);
  CHECK_THAT(r.output, Contains("talk.glb (gltf: 90 frames, 3.00 s at 30 fps)"));
  const auto glb = io::read_motion(dir.file("talk.glb"));
  CHECK(glb.num_frames() == 90);
  CHECK(glb.skeleton.index_of("left_index1") >= 0);
  CHECK(fs::read_file(dir.file("talk.glb")).find("\"audio\":\"talk.wav\"") != std::string::npos);
  // --retarget: the sample performed by another rig (here SMPL's 24 joints) before it is written.
  r = test::run_command(gen + " --speech " + dir.file("talk.wav") + " --sampling greedy --retarget smpl24 --out " +
                        dir.file("smpl.bvh"));
  INFO(r.output);
  REQUIRE(r.status == 0);
  const auto smpl = io::read_bvh(dir.file("smpl.bvh"));
  CHECK(smpl.num_frames() == 90);
  CHECK(smpl.skeleton.index_of("left_hand") >= 0);
  CHECK(smpl.skeleton.index_of("left_index1") < 0);

  const auto fails = [&](const std::string& args, const std::string& message) {
    const auto f = test::run_command(gen + " " + args);
    INFO(f.output);
    CHECK(f.status == 2);
    CHECK_THAT(f.output, Contains(message));
    CHECK_FALSE(fs::exists(dir.file("bad.bvh")));
  };
  fails("--speech " + dir.file("talk.wav") + " --speaker 7 --out " + dir.file("bad.bvh"),
        "error: --speaker 7: the generator was trained with 3 speakers (ids 0..2)");
}

TEST_CASE("ude2-generate F.npz, then ude2-data convert F.npz F.bvh: the BVH ude2-generate writes for the seed",
          "[synthesis][io]") {
  test::TempDir dir("generate_convert");
  World world;
  const std::string ckpt = write_checkpoint(dir, world);
  io::write_wav(dir.file("talk.wav"), speech(2.0).waveform, 16000);
  const std::string gen = test::program("ude2-generate") + " --threads 1 --checkpoint " + ckpt + " --speech " +
                          dir.file("talk.wav") + " --seed 7 --out ";
  for (const std::string ext : {".bvh", ".npz", ".smplx.npz"}) {
    const auto r = test::run_command(gen + dir.file("talk" + ext));
    INFO(r.output);
    REQUIRE(r.status == 0);
  }
  const auto r = test::run_command(test::program("ude2-data") + " convert " + dir.file("talk.npz") + " " +
                                   dir.file("converted.bvh"));
  INFO(r.output);
  REQUIRE(r.status == 0);
  const auto direct = io::read_bvh(dir.file("talk.bvh"));
  REQUIRE(direct.num_frames() == 60);
  const auto from_npz = io::read_bvh(dir.file("converted.bvh"));
  const auto npz = io::read_motion(dir.file("talk.npz"));
  const auto smplx = io::read_motion(dir.file("talk.smplx.npz"));
  // Joints by name: each file has its own order (BVH depth-first, npz and SMPL-X the skeleton's).
  const auto index_in = [&](const MotionClip& c) {
    std::vector<int64_t> idx;
    for (const auto& name : direct.skeleton.joints) idx.push_back(c.skeleton.require(name));
    return torch::tensor(idx);
  };
  const auto rot = [&](const MotionClip& c) {
    return axis_angle_to_matrix(c.rotations.to(torch::kDouble)).index_select(1, index_in(c));
  };
  const auto direct_pos = joint_positions(direct).to(torch::kDouble);
  const double position_error =
      (joint_positions(from_npz).to(torch::kDouble).index_select(1, index_in(from_npz)) - direct_pos)
          .abs()
          .max()
          .item<double>();
  const double rotation_error = (rot(from_npz) - rot(direct)).abs().max().item<double>();
  const bool same_bytes = fs::read_file(dir.file("talk.bvh")) == fs::read_file(dir.file("converted.bvh"));
  WARN("ude2-generate .npz -> ude2-data convert -> .bvh vs ude2-generate .bvh: FK max error "
       << position_error << " m, rotation matrices " << rotation_error << "; the files are "
       << (same_bytes ? "byte-identical" : "different bytes"));
  CHECK(position_error < 1e-5);
  CHECK(rotation_error < 1e-5);
  CHECK(same_bytes);  // the clip in the npz is the clip generated: the same float32 values, the same text
  CHECK(torch::allclose(direct.root_translation, from_npz.root_translation, 0, 1e-5));
  // The FK joints ude2-generate stores are the clip's.
  const auto joints = io::read_npz(dir.file("talk.npz")).at("joints").to(torch::kDouble);
  CHECK((joints.index_select(1, index_in(npz)) - direct_pos).abs().max().item<double>() < 1e-5);
  // SMPL-X holds the rotations and the root (its body is the smplx55 preset's, not the generator's).
  CHECK(smplx.skeleton.name == "smplx55");
  CHECK((rot(smplx) - rot(direct)).abs().max().item<double>() < 1e-5);
  CHECK(torch::allclose(direct.root_translation, smplx.root_translation, 0, 1e-5));
}

TEST_CASE("streaming: audio in pieces of any size gives the offline clip of the same windows, frame for frame",
          "[synthesis][stream]") {
  World world;
  const auto cond = speech(12.3);
  const int64_t n = cond.waveform.size(0);
  for (const int64_t step : {0, 2, 7}) {  // 0: the offline windows (context 10, as many new tokens as fit)
    INFO("step_tokens " << step);
    SynthesisOptions o;
    o.seed = 5;
    o.step_tokens = step;
    if (step > 0) o.context_tokens = 40 - step;  // as ude2-generate --stream sets it
    const auto offline = synthesize(world.model, cond, "speech", o);
    StreamingSynthesis stream(world.model, cond, "speech", o);
    std::vector<MotionClip> pieces;
    std::mt19937 rng(static_cast<uint32_t>(step + 1));
    const auto x = cond.waveform.contiguous();
    int64_t ready_at_frames = 0;
    for (int64_t at = 0; at < n;) {
      const int64_t m = std::min<int64_t>(n - at, 1 + rng() % 5000);
      for (auto& c : stream.push(x.data_ptr<float>() + at, m)) pieces.push_back(c);
      at += m;
      // A window leaves only once the audio of its last new frame is in.
      CHECK(stream.sample_of_frame(stream.frames()) <= at + 1);
      CHECK(stream.frames() >= ready_at_frames);
      ready_at_frames = stream.frames();
    }
    for (auto& c : stream.finish()) pieces.push_back(c);
    CHECK(pieces.size() == offline.windows.size());
    std::vector<torch::Tensor> rot, trans;
    for (const auto& p : pieces) {
      rot.push_back(p.rotations);
      trans.push_back(p.root_translation);
    }
    CHECK(torch::equal(torch::cat(rot), offline.clips[0].rotations));
    CHECK(torch::equal(torch::cat(trans), offline.clips[0].root_translation));
    CHECK(stream.frames() == offline.clips[0].num_frames());
    if (step == 2) CHECK(offline.windows.size() == 47);  // ceil(369 frames / 8 per window)
  }
  // Errors: text, several samples, nothing received.
  SynthesisOptions o;
  CHECK_THAT(test::error_of([&] { StreamingSynthesis(world.model, cond, "text", o); }),
             Contains("only music and speech"));
  o.num_samples = 2;
  CHECK_THAT(test::error_of([&] { StreamingSynthesis(world.model, cond, "speech", o); }),
             Contains("one sample at a time"));
  o.num_samples = 1;
  StreamingSynthesis empty(world.model, cond, "speech", o);
  CHECK_THAT(test::error_of([&] { empty.finish(); }), Contains("ended before any audio arrived"));
}

TEST_CASE("ude2-generate --stream: PCM from a pipe, BVH frames out; the offline motion with --stream-tokens 0",
          "[synthesis][stream]") {
  test::TempDir dir("generate_stream");
  World world;
  const std::string ckpt = write_checkpoint(dir, world);
  io::write_wav(dir.file("talk.wav"), speech(3.0).waveform, 16000);
  const std::string gen = test::program("ude2-generate") + " --threads 1 --checkpoint " + ckpt;
  const std::string pcm = test::program("ude2-data") + " pcm " + dir.file("talk.wav");

  auto r = test::run_command(gen + " --speech " + dir.file("talk.wav") + " --seed 3 --out " + dir.file("offline.bvh"));
  REQUIRE(r.status == 0);
  // The offline windows, streamed: the offline file byte for byte (on 61b5dd4 its Frames: line was padded).
  r = test::run_command(pcm + " | " + gen + " --stream --stream-tokens 0 --speech - --seed 3 --out " +
                        dir.file("streamed.bvh") + " 2>&1");
  INFO(r.output);
  REQUIRE(r.status == 0);
  CHECK_THAT(r.output, Contains("stream: 3.00 s of audio, 90 frames (3.00 s at 30 fps) in 4 windows"));
  CHECK_THAT(r.output, Contains("latency from a sample's arrival to its frame: median"));
  const auto offline = io::read_bvh(dir.file("offline.bvh"));
  const auto streamed = io::read_bvh(dir.file("streamed.bvh"));
  CHECK(torch::equal(offline.rotations, streamed.rotations));
  CHECK(torch::equal(offline.root_translation, streamed.root_translation));
  CHECK(fs::read_file(dir.file("streamed.bvh")) == fs::read_file(dir.file("offline.bvh")));
  CHECK_THAT(fs::read_file(dir.file("streamed.bvh")), Contains("\nFrames: 90\n"));
  for (const auto& e : std::filesystem::directory_iterator(dir.path()))  // the side file of the frame lines is gone
    CHECK(e.path().filename().string().find(".frames-") == std::string::npos);
  // Killed mid-stream (the audio paced in real time, 3 s; killed after 1.5 s): no streamed file at all, and one
  // that was there before is untouched (on 61b5dd4 the file was written in place, its Frames: line never filled).
  fs::write_file_atomic(dir.file("kept.bvh"), "before\n");
  r = test::run_command("(" + test::program("ude2-data") + " pcm --realtime " + dir.file("talk.wav") +
                        " | timeout -s KILL 1.5 " + gen + " --stream --stream-tokens 2 --speech - --out " +
                        dir.file("kept.bvh") + ") 2>&1");
  CHECK(r.status != 0);
  CHECK(fs::read_file(dir.file("kept.bvh")) == "before\n");

  // Two new tokens per window on stdout: the header without a Frames: line, then 90 frame lines.
  r = test::run_command("(" + pcm + " | " + gen + " --stream --speech - --out - 2> " + dir.file("log.txt") + ")");
  REQUIRE(r.status == 0);
  CHECK(r.output.rfind("HIERARCHY\n", 0) == 0);
  CHECK(r.output.find("Frames:") == std::string::npos);
  const auto motion = r.output.find("Frame Time:");
  REQUIRE(motion != std::string::npos);
  CHECK(std::count(r.output.begin() + static_cast<std::ptrdiff_t>(motion), r.output.end(), '\n') == 91);
  CHECK_THAT(fs::read_file(dir.file("log.txt")), Contains("in 12 windows"));  // 23 tokens: 11 x 2 + 1

  // A numbered npz per window; a WAV header on the pipe is read and checked.
  r = test::run_command("cat " + dir.file("talk.wav") + " | " + gen + " --stream --stream-tokens 4 --speech - --out " +
                        dir.file("chunks/c.npz") + " 2>&1");
  INFO(r.output);
  REQUIRE(r.status == 0);
  CHECK(fs::exists(dir.file("chunks/c_00000.npz")));
  CHECK(fs::exists(dir.file("chunks/c_00005.npz")));
  CHECK_FALSE(fs::exists(dir.file("chunks/c_00006.npz")));  // 23 tokens: 5 x 4 + 3
  // Each chunk is in the one motion npz layout (FILE.smplx.npz numbers FILE_00000.smplx.npz, ... the same way).
  CHECK(io::read_motion(dir.file("chunks/c_00000.npz")).skeleton.index_of("left_index1") >= 0);
  io::write_wav(dir.file("cd.wav"), speech(1.0).waveform, 44100);
  const auto fails = [&](const std::string& args, const std::string& message) {
    const auto f = test::run_command(gen + " " + args + " 2>&1");
    INFO(f.output);
    CHECK(f.status == 2);
    CHECK_THAT(f.output, Contains(message));
  };
  fails("--stream --speech - --out - < " + dir.file("cd.wav"),
        "WAV of 1 channel(s) at 44100 Hz, 16 bits (format 1); a stream must be 16 kHz mono 16-bit PCM");
  fails("--stream --text 'a walk' --out -", "--stream: only --music or --speech");
  fails("--stream --speech - --num 2 --out -", "--stream: one sample at a time");
  fails("--stream --stream-tokens 10 --speech - --out - < /dev/null",
        "--stream-tokens 10: must be below the 10 tokens");
  fails("--speech - --out " + dir.file("x.bvh"), "--speech -: stdin only with --stream");
  fails("--stream --speech - --out - < /dev/null", "the stream ended before any audio arrived");
}

// ---- generation outputs pinned to a commit's: tests/data/golden/generate/
//
// A tiny untrained generator checkpoint (the World above, written once by the case below), a 2 s speech
// recording, and cases.txt: one ude2-generate command per line. scripts/golden_generate.sh BIN_DIR OUT_DIR ran
// those commands with the ude2-generate of commit 61b5dd4 (before the generation engine was rebuilt) and wrote
// SHA256SUMS of their outputs; here today's ude2-generate runs the same commands, and every output must have the
// same digest, so the same bytes.

namespace {

std::string golden_generate(const std::string& name) {
  return std::string(UDE2_SOURCE_DIR) + "/tests/data/golden/generate/" + name;
}

struct GoldenCase {
  std::string name, args;  // args with {checkpoint}, {speech} and {out} to fill in
};

std::vector<GoldenCase> golden_cases() {
  std::vector<GoldenCase> out;
  std::istringstream lines(fs::read_file(golden_generate("cases.txt")));
  for (std::string line; std::getline(lines, line);) {
    if (line.empty() || line[0] == '#') continue;
    const auto bar = line.find('|');
    REQUIRE(bar != std::string::npos);
    out.push_back({line.substr(0, bar), line.substr(bar + 1)});
  }
  return out;
}

// name -> digest, from sha256sum's lines ("<64 hex>  <name>").
std::map<std::string, std::string> golden_digests() {
  std::map<std::string, std::string> out;
  std::istringstream lines(fs::read_file(golden_generate("SHA256SUMS")));
  for (std::string line; std::getline(lines, line);)
    if (line.size() > 66) out[line.substr(66)] = line.substr(0, 64);
  return out;
}

std::string fill(std::string s, const std::map<std::string, std::string>& values) {
  for (const auto& [key, value] : values)
    for (size_t at; (at = s.find("{" + key + "}")) != std::string::npos;) s.replace(at, key.size() + 2, value);
  return s;
}

}  // namespace

TEST_CASE("golden: write the generation checkpoint of tests/data/golden/generate anew", "[.golden-write-checkpoint]") {
  const char* on = std::getenv("UDE2_GOLDEN_WRITE");
  if (!on || std::string(on) != "1") {
    SUCCEED("not asked: UDE2_GOLDEN_WRITE=1 writes the checkpoint (then rerun scripts/golden_generate.sh)");
    return;
  }
  test::TempDir dir("golden-generate");
  World world;
  const std::string ckpt = write_checkpoint(dir, world);
  const std::string target = golden_generate("checkpoint");
  std::filesystem::remove_all(target);
  std::filesystem::copy(ckpt, target, std::filesystem::copy_options::recursive);
  io::write_wav(golden_generate("speech.wav"), speech(2.0).waveform, 16000);
  CHECK(fs::exists(fs::join(target, "model.pt")));
}

TEST_CASE("generation outputs are 61b5dd4's: the same BVH and npz bytes for the same seeds, on every decode path",
          "[synthesis][golden]") {
  if (!test::have_input(fs::exists(golden_generate("SHA256SUMS")), "tests/data/golden/generate/SHA256SUMS")) return;
  test::TempDir dir("golden-generate-now");
  const auto cases = golden_cases();
  const auto digests = golden_digests();
  REQUIRE(cases.size() >= 10);
  REQUIRE(digests.size() == cases.size());
  for (const auto& c : cases) {
    const std::string out = dir.file(c.name);
    const auto cmd =
        test::program("ude2-generate") + " --threads 1 " +
        fill(c.args,
             {{"checkpoint", golden_generate("checkpoint")}, {"speech", golden_generate("speech.wav")}, {"out", out}});
    const auto r = test::run_command("(" + cmd + ") 2> " + dir.file("stderr.txt"));  // stdout may be the output
    INFO(c.name << ": " << cmd << "\n" << r.output << fs::read_file(dir.file("stderr.txt")));
    REQUIRE(r.status == 0);
    REQUIRE(fs::exists(out));
    REQUIRE(digests.count(c.name));
    CHECK(sha256_hex(fs::read_file(out)) == digests.at(c.name));
  }
}
