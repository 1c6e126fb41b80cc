// Tensor operations that work around defects of the LibTorch we build against (Debian's 1.13).
//
// gelu: LibTorch 1.13's CPU gelu_backward (exact form, approximate="none") returns wrong gradients when the
// incoming gradient's strides differ from the input's: e.g. gelu on [B, C, T] conv outputs whose result is
// transposed to [B, T, C] before the loss. The errors are not small: values from uninitialised memory, up to
// 1e34, which is what made the built-in audio encoders' convolutions diverge ("non-finite gradient norm") and
// the speaker-ID evaluator collapse at random. ops::gelu computes the same function and passes gelu_backward
// contiguous tensors. tests/test_core_ops.cpp checks it against the contiguous reference on the case that breaks.
#pragma once

#include <torch/types.h>

namespace ude2::ops {

// GELU (exact, erf form) whose backward is correct for any strides of the incoming gradient.
torch::Tensor gelu(const torch::Tensor& x);

}  // namespace ude2::ops
