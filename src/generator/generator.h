// The unified generator (paper section 3.2, Eq. 3-5): condition encoder + hierarchical decoder with one head per
// (part, domain), the training losses (next-token cross-entropy with PAD ignored, semantic enhancement) and
// autoregressive generation with greedy / top-k / top-p / semantic-aware sampling and a KV cache.
//
// A batch is one domain: its condition goes through the shared encoder, and the base decoder reads the sum of
// the token embeddings of that domain's parts (the heads whose domain it is, in the order of `heads`; the first
// is the lead part, whose EOS ends a row). Adding a domain or a part is an entry in `heads` (and the domain in
// `encoder.domains`); parameters are named per head ("decoder.head_<part>_<domain>.*") and per domain
// ("encoder.modality_<domain>"), so a trained model's parameters load by name into one with more heads, and a
// batch of one domain gives no gradient to another domain's head. For that head to stay bit-identical the
// training step must clear gradients with model->zero_grad(/*set_to_none=*/true): LibTorch's
// optimizer.zero_grad() leaves zero-filled gradients, and Adam's momentum and weight decay still move
// parameters whose gradient is zero, while it skips those whose gradient is undefined.
//
// Scales: the defaults are small for the synthetic world (d 256, 4 heads, FF 1024, encoder 4, base 3, head 1
// layers); paper_scale_options() is the paper's (d 512, 8 heads, FF 1024, encoder 8, base 6, head 2).
#pragma once

#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include <torch/nn/module.h>
#include <torch/nn/modules/linear.h>
#include <torch/nn/pimpl.h>
#include <torch/types.h>

#include "core/config.h"
#include "generator/condition_encoder.h"
#include "generator/decode.h"
#include "generator/decoder.h"
#include "generator/layers.h"
#include "generator/linear_backend.h"
#include "generator/sampling.h"
#include "generator/vocabulary.h"

namespace ude2::generator {

struct SemanticOptions {
  double weight = 1.0;                 // weight of L_sem (Eq. 4) in the total loss (0: off)
  std::string source = "aggregation";  // e_c: aggregation (the aggregation token's state, official) | mean (paper)
  int64_t motion_dim = 0;              // width of e_m (the motion AE's); 0 or d_model: e_c as is, else Linear(d, it)
};

template <class V>
void describe(V& v, SemanticOptions& o) {
  v.field("weight", o.weight, config::at_least(0));
  v.field("source", o.source, config::one_of({"aggregation", "mean"}));
  v.field("motion_dim", o.motion_dim, config::in_range(0, 65536));
}

// The synthetic world's heads: torso for text, music and speech (K 512), both hands for speech (K 256); codes 128-D.
std::vector<HeadOptions> synthetic_heads();

struct GeneratorOptions {
  TransformerOptions transformer;                      // d, heads, FF, dropout, pre/post-norm (encoder and decoders)
  ConditionEncoderOptions encoder;                     // condition encoder
  DecoderOptions decoder;                              // base decoder, head depth, architecture
  std::vector<HeadOptions> heads = synthetic_heads();  // one head decoder per (part, domain)
  SemanticOptions semantic;                            // semantic enhancement loss
};

template <class V>
void describe(V& v, GeneratorOptions& o) {
  v.section("transformer", o.transformer);
  v.section("encoder", o.encoder);
  v.section("decoder", o.decoder);
  v.sections("heads", o.heads);
  v.section("semantic", o.semantic);
}

// The paper's scale: d 512, 8 heads, FF 1024, 8 + 6 + 2 layers; torso K 1024 x 512, hands K 512 x 512 (REFERENCE
// sections 3-4), the synthetic heads' (part, domain) pairs.
GeneratorOptions paper_scale_options();

// Cross-field rules; UserError naming the key ("generator.heads[2].domain: ...").
void check(const GeneratorOptions& o);

// One generation: how it decodes, and what it generates.
struct GenerateOptions : DecodeOptions {
  int64_t length = 0;  // exactly this many tokens per part, EOS never allowed (music, speech: duration * fps /
                       // downsampling); 0: until the lead part's EOS (min_tokens, max_tokens)
  // Decoder seed after SOS (long generation: the previous window's last tokens): part -> [B, P] motion ids,
  // every part of the domain, the same P; empty: none. The cache is primed with SOS + prefix in one pass; the
  // result holds only the tokens generated after it, and P + length (or P + max_tokens) <= decoder.max_tokens.
  std::map<std::string, torch::Tensor> prefix;
  bool sos = true;               // false: the prefix alone starts the decoder's sequence, no SOS before it (the
                                 // official loop's sliding window); needs a prefix
  bool stop_on_special = false;  // once EOS may end a row, any special token of the lead part does, SOS and PAD too
                                 // (the official text loop stops at the first special token it draws)
  // Kept tokens (edits, part-routed generation; docs/compose.md): part -> [B, steps] ids, -1 where the step is
  // drawn and a motion code where it is imposed. An imposed token is what the step feeds back, so the other
  // parts read it where the part streams are joint (with own streams a part reads only its own). Parts not
  // named are drawn throughout.
  std::map<std::string, torch::Tensor> forced;
  // Kept motion after the generated tokens (in-betweening; decoder.infill): part -> [B, S] motion codes of every
  // part of the domain at the token positions right after the last generated one (decoder.with_suffix).
  std::map<std::string, torch::Tensor> suffix;
};

template <class V>
void describe(V& v, GenerateOptions& o) {
  describe(v, static_cast<DecodeOptions&>(o));
  v.field("length", o.length, config::in_range(0, 1 << 16));
}

struct GeneratorOutput {
  EncoderOutput encoder;                        // memory, masks, aggregation and mean states
  std::string domain;                           // the batch's domain
  std::map<std::string, torch::Tensor> logits;  // part -> [B, T, K + 3]
};

struct GeneratorLosses {
  torch::Tensor total;                            // token + semantic.weight * semantic
  torch::Tensor token;                            // mean over the parts of their cross-entropy
  std::map<std::string, torch::Tensor> per_part;  // part -> next-token cross-entropy (PAD ignored)
  torch::Tensor semantic;                         // Eq. 4 (zero without a motion embedding)
};

struct GenerateResult {
  std::map<std::string, torch::Tensor> ids;  // part -> [B, T] motion ids; PAD after a row's end (prefix excluded)
  torch::Tensor lengths;                     // [B] int64 tokens per row (the same for every part; prefix excluded)
  DecodePath path;                           // what ran
};

// Next-token cross-entropy of logits [B, T, V] against target [B, T], positions whose target is `pad` ignored
// (zero, still differentiable, when every position is PAD).
torch::Tensor token_loss(const torch::Tensor& logits, const torch::Tensor& target, int64_t pad);

class GeneratorImpl : public torch::nn::Module {
 public:
  explicit GeneratorImpl(GeneratorOptions options);  // validates

