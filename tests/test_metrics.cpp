#include <array>
#include <catch2/catch.hpp>
#include <cmath>
#include <torch/torch.h>

#include "helpers.h"
#include "metrics/metrics.h"

using namespace ude2;
using Catch::Matchers::Contains;
using ude2::test::error_of;

namespace {
torch::Tensor rows(std::initializer_list<std::initializer_list<double>> v) {
  std::vector<double> flat;
  int64_t cols = 0;
  for (const auto& r : v) {
    cols = static_cast<int64_t>(r.size());
    flat.insert(flat.end(), r.begin(), r.end());
  }
  return torch::tensor(flat, torch::kDouble).reshape({static_cast<int64_t>(v.size()), cols});
}
torch::Tensor longs(std::initializer_list<int64_t> v) { return torch::tensor(std::vector<int64_t>(v), torch::kLong); }
}  // namespace

TEST_CASE("metrics: FID is 0 on itself, |shift|^2 under a shift, and the closed form between Gaussians", "[metrics]") {
  torch::manual_seed(1);
  const auto a = torch::randn({500, 8}, torch::kFloat);
  CHECK(metrics::fid(a, a) == Approx(0).margin(1e-9));
  // Same samples shifted: identical covariances, so FID = |shift|^2 exactly.
  const auto shift = torch::tensor({1.0, -2.0, 0.5, 0.0, 0.0, 0.0, 0.0, 3.0}, torch::kFloat);
  CHECK(metrics::fid(a, a + shift) == Approx(1 + 4 + 0.25 + 9).epsilon(1e-6));

  // Non-commuting covariances: S1 = [[2,1],[1,2]], S2 = diag(1, 4). The eigenvalues of S1 S2 have
  // sum t = tr(S1 S2) = 10 and product d = det S1 det S2 = 12, so Tr (S1 S2)^{1/2} = sqrt(t + 2 sqrt(d)).
  metrics::GaussianStats g1{torch::tensor({0.0, 0.0}), rows({{2, 1}, {1, 2}})};
  metrics::GaussianStats g2{torch::tensor({1.0, 2.0}), rows({{1, 0}, {0, 4}})};
  const double expected = 5 + (4 + 5) - 2 * std::sqrt(10 + 2 * std::sqrt(12.0));
  CHECK(metrics::frechet_distance(g1, g2) == Approx(expected).epsilon(1e-12));
  CHECK(metrics::frechet_distance(g2, g1) == Approx(expected).epsilon(1e-12));

  // Sampled: N(0, I) against N(mu, 4 I) in 4-D: |mu|^2 + sum (1 - 2)^2 = 1 + 4.
  const auto x = torch::randn({40000, 4}, torch::kDouble);
  const auto y = 2 * torch::randn({40000, 4}, torch::kDouble) + torch::tensor({1.0, 0.0, 0.0, 0.0}, torch::kDouble);
  CHECK(metrics::fid(x, y) == Approx(5).margin(0.12));

  // A rank-deficient covariance (tiny negative eigenvalues after round-off) stays finite and >= 0.
  auto low_rank = torch::randn({100, 2}, torch::kDouble).matmul(torch::randn({2, 16}, torch::kDouble));
  const double f = metrics::fid(low_rank, low_rank * 1.0000001);
  CHECK(std::isfinite(f));
  CHECK(f >= 0);
  CHECK(f < 1e-3);  // the true value is ~1e-12; round-off in the near-zero eigenvalues leaves less than this

  CHECK_THAT(error_of([&] { metrics::fid(a, torch::randn({10, 7})); }), Contains("same feature size D"));
  CHECK_THAT(error_of([&] { metrics::fid(torch::randn({1, 8}), a); }), Contains("needs at least 2"));
  CHECK_THAT(error_of([&] { metrics::fid(torch::randn({8}), a); }), Contains("expected [N, D]"));
}

