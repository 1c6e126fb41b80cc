// The one training loop: optimizer, LR schedule, gradient clipping, validation, checkpoints, exact
// resume, best-checkpoint tracking, progress, metrics.jsonl, NaN stop and SIGINT/SIGTERM checkpoints.
#pragma once

#include <chrono>
#include <functional>
#include <map>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include <torch/optim/optimizer.h>

#include "core/checkpoint.h"
#include "core/fs.h"
#include "core/metrics.h"
#include "train/options.h"
#include "train/task.h"

namespace ude2 {

class GradientSync;
class Progress;

struct TrainResult {
  int64_t steps = 0;            // optimizer steps done in total (including before a resume)
  int64_t steps_this_run = 0;   // steps done by this call
  int64_t resumed_from = -1;    // step of the checkpoint resumed from (-1: fresh start)
  double first_loss = 0.0;      // mean loss over the first logging interval of this call
  double last_loss = 0.0;       // mean loss over the last logging interval
  Metrics last_validation;      // metrics of the final validation
  std::string last_checkpoint;  // path of the final checkpoint
};

struct TrainEvent {
  int64_t step = 0;
  int64_t epoch = 0;
  double loss = 0.0;
  const Metrics* metrics = nullptr;  // validation metrics (on_validation only)
};

class Trainer {
 public:
  // `resolved` is the full resolved config (saved to config.json); `task` is built from it.
  Trainer(ExperimentConfig cfg, Json resolved, Task& task);
  ~Trainer();

  TrainResult run();

  // Observers, called in order of registration.
  // On resume, a latest checkpoint that fails verification (verify_checkpoint) is reported and the newest valid
  // one is used; false (ude2-train --no-fallback): the run stops there with the error instead.
  bool fallback = true;
  std::vector<std::function<void(const TrainEvent&)>> on_step;
  std::vector<std::function<void(const TrainEvent&)>> on_epoch;
  std::vector<std::function<void(const TrainEvent&)>> on_validation;

 private:
  // One optimizer step's outcome.
  struct Step {
    Losses losses;
    double loss = 0.0;       // losses.total (the mean over ranks)
    double grad_norm = 0.0;  // before clipping
    int stop_signal = 0;     // SIGINT/SIGTERM asked on any rank (0: none)
  };
  // The losses summed over a logging interval (the parts stay on the device until it is logged).
  struct Interval {
    double loss_sum = 0.0;
    std::map<std::string, torch::Tensor> part_sums;
    int64_t examples = 0;  // this rank's examples over the interval (Losses::examples)
    int64_t count = 0;
    bool first = true;  // the first interval of this call
    std::chrono::steady_clock::time_point started;
    void add(const Step& s);
  };
  // The phases of run(): resume or start fresh (returns the steps per epoch); one step at `lr` (forward, backward,
  // the gradient average of a data parallel job, the global gradient norm on the device, clipping, Adam); a
  // non-finite norm is a DivergedError naming the worst parameters; the interval's log lines and metrics; a
  // checkpoint and InterruptedError on SIGINT / SIGTERM; the final validation and checkpoint.
  int64_t start(TrainResult& result);
  Step step(double lr);
  torch::Tensor gradient_norm();
  [[noreturn]] void throw_diverged_gradients();
  void log_interval(Interval& interval, double lr, double grad_norm, TrainResult& result);
  void stop_if_asked(Progress& progress, int signal);
  void finish(const Interval& interval, bool validated_now, TrainResult& result);

  void build_optimizer();
  void resume(const std::string& checkpoint);
  // The newest checkpoint that verifies; the corrupt ones newer than it are listed in `corrupt` (moved aside by
  // rank 0 once every rank has chosen).
  std::optional<std::string> checkpoint_to_resume(std::vector<std::string>& corrupt);
  std::string save(const std::string& reason);
  Metrics validate();
  void set_lr(double lr);

  ExperimentConfig cfg_;
  Json resolved_;
  Task& task_;
  std::unique_ptr<torch::optim::Optimizer> optimizer_;
  CheckpointStore store_;
  MetricsLog metrics_;
  CheckpointState state_;
  int64_t last_saved_step_ = -1;
  std::unique_ptr<GradientSync> sync_;       // data parallel runs only
  std::unique_ptr<fs::ExclusiveLock> lock_;  // rank 0 owns the run directory while it trains
};

// Differences between two JSON documents as dotted paths ("train.max_steps: 100 -> 200"), at most `limit`.
std::vector<std::string> json_differences(const Json& a, const Json& b, size_t limit = 10);

}  // namespace ude2
