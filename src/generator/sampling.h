// Choosing the next token of one head from its logits [B, K + 3] (per step, per head).
//
// Every kind first masks what may not come next (`allowed`): SOS and PAD never, EOS only where the generation
// allows a row to end (the lead part, after min_tokens, without a fixed length). Then:
//   greedy:          the argmax of the allowed logits.
//   sample:          softmax(logits / temperature) over the allowed tokens, restricted to the top-k and the top-p
//                    nucleus (both measured on the allowed distribution), renormalised, one draw.
//   semantic_aware:  paper Eq. 5. p = the `sample` distribution (temperature, top-k, top-p); y = argmax p.
//                    If y is EOS (only possible where EOS is allowed) the row ends: the distribution is one-hot
//                    on EOS. Otherwise y is a motion code with vector z_y; over the K codes of this vocabulary
//                      d_j = ||z_y - z_j||_2,  w_j = softmax_j(-d_j / t)   (t = sas_temperature)
//                    (sas_kernel "l2", the paper's Eq. 5; "cosine": w_j = softmax_j(cos(z_y, z_j) / t), the
//                    official code's `semantic_aware_sampling`, a reweighting of at most e^(2/t) whatever the
//                    codebook's scale)
//                    and the token is drawn from normalize(w_j * p_j) over the K motion codes (specials get 0).
//                    Forcing a motion token: when the unmasked argmax is a special token that may not come
//                    next (SOS, PAD, or EOS where not allowed), masking first makes y the argmax over the allowed
//                    tokens, i.e. the most likely motion code, and Eq. 5 is applied around it.
// A draw is inverse-CDF sampling with one uniform per row from a std::mt19937_64 (53-bit doubles, so the
// stream and its results are the same on every platform); greedy rows consume their uniform too, so streams
// stay aligned whatever the kind.
#pragma once

#include <cstdint>
#include <memory>
#include <random>
#include <string>
#include <vector>

#include <torch/types.h>

#include "core/config.h"
#include "generator/vocabulary.h"

namespace ude2::generator {

struct SamplingOptions {
  std::string kind = "semantic_aware";  // greedy | sample | semantic_aware
  double temperature = 1.0;             // logits are divided by it (sample, semantic_aware)
  int64_t top_k = 20;                   // keep the k most likely tokens (0: all); the official SaS ignores k
  double top_p = 1.0;                   // keep the smallest set of most likely tokens whose mass reaches p (1: all)
  double sas_temperature = 2.0;         // t of Eq. 5 (official 2.0)
  std::string sas_kernel = "l2";        // l2: exp(-||z_y - z_j|| / t) (the paper's Eq. 5) | cosine: exp(cos / t)
                                        // (the official code)
};

template <class V>
void describe(V& v, SamplingOptions& o) {
  v.field("kind", o.kind, config::one_of({"greedy", "sample", "semantic_aware"}));
  v.field("temperature", o.temperature, config::greater_than(0));
  v.field("top_k", o.top_k, config::in_range(0, 1 << 20));
  config::Rule unit_interval = config::in_range(0, 1);
  unit_interval.min_exclusive = true;  // (0, 1]
  v.field("top_p", o.top_p, unit_interval);
  v.field("sas_temperature", o.sas_temperature, config::greater_than(0));
  v.field("sas_kernel", o.sas_kernel, config::one_of({"l2", "cosine"}));
}

// UserError naming the field for values the config rules would reject (for options built in code).
void check(const SamplingOptions& o);

// bool [B, V]: the k largest logits of each row (exactly k; ties by position; k <= 0 or k >= V: all).
torch::Tensor top_k_keep(const torch::Tensor& logits, int64_t k);
// bool [B, V]: the nucleus of softmax(logits): tokens in descending order of probability while the mass
// before them is below p (the most likely token is always kept; p >= 1: all).
torch::Tensor top_p_keep(const torch::Tensor& logits, double p);
// Eq. 5 weights [B, K]: w_bj = softmax_j(-||codes[anchor_b] - codes[j]||_2 / t); codes [K, c], anchor [B].
// kernel "cosine": softmax_j(cos(codes[anchor_b], codes[j]) / t), the norms' product floored at 1e-8 as
// torch's cosine_similarity does.
torch::Tensor semantic_weights(const torch::Tensor& codes, const torch::Tensor& anchor, double t,
                               const std::string& kernel = "l2");

// What a sampler chain's stages work on, for one head at one step.
struct SamplerState {
  torch::Tensor logits;                  // [B, V] double, -inf where a token may not come next; stages rescale
  torch::Tensor keep;                    // [B, V] bool: what the filters kept so far (all true at the start)
  torch::Tensor probs;                   // [B, V] double: the distribution, once a stage has made it
  const torch::Tensor* codes = nullptr;  // the head's codebook [K, c] (semantic-aware)
  const Vocabulary* vocabulary = nullptr;
};

// One stage of the chain (as llama.cpp's sampler chain): reads and writes the state.
class SamplerStage {
 public:
  virtual ~SamplerStage() = default;
  virtual void apply(SamplerState& s) const = 0;
  virtual std::string name() const = 0;  // "top-k 20", for describe()
};

// The chain of a step: the stages in order; the last one that set `probs` gives the distribution.
//   greedy:          greedy (one-hot on the argmax of the allowed logits)
//   sample:          temperature -> top-k -> top-p -> softmax (top-k and top-p both measure the tempered,
//                    allowed logits, and their kept sets intersect; a filter that keeps all is left out)
//   semantic_aware:  the sample chain -> semantic-aware (Eq. 5 around the most likely token)
class Sampler {
 public:
  explicit Sampler(const SamplingOptions& o);                                 // check(o), then the chain of o.kind
  explicit Sampler(std::vector<std::shared_ptr<const SamplerStage>> stages);  // a chain of one's own
  // The distribution [B, V] a step draws from, from logits [B, V], allowed [B, V] bool (at least one true per
  // row) and the vocabulary's codes [K, c] (read by semantic-aware).
  torch::Tensor distribution(const torch::Tensor& logits, const torch::Tensor& allowed, const torch::Tensor& codes,
                             const Vocabulary& vocabulary) const;
  std::string describe() const;  // "temperature 1 -> top-k 20 -> softmax -> semantic-aware l2 t 2"

 private:
  std::vector<std::shared_ptr<const SamplerStage>> stages_;
};

// Sampler(o).distribution(...): one step's distribution (one-hot for greedy and for an SaS row that ends).
torch::Tensor step_distribution(const torch::Tensor& logits, const torch::Tensor& allowed, const torch::Tensor& codes,
                                const Vocabulary& vocabulary, const SamplingOptions& o);
// One id per row [B] int64 (CPU) from distributions [B, V] (rows need not be normalised), one uniform each.
torch::Tensor draw(const torch::Tensor& distribution, std::mt19937_64& rng);

}  // namespace ude2::generator
