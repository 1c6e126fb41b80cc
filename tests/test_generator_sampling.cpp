// Sampling of the generator: top-k / top-p masks, temperature, greedy, and semantic-aware sampling (Eq. 5)
// against distributions computed by hand on a 3-code codebook in 2-D.
#include <catch2/catch.hpp>

#include <cmath>
#include <random>
#include <vector>

#include <torch/torch.h>

#include "core/config.h"
#include "core/cpu.h"
#include "generator/sampling.h"
#include "helpers.h"

using namespace ude2;
using namespace ude2::generator;
using Catch::Matchers::Contains;

namespace {

// K = 3 codes: z0 = (0, 0), z1 = (3, 0), z2 = (0, 4); ||z0 - z1|| = 3, ||z0 - z2|| = 4, ||z1 - z2|| = 5.
torch::Tensor codes3() { return torch::tensor({0.0, 0.0, 3.0, 0.0, 0.0, 4.0}).view({3, 2}); }

// Logits [1, 6] whose motion part is log(p) and whose specials (SOS, EOS, PAD) are given.
torch::Tensor logits_of(std::vector<double> p, double sos, double eos, double pad) {
  std::vector<double> v;
  for (double x : p) v.push_back(std::log(x));
  v.push_back(sos);
  v.push_back(eos);
  v.push_back(pad);
  return torch::tensor(v, torch::kDouble).view({1, 6});
}

torch::Tensor allowed(bool eos) {
  auto a = torch::tensor({1, 1, 1, 0, eos ? 1 : 0, 0}, torch::kLong).to(torch::kBool).view({1, 6});
  return a;
}

SamplingOptions sas(double t) {
  SamplingOptions o;
  o.kind = "semantic_aware";
  o.top_k = 0;
  o.top_p = 1.0;
  o.temperature = 1.0;
  o.sas_temperature = t;
  return o;
}

void require_row(const torch::Tensor& got, std::vector<double> want, double tol = 1e-6) {
  REQUIRE(got.dim() == 2);
  REQUIRE(got.size(1) == static_cast<int64_t>(want.size()));
  const auto g = got.to(torch::kDouble);
  for (size_t j = 0; j < want.size(); ++j) {
    INFO("entry " << j);
    REQUIRE(g[0][static_cast<int64_t>(j)].item<double>() == Approx(want[j]).margin(tol));
  }
}

std::vector<bool> as_bools(const torch::Tensor& mask) {
  std::vector<bool> out;
  for (int64_t j = 0; j < mask.size(1); ++j) out.push_back(mask[0][j].item<bool>());
  return out;
}

}  // namespace

TEST_CASE("semantic-aware sampling equals Eq. 5 computed by hand on a 3-code codebook", "[sampling]") {
  const Vocabulary v{3};
  SECTION("argmax code 0, t = 1") {
    // p = (0.5, 0.3, 0.2): y = 0; d = (0, 3, 4); w ∝ (1, e^-3, e^-4);
    // w * p ∝ (0.5, 0.3 e^-3, 0.2 e^-4) = (0.5, 0.0149361, 0.0036631) / 0.5185992.
    const auto d = step_distribution(logits_of({0.5, 0.3, 0.2}, -9, -9, -9), allowed(false), codes3(), v, sas(1.0));
    require_row(d, {0.9641356, 0.0288009, 0.0070635, 0, 0, 0});
  }
  SECTION("argmax code 2, t = 2") {
    // p = (0.2, 0.3, 0.5): y = 2; d = (4, 5, 0); w ∝ (e^-2, e^-2.5, 1);
    // w * p ∝ (0.0270671, 0.0246255, 0.5) / 0.5516926.
    const auto d = step_distribution(logits_of({0.2, 0.3, 0.5}, -9, -9, -9), allowed(false), codes3(), v, sas(2.0));
    require_row(d, {0.0490618, 0.0446363, 0.9063019, 0, 0, 0});
  }
  SECTION("a special-token argmax that may not come next forces the most likely motion code") {
    // SOS and PAD have the largest logits, EOS too but is not allowed: y is code 0, as in the first case.
    const auto d = step_distribution(logits_of({0.5, 0.3, 0.2}, 5, 5, 5), allowed(false), codes3(), v, sas(1.0));
    require_row(d, {0.9641356, 0.0288009, 0.0070635, 0, 0, 0});
  }
  SECTION("an allowed EOS argmax ends the row; an allowed EOS below the argmax leaves Eq. 5 unchanged") {
    const auto ends = step_distribution(logits_of({0.5, 0.3, 0.2}, 5, 1.0, 5), allowed(true), codes3(), v, sas(1.0));
    require_row(ends, {0, 0, 0, 0, 1, 0});
    const auto goes_on =
        step_distribution(logits_of({0.5, 0.3, 0.2}, 5, std::log(0.4), 5), allowed(true), codes3(), v, sas(1.0));
    require_row(goes_on, {0.9641356, 0.0288009, 0.0070635, 0, 0, 0});
  }
  SECTION("the weights alone") {
    const auto w = semantic_weights(codes3(), torch::tensor({0}, torch::kLong), 1.0);
    const double z = 1 + std::exp(-3.0) + std::exp(-4.0);
    require_row(w, {1 / z, std::exp(-3.0) / z, std::exp(-4.0) / z});
  }
  SECTION("the official cosine kernel: softmax(cos / t), a zero code at cosine 0") {
    // Anchor code 1 = (3, 0): cos = (0, 1, 0) against (0, 0), (3, 0), (0, 4); t = 2: w ∝ (1, e^0.5, 1).
    const auto w = semantic_weights(codes3(), torch::tensor({1}, torch::kLong), 2.0, "cosine");
    const double z = 2 + std::exp(0.5);
    require_row(w, {1 / z, std::exp(0.5) / z, 1 / z});
    // Through a step: p = (0.2, 0.3, 0.5), y = 2 = (0, 4): w ∝ (1, 1, e^0.5), w * p ∝ (0.2, 0.3, 0.8243606).
    auto o = sas(2.0);
    o.sas_kernel = "cosine";
    const auto d = step_distribution(logits_of({0.2, 0.3, 0.5}, -9, -9, -9), allowed(false), codes3(), v, o);
    const double n = 0.5 + 0.5 * std::exp(0.5);
    require_row(d, {0.2 / n, 0.3 / n, 0.5 * std::exp(0.5) / n, 0, 0, 0});
    CHECK_THAT(test::error_of([] { semantic_weights(codes3(), torch::tensor({1}, torch::kLong), 2.0, "dot"); }),
               Contains("kernel 'dot' is not one of l2, cosine"));
  }
}

