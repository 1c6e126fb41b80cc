// A small real task for the foundation: an MLP with dropout fitting a fixed nonlinear function of
// real-valued inputs (y = sin(x.w1) + 0.5 (x.w2)^2 + noise). It exercises the whole loop (data order,
// dropout RNG, Adam state, validation, checkpoints) in seconds, and serves as the smoke-test model kind.
#pragma once

#include <random>

#include <torch/nn/modules/container/sequential.h>

#include "train/task.h"

namespace ude2 {

struct RegressionModelOptions {
  std::string kind = "mlp_regression";  // model kind
  int64_t hidden = 64;                  // hidden width
  int64_t layers = 2;                   // hidden layers
  double dropout = 0.1;                 // dropout after each hidden layer
};

struct RegressionDataOptions {
  int64_t seed = 7;          // seed of the generated data set (independent of run.seed)
  int64_t train_size = 512;  // training samples
  int64_t val_size = 128;    // validation samples
  int64_t in_dim = 8;        // input features
  double noise = 0.05;       // std of the target noise
  int64_t batch_size = 32;   // samples per step
};

template <class V>
void describe(V& v, RegressionModelOptions& o) {
  v.field("kind", o.kind, config::one_of({"mlp_regression"}));
  v.field("hidden", o.hidden, config::in_range(1, 65536));
  v.field("layers", o.layers, config::in_range(1, 64));
  v.field("dropout", o.dropout, config::in_range(0, 0.95));
}

template <class V>
void describe(V& v, RegressionDataOptions& o) {
  v.field("seed", o.seed, config::at_least(0));
  v.field("train_size", o.train_size, config::at_least(1));
  v.field("val_size", o.val_size, config::at_least(1));
  v.field("in_dim", o.in_dim, config::in_range(1, 4096));
  v.field("noise", o.noise, config::at_least(0));
  v.field("batch_size", o.batch_size, config::at_least(1));
}

class RegressionTask : public Task {
 public:
  RegressionTask(RegressionModelOptions model, RegressionDataOptions data);
  std::string kind() const override { return "mlp_regression"; }
  torch::nn::Module& module() override { return *net_; }
  int64_t steps_per_epoch() const override;
  void start_epoch(int64_t epoch, uint64_t seed) override;
  Losses step(int64_t index) override;
  Metrics validate() override;
  int64_t validation_items() const override { return val_rows_; }

  torch::nn::Sequential& net() { return net_; }

 private:
  RegressionModelOptions model_;
  RegressionDataOptions data_;
  torch::nn::Sequential net_{nullptr};
  torch::Tensor x_train_, y_train_, x_val_, y_val_;
  torch::Tensor order_;
  int64_t val_rows_ = 1;
};

// The planner of "mlp_regression" (the registry of kinds is cli/kinds.cpp).
TaskPlan plan_regression(const ExperimentConfig& cfg, const config::Document& doc);

}  // namespace ude2