TEST_CASE("metrics: sqrtm_psd squares back", "[metrics]") {
  const auto s = rows({{4, 1, 0}, {1, 3, 1}, {0, 1, 2}});
  const auto r = metrics::sqrtm_psd(s);
  CHECK(torch::allclose(r.matmul(r), s, 1e-10, 1e-10));
  CHECK(torch::allclose(r, r.t()));
}

TEST_CASE("metrics: R-precision: 100% aligned, chance when random, hand-made batches of 2", "[metrics]") {
  torch::manual_seed(2);
  const auto t = torch::randn({320, 16});
  auto r = metrics::r_precision(t, t, 32, 7);
  for (int k = 0; k < 5; ++k) CHECK(r.top[k] == 1.0);
  CHECK(r.matching_score == Approx(0).margin(1e-12));
  CHECK(r.samples == 320);

  // Independent text and motion: top-k near k / 32 (6400 samples: standard error < 0.003).
  const auto a = torch::randn({6400, 16}), b = torch::randn({6400, 16});
  r = metrics::r_precision(a, b, 32, 3);
  for (int k = 1; k <= 5; ++k) CHECK(r.top[k - 1] == Approx(k / 32.0).margin(0.012));
  // Matching score of independent N(0, I_16) rows: E|x - y| = 2 Gamma(8.5) / Gamma(8) = 5.5683.
  CHECK(r.matching_score == Approx(2 * std::exp(std::lgamma(8.5) - std::lgamma(8.0))).epsilon(0.01));

  // Ties count against the true partner: constant embeddings rank last.
  r = metrics::r_precision(torch::ones({64, 4}), torch::ones({64, 4}));
  CHECK(r.top[4] == 0.0);

  // Batches of 2, no shuffle. Text 0 -> motions at 0.4 / 0.9, text 1 -> 0.6 / 0.1: both right.
  r = metrics::r_precision(rows({{0}, {1}}), rows({{0.4}, {0.9}}), 2);
  CHECK(r.top[0] == 1.0);
  CHECK(r.matching_score == Approx(0.25));
  // Text 0 -> 0.6 (true) / 0.2, text 1 -> 0.4 / 0.8 (true): both second.
  r = metrics::r_precision(rows({{0}, {1}}), rows({{0.6}, {0.2}}), 2);
  CHECK(r.top[0] == 0.0);
  CHECK(r.top[1] == 1.0);
  CHECK(r.matching_score == Approx(0.7));

  // The last partial batch is dropped; too few pairs or mismatched shapes are errors.
  CHECK(metrics::r_precision(torch::randn({70, 3}), torch::randn({70, 3})).samples == 64);
  CHECK_THAT(error_of([&] {
               metrics::r_precision(torch::randn({20, 3}), torch::randn({20, 3}));
             }),
             Contains("needs at least 32"));
  CHECK_THAT(error_of([&] {
               metrics::r_precision(torch::randn({40, 3}), torch::randn({40, 4}));
             }),
             Contains("same shape"));
}

TEST_CASE("metrics: diversity and multimodality", "[metrics]") {
  torch::manual_seed(3);
  // E|x - y| for x, y ~ N(0, I_64): 2 Gamma(32.5) / Gamma(32) = 11.2694; 300 pairs: standard error ~0.06.
  const double e64 = 2 * std::exp(std::lgamma(32.5) - std::lgamma(32.0));
  const auto x = torch::randn({4000, 64});
  const double d = metrics::diversity(x, 300, 5);
  CHECK(d == Approx(e64).margin(0.3));
  CHECK(metrics::diversity(x, 300, 5) == d);  // seeded
  CHECK(metrics::diversity(x, 300, 6) != d);
  CHECK(metrics::diversity(torch::ones({300, 5})) == 0.0);
  CHECK_THAT(error_of([&] { metrics::diversity(torch::randn({299, 5})); }), Contains("needs at least 300"));

  // MM: identical generations give 0; iid generations give E|x - y|.
  CHECK(metrics::multimodality(torch::ones({4, 30, 8})) == 0.0);
  const auto g = torch::randn({200, 30, 64});
  // Seed 1 draws 10 pairs with i != j (as in T2M, the two index lists are independent, so i == j may occur).
  CHECK(metrics::multimodality(g, 10, 1) == Approx(e64).margin(0.25));
  // Conditions far apart do not matter: only pairs within a condition are compared.
  const auto offsets = torch::arange(200, torch::kFloat).view({200, 1, 1}) * 100;
  CHECK(metrics::multimodality(g + offsets, 10, 1) == Approx(metrics::multimodality(g, 10, 1)).epsilon(1e-5));
  CHECK_THAT(error_of([&] { metrics::multimodality(torch::randn({3, 9, 4})); }), Contains("G >= 10"));

  // Grouped form: labels pick the groups, each drawing its own pairs; over 2,000 pairs, i == j happens with
  // probability 1/30 and counts 0, so the mean is E|x - y| * 29/30 (standard error ~0.05).
  const auto flat = (g + offsets).reshape({6000, 64});
  const auto labels = torch::arange(200).repeat_interleave(30);
  CHECK(metrics::multimodality_grouped(flat, labels, 10, 1) == Approx(e64 * 29 / 30).margin(0.15));
  auto few = labels.clone();
  few[0] = 999;
  CHECK_THAT(error_of([&] { metrics::multimodality_grouped(flat, few); }), Contains("condition 999 has 1 samples"));
}

