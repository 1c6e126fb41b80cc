#include "metrics/metrics.h"

#include <ATen/Dispatch.h>
#include <torch/torch.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <map>
#include <numeric>
#include <random>

#include "core/error.h"
#include "core/parallel.h"

namespace ude2::metrics {

namespace {

std::string shape_of(const torch::Tensor& t) { return t.defined() ? std::string(c10::str(t.sizes())) : "none"; }

torch::Tensor as_double(const torch::Tensor& t) { return t.detach().to(torch::kCPU, torch::kDouble).contiguous(); }

// Values per parallel task of the elementwise loops below.
constexpr int64_t kElementGrain = 1 << 15;

// `t` as a contiguous CPU float64 tensor (itself when it is one), checked for non-finite values in the same pass:
// one loop over the values instead of a conversion, an isfinite and a reduction (each a pass over 40 MB for FID).
torch::Tensor finite_double(const torch::Tensor& t, const char* fn, const char* name) {
  torch::Tensor src = t.detach();
  if (!src.device().is_cpu() || (src.scalar_type() != torch::kFloat && src.scalar_type() != torch::kDouble))
    src = src.to(torch::kCPU, torch::kDouble);
  src = src.contiguous();
  const bool in_place = src.scalar_type() == torch::kDouble;
  torch::Tensor out = in_place ? src : torch::empty(src.sizes(), src.options().dtype(torch::kDouble));
  std::atomic<bool> finite{true};
  AT_DISPATCH_FLOATING_TYPES(src.scalar_type(), "finite_double", [&] {
    const scalar_t* p = src.data_ptr<scalar_t>();
    double* q = out.data_ptr<double>();
    parallel::chunks(src.numel(), kElementGrain, [&](int64_t begin, int64_t end) {
      bool ok = true;
      if (in_place) {
        for (int64_t i = begin; i < end; ++i) ok &= std::isfinite(static_cast<double>(p[i]));
      } else {
        for (int64_t i = begin; i < end; ++i) {
          q[i] = static_cast<double>(p[i]);
          ok &= std::isfinite(q[i]);
        }
      }
      if (!ok) finite.store(false);
    });
  });
  if (!finite.load()) throw UserError(std::string(fn) + ": " + name + " holds non-finite values");
  return out;
}

// The shape rules of features: [N, D] with N >= min_rows and D >= 1.
void features_shape(const torch::Tensor& t, const char* fn, const char* name, int64_t min_rows) {
  if (!t.defined() || t.dim() != 2)
    throw UserError(std::string(fn) + ": " + name + " has shape " + shape_of(t) + ", expected [N, D]");
  if (t.size(0) < min_rows)
    throw UserError(std::string(fn) + ": " + name + " has " + std::to_string(t.size(0)) + " rows, needs at least " +
                    std::to_string(min_rows));
  if (t.size(1) < 1) throw UserError(std::string(fn) + ": " + name + " has no feature columns (D = 0)");
}

// [N, D] finite floating features with N >= min_rows, as float64.
torch::Tensor features_arg(const torch::Tensor& t, const char* fn, const char* name, int64_t min_rows = 1) {
  features_shape(t, fn, name, min_rows);
  return finite_double(t, fn, name);
}

// `t` as a contiguous CPU float32 or float64 tensor: itself when it is one (read where it lies), else a float64
// copy. The row loops below read it through AT_DISPATCH_FLOATING_TYPES.
torch::Tensor plain_values(const torch::Tensor& t) {
  torch::Tensor x = t.detach();
  if (!x.device().is_cpu() || (x.scalar_type() != torch::kFloat && x.scalar_type() != torch::kDouble))
    x = x.to(torch::kCPU, torch::kDouble);
  return x.contiguous();
}

// The shape rules of features_arg and its finiteness check, read in place: no [N, D] float64 copy. The metrics
// that read a few hundred rows (Diversity, MultiModality) or one pass (Simi, I2I) got slower on two threads
// with the copy, whose fresh pages both threads faulted in.
torch::Tensor features_in_place(const torch::Tensor& t, const char* fn, const char* name, int64_t min_rows = 1) {
  features_shape(t, fn, name, min_rows);
  const torch::Tensor x = plain_values(t);
  std::atomic<bool> finite{true};
  AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "features_in_place", [&] {
    const scalar_t* p = x.data_ptr<scalar_t>();
    parallel::chunks(x.numel(), kElementGrain, [&](int64_t begin, int64_t end) {
      bool ok = true;
      for (int64_t i = begin; i < end; ++i) ok &= std::isfinite(static_cast<double>(p[i]));
      if (!ok) finite.store(false);
    });
  });
  if (!finite.load()) throw UserError(std::string(fn) + ": " + name + " holds non-finite values");
  return x;
}

void same_shape(const torch::Tensor& a, const torch::Tensor& b, const char* fn, const char* na, const char* nb) {
  if (a.sizes() != b.sizes())
    throw UserError(std::string(fn) + ": " + na + " " + shape_of(a) + " and " + nb + " " + shape_of(b) +
                    " must have the same shape");
}

// Integer labels [n] >= 0 as int64.
torch::Tensor labels_arg(const torch::Tensor& t, int64_t n, const char* fn) {
  if (!t.defined() || t.dim() != 1 || t.size(0) != n)
    throw UserError(std::string(fn) + ": labels have shape " + shape_of(t) + ", expected [" + std::to_string(n) + "]");
  if (t.is_floating_point()) {
    const auto d = as_double(t);
    if (!torch::equal(d, d.round())) throw UserError(std::string(fn) + ": labels must be whole numbers");
  }
  torch::Tensor l = t.detach().to(torch::kCPU, torch::kLong).contiguous();
  if (n > 0 && l.min().item<int64_t>() < 0) throw UserError(std::string(fn) + ": labels must be >= 0");
  return l;
}

// k distinct indices of [0, n), uniformly (partial Fisher-Yates).
std::vector<int64_t> sample_distinct(int64_t n, int64_t k, std::mt19937_64& rng) {
  std::vector<int64_t> idx(static_cast<size_t>(n));
  std::iota(idx.begin(), idx.end(), 0);
  for (int64_t i = 0; i < k; ++i) {
    std::uniform_int_distribution<int64_t> pick(i, n - 1);
    std::swap(idx[i], idx[pick(rng)]);
  }
  idx.resize(static_cast<size_t>(k));
  return idx;
}

torch::Tensor index_tensor(const std::vector<int64_t>& v) {
  return torch::from_blob(const_cast<int64_t*>(v.data()), {static_cast<int64_t>(v.size())}, torch::kLong).clone();
}

// Pairwise Euclidean distances [.., N, M] from differences, not the |a|^2 + |b|^2 - 2ab expansion, which
// loses precision for near-equal rows (and would make exact ties inexact).
torch::Tensor euclidean(const torch::Tensor& a, const torch::Tensor& b) {
  return torch::cdist(a, b, 2.0, /*compute_mode: donot_use_mm_for_euclid_dist*/ 2);
}

torch::Tensor symmetric(const torch::Tensor& m) { return (m + m.transpose(0, 1)) * 0.5; }

// Mean Euclidean distance of the row pairs (x[first[k]], x[second[k]]) of x [N, D] (plain_values), in float64.
// A few hundred pairs: one plain loop on the calling thread (a thread team costs more than the work).
double mean_pair_distance(const torch::Tensor& x, const std::vector<int64_t>& first,
                          const std::vector<int64_t>& second) {
  const int64_t d = x.size(-1);
  double total = 0;
  AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "mean_pair_distance", [&] {
    const scalar_t* p = x.data_ptr<scalar_t>();
    for (size_t k = 0; k < first.size(); ++k) {
      const scalar_t* a = p + first[k] * d;
      const scalar_t* b = p + second[k] * d;
      double sq = 0;
      for (int64_t i = 0; i < d; ++i) {
        const double e = static_cast<double>(a[i]) - static_cast<double>(b[i]);
        sq += e * e;
      }
      total += std::sqrt(sq);
    }
  });
  return total / static_cast<double>(first.size());
}

}  // namespace

