#include "train/regression_task.h"

#include <torch/torch.h>

namespace ude2 {

namespace {
// Data from its own generator so the data set does not depend on run.seed or on torch's global stream.
torch::Tensor gaussian(std::mt19937_64& rng, int64_t rows, int64_t cols, double stddev = 1.0) {
  std::normal_distribution<float> dist(0.0f, static_cast<float>(stddev));
  auto t = torch::empty({rows, cols});
  float* p = t.data_ptr<float>();
  for (int64_t i = 0; i < rows * cols; ++i) p[i] = dist(rng);
  return t;
}
}  // namespace

RegressionTask::RegressionTask(RegressionModelOptions model, RegressionDataOptions data)
    : model_(std::move(model)), data_(data) {
  std::mt19937_64 rng(static_cast<uint64_t>(data_.seed));
  const auto w1 = gaussian(rng, data_.in_dim, 1, 1.0 / std::sqrt(static_cast<double>(data_.in_dim)));
  const auto w2 = gaussian(rng, data_.in_dim, 1, 1.0 / std::sqrt(static_cast<double>(data_.in_dim)));
  auto target = [&](const torch::Tensor& x) { return torch::sin(2.0 * x.matmul(w1)) + 0.5 * x.matmul(w2).pow(2); };
  x_train_ = gaussian(rng, data_.train_size, data_.in_dim);
  y_train_ = target(x_train_) + gaussian(rng, data_.train_size, 1, data_.noise);
  x_val_ = gaussian(rng, data_.val_size, data_.in_dim);
  y_val_ = target(x_val_);

  net_ = torch::nn::Sequential();
  int64_t width = data_.in_dim;
  for (int64_t i = 0; i < model_.layers; ++i) {
    net_->push_back(torch::nn::Linear(width, model_.hidden));
    net_->push_back(torch::nn::GELU());
    if (model_.dropout > 0) net_->push_back(torch::nn::Dropout(model_.dropout));
    width = model_.hidden;
  }
  net_->push_back(torch::nn::Linear(width, 1));
  order_ = torch::arange(data_.train_size);
}

int64_t RegressionTask::steps_per_epoch() const {
  return data_.train_size / std::min(data_.batch_size, data_.train_size);
}

void RegressionTask::start_epoch(int64_t epoch, uint64_t seed) {
  std::mt19937_64 rng(seed * 1000003ULL + static_cast<uint64_t>(epoch));
  std::vector<int64_t> idx(static_cast<size_t>(data_.train_size));
  std::iota(idx.begin(), idx.end(), 0);
  std::shuffle(idx.begin(), idx.end(), rng);
  order_ = torch::tensor(idx, torch::kLong);
}

Losses RegressionTask::step(int64_t index) {
  const int64_t b = std::min(data_.batch_size, data_.train_size);
  // This rank's contiguous part of the global batch.
  if (b < shard_.world) throw_small_batch(b, shard_);
  const auto [lo, hi] = shard_range(b, shard_);
  const auto rows = order_.slice(0, index * b + lo, index * b + hi);
  const auto device = net_->parameters().front().device();
  const auto x = x_train_.index_select(0, rows).to(device);
  const auto y = y_train_.index_select(0, rows).to(device);
  const auto pred = net_->forward(x);
  Losses out;
  out.total = torch::mse_loss(pred, y);
  out.parts["mae"] = torch::l1_loss(pred.detach(), y);
  out.examples = hi - lo;
  return out;
}

Metrics RegressionTask::validate() {
  // This rank's shard of the validation rows; the trainer weighs each rank's means by its rows.
  const auto [lo, hi] = shard_range(x_val_.size(0), shard_);
  const auto device = net_->parameters().front().device();
  const auto x = x_val_.slice(0, lo, hi).to(device), y = y_val_.slice(0, lo, hi).to(device);
  val_rows_ = hi - lo;
  const auto pred = net_->forward(x);
  const double baseline = torch::mse_loss(torch::zeros_like(y) + y_train_.mean().to(device), y).item<double>();
  const double mse = torch::mse_loss(pred, y).item<double>();
  return {{"val_mse", mse}, {"val_mae", torch::l1_loss(pred, y).item<double>()}, {"val_r2", 1.0 - mse / baseline}};
}

TaskPlan plan_regression(const ExperimentConfig&, const config::Document& doc) {
  TaskPlan plan = plan_kind(
      doc, RegressionModelOptions{}, RegressionDataOptions{}, [](auto&, auto&) {},
      [](const RegressionModelOptions& m, const RegressionDataOptions& d, const Json&) {
        return std::make_unique<RegressionTask>(m, d);
      });
  plan.metrics = {"val_mse", "val_mae", "val_r2"};
  return plan;
}

}  // namespace ude2
