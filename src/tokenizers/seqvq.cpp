#include "tokenizers/seqvq.h"

#include <cmath>

#include <torch/torch.h>

#include "core/error.h"
#include "motion/rotations.h"
#include "tokenizers/vqvae.h"

namespace ude2::tokenizers {

namespace nn = torch::nn;

namespace {
std::string widths(const std::vector<int64_t>& v) {
  std::string s = "[";
  for (size_t i = 0; i < v.size(); ++i) s += (i ? ", " : "") + std::to_string(v[i]);
  return s + "]";
}
}  // namespace

void check_seqvq(const SeqVqOptions& o, int64_t features, int64_t code_width, int64_t down_layers) {
  const std::string enc = widths(o.encoder_channels), dec = widths(o.decoder_channels);
  if (static_cast<int64_t>(o.encoder_channels.size()) != down_layers || o.encoder_channels.empty())
    throw UserError("model.seqvq.encoder_channels: " + enc + " has " + std::to_string(o.encoder_channels.size()) +
                    " stages; expected one per model.down_layers (" + std::to_string(down_layers) + "), at least one");
  if (o.encoder_channels.back() != code_width)
    throw UserError("model.seqvq.encoder_channels: the last width of " + enc +
                    " is the code width and must equal model.quantizer.dim (" + std::to_string(code_width) + ")");
  if (static_cast<int64_t>(o.decoder_channels.size()) != down_layers + 1)
    throw UserError("model.seqvq.decoder_channels: " + dec + " has " + std::to_string(o.decoder_channels.size()) +
                    " widths; expected model.down_layers + 1 (" + std::to_string(down_layers + 1) + ")");
  if (o.decoder_channels.back() != features)
    throw UserError("model.seqvq.decoder_channels: the last width of " + dec + " is the output and must equal the " +
                    std::to_string(features) + " features of the part");
  for (auto w : o.encoder_channels)
    if (w < 1) throw UserError("model.seqvq.encoder_channels: " + enc + " has a width below 1");
  for (auto w : o.decoder_channels)
    if (w < 1) throw UserError("model.seqvq.decoder_channels: " + dec + " has a width below 1");
  if (o.decoder == "v2" &&
      (o.unet_channels.size() != 3 || o.unet_channels[0] < 1 || o.unet_channels[1] < 1 || o.unet_channels[2] < 1))
    throw UserError("model.seqvq.unet_channels: " + widths(o.unet_channels) +
                    "; the official U-Net has three levels, each at least 1 wide");
  if (o.decoder == "v3" && code_width % o.transformer_heads != 0)
    throw UserError("model.seqvq.transformer_heads: " + std::to_string(o.transformer_heads) +
                    " does not divide the code width " + std::to_string(code_width));
  if (o.decoder != "v1" && features < 3)
    throw UserError("model.seqvq.decoder: " + o.decoder + " decodes a root translation; the part has " +
                    std::to_string(features) + " features (v1 is the decoder without one)");
}

nn::Sequential seqvq_encoder(int64_t features, const SeqVqOptions& o) {
  nn::Sequential main;
  int64_t in = features;
  for (int64_t w : o.encoder_channels) {
    main->push_back(conv1d(in, w, 4, 2, 1));
    main->push_back(leaky_relu02());
    main->push_back(ResBlock(w));
    in = w;
  }
  return main;
}

nn::Sequential seqvq_local_decoder(int64_t code_width, const SeqVqOptions& o) {
  const auto& ch = o.decoder_channels;
  nn::Sequential main;
  if (code_width != ch.front()) main->push_back(conv1d(code_width, ch.front(), 3, 1, 1));
  for (int64_t i = 0; i < o.decoder_res_blocks; ++i) main->push_back(ResBlock(ch.front()));
  for (size_t i = 0; i + 1 < ch.size(); ++i) {
    main->push_back(upsample2());
    main->push_back(conv1d(ch[i], ch[i + 1], 3, 1, 1));
    main->push_back(leaky_relu02());
  }
  main->push_back(conv1d(ch.back(), ch.back(), 3, 1, 1));
  return main;
}

torch::Tensor seqvq_subglobal(const torch::Tensor& local) {
  auto offsets = local.narrow(2, 0, 3);
  // sg[0] = 0, sg[t] = sg[t-1] + off[t]: the running sum without the first offset.
  auto trans = torch::cumsum(offsets, 1) - offsets.narrow(1, 0, 1);
  return torch::cat({trans, local.narrow(2, 3, local.size(2) - 3)}, 2);
}

SeqUNetImpl::SeqUNetImpl(int64_t in_channels, int64_t out_channels, const std::vector<int64_t>& c) {
  inp_ = register_module("inp_layer", conv1d(in_channels, c[0], 3, 1, 1));
  down1_ = register_module("down_layer1", nn::Sequential(conv1d(c[0], c[1], 3, 2, 1), leaky_relu02(), ResBlock(c[1])));
  down2_ = register_module("down_layer2", nn::Sequential(conv1d(c[1], c[2], 3, 2, 1), leaky_relu02(), ResBlock(c[2])));
  up1_ = register_module("up_layer1", nn::Sequential(conv1d(c[2], c[1], 3, 1, 1), leaky_relu02()));
  up_res_ = register_module("up_res_1", ResBlock(c[1]));
  up2_ = register_module("up_layer2", nn::Sequential(conv1d(c[1], c[0], 3, 1, 1), leaky_relu02()));
  out_ = register_module("out_layer", conv1d(c[0], out_channels, 3, 1, 1));
}

torch::Tensor SeqUNetImpl::forward(const torch::Tensor& x) {
  auto up = [](const torch::Tensor& t) { return torch::upsample_nearest1d(t, at::IntArrayRef{2 * t.size(2)}); };
  auto x0 = inp_->forward(x);
  auto x1 = down1_->forward(x0);
  auto x2 = down2_->forward(x1);
  auto y2 = up_res_->forward(up1_->forward(up(x2)) + x1);
  auto y1 = up2_->forward(up(y2)) + x0;
  return out_->forward(y1);
}

SeqTransformerRefinerImpl::SeqTransformerRefinerImpl(int64_t features, int64_t width, const SeqVqOptions& o) {
  s2g_ = register_module("s2g_linear", nn::Linear(nn::LinearOptions(features, width).bias(false)));
  nn::init::xavier_normal_(s2g_->weight);
  nn::TransformerEncoderLayer layer(nn::TransformerEncoderLayerOptions(width, o.transformer_heads)
                                        .dim_feedforward(o.transformer_ffn)
                                        .dropout(0.1)
                                        .activation(torch::kGELU));
  transformer_ = register_module("transformer",
                                 nn::TransformerEncoder(nn::TransformerEncoderOptions(layer, o.transformer_layers)));
  // position_encoding.pe: pe[t, 2i] = sin(t w_i), pe[t, 2i + 1] = cos(t w_i), w_i = exp(-2i ln(10000) / width),
  // in float32 as the official code builds it.
  auto position = torch::arange(o.position_table, torch::kFloat).unsqueeze(1);
  auto rate = torch::exp(torch::arange(0, width, 2, torch::kFloat) * static_cast<float>(-std::log(10000.0) / width));
  auto pe = torch::zeros({o.position_table, width});
  pe.slice(1, 0, width, 2).copy_(torch::sin(position * rate));
  pe.slice(1, 1, width, 2).copy_(torch::cos(position * rate).narrow(1, 0, width / 2));
  auto position_encoding = register_module("position_encoding", std::make_shared<nn::Module>());
  pe_ = position_encoding->register_buffer("pe", pe.unsqueeze(1));
  final_ = register_module("final", conv1d(width, features, 3, 1, 1));
}

torch::Tensor SeqTransformerRefinerImpl::forward(const torch::Tensor& x) {
  const int64_t t = x.size(1);
  if (t > pe_.size(0))
    throw UserError("tokenizer: " + std::to_string(t) + " frames exceed the decoder's position table of " +
                    std::to_string(pe_.size(0)) + " (model.seqvq.position_table)");
  auto h = s2g_->forward(x).permute({1, 0, 2});  // [T, B, width]
  h = transformer_->forward(h + pe_.narrow(0, 0, t));
  return final_->forward(h.permute({1, 2, 0})).permute({0, 2, 1});
}

namespace {
// merge_motion_segments over windows [T_i, C] (each moved in place, as there).
torch::Tensor merge_segments(std::vector<torch::Tensor>& segments, int64_t step) {
  std::vector<torch::Tensor> merged;
  for (size_t i = 1; i < segments.size(); ++i) {
    auto& a = segments[i - 1];
    auto& b = segments[i];
    if (a.size(0) <= step)
      throw UserError("tokenizer: a window of " + std::to_string(a.size(0)) +
                      " frames does not overlap the next one (step " + std::to_string(step) + ")");
    b.narrow(1, 0, 3).sub_(b.narrow(0, 0, 1).narrow(1, 0, 3) - a.narrow(0, step, 1).narrow(1, 0, 3));
    const int64_t overlap = a.size(0) - step;
    if (b.size(0) < overlap)
      throw UserError("tokenizer: a last window of " + std::to_string(b.size(0)) + " frames is shorter than the " +
                      std::to_string(overlap) + " frames it overlaps");
    const int64_t c = a.size(1), rotations = (c - 3) / 3;
    auto from = a.narrow(0, step, overlap).to(torch::kDouble), to = b.narrow(0, 0, overlap).to(torch::kDouble);
    auto w = torch::arange(overlap, torch::kDouble) / static_cast<double>(overlap);  // [overlap]
    auto trans = from.narrow(1, 0, 3) + w.unsqueeze(1) * (to.narrow(1, 0, 3) - from.narrow(1, 0, 3));
    auto q0 = axis_angle_to_quaternion(from.narrow(1, 3, 3 * rotations).reshape({overlap, rotations, 3}));
    auto q1 = axis_angle_to_quaternion(to.narrow(1, 3, 3 * rotations).reshape({overlap, rotations, 3}));
    auto rot = quaternion_to_axis_angle(quaternion_slerp(q0, q1, w.unsqueeze(1).expand({overlap, rotations})));
    merged.push_back(i == 1 ? a.narrow(0, 0, step) : a.narrow(0, overlap, step - overlap));
    merged.push_back(torch::cat({trans, rot.reshape({overlap, 3 * rotations})}, 1).to(a.scalar_type()));
  }
  const auto& last = segments.back();
  if (last.size(0) > step) merged.push_back(last.narrow(0, step, last.size(0) - step));
  return torch::cat(merged, 0);
}
}  // namespace

torch::Tensor seqvq_decode_long(VqVaeImpl& model, const torch::Tensor& ids, bool root, int64_t segment_tokens,
                                int64_t step_frames) {
  torch::NoGradGuard no_grad;
  const auto flat = ids.reshape({-1});
  const int64_t n = flat.size(0), stride = step_frames / model.factor();
  if (n == 0) throw UserError("tokenizer: no tokens to decode");
  if (stride < 1 || segment_tokens * model.factor() <= step_frames)
    throw UserError("tokenizer: windows of " + std::to_string(segment_tokens) + " tokens every " +
                    std::to_string(step_frames) + " frames do not overlap");
  std::vector<torch::Tensor> segments;
  for (int64_t i = 0; i < n; i += stride) {
    auto part = flat.narrow(0, i, std::min(segment_tokens, n - i)).unsqueeze(0);
    auto out = model.decode(part).squeeze(0).clone();  // [frames, C]
    if (root && !segments.empty()) {
      const auto& last = segments.back();
      out.narrow(1, 0, 3).sub_(out.narrow(0, 0, 1).narrow(1, 0, 3) -
                               last.narrow(0, last.size(0) - 1, 1).narrow(1, 0, 3));
    }
    segments.push_back(out);
  }
  if (segments.size() == 1) return segments.front();
  return merge_segments(segments, step_frames);
}

torch::Tensor seqvq_at_origin(const torch::Tensor& motion, bool root) {
  if (!root) return motion;
  auto out = motion.clone();
  out.narrow(-1, 0, 3).sub_(motion.narrow(-2, 0, 1).narrow(-1, 0, 3));
  return out;
}

}  // namespace ude2::tokenizers
