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
// embedding receives no gradient; without it they are attended like real tokens.
//
// architecture "official" (the released model's EncoderModel, networks/ude/cond_transformer.py of the official
// code, and UDEModel's style_proj): the states are the pretrained encoder's own features (no adapter), projected
// in here: text and music by a bias-free Linear (d_text, d_audio -> d), speech by Conv1d(k4, s2) -> LeakyReLU(0.2)
// -> Conv1d(k4, s2) (d_speech -> speech_hidden -> d, a quarter of the frames); one learned token per modality
// added to its states, one aggregation token per domain in front; speech appends an emotion and a speaker token
// (embedding + their own learned token) when given; a learned pad embedding up to max_length; sinusoidal
// positions pe[t, 2i] = sin(t / 10000^(2i / d)), pe[t, 2i + 1] = cos(...); a post-norm transformer encoder
// (GELU, ff_dim) with the pads masked out of attention and no final norm. The memory the decoders read is
// [style_proj(aggregation state), condition states, ...]; `aggregate` stays the aggregation state itself.
// Parameter names follow the official ones (ude2-data import-official maps them).
#pragma once

#include <cstdint>
#include <map>
#include <string>
#include <vector>

#include <torch/nn/module.h>
#include <torch/nn/modules/container/modulelist.h>
#include <torch/nn/modules/container/sequential.h>
#include <torch/nn/modules/embedding.h>
#include <torch/nn/modules/linear.h>
#include <torch/nn/modules/normalization.h>
#include <torch/nn/pimpl.h>
#include <torch/types.h>

#include "core/config.h"
#include "generator/layers.h"

namespace ude2::generator {

// The official encoder's own widths (architecture "official").
struct OfficialEncoderOptions {
  int64_t d_text = 512;         // text features (CLIP ViT-B/32's last hidden states)
  int64_t d_audio = 256;        // music features (MTR)
  int64_t d_speech = 1024;      // speech features (HuBERT-large)
  int64_t speech_hidden = 512;  // width between s_proj's two convolutions (fixed in the official code)
  int64_t num_emotions = 8;     // emotion embedding rows (`n_emo`; BEAT's 8 emotions)
  int64_t ff_dim = 1024;        // feed-forward width of its transformer (`d_inner`)
};

template <class V>
void describe(V& v, OfficialEncoderOptions& o) {
  v.field("d_text", o.d_text, config::in_range(1, 65536));
  v.field("d_audio", o.d_audio, config::in_range(1, 65536));
  v.field("d_speech", o.d_speech, config::in_range(1, 65536));
  v.field("speech_hidden", o.speech_hidden, config::in_range(1, 65536));
  v.field("num_emotions", o.num_emotions, config::in_range(0, 1 << 16));
  v.field("ff_dim", o.ff_dim, config::in_range(1, 65536));
}

struct ConditionEncoderOptions {
  std::string architecture = "ude2";  // ude2 (above) | official (the released model's encoder; see the file comment)
  int64_t layers = 4;                 // N: transformer encoder layers (paper 8; 0 leaves embeddings + norm)
  int64_t max_length = 256;           // L: positions of [aggregation | condition | auxiliary] (positional table)
  bool fixed_length = true;           // pad every batch to L (paper); false: to the batch's longest sequence
  bool mask_padding = true;           // pads masked out of attention (true) or attended (false, official code)
  std::vector<std::string> domains = {"text", "music", "speech"};  // one modality embedding per domain
  int64_t num_speakers = 0;         // > 0: a speaker id embedding, appended as an auxiliary token (paper b.3)
  OfficialEncoderOptions official;  // architecture "official": its widths
};

template <class V>
void describe(V& v, ConditionEncoderOptions& o) {
  v.field("architecture", o.architecture, config::one_of({"ude2", "official"}));
  v.field("layers", o.layers, config::in_range(0, 64));
  v.field("max_length", o.max_length, config::in_range(2, 1 << 16));
  v.field("fixed_length", o.fixed_length);
  v.field("mask_padding", o.mask_padding);
  v.field("domains", o.domains);
  v.field("num_speakers", o.num_speakers, config::in_range(0, 1 << 20));
  v.section("official", o.official);
}

// One batch of conditions of one domain, as the encoders' adapters give them.
struct ConditionInput {
  torch::Tensor states;   // [B, Tc, d] adapted condition states
  torch::Tensor mask;     // [B, Tc] bool, true = a real state (undefined: all real)
  std::string domain;     // text | music | speech | any domain of the options
  torch::Tensor speaker;  // [B] int64 speaker ids in [0, num_speakers) (undefined: no auxiliary token)
  torch::Tensor emotion;  // [B] int64 emotion ids (architecture "official", speech; undefined: no emotion token)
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
  bool official() const { return options_.architecture == "official"; }

 private:
  void build_official();
  EncoderOutput forward_official(const ConditionInput& input);
  // The official encoder's input sequence of one domain [B, L, d] and its mask [B, L] (`tc`: condition states).
  std::pair<torch::Tensor, torch::Tensor> official_sequence(const ConditionInput& input, int64_t& tc);

  TransformerOptions transformer_;
  ConditionEncoderOptions options_;
  torch::Tensor aggregation_;                      // [d] the aggregation token
  torch::Tensor pad_;                              // [d] the pad embedding
  torch::Tensor positions_;                        // [L, d]
  std::map<std::string, torch::Tensor> modality_;  // domain -> [d] ("modality_<domain>")
  torch::nn::Embedding speaker_{nullptr};
  torch::nn::ModuleList layers_{nullptr};
  torch::nn::LayerNorm final_norm_{nullptr};
  // architecture "official" (names as there)
  std::map<std::string, torch::Tensor> tokens_;  // a_token, t_token, s_token, emo_token, id_token, agg_*_token
  torch::Tensor pad_embedding_, sinusoid_;       // [1, d]; [5000, d] position_enc.positional_encoding
  torch::nn::Linear t_proj_{nullptr}, a_proj_{nullptr}, style_proj_{nullptr};
  torch::nn::Sequential s_proj_{nullptr};
  torch::nn::Embedding emo_emb_{nullptr}, id_emb_{nullptr};
};
TORCH_MODULE(ConditionEncoder);

// Semantic enhancement loss (paper Eq. 4): mean over the batch of 1 - cos(e_c, e_m); e_c, e_m: [B, D].
torch::Tensor semantic_loss(const torch::Tensor& e_c, const torch::Tensor& e_m);

}  // namespace ude2::generator
