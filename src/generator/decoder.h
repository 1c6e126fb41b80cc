// The hierarchical decoder (paper Eq. 3): a shared base decoder and one head decoder per (part, domain).
//
// Inputs. Each head owns its vocabulary's input embedding: the part's frozen codebook [K, c] (a buffer, set from
// the tokenizer) through a Linear(c, d) for motion ids, and learned vectors for SOS, EOS and PAD (the official
// code's choice). Part streams (decoder.part_streams):
//   "own" (paper Eq. 3, the official code, the paper configs): each part conditions on its own past tokens and the
//     condition only. The shared base decoder runs over every part's stream x^p_i = embed_p(token_p,i) +
//     position_i, the parts stacked along the batch ([P * B, T, d]: one pass, one KV cache of P * B rows), and
//     head p continues from its part's rows.
//   "joint" (ours, the synthetic world's curriculum): the base decoder runs once over
//     x_i = sum over the domain's parts of embed_p(token_p,i) + position_i,
//     so the torso and both hands condition on each other's past tokens, and every head continues that stream.
//     A sum rather than a concatenation keeps the base decoder's input width d whatever the number of parts.
// In both forms adding a part adds a head and an embedding, so a trained base decoder loads unchanged into a model
// with more parts (the paper's plug-in claim). A domain with one part (text, music) computes the same either way.
//
// Layers. Cross-attention form (paper, the default): the base decoder's N layers run causal self-attention over
// the tokens and cross-attention to the condition memory; each head continues the residual stream with its own
// M such layers, a final LayerNorm (pre-norm) and a Linear(d, K + 3) to its vocabulary. Prefix-LM form
// (architecture "prefix_lm", the official code's GPT): no cross-attention; the memory is prefixed to the
// token sequence, prefix positions attend to the real prefix, tokens to the real prefix and causally to tokens.
//
// Official form (architecture "official_gpt", the released model's CrossCondGPT, networks/ude/cross_cond_gpt.py):
// the prefix-LM form with the official code's inputs. The prefix is cond_emb(memory) (a Linear) plus positions
// 0 .. L-1 of the one learned table, token position i takes position L + i of it; a token's input is a Linear
// (the official ids_emb, one copy per head) of its code vector or of one of three learned special vectors in
// code space (the official special_token_embedding); the feed-forward is GELU at transformer.ff_dim (4 d there);
// every head runs its layers over the prefix too, then a final LayerNorm and a bias-free Linear to its K + 3 ids.
//
// Time-aligned condition (decoder.aligned_domains; not in the paper, off by default). Music and speech states
// follow the motion in time, but cross-attention must find, from the content alone, which states belong to the
// token it predicts; with 48 pieces to learn from, it never did (the dances' BAS stayed below that of the ground
// truth under other music). For an aligned domain the input at position i, which predicts motion token i (time
// [i, i + 1) / token_rate s), also gets Linear(d, d) of the mean of the encoder's condition states over that
// span: state j covers [j - 1/2, j + 1/2) / frame_rate s, each weighted by its overlap with the span, padding
// excluded; a token past the real states takes the last one (alignment_weights), and Linear(d, d) of the
// aggregation token's state, the same at every position. Cross-attention stays as it is.
// Positions count from the window's first token, so a long generation's windows (decoder prefix = their
// context, condition = the audio of context and new tokens) line up as training windows do.
//
// Caching. decode() takes the new positions only when given a DecoderCache: self-attention keys/values are
// appended per layer, cross-attention keys/values of the memory computed once per layer; the prefix (prefix-LM)
// runs once at the first call. With own part streams the prefix-LM prefix runs through the base decoder once,
// not once per part: it attends only to itself, so its rows are the same in every stream (the official loop
// computes them for each part; the results agree to rounding, docs/speed.md). A head's top layer computes only
// the rows whose logits are asked for (a step engine: the last).
#pragma once

#include <cstdint>
#include <map>
#include <string>
#include <vector>

#include <torch/nn/module.h>
#include <torch/nn/modules/container/modulelist.h>
#include <torch/nn/modules/linear.h>
#include <torch/nn/modules/normalization.h>
#include <torch/nn/pimpl.h>
#include <torch/types.h>

#include "core/config.h"
#include "generator/condition_encoder.h"
#include "generator/layers.h"
#include "generator/vocabulary.h"

