// The VQ-VAE of one (part, domain) pair (paper section 3.1).
//   encoder: down_layers x [Conv1d(k4, s2, p1) -> LeakyReLU(0.2) -> ResBlock], then conv3 to the code width;
//   quantizer (quantizer.h);
//   local decoder D_l: conv3, res_blocks ResBlocks, down_layers x [nearest x2 -> conv3 -> LeakyReLU], conv3 out.
// Two-stage torso (two_stage = true, a part with a root): the encoder sees the root *offsets* (Eq. 1); D_l
// decodes local poses with offsets; the reverse R sums the decoded offsets from zero into the sub-optimal global
// poses; a 1D U-Net D_g over concat(local, sub-global) refines them into the global poses (residually by default:
// refiner_residual).
// Single-stage (two_stage = false, and every part without a root): encoder and D_l on one representation.
//
// model.architecture = "seqvq": the official code's networks in place of these (seqvq.h: its encoder, decoders
// V1-V3, U-Net and transformer refiners, on un-normalised features); the released tokenizers are imported as such.
//
// Inputs are normalised features [B, T, C]. Any length T: the input is padded at the end by repeating its last
// frame up to a multiple of the temporal factor (2^down_layers), and decoded outputs are cropped back to T.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include <torch/nn/module.h>
#include <torch/nn/modules/container/modulelist.h>
#include <torch/nn/modules/container/sequential.h>
#include <torch/nn/modules/conv.h>
#include <torch/nn/pimpl.h>
#include <torch/types.h>

#include "core/config.h"
#include "tokenizers/conv_blocks.h"
#include "tokenizers/quantizer.h"
#include "tokenizers/seqvq.h"

namespace ude2::tokenizers {

struct LossWeights {
  double local = 1.0;       // alpha_1: |x_local - y_local| (two-stage only)
  double subglobal = 1.0;   // alpha_2: |x - y_subglobal| (two-stage only)
  double global = 1.0;      // alpha_3: |x - y| (the only reconstruction term of the single stage)
  double velocity = 0.0;    // optional L1 on first differences of the final output (0: off, as in the paper)
  double trajectory = 0.0;  // ours: extra L1 on the final output's 3 root-translation channels (two-stage only;
                            // 0: off, as in the paper). They are 3 of the ~69 channels alpha_3 averages over,
                            // and the root's drift is most of the torso's MPJPE (docs/results.md)
};

template <class V>
void describe(V& v, LossWeights& o) {
  v.field("local", o.local, config::at_least(0));
  v.field("subglobal", o.subglobal, config::at_least(0));
  v.field("global", o.global, config::at_least(0));
  v.field("velocity", o.velocity, config::at_least(0));
  v.field("trajectory", o.trajectory, config::at_least(0));
}

struct VqVaeOptions {
  std::string architecture = "ude2";                         // ude2 (below) | seqvq: the official code's networks
                                                             // (seqvq.h; widths in `seqvq`, the released tokenizers)
  int64_t input_dim = 75;                                    // C: normalised features per frame
  int64_t width = 512;                                       // channels of encoder and decoder
  int64_t down_layers = 2;                                   // stride-2 stages: temporal factor 2^down_layers (4x)
  int64_t res_blocks = 3;                                    // ResBlocks in the local decoder
  bool two_stage = true;                                     // the paper's two-stage decoder (needs a root part)
  bool canonical_facing = true;                              // turn each window about +y so its first frame faces +z
                                                             // (tokenizer.h); false: the paper's world-frame windows
  std::vector<int64_t> refiner_channels = {256, 512, 1024};  // D_g U-Net widths, one per level
  bool refiner_residual = true;  // D_g's output is added to the sub-optimal global poses and
                                 // starts as zero (ours); false: D_g outputs the global poses
                                 // (the paper)
  QuantizerOptions quantizer;    // codebook
  LossWeights loss;              // Eq. 2 alphas
  SeqVqOptions seqvq;            // architecture seqvq: its widths (`width` and `res_blocks` are then unused)
};

template <class V>
void describe(V& v, VqVaeOptions& o) {
  v.field("architecture", o.architecture, config::one_of({"ude2", "seqvq"}));
  v.field("width", o.width, config::in_range(1, 8192));
  v.field("down_layers", o.down_layers, config::in_range(0, 6));
  v.field("res_blocks", o.res_blocks, config::in_range(0, 16));
  v.field("two_stage", o.two_stage);
  v.field("canonical_facing", o.canonical_facing);
  v.field("refiner_channels", o.refiner_channels);
  v.field("refiner_residual", o.refiner_residual);
  v.section("quantizer", o.quantizer);
  v.section("loss", o.loss);
  v.section("seqvq", o.seqvq);
}

// 1D U-Net: one level per entry of `channels` (the first at full rate, each next after a stride-2 conv), mirrored
// back up with nearest upsampling and skip concatenation. Input and output [B, C, T] with T a multiple of
// 2^(levels - 1).
class UNet1dImpl : public torch::nn::Module {
 public:
  // zero_head: the output convolution starts at zero (a residual refiner starts as the identity).
  UNet1dImpl(int64_t in_channels, int64_t out_channels, std::vector<int64_t> channels, bool zero_head = true);
  torch::Tensor forward(const torch::Tensor& x);
  int64_t factor() const { return int64_t{1} << (levels_ - 1); }