TEST_CASE("metrics: BAS on beats, on a constructed motion, and gaussian_smooth as scipy", "[metrics]") {
  CHECK(metrics::beat_align_score({10, 20, 30}, {10, 20, 30}) == 1.0);
  // Every music beat 3 frames from the nearest motion beat: exp(-9 / (2 * 9)).
  CHECK(metrics::beat_align_score({10, 20, 30}, {13, 23}) == Approx(std::exp(-0.5)));
  CHECK(metrics::beat_align_score({20, 10}, {10, 15}) == Approx((1 + std::exp(-25.0 / 18)) / 2));
  CHECK(metrics::beat_align_score({}, {10}) == 0.0);
  CHECK_THAT(error_of([] { metrics::beat_align_score({1}, {}); }), Contains("no music beats"));

  // scipy gaussian_filter1d, sigma 0.5: radius 2, weights exp(-2 k^2) / 1.271341.
  const double total = 1 + 2 * std::exp(-2.0) + 2 * std::exp(-8.0);
  auto y = metrics::gaussian_smooth(torch::tensor({0.0, 0.0, 1.0, 0.0, 0.0}), 0.5);
  CHECK(y[2].item<double>() == Approx(1 / total));
  CHECK(y[0].item<double>() == Approx(std::exp(-8.0) / total));
  // 'reflect' boundary: x[-1] = x[0], x[-2] = x[1].
  y = metrics::gaussian_smooth(torch::tensor({1.0, 0.0, 0.0, 0.0, 0.0}), 0.5);
  CHECK(y[0].item<double>() == Approx((1 + std::exp(-2.0)) / total));
  CHECK(torch::allclose(metrics::gaussian_smooth(torch::full({7}, 2.5), 5), torch::full({7}, 2.5, torch::kDouble)));
  CHECK(metrics::local_minima(torch::tensor({3.0, 1.0, 2.0, 2.0, 0.0, 5.0, 4.0})) == std::vector<int64_t>{1, 4});

  // One joint moving along x with speed 1.1 - cos(2 pi (t - 15) / 30): slowest at t = 15, 45, 75, 105, 135.
  const int64_t frames = 151;
  auto joints = torch::zeros({frames, 1, 3}, torch::kDouble);
  double pos = 0;
  for (int64_t t = 1; t < frames; ++t) {
    pos += 1.1 - std::cos(2 * M_PI * (t - 1 - 15) / 30.0);
    joints[t][0][0] = pos;
  }
  const auto beats = metrics::motion_beats(joints);
  CHECK(beats == std::vector<int64_t>{15, 45, 75, 105, 135});
  CHECK(metrics::bas(joints, {45, 75, 105}) == 1.0);
  CHECK(metrics::bas(joints, {48, 78, 102}) == Approx(std::exp(-0.5)));
  CHECK(metrics::bas(joints, {30}) == Approx(std::exp(-225.0 / 18)));
  CHECK(metrics::bas_mean({joints, joints}, {{45}, {48}}) == Approx((1 + std::exp(-0.5)) / 2));
  CHECK_THAT(error_of([&] { metrics::bas(torch::zeros({10, 3}), {1}); }), Contains("expected [T, J, 3]"));
}

