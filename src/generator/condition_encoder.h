// The condition encoder (paper Fig. 2 b.1/b.3, section 3.2; REFERENCE section 4): the adapted condition states
// of one domain become the memory the decoders read.
//
//   sequence = [aggregation token | condition states (Tc) | auxiliary tokens (speaker id, optional) | pad ...]
//   x = sequence + modality embedding (one learned vector per domain, added at every position)
//                + positional embedding (learned, max_length positions)
//   memory = N-layer transformer encoder (full attention) of x, with a final LayerNorm in the pre-norm layout.
//
// Condition positions whose mask is false and the tail up to the padded length hold a learned pad embedding.
// With mask_padding (default) pads are masked out of every attention, so they change nothing and their
// embedding receives no gradient; without it they are attended like real tokens (the official code's form).
#pragma once

#include <cstdint>
#include <map>
#include <string>
#include <vector>

#include <torch/nn/module.h>
#include <torch/nn/modules/container/modulelist.h>
#include <torch/nn/modules/embedding.h>
#include <torch/nn/modules/normalization.h>
#include <torch/nn/pimpl.h>
#include <torch/types.h>

#include "core/config.h"
#include "generator/layers.h"

namespace ude2::generator {

struct ConditionEncoderOptions {
  int64_t layers = 4;        // N: transformer encoder layers (paper 8; 0 leaves embeddings + norm)
  int64_t max_length = 256;  // L: positions of [aggregation | condition | auxiliary] (positional table)
  bool fixed_length = true;  // pad every batch to L (paper); false: to the batch's longest sequence
  bool mask_padding = true;  // pads masked out of attention (true) or attended (false, official code)
  std::vector<std::string> domains = {"text", "music", "speech"};  // one modality embedding per domain
  int64_t num_speakers = 0;  // > 0: a speaker id embedding, appended as an auxiliary token (paper b.3)
};

template <class V>
void describe(V& v, ConditionEncoderOptions& o) {
  v.field("layers", o.layers, config::in_range(0, 64));
  v.field("max_length", o.max_length, config::in_range(2, 1 << 16));
  v.field("fixed_length", o.fixed_length);
  v.field("mask_padding", o.mask_padding);
  v.field("domains", o.domains);
  v.field("num_speakers", o.num_speakers, config::in_range(0, 1 << 20));
}

// One batch of conditions of one domain, as the encoders' adapters give them.
struct ConditionInput {
  torch::Tensor states;   // [B, Tc, d] adapted condition states
  torch::Tensor mask;     // [B, Tc] bool, true = a real state (undefined: all real)
  std::string domain;     // text | music | speech | any domain of the options
  torch::Tensor speaker;  // [B] int64 speaker ids in [0, num_speakers) (undefined: no auxiliary token)
  double frame_rate = 0;  // states per second when state t is the condition around t / frame_rate s (audio; the
                          // encoder's frame_rate()); 0: the states do not follow time (text)
};

struct EncoderOutput {
  torch::Tensor memory;          // [B, L, d] encoder states
  torch::Tensor mask;            // [B, L] bool: positions the decoders may attend (real ones; all with !mask_padding)
  torch::Tensor real;            // [B, L] bool: aggregation, real condition states and auxiliary tokens
  torch::Tensor aggregate;       // [B, d] state of the aggregation token (e_c of the official code)
  torch::Tensor mean;            // [B, d] mean state over the real condition positions (e_c of the paper, Eq. 4)
  int64_t condition_length = 0;  // Tc: the condition states sit at memory positions 1 .. Tc
  double states_per_token = 0;   // > 0: the decoder adds each token's time-aligned condition states (set by the
                                 // Generator for decoder.aligned_domains: frame_rate / decoder.token_rate)
};

class ConditionEncoderImpl : public torch::nn::Module {
 public:
  ConditionEncoderImpl(const TransformerOptions& t, const ConditionEncoderOptions& o);
  // UserError naming the field for a wrong shape, dtype, unknown domain, speaker out of range or a sequence
  // longer than max_length.
  EncoderOutput forward(const ConditionInput& input);
  const ConditionEncoderOptions& options() const { return options_; }

 private:
  TransformerOptions transformer_;
  ConditionEncoderOptions options_;
  torch::Tensor aggregation_;                      // [d] the aggregation token
  torch::Tensor pad_;                              // [d] the pad embedding
  torch::Tensor positions_;                        // [L, d]
  std::map<std::string, torch::Tensor> modality_;  // domain -> [d] ("modality_<domain>")
  torch::nn::Embedding speaker_{nullptr};
  torch::nn::ModuleList layers_{nullptr};
  torch::nn::LayerNorm final_norm_{nullptr};
};
TORCH_MODULE(ConditionEncoder);

// Semantic enhancement loss (paper Eq. 4): mean over the batch of 1 - cos(e_c, e_m); e_c, e_m: [B, D].
torch::Tensor semantic_loss(const torch::Tensor& e_c, const torch::Tensor& e_m);

}  // namespace ude2::generator
