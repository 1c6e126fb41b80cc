// The trainable whole of the unified generator: one modality encoder + adapter per domain it has heads for
// ("encoder_<domain>") and the Generator ("generator"), and loading a trained one with its tokenizers.
//
// A generator checkpoint directory is self-contained:
//   model.pt         the UnifiedModel's parameters and buffers (encoders, adapters, generator, frozen codebooks)
//   config.json      the resolved config (model section: UnifiedOptions below)
//   tokenizers/      the TokenizerSet it was trained with (TokenizerSet::save), one entry per head
//   assets/text/     encoder assets (words.txt: the built-in text encoder's word vocabulary)
// load_generator() needs nothing outside that directory (TorchScript encoders excepted: their files are named
// by path in the config).
#pragma once

#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include <torch/nn/module.h>
#include <torch/nn/pimpl.h>
#include <torch/types.h>

#include "core/config.h"
#include "data/dataset.h"
#include "encoders/encoders.h"
#include "generator/generator.h"
#include "tokenizers/tokenizer.h"

namespace ude2::generator {

// The model section of the "generator" kind.
struct UnifiedOptions {
  std::string kind = "generator";       // model kind
  GeneratorOptions generator;           // condition encoder, decoders, heads, semantic loss
  encoders::EncodersOptions encoders;   // modality encoders + adapters (adapter.d must be generator d_model)
  Json tokenizers = Json::object();     // "part/domain" -> tokenizer run or checkpoint directory (one per head)
  std::string motion_prior;             // run or checkpoint of the frozen motion AE giving e_m ("": none), for
                                        // every domain without an entry in motion_priors
  Json motion_priors = Json::object();  // domain -> the motion AE of that domain's dataset and skeleton (the
                                        // paper's datasets cannot share one: SMPL-X, SMPL 24, BEAT's BVH)
  std::string init_from;                // previous stage's run or checkpoint, loaded by name and shape ("": none)
};

template <class V>
void describe(V& v, UnifiedOptions& o) {
  v.field("kind", o.kind, config::one_of({"generator"}));
  v.section("generator", o.generator);
  v.section("encoders", o.encoders);
  v.field("tokenizers", o.tokenizers);
  v.field("motion_prior", o.motion_prior);
  v.field("motion_priors", o.motion_priors);
  v.field("init_from", o.init_from);
}

// The domains with heads, in the order of generator.heads.
std::vector<std::string> head_domains(const GeneratorOptions& o);

// The motion prior of a domain: motion_priors[domain], else motion_prior ("": none).
std::string motion_prior_of(const UnifiedOptions& o, const std::string& domain);

class UnifiedModelImpl : public torch::nn::Module {
 public:
  // Builds encoder_<domain> for every domain with heads. The built-in text encoder reads its vocabulary from
  // options.encoders.text.vocab when that file exists, else builds it from `training_captions`.
  explicit UnifiedModelImpl(const UnifiedOptions& options, const std::vector<std::string>& training_captions = {});

  // Conditions of one domain -> the generator's input: adapted states [B, T', d] + mask, and speaker ids [B]
  // when the generator has num_speakers > 0 and the domain is speech. `caption`: text paraphrase index, or -1
  // for the encoder's option (random / first). UserError for an unknown domain or a condition of another one.
  ConditionInput encode(const std::vector<const Condition*>& batch, const std::string& domain, int64_t caption = -1);

  encoders::AdaptedEncoder encoder(const std::string& domain) const;  // UserError listing the domains otherwise
  const std::vector<std::string>& domains() const { return domains_; }
  const UnifiedOptions& options() const { return options_; }
  // Encoder assets (the text encoder's word vocabulary) into dir/text/.
  void save_assets(const std::string& dir) const;

  Generator generator{nullptr};

 private:
  UnifiedOptions options_;
  std::vector<std::string> domains_;
  std::map<std::string, encoders::AdaptedEncoder> encoders_;
};
TORCH_MODULE(UnifiedModel);

// A trained generator ready to generate: eval mode, its tokenizers, its config.
struct LoadedGenerator {
  UnifiedModel model{nullptr};
  std::shared_ptr<tokenizers::TokenizerSet> tokenizers;  // one tokenizer per (part, domain) head
  UnifiedOptions options;                                // the model section
  Json config;                                           // the whole resolved config of the run
  std::string checkpoint;                                // the checkpoint directory it came from
  int64_t step = 0;                                      // training step of that checkpoint
  double fps = 30.0;                                     // motion frame rate of the tokenizers
  int64_t factor = 4;                                    // motion frames per token
  std::vector<std::string> domains;                      // domains with heads
};

// A generator from a run directory (its best checkpoint when there is one, else the latest) or a checkpoint
// directory. UserError naming the path for anything that is not a generator checkpoint or lacks its files.
LoadedGenerator load_generator(const std::string& checkpoint_or_run_dir, const std::string& which = "best");

// Copy every parameter and buffer of `from` into the one of `to` with the same name and shape; returns the
// names of `to` that got nothing (new heads, encoders) and those of `from` whose shape differs.
struct TransferReport {
  std::vector<std::string> loaded;
  std::vector<std::string> fresh;       // in `to` only
  std::vector<std::string> mismatched;  // same name, other shape (left as initialised)
};
TransferReport transfer_by_name(torch::nn::Module& from, torch::nn::Module& to);

}  // namespace ude2::generator