// ---------------------------------------------------------------------------------------------------------

namespace {

// Rows of the product per task: below this a GEMM is too small to be worth a thread.
constexpr int64_t kMinGemmRows = 64;

// a [M, K] @ b [K, N] with the rows of a split over LibTorch's threads, one single-threaded GEMM each. ude2's
// programs run OpenBLAS single-threaded beside LibTorch's OpenMP pool (runtime::set_threads: the two pools fight
// for the cores otherwise), so a plain matmul would use one core.
torch::Tensor parallel_mm(const torch::Tensor& a, const torch::Tensor& b) {
  const int64_t m = a.size(0);
  const int64_t tasks = std::min<int64_t>(parallel::threads(), std::max<int64_t>(1, m / kMinGemmRows));
  if (tasks <= 1) return torch::mm(a, b);
  torch::Tensor out = torch::empty({m, b.size(1)}, a.options());
  const int64_t rows = (m + tasks - 1) / tasks;
  parallel::chunks(tasks, 1, [&](int64_t begin, int64_t end) {
    for (int64_t k = begin; k < end; ++k) {
      const int64_t r0 = k * rows, n = std::min(rows, m - r0);
      if (n <= 0) continue;
      torch::Tensor rows_out = out.narrow(0, r0, n);
      torch::mm_out(rows_out, a.narrow(0, r0, n), b);
    }
  });
  return out;
}

// Rows of the centred features formed at a time: a buffer that stays in the caches. Allocating the whole centred
// [N, D] copy instead costs as much as the arithmetic here (40 ms of page faults for 10,000 x 512 doubles).
constexpr int64_t kChunkRows = 1024;
// Rows per block of the column sums: fixed, so the mean is the same sum on any thread count.
constexpr int64_t kSumRows = 256;

// Mean and covariance (N - 1) of features x [N, D] (float32 or float64, contiguous, CPU), which are checked for
// non-finite values on the way. Pass 1: column sums by blocks of rows (double). Pass 2, a chunk of rows at a time:
// centre the chunk into the buffer, then add its c^T c to the blocks of the Gram matrix on and above the diagonal
// (one GEMM per block, the blocks spread over LibTorch's threads; 10 of 16 blocks for 4 a side), which are
// mirrored at the end. Every sum runs in the same order on any thread count.
template <typename T>
GaussianStats stats_of(const T* p, int64_t n, int64_t d, const char* fn, const char* name) {
  const int64_t sum_blocks = (n + kSumRows - 1) / kSumRows;
  std::vector<double> partial(static_cast<size_t>(sum_blocks * d), 0.0);
  std::atomic<bool> finite{true};
  parallel::chunks(sum_blocks, 1, [&](int64_t begin, int64_t end) {
    bool ok = true;
    for (int64_t blk = begin; blk < end; ++blk) {
      double* sum = partial.data() + blk * d;
      for (int64_t r = blk * kSumRows; r < std::min(n, (blk + 1) * kSumRows); ++r) {
        for (int64_t k = 0; k < d; ++k) {
          const double v = static_cast<double>(p[r * d + k]);
          ok &= std::isfinite(v);
          sum[k] += v;
        }
      }
    }
    if (!ok) finite.store(false);
  });
  if (!finite.load()) throw UserError(std::string(fn) + ": " + name + " holds non-finite values");
  GaussianStats g;
  g.mu = torch::zeros({d}, torch::kDouble);
  double* mu = g.mu.data_ptr<double>();
  for (int64_t blk = 0; blk < sum_blocks; ++blk)
    for (int64_t k = 0; k < d; ++k) mu[k] += partial[blk * d + k];
  for (int64_t k = 0; k < d; ++k) mu[k] /= static_cast<double>(n);

  const int64_t side = d >= 256 ? 4 : 1;
  const int64_t width = (d + side - 1) / side;
  std::vector<std::pair<int64_t, int64_t>> blocks;
  for (int64_t i = 0; i < side; ++i)
    for (int64_t j = i; j < side; ++j)
      if (i * width < d && j * width < d) blocks.emplace_back(i, j);
  const auto span = [&](int64_t b) { return std::make_pair(b * width, std::min(width, d - b * width)); };
  torch::Tensor gram = torch::zeros({d, d}, torch::kDouble);
  torch::Tensor chunk = torch::empty({std::min(n, kChunkRows), d}, torch::kDouble);
  double* cp = chunk.data_ptr<double>();
  for (int64_t r0 = 0; r0 < n; r0 += kChunkRows) {
    const int64_t rows = std::min(kChunkRows, n - r0);
    parallel::chunks(rows, std::max<int64_t>(1, kElementGrain / d), [&](int64_t begin, int64_t end) {
      for (int64_t r = begin; r < end; ++r)
        for (int64_t k = 0; k < d; ++k) cp[r * d + k] = static_cast<double>(p[(r0 + r) * d + k]) - mu[k];
    });
    const torch::Tensor c = chunk.narrow(0, 0, rows);
    parallel::chunks(static_cast<int64_t>(blocks.size()), 1, [&](int64_t begin, int64_t end) {
      for (int64_t k = begin; k < end; ++k) {
        const auto [i0, ni] = span(blocks[k].first);
        const auto [j0, nj] = span(blocks[k].second);
        torch::Tensor out = gram.narrow(0, i0, ni).narrow(1, j0, nj);
        out.addmm_(c.narrow(1, i0, ni).transpose(0, 1), c.narrow(1, j0, nj));
      }
    });
  }
  for (const auto& [i, j] : blocks) {
    if (i == j) continue;
    const auto [i0, ni] = span(i);
    const auto [j0, nj] = span(j);
    gram.narrow(0, j0, nj).narrow(1, i0, ni).copy_(gram.narrow(0, i0, ni).narrow(1, j0, nj).transpose(0, 1));
  }
  g.sigma = symmetric(gram / static_cast<double>(n - 1));
  return g;
}

// FID's features: shape rules as features_arg, values read in place when they are CPU float32/float64.
GaussianStats feature_stats(const torch::Tensor& t, const char* fn, const char* name) {
  features_shape(t, fn, name, 2);
  torch::Tensor x = t.detach();
  if (!x.device().is_cpu() || (x.scalar_type() != torch::kFloat && x.scalar_type() != torch::kDouble))
    x = x.to(torch::kCPU, torch::kDouble);
  x = x.contiguous();
  GaussianStats g;
  AT_DISPATCH_FLOATING_TYPES(x.scalar_type(), "gaussian_stats",
                             [&] { g = stats_of(x.data_ptr<scalar_t>(), x.size(0), x.size(1), fn, name); });
  return g;
}

}  // namespace