TEST_CASE("metrics: accuracy, I2I, retrieval and Simi on constructed clusters", "[metrics]") {
  const auto logits = rows({{2, 1}, {0, 3}, {1, 0}, {0, 1}});
  CHECK(metrics::accuracy(logits, longs({0, 1, 1, 1})) == 0.75);
  CHECK_THAT(error_of([&] { metrics::accuracy(logits, longs({0, 1, 2, 1})); }), Contains("logits have 2 classes"));
  CHECK_THAT(error_of([&] { metrics::accuracy(logits, longs({0, 1})); }), Contains("expected [4]"));

  // Two clusters of two points: (+-1, 0) around (0, 0) and (10, +-1) around (10, 0).
  const auto z = rows({{1, 0}, {-1, 0}, {10, 1}, {10, -1}});
  const auto lab = longs({0, 0, 1, 1});
  // intra = 1 for all; inter = 9, 11, sqrt(101), sqrt(101).
  const double inter2 = (9 + 11 + 2 * std::sqrt(101.0)) / 4;
  CHECK(metrics::i2i(z, lab) == Approx(1 / inter2));
  CHECK(metrics::i2i(z, longs({3, 3, 7, 7})) == Approx(1 / inter2));  // any label values
  // Given centres, a third one at (0, 10): inter is the mean distance to the two other centres.
  const auto centres = rows({{0, 0}, {10, 0}, {0, 10}});
  const double inter3 = ((9 + std::sqrt(101.0)) / 2 + (11 + std::sqrt(101.0)) / 2 +
                         (std::sqrt(101.0) + std::sqrt(181.0)) / 2 + (std::sqrt(101.0) + std::sqrt(221.0)) / 2) /
                        4;
  CHECK(metrics::i2i(z, lab, centres) == Approx(1 / inter3));
  CHECK(metrics::nearest_centre_accuracy(z, centres, lab) == 1.0);
  CHECK(metrics::nearest_centre_accuracy(z, centres, longs({0, 2, 1, 1})) == 0.75);
  CHECK_THAT(error_of([&] { metrics::i2i(z, longs({0, 0, 0, 0})); }), Contains("at least 2 distinct labels"));
  CHECK_THAT(error_of([&] { metrics::i2i(z, longs({0, 0, 5, 1}), centres); }), Contains("3 centres"));
  CHECK(metrics::i2i(z.to(torch::kFloat), lab) == Approx(1 / inter2));  // float32 read in place
  auto bad = z.clone();
  bad[2][1] = std::nan("");
  CHECK_THAT(error_of([&] { metrics::i2i(bad, lab); }), Contains("i2i: embeddings holds non-finite values"));
  CHECK_THAT(error_of([&] { metrics::i2i(z, lab, rows({{0, 0, 0}, {1, 1, 1}})); }), Contains("same D"));

  const auto eye = torch::eye(3, torch::kDouble);
  CHECK(metrics::retrieval_top1(eye, eye) == 1.0);
  CHECK(metrics::retrieval_top1(eye, eye.index_select(0, longs({1, 0, 2}))) == Approx(1 / 3.0));
  CHECK(metrics::retrieval_top1(eye * 2, eye, metrics::Similarity::euclidean) == 1.0);
  CHECK(metrics::retrieval_top1(torch::ones({3, 2}), torch::ones({3, 2})) == 0.0);  // ties count against

  CHECK(metrics::mean_pair_cosine(rows({{1, 0}, {1, 1}}), rows({{1, 0}, {-1, 1}})) == Approx(0.5));
  CHECK(metrics::mean_pair_cosine(rows({{0, 0}, {2, 0}}), rows({{1, 0}, {-3, 0}})) == Approx(-0.5));
}

