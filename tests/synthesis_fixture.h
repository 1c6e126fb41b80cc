// The tiny generation world of the synthesis and compose tests: untrained tiny tokenizers on SMPL-X, a tiny
// generator whose heads read their codebooks, a condition encoder from a waveform's loudness, and a checkpoint
// of it that ude2-generate loads.
#pragma once

#include <algorithm>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include <torch/torch.h>

#include "core/checkpoint.h"
#include "core/fs.h"
#include "generator/generator.h"
#include "generator/synthesis.h"
#include "generator/unified.h"
#include "helpers.h"
#include "motion/parts.h"
#include "motion/skeleton.h"

namespace ude2::test {

using namespace ude2::generator;

constexpr int64_t kCodes = 64, kCodeDim = 16, kWidth = 32;

inline GeneratorOptions tiny_generator(std::vector<HeadOptions> heads, int64_t max_tokens = 32) {
  GeneratorOptions o;
  o.transformer.d_model = kWidth;
  o.transformer.heads = 4;
  o.transformer.ff_dim = 64;
  o.transformer.dropout = 0.0;
  o.encoder.layers = 1;
  o.encoder.max_length = 128;
  o.encoder.num_speakers = 3;
  o.decoder.base_layers = 1;
  o.decoder.head_layers = 1;
  o.decoder.max_tokens = max_tokens;
  o.heads = std::move(heads);
  return o;
}

inline tokenizers::VqVaeOptions tiny_vqvae() {
  tokenizers::VqVaeOptions o;
  o.input_dim = 0;  // from the part
  o.width = 32;
  o.res_blocks = 1;
  o.refiner_channels = {16, 32, 64};
  o.quantizer.codebook_size = kCodes;
  o.quantizer.dim = kCodeDim;
  o.quantizer.usage_window = 4;
  return o;
}

// Untrained tiny tokenizers for torso/text and the three speech parts on SMPL-X, normalisers fitted on random
// clips, codebooks spread out (N(0, 1)) so that different codes decode to visibly different motion; a tiny
// untrained generator whose heads read those codebooks; a condition encoder that turns a waveform into one
// state per 4 motion frames (chunk mean, deviation and peak through a fixed projection).
struct World {
  tokenizers::TokenizerSet set;
  SynthesisModel model;
  Skeleton skeleton = smplx55();

  // with_music: a torso/music head too (compose tests), drawn after the others so the rest stays as it was.
  explicit World(bool with_music = false) {
    torch::manual_seed(5);
    const auto parts = default_parts(skeleton);
    std::vector<HeadOptions> heads;
    const auto train = test::random_clip(skeleton, 160, 3, 30.0, 0.3, 0.02);
    std::vector<std::pair<std::string, std::string>> pairs = {
        {"torso", "text"}, {"torso", "speech"}, {"left_hand", "speech"}, {"right_hand", "speech"}};
    if (with_music) pairs.emplace_back("torso", "music");
    for (const auto& [part_name, domain] : pairs) {
      const std::string wanted = part_name;  // a lambda cannot capture a structured binding before C++20 (clang)
      const auto spec = *std::find_if(parts.begin(), parts.end(), [&](const PartSpec& p) { return p.name == wanted; });
      auto tok = std::make_unique<tokenizers::Tokenizer>(spec, domain, skeleton, 30.0, tiny_vqvae());
      tok->fit_normalizers({tok->raw_input(train)});
      tok->model()->eval();
      {
        torch::NoGradGuard no_grad;
        tok->model()->quantizer()->codebook().copy_(torch::randn({kCodes, kCodeDim}));
      }
      heads.push_back({part_name, domain, kCodes, kCodeDim});
      set.add(std::move(tok));
    }
    model.generator = Generator(tiny_generator(heads, 96));
    for (const auto& h : heads)
      model.generator->set_codebook(h.part, h.domain, set.at(h.part, h.domain).model()->quantizer()->codebook());
    model.tokenizers = &set;
    model.fps = 30.0;
    model.frames_per_token = 4;
    const auto projection = torch::randn({3, kWidth});
    const auto text_states = torch::randn({1, 6, kWidth});
    model.encode = [projection, text_states](const Condition& c, const std::string& domain) {
      ConditionInput in;
      in.domain = domain;
      if (domain == "text") {
        in.states = text_states * static_cast<double>(c.captions.at(0).text.size() % 7 + 1);
      } else {
        const int64_t chunk = 16000 * 4 / 30;
        const int64_t n = (c.waveform.size(0) + chunk - 1) / chunk;
        auto padded = torch::zeros({n * chunk});
        padded.narrow(0, 0, c.waveform.size(0)).copy_(c.waveform);
        const auto frames = padded.reshape({n, chunk});
        const auto features = torch::stack({frames.mean(1), frames.std(1), frames.abs().amax(1)}, 1);
        in.states = torch::tanh(features.matmul(projection) * 3.0).unsqueeze(0);
      }
      in.mask = torch::ones({1, in.states.size(1)}, torch::kBool);
      if (c.speaker >= 0) in.speaker = torch::full({1}, c.speaker, torch::kLong);
      return in;
    };
  }
};

// `seconds` of "speech": a tone whose loudness follows a syllable-like envelope.
inline Condition speech(double seconds, int64_t speaker = 1) {
  Condition c;
  c.domain = Domain::speech;
  c.speaker = speaker;
  const auto t = torch::arange(static_cast<int64_t>(seconds * 16000), torch::kDouble) / 16000.0;
  c.waveform = (torch::sin(t * 2 * M_PI * 180.0) * (0.5 + 0.5 * torch::sin(t * 2 * M_PI * 3.0))).to(torch::kFloat);
  return c;
}

inline std::string write_checkpoint(const test::TempDir& dir, World& world) {
  using namespace ude2::generator;
  UnifiedOptions u;
  u.generator = world.model.generator->options();
  for (auto* t : {&u.encoders.text.transformer, &u.encoders.speech.transformer, &u.encoders.music.transformer}) {
    t->d_model = 32;
    t->layers = 1;
    t->heads = 2;
    t->ff_dim = 64;
    t->dropout = 0.0;
  }
  u.encoders.adapter.d = kWidth;
  u.generator.encoder.domains = {"text", "speech"};
  for (const auto& h : u.generator.heads)
    if (h.domain == "music" && u.generator.encoder.domains.size() == 2) u.generator.encoder.domains.push_back("music");
  torch::manual_seed(4);
  UnifiedModel model(u, std::vector<std::string>{"a person walks forward", "a person waves"});
  for (const auto& h : u.generator.heads)
    model->generator->set_codebook(h.part, h.domain, world.set.at(h.part, h.domain).model()->quantizer()->codebook());
  const std::string ckpt = dir.file("run/checkpoints/step-00000005");
  fs::make_directories(ckpt);
  save_module(*model, fs::join(ckpt, "model.pt"));
  model->save_assets(fs::join(ckpt, "assets"));
  world.set.save(fs::join(ckpt, "tokenizers"));
  Json config;
  config["model"] = config::to_json(u);
  config["sample"] = {{"kind", "semantic_aware"}, {"top_k", 20}, {"window_frames", 40}, {"context_tokens", 4}};
  fs::write_file_atomic(fs::join(ckpt, "config.json"), config.dump(2));
  CheckpointState state;
  state.kind = "generator";
  state.step = 5;
  fs::write_file_atomic(fs::join(ckpt, "state.json"), to_json(state).dump(2));
  return ckpt;
}

}  // namespace ude2::test