GaussianStats gaussian_stats(const torch::Tensor& features) {
  return feature_stats(features, "gaussian_stats", "features");
}

torch::Tensor sqrtm_psd(const torch::Tensor& s) {
  if (!s.defined() || s.dim() != 2 || s.size(0) != s.size(1))
    throw UserError("sqrtm_psd: expected a square matrix, got " + shape_of(s));
  auto [w, v] = torch::linalg_eigh(symmetric(as_double(s)), "L");
  return torch::matmul(v * w.clamp_min(0).sqrt().unsqueeze(0), v.transpose(0, 1));
}

double frechet_distance(const GaussianStats& a, const GaussianStats& b) {
  if (!a.mu.defined() || !b.mu.defined() || a.mu.dim() != 1 || a.mu.sizes() != b.mu.sizes() || a.sigma.dim() != 2 ||
      a.sigma.size(0) != a.mu.size(0) || a.sigma.sizes() != b.sigma.sizes())
    throw UserError("frechet_distance: mismatched statistics: mu " + shape_of(a.mu) + " / " + shape_of(b.mu) +
                    ", sigma " + shape_of(a.sigma) + " / " + shape_of(b.sigma));
  const torch::Tensor mu1 = as_double(a.mu), mu2 = as_double(b.mu);
  const torch::Tensor s1 = symmetric(as_double(a.sigma)), s2 = symmetric(as_double(b.sigma));
  // M is similar to S1 S2, so its eigenvalues are those of S1 S2: M = L^T S2 L with S1 = L L^T when S1 is
  // positive definite (a Cholesky factor costs a fraction of an eigen-decomposition), else S1^{1/2} S2 S1^{1/2}.
  torch::Tensor m;
  const auto [l, info] = torch::linalg_cholesky_ex(s1);
  if (info.item<int64_t>() == 0) {
    m = parallel_mm(parallel_mm(l.transpose(0, 1).contiguous(), s2), l);
  } else {
    const torch::Tensor r1 = sqrtm_psd(s1);
    m = parallel_mm(parallel_mm(r1, s2), r1);
  }
  const torch::Tensor lambda = torch::linalg_eigvalsh(symmetric(m), "L");
  const double tr_sqrt = lambda.clamp_min(0).sqrt().sum().item<double>();
  const double mean_term = (mu1 - mu2).pow(2).sum().item<double>();
  const double value = mean_term + s1.trace().item<double>() + s2.trace().item<double>() - 2 * tr_sqrt;
  return std::max(0.0, value);
}

double fid(const torch::Tensor& a, const torch::Tensor& b) {
  const GaussianStats x = feature_stats(a, "fid", "a"), y = feature_stats(b, "fid", "b");
  if (a.size(1) != b.size(1))
    throw UserError("fid: a " + shape_of(a) + " and b " + shape_of(b) + " must have the same feature size D");
  return frechet_distance(x, y);
}