TEST_CASE("metrics: code counts, activation rate, perplexity", "[metrics]") {
  const auto c = metrics::code_counts(longs({0, 2, 2, 2}).view({2, 2}), 4);
  CHECK(torch::equal(c, torch::tensor({1.0, 0.0, 3.0, 0.0}, torch::kDouble)));
  auto u = metrics::code_usage(torch::tensor({4.0, 0.0, 4.0, 0.0}));
  CHECK(u.active == 2);
  CHECK(u.activation_rate == 0.5);
  CHECK(u.perplexity == Approx(2));
  CHECK(metrics::code_usage(torch::ones({8})).perplexity == Approx(8));
  CHECK(metrics::code_usage(torch::zeros({8})).perplexity == 0.0);
  CHECK_THAT(error_of([] { metrics::code_counts(torch::tensor({0, 5}), 4); }), Contains("[0, 4)"));
  CHECK_THAT(error_of([] { metrics::code_usage(torch::tensor({1.0, -1.0})); }), Contains(">= 0"));
}

TEST_CASE("metrics: MPJPE / MPJVE / MPJAE on a hand-made case, with a mask, streamed", "[metrics]") {
  // One clip, 3 frames, 2 joints. Joint 0's error is (0,0,0), (3,4,0), (0,0,0); joint 1 is exact.
  auto gt = torch::zeros({1, 3, 2, 3}, torch::kDouble);
  auto pred = gt.clone();
  pred[0][1][0][0] = 3;
  pred[0][1][0][1] = 4;
  // Per joint-frame: |d| = 0, 5, 0 (joint 0) -> MPJPE = 5 / 6; differences 5, 5 -> 10 / 4;
  // second difference |(-6, -8, 0)| = 10 -> 10 / 2.
  auto e = metrics::joint_errors(pred, gt);
  CHECK(e.mpjpe == Approx(5.0 / 6));
  CHECK(e.mpjve == Approx(10.0 / 4));
  CHECK(e.mpjae == Approx(10.0 / 2));
  // The official F.l1_loss forms: mean |component| over (t, j, xyz): (3 + 4) / 18; (7 + 7) / 12; (6 + 8) / 6.
  CHECK(e.mpjpe_l1 == Approx(7.0 / 18));
  CHECK(e.mpjve_l1 == Approx(14.0 / 12));
  CHECK(e.mpjae_l1 == Approx(14.0 / 6));
  // Frame 2 invalid: positions of frames 0, 1; one difference; no second difference.
  const auto mask = torch::tensor({true, true, false}).view({1, 3});
  e = metrics::joint_errors(pred, gt, mask);
  CHECK(e.mpjpe == Approx(5.0 / 4));
  CHECK(e.mpjve == Approx(5.0 / 2));
  CHECK(e.mpjae == 0.0);
  // [T, J, 3] without a batch is the same clip.
  CHECK(metrics::joint_errors(pred[0], gt[0]).mpjpe == Approx(5.0 / 6));

  // Streaming equals one call on the concatenation.
  torch::manual_seed(4);
  const auto p1 = torch::randn({2, 10, 5, 3}), g1 = torch::randn({2, 10, 5, 3});
  const auto p2 = torch::randn({3, 10, 5, 3}), g2 = torch::randn({3, 10, 5, 3});
  auto m1 = torch::rand({2, 10}) > 0.3, m2 = torch::rand({3, 10}) > 0.3;
  metrics::JointErrorAccumulator acc;
  acc.add(p1, g1, m1);
  acc.add(p2, g2, m2);
  const auto all = metrics::joint_errors(torch::cat({p1, p2}), torch::cat({g1, g2}), torch::cat({m1, m2}));
  CHECK(acc.mean().mpjpe == Approx(all.mpjpe));
  CHECK(acc.mean().mpjve == Approx(all.mpjve));
  CHECK(acc.mean().mpjae == Approx(all.mpjae));
  CHECK(acc.positions() == torch::cat({m1, m2}).sum().item<int64_t>() * 5);

  CHECK_THAT(error_of([&] {
               metrics::joint_errors(torch::zeros({2, 3}), torch::zeros({2, 3}));
             }),
             Contains("expected [B, T, J, 3]"));
  CHECK_THAT(error_of([&] { metrics::joint_errors(pred, gt, torch::ones({3}, torch::kBool)); }),
             Contains("[B, T] = [1, 3]"));
  CHECK_THAT(error_of([&] { metrics::joint_errors(pred, torch::zeros({1, 3, 3, 3})); }), Contains("same shape"));
}