  // Teacher-forced logits: input ids per part [B, T] of the condition's domain (every part of it). `suffix`
  // (in-betweening training; decoder.infill): ids per part [B, T] at token positions 0 .. T-1 and `suffix_valid`
  // [B, T] the ones each row keeps after its gap, appended to the memory (HierarchicalDecoderImpl::with_suffix).
  GeneratorOutput forward(const ConditionInput& condition, const std::map<std::string, torch::Tensor>& input,
                          const std::map<std::string, torch::Tensor>& suffix = {},
                          const torch::Tensor& suffix_valid = {});
  // Losses of a forward: targets per part [B, T]; motion_embedding e_m [B, motion_dim] of the frozen motion
  // AE, or undefined (no semantic term).
  GeneratorLosses losses(const GeneratorOutput& out, const std::map<std::string, torch::Tensor>& target,
                         const torch::Tensor& motion_embedding = {});
  // The condition encoder's output, with the time alignment of decoder.aligned_domains (UserError for an
  // aligned domain whose condition has no frame rate).
  EncoderOutput encode(const ConditionInput& condition);
  // encode() as generate() runs it: the Linear layers through o.encoder_linear's backend where it is not blas (on
  // the CPU in float32, out of training; linear_backend.h), its packed weights kept until a weight changes.
  EncoderOutput encode_for_generation(const ConditionInput& condition, const DecodeOptions& o);
  // e_c of Eq. 4 (semantic.source, projected to semantic.motion_dim where that differs from d).
  torch::Tensor condition_embedding(const EncoderOutput& encoded);
  // Autoregressive generation in eval mode under NoGradGuard (the training mode is restored after).
  GenerateResult generate(const ConditionInput& condition, const GenerateOptions& options);

  // The parts of a domain in head order (UserError listing the domains with heads for another).
  std::vector<std::string> parts(const std::string& domain) const;
  Vocabulary vocabulary(const std::string& part, const std::string& domain) const;
  // Copy a tokenizer's codebook [K, c] into the (part, domain) head's frozen input embedding.
  void set_codebook(const std::string& part, const std::string& domain, const torch::Tensor& codes);

  const GeneratorOptions& options() const { return options_; }
  ConditionEncoder encoder{nullptr};
  HierarchicalDecoder decoder{nullptr};

 private:
  std::vector<std::string> keys(const std::string& domain) const;
  std::map<std::string, torch::Tensor> by_key(const std::string& domain,
                                              const std::map<std::string, torch::Tensor>& by_part,
                                              const char* what) const;
  // generate()'s prefix, checked: per head (key order) [B, P] int64 motion codes of one P; empty without one.
  std::vector<torch::Tensor> checked_prefix(const std::string& domain,
                                            const std::map<std::string, torch::Tensor>& prefix) const;
  // generate()'s kept tokens, checked: per head (key order) [B, steps] int64 on the CPU, or undefined.
  std::vector<torch::Tensor> checked_forced(const std::string& domain,
                                            const std::map<std::string, torch::Tensor>& forced,
                                            const std::vector<HeadDecoder>& heads, int64_t b, int64_t steps) const;
  GeneratorOptions options_;
  torch::nn::Linear semantic_projection_{nullptr};
  PackedWeightCache packed_;  // packed decoding's weights, by format and domain
  std::map<LinearBackend, std::shared_ptr<LinearPack>> encoder_packs_;  // sample.encoder_linear's packed weights
};
TORCH_MODULE(Generator);

}  // namespace ude2::generator
