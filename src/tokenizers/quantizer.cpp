#include "tokenizers/quantizer.h"

#include <algorithm>
#include <numeric>

#include <torch/torch.h>

#include "core/error.h"
#include "train/distributed.h"

namespace ude2::tokenizers {

QuantizerImpl::QuantizerImpl(QuantizerOptions options) : options_(std::move(options)) {
  const int64_t k = options_.codebook_size, d = options_.dim;
  // Uniform in +-1/K as in the original VQ-VAE; with init "data", replaced by encoder outputs on the first
  // training batch.
  auto init = torch::empty({k, d}).uniform_(-1.0 / static_cast<double>(k), 1.0 / static_cast<double>(k));
  if (options_.ema) {
    codebook_ = register_buffer("codebook", init);
    ema_size_ = register_buffer("ema_size", torch::zeros({k}));
    ema_sum_ = register_buffer("ema_sum", init.clone());
  } else {
    codebook_ = register_parameter("codebook", init);
  }
  usage_ = register_buffer("usage", torch::zeros({options_.usage_window, k}, torch::kLong));
  usage_pos_ = register_buffer("usage_pos", torch::zeros({1}, torch::kLong));
  initialised_ = register_buffer("initialised", torch::zeros({1}, torch::kLong));
}

torch::Tensor QuantizerImpl::nearest(const torch::Tensor& z) const {
  // |z|^2 - 2 z E^T + |E|^2 (the |z|^2 term does not change the argmin but keeps distances true).
  const auto e = codebook_.detach();
  const auto d = z.pow(2).sum(1, true) - 2.0 * z.matmul(e.t()) + e.pow(2).sum(1).unsqueeze(0);
  return d.argmin(1);
}

torch::Tensor QuantizerImpl::lookup(const torch::Tensor& ids) const {
  return torch::embedding(codebook_, ids.to(torch::kLong));
}

torch::Tensor QuantizerImpl::dequantize(const torch::Tensor& ids) const {
  if (ids.dim() != 2)
    throw UserError("quantizer: token ids of shape " + c10::str(ids.sizes()) + ", expected [batch, tokens]");
  const int64_t k = options_.codebook_size;
  if (ids.numel() > 0 && (ids.min().item<int64_t>() < 0 || ids.max().item<int64_t>() >= k))
    throw UserError("quantizer: token id out of range; expected 0.." + std::to_string(k - 1));
  return lookup(ids).permute({0, 2, 1}).contiguous();
}

void QuantizerImpl::record(const torch::Tensor& ids) {
  torch::NoGradGuard no_grad;
  const int64_t slot = usage_pos_.item<int64_t>();
  // Usage over the whole global batch: every rank of a data parallel job sees the same counts, so codes are
  // re-initialised alike everywhere.
  auto counts = torch::bincount(ids.flatten(), {}, options_.codebook_size);
  dist::all_reduce_sum(counts);
  usage_[slot].add_(counts);
}

void QuantizerImpl::advance_window() {
  torch::NoGradGuard no_grad;
  const int64_t next = (usage_pos_.item<int64_t>() + 1) % options_.usage_window;
  usage_pos_.fill_(next);
  usage_[next].zero_();
}

torch::Tensor QuantizerImpl::window_counts() const { return usage_.sum(0); }

void QuantizerImpl::ema_update(const torch::Tensor& flat, const torch::Tensor& ids) {
  torch::NoGradGuard no_grad;
  const int64_t k = options_.codebook_size;
  const double decay = options_.ema_decay, eps = options_.ema_epsilon;
  auto onehot = torch::zeros({flat.size(0), k}, flat.options());
  onehot.scatter_(1, ids.unsqueeze(1), 1.0);
  // The cluster sizes and sums of the global batch (summed over the ranks of a data parallel job).
  auto stats = torch::cat({onehot.sum(0).unsqueeze(1), onehot.t().matmul(flat)}, 1);
  dist::all_reduce_sum(stats);
  ema_size_.mul_(decay).add_(stats.select(1, 0), 1.0 - decay);
  ema_sum_.mul_(decay).add_(stats.narrow(1, 1, flat.size(1)), 1.0 - decay);
  // Laplace smoothing keeps unused codes from dividing by zero: n_k <- (n_k + eps) / (n + K eps) * n.
  const auto n = ema_size_.sum();
  const auto size = (ema_size_ + eps) / (n + static_cast<double>(k) * eps) * n;
  codebook_.copy_(ema_sum_ / size.unsqueeze(1));
}

QuantizerOutput QuantizerImpl::forward(const torch::Tensor& z, const torch::Tensor& mask) {
  if (z.dim() != 3 || z.size(1) != options_.dim)
    throw UserError("quantizer: input of shape " + c10::str(z.sizes()) + ", expected [batch, " +
                    std::to_string(options_.dim) + ", tokens]");
  const int64_t b = z.size(0), t = z.size(2);
  auto flat = z.permute({0, 2, 1}).reshape({b * t, options_.dim});
  // Rows that count for usage, EMA and the losses (padding tokens excluded when a mask is given).
  torch::Tensor keep;
  if (mask.defined()) keep = mask.reshape({b * t}).to(torch::kBool);

  if (options_.init == "data" && is_training() && initialised_.item<int64_t>() == 0) {
    // Initialise the codebook from encoder outputs of the first batch (random rows, repeated if fewer than K).
    // In a data parallel job: the rows of the whole global batch (in rank order), drawn by rank 0, sent to all.
    torch::NoGradGuard no_grad;
    auto rows = dist::all_gather_rows(keep.defined() ? flat.detach().index({keep}) : flat.detach());
    if (rows.size(0) > 0) {
      torch::Tensor init;
      if (dist::is_main()) {
        auto pick = torch::randint(rows.size(0), {options_.codebook_size}, torch::kLong);
        init = rows.index_select(0, pick);
        init.add_(torch::randn_like(init) * (rows.std().item<double>() * 1e-2 + 1e-6));
      } else {
        init = torch::empty({options_.codebook_size, rows.size(1)}, rows.options());
      }
      dist::broadcast(init, 0);
      codebook_.copy_(init);
      if (options_.ema) {
        ema_sum_.copy_(init);
        ema_size_.fill_(1.0);
      }
      initialised_.fill_(1);
    }
  }

  const auto ids = nearest(flat.detach());
  auto codes = lookup(ids);
  if (is_training()) {
    record(keep.defined() ? ids.index({keep}) : ids);
    if (options_.ema)
      ema_update(keep.defined() ? flat.detach().index({keep}) : flat.detach(),
                 keep.defined() ? ids.index({keep}) : ids);
    if (options_.ema) codes = lookup(ids);
  }

  auto sq = [&](const torch::Tensor& a, const torch::Tensor& b2) {
    auto e = (a - b2).pow(2).mean(1);
    return keep.defined() ? (e * keep.to(e.dtype())).sum() / keep.sum().clamp_min(1).to(e.dtype()) : e.mean();
  };
  QuantizerOutput out;
  out.commit_loss = sq(flat, codes.detach());
  out.codebook_loss = options_.ema ? torch::zeros({}, z.options()) : sq(flat.detach(), codes);
  out.loss = options_.commit_beta * out.commit_loss + options_.codebook_beta * out.codebook_loss;
  auto st = flat + (codes - flat).detach();
  out.quantized = st.view({b, t, options_.dim}).permute({0, 2, 1});
  out.ids = ids.view({b, t});
  return out;
}

std::vector<int64_t> QuantizerImpl::reinitialize(std::mt19937_64& rng) {
  torch::NoGradGuard no_grad;
  const int64_t k = options_.codebook_size;
  const auto counts = window_counts().to(torch::kDouble);
  const double total = counts.sum().item<double>();
  if (total <= 0) return {};
  const auto rate = counts / total;
  std::vector<double> r(rate.data_ptr<double>(), rate.data_ptr<double>() + k);
  // Sorted order: most used first; ties broken by id so the order is deterministic.
  std::vector<int64_t> order(static_cast<size_t>(k));
  std::iota(order.begin(), order.end(), 0);
  std::stable_sort(order.begin(), order.end(), [&](int64_t a, int64_t b) { return r[a] > r[b]; });
  std::vector<int64_t> dead, alive;
  for (const int64_t id : order) (r[id] < options_.reinit.tau ? dead : alive).push_back(id);
  if (dead.empty() || alive.empty()) return {};
  std::reverse(dead.begin(), dead.end());  // least used first

  const bool official = options_.reinit.pairing == "official";
  const double sigma = options_.reinit.sigma;
  const int64_t d = options_.dim;
  std::normal_distribution<double> normal(0.0, 1.0);
  std::uniform_real_distribution<double> uniform(-1.0, 1.0);
  auto book = codebook_.detach();
  auto src = book.clone();
  auto noise = torch::empty({d}, torch::kDouble);
  std::vector<int64_t> moved;
  for (size_t i = 0; i < dead.size(); ++i) {
    // official: the i-th least used takes the i-th most used; paper: sources cycle over the well-used codes.
    const int64_t from = official ? order[i] : alive[i % alive.size()];
    double* p = noise.data_ptr<double>();
    for (int64_t j = 0; j < d; ++j) p[j] = sigma * (official ? uniform(rng) : normal(rng));
    book[dead[i]].copy_(src[from] + noise.to(book.dtype()));
    moved.push_back(dead[i]);
  }
  if (options_.ema) {
    // Moved codes restart as clusters of size 1 around their new vector.
    auto idx = torch::tensor(moved, torch::kLong);
    ema_size_.index_fill_(0, idx, 1.0);
    ema_sum_.index_copy_(0, idx, book.index_select(0, idx));
  }
  // A moved code has no usage yet; clear its counts so it is not moved again before it had a chance.
  auto idx = torch::tensor(moved, torch::kLong);
  usage_.index_fill_(1, idx, 0);
  return moved;
}

}  // namespace ude2::tokenizers
