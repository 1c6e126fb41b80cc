#include "tokenizers/vqvae.h"

#include <torch/torch.h>

#include "core/error.h"

namespace ude2::tokenizers {

namespace nn = torch::nn;

namespace {
// Mean absolute error over valid frames ([B, T] mask) and channels.
torch::Tensor masked_l1(const torch::Tensor& a, const torch::Tensor& b, const torch::Tensor& mask) {
  auto e = (a - b).abs().mean(-1);  // [B, T]
  if (!mask.defined()) return e.mean();
  auto m = mask.to(e.dtype());
  return (e * m).sum() / m.sum().clamp_min(1.0);
}
}  // namespace

torch::Tensor pad_to_multiple(const torch::Tensor& x, int64_t factor) {
  const int64_t t = x.size(1);
  const int64_t padded = (t + factor - 1) / factor * factor;
  if (padded == t || t == 0) return x;
  auto last = x.narrow(1, t - 1, 1).expand({x.size(0), padded - t, x.size(2)});
  return torch::cat({x, last}, 1);
}

UNet1dImpl::UNet1dImpl(int64_t in_channels, int64_t out_channels, std::vector<int64_t> channels, bool zero_head)
    : levels_(static_cast<int64_t>(channels.size())) {
  if (channels.empty()) throw UserError("model.refiner_channels: empty; expected one width per U-Net level");
  down_ = register_module("down", nn::ModuleList());
  up_ = register_module("up", nn::ModuleList());
  for (int64_t i = 0; i < levels_; ++i) {
    const int64_t in = i == 0 ? in_channels : channels[i - 1];
    nn::Sequential s;
    if (i == 0) s->push_back(conv1d(in, channels[i], 3, 1, 1));
    else s->push_back(conv1d(in, channels[i], 4, 2, 1));
    s->push_back(leaky_relu02());
    s->push_back(conv1d(channels[i], channels[i], 3, 1, 1));
    s->push_back(leaky_relu02());
    down_->push_back(s);
  }
  for (int64_t i = levels_ - 1; i >= 1; --i) {
    nn::Sequential s;
    s->push_back(conv1d(channels[i] + channels[i - 1], channels[i - 1], 3, 1, 1));
    s->push_back(leaky_relu02());
    s->push_back(conv1d(channels[i - 1], channels[i - 1], 3, 1, 1));
    s->push_back(leaky_relu02());
    up_->push_back(s);
  }
  head_ = register_module("head", conv1d(channels[0], out_channels, 3, 1, 1));
  // A residual refiner starts as the identity on the sub-optimal global poses (its output is added to them).
  if (zero_head) nn::init::zeros_(head_->weight);
}

torch::Tensor UNet1dImpl::forward(const torch::Tensor& x) {
  std::vector<torch::Tensor> skips;
  auto h = x;
  for (int64_t i = 0; i < levels_; ++i) {
    h = down_[i]->as<nn::Sequential>()->forward(h);
    skips.push_back(h);
  }
  for (int64_t j = 0; j < levels_ - 1; ++j) {
    const auto& skip = skips[static_cast<size_t>(levels_ - 2 - j)];
    h = torch::upsample_nearest1d(h, at::IntArrayRef{skip.size(2)});
    h = up_[j]->as<nn::Sequential>()->forward(torch::cat({h, skip}, 1));
  }
  return head_->forward(h);
}

VqVaeImpl::VqVaeImpl(VqVaeOptions options) : options_(std::move(options)) {
  if (options_.architecture == "seqvq") build_seqvq();
  else build_ude2();
  offsets_mean_ = register_buffer("offsets_mean", torch::zeros({3}));
  offsets_std_ = register_buffer("offsets_std", torch::ones({3}));
  global_mean_ = register_buffer("global_mean", torch::zeros({3}));
  global_std_ = register_buffer("global_std", torch::ones({3}));
}

void VqVaeImpl::build_ude2() {
  const int64_t c = options_.input_dim, w = options_.width, d = options_.quantizer.dim;
  encoder_ = nn::Sequential();
  int64_t in = c;
  for (int64_t i = 0; i < options_.down_layers; ++i) {
    encoder_->push_back(conv1d(in, w, 4, 2, 1));
    encoder_->push_back(leaky_relu02());
    encoder_->push_back(ResBlock(w));
    in = w;
  }
  if (options_.down_layers == 0) {
    encoder_->push_back(conv1d(in, w, 3, 1, 1));
    encoder_->push_back(leaky_relu02());
  }
  encoder_->push_back(conv1d(w, d, 3, 1, 1));
  register_module("encoder", encoder_);

  quantizer_ = register_module("quantizer", Quantizer(options_.quantizer));

  decoder_ = nn::Sequential();
  decoder_->push_back(conv1d(d, w, 3, 1, 1));
  decoder_->push_back(leaky_relu02());
  for (int64_t i = 0; i < options_.res_blocks; ++i) decoder_->push_back(ResBlock(w));
  for (int64_t i = 0; i < options_.down_layers; ++i) {
    decoder_->push_back(upsample2());
    decoder_->push_back(conv1d(w, w, 3, 1, 1));
    decoder_->push_back(leaky_relu02());
  }
  decoder_->push_back(conv1d(w, c, 3, 1, 1));
  register_module("decoder", decoder_);

  if (options_.two_stage) {
    if (c < 3) throw UserError("model.two_stage: the part has no root translation (fewer than 3 features)");
    refiner_ = register_module("refiner", UNet1d(2 * c, c, options_.refiner_channels, options_.refiner_residual));
  }
}

void VqVaeImpl::build_seqvq() {
  const int64_t c = options_.input_dim, d = options_.quantizer.dim;
  const auto& o = options_.seqvq;
  check_seqvq(o, c, d, options_.down_layers);
  if (options_.two_stage != (o.decoder != "v1"))
    throw UserError(std::string("model.two_stage: ") + (options_.two_stage ? "true" : "false") +
                    " with model.seqvq.decoder " + o.decoder + "; v2 and v3 are two-stage, v1 is not");
  encoder_ = register_module("encoder", seqvq_encoder(c, o));
  quantizer_ = register_module("quantizer", Quantizer(options_.quantizer));
  decoder_ = register_module("decoder", seqvq_local_decoder(d, o));
  if (o.decoder == "v2") seq_unet_ = register_module("refiner", SeqUNet(2 * c, c, o.unet_channels));
  if (o.decoder == "v3") seq_transformer_ = register_module("refiner", SeqTransformerRefiner(c, d, o));
}

void VqVaeImpl::set_root_stats(RootStats stats) {
  torch::NoGradGuard no_grad;
  offsets_mean_.copy_(stats.offsets_mean.reshape({3}));
  offsets_std_.copy_(stats.offsets_std.reshape({3}));
  global_mean_.copy_(stats.global_mean.reshape({3}));
  global_std_.copy_(stats.global_std.reshape({3}));
}

torch::Tensor VqVaeImpl::encode_latent(const torch::Tensor& x) {
  if (x.dim() != 3 || x.size(2) != options_.input_dim)
    throw UserError("tokenizer: input of shape " + c10::str(x.sizes()) + ", expected [batch, frames, " +
                    std::to_string(options_.input_dim) + "]");
  return encoder_->forward(x.permute({0, 2, 1}));
}

torch::Tensor VqVaeImpl::reverse(const torch::Tensor& local) const {
  auto root = local.narrow(2, 0, 3) * offsets_std_ + offsets_mean_;
  auto trans = torch::cumsum(root, 1);
  auto global_root = (trans - global_mean_) / global_std_;
  return torch::cat({global_root, local.narrow(2, 3, local.size(2) - 3)}, 2);
}

VqVaeOutput VqVaeImpl::decode_latent(const torch::Tensor& q, int64_t frames) {
  VqVaeOutput out;
  auto local = decoder_->forward(q).permute({0, 2, 1});  // [B, Tp, C]
  if (options_.architecture == "seqvq" && options_.two_stage) {
    auto sub = seqvq_subglobal(local);
    auto refined = seq_unet_ ? seq_unet_->forward(torch::cat({local, sub}, 2).permute({0, 2, 1})).permute({0, 2, 1})
                             : seq_transformer_->forward(sub);
    out.local = local.narrow(1, 0, frames);
    out.subglobal = sub.narrow(1, 0, frames);
    out.output = refined.narrow(1, 0, frames);
  } else if (options_.two_stage) {
    // The U-Net needs a multiple of its own factor; the decoded length is a multiple of the VQ factor.
    auto padded = pad_to_multiple(local, std::max(refiner_->factor(), int64_t{1}));
    auto sub = reverse(padded);
    auto refined = refiner_->forward(torch::cat({padded, sub}, 2).permute({0, 2, 1})).permute({0, 2, 1});
    if (options_.refiner_residual) refined = refined + sub;
    out.local = local.narrow(1, 0, frames);
    out.subglobal = sub.narrow(1, 0, frames);
    out.output = refined.narrow(1, 0, frames);
  } else {
    out.local = local.narrow(1, 0, frames);
    out.output = out.local;
  }
  return out;
}

VqVaeOutput VqVaeImpl::forward(const torch::Tensor& x_local, const torch::Tensor& mask) {
  const int64_t t = x_local.size(1);
  auto z = encode_latent(pad_to_multiple(x_local, factor()));
  torch::Tensor token_mask;
  if (mask.defined()) {
    // A token counts when the first frame of its span is real.
    auto m = pad_to_multiple(mask.unsqueeze(2).to(torch::kFloat), factor()).squeeze(2);
    token_mask = m.slice(1, 0, m.size(1), factor()) > 0.5;
  }
  auto vq = quantizer_->forward(z, token_mask);
  auto out = decode_latent(vq.quantized, t);
  out.ids = vq.ids;
  out.vq_loss = vq.loss;
  out.commit_loss = vq.commit_loss;
  return out;
}

VqVaeLosses VqVaeImpl::losses(const VqVaeOutput& out, const torch::Tensor& x_local, const torch::Tensor& x_global,
                              const torch::Tensor& mask) const {
  const auto& w = options_.loss;
  VqVaeLosses l;
  const auto zero = torch::zeros({}, out.output.options());
  if (options_.two_stage) {
    l.rec_local = masked_l1(out.local, x_local, mask);
    l.rec_subglobal = masked_l1(out.subglobal, x_global, mask);
    l.rec_global = masked_l1(out.output, x_global, mask);
  } else {
    l.rec_local = zero;
    l.rec_subglobal = zero;
    l.rec_global = masked_l1(out.output, x_local, mask);
  }
  l.velocity = zero;
  if (w.velocity > 0 && out.output.size(1) > 1) {
    const auto& target = options_.two_stage ? x_global : x_local;
    auto dv = [](const torch::Tensor& x) { return x.narrow(1, 1, x.size(1) - 1) - x.narrow(1, 0, x.size(1) - 1); };
    torch::Tensor m;
    if (mask.defined()) m = mask.narrow(1, 1, mask.size(1) - 1) & mask.narrow(1, 0, mask.size(1) - 1);
    l.velocity = masked_l1(dv(out.output), dv(target), m);
  }
  l.trajectory = zero;
  if (w.trajectory > 0 && options_.two_stage)
    l.trajectory = masked_l1(out.output.narrow(-1, 0, 3), x_global.narrow(-1, 0, 3), mask);
  l.total = w.local * l.rec_local + w.subglobal * l.rec_subglobal + w.global * l.rec_global + w.velocity * l.velocity +
            w.trajectory * l.trajectory + out.vq_loss;
  return l;
}

torch::Tensor VqVaeImpl::encode(const torch::Tensor& x_local) {
  auto z = encode_latent(pad_to_multiple(x_local, factor()));
  const int64_t b = z.size(0), t = z.size(2);
  auto flat = z.permute({0, 2, 1}).reshape({b * t, z.size(1)});
  return quantizer_->nearest(flat).view({b, t});
}

torch::Tensor VqVaeImpl::decode(const torch::Tensor& ids, int64_t frames) {
  const int64_t full = ids.size(1) * factor();
  if (frames < 0) frames = full;
  if (frames > full || frames <= full - factor())
    throw UserError("tokenizer: " + std::to_string(ids.size(1)) + " tokens decode to " +
                    std::to_string(full - factor() + 1) + ".." + std::to_string(full) + " frames, not " +
                    std::to_string(frames));
  return decode_latent(quantizer_->dequantize(ids), frames).output;
}

}  // namespace ude2::tokenizers