namespace ude2::generator {

// One (part, domain) head: its vocabulary and codebook shape.
struct HeadOptions {
  std::string part = "torso";   // body part (torso, left_hand, right_hand, ...)
  std::string domain = "text";  // condition domain (text, music, speech, ...)
  int64_t codebook_size = 512;  // K of that tokenizer's codebook
  int64_t code_dim = 128;       // c: width of its code vectors
  std::string key() const { return head_key(part, domain); }
};

template <class V>
void describe(V& v, HeadOptions& o) {
  v.field("part", o.part);
  v.field("domain", o.domain);
  v.field("codebook_size", o.codebook_size, config::in_range(1, 1 << 20));
  v.field("code_dim", o.code_dim, config::in_range(1, 1 << 16));
}

struct DecoderOptions {
  std::string architecture = "cross_attention";  // cross_attention (paper) | prefix_lm (ours: the official GPT's
                                                 // masks) | official_gpt (the released model, file comment)
  int64_t base_layers = 3;                       // N: shared base decoder layers (paper 6)
  int64_t head_layers = 1;                       // M: layers of each head decoder (paper 2)
  int64_t max_tokens = 256;                      // longest token sequence, SOS included (positional table)
  std::vector<std::string> aligned_domains;      // domains whose condition states follow the motion in time and
                                                 // are added per token (see the file comment; [] = paper)
  double token_rate = 7.5;                       // motion tokens per second (fps / frames per token), for them
  std::string part_streams = "joint";            // joint: every part reads the sum of all parts' tokens (ours;
                                                 // checkpoints from before the option) | own: each part reads
                                                 // its own past tokens (paper Eq. 3)
  bool infill = false;                           // ours (in-betweening, docs/compose.md): the memory may carry
                                                 // the motion kept after the tokens to generate (with_suffix);
                                                 // adds one learned type vector. Off in the paper configs
};

template <class V>
void describe(V& v, DecoderOptions& o) {
  v.field("architecture", o.architecture, config::one_of({"cross_attention", "prefix_lm", "official_gpt"}));
  v.field("base_layers", o.base_layers, config::in_range(0, 64));
  v.field("head_layers", o.head_layers, config::in_range(0, 64));
  v.field("max_tokens", o.max_tokens, config::in_range(2, 1 << 16));
  v.field("aligned_domains", o.aligned_domains);
  v.field("token_rate", o.token_rate, config::greater_than(0));
  v.field("part_streams", o.part_streams, config::one_of({"own", "joint"}));
  v.field("infill", o.infill);
}

// Weights [B, T, Tc] of the condition states for token positions start .. start + T - 1 (rows sum to 1): state
// j covers [j - 1/2, j + 1/2) / states_per_token tokens, weighted by its overlap with [i, i + 1), states where
// mask [B, Tc] is false excluded; a position past every real state takes the last real one (the first when the
// row has none).
torch::Tensor alignment_weights(const torch::Tensor& mask, double states_per_token, int64_t start, int64_t t);

// Motion-token input embedding of one vocabulary.
class TokenEmbeddingImpl : public torch::nn::Module {
 public:
  // specials_in_code_space: SOS/EOS/PAD are code-width vectors that go through the same Linear as the codes
  // (the official code); otherwise they are learned d-wide inputs.
  TokenEmbeddingImpl(const HeadOptions& head, int64_t d_model, bool specials_in_code_space = false);
  // ids [B, T] in [0, K + 3) -> [B, T, d].
  torch::Tensor forward(const torch::Tensor& ids);
  // Copy the tokenizer's codebook [K, c] in (UserError naming the head for another shape).
  void set_codebook(const torch::Tensor& codes);
  const torch::Tensor& codebook() const { return codebook_; }
  const Vocabulary& vocabulary() const { return vocabulary_; }

 private:
  std::string key_;
  Vocabulary vocabulary_;
  torch::Tensor codebook_;  // [K, c] buffer: frozen, saved with the model
  torch::Tensor specials_;  // [3, d] SOS, EOS, PAD ([3, c] in code space)
  bool specials_in_code_space_ = false;
  torch::nn::Linear project_{nullptr};
};
TORCH_MODULE(TokenEmbedding);

// One head decoder: input embedding of its vocabulary, M decoder layers, output projection.
class HeadDecoderImpl : public torch::nn::Module {
 public:
  HeadDecoderImpl(const HeadOptions& head, const TransformerOptions& t, const DecoderOptions& o);
  TokenEmbedding embedding{nullptr};
  torch::nn::ModuleList layers{nullptr};
  torch::nn::LayerNorm final_norm{nullptr};  // pre-norm only
  torch::nn::Linear output{nullptr};         // d -> K + 3
};
TORCH_MODULE(HeadDecoder);

// What decoding keeps between steps (see the file comment).
struct DecoderCache {
  int64_t length = 0;                                    // positions already in the cache (prefix included)
  std::vector<LayerCache> base;                          // one per base layer
  std::map<std::string, std::vector<LayerCache>> heads;  // head key -> one per head layer
};

class HierarchicalDecoderImpl : public torch::nn::Module {
 public:
  HierarchicalDecoderImpl(const TransformerOptions& t, const DecoderOptions& o, const std::vector<HeadOptions>& heads);