namespace {

// The thread count of LibTorch's pool for one scope, then the previous one back.
struct ThreadsFor {
  explicit ThreadsFor(int n) : saved(at::get_num_threads()) { at::set_num_threads(n); }
  ~ThreadsFor() { at::set_num_threads(saved); }
  int saved;
};

// FID by its definition in float64, the slow way: covariances by numpy.cov's formula and Tr (S1 S2)^{1/2} as the
// sum of the square roots of the (general, complex) eigenvalues of S1 S2, real part, as scipy's sqrtm gives.
double reference_fid(const torch::Tensor& a, const torch::Tensor& b) {
  const auto x = a.to(torch::kDouble), y = b.to(torch::kDouble);
  const auto cov = [](const torch::Tensor& v) {
    const auto c = v - v.mean(0, true);
    return torch::matmul(c.t(), c) / static_cast<double>(v.size(0) - 1);
  };
  const auto s1 = cov(x), s2 = cov(y);
  const auto lambda = torch::linalg_eigvals(torch::matmul(s1, s2));
  const double tr_sqrt = torch::real(torch::sqrt(lambda)).sum().item<double>();
  const double mean_term = (x.mean(0) - y.mean(0)).pow(2).sum().item<double>();
  return mean_term + s1.trace().item<double>() + s2.trace().item<double>() - 2 * tr_sqrt;
}

// MPJPE / MPJVE / MPJAE sums by their definition with tensor ops (the first form of joint_errors).
std::array<double, 3> reference_joint_errors(const torch::Tensor& pred, const torch::Tensor& gt, torch::Tensor valid) {
  auto diff = pred.to(torch::kDouble) - gt.to(torch::kDouble);
  std::array<double, 3> out{};
  for (int order = 0; order < 3; ++order) {
    if (order > 0) {
      if (diff.size(1) < 2) break;
      diff = diff.slice(1, 1) - diff.slice(1, 0, -1);
      valid = valid.slice(1, 1).logical_and(valid.slice(1, 0, -1));
    }
    const auto n = valid.sum().item<int64_t>() * diff.size(2);
    const double sum = (diff.norm(2, 3) * valid.to(torch::kDouble).unsqueeze(2)).sum().item<double>();
    out[order] = n > 0 ? sum / static_cast<double>(n) : 0.0;
  }
  return out;
}

}  // namespace

TEST_CASE("metrics: FID equals its float64 definition (general eigenvalues of S1 S2) on random data", "[metrics]") {
  torch::manual_seed(21);
  // D = 300 and 301: blocked covariances with a ragged last block; N < D: a singular S1 (no Cholesky factor).
  for (const auto& [n, d] : {std::pair<int64_t, int64_t>{600, 300}, {700, 301}, {120, 300}, {50, 7}}) {
    INFO("N " << n << ", D " << d);
    const auto mix = torch::randn({d, d}, torch::kDouble) / std::sqrt(static_cast<double>(d));
    const auto a = torch::randn({n, d}).matmul(mix.to(torch::kFloat)) + 0.1;
    const auto b = 1.2 * torch::randn({n + 30, d}) - 0.05;
    const double expected = reference_fid(a, b);
    CHECK(metrics::fid(a, b) == Approx(expected).epsilon(1e-6));
    CHECK(metrics::fid(b, a) == Approx(expected).epsilon(1e-6));
    // The covariance equals numpy.cov's to double rounding, exactly symmetric, on 1 and 2 threads.
    const auto x = a.to(torch::kDouble), c = x - x.mean(0, true);
    const auto cov = torch::matmul(c.t(), c) / static_cast<double>(n - 1);
    for (int threads : {1, 2}) {
      ThreadsFor scope(threads);
      const auto g = metrics::gaussian_stats(a);
      CHECK((g.sigma - cov).abs().max().item<double>() < 1e-12 * cov.abs().max().item<double>());
      CHECK(torch::equal(g.sigma, g.sigma.t()));
      CHECK(metrics::fid(a, b) == Approx(expected).epsilon(1e-6));
    }
  }
}

