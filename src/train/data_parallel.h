// Gradient averaging for data parallel training, the way DDP does it: the parameters are cut into buckets
// (in reverse order, where backward produces gradients first); a hook on each parameter copies its gradient
// into its bucket, and a bucket whose gradients are all in goes out as an asynchronous all-reduce while
// backward goes on. Buckets leave in index order on every rank, so the collectives match.
//
// Parameters that a rank's step does not reach (another domain's head) count as zeros there; parameters that
// no rank reaches keep an undefined gradient, so Adam leaves them bit-identical, as in a single process.
#pragma once

#include <cstdint>
#include <memory>
#include <vector>

#include <torch/types.h>

namespace ude2 {

class GradientSync {
 public:
  GradientSync(std::vector<torch::Tensor> params, double bucket_mb);
  ~GradientSync();
  GradientSync(const GradientSync&) = delete;
  GradientSync& operator=(const GradientSync&) = delete;

  // Before backward: which parameters this rank's loss reaches, agreed with every rank.
  void prepare(const torch::Tensor& loss);
  // After backward: the last buckets go out; every parameter's gradient becomes the mean over ranks.
  void finish();

  size_t buckets() const;
  int64_t bytes() const;        // gradient bytes all-reduced per step
  double wait_seconds() const;  // time finish() waited for the all-reduces since the last call (then reset)

  struct Impl;

 private:
  std::unique_ptr<Impl> impl_;
};

// Every rank's rows of `local` in rank order, the gradient flowing into this rank's own rows only, scaled by the
// world size W. A loss over the whole global batch built from it (a contrastive loss, whose negatives are the
// other rows) then has the one-process value on every rank, and after the gradient average exactly the gradient
// of one process on the whole batch: (1/W) sum_r W dL/dz_r dz_r/dtheta = dL/dtheta. In a plain run it is `local`.
torch::Tensor gather_batch_rows(const torch::Tensor& local);

// Rank 0's parameters and buffers to every rank (a start that does not depend on every rank seeding alike).
void broadcast_module_state(std::vector<torch::Tensor> tensors);

}  // namespace ude2