  // Logits per head key [B, T, K + 3] for the token positions start .. start + T - 1, from ids per head key
  // [B, T] (every key of `keys`, the parts of one domain). cache null: start must be 0 and ids the whole
  // sequence; otherwise the cache holds positions 0 .. start - 1 (cache->length counts the prefix too) and is
  // extended. outputs >= 0: the logits of the last `outputs` positions only ([B, outputs, K + 3]; a step engine
  // reads the last one), and the heads' top layers compute only those rows. UserError for missing keys,
  // mismatched shapes, ids outside a vocabulary or too many tokens.
  std::map<std::string, torch::Tensor> decode(const EncoderOutput& memory, const std::vector<std::string>& keys,
                                              const std::map<std::string, torch::Tensor>& ids, int64_t start,
                                              DecoderCache* cache, int64_t outputs = -1);

  // What every part's stream adds at token positions start .. start + t - 1, [1 or B, t, d]: the learned
  // positions and, for a time-aligned condition, its states over each token's span (see the file comment).
  torch::Tensor position_terms(const EncoderOutput& memory, int64_t start, int64_t t);

  // In-betweening (decoder.infill): `memory` with the kept motion after the tokens to generate appended to it, so
  // that every token attends to what it must lead into (cross-attention; the prefix-LM forms read it as prefix).
  // ids per head key of `keys` [B, S] motion codes at token positions start .. start + S - 1 (token 0 is the
  // first after SOS), `valid` [B, S] bool the ones that are kept (undefined: all). A row's kept token is
  //   sum over the keys of embed(ids) + position_terms(start + i) + the learned infill type vector,
  // appended as a memory row that the mask admits where `valid`; the condition states, their alignment and the
  // aggregation are untouched. UserError without decoder.infill, for the official_gpt form, or shapes that differ.
  EncoderOutput with_suffix(const EncoderOutput& memory, const std::vector<std::string>& keys,
                            const std::map<std::string, torch::Tensor>& ids, int64_t start,
                            const torch::Tensor& valid = {});

  HeadDecoder head(const std::string& key) const;  // UserError listing the keys for an unknown one
  size_t num_base_layers() const { return base_->size(); }
  DecoderLayer base_layer(size_t i) const { return DecoderLayer(base_->ptr<DecoderLayerImpl>(i)); }
  bool has_head(const std::string& key) const { return heads_.count(key) > 0; }
  const DecoderOptions& options() const { return options_; }
  bool prefix_lm() const { return options_.architecture != "cross_attention"; }  // prefix_lm or official_gpt
  bool official() const { return options_.architecture == "official_gpt"; }
  // The prefix the base decoder reads (prefix-LM forms): the memory, or cond_emb(memory) + positions 0 .. L-1.
  torch::Tensor prefix_states(const EncoderOutput& memory);
  bool own_streams() const { return options_.part_streams == "own"; }

 private:
  // The base decoder over x [n * B, T, d] (n own streams stacked, or one) from position q_start (0: a fresh
  // pass, which runs the prefix-LM prefix first; once for all streams, its keys/values repeated for each).
  // Returns the new rows [n * B, P + T or T, d] (the prefix's rows first on a fresh prefix-LM pass).
  // The prefix the decoder attends (prefix-LM forms): out of training, only the memory positions that some row
  // may attend (the official encoder pads its memory to max_length; the pads are masked for every query, so
  // leaving them out changes no output). states only on a fresh pass.
  struct Prefix {
    torch::Tensor states;  // [B, P, d]
    torch::Tensor mask;    // [B, P] (undefined for the cross-attention form)
    int64_t length = 0;    // P (0 for the cross-attention form)
  };
  Prefix prefix_of(const EncoderOutput& memory, bool fresh);
  torch::Tensor run_base(const EncoderOutput& memory, const Prefix& prefix, const torch::Tensor& x, int64_t n,
                         int64_t q_start, DecoderCache* cache);
  TransformerOptions transformer_;
  DecoderOptions options_;
  torch::Tensor positions_;                    // [max_tokens, d]
  torch::nn::Linear aligned_{nullptr};         // d -> d, with aligned_domains only: the token's span
  torch::nn::Linear aligned_global_{nullptr};  // d -> d, idem: the aggregation token's state
  torch::nn::Linear cond_emb_{nullptr};        // d -> d, official_gpt only
  torch::Tensor infill_type_;                  // [d], decoder.infill only: marks a kept suffix's memory rows
  torch::nn::ModuleList base_{nullptr};
  std::map<std::string, HeadDecoder> heads_;  // registered as "head_<part>_<domain>"
};
TORCH_MODULE(HierarchicalDecoder);

}  // namespace ude2::generator
