// The convolutional pieces both tokenizer architectures are built of (vqvae.h, seqvq.h).
#pragma once

#include <cstdint>

#include <torch/nn/module.h>
#include <torch/nn/modules/activation.h>
#include <torch/nn/modules/conv.h>
#include <torch/nn/modules/upsampling.h>
#include <torch/nn/pimpl.h>
#include <torch/types.h>

namespace ude2::tokenizers {

// Conv1d with Xavier-normal weights and zero bias (the official tokenizer's initialisation).
torch::nn::Conv1d conv1d(int64_t in, int64_t out, int64_t kernel, int64_t stride, int64_t padding);
torch::nn::LeakyReLU leaky_relu02();  // LeakyReLU(0.2)
torch::nn::Upsample upsample2();      // nearest x2 along time

// conv3 -> LeakyReLU(0.2) -> conv3, plus the input.
class ResBlockImpl : public torch::nn::Module {
 public:
  explicit ResBlockImpl(int64_t channels);
  torch::Tensor forward(const torch::Tensor& x);

 private:
  torch::nn::Conv1d conv1_{nullptr}, conv2_{nullptr};
};
TORCH_MODULE(ResBlock);

}  // namespace ude2::tokenizers