TEST_CASE("metrics: MPJPE / MPJVE / MPJAE equal their tensor definition, batched or clip by clip, any threads",
          "[metrics]") {
  torch::manual_seed(22);
  for (const auto& [t, dtype] : {std::pair<int64_t, torch::Dtype>{9, torch::kFloat},
                                 {9, torch::kDouble},
                                 {2, torch::kFloat},
                                 {1, torch::kDouble}}) {
    INFO("T " << t << ", dtype " << dtype);
    const auto gt = torch::randn({6, t, 4, 3}, dtype);
    const auto pred = gt + 0.1 * torch::randn({6, t, 4, 3}, dtype);
    const auto mask = torch::rand({6, t}) > 0.25;
    const auto expected = reference_joint_errors(pred, gt, mask);
    metrics::JointErrors one, two;
    {
      ThreadsFor scope(1);
      one = metrics::joint_errors(pred, gt, mask);
    }
    {
      ThreadsFor scope(2);
      two = metrics::joint_errors(pred, gt, mask);
    }
    CHECK(one.mpjpe == Approx(expected[0]).epsilon(1e-12));
    CHECK(one.mpjve == Approx(expected[1]).epsilon(1e-12));
    CHECK(one.mpjae == Approx(expected[2]).epsilon(1e-12));
    CHECK(one.mpjpe == two.mpjpe);  // clips are summed in order: the same bits on any thread count
    CHECK(one.mpjve == two.mpjve);
    CHECK(one.mpjae == two.mpjae);
    // Clip by clip through the accumulator, and a strided (non-contiguous) view, give the same means.
    metrics::JointErrorAccumulator acc;
    for (int64_t b = 0; b < 6; ++b) acc.add(pred[b], gt[b], mask[b]);
    CHECK(acc.mean().mpjpe == Approx(expected[0]).epsilon(1e-12));
    CHECK(acc.mean().mpjve == Approx(expected[1]).epsilon(1e-12));
    CHECK(acc.mean().mpjae == Approx(expected[2]).epsilon(1e-12));
    const auto strided = torch::cat({pred, pred}, 2).narrow(2, 0, 4);
    CHECK(metrics::joint_errors(strided, gt, mask).mpjpe == one.mpjpe);
  }
  // A NaN in a frame outside the mask does not reach the sums.
  const auto gt = torch::randn({2, 6, 3, 3});
  auto pred = gt + 0.1;
  auto mask = torch::ones({2, 6}, torch::kBool);
  mask[1][4] = false;
  const auto clean = metrics::joint_errors(pred, gt, mask);
  pred[1][4][2][0] = std::nan("");
  const auto masked = metrics::joint_errors(pred, gt, mask);
  CHECK(masked.mpjpe == clean.mpjpe);
  CHECK(masked.mpjae == clean.mpjae);
  CHECK(std::isnan(metrics::joint_errors(pred, gt).mpjpe));
  // Mixed dtypes are read as double.
  const auto g = torch::randn({2, 5, 3, 3});
  CHECK(metrics::joint_errors(g.to(torch::kDouble) + 1, g).mpjpe == Approx(std::sqrt(3.0)));
}

