// Vector quantizer of the motion tokenizers (paper section 3.1, Eq. 2).
//   nearest code by one matmul: argmin_k |z|^2 - 2 z.e_k + |e_k|^2;
//   straight-through gradients: zq = z + sg(e - z);
//   codebook term |sg(z) - e|^2 and commitment term beta * |z - sg(e)|^2 (Eq. 2), or an EMA codebook
//   (T2M-GPT's option: decay, Laplace-smoothed cluster sizes) that has no codebook term;
//   per-code usage over a sliding window of recent steps (the activation rate, the perplexity and the dead
//   codes are read from it), and the paper's weight re-initialisation moves dead codes next to well-used ones.
#pragma once

#include <cstdint>
#include <random>
#include <string>
#include <vector>

#include <torch/nn/module.h>
#include <torch/nn/pimpl.h>
#include <torch/types.h>

#include "core/config.h"

namespace ude2::tokenizers {

// The paper's weight re-initialisation: every `every` steps, codes are sorted by their activation rate over
// the usage window (share of quantised vectors that picked them); every code whose rate is below `tau` gets a
// well-used code's vector plus noise.
//   pairing "paper": the i-th least-used dead code takes the (i mod A)-th most-used of the A codes at or above
//     tau, plus N(0, sigma^2) noise (e_k <- e^{n-k} + delta, with sources kept on the well-used end);
//   pairing "official": the official code's exact mirror, the i-th least used <- the i-th most used (whether or
//     not that one is itself dead), plus U(-sigma, sigma) noise (the official code uses sigma = 1e-5).
struct ReinitOptions {
  bool enabled = true;            // re-initialise dead codes during training
  int64_t every = 200;            // k: steps between re-initialisations
  double tau = 1e-4;              // activation-rate threshold below which a code is dead
  double sigma = 1e-3;            // noise scale (std for "paper", half-width for "official")
  std::string pairing = "paper";  // paper | official
  int64_t start_after = 0;        // no re-initialisation before this step (let the codebook settle)
};

template <class V>
void describe(V& v, ReinitOptions& o) {
  v.field("enabled", o.enabled);
  v.field("every", o.every, config::at_least(1));
  v.field("tau", o.tau, config::in_range(0, 1));
  v.field("sigma", o.sigma, config::at_least(0));
  v.field("pairing", o.pairing, config::one_of({"paper", "official"}));
  v.field("start_after", o.start_after, config::at_least(0));
}

struct QuantizerOptions {
  int64_t codebook_size = 1024;  // K: number of codes in this part's vocabulary
  int64_t dim = 512;             // code vector width
  double codebook_beta = 1.0;    // weight of |sg(z) - e|^2 (Eq. 2's beta_1; unused with EMA)
  double commit_beta = 1.0;      // weight of |z - sg(e)|^2 (Eq. 2's beta_2; official 1.0, T2M-GPT EMA 0.02)
  bool ema = false;              // EMA codebook updates in place of the codebook term
  double ema_decay = 0.99;       // EMA decay of cluster sizes and sums
  double ema_epsilon = 1e-5;     // Laplace smoothing of the EMA cluster sizes
  int64_t usage_window = 200;    // steps whose code usage the activation rate counts
  std::string init = "data";     // codebook start: data (encoder outputs of the first training batch; ours) |
                                 // uniform (U(-1/K, 1/K), the original VQ-VAE and the official UDE-2 code)
  ReinitOptions reinit;          // weight re-initialisation
};

template <class V>
void describe(V& v, QuantizerOptions& o) {
  v.field("codebook_size", o.codebook_size, config::in_range(2, 1 << 20));
  v.field("dim", o.dim, config::in_range(1, 1 << 16));
  v.field("codebook_beta", o.codebook_beta, config::at_least(0));
  v.field("commit_beta", o.commit_beta, config::at_least(0));
  v.field("ema", o.ema);
  v.field("ema_decay", o.ema_decay, config::in_range(0, 0.999999));
  v.field("ema_epsilon", o.ema_epsilon, config::greater_than(0));
  v.field("usage_window", o.usage_window, config::in_range(1, 1000000));
  v.field("init", o.init, config::one_of({"data", "uniform"}));
  v.section("reinit", o.reinit);
}

struct QuantizerOutput {
  torch::Tensor quantized;      // [B, D, T'] straight-through: forward value = codes, gradient -> z
  torch::Tensor ids;            // [B, T'] int64 code ids
  torch::Tensor codebook_loss;  // scalar |sg(z) - e|^2 (zero with EMA)
  torch::Tensor commit_loss;    // scalar |z - sg(e)|^2
  torch::Tensor loss;           // codebook_beta * codebook_loss + commit_beta * commit_loss
};

class QuantizerImpl : public torch::nn::Module {
 public:
  explicit QuantizerImpl(QuantizerOptions options);

  // z: [B, D, T']. Training mode also counts usage and, with EMA, updates the codebook.
  QuantizerOutput forward(const torch::Tensor& z, const torch::Tensor& mask = {});
  // Nearest code ids of z [N, D] (one matmul; ties go to the lowest id).
  torch::Tensor nearest(const torch::Tensor& z) const;
  // Code vectors of ids [..] -> [.., D].
  torch::Tensor lookup(const torch::Tensor& ids) const;
  // [B, T'] ids -> [B, D, T'].
  torch::Tensor dequantize(const torch::Tensor& ids) const;

  // Usage over the sliding window: per-code counts [K] summed over the last usage_window steps
  // (metrics::code_usage turns them into the activation rate and perplexity).
  torch::Tensor window_counts() const;
  // Ends the current usage step (the trainer calls it once per optimisation step via the task).
  void advance_window();
  // Re-initialise the dead codes (rate < tau over the window); returns the ids moved. `rng` draws the noise.
  std::vector<int64_t> reinitialize(std::mt19937_64& rng);

  const QuantizerOptions& options() const { return options_; }
  torch::Tensor codebook() const { return codebook_; }

 private:
  void record(const torch::Tensor& ids);
  void ema_update(const torch::Tensor& flat, const torch::Tensor& ids);

  QuantizerOptions options_;
  torch::Tensor codebook_;     // [K, D] parameter (buffer with EMA)
  torch::Tensor ema_size_;     // [K] EMA cluster sizes
  torch::Tensor ema_sum_;      // [K, D] EMA sums of assigned vectors
  torch::Tensor usage_;        // [W, K] per-step counts (ring buffer)
  torch::Tensor usage_pos_;    // [1] int64 current ring slot
  torch::Tensor initialised_;  // [1] int64: 1 once the codebook was initialised from data (init "data" only)
};
TORCH_MODULE(Quantizer);

}  // namespace ude2::tokenizers
