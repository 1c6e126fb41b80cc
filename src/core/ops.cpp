#include "core/ops.h"

#include <torch/torch.h>

namespace ude2::ops {

namespace {

struct Gelu : public torch::autograd::Function<Gelu> {
  static torch::Tensor forward(torch::autograd::AutogradContext* ctx, const torch::Tensor& x) {
    ctx->save_for_backward({x});
    return torch::gelu(x);
  }
  static torch::autograd::variable_list backward(torch::autograd::AutogradContext* ctx,
                                                 torch::autograd::variable_list grads) {
    const auto x = ctx->get_saved_variables()[0];
    return {torch::gelu_backward(grads[0].contiguous(), x.contiguous())};
  }
};

}  // namespace

torch::Tensor gelu(const torch::Tensor& x) {
  if (!x.requires_grad() || !torch::GradMode::is_enabled()) return torch::gelu(x);
  return Gelu::apply(x);
}

}  // namespace ude2::ops
