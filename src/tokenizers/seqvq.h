// The official UDE-2 tokenizers (networks/ude/seqvq.py of zixiangzhou916/UDE-2) as parts of ude2's VQ-VAE,
// chosen by model.architecture = "seqvq" (vqvae.h). Read from the official code, written here:
//   encoder (VQEncoderV1): per stage [Conv1d(k4, s2, p1) -> LeakyReLU(0.2) -> ResBlock], channels[i] wide, no
//     output convolution: the last stage's width is the code width;
//   local decoder (all versions): [conv3 to channels[0] when the code width differs], n ResBlocks, per up stage
//     [nearest x2 -> conv3 channels[i] -> channels[i+1] -> LeakyReLU], conv3 channels[-1] -> channels[-1];
//   v1: that is all (the hands);
//   v2: the sub-global poses (the decoded root offsets summed from zero: frame 0 at the origin) next to the local
//     ones into a 3-level U-Net with additive skips (SeqUNet below), which outputs the global poses (t2m, a2m torso);
//   v3: the sub-global poses through a bias-free linear map to the code width, sinusoidal positions, a post-norm
//     transformer encoder and a conv3 back to the features (SeqTransformerRefiner; the s2m torso).
// Inputs are the un-normalised features (root offsets with off[0] = 0, axis-angle rotations; MANO PCA
// coefficients for the hands). Module names follow the official ones, so the import maps names by prefix.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include <torch/nn/module.h>
#include <torch/nn/modules/container/sequential.h>
#include <torch/nn/modules/conv.h>
#include <torch/nn/modules/linear.h>
#include <torch/nn/modules/transformer.h>
#include <torch/nn/pimpl.h>
#include <torch/types.h>

#include "core/config.h"
#include "tokenizers/conv_blocks.h"

namespace ude2::tokenizers {

struct SeqVqOptions {
  std::vector<int64_t> encoder_channels = {512, 512};        // VQEncoderV1 `channels`: one per stride-2 stage
  std::string decoder = "v2";                                // v1 | v2 | v3 (VQDecoderV1 / V2 / V3)
  std::vector<int64_t> decoder_channels = {1024, 1024, 75};  // `channels`: one per up stage, then the features
  int64_t decoder_res_blocks = 3;                            // `n_resblk`
  std::vector<int64_t> unet_channels = {256, 512, 1024};     // v2's U-Net widths (fixed in the official code)
  int64_t transformer_layers = 2;                            // v3 `num_layers`
  int64_t transformer_heads = 4;                             // v3 `num_heads`
  int64_t transformer_ffn = 2048;                            // v3 `hidden_dims`
  int64_t position_table = 5000;                             // v3 rows of the sinusoidal table (`max_len`)
};

template <class V>
void describe(V& v, SeqVqOptions& o) {
  v.field("encoder_channels", o.encoder_channels);
  v.field("decoder", o.decoder, config::one_of({"v1", "v2", "v3"}));
  v.field("decoder_channels", o.decoder_channels);
  v.field("decoder_res_blocks", o.decoder_res_blocks, config::in_range(0, 16));
  v.field("unet_channels", o.unet_channels);
  v.field("transformer_layers", o.transformer_layers, config::in_range(1, 64));
  v.field("transformer_heads", o.transformer_heads, config::in_range(1, 64));
  v.field("transformer_ffn", o.transformer_ffn, config::in_range(1, 65536));
  v.field("position_table", o.position_table, config::in_range(1, 1 << 20));
}

// UNet of seqvq.py: inp_layer conv3; down_layer1/2 [conv3 s2 -> LeakyReLU -> ResBlock]; nearest x2 and
// up_layer1 [conv3 -> LeakyReLU] plus the skip, up_res_1 ResBlock; nearest x2 and up_layer2 plus the skip;
// out_layer conv3. [B, C, T] with T a multiple of 4.
class SeqUNetImpl : public torch::nn::Module {
 public:
  SeqUNetImpl(int64_t in_channels, int64_t out_channels, const std::vector<int64_t>& channels);
  torch::Tensor forward(const torch::Tensor& x);

 private:
  torch::nn::Conv1d inp_{nullptr}, out_{nullptr};
  torch::nn::Sequential down1_{nullptr}, down2_{nullptr}, up1_{nullptr}, up2_{nullptr};
  ResBlock up_res_{nullptr};
};
TORCH_MODULE(SeqUNet);

// VQDecoderV3's sub-global -> global stage: s2g_linear (no bias) -> + position_encoding.pe[:T] -> transformer
// (post-norm, GELU, sequence first) -> final conv3. [B, T, C] -> [B, T, C].
class SeqTransformerRefinerImpl : public torch::nn::Module {
 public:
  SeqTransformerRefinerImpl(int64_t features, int64_t width, const SeqVqOptions& options);
  torch::Tensor forward(const torch::Tensor& x);

 private:
  torch::nn::Linear s2g_{nullptr};
  torch::nn::TransformerEncoder transformer_{nullptr};
  torch::nn::Conv1d final_{nullptr};
  torch::Tensor pe_;  // [rows, 1, width] the official sinusoidal table, a buffer as there (imported, not recomputed)
};
TORCH_MODULE(SeqTransformerRefiner);

// The encoder and the local decoder of seqvq.py as Sequentials (ResBlocks where the official ones are).
torch::nn::Sequential seqvq_encoder(int64_t features, const SeqVqOptions& options);
torch::nn::Sequential seqvq_local_decoder(int64_t code_width, const SeqVqOptions& options);
// The official sub-global poses of decoded root offsets [B, T, C]: translation summed from zero (frame 0 at the
// origin, the first offset dropped), the other channels as they are.
torch::Tensor seqvq_subglobal(const torch::Tensor& local);
// UserError naming the key when the widths do not chain (features, code width, stage counts).
void check_seqvq(const SeqVqOptions& options, int64_t features, int64_t code_width, int64_t down_layers);

class VqVaeImpl;

// The official long decoding (demo.py's decode_tokens_long and modules/utils/evaluation_utils.py's
// merge_motion_segments): ids [N] are decoded in windows of `segment_tokens` (40) starting every step_frames / 4
// tokens (32); a root part's window is first moved so it starts where the previous one ended; then each window
// is moved to start at the previous one's frame `step_frames` (128), and their overlap is blended over its frames
// (weight j / overlap): translation (the first 3 channels, hands included, as there) linearly, every next
// 3 channels as rotation vectors by quaternion slerp (computed in float64). Returns [frames, C]. One window (N at
// most step_frames / 4 tokens, where the official code fails) decodes as it is.
torch::Tensor seqvq_decode_long(VqVaeImpl& model, const torch::Tensor& ids, bool root, int64_t segment_tokens = 40,
                                int64_t step_frames = 128);
// demo.py's apply_inverse_translation at the origin: a root part's translation moved so its first frame is 0.
torch::Tensor seqvq_at_origin(const torch::Tensor& motion, bool root);

}  // namespace ude2::tokenizers