 private:
  int64_t levels_ = 0;
  torch::nn::ModuleList down_, up_;
  torch::nn::Conv1d head_{nullptr};
};
TORCH_MODULE(UNet1d);

// How the root dimensions of the two representations relate (normalised space): the reverse R denormalises the
// decoded offsets, sums them from zero and normalises the result with the global statistics.
struct RootStats {
  torch::Tensor offsets_mean, offsets_std;  // [3] statistics of the offset representation's root dims
  torch::Tensor global_mean, global_std;    // [3] statistics of the window-relative translation
};

struct VqVaeOutput {
  torch::Tensor local;        // [B, T, C] D_l's output (offset representation when two-stage)
  torch::Tensor subglobal;    // [B, T, C] R(local) (two-stage only)
  torch::Tensor output;       // [B, T, C] the final reconstruction (global representation)
  torch::Tensor ids;          // [B, T / factor (rounded up)] token ids
  torch::Tensor vq_loss;      // quantizer loss (codebook + commitment)
  torch::Tensor commit_loss;  // the commitment term alone
};

struct VqVaeLosses {
  torch::Tensor total;
  torch::Tensor rec_local, rec_subglobal, rec_global, velocity, trajectory;
};

class VqVaeImpl : public torch::nn::Module {
 public:
  explicit VqVaeImpl(VqVaeOptions options);

  // x_local: the encoder's input [B, T, C] (offsets when two-stage, the global representation otherwise).
  // mask [B, T] bool (optional): padded frames excluded from usage counts and losses.
  VqVaeOutput forward(const torch::Tensor& x_local, const torch::Tensor& mask = {});
  // Eq. 2 for the output of forward against the targets (x_global unused by single-stage local loss).
  VqVaeLosses losses(const VqVaeOutput& out, const torch::Tensor& x_local, const torch::Tensor& x_global,
                     const torch::Tensor& mask = {}) const;

  torch::Tensor encode(const torch::Tensor& x_local);                   // [B, T, C] -> ids [B, T']
  torch::Tensor decode(const torch::Tensor& ids, int64_t frames = -1);  // ids -> [B, frames, C] (-1: T' * factor)

  void set_root_stats(RootStats stats);
  int64_t factor() const { return int64_t{1} << options_.down_layers; }
  bool two_stage() const { return options_.two_stage; }
  const VqVaeOptions& options() const { return options_; }
  Quantizer& quantizer() { return quantizer_; }

 private:
  void build_ude2();
  void build_seqvq();
  torch::Tensor encode_latent(const torch::Tensor& x);  // [B, T, C] (T multiple of factor) -> [B, D, T']
  VqVaeOutput decode_latent(const torch::Tensor& q, int64_t frames);
  torch::Tensor reverse(const torch::Tensor& local) const;  // R: [B, T, C] offsets -> sub-optimal global

  VqVaeOptions options_;
  torch::nn::Sequential encoder_{nullptr}, decoder_{nullptr};
  Quantizer quantizer_{nullptr};
  UNet1d refiner_{nullptr};                                              // ude2's D_g
  SeqUNet seq_unet_{nullptr};                                            // seqvq v2's D_g
  SeqTransformerRefiner seq_transformer_{nullptr};                       // seqvq v3's D_g
  torch::Tensor offsets_mean_, offsets_std_, global_mean_, global_std_;  // buffers [3]
};
TORCH_MODULE(VqVae);

// Pad [B, T, C] at the end by repeating the last frame to a multiple of `factor`.
torch::Tensor pad_to_multiple(const torch::Tensor& x, int64_t factor);

}  // namespace ude2::tokenizers
