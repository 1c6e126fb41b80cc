#include "generator/sampling.h"

#include <cmath>
#include <limits>
#include <sstream>
#include <type_traits>

#include <torch/torch.h>

#if defined(__x86_64__)
#include <immintrin.h>
#endif

#include "core/cpu.h"
#include "core/error.h"

namespace ude2::generator {

void check(const SamplingOptions& o) {
  if (o.kind != "greedy" && o.kind != "sample" && o.kind != "semantic_aware")
    throw UserError("sampling.kind: " + quote(o.kind) + " is not one of greedy, sample, semantic_aware");
  if (!(o.temperature > 0)) throw UserError("sampling.temperature: must be > 0, got " + std::to_string(o.temperature));
  if (o.top_k < 0) throw UserError("sampling.top_k: must be >= 0 (0: all), got " + std::to_string(o.top_k));
  if (!(o.top_p > 0 && o.top_p <= 1))
    throw UserError("sampling.top_p: must be in (0, 1], got " + std::to_string(o.top_p));
  if (!(o.sas_temperature > 0))
    throw UserError("sampling.sas_temperature: must be > 0, got " + std::to_string(o.sas_temperature));
  if (o.sas_kernel != "l2" && o.sas_kernel != "cosine")
    throw UserError("sampling.sas_kernel: " + quote(o.sas_kernel) + " is not one of l2, cosine");
}

torch::Tensor top_k_keep(const torch::Tensor& logits, int64_t k) {
  const int64_t v = logits.size(-1);
  if (k <= 0 || k >= v) return torch::ones_like(logits, torch::kBool);
  const auto idx = std::get<1>(logits.topk(k, -1, /*largest=*/true, /*sorted=*/true));
  return torch::zeros_like(logits, torch::kBool).scatter(-1, idx, true);
}

torch::Tensor top_p_keep(const torch::Tensor& logits, double p) {
  if (p >= 1.0) return torch::ones_like(logits, torch::kBool);
  const auto probs = torch::softmax(logits.to(torch::kDouble), -1);
  const auto sorted = probs.sort(-1, /*descending=*/true);
  const auto& values = std::get<0>(sorted);
  const auto& order = std::get<1>(sorted);
  const auto before = values.cumsum(-1) - values;  // mass of the more likely tokens
  const auto keep_sorted = before < p;
  return torch::zeros_like(logits, torch::kBool).scatter(-1, order, keep_sorted);
}

namespace {

#if defined(__x86_64__)
// sum_i (z_i - c_i)^2 in double over float vectors (n % 4 == 0), four lanes.
__attribute__((target("avx2,fma"))) double squared_distance_avx2(const float* z, const float* c, int64_t n) {
  __m256d s0 = _mm256_setzero_pd(), s1 = _mm256_setzero_pd();
  int64_t i = 0;
  for (; i + 8 <= n; i += 8) {
    const __m256d a0 = _mm256_sub_pd(_mm256_cvtps_pd(_mm_loadu_ps(z + i)), _mm256_cvtps_pd(_mm_loadu_ps(c + i)));
    const __m256d a1 =
        _mm256_sub_pd(_mm256_cvtps_pd(_mm_loadu_ps(z + i + 4)), _mm256_cvtps_pd(_mm_loadu_ps(c + i + 4)));
    s0 = _mm256_fmadd_pd(a0, a0, s0);
    s1 = _mm256_fmadd_pd(a1, a1, s1);
  }
  for (; i + 4 <= n; i += 4) {
    const __m256d a = _mm256_sub_pd(_mm256_cvtps_pd(_mm_loadu_ps(z + i)), _mm256_cvtps_pd(_mm_loadu_ps(c + i)));
    s0 = _mm256_fmadd_pd(a, a, s0);
  }
  alignas(32) double lanes[4];
  _mm256_store_pd(lanes, _mm256_add_pd(s0, s1));
  return (lanes[0] + lanes[1]) + (lanes[2] + lanes[3]);
}
#endif

template <class T>
double squared_distance(const T* z, const T* c, int64_t n) {
#if defined(__x86_64__)
  if constexpr (std::is_same_v<T, float>)
    if (n % 4 == 0 && cpu::isa() == cpu::Isa::avx2) return squared_distance_avx2(z, c, n);
#endif
  double s = 0;
  for (int64_t i = 0; i < n; ++i) {
    const double diff = static_cast<double>(z[i]) - static_cast<double>(c[i]);
    s += diff * diff;
  }
  return s;
}

template <class T>
double dot(const T* z, const T* c, int64_t n) {
  double s = 0;
  for (int64_t i = 0; i < n; ++i) s += static_cast<double>(z[i]) * static_cast<double>(c[i]);
  return s;
}

}  // namespace

torch::Tensor semantic_weights(const torch::Tensor& codes, const torch::Tensor& anchor, double t,
                               const std::string& kernel) {
  if (kernel != "l2" && kernel != "cosine")
    throw UserError("semantic_weights: kernel " + quote(kernel) + " is not one of l2, cosine");
  const bool cosine = kernel == "cosine";
  // Loops in double over the codes as stored (AVX2 for float codes): a step of the paper-scale torso (K 1024 x
  // 512) took ~1.5 ms through tensor ops (a double copy of the codebook and a [B, K, c] difference).
  const auto c = codes.detach().to(torch::kCPU).contiguous();
  const auto a = anchor.to(torch::kCPU, torch::kLong).contiguous();
  if (c.dim() != 2) throw UserError("semantic_weights: codes must be [K, c]");
  const int64_t k = c.size(0), dim = c.size(1), b = a.numel();
  auto out = torch::empty({b, k}, torch::kDouble);
  AT_DISPATCH_FLOATING_TYPES(c.scalar_type(), "semantic_weights", [&] {
    const scalar_t* cp = c.data_ptr<scalar_t>();
    for (int64_t r = 0; r < b; ++r) {
      const int64_t y = a.data_ptr<int64_t>()[r];
      if (y < 0 || y >= k)
        throw UserError("semantic_weights: anchor " + std::to_string(y) + " outside [0, " + std::to_string(k) + ")");
      const scalar_t* z = cp + y * dim;
      double* w = out.data_ptr<double>() + r * k;
      double top = -std::numeric_limits<double>::infinity();
      const double z_norm = cosine ? std::sqrt(dot(z, z, dim)) : 0.0;
      for (int64_t j = 0; j < k; ++j) {
        const scalar_t* cj = cp + j * dim;
        w[j] = cosine ? dot(z, cj, dim) / std::max(z_norm * std::sqrt(dot(cj, cj, dim)), 1e-8) / t
                      : -std::sqrt(squared_distance(z, cj, dim)) / t;
        top = std::max(top, w[j]);
      }
      double sum = 0;
      for (int64_t j = 0; j < k; ++j) sum += (w[j] = std::exp(w[j] - top));
      for (int64_t j = 0; j < k; ++j) w[j] /= sum;
    }
  });
  return out.to(codes.device());
}

namespace {

constexpr double kInf = std::numeric_limits<double>::infinity();

std::string number(double x) {
  std::ostringstream out;
  out << x;
  return out.str();
}

class Greedy : public SamplerStage {
 public:
  void apply(SamplerState& s) const override {
    s.probs = torch::zeros_like(s.logits).scatter(1, s.logits.argmax(1, true), 1.0);
  }
  std::string name() const override { return "greedy"; }
};

class Temperature : public SamplerStage {
 public:
  explicit Temperature(double t) : t_(t) {}
  void apply(SamplerState& s) const override { s.logits = s.logits / t_; }
  std::string name() const override { return "temperature " + number(t_); }