double diversity(const torch::Tensor& features, int64_t pairs, uint64_t seed) {
  if (pairs < 1) throw UserError("diversity: pairs must be >= 1, got " + std::to_string(pairs));
  const torch::Tensor x = features_in_place(features, "diversity", "features", pairs);
  std::mt19937_64 rng(seed);
  const auto first = sample_distinct(x.size(0), pairs, rng);
  const auto second = sample_distinct(x.size(0), pairs, rng);
  return mean_pair_distance(x, first, second);
}

double multimodality(const torch::Tensor& features, int64_t pairs, uint64_t seed) {
  if (pairs < 1) throw UserError("multimodality: pairs must be >= 1, got " + std::to_string(pairs));
  if (!features.defined() || features.dim() != 3)
    throw UserError("multimodality: features have shape " + shape_of(features) +
                    ", expected [C, G, D] (G generations per condition)");
  if (features.size(0) < 1 || features.size(1) < pairs)
    throw UserError("multimodality: features " + shape_of(features) +
                    " need C >= 1 conditions and G >= " + std::to_string(pairs) + " generations each");
  const torch::Tensor x = plain_values(features);
  std::mt19937_64 rng(seed);
  const auto first = sample_distinct(x.size(1), pairs, rng);
  const auto second = sample_distinct(x.size(1), pairs, rng);
  // The same indices in every condition: rows c * G + i of x viewed as [C * G, D], pairs ordered by condition.
  const int64_t g = x.size(1);
  std::vector<int64_t> rows_a, rows_b;
  for (int64_t c = 0; c < x.size(0); ++c) {
    for (size_t k = 0; k < first.size(); ++k) {
      rows_a.push_back(c * g + first[k]);
      rows_b.push_back(c * g + second[k]);
    }
  }
  return mean_pair_distance(x, rows_a, rows_b);  // rows of [C * G, D]
}

double multimodality_grouped(const torch::Tensor& features, const torch::Tensor& labels, int64_t pairs, uint64_t seed) {
  if (pairs < 1) throw UserError("multimodality: pairs must be >= 1, got " + std::to_string(pairs));
  const torch::Tensor x = features_in_place(features, "multimodality", "features");
  const torch::Tensor l = labels_arg(labels, x.size(0), "multimodality");
  std::map<int64_t, std::vector<int64_t>> groups;
  const int64_t* lp = l.data_ptr<int64_t>();
  for (int64_t i = 0; i < x.size(0); ++i) groups[lp[i]].push_back(i);
  std::mt19937_64 rng(seed);
  std::vector<int64_t> first, second;
  for (const auto& [label, members] : groups) {
    const int64_t g = static_cast<int64_t>(members.size());
    if (g < pairs)
      throw UserError("multimodality: condition " + std::to_string(label) + " has " + std::to_string(g) +
                      " samples, needs at least " + std::to_string(pairs));
    for (int64_t k : sample_distinct(g, pairs, rng)) first.push_back(members[k]);
    for (int64_t k : sample_distinct(g, pairs, rng)) second.push_back(members[k]);
  }
  return mean_pair_distance(x, first, second);
}

// ---------------------------------------------------------------------------------------------------------

RPrecision r_precision(const torch::Tensor& text, const torch::Tensor& motion, int64_t batch, uint64_t seed) {
  if (batch < 2) throw UserError("r_precision: batch must be >= 2, got " + std::to_string(batch));
  const torch::Tensor t = features_arg(text, "r_precision", "text", batch);
  const torch::Tensor m = features_arg(motion, "r_precision", "motion", batch);
  same_shape(text, motion, "r_precision", "text", "motion");
  const int64_t n = t.size(0), d = t.size(1), nb = n / batch, used = nb * batch;
  std::vector<int64_t> order(static_cast<size_t>(n));
  std::iota(order.begin(), order.end(), 0);
  if (seed != kNoShuffle) {
    std::mt19937_64 rng(seed);
    order = sample_distinct(n, n, rng);
  }
  order.resize(static_cast<size_t>(used));
  const auto idx = index_tensor(order);
  const torch::Tensor tb = t.index_select(0, idx).view({nb, batch, d});
  const torch::Tensor mb = m.index_select(0, idx).view({nb, batch, d});
  const torch::Tensor dist = euclidean(tb, mb);         // [nb, batch, batch]
  const torch::Tensor true_d = dist.diagonal(0, 1, 2);  // [nb, batch]
  // Rank of the true partner: the others at a distance <= the true one (the diagonal itself excluded).
  const torch::Tensor rank = (dist <= true_d.unsqueeze(-1)).sum(-1) - 1;  // [nb, batch]
  RPrecision r;
  r.samples = used;
  for (int k = 1; k <= 5; ++k) r.top[k - 1] = (rank < k).to(torch::kDouble).mean().item<double>();
  r.matching_score = true_d.mean().item<double>();
  return r;
}

// ---------------------------------------------------------------------------------------------------------

namespace {

void check_joints_for_speed(const torch::Tensor& joints) {
  if (!joints.defined() || joints.dim() != 3 || joints.size(2) != 3 || joints.size(0) < 2 || joints.size(1) < 1)
    throw UserError("mean_joint_speed: joints have shape " + shape_of(joints) + ", expected [T, J, 3] with T >= 2");
}

}  // namespace

torch::Tensor mean_joint_speed(const torch::Tensor& joints) {
  check_joints_for_speed(joints);
  const torch::Tensor x = as_double(joints);
  const int64_t t = x.size(0), j = x.size(1);
  torch::Tensor speed = torch::empty({t - 1}, torch::kDouble);
  const double* p = x.data_ptr<double>();
  double* out = speed.data_ptr<double>();
  for (int64_t f = 0; f + 1 < t; ++f) {
    const double* a = p + f * j * 3;
    const double* b = a + j * 3;
    double total = 0;
    for (int64_t k = 0; k < j * 3; k += 3) {
      const double dx = b[k] - a[k], dy = b[k + 1] - a[k + 1], dz = b[k + 2] - a[k + 2];
      total += std::sqrt(dx * dx + dy * dy + dz * dz);
    }
    out[f] = total / static_cast<double>(j);
  }
  return speed;
}