TEST_CASE("top-k and top-p keep the tokens they should", "[sampling]") {
  const auto logits = torch::tensor({1.0, 5.0, 3.0, 4.0}).view({1, 4});
  CHECK(as_bools(top_k_keep(logits, 2)) == std::vector<bool>{false, true, false, true});
  CHECK(as_bools(top_k_keep(logits, 1)) == std::vector<bool>{false, true, false, false});
  CHECK(as_bools(top_k_keep(logits, 0)) == std::vector<bool>{true, true, true, true});
  CHECK(as_bools(top_k_keep(logits, 9)) == std::vector<bool>{true, true, true, true});
  // probabilities (0.15, 0.5, 0.05, 0.3): in order 0.5 | 0.3 (0.5 before it) | 0.15 (0.8) | 0.05 (0.95).
  const auto nucleus = torch::tensor({0.15, 0.5, 0.05, 0.3}).log().view({1, 4});
  CHECK(as_bools(top_p_keep(nucleus, 0.45)) == std::vector<bool>{false, true, false, false});
  CHECK(as_bools(top_p_keep(nucleus, 0.7)) == std::vector<bool>{false, true, false, true});
  CHECK(as_bools(top_p_keep(nucleus, 0.9)) == std::vector<bool>{true, true, false, true});
  CHECK(as_bools(top_p_keep(nucleus, 0.97)) == std::vector<bool>{true, true, true, true});
  CHECK(as_bools(top_p_keep(nucleus, 1.0)) == std::vector<bool>{true, true, true, true});
}

TEST_CASE("sample, temperature and greedy distributions", "[sampling]") {
  const Vocabulary v{3};
  SamplingOptions o;
  o.kind = "sample";
  o.top_k = 2;
  o.top_p = 1.0;
  // top-2 of (0.5, 0.3, 0.2) renormalised: (0.625, 0.375, 0).
  require_row(step_distribution(logits_of({0.5, 0.3, 0.2}, 9, 9, 9), allowed(false), codes3(), v, o),
              {0.625, 0.375, 0, 0, 0, 0});
  // temperature 2 halves the logits: (2 ln 2, 0, 0) / 2 -> probabilities (2, 1, 1) / 4.
  o.top_k = 0;
  o.temperature = 2.0;
  const auto t = torch::tensor({2 * std::log(2.0), 0.0, 0.0, 0.0, 0.0, 0.0}, torch::kDouble).view({1, 6});
  require_row(step_distribution(t, allowed(false), codes3(), v, o), {0.5, 0.25, 0.25, 0, 0, 0});
  // greedy: one-hot on the allowed argmax (SOS's larger logit is not allowed).
  o.kind = "greedy";
  const auto g = torch::tensor({1.0, 3.0, 2.0, 10.0, -1.0, 10.0}, torch::kDouble).view({1, 6});
  require_row(step_distribution(g, allowed(false), codes3(), v, o), {0, 1, 0, 0, 0, 0});
}

TEST_CASE("draws follow the distribution and repeat with the seed", "[sampling]") {
  const auto d = torch::tensor({0.2, 0.0, 0.5, 0.3}).view({1, 4}).repeat({1000, 1}) * 7.0;  // unnormalised rows
  std::mt19937_64 a(42), b(42), c(43);
  const auto x = draw(d, a), y = draw(d, b), z = draw(d, c);
  REQUIRE(torch::equal(x, y));
  REQUIRE_FALSE(torch::equal(x, z));
  std::vector<double> counts(4, 0);
  for (int rep = 0; rep < 20; ++rep) {
    const auto s = draw(d, a);
    for (int64_t i = 0; i < s.size(0); ++i) counts[s[i].item<int64_t>()] += 1;
  }
  CHECK(counts[1] == 0);  // zero mass is never drawn
  CHECK(counts[0] / 20000 == Approx(0.2).margin(0.015));
  CHECK(counts[2] / 20000 == Approx(0.5).margin(0.015));
  CHECK(counts[3] / 20000 == Approx(0.3).margin(0.015));
}