 private:
  double t_;
};

class TopK : public SamplerStage {
 public:
  explicit TopK(int64_t k) : k_(k) {}
  void apply(SamplerState& s) const override { s.keep = s.keep.logical_and(top_k_keep(s.logits, k_)); }
  std::string name() const override { return "top-k " + std::to_string(k_); }

 private:
  int64_t k_;
};

class TopP : public SamplerStage {
 public:
  explicit TopP(double p) : p_(p) {}
  void apply(SamplerState& s) const override { s.keep = s.keep.logical_and(top_p_keep(s.logits, p_)); }
  std::string name() const override { return "top-p " + number(p_); }

 private:
  double p_;
};

class Softmax : public SamplerStage {
 public:
  void apply(SamplerState& s) const override {
    s.probs = torch::softmax(s.logits.masked_fill(s.keep.logical_not(), -kInf), 1);
  }
  std::string name() const override { return "softmax"; }
};

// Paper Eq. 5 around y = argmax p (see the file comment of sampling.h).
class SemanticAware : public SamplerStage {
 public:
  SemanticAware(double t, std::string kernel) : t_(t), kernel_(std::move(kernel)) {}
  void apply(SamplerState& s) const override {
    if (!s.probs.defined()) throw UserError("sampling: semantic-aware reweights a distribution; put it after softmax");
    const auto& p = s.probs;
    const int64_t k = s.vocabulary->codebook_size;
    const auto y = p.argmax(1);  // [B]
    const auto ends = y == s.vocabulary->eos();
    const auto anchor = y.clamp_max(k - 1);  // rows that end use any anchor; replaced below
    const auto w = semantic_weights(*s.codes, anchor, t_, kernel_).to(p.device());  // [B, K]
    auto q = torch::cat({w * p.narrow(1, 0, k), torch::zeros({p.size(0), 3}, p.options())}, 1);
    q = q / q.sum(1, true);
    auto eos_hot = torch::zeros_like(q);
    eos_hot.select(1, s.vocabulary->eos()).fill_(1.0);
    s.probs = torch::where(ends.unsqueeze(1), eos_hot, q);
  }
  std::string name() const override { return "semantic-aware " + kernel_ + " t " + number(t_); }

