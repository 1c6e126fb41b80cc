// Transformer building blocks of the generator, written out (not torch::nn::Transformer*) so that decoding can
// keep a KV cache: multi-head attention over given keys/values (Linear q/k/v/o, scaled dot product, boolean
// masks), an encoder layer (full self-attention + GELU feed-forward) and a decoder layer (causal self-attention,
// optional cross-attention to the condition memory, feed-forward).
//
// Normalisation (TransformerOptions::norm_first):
//   true  (default): pre-norm, x = x + Sublayer(LN(x)); a stack ends with one more LayerNorm. Trains stably from
//         scratch without warm-up tricks, which the synthetic world's short runs need.
//   false: post-norm, x = LN(x + Sublayer(x)), the original Transformer / T5-era layout.
#pragma once

#include <cstdint>
#include <vector>

#include <torch/nn/module.h>
#include <torch/nn/modules/dropout.h>
#include <torch/nn/modules/linear.h>
#include <torch/nn/modules/normalization.h>
#include <torch/nn/pimpl.h>
#include <torch/types.h>

#include "core/config.h"

namespace ude2::generator {

// Width, heads and layout shared by the condition encoder and every decoder layer.
struct TransformerOptions {
  int64_t d_model = 256;   // d: width of every state (the adapters project conditions to it)
  int64_t heads = 4;       // attention heads (must divide d_model)
  int64_t ff_dim = 1024;   // hidden width of the GELU feed-forward block
  double dropout = 0.1;    // dropout on attention weights and sublayer outputs (training only)
  bool norm_first = true;  // pre-norm (true) or post-norm (false); see the file comment
};

template <class V>
void describe(V& v, TransformerOptions& o) {
  v.field("d_model", o.d_model, config::in_range(2, 8192));
  v.field("heads", o.heads, config::in_range(1, 256));
  v.field("ff_dim", o.ff_dim, config::in_range(1, 65536));
  v.field("dropout", o.dropout, config::in_range(0, 0.9));
  v.field("norm_first", o.norm_first);
}

// Keys and values of one attention, split into heads: [B, H, T, d / H] each.
struct KeyValue {
  torch::Tensor k;
  torch::Tensor v;
};

// What one decoder layer keeps between decoding steps.
struct LayerCache {
  KeyValue self;   // keys/values of every position decoded so far (grows by the new positions each call)
  KeyValue cross;  // keys/values of the condition memory (computed at the first call, then reused)
};

class AttentionImpl : public torch::nn::Module {
 public:
  AttentionImpl(int64_t d_model, int64_t heads, double dropout);
  // Keys and values of x [B, T, d].
  KeyValue project(const torch::Tensor& x);
  // Queries from x [B, Tq, d] over `kv` ([B, H, Tk, dh]); `allowed` is a bool mask broadcastable to
  // [B, H, Tq, Tk], true = may attend (undefined: everything). Every query must be allowed one key.
  torch::Tensor forward(const torch::Tensor& x, const KeyValue& kv, const torch::Tensor& allowed);
  int64_t heads() const { return heads_; }
  // The projections (read by the packed decoding path, generator/fast_decode.h).
  const torch::nn::Linear& q() const { return q_; }
  const torch::nn::Linear& k() const { return k_; }
  const torch::nn::Linear& v() const { return v_; }
  const torch::nn::Linear& o() const { return o_; }

 private:
  torch::Tensor split(const torch::Tensor& x) const;  // [B, T, d] -> [B, H, T, dh]
  int64_t heads_;
  int64_t head_dim_;
  torch::nn::Linear q_{nullptr}, k_{nullptr}, v_{nullptr}, o_{nullptr};
  torch::nn::Dropout dropout_{nullptr};
};
TORCH_MODULE(Attention);

// The GELU feed-forward block: Linear(d, ff) -> GELU -> dropout -> Linear(ff, d).
class FeedForwardImpl : public torch::nn::Module {
 public:
  explicit FeedForwardImpl(const TransformerOptions& o);
  torch::Tensor forward(const torch::Tensor& x);
  const torch::nn::Linear& expand() const { return in_; }
  const torch::nn::Linear& project() const { return out_; }

