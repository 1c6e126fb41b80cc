#include "generator/generator.h"

#include <algorithm>
#include <random>
#include <mutex>
#include <set>

#include <torch/torch.h>

#include "core/error.h"
#include "core/log.h"
#include "generator/fast_decode.h"

namespace ude2::generator {

std::vector<HeadOptions> synthetic_heads() {
  return {{"torso", "text", 512, 128},
          {"torso", "music", 512, 128},
          {"torso", "speech", 512, 128},
          {"left_hand", "speech", 256, 128},
          {"right_hand", "speech", 256, 128}};
}

GeneratorOptions paper_scale_options() {
  GeneratorOptions o;
  o.transformer.d_model = 512;
  o.transformer.heads = 8;
  o.transformer.ff_dim = 1024;
  o.encoder.layers = 8;
  o.encoder.max_length = 512;
  o.decoder.base_layers = 6;
  o.decoder.head_layers = 2;
  o.decoder.max_tokens = 512;
  o.decoder.part_streams = "own";
  o.heads = {{"torso", "text", 1024, 512},
             {"torso", "music", 1024, 512},
             {"torso", "speech", 1024, 512},
             {"left_hand", "speech", 512, 512},
             {"right_hand", "speech", 512, 512}};
  return o;
}

void check(const GeneratorOptions& o) {
  const auto& t = o.transformer;
  if (t.d_model % t.heads != 0)
    throw UserError("generator.transformer.heads: " + std::to_string(t.heads) + " must divide d_model " +
                    std::to_string(t.d_model));
  if (o.heads.empty()) throw UserError("generator.heads: at least one (part, domain) head is needed");
  const std::set<std::string> domains(o.encoder.domains.begin(), o.encoder.domains.end());
  if (domains.size() != o.encoder.domains.size())
    throw UserError("generator.encoder.domains: a domain is listed twice");
  std::set<std::string> keys, names;
  for (size_t i = 0; i < o.heads.size(); ++i) {
    const auto& h = o.heads[i];
    const std::string at = "generator.heads[" + std::to_string(i) + "]";
    if (h.part.empty() || h.domain.empty()) throw UserError(at + ": part and domain must not be empty");
    for (const auto& s : {h.part, h.domain})
      if (s.find_first_of("./ ") != std::string::npos)
        throw UserError(at + ": " + quote(s) + " may not contain '.', '/' or spaces");
    if (!domains.count(h.domain)) {
      std::string list;
      for (const auto& d : o.encoder.domains) list += (list.empty() ? "" : ", ") + d;
      throw UserError(at + ".domain: " + quote(h.domain) + " is not in generator.encoder.domains (" + list + ")");
    }
    if (!keys.insert(h.key()).second) throw UserError(at + ": a second head for " + quote(h.key()));
    if (!names.insert(h.part + "_" + h.domain).second)
      throw UserError(at + ": " + quote(h.key()) + " has the parameter name of another head");
  }
  std::set<std::string> aligned;
  for (size_t i = 0; i < o.decoder.aligned_domains.size(); ++i) {
    const auto& d = o.decoder.aligned_domains[i];
    if (!domains.count(d))
      throw UserError("generator.decoder.aligned_domains[" + std::to_string(i) + "]: " + quote(d) +
                      " is not in generator.encoder.domains");
    if (!aligned.insert(d).second) throw UserError("generator.decoder.aligned_domains: " + quote(d) + " is listed twice");
  }
}

torch::Tensor token_loss(const torch::Tensor& logits, const torch::Tensor& target, int64_t pad) {
  if (logits.dim() != 3 || target.dim() != 2 || logits.size(0) != target.size(0) || logits.size(1) != target.size(1))
    throw UserError("token_loss: expected logits [B, T, V] and target [B, T] of the same B and T");
  const auto flat_target = target.reshape({-1}).to(torch::kLong);
  if ((flat_target != pad).sum().item<int64_t>() == 0) return logits.sum() * 0.0;
  return torch::nn::functional::cross_entropy(
      logits.reshape({-1, logits.size(2)}), flat_target,
      torch::nn::functional::CrossEntropyFuncOptions().ignore_index(pad));
}

GeneratorImpl::GeneratorImpl(GeneratorOptions options) : options_(std::move(options)) {
  check(options_);
  encoder = register_module("encoder", ConditionEncoder(options_.transformer, options_.encoder));
  decoder = register_module("decoder", HierarchicalDecoder(options_.transformer, options_.decoder, options_.heads));
  const int64_t md = options_.semantic.motion_dim;
  if (md > 0 && md != options_.transformer.d_model)
    semantic_projection_ = register_module("semantic_projection", torch::nn::Linear(options_.transformer.d_model, md));
}

std::vector<std::string> GeneratorImpl::parts(const std::string& domain) const {
  std::vector<std::string> out;
  for (const auto& h : options_.heads)
    if (h.domain == domain) out.push_back(h.part);
  if (out.empty()) {
    std::vector<std::string> seen;
    for (const auto& h : options_.heads)
      if (std::find(seen.begin(), seen.end(), h.domain) == seen.end()) seen.push_back(h.domain);
    std::string list;
    for (const auto& d : seen) list += (list.empty() ? "" : ", ") + d;
    throw UserError("generator: no heads for domain " + quote(domain) + " (domains with heads: " + list + ")");
  }
  return out;
}

std::vector<std::string> GeneratorImpl::keys(const std::string& domain) const {
  std::vector<std::string> out;
  for (const auto& p : parts(domain)) out.push_back(head_key(p, domain));
  return out;
}

std::map<std::string, torch::Tensor> GeneratorImpl::by_key(const std::string& domain,
                                                           const std::map<std::string, torch::Tensor>& by_part,
                                                           const char* what) const {
  std::map<std::string, torch::Tensor> out;
  const auto ps = parts(domain);
  for (const auto& p : ps) {
    const auto it = by_part.find(p);
    if (it == by_part.end()) throw UserError(std::string(what) + ": no ids for part " + quote(p) + " of " + quote(domain));
    out[head_key(p, domain)] = it->second;
  }
  for (const auto& [p, _] : by_part)
    if (std::find(ps.begin(), ps.end(), p) == ps.end())
      throw UserError(std::string(what) + ": part " + quote(p) + " has no head for domain " + quote(domain));
  return out;
}

Vocabulary GeneratorImpl::vocabulary(const std::string& part, const std::string& domain) const {
  return decoder->head(head_key(part, domain))->embedding->vocabulary();
}

void GeneratorImpl::set_codebook(const std::string& part, const std::string& domain, const torch::Tensor& codes) {
  decoder->head(head_key(part, domain))->embedding->set_codebook(codes);
}

EncoderOutput GeneratorImpl::encode(const ConditionInput& condition) {
  auto out = encoder->forward(condition);
  const auto& aligned = options_.decoder.aligned_domains;
  if (std::find(aligned.begin(), aligned.end(), condition.domain) != aligned.end()) {
    if (!(condition.frame_rate > 0))
      throw UserError("generator.decoder.aligned_domains: " + quote(condition.domain) +
                      " conditions have no frame rate (its encoder's states do not follow time)");
    out.states_per_token = condition.frame_rate / options_.decoder.token_rate;
  }
  return out;
}

GeneratorOutput GeneratorImpl::forward(const ConditionInput& condition,
                                       const std::map<std::string, torch::Tensor>& input) {
  GeneratorOutput out;
  out.domain = condition.domain;
  const auto ids = by_key(condition.domain, input, "generator.forward");  // checks the domain first
  out.encoder = encode(condition);
  const auto ks = keys(condition.domain);
  const auto logits = decoder->decode(out.encoder, ks, ids, 0, nullptr);
  for (const auto& p : parts(condition.domain)) out.logits[p] = logits.at(head_key(p, condition.domain));
  return out;
}

torch::Tensor GeneratorImpl::condition_embedding(const EncoderOutput& encoded) {
  auto e = options_.semantic.source == "mean" ? encoded.mean : encoded.aggregate;
  if (!semantic_projection_.is_empty()) e = semantic_projection_(e);
  return e;
}

GeneratorLosses GeneratorImpl::losses(const GeneratorOutput& out, const std::map<std::string, torch::Tensor>& target,
                                      const torch::Tensor& motion_embedding) {
  GeneratorLosses l;
  std::vector<torch::Tensor> terms;
  for (const auto& [part, logits] : out.logits) {
    const auto it = target.find(part);
    if (it == target.end()) throw UserError("generator.losses: no target ids for part " + quote(part));
    l.per_part[part] = token_loss(logits, it->second, vocabulary(part, out.domain).pad());
    terms.push_back(l.per_part[part]);
  }
  l.token = torch::stack(terms).mean();
  if (motion_embedding.defined()) {
    const auto e_c = condition_embedding(out.encoder);
    if (motion_embedding.dim() != 2 || motion_embedding.sizes() != e_c.sizes())
      throw UserError("generator.losses: the motion embedding must be [" + std::to_string(e_c.size(0)) + ", " +
                      std::to_string(e_c.size(1)) + "] (generator.semantic.motion_dim), got " +
                      std::to_string(motion_embedding.dim()) + "-D");
    l.semantic = semantic_loss(e_c, motion_embedding);
  } else {
    l.semantic = torch::zeros({}, l.token.options());
  }
  l.total = l.token + options_.semantic.weight * l.semantic;
  return l;
}

std::string DecodePath::label() const { return engine + " " + weights + (note.empty() ? "" : " (" + note + ")"); }

DecodePath resolve_decode_path(const GenerateOptions& o, const HierarchicalDecoderImpl& decoder,
                               const torch::Device& device, torch::ScalarType memory_type, int64_t steps) {
  // Why packed decoding cannot run here ("" when it can).
  std::string blocked;
  if (!o.use_cache) blocked = "no KV cache";
  else if (!o.fast) blocked = "sample.fast = false";
  else if (decoder.prefix_lm()) blocked = "the prefix_lm decoder has no packed decoding";
  else if (!device.is_cpu()) blocked = "packed decoding runs on the CPU only, this decoder is on " + device.str();
  else if (memory_type != torch::kFloat32) blocked = "packed decoding needs a float32 condition memory";
  if (!blocked.empty() && o.weights != "fp32")
    throw UserError("sample.weights = " + o.weights + ": reduced weights run only in packed decoding, and here " +
                    blocked + " (use --weights fp32, or drop what blocks packed decoding)");
  DecodePath p;
  p.weights = o.weights;
  if (blocked.empty() && steps <= 1) {
    p.engine = "modules";
    p.weights = "fp32";
    p.note = "one token: the first pass only";
  } else if (!blocked.empty()) {
    p.engine = o.use_cache ? "modules" : "recompute";
    // Asked for (no cache, fast = false) is said in the label alone; a default that could not run is warned.
    if (o.use_cache && o.fast) {
      p.note = blocked;
      static std::mutex m;
      static std::set<std::string> warned;
      std::lock_guard<std::mutex> lock(m);
      if (warned.insert(blocked).second)
        log::warn("generate", "decoding through the LibTorch modules, not packed: {}", blocked);
    }
  }
  return p;
}

GenerateResult GeneratorImpl::generate(const ConditionInput& condition, const GenerateOptions& go) {
  check(go.sampling);
  const int64_t limit = options_.decoder.max_tokens;
  const auto ks = keys(condition.domain);
  const auto ps = parts(condition.domain);
  std::vector<HeadDecoder> heads;
  for (const auto& k : ks) heads.push_back(decoder->head(k));

  // The prefix: every part of the domain, [B, P] motion ids of one P.
  int64_t p_len = 0;
  std::map<std::string, torch::Tensor> prefix;  // key -> [B, P] int64
  if (!go.prefix.empty()) {
    const auto by = by_key(condition.domain, go.prefix, "generate.prefix");
    for (size_t i = 0; i < ks.size(); ++i) {
      const auto& t = by.at(ks[i]);
      const std::string at = "generate.prefix[" + quote(ps[i]) + "]";
      if (t.dim() != 2) throw UserError(at + ": expected [B, P] motion ids, got a " + std::to_string(t.dim()) + "-D tensor");
      if (i == 0) p_len = t.size(1);
      if (t.size(1) != p_len)
        throw UserError(at + ": " + std::to_string(t.size(1)) + " tokens, but part " + quote(ps[0]) + " has " +
                        std::to_string(p_len) + " (every part needs the same prefix length)");
      const auto ids = t.to(torch::kLong);
      const int64_t k = heads[i]->embedding->vocabulary().codebook_size;
      if (ids.numel() > 0 && (ids.min().item<int64_t>() < 0 || ids.max().item<int64_t>() >= k))
        throw UserError(at + ": ids must be motion codes in [0, " + std::to_string(k) + ")");
      prefix[ks[i]] = ids;
    }
  }
  if (p_len + go.length > limit)
    throw UserError("generate: prefix " + std::to_string(p_len) + " + length " + std::to_string(go.length) +
                    " tokens exceed generator.decoder.max_tokens " + std::to_string(limit));
  if (p_len >= limit)
    throw UserError("generate: prefix of " + std::to_string(p_len) +
                    " tokens leaves no room under generator.decoder.max_tokens " + std::to_string(limit));
  const int64_t room = limit - p_len;
  const int64_t steps = go.length > 0 ? go.length : (go.max_tokens > 0 ? std::min(go.max_tokens, room) : room);

  // Eval mode for the generation, the previous mode restored however it ends.
  struct ModeGuard {
    GeneratorImpl* self;
    bool was_training;
    ~ModeGuard() { self->train(was_training); }
  } mode_guard{this, is_training()};
  eval();
  torch::NoGradGuard no_grad;
  const auto encoded = encode(condition);
  const int64_t b = encoded.memory.size(0);
  const auto dev = encoded.memory.device();
  const auto lopt = torch::TensorOptions(torch::kLong).device(dev);
  for (const auto& [k, t] : prefix)
    if (t.size(0) != b)
      throw UserError("generate.prefix: " + std::to_string(t.size(0)) + " rows for a condition batch of " +
                      std::to_string(b));

  std::mt19937_64 rng(static_cast<uint64_t>(go.seed));
  DecoderCache cache;
  // Packed decoding takes over after the first pass (which fills the module cache).
  const DecodePath path = resolve_decode_path(go, *decoder, dev, encoded.memory.scalar_type(), steps);
  const bool packed = path.engine == "packed";
  std::shared_ptr<PackedDecoder> packed_weights;
  if (packed) {
    const std::string key = condition.domain + "/" + go.weights;
    auto& slot = packed_[key];
    if (!slot || !slot->current(packed_sources(*decoder, ks))) slot = pack_decoder(*decoder, ks, weight_format(go.weights));
    packed_weights = slot;
  }
  std::unique_ptr<PackedDecoding> fast;
  std::vector<torch::Tensor> step_ids(ks.size());
  std::map<std::string, torch::Tensor> history;  // key -> every input so far [B, fed] (uncached path)
  std::map<std::string, torch::Tensor> current;  // key -> inputs of this step: SOS + prefix first, then [B, 1]
  std::map<std::string, torch::Tensor> out;      // key -> [B, steps]
  for (size_t i = 0; i < ks.size(); ++i) {
    const auto& v = heads[i]->embedding->vocabulary();
    current[ks[i]] = torch::full({b, 1}, v.sos(), lopt);
    if (p_len > 0) current[ks[i]] = torch::cat({current[ks[i]], prefix[ks[i]].to(dev)}, 1);
    out[ks[i]] = torch::full({b, steps}, v.pad(), torch::kLong);
  }
  auto finished = torch::zeros({b}, torch::kBool);
  auto lengths = torch::full({b}, steps, torch::kLong);
  int64_t produced = 0, fed = 0;  // fed: positions the decoder has read (SOS + prefix + tokens)
  for (int64_t s = 0; s < steps; ++s) {
    std::map<std::string, torch::Tensor> logits;
    if (fast) {
      for (size_t i = 0; i < ks.size(); ++i) step_ids[i] = current[ks[i]].select(1, 0);
      const auto l = fast->step(step_ids);
      for (size_t i = 0; i < ks.size(); ++i) logits[ks[i]] = l[i].unsqueeze(1);
    } else if (go.use_cache) {
      logits = decoder->decode(encoded, ks, current, fed, &cache);
      if (packed_weights) {
        const int64_t after = fed + current[ks[0]].size(1);  // positions read once this pass is done
        fast = std::make_unique<PackedDecoding>(packed_weights, encoded, cache,
                                                decoder->position_terms(encoded, after, steps - 1), steps - 1);
        cache = DecoderCache{};
      }
    } else {
      for (const auto& k : ks) history[k] = history.count(k) ? torch::cat({history[k], current[k]}, 1) : current[k];
      logits = decoder->decode(encoded, ks, history, 0, nullptr);
    }
    fed += current[ks[0]].size(1);
    std::map<std::string, torch::Tensor> chosen;
    for (size_t i = 0; i < ks.size(); ++i) {
      const auto& v = heads[i]->embedding->vocabulary();
      const auto step_logits = logits[ks[i]].select(1, logits[ks[i]].size(1) - 1);  // [B, V]
      auto allowed = torch::ones({b, v.size()}, torch::TensorOptions(torch::kBool).device(dev));
      allowed.narrow(1, v.codebook_size, 3).fill_(false);
      const bool eos_ok = i == 0 && go.length == 0 && s >= go.min_tokens;
      if (eos_ok) allowed.select(1, v.eos()).fill_(true);
      const auto dist = step_distribution(step_logits, allowed, heads[i]->embedding->codebook(), v, go.sampling);
      chosen[ks[i]] = draw(dist, rng);
    }
    const auto lead_vocab = heads[0]->embedding->vocabulary();
    const auto ends = chosen[ks[0]].eq(lead_vocab.eos()).logical_and(finished.logical_not());
    lengths.masked_fill_(ends, s);
    finished = finished.logical_or(ends);
    for (size_t i = 0; i < ks.size(); ++i) {
      const auto& v = heads[i]->embedding->vocabulary();
      const auto ids = chosen[ks[i]].masked_fill(finished, v.pad());
      out[ks[i]].select(1, s).copy_(ids);
      current[ks[i]] = ids.to(dev).unsqueeze(1);
    }
    produced = s + 1;
    if (finished.all().item<bool>()) break;
  }
  const int64_t longest = lengths.numel() ? lengths.max().item<int64_t>() : 0;
  GenerateResult result;
  result.lengths = lengths;
  result.path = path;
  for (size_t i = 0; i < ks.size(); ++i) result.ids[ps[i]] = out[ks[i]].narrow(1, 0, std::min(longest, produced)).clone();
  return result;
}

}  // namespace ude2::generator
