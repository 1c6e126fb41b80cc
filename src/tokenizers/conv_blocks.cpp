#include "tokenizers/conv_blocks.h"

#include <torch/nn/init.h>

namespace ude2::tokenizers {

namespace nn = torch::nn;

nn::Conv1d conv1d(int64_t in, int64_t out, int64_t kernel, int64_t stride, int64_t padding) {
  nn::Conv1d c(nn::Conv1dOptions(in, out, kernel).stride(stride).padding(padding));
  nn::init::xavier_normal_(c->weight);
  nn::init::zeros_(c->bias);
  return c;
}

nn::LeakyReLU leaky_relu02() { return nn::LeakyReLU(nn::LeakyReLUOptions().negative_slope(0.2)); }

nn::Upsample upsample2() {
  return nn::Upsample(nn::UpsampleOptions().scale_factor(std::vector<double>{2.0}).mode(torch::kNearest));
}

ResBlockImpl::ResBlockImpl(int64_t channels) {
  conv1_ = register_module("conv1", conv1d(channels, channels, 3, 1, 1));
  conv2_ = register_module("conv2", conv1d(channels, channels, 3, 1, 1));
}

torch::Tensor ResBlockImpl::forward(const torch::Tensor& x) {
  return x + conv2_->forward(torch::leaky_relu(conv1_->forward(x), 0.2));
}

}  // namespace ude2::tokenizers