 private:
  torch::nn::Linear in_{nullptr}, out_{nullptr};
  torch::nn::Dropout dropout_{nullptr};
};
TORCH_MODULE(FeedForward);

class EncoderLayerImpl : public torch::nn::Module {
 public:
  explicit EncoderLayerImpl(const TransformerOptions& o);
  // x [B, L, d]; allowed: bool [B, 1, 1, L] key mask (undefined: all keys).
  torch::Tensor forward(const torch::Tensor& x, const torch::Tensor& allowed);

 private:
  bool norm_first_;
  Attention attention_{nullptr};
  FeedForward ff_{nullptr};
  torch::nn::LayerNorm norm1_{nullptr}, norm2_{nullptr};
  torch::nn::Dropout dropout_{nullptr};
};
TORCH_MODULE(EncoderLayer);

class DecoderLayerImpl : public torch::nn::Module {
 public:
  // cross_attention false: the prefix-LM form (the condition is part of the self-attended sequence).
  DecoderLayerImpl(const TransformerOptions& o, bool cross_attention);
  // x [B, T, d]: the new positions. self_allowed: bool [B|1, 1, T, Tk] over the keys (cached ones first, then
  // x's). cache: null (keys/values are x's alone) or the layer's cache, which x's keys/values are appended to
  // and whose cross keys/values are computed once. memory [B, L, d] and memory_allowed [B, 1, 1, L]: the
  // condition (ignored without cross-attention). memory_copies > 1 (own part streams): x's batch is that many
  // copies of memory's B rows, stacked (memory_allowed already is); the cross keys/values are projected once and
  // repeated rather than projected for each copy. query_rows >= 0: only x's last query_rows positions are
  // computed and returned ([B, query_rows, d]); every position still gives its keys/values (the last layer of a
  // stack, whose earlier rows nobody reads). self_allowed may have T rows or query_rows rows.
  torch::Tensor forward(const torch::Tensor& x, const torch::Tensor& self_allowed, LayerCache* cache,
                        const torch::Tensor& memory, const torch::Tensor& memory_allowed, int64_t memory_copies = 1,
                        int64_t query_rows = -1);
  bool has_cross_attention() const { return !cross_.is_empty(); }
  // The parts (read by the packed decoding path, generator/fast_decode.h).
  bool norm_first() const { return norm_first_; }
  const Attention& self_attention() const { return self_; }
  const Attention& cross_attention() const { return cross_; }
  const FeedForward& feed_forward() const { return ff_; }
  const torch::nn::LayerNorm& norm1() const { return norm1_; }
  const torch::nn::LayerNorm& norm2() const { return norm2_; }  // cross-attention only
  const torch::nn::LayerNorm& norm3() const { return norm3_; }

 private:
  // Self-attention of h's last q rows over all of h's keys/values (and the cached ones).
  torch::Tensor self_block(const torch::Tensor& h, const torch::Tensor& allowed, LayerCache* cache, int64_t q);
  torch::Tensor cross_block(const torch::Tensor& h, LayerCache* cache, const torch::Tensor& memory,
                            const torch::Tensor& memory_allowed, int64_t memory_copies);
  bool norm_first_;
  Attention self_{nullptr}, cross_{nullptr};
  FeedForward ff_{nullptr};
  torch::nn::LayerNorm norm1_{nullptr}, norm2_{nullptr}, norm3_{nullptr};
  torch::nn::Dropout dropout_{nullptr};
};
TORCH_MODULE(DecoderLayer);

// The columns of mask [B, L] (bool) that some row allows, as indices [n] (int64), or an undefined tensor when
// every column is allowed somewhere: the only positions a masked attention reads. Rows of a sequence outside
// them change no allowed query's output, so an inference pass may leave them out.
torch::Tensor columns_in_use(const torch::Tensor& mask);

// Which keys each query may attend to, for a sequence [prefix (P positions) | tokens] of which the queries are
// the absolute positions q_start .. q_start + q_len - 1 and the keys 0 .. k_len - 1:
//   a prefix key j < P: allowed when prefix_allowed[b, j] (bool [B, P]; undefined: always);
//   a token key j >= P: allowed for token queries i >= P with j <= i (causal); prefix queries never see tokens.
// Returns bool [B or 1, 1, q_len, k_len]. P = 0 gives the plain causal mask of the cross-attention form.
torch::Tensor attention_mask(int64_t q_start, int64_t q_len, int64_t k_len, int64_t prefix_len,
                             const torch::Tensor& prefix_allowed, torch::Device device);

}  // namespace ude2::generator
