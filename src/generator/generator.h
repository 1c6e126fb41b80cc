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
#include "generator/decoder.h"
#include "generator/layers.h"
#include "generator/sampling.h"
#include "generator/vocabulary.h"

namespace ude2::generator {

struct PackedDecoder;  // generator/fast_decode.h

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
  TransformerOptions transformer;            // d, heads, FF, dropout, pre/post-norm (encoder and decoders)
  ConditionEncoderOptions encoder;           // condition encoder
  DecoderOptions decoder;                    // base decoder, head depth, architecture
  std::vector<HeadOptions> heads = synthetic_heads();  // one head decoder per (part, domain)
  SemanticOptions semantic;                  // semantic enhancement loss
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

struct GenerateOptions {
  SamplingOptions sampling;  // how each step picks its tokens
  int64_t length = 0;        // exactly this many tokens per part, EOS never allowed (music, speech: duration
                             // * fps / downsampling); 0: until the lead part's EOS
  int64_t max_tokens = 0;    // with length 0: at most this many (0: decoder.max_tokens)
  int64_t min_tokens = 1;    // with length 0: EOS not allowed before this many tokens
  bool use_cache = true;     // KV cache (false: every step re-runs the whole sequence; same tokens)
  bool fast = true;          // with the cache on the CPU: per-token steps by packed decoding
                             // (generator/fast_decode.h); false: through the LibTorch modules
  std::string weights = "fp32";  // packed decoding's weights: fp32 (same function) | fp16 | int8
  int64_t seed = 1;          // seeds the std::mt19937_64 of the draws: same seed, same tokens
  // Decoder seed after SOS (long generation: the previous window's last tokens): part -> [B, P] motion ids,
  // every part of the domain, the same P; empty: none. The cache is primed with SOS + prefix in one pass; the
  // result holds only the tokens generated after it, and P + length (or P + max_tokens) <= decoder.max_tokens.
  std::map<std::string, torch::Tensor> prefix;
};

template <class V>
void describe(V& v, GenerateOptions& o) {
  v.section("sampling", o.sampling);
  v.field("length", o.length, config::in_range(0, 1 << 16));
  v.field("max_tokens", o.max_tokens, config::in_range(0, 1 << 16));
  v.field("min_tokens", o.min_tokens, config::in_range(0, 1 << 16));
  v.field("use_cache", o.use_cache);
  v.field("fast", o.fast);
  v.field("weights", o.weights, config::one_of({"fp32", "fp16", "int8"}));
  v.field("seed", o.seed, config::at_least(0));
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

// The path a generation's token steps ran, resolved once from the options, the decoder and the device (as
// CTranslate2 resolves its compute type): printed with every generation and every table row.
struct DecodePath {
  std::string engine = "packed";  // packed (generator/fast_decode.h) | modules (LibTorch modules, KV cache) |
                                  // recompute (no cache: every step re-reads the whole sequence)
  std::string weights = "fp32";   // the token steps' weights: fp32 | fp16 | int8 (only packed runs reduced ones)
  std::string note;               // why the engine is not the one the options asked for ("" when it is)
  std::string label() const;      // "packed int8", "modules fp32 (prefix_lm: no packed decoding)"
};

// UserError for reduced weights (fp16 or int8: always an explicit request) where they cannot run: without the
// cache, with fast = false, on the prefix_lm decoder, off the CPU, or on a condition memory that is not float32.
// An implicit fallback (fast = true, the default, where packed decoding cannot run) is logged once per reason
// and named in `note`. `steps` tokens per part are to be generated: with one, only the first pass runs.
DecodePath resolve_decode_path(const GenerateOptions& o, const HierarchicalDecoderImpl& decoder,
                               const torch::Device& device, torch::ScalarType memory_type, int64_t steps);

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

  // Teacher-forced logits: input ids per part [B, T] of the condition's domain (every part of it).
  GeneratorOutput forward(const ConditionInput& condition, const std::map<std::string, torch::Tensor>& input);
  // Losses of a forward: targets per part [B, T]; motion_embedding e_m [B, motion_dim] of the frozen motion
  // AE, or undefined (no semantic term).
  GeneratorLosses losses(const GeneratorOutput& out, const std::map<std::string, torch::Tensor>& target,
                         const torch::Tensor& motion_embedding = {});
  // The condition encoder's output, with the time alignment of decoder.aligned_domains (UserError for an
  // aligned domain whose condition has no frame rate).
  EncoderOutput encode(const ConditionInput& condition);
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
  std::map<std::string, torch::Tensor> by_key(const std::string& domain, const std::map<std::string, torch::Tensor>& by_part,
                                              const char* what) const;
  GeneratorOptions options_;
  torch::nn::Linear semantic_projection_{nullptr};
  // Packed decoders by "<domain>/<weights>", rebuilt when a weight they read has changed.
  std::map<std::string, std::shared_ptr<PackedDecoder>> packed_;
};
TORCH_MODULE(Generator);

}  // namespace ude2::generator