TEST_CASE("sampling options are checked with messages that name the key", "[sampling]") {
  SamplingOptions o;
  o.kind = "beam";
  CHECK_THAT(test::error_of([&] { check(o); }), Contains("sampling.kind") && Contains("beam"));
  o = SamplingOptions{};
  o.top_p = 0;
  CHECK_THAT(test::error_of([&] { check(o); }), Contains("sampling.top_p"));
  const auto doc = config::from_string(R"({"kind": "semantic_aware", "top_p": 0})", "sampling.json");
  CHECK_THAT(test::error_of([&] { config::parse<SamplingOptions>(doc); }), Contains("top_p"));
  const auto bad_kind = config::from_string(R"({"kind": "nucleus"})", "sampling.json");
  CHECK_THAT(test::error_of([&] { config::parse<SamplingOptions>(bad_kind); }), Contains("kind"));
}

TEST_CASE("semantic weights of float codes on both ISA paths equal the formula in double tensor ops", "[sampling]") {
  std::vector<cpu::Isa> isas{cpu::Isa::portable};
  if (cpu::has_avx2()) isas.push_back(cpu::Isa::avx2);
  else WARN("no AVX2 on this CPU: only the portable distances are tested");
  for (const auto isa : isas)
    for (const int64_t dim : {64, 12, 7}) {  // AVX2: 8-wide, 4-wide, and 7 on the portable loop
      const cpu::ScopedIsa scoped(isa);
      INFO(cpu::isa_name(isa) << ", dim " << dim);
      torch::manual_seed(4);
      const auto codes = torch::randn({50, dim});
      const auto anchor = torch::tensor({3, 49, 0}, torch::kLong);
      const auto c = codes.to(torch::kDouble);
      const auto z = c.index_select(0, anchor);
      const auto want = torch::softmax(-(z.unsqueeze(1) - c.unsqueeze(0)).pow(2).sum(-1).sqrt() / 2.0, -1);
      const auto got = ude2::generator::semantic_weights(codes, anchor, 2.0);
      CHECK(got.scalar_type() == torch::kDouble);
      CHECK(torch::allclose(got, want, 1e-12, 1e-14));
    }
}

TEST_CASE("the sampler chain: each kind's stages in order, a chain of one's own, and what a chain must do",
          "[sampling]") {
  SamplingOptions o;
  o.kind = "semantic_aware";
  o.top_k = 20;
  o.sas_temperature = 2;
  CHECK(Sampler(o).describe() == "temperature 1 -> top-k 20 -> softmax -> semantic-aware l2 t 2");
  o.kind = "sample";
  o.top_k = 0;
  o.top_p = 0.9;
  o.temperature = 0.7;
  CHECK(Sampler(o).describe() == "temperature 0.7 -> top-p 0.9 -> softmax");  // a filter that keeps all is left out
  o.kind = "greedy";
  CHECK(Sampler(o).describe() == "greedy");
  o.kind = "beam";
  CHECK_THAT(test::error_of([&] { Sampler s(o); }), Contains("sampling.kind: 'beam' is not one of"));
  // Stages of a chain of one's own, in any order the state allows: top-k 1 of the tempered logits is the argmax.
  struct TopOne : SamplerStage {
    void apply(SamplerState& s) const override { s.keep = s.keep.logical_and(top_k_keep(s.logits, 1)); }
    std::string name() const override { return "top-1"; }
  };
  struct Uniform : SamplerStage {
    void apply(SamplerState& s) const override { s.probs = s.keep.to(torch::kDouble) / s.keep.sum(1, true); }
    std::string name() const override { return "uniform over kept"; }
  };
  const Vocabulary v{3};
  const Sampler own({std::make_shared<TopOne>(), std::make_shared<Uniform>()});
  CHECK(own.describe() == "top-1 -> uniform over kept");
  require_row(own.distribution(logits_of({0.2, 0.5, 0.3}, -9, -9, -9), allowed(false), codes3(), v),
              {0, 1, 0, 0, 0, 0});
  // A chain that makes no distribution, semantic-aware before softmax, no stages: errors saying so.
  const Sampler keeps_only({std::make_shared<TopOne>()});
  CHECK_THAT(test::error_of([&] {
               keeps_only.distribution(logits_of({0.2, 0.5, 0.3}, -9, -9, -9), allowed(false), codes3(), v);
             }),
             Contains("the chain top-1 makes no distribution"));
  CHECK_THAT(test::error_of([] { Sampler empty(std::vector<std::shared_ptr<const SamplerStage>>{}); }),
             Contains("a sampler chain needs at least one stage"));
}
