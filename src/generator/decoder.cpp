#include "generator/decoder.h"

#include <torch/torch.h>

#include "core/error.h"

namespace ude2::generator {

namespace nn = torch::nn;

TokenEmbeddingImpl::TokenEmbeddingImpl(const HeadOptions& head, int64_t d_model, bool specials_in_code_space)
    : key_(head.key()), vocabulary_{head.codebook_size}, specials_in_code_space_(specials_in_code_space) {
  // Until a tokenizer's codebook is copied in, random codes of unit scale stand in (tests, benchmarks).
  codebook_ = register_buffer("codebook", torch::randn({head.codebook_size, head.code_dim}));
  specials_ =
      register_parameter("specials", torch::randn({3, specials_in_code_space ? head.code_dim : d_model}) * 0.02);
  project_ = register_module("project", nn::Linear(head.code_dim, d_model));
}

torch::Tensor TokenEmbeddingImpl::forward(const torch::Tensor& ids) {
  const int64_t k = vocabulary_.codebook_size;
  const auto is_motion = ids < k;
  const auto flat_special = (ids - k).clamp_min(0).reshape({-1});
  if (specials_in_code_space_) {
    const auto codes = codebook_.index_select(0, ids.clamp_max(k - 1).reshape({-1}));
    const auto inputs = torch::where(is_motion.reshape({-1, 1}), codes, specials_.index_select(0, flat_special));
    return project_(inputs).view({ids.size(0), ids.size(1), -1});
  }
  const auto motion =
      project_(codebook_.index_select(0, ids.clamp_max(k - 1).reshape({-1}))).view({ids.size(0), ids.size(1), -1});
  const auto special = specials_.index_select(0, flat_special).view({ids.size(0), ids.size(1), -1});
  return torch::where(is_motion.unsqueeze(2), motion, special);
}

void TokenEmbeddingImpl::set_codebook(const torch::Tensor& codes) {
  if (!codes.defined() || codes.sizes() != codebook_.sizes())
    throw UserError("generator head " + quote(key_) + ": codebook must be [" + std::to_string(codebook_.size(0)) +
                    ", " + std::to_string(codebook_.size(1)) + "] (codebook_size, code_dim), got " +
                    (codes.defined() ? std::to_string(codes.size(0)) +
                                           (codes.dim() > 1 ? " x " + std::to_string(codes.size(1)) : "")
                                     : std::string("none")));
  torch::NoGradGuard no_grad;
  codebook_.copy_(codes.detach().to(codebook_.options()));
}

HeadDecoderImpl::HeadDecoderImpl(const HeadOptions& head, const TransformerOptions& t, const DecoderOptions& o) {
  const bool official = o.architecture == "official_gpt";
  embedding = register_module("embedding", TokenEmbedding(head, t.d_model, official));
  layers = register_module("layers", nn::ModuleList());
  const bool cross = o.architecture == "cross_attention";
  for (int64_t i = 0; i < o.head_layers; ++i) layers->push_back(DecoderLayer(t, cross));
  if (t.norm_first) final_norm = register_module("final_norm", nn::LayerNorm(nn::LayerNormOptions({t.d_model})));
  output = register_module("output", nn::Linear(nn::LinearOptions(t.d_model, head.codebook_size + 3).bias(!official)));
}

torch::Tensor alignment_weights(const torch::Tensor& mask, double states_per_token, int64_t start, int64_t t) {
  if (!mask.defined() || mask.dim() != 2 || mask.scalar_type() != torch::kBool)
    throw UserError("alignment_weights: expected a bool mask [B, Tc]");
  if (!(states_per_token > 0)) throw UserError("alignment_weights: states_per_token must be > 0");
  const int64_t b = mask.size(0), tc = mask.size(1);
  const auto opts = torch::TensorOptions(torch::kFloat64).device(mask.device());
  const auto pos = torch::arange(start, start + t, opts).view({1, t, 1});  // token i covers [i, i + 1)
  const auto centre = torch::arange(0, tc, opts).view({1, 1, tc}) / states_per_token;
  const double half = 0.5 / states_per_token;
  auto w = (torch::minimum(pos + 1.0, centre + half) - torch::maximum(pos, centre - half))
               .clamp_min(0.0)
               .expand({b, t, tc}) *
           mask.view({b, 1, tc}).to(torch::kFloat64);
  const auto sum = w.sum(2, /*keepdim=*/true);
  const auto last = (mask.to(torch::kLong).sum(1) - 1).clamp_min(0);  // [B]
  const auto fallback = torch::nn::functional::one_hot(last, tc).to(torch::kFloat64).view({b, 1, tc});
  w = torch::where(sum > 0, w / sum.clamp_min(1e-12), fallback.expand({b, t, tc}));
  return w.to(torch::kFloat32);
}

HierarchicalDecoderImpl::HierarchicalDecoderImpl(const TransformerOptions& t, const DecoderOptions& o,
                                                 const std::vector<HeadOptions>& heads)
    : transformer_(t), options_(o) {
  positions_ = register_parameter("positions", torch::randn({o.max_tokens, t.d_model}) * 0.02);
  if (!o.aligned_domains.empty()) {
    aligned_ = register_module("aligned", nn::Linear(t.d_model, t.d_model));
    aligned_global_ = register_module("aligned_global", nn::Linear(t.d_model, t.d_model));
  }
  if (official()) cond_emb_ = register_module("cond_emb", nn::Linear(t.d_model, t.d_model));
  if (o.infill) infill_type_ = register_parameter("infill", torch::randn({t.d_model}) * 0.02);
  base_ = register_module("base", nn::ModuleList());
  const bool cross = o.architecture == "cross_attention";
  for (int64_t i = 0; i < o.base_layers; ++i) base_->push_back(DecoderLayer(t, cross));
  for (const auto& h : heads)
    heads_.emplace(h.key(), register_module("head_" + h.part + "_" + h.domain, HeadDecoder(h, t, o)));
}

HeadDecoder HierarchicalDecoderImpl::head(const std::string& key) const {
  const auto it = heads_.find(key);
  if (it == heads_.end()) {
    std::string known;
    for (const auto& [k, _] : heads_) known += (known.empty() ? "" : ", ") + k;
    throw UserError("generator: no head " + quote(key) + " (heads: " + known + ")");
  }
  return it->second;
}

torch::Tensor HierarchicalDecoderImpl::prefix_states(const EncoderOutput& memory) {
  if (!official()) return memory.memory;
  const int64_t length = memory.memory.size(1);
  return cond_emb_(memory.memory) + positions_.narrow(0, 0, length).unsqueeze(0);
}

torch::Tensor HierarchicalDecoderImpl::position_terms(const EncoderOutput& memory, int64_t start, int64_t t) {
  const int64_t offset = official() ? memory.memory.size(1) : 0;  // official_gpt: tokens follow the prefix
  torch::Tensor shared = positions_.narrow(0, offset + start, t).unsqueeze(0);
  if (memory.states_per_token > 0) {
    if (aligned_.is_empty())
      throw UserError("generator.decode: a time-aligned condition, but generator.decoder.aligned_domains is empty");
    const int64_t tc = memory.condition_length;
    const auto states = memory.memory.narrow(1, 1, tc);
    const auto w = alignment_weights(memory.real.narrow(1, 1, tc), memory.states_per_token, start, t);
    shared = shared + aligned_(torch::bmm(w.to(states.dtype()), states)) +
             aligned_global_(memory.aggregate).unsqueeze(1);
  }
  return shared;
}

EncoderOutput HierarchicalDecoderImpl::with_suffix(const EncoderOutput& memory, const std::vector<std::string>& keys,
                                                   const std::map<std::string, torch::Tensor>& ids, int64_t start,
                                                   const torch::Tensor& valid) {
  if (!infill_type_.defined())
    throw UserError("in-betweening: this generator was not trained to see the motion after a gap "
                    "(generator.decoder.infill is off; train with it and data.infill_share > 0)");
  if (official()) throw UserError("generator.decoder.infill: not with the official_gpt architecture");
  const int64_t b = memory.memory.size(0);
  torch::Tensor sum;
  int64_t s = -1;
  for (const auto& key : keys) {
    const auto it = ids.find(key);
    if (it == ids.end()) throw UserError("in-betweening: no kept ids for head " + quote(key));
    const auto& t = it->second;
    if (t.dim() != 2 || t.size(0) != b || (s >= 0 && t.size(1) != s))
      throw UserError("in-betweening: kept ids of head " + quote(key) + " must be [" + std::to_string(b) +
                      ", S] with one S for every head");
    s = t.size(1);
    const int64_t k = head(key)->embedding->vocabulary().codebook_size;
    const auto codes = t.to(memory.memory.device(), torch::kLong).clamp(0, k - 1);  // invalid rows are masked
    const auto e = head(key)->embedding->forward(codes);
    sum = sum.defined() ? sum + e : e;
  }
  if (s <= 0) throw UserError("in-betweening: no kept tokens");
  if (start < 0 || start + s > options_.max_tokens)
    throw UserError("in-betweening: kept tokens at positions " + std::to_string(start) + " .. " +
                    std::to_string(start + s - 1) + " are past generator.decoder.max_tokens " +
                    std::to_string(options_.max_tokens));
  const auto rows = sum + position_terms(memory, start, s) + infill_type_.view({1, 1, -1});
  const auto keep = valid.defined() ? valid.to(memory.mask.device(), torch::kBool)
                                    : torch::ones({b, s}, memory.mask.options().dtype(torch::kBool));
  if (keep.dim() != 2 || keep.size(0) != b || keep.size(1) != s)
    throw UserError("in-betweening: valid must be [" + std::to_string(b) + ", " + std::to_string(s) + "]");
  EncoderOutput out = memory;
  out.memory = torch::cat({memory.memory, rows.to(memory.memory.dtype())}, 1);
  out.mask = torch::cat({memory.mask, keep}, 1);
  out.real = torch::cat({memory.real, keep}, 1);
  return out;
}

namespace {

// Each head's input embeddings [B, T, d] of its ids: every key given, [B, T] of one T > 0, ids in its vocabulary.
std::vector<torch::Tensor> embed_inputs(const std::vector<HeadDecoder>& heads, const std::vector<std::string>& keys,
                                        const std::map<std::string, torch::Tensor>& ids, int64_t b) {
  std::vector<torch::Tensor> streams;
  int64_t t = -1;
  for (size_t i = 0; i < keys.size(); ++i) {
    const auto it = ids.find(keys[i]);
    if (it == ids.end()) throw UserError("generator.decode: no token ids for head " + quote(keys[i]));
    const auto& v = it->second;
    if (v.dim() != 2 || v.size(0) != b || (t >= 0 && v.size(1) != t))
      throw UserError("generator.decode: ids of " + quote(keys[i]) + " must be [" + std::to_string(b) +
                      ", T] with the T of the other parts");
    t = v.size(1);
    const int64_t size = heads[i]->embedding->vocabulary().size();
    if (v.numel() > 0 && (v.min().item<int64_t>() < 0 || v.max().item<int64_t>() >= size))
      throw UserError("generator.decode: ids of " + quote(keys[i]) + " must lie in 0 .. " + std::to_string(size - 1));
    HeadDecoder head = heads[i];  // a holder copy: its module is not const
    streams.push_back(head->embedding->forward(v.to(torch::kLong)));
  }
  if (t == 0) throw UserError("generator.decode: no token positions given");
  return streams;
}

// The base decoder's input: own streams, the parts stacked along the batch (rows p * B .. p * B + B - 1 are part
// p), each plus the position terms; joint, their sum plus the position terms.
torch::Tensor stack_streams(std::vector<torch::Tensor> streams, const torch::Tensor& shared, bool own) {
  if (own && streams.size() > 1) {
    for (auto& e : streams) e = e + shared;
    return torch::cat(streams, 0);
  }
  torch::Tensor x = streams.front();
  for (size_t i = 1; i < streams.size(); ++i) x = x + streams[i];
  return x + shared;
}

}  // namespace

HierarchicalDecoderImpl::Prefix HierarchicalDecoderImpl::prefix_of(const EncoderOutput& memory, bool fresh) {
  Prefix pre;
  if (!prefix_lm()) return pre;
  pre.mask = memory.mask;
  const auto used = is_training() ? torch::Tensor() : columns_in_use(memory.mask);
  if (used.defined()) pre.mask = memory.mask.index_select(1, used);
  pre.length = pre.mask.size(1);
  if (fresh) pre.states = used.defined() ? prefix_states(memory).index_select(1, used) : prefix_states(memory);
  return pre;
}

std::map<std::string, torch::Tensor> HierarchicalDecoderImpl::decode(
    const EncoderOutput& memory, const std::vector<std::string>& keys, const std::map<std::string, torch::Tensor>& ids,
    int64_t start, DecoderCache* cache, int64_t outputs) {
  if (keys.empty()) throw UserError("generator.decode: no head keys given");
  const int64_t b = memory.memory.size(0), length = memory.memory.size(1);
  std::vector<HeadDecoder> heads;
  for (const auto& key : keys) heads.push_back(head(key));
  std::vector<torch::Tensor> streams = embed_inputs(heads, keys, ids, b);  // per part [B, T, d]
  const int64_t t = streams.front().size(1);
  const int64_t offset = official() ? length : 0;  // official_gpt's table holds the prefix's positions too
  if (start < 0 || offset + start + t > options_.max_tokens)
    throw UserError("generator.decode: positions " + std::to_string(offset + start) + " .. " +
                    std::to_string(offset + start + t - 1) + " exceed generator.decoder.max_tokens " +
                    std::to_string(options_.max_tokens));
  const int64_t n = own_streams() ? static_cast<int64_t>(streams.size()) : 1;
  const torch::Tensor x = stack_streams(std::move(streams), position_terms(memory, start, t), n > 1);
  const bool fresh = !cache || cache->length == 0;
  const Prefix pre = prefix_of(memory, fresh);
  if (fresh ? start != 0 : cache->length != pre.length + start)
    throw UserError("generator.decode: start " + std::to_string(start) + " does not follow the cached positions");
  if (cache && fresh) {
    cache->base.assign(base_->size(), LayerCache{});
    for (size_t i = 0; i < keys.size(); ++i) cache->heads[keys[i]].assign(heads[i]->layers->size(), LayerCache{});
  }
  const int64_t q_start = fresh ? 0 : cache->length;
  const torch::Tensor h = run_base(memory, pre, x, n, q_start, cache);
  const int64_t k_len = q_start + h.size(1);
  const auto head_allowed = attention_mask(q_start, h.size(1), k_len, pre.length, pre.mask, x.device());
  const auto memory_allowed = memory.mask.view({b, 1, 1, length});
  const int64_t rows = outputs < 0 ? t : std::min(outputs, t);
  std::map<std::string, torch::Tensor> logits;
  for (size_t i = 0; i < keys.size(); ++i) {
    auto hk = n > 1 ? h.narrow(0, static_cast<int64_t>(i) * b, b) : h;
    auto& layers = heads[i]->layers;
    for (size_t l = 0; l < layers->size(); ++l) {
      const bool top = l + 1 == layers->size();  // nobody reads the top layer's other rows: only `rows` queries
      hk = layers[l]->as<DecoderLayer>()->forward(hk, head_allowed, cache ? &cache->heads[keys[i]][l] : nullptr,
                                                  memory.memory, memory_allowed, 1, top ? rows : -1);
    }
    hk = hk.narrow(1, hk.size(1) - rows, rows);
    if (!heads[i]->final_norm.is_empty()) hk = heads[i]->final_norm(hk);
    logits[keys[i]] = heads[i]->output(hk);
  }
  if (cache) cache->length = k_len;
  return logits;
}

torch::Tensor HierarchicalDecoderImpl::run_base(const EncoderOutput& memory, const Prefix& pre, const torch::Tensor& x,
                                                int64_t n, int64_t q_start, DecoderCache* cache) {
  const bool prefix = prefix_lm(), fresh = q_start == 0;
  const int64_t b = memory.memory.size(0), p = pre.length;
  const auto memory_allowed = (n > 1 ? memory.mask.repeat({n, 1}) : memory.mask).view({n * b, 1, 1, -1});
  const auto base_mask = prefix && n > 1 ? pre.mask.repeat({n, 1}) : pre.mask;
  std::vector<LayerCache> local;
  if (!cache && prefix && fresh && n > 1) local.assign(base_->size(), LayerCache{});
  const auto layer_cache = [&](size_t l) { return cache ? &cache->base[l] : local.empty() ? nullptr : &local[l]; };
  if (prefix && fresh && n > 1) {
    // Own streams over one prefix: the prefix attends to itself alone, so its rows are the same in every stream.
    // They run once, their keys/values are repeated for the streams, then the streams' tokens run after them.
    torch::Tensor hp = pre.states.to(x.dtype());
    const auto prefix_allowed = attention_mask(0, p, p, p, pre.mask, x.device());
    for (size_t l = 0; l < base_->size(); ++l)
      hp = base_[l]->as<DecoderLayer>()->forward(hp, prefix_allowed, layer_cache(l), memory.memory, memory_allowed);
    for (size_t l = 0; l < base_->size(); ++l) {
      auto& kv = layer_cache(l)->self;
      kv = {kv.k.repeat({n, 1, 1, 1}), kv.v.repeat({n, 1, 1, 1})};
    }
    torch::Tensor h = x;
    const auto allowed = attention_mask(p, x.size(1), p + x.size(1), p, base_mask, x.device());
    for (size_t l = 0; l < base_->size(); ++l)
      h = base_[l]->as<DecoderLayer>()->forward(h, allowed, layer_cache(l), memory.memory, memory_allowed);
    return torch::cat({hp.repeat({n, 1, 1}), h}, 1);
  }
  // Cross-attention layers project the memory once and repeat its keys/values for the streams.
  torch::Tensor h = prefix && fresh ? torch::cat({pre.states.to(x.dtype()), x}, 1) : x;
  const auto allowed = attention_mask(q_start, h.size(1), q_start + h.size(1), p, base_mask, x.device());
  for (size_t l = 0; l < base_->size(); ++l)
    h = base_[l]->as<DecoderLayer>()->forward(h, allowed, layer_cache(l), memory.memory, memory_allowed,
                                              prefix ? 1 : n);
  return h;
}

}  // namespace ude2::generator