torch::Tensor gaussian_smooth(const torch::Tensor& x_in, double sigma) {
  if (!x_in.defined() || x_in.dim() != 1)
    throw UserError("gaussian_smooth: expected a 1-D signal, got " + shape_of(x_in));
  if (!(sigma > 0)) throw UserError("gaussian_smooth: sigma must be > 0");
  const torch::Tensor x = as_double(x_in);
  const int64_t n = x.size(0);
  const int64_t radius = static_cast<int64_t>(4.0 * sigma + 0.5);
  std::vector<double> w(static_cast<size_t>(2 * radius + 1));
  double total = 0;
  for (int64_t k = -radius; k <= radius; ++k) total += (w[k + radius] = std::exp(-0.5 * k * k / (sigma * sigma)));
  for (double& v : w) v /= total;
  // 'reflect': index -1 -> 0, -2 -> 1, n -> n-1, ...; periodic with period 2n for any offset.
  auto reflect = [n](int64_t i) {
    const int64_t p = 2 * n;
    int64_t r = ((i % p) + p) % p;
    return r < n ? r : p - 1 - r;
  };
  torch::Tensor y = torch::empty({n}, torch::kDouble);
  const double* xp = x.data_ptr<double>();
  double* yp = y.data_ptr<double>();
  for (int64_t i = 0; i < n; ++i) {
    double acc = 0;
    for (int64_t k = -radius; k <= radius; ++k) acc += w[k + radius] * xp[reflect(i + k)];
    yp[i] = acc;
  }
  return y;
}

std::vector<int64_t> local_minima(const torch::Tensor& x_in) {
  if (!x_in.defined() || x_in.dim() != 1) throw UserError("local_minima: expected a 1-D signal, got " + shape_of(x_in));
  const torch::Tensor x = as_double(x_in);
  const double* p = x.data_ptr<double>();
  std::vector<int64_t> out;
  for (int64_t t = 1; t + 1 < x.size(0); ++t)
    if (p[t] < p[t - 1] && p[t] < p[t + 1]) out.push_back(t);
  return out;
}

std::vector<int64_t> motion_beats(const torch::Tensor& joints, double sigma) {
  return local_minima(gaussian_smooth(mean_joint_speed(joints), sigma));
}

double beat_align_score(const std::vector<int64_t>& motion, const std::vector<int64_t>& music, double sigma) {
  if (music.empty()) throw UserError("beat_align_score: no music beats");
  if (!(sigma > 0)) throw UserError("beat_align_score: sigma must be > 0");
  if (motion.empty()) return 0;
  std::vector<int64_t> m = motion;
  std::sort(m.begin(), m.end());
  double total = 0;
  for (int64_t b : music) {
    // Nearest motion beat by binary search.
    auto it = std::lower_bound(m.begin(), m.end(), b);
    double best = 1e300;
    if (it != m.end()) best = std::min(best, static_cast<double>(*it - b));
    if (it != m.begin()) best = std::min(best, static_cast<double>(b - *(it - 1)));
    total += std::exp(-best * best / (2 * sigma * sigma));
  }
  return total / static_cast<double>(music.size());
}

double bas(const torch::Tensor& joints, const std::vector<int64_t>& music_beats) {
  return beat_align_score(motion_beats(joints), music_beats);
}

double bas_mean(const std::vector<torch::Tensor>& joints, const std::vector<std::vector<int64_t>>& music_beats) {
  if (joints.empty() || joints.size() != music_beats.size())
    throw UserError("bas: " + std::to_string(joints.size()) + " clips and " + std::to_string(music_beats.size()) +
                    " beat lists: expected the same number, at least one");
  // Every clip is checked first, in order, so the parallel part cannot fail and the first bad clip is the one named.
  for (size_t i = 0; i < joints.size(); ++i) {
    if (music_beats[i].empty()) throw UserError("bas: clip " + std::to_string(i) + " has no music beats");
    check_joints_for_speed(joints[i]);
  }
  // One clip per task; the scores are added in clip order (the same sum on any thread count).
  std::vector<double> score(joints.size());
  parallel::chunks(static_cast<int64_t>(joints.size()), 1, [&](int64_t begin, int64_t end) {
    for (int64_t i = begin; i < end; ++i) score[i] = bas(joints[i], music_beats[i]);
  });
  double total = 0;
  for (double v : score) total += v;
  return total / static_cast<double>(joints.size());
}

// ---------------------------------------------------------------------------------------------------------

double accuracy(const torch::Tensor& logits, const torch::Tensor& labels) {
  const torch::Tensor x = features_arg(logits, "accuracy", "logits");
  const torch::Tensor l = labels_arg(labels, x.size(0), "accuracy");
  if (l.max().item<int64_t>() >= x.size(1))
    throw UserError("accuracy: a label is " + std::to_string(l.max().item<int64_t>()) + " but logits have " +
                    std::to_string(x.size(1)) + " classes");
  return (x.argmax(1) == l).to(torch::kDouble).mean().item<double>();
}

double nearest_centre_accuracy(const torch::Tensor& embeddings, const torch::Tensor& centres,
                               const torch::Tensor& labels) {
  const torch::Tensor z = features_arg(embeddings, "nearest_centre_accuracy", "embeddings");
  const torch::Tensor c = features_arg(centres, "nearest_centre_accuracy", "centres");
  if (z.size(1) != c.size(1))
    throw UserError("nearest_centre_accuracy: embeddings " + shape_of(embeddings) + " and centres " +
                    shape_of(centres) + " must have the same D");
  return accuracy(-euclidean(z, c), labels);
}