TEST_CASE("metrics: mean joint speed equals its tensor definition; bas_mean is the mean of bas on any threads",
          "[metrics]") {
  torch::manual_seed(23);
  std::vector<torch::Tensor> clips;
  std::vector<std::vector<int64_t>> beats;
  for (int i = 0; i < 9; ++i) {
    clips.push_back(torch::randn({120 + 7 * i, 5, 3}).cumsum(0) * 0.01);
    beats.push_back({5 + i, 30 + i, 61, 90});
  }
  const auto x = clips[3].to(torch::kDouble);
  const auto expected = (x.slice(0, 1) - x.slice(0, 0, -1)).norm(2, 2).mean(1);
  CHECK((metrics::mean_joint_speed(clips[3]) - expected).abs().max().item<double>() < 1e-15);
  double total = 0;
  for (size_t i = 0; i < clips.size(); ++i) total += metrics::bas(clips[i], beats[i]);
  for (int threads : {1, 2}) {
    ThreadsFor scope(threads);
    CHECK(metrics::bas_mean(clips, beats) == total / static_cast<double>(clips.size()));
  }
  // The first bad clip is the one named, whatever the threads.
  auto bad = clips;
  bad[4] = torch::zeros({1, 5, 3});
  bad[6] = torch::zeros({5, 3});
  CHECK_THAT(error_of([&] { metrics::bas_mean(bad, beats); }), Contains("[1, 5, 3]"));
  auto no_beats = beats;
  no_beats[2].clear();
  CHECK_THAT(error_of([&] { metrics::bas_mean(bad, no_beats); }), Contains("clip 2 has no music beats"));
}

TEST_CASE("metrics: repetitions give mean +- 1.96 sd / sqrt(R)", "[metrics]") {
  auto r = metrics::summarize({1, 2, 3, 4});
  CHECK(r.mean == 2.5);
  CHECK(r.ci95 == Approx(1.96 * std::sqrt(1.25) / 2));
  CHECK(metrics::format_ci(r) == "2.50 \u00b1 1.10");
  CHECK(metrics::format_ci(metrics::summarize({0.5448, 0.5448}), 2, 100) == "54.48 \u00b1 0.00");
  std::vector<uint64_t> seeds;
  r = metrics::repeat(
      [&](uint64_t s) {
        seeds.push_back(s);
        return static_cast<double>(s);
      },
      20, 100);
  CHECK(seeds.front() == 100);
  CHECK(seeds.back() == 119);
  CHECK(r.mean == Approx(109.5));
  CHECK(r.values.size() == 20);
  const auto many = metrics::repeat_many([](uint64_t s) { return std::vector<double>{1.0, double(s)}; }, 3, 0);
  REQUIRE(many.size() == 2);
  CHECK(many[0].ci95 == 0.0);
  CHECK(many[1].mean == 1.0);
  CHECK_THAT(error_of([] { metrics::repeat([](uint64_t) { return 0.0; }, 0); }), Contains("repeats must be >= 1"));
}

TEST_CASE("metrics: I2I equals its tensor definition, the same figure on 1 and 2 threads", "[metrics]") {
  torch::manual_seed(29);
  const auto z = torch::randn({700, 64}) + torch::randint(5, {700, 1}).to(torch::kFloat) * 3;
  const auto labels = torch::randint(5, {700}, torch::kLong) * 2 + 1;  // values 1, 3, ..., 9
  // The definition with tensors: class means of the labels present, cdist, own vs the mean of the others.
  const auto x = z.to(torch::kDouble);
  const auto [uniq, inverse] = torch::_unique(labels, true, true);
  const int64_t c = uniq.size(0);
  const auto centres = torch::zeros({c, 64}, torch::kDouble).index_add_(0, inverse, x) /
                       torch::bincount(inverse, {}, c).to(torch::kDouble).unsqueeze(1);
  const auto dist = torch::cdist(x, centres);
  const auto intra = dist.gather(1, inverse.unsqueeze(1)).squeeze(1);
  const auto inter = (dist.sum(1) - intra) / static_cast<double>(c - 1);
  const double expected = intra.mean().item<double>() / inter.mean().item<double>();
  double first = 0;
  for (int threads : {1, 2}) {
    ThreadsFor scope(threads);
    const double got = metrics::i2i(z, labels);
    CHECK(std::abs(got - expected) < 1e-12 * expected);
    if (threads == 1) first = got;
    else CHECK(got == first);
  }
}