 private:
  double t_;
  std::string kernel_;
};

std::vector<std::shared_ptr<const SamplerStage>> chain_of(const SamplingOptions& o) {
  check(o);
  if (o.kind == "greedy") return {std::make_shared<Greedy>()};
  std::vector<std::shared_ptr<const SamplerStage>> c{std::make_shared<Temperature>(o.temperature)};
  if (o.top_k > 0) c.push_back(std::make_shared<TopK>(o.top_k));
  if (o.top_p < 1.0) c.push_back(std::make_shared<TopP>(o.top_p));
  c.push_back(std::make_shared<Softmax>());
  if (o.kind == "semantic_aware") c.push_back(std::make_shared<SemanticAware>(o.sas_temperature, o.sas_kernel));
  return c;
}

}  // namespace

Sampler::Sampler(const SamplingOptions& o) : stages_(chain_of(o)) {}

Sampler::Sampler(std::vector<std::shared_ptr<const SamplerStage>> stages) : stages_(std::move(stages)) {
  if (stages_.empty()) throw UserError("sampling: a sampler chain needs at least one stage");
}

torch::Tensor Sampler::distribution(const torch::Tensor& logits, const torch::Tensor& allowed,
                                    const torch::Tensor& codes, const Vocabulary& vocabulary) const {
  const int64_t v = vocabulary.size();
  if (logits.dim() != 2 || logits.size(1) != v || allowed.sizes() != logits.sizes())
    throw UserError("sampling: logits and allowed must be [B, " + std::to_string(v) + "] for this vocabulary");
  SamplerState s;
  s.logits = logits.to(torch::kDouble).masked_fill(allowed.logical_not(), -kInf);
  s.keep = torch::ones_like(allowed, torch::kBool);
  s.codes = &codes;
  s.vocabulary = &vocabulary;
  for (const auto& stage : stages_) stage->apply(s);
  if (!s.probs.defined()) throw UserError("sampling: the chain " + describe() + " makes no distribution");
  return s.probs;
}

std::string Sampler::describe() const {
  std::string out;
  for (const auto& stage : stages_) out += (out.empty() ? "" : " -> ") + stage->name();
  return out;
}

torch::Tensor step_distribution(const torch::Tensor& logits, const torch::Tensor& allowed, const torch::Tensor& codes,
                                const Vocabulary& vocabulary, const SamplingOptions& o) {
  return Sampler(o).distribution(logits, allowed, codes, vocabulary);
}

torch::Tensor draw(const torch::Tensor& distribution, std::mt19937_64& rng) {
  const auto d = distribution.detach().to(torch::kCPU, torch::kDouble).contiguous();
  const int64_t b = d.size(0), v = d.size(1);
  auto out = torch::empty({b}, torch::kLong);
  const double* p = d.data_ptr<double>();
  int64_t* o = out.data_ptr<int64_t>();
  for (int64_t r = 0; r < b; ++r) {
    const double u = static_cast<double>(rng() >> 11) * (1.0 / 9007199254740992.0);  // [0, 1), 53 bits
    const double* row = p + r * v;
    double total = 0;
    for (int64_t j = 0; j < v; ++j) total += row[j];
    const double target = u * total;
    double cum = 0;
    int64_t chosen = -1, last_positive = 0;
    for (int64_t j = 0; j < v; ++j) {
      if (!(row[j] > 0)) continue;
      last_positive = j;
      cum += row[j];
      if (cum > target) {
        chosen = j;
        break;
      }
    }
    o[r] = chosen >= 0 ? chosen : last_positive;  // rounding at the top end
  }
  return out;
}

}  // namespace ude2::generator