double retrieval_top1(const torch::Tensor& music, const torch::Tensor& dance, Similarity sim) {
  const torch::Tensor a = features_arg(music, "retrieval_top1", "music", 2);
  const torch::Tensor b = features_arg(dance, "retrieval_top1", "dance", 2);
  same_shape(music, dance, "retrieval_top1", "music", "dance");
  torch::Tensor score;  // higher is closer
  if (sim == Similarity::cosine) {
    const auto an = a / a.norm(2, 1, true).clamp_min(1e-12), bn = b / b.norm(2, 1, true).clamp_min(1e-12);
    score = parallel_mm(an, bn.transpose(0, 1));
  } else {
    score = -euclidean(a, b);
  }
  const torch::Tensor true_s = score.diagonal().unsqueeze(1);
  const torch::Tensor beaten = (score >= true_s).sum(1) - 1;  // others at least as close
  return (beaten == 0).to(torch::kDouble).mean().item<double>();
}

double i2i(const torch::Tensor& embeddings, const torch::Tensor& labels, const torch::Tensor& centres_in) {
  // Loops over the embeddings where they lie (float32 or float64): no [N, D] float64 copy, no [N, C] distance
  // tensor. The tensor form (a conversion, _unique, index_add_, cdist, gather) ran ~6 ms and got slower on two
  // threads, each op waking the thread team for a few microseconds of work and the copy faulting in fresh pages.
  const torch::Tensor z = features_in_place(embeddings, "i2i", "embeddings");
  const int64_t n = z.size(0), d = z.size(1);
  const torch::Tensor l = labels_arg(labels, n, "i2i");
  std::vector<int64_t> label(l.data_ptr<int64_t>(), l.data_ptr<int64_t>() + n);

  std::vector<double> centres;  // [C, D]
  int64_t c = 0;
  if (centres_in.defined()) {
    const torch::Tensor given = features_arg(centres_in, "i2i", "centres", 2);
    if (given.size(1) != d)
      throw UserError("i2i: embeddings " + shape_of(embeddings) + " and centres " + shape_of(centres_in) +
                      " must have the same D");
    c = given.size(0);
    const int64_t top = *std::max_element(label.begin(), label.end());
    if (top >= c)
      throw UserError("i2i: a label is " + std::to_string(top) + " but there are " + std::to_string(c) + " centres");
    centres.assign(given.data_ptr<double>(), given.data_ptr<double>() + c * d);
  } else {
    // Centres = class means of the labels present; labels renumbered 0..C-1 in sorted order.
    std::vector<int64_t> uniq = label;
    std::sort(uniq.begin(), uniq.end());
    uniq.erase(std::unique(uniq.begin(), uniq.end()), uniq.end());
    if (uniq.size() < 2) throw UserError("i2i: needs at least 2 distinct labels, got " + std::to_string(uniq.size()));
    for (auto& v : label) v = std::lower_bound(uniq.begin(), uniq.end(), v) - uniq.begin();
    c = static_cast<int64_t>(uniq.size());
  }

  std::vector<double> intra(n), inter(n);
  AT_DISPATCH_FLOATING_TYPES(z.scalar_type(), "i2i", [&] {
    const scalar_t* p = z.data_ptr<scalar_t>();
    if (!centres_in.defined()) {
      centres.assign(c * d, 0.0);
      std::vector<int64_t> count(c, 0);
      for (int64_t r = 0; r < n; ++r) {
        double* centre = centres.data() + label[r] * d;
        const scalar_t* row = p + r * d;
        for (int64_t i = 0; i < d; ++i) centre[i] += static_cast<double>(row[i]);
        ++count[label[r]];
      }
      for (int64_t k = 0; k < c; ++k)
        for (int64_t i = 0; i < d; ++i) centres[k * d + i] /= static_cast<double>(count[k]);
    }
    parallel::chunks(n, std::max<int64_t>(1, kElementGrain / (d * c)), [&](int64_t begin, int64_t end) {
      for (int64_t r = begin; r < end; ++r) {
        const scalar_t* row = p + r * d;
        double own = 0, others = 0;
        for (int64_t k = 0; k < c; ++k) {
          const double* centre = centres.data() + k * d;
          double sq = 0;
          for (int64_t i = 0; i < d; ++i) {
            const double e = static_cast<double>(row[i]) - centre[i];
            sq += e * e;
          }
          (k == label[r] ? own : others) += std::sqrt(sq);
        }
        intra[r] = own;
        inter[r] = others / static_cast<double>(c - 1);
      }
    });
  });
  // Summed in row order on one thread: the same figure for any thread count.
  double sum_intra = 0, sum_inter = 0;
  for (int64_t r = 0; r < n; ++r) sum_intra += intra[r], sum_inter += inter[r];
  const double mean_inter = sum_inter / static_cast<double>(n);
  if (!(mean_inter > 0)) throw UserError("i2i: all cluster centres coincide (mean inter-cluster distance is 0)");
  return (sum_intra / static_cast<double>(n)) / mean_inter;
}

double mean_pair_cosine(const torch::Tensor& a_in, const torch::Tensor& b_in) {
  const torch::Tensor a = features_in_place(a_in, "simi", "a"), b = features_in_place(b_in, "simi", "b");
  same_shape(a_in, b_in, "simi", "a", "b");
  // One plain loop on the calling thread (a thread team costs more than this work), each side read in its dtype.
  const int64_t n = a.size(0), d = a.size(1);
  double total = 0;
  AT_DISPATCH_FLOATING_TYPES(a.scalar_type(), "simi", [&] {
    using A = scalar_t;
    const A* pa = a.data_ptr<A>();
    AT_DISPATCH_FLOATING_TYPES(b.scalar_type(), "simi", [&] {
      const scalar_t* pb = b.data_ptr<scalar_t>();
      for (int64_t r = 0; r < n; ++r) {
        double dot = 0, na = 0, nb = 0;
        for (int64_t i = 0; i < d; ++i) {
          const double x = static_cast<double>(pa[r * d + i]), y = static_cast<double>(pb[r * d + i]);
          dot += x * y;
          na += x * x;
          nb += y * y;
        }
        const double denom = std::sqrt(na) * std::sqrt(nb);
        total += denom > 0 ? dot / std::max(denom, 1e-300) : 0.0;
      }
    });
  });
  return total / static_cast<double>(n);
}

