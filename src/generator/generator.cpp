#include "generator/generator.h"

#include <algorithm>
#include <random>
#include <set>

#include <torch/torch.h>

#include "core/error.h"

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
    if (!aligned.insert(d).second)
      throw UserError("generator.decoder.aligned_domains: " + quote(d) + " is listed twice");
  }
  if (o.decoder.infill && o.decoder.architecture == "official_gpt")
    throw UserError("generator.decoder.infill: not with architecture official_gpt (its positions follow the memory)");
}

torch::Tensor token_loss(const torch::Tensor& logits, const torch::Tensor& target, int64_t pad) {
  if (logits.dim() != 3 || target.dim() != 2 || logits.size(0) != target.size(0) || logits.size(1) != target.size(1))
    throw UserError("token_loss: expected logits [B, T, V] and target [B, T] of the same B and T");
  const auto flat_target = target.reshape({-1}).to(torch::kLong);
  if ((flat_target != pad).sum().item<int64_t>() == 0) return logits.sum() * 0.0;
  return torch::nn::functional::cross_entropy(logits.reshape({-1, logits.size(2)}), flat_target,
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
    if (it == by_part.end())
      throw UserError(std::string(what) + ": no ids for part " + quote(p) + " of " + quote(domain));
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

EncoderOutput GeneratorImpl::encode_for_generation(const ConditionInput& condition, const DecodeOptions& o) {
  const auto backend = linear_backend(o.encoder_linear);
  const bool cpu_float = !condition.states.defined() ||
                         (condition.states.device().is_cpu() && condition.states.scalar_type() == torch::kFloat);
  if (backend == LinearBackend::blas || !cpu_float || is_training()) return encode(condition);
  auto& pack = encoder_packs_[backend];
  if (!pack || !pack->current()) pack = std::make_shared<LinearPack>(*encoder, backend);
  LinearScope scope(pack.get());
  return encode(condition);
}

GeneratorOutput GeneratorImpl::forward(const ConditionInput& condition,
                                       const std::map<std::string, torch::Tensor>& input,
                                       const std::map<std::string, torch::Tensor>& suffix,
                                       const torch::Tensor& suffix_valid) {
  GeneratorOutput out;
  out.domain = condition.domain;
  const auto ids = by_key(condition.domain, input, "generator.forward");  // checks the domain first
  out.encoder = encode(condition);
  const auto ks = keys(condition.domain);
  auto memory = out.encoder;
  if (!suffix.empty())
    memory = decoder->with_suffix(out.encoder, ks, by_key(condition.domain, suffix, "generator.forward suffix"), 0,
                                  suffix_valid);
  const auto logits = decoder->decode(memory, ks, ids, 0, nullptr);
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

namespace {

// Tokens per part a generation may produce after a prefix of p_len: length, or up to max_tokens and the room
// the decoder's positions leave.
int64_t token_budget(const GenerateOptions& go, int64_t p_len, int64_t limit) {
  if (p_len + go.length > limit)
    throw UserError("generate: prefix " + std::to_string(p_len) + " + length " + std::to_string(go.length) +
                    " tokens exceed generator.decoder.max_tokens " + std::to_string(limit));
  if (p_len >= limit)
    throw UserError("generate: prefix of " + std::to_string(p_len) +
                    " tokens leaves no room under generator.decoder.max_tokens " + std::to_string(limit));
  const int64_t room = limit - p_len;
  return go.length > 0 ? go.length : (go.max_tokens > 0 ? std::min(go.max_tokens, room) : room);
}

// One head's token for each row: SOS and PAD never allowed, EOS where `eos_ok`; the sampler chain's
// distribution; one draw per row.
torch::Tensor choose(const HeadDecoder& head, const torch::Tensor& logits, const Sampler& sampler, bool eos_ok,
                     bool any_special, std::mt19937_64& rng) {
  const auto& v = head->embedding->vocabulary();
  auto allowed = torch::ones({logits.size(0), v.size()}, torch::TensorOptions(torch::kBool).device(logits.device()));
  allowed.narrow(1, v.codebook_size, 3).fill_(eos_ok && any_special);
  if (eos_ok) allowed.select(1, v.eos()).fill_(true);
  return draw(sampler.distribution(logits, allowed, head->embedding->codebook(), v), rng);
}

struct Steps {
  std::vector<torch::Tensor> ids;  // per head [B, T] (PAD after a row's end)
  torch::Tensor lengths;           // [B]
};

// The sampling loop: from the first inputs (SOS and any prefix, per head), one token per head per step, until
// `steps` or until every row's lead part has drawn EOS (a row's tokens after its EOS are PAD).
// forced[i]: head i's kept tokens [B, steps] (-1: drawn) or undefined.
Steps run_steps(StepEngine& engine, const std::vector<HeadDecoder>& heads, std::vector<torch::Tensor> inputs,
                const GenerateOptions& go, int64_t steps, const std::vector<torch::Tensor>& forced) {
  const int64_t b = inputs.front().size(0);
  const auto device = inputs.front().device();
  const Sampler sampler(go.sampling);
  std::mt19937_64 rng(static_cast<uint64_t>(go.seed));
  Steps out;
  for (const auto& h : heads)
    out.ids.push_back(torch::full({b, steps}, h->embedding->vocabulary().pad(), torch::kLong));
  auto finished = torch::zeros({b}, torch::kBool);
  out.lengths = torch::full({b}, steps, torch::kLong);
  int64_t produced = 0;
  for (int64_t s = 0; s < steps; ++s) {
    const auto logits = engine.step(inputs);
    const bool eos_ok = go.length == 0 && s >= go.min_tokens;
    std::vector<torch::Tensor> chosen;
    for (size_t i = 0; i < heads.size(); ++i) {
      chosen.push_back(choose(heads[i], logits[i], sampler, i == 0 && eos_ok, go.stop_on_special, rng));
      if (forced[i].defined()) {
        const auto kept = forced[i].select(1, s);
        chosen.back() = torch::where(kept >= 0, kept, chosen.back().to(torch::kCPU).to(torch::kLong));
      }
    }
    const auto& lead = heads[0]->embedding->vocabulary();
    const auto drawn_end = go.stop_on_special ? chosen[0].ge(lead.codebook_size) : chosen[0].eq(lead.eos());
    const auto ends = drawn_end.logical_and(finished.logical_not());
    out.lengths.masked_fill_(ends, s);
    finished = finished.logical_or(ends);
    for (size_t i = 0; i < heads.size(); ++i) {
      const auto ids = chosen[i].masked_fill(finished, heads[i]->embedding->vocabulary().pad());
      out.ids[i].select(1, s).copy_(ids);
      inputs[i] = ids.to(device).unsqueeze(1);
    }
    produced = s + 1;
    if (finished.all().item<bool>()) break;
  }
  const int64_t longest = out.lengths.numel() ? out.lengths.max().item<int64_t>() : 0;
  for (auto& t : out.ids) t = t.narrow(1, 0, std::min(longest, produced)).clone();
  return out;
}

}  // namespace

std::vector<torch::Tensor> GeneratorImpl::checked_prefix(const std::string& domain,
                                                         const std::map<std::string, torch::Tensor>& prefix) const {
  if (prefix.empty()) return {};
  const auto ks = keys(domain);
  const auto ps = parts(domain);
  const auto by = by_key(domain, prefix, "generate.prefix");
  std::vector<torch::Tensor> out;
  for (size_t i = 0; i < ks.size(); ++i) {
    const auto& t = by.at(ks[i]);
    const std::string at = "generate.prefix[" + quote(ps[i]) + "]";
    if (t.dim() != 2)
      throw UserError(at + ": expected [B, P] motion ids, got a " + std::to_string(t.dim()) + "-D tensor");
    const int64_t p_len = out.empty() ? t.size(1) : out.front().size(1);
    if (t.size(1) != p_len)
      throw UserError(at + ": " + std::to_string(t.size(1)) + " tokens, but part " + quote(ps[0]) + " has " +
                      std::to_string(p_len) + " (every part needs the same prefix length)");
    const auto ids = t.to(torch::kLong);
    const int64_t k = decoder->head(ks[i])->embedding->vocabulary().codebook_size;
    if (ids.numel() > 0 && (ids.min().item<int64_t>() < 0 || ids.max().item<int64_t>() >= k))
      throw UserError(at + ": ids must be motion codes in [0, " + std::to_string(k) + ")");
    out.push_back(ids);
  }
  return out;
}

std::vector<torch::Tensor> GeneratorImpl::checked_forced(const std::string& domain,
                                                         const std::map<std::string, torch::Tensor>& by_part,
                                                         const std::vector<HeadDecoder>& heads, int64_t b,
                                                         int64_t steps) const {
  const auto ps = parts(domain);
  std::vector<torch::Tensor> forced(ps.size());
  for (const auto& [part, t] : by_part) {
    const auto at = std::find(ps.begin(), ps.end(), part);
    if (at == ps.end())
      throw UserError("generate.forced: part " + quote(part) + " has no head for domain " + quote(domain));
    const auto i = static_cast<size_t>(at - ps.begin());
    const int64_t k = heads[i]->embedding->vocabulary().codebook_size;
    if (t.dim() != 2 || t.size(0) != b || t.size(1) < steps)
      throw UserError("generate.forced[" + quote(part) + "]: expected [" + std::to_string(b) + ", " +
                      std::to_string(steps) + "] ids (-1: drawn)");
    forced[i] = t.narrow(1, 0, steps).to(torch::kCPU, torch::kLong).contiguous();
    if (forced[i].numel() && (forced[i].min().item<int64_t>() < -1 || forced[i].max().item<int64_t>() >= k))
      throw UserError("generate.forced[" + quote(part) + "]: ids must be -1 or motion codes in [0, " +
                      std::to_string(k) + ")");
  }
  return forced;
}

GenerateResult GeneratorImpl::generate(const ConditionInput& condition, const GenerateOptions& go) {
  check(static_cast<const DecodeOptions&>(go));
  const auto ks = keys(condition.domain);
  const auto ps = parts(condition.domain);
  const auto prefix = checked_prefix(condition.domain, go.prefix);  // per head [B, P]; empty: none
  const int64_t p_len = prefix.empty() ? 0 : prefix.front().size(1);
  if (!go.sos && p_len == 0) throw UserError("generate: without SOS the decoder needs a prefix to start from");

  // Eval mode for the generation, the previous mode restored however it ends.
  struct ModeGuard {
    GeneratorImpl* self;
    bool was_training;
    ~ModeGuard() { self->train(was_training); }
  } mode_guard{this, is_training()};
  eval();
  torch::NoGradGuard no_grad;
  const auto encoded = encode_for_generation(condition, go);
  // official_gpt's one position table holds the condition's positions before the tokens'.
  const int64_t prefix_positions = decoder->official() ? encoded.memory.size(1) : 0;
  const int64_t steps = token_budget(go, p_len, options_.decoder.max_tokens - prefix_positions);
  const int64_t b = encoded.memory.size(0);
  const auto lopt = torch::TensorOptions(torch::kLong).device(encoded.memory.device());
  std::vector<HeadDecoder> heads;
  std::vector<torch::Tensor> first;  // per head: SOS, then the prefix
  for (size_t i = 0; i < ks.size(); ++i) {
    heads.push_back(decoder->head(ks[i]));
    first.push_back(torch::full({b, go.sos ? 1 : 0}, heads.back()->embedding->vocabulary().sos(), lopt));
    if (prefix.empty()) continue;
    if (prefix[i].size(0) != b)
      throw UserError("generate.prefix: " + std::to_string(prefix[i].size(0)) + " rows for a condition batch of " +
                      std::to_string(b));
    if (p_len > 0) first.back() = torch::cat({first.back(), prefix[i].to(lopt.device())}, 1);
  }
  const auto forced = checked_forced(condition.domain, go.forced, heads, b, steps);
  auto memory = encoded;
  if (!go.suffix.empty()) {
    if (!go.sos) throw UserError("generate.suffix: in-betweening needs the decoder's SOS (schedule windows)");
    if (go.length <= 0) throw UserError("generate.suffix: in-betweening needs a fixed length");
    memory =
        decoder->with_suffix(encoded, ks, by_key(condition.domain, go.suffix, "generate.suffix"), p_len + go.length);
  }
  auto engine = make_step_engine(*decoder, memory, ks, go, steps, packed_);
  auto steps_out = run_steps(*engine.engine, heads, std::move(first), go, steps, forced);
  GenerateResult result;
  result.lengths = steps_out.lengths;
  result.path = engine.path;
  for (size_t i = 0; i < ks.size(); ++i) result.ids[ps[i]] = steps_out.ids[i];
  return result;
}

}  // namespace ude2::generator
