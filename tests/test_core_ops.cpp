// Work-arounds for LibTorch defects (src/core/ops.h), checked on the inputs that expose them.
#include <torch/torch.h>

#include <catch2/catch.hpp>

#include "core/ops.h"

TEST_CASE("[ops] gelu: value and gradient, for any strides of the incoming gradient", "[ops]") {
  // Hand-computed: gelu(x) = x * Phi(x); gelu(1) = 0.841345, gelu'(1) = Phi(1) + phi(1) = 0.841345 + 0.241971.
  auto one = torch::tensor({1.0f}).requires_grad_(true);
  auto y = ude2::ops::gelu(one);
  CHECK(y.item<float>() == Approx(0.841345f).epsilon(1e-5));
  y.sum().backward();
  CHECK(one.grad().item<float>() == Approx(1.083316f).epsilon(1e-5));

  // The case LibTorch 1.13's own gelu gets wrong: gelu on [B, C, T], transposed to [B, T, C] before the loss.
  torch::manual_seed(3);
  const auto z = torch::randn({8, 64, 40});
  const auto g = torch::randn({8, 40, 64});
  auto reference = z.clone().requires_grad_(true);
  (torch::gelu(reference) * g.transpose(1, 2).contiguous()).sum().backward();  // contiguous everywhere: right
  auto ours = z.clone().requires_grad_(true);
  (ude2::ops::gelu(ours).transpose(1, 2) * g).sum().backward();
  CHECK(torch::allclose(ours.grad(), reference.grad(), 1e-5, 1e-6));
  // Under no_grad it is plain gelu.
  torch::NoGradGuard no_grad;
  CHECK(torch::equal(ude2::ops::gelu(z), torch::gelu(z)));
}