// ---------------------------------------------------------------------------------------------------------

torch::Tensor code_counts(const torch::Tensor& ids, int64_t codebook_size) {
  if (codebook_size < 1) throw UserError("code_counts: codebook size must be >= 1");
  if (!ids.defined() || ids.is_floating_point())
    throw UserError("code_counts: ids must be an integer tensor, got " +
                    (ids.defined() ? std::string(c10::toString(ids.scalar_type())) : "none"));
  const torch::Tensor flat = ids.detach().to(torch::kCPU, torch::kLong).contiguous().reshape({-1});
  // One plain loop for the range check and the counts (four tensor ops and their thread teams before).
  const int64_t n = flat.numel();
  const int64_t* p = flat.data_ptr<int64_t>();
  int64_t lo = n > 0 ? p[0] : 0, hi = lo;
  for (int64_t i = 1; i < n; ++i) {
    lo = std::min(lo, p[i]);
    hi = std::max(hi, p[i]);
  }
  if (n > 0 && (lo < 0 || hi >= codebook_size))
    throw UserError("code_counts: ids must lie in [0, " + std::to_string(codebook_size) + "), found [" +
                    std::to_string(lo) + ", " + std::to_string(hi) + "]");
  torch::Tensor counts = torch::zeros({codebook_size}, torch::kDouble);
  double* c = counts.data_ptr<double>();
  for (int64_t i = 0; i < n; ++i) c[p[i]] += 1;
  return counts;
}

CodeUsage code_usage(const torch::Tensor& counts_in) {
  if (!counts_in.defined() || counts_in.dim() != 1 || counts_in.size(0) < 1)
    throw UserError("code_usage: counts have shape " + shape_of(counts_in) + ", expected [K] with K >= 1");
  const torch::Tensor counts = as_double(counts_in);
  if (!torch::isfinite(counts).all().item<bool>() || counts.min().item<double>() < 0)
    throw UserError("code_usage: counts must be finite and >= 0");
  CodeUsage u;
  u.active = (counts > 0).sum().item<int64_t>();
  u.activation_rate = static_cast<double>(u.active) / static_cast<double>(counts.size(0));
  const double total = counts.sum().item<double>();
  if (total > 0) {
    const torch::Tensor p = counts / total;
    const torch::Tensor plogp = torch::where(p > 0, p * p.clamp_min(1e-300).log(), torch::zeros_like(p));
    u.perplexity = std::exp(-plogp.sum().item<double>());
  }
  return u;
}

// ---------------------------------------------------------------------------------------------------------

namespace {

struct ErrorSums {
  std::array<double, 3> sum{};
  std::array<int64_t, 3> n{};  // joints counted (the L1 sums average over 3 n coordinates)
  std::array<double, 3> l1{};  // sums of |component| of the same errors (the official F.l1_loss)
};

// Sums of one clip's errors: d = pred - gt [T, J, 3] and its first and second differences along T, each counted
// where the frames it uses are valid. Plain loops in double (the tensor form spent most of its time in norms over
// a dimension of 3); the differences are taken as in their definition, difference of differences.
template <typename T>
ErrorSums clip_error_sums(const T* pred, const T* gt, const bool* valid, int64_t t, int64_t j) {
  ErrorSums s;
  const int64_t row = j * 3;
  std::vector<double> d(static_cast<size_t>(t * row)), d1(static_cast<size_t>(std::max<int64_t>(t - 1, 0) * row));
  for (int64_t i = 0; i < t * row; ++i) d[i] = static_cast<double>(pred[i]) - static_cast<double>(gt[i]);
  for (size_t i = 0; i < d1.size(); ++i) d1[i] = d[i + row] - d[i];
  const auto norm_sum = [row](const double* x) {
    double total = 0;
    for (int64_t k = 0; k < row; k += 3) total += std::sqrt(x[k] * x[k] + x[k + 1] * x[k + 1] + x[k + 2] * x[k + 2]);
    return total;
  };
  const auto abs_sum = [row](const double* x) {
    double total = 0;
    for (int64_t k = 0; k < row; ++k) total += std::abs(x[k]);
    return total;
  };
  for (int64_t f = 0; f < t; ++f) {
    if (!valid[f]) continue;
    s.sum[0] += norm_sum(d.data() + f * row);
    s.l1[0] += abs_sum(d.data() + f * row);
    s.n[0] += j;
    if (f + 1 >= t || !valid[f + 1]) continue;
    s.sum[1] += norm_sum(d1.data() + f * row);
    s.l1[1] += abs_sum(d1.data() + f * row);
    s.n[1] += j;
    if (f + 2 >= t || !valid[f + 2]) continue;
    double d2[3];
    double total = 0, total_l1 = 0;
    for (int64_t k = 0; k < row; k += 3) {
      for (int a = 0; a < 3; ++a) d2[a] = d1[(f + 1) * row + k + a] - d1[f * row + k + a];
      total += std::sqrt(d2[0] * d2[0] + d2[1] * d2[1] + d2[2] * d2[2]);
      total_l1 += std::abs(d2[0]) + std::abs(d2[1]) + std::abs(d2[2]);
    }
    s.sum[2] += total;
    s.l1[2] += total_l1;
    s.n[2] += j;
  }
  return s;
}

ErrorSums joint_error_sums(const torch::Tensor& pred_in, const torch::Tensor& gt_in, const torch::Tensor& mask_in) {
  if (!pred_in.defined() || !gt_in.defined() || (pred_in.dim() != 3 && pred_in.dim() != 4) || pred_in.size(-1) != 3)
    throw UserError("joint_errors: pred has shape " + shape_of(pred_in) + ", expected [B, T, J, 3] or [T, J, 3]");
  same_shape(pred_in, gt_in, "joint_errors", "pred", "gt");
  const bool single = pred_in.dim() == 3;
  const int64_t b = single ? 1 : pred_in.size(0), t = pred_in.size(-3), j = pred_in.size(-2);
  torch::Tensor mask;
  if (mask_in.defined()) {
    const std::vector<int64_t> want = single ? std::vector<int64_t>{t} : std::vector<int64_t>{b, t};
    if (mask_in.sizes() != c10::IntArrayRef(want))
      throw UserError("joint_errors: mask has shape " + shape_of(mask_in) + ", expected " +
                      (single ? "[T] = [" + std::to_string(t) + "]"
                              : "[B, T] = [" + std::to_string(b) + ", " + std::to_string(t) + "]"));
    mask = mask_in.detach().to(torch::kCPU).to(torch::kBool).reshape({b, t}).contiguous();
  } else {
    mask = torch::ones({b, t}, torch::kBool);
  }
  // float32 or float64 CPU inputs of one dtype are read in place; anything else is converted to double first.
  torch::Tensor pred = pred_in.detach(), gt = gt_in.detach();
  const bool readable = pred.device().is_cpu() && gt.device().is_cpu() && pred.scalar_type() == gt.scalar_type() &&
                        (pred.scalar_type() == torch::kFloat || pred.scalar_type() == torch::kDouble);
  pred = readable ? pred.contiguous() : as_double(pred);
  gt = readable ? gt.contiguous() : as_double(gt);
  // One clip per task; the clips' sums are added in clip order, so the result is the same on any thread count.
  std::vector<ErrorSums> per_clip(static_cast<size_t>(b));
  const bool* valid = mask.data_ptr<bool>();
  AT_DISPATCH_FLOATING_TYPES(pred.scalar_type(), "joint_errors", [&] {
    const scalar_t* p = pred.data_ptr<scalar_t>();
    const scalar_t* g = gt.data_ptr<scalar_t>();
    const int64_t clip = t * j * 3;
    parallel::chunks(b, 1, [&](int64_t begin, int64_t end) {
      for (int64_t i = begin; i < end; ++i)
        per_clip[i] = clip_error_sums(p + i * clip, g + i * clip, valid + i * t, t, j);
    });
  });
  ErrorSums s;
  for (const auto& c : per_clip) {
    for (int k = 0; k < 3; ++k) {
      s.sum[k] += c.sum[k];
      s.l1[k] += c.l1[k];
      s.n[k] += c.n[k];
    }
  }
  return s;
}

JointErrors means_of(const std::array<double, 3>& sum, const std::array<double, 3>& l1,
                     const std::array<int64_t, 3>& n) {
  auto m = [&](int k) { return n[k] > 0 ? sum[k] / static_cast<double>(n[k]) : 0.0; };
  auto a = [&](int k) { return n[k] > 0 ? l1[k] / static_cast<double>(3 * n[k]) : 0.0; };
  return JointErrors{m(0), m(1), m(2), a(0), a(1), a(2)};
}

}  // namespace

JointErrors joint_errors(const torch::Tensor& pred, const torch::Tensor& gt, const torch::Tensor& mask) {
  const ErrorSums s = joint_error_sums(pred, gt, mask);
  return means_of(s.sum, s.l1, s.n);
}

void JointErrorAccumulator::add(const torch::Tensor& pred, const torch::Tensor& gt, const torch::Tensor& mask) {
  const ErrorSums s = joint_error_sums(pred, gt, mask);
  for (int k = 0; k < 3; ++k) {
    sum_[k] += s.sum[k];
    l1_[k] += s.l1[k];
    n_[k] += s.n[k];
  }
}

JointErrors JointErrorAccumulator::mean() const { return means_of(sum_, l1_, n_); }

// ---------------------------------------------------------------------------------------------------------

Repeated summarize(const std::vector<double>& values) {
  if (values.empty()) throw UserError("summarize: no values");
  Repeated r;
  r.values = values;
  const double n = static_cast<double>(values.size());
  r.mean = std::accumulate(values.begin(), values.end(), 0.0) / n;
  double var = 0;
  for (double v : values) var += (v - r.mean) * (v - r.mean);
  var /= n;
  r.ci95 = 1.96 * std::sqrt(var) / std::sqrt(n);
  return r;
}

Repeated repeat(const std::function<double(uint64_t)>& figure, int repeats, uint64_t seed) {
  if (repeats < 1) throw UserError("repeat: repeats must be >= 1, got " + std::to_string(repeats));
  std::vector<double> values;
  for (int r = 0; r < repeats; ++r) values.push_back(figure(seed + static_cast<uint64_t>(r)));
  return summarize(values);
}

std::vector<Repeated> repeat_many(const std::function<std::vector<double>(uint64_t)>& figure, int repeats,
                                  uint64_t seed) {
  if (repeats < 1) throw UserError("repeat: repeats must be >= 1, got " + std::to_string(repeats));
  std::vector<std::vector<double>> columns;
  for (int r = 0; r < repeats; ++r) {
    const std::vector<double> v = figure(seed + static_cast<uint64_t>(r));
    if (r == 0) columns.resize(v.size());
    if (v.size() != columns.size())
      throw UserError("repeat: repetition " + std::to_string(r) + " returned " + std::to_string(v.size()) +
                      " values, the first " + std::to_string(columns.size()));
    for (size_t k = 0; k < v.size(); ++k) columns[k].push_back(v[k]);
  }
  std::vector<Repeated> out;
  for (const auto& c : columns) out.push_back(summarize(c));
  return out;
}

std::string format_ci(const Repeated& r, int decimals, double scale) {
  char buf[96];
  std::snprintf(buf, sizeof buf, "%.*f \u00b1 %.*f", decimals, r.mean * scale, decimals, r.ci95 * scale);
  return buf;
}

}  // namespace ude2::metrics
