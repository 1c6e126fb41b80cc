// The options every run shares: run, train (optimizer, schedule, loop), and the top-level experiment
// config whose model/data sections each model kind (task) parses itself.
#pragma once

#include <string>
#include <vector>

#include "core/config.h"

namespace ude2 {

// Data parallel training (see train/distributed.h); the job itself comes from the torchrun variables or
// ude2-train --nproc.
struct DistributedOptions {
  double timeout_s = 300.0;  // a collective that does not complete in this long ends the job on every rank
  double bucket_mb = 25.0;   // gradients are all-reduced in buckets of about this size, overlapped with backward
};

struct RunOptions {
  std::string name = "run";          // run name shown in logs
  std::string out_dir = "runs/run";  // run directory: checkpoints, train.log, metrics.jsonl, config.json
  int64_t seed = 1;                  // seed for torch and the data order
  int64_t threads = 0;               // intra-op threads (0: all cores)
  int64_t nproc = 1;                 // ours: data parallel workers ude2-train starts on this machine for this config
                                     // (like --nproc, which overrides it; ignored inside a job: WORLD_SIZE set)
  std::string log_level = "info";    // trace, debug, info, warn, error
  std::string device = "cpu";        // cpu, cuda or cuda:N: models, batches, caches, evaluators, generation
  DistributedOptions distributed;
};

struct OptimizerOptions {
  std::string kind = "adamw";  // adam or adamw
  double lr = 2e-4;            // peak learning rate
  double weight_decay = 0.0;   // decoupled for adamw, L2 for adam
  double beta1 = 0.9;          // Adam beta_1
  double beta2 = 0.999;        // Adam beta_2
  double eps = 1e-8;           // Adam epsilon
};

struct ScheduleOptions {
  std::string kind = "constant";  // constant, cosine (linear warm-up + cosine decay), step
  int64_t warmup_steps = 0;       // linear warm-up from 0 over this many steps (all kinds)
  double min_lr_ratio = 0.0;      // cosine: the final lr as a fraction of the peak
  int64_t step_size = 1000;       // step: multiply by gamma every step_size steps
  double gamma = 0.1;             // step: the factor
};

struct TrainOptions {
  OptimizerOptions optimizer;
  ScheduleOptions schedule;
  int64_t max_steps = 1000;       // optimizer steps in total (resume continues up to this)
  int64_t max_epochs = 0;         // stop after this many epochs as well (0: no epoch limit)
  double grad_clip = 0.0;         // clip the global gradient norm to this (0: off)
  int64_t log_every = 50;         // log averaged losses every N steps
  int64_t validate_every = 0;     // validate every N steps (0: only at the end)
  int64_t checkpoint_every = 0;   // checkpoint every N steps (0: only at the end)
  int64_t keep_last = 3;          // keep the newest N checkpoints (plus the best)
  std::string best_metric;        // validation metric that picks the best checkpoint ("": none)
  std::string best_mode = "min";  // min or max: which direction is better
  std::string stage;              // curriculum stage name written into checkpoints and metrics
};

// The whole config file. `model` and `data` are parsed by the model kind named in model.kind.
struct ExperimentConfig {
  RunOptions run;
  TrainOptions train;
  std::vector<std::string> needs;  // configs whose outputs this run needs (built first when missing)
  Json model = Json::object();     // model section: {"kind": ..., ...}
  Json data = Json::object();      // data section, parsed by the model kind
  Json eval = Json::object();      // evaluation section, parsed by the model kind
  Json sample = Json::object();    // sampling section, parsed by the model kind
};

template <class V>
void describe(V& v, DistributedOptions& o) {
  v.field("timeout_s", o.timeout_s, config::in_range(1, 86400));
  v.field("bucket_mb", o.bucket_mb, config::in_range(0.001, 4096));
}

template <class V>
void describe(V& v, RunOptions& o) {
  v.field("name", o.name);
  v.field("out_dir", o.out_dir);
  v.field("seed", o.seed, config::at_least(0));
  v.field("threads", o.threads, config::in_range(0, 1024));
  v.field("nproc", o.nproc, config::in_range(1, 1024));
  v.field("log_level", o.log_level, config::one_of({"trace", "debug", "info", "warn", "error", "off"}));
  v.field("device", o.device);
  v.section("distributed", o.distributed);
}

template <class V>
void describe(V& v, OptimizerOptions& o) {
  v.field("kind", o.kind, config::one_of({"adam", "adamw"}));
  v.field("lr", o.lr, config::greater_than(0));
  v.field("weight_decay", o.weight_decay, config::at_least(0));
  v.field("beta1", o.beta1, config::in_range(0, 0.999999));
  v.field("beta2", o.beta2, config::in_range(0, 0.999999));
  v.field("eps", o.eps, config::greater_than(0));
}

template <class V>
void describe(V& v, ScheduleOptions& o) {
  v.field("kind", o.kind, config::one_of({"constant", "cosine", "step"}));
  v.field("warmup_steps", o.warmup_steps, config::at_least(0));
  v.field("min_lr_ratio", o.min_lr_ratio, config::in_range(0, 1));
  v.field("step_size", o.step_size, config::at_least(1));
  v.field("gamma", o.gamma, config::greater_than(0));
}

template <class V>
void describe(V& v, TrainOptions& o) {
  v.section("optimizer", o.optimizer);
  v.section("schedule", o.schedule);
  v.field("max_steps", o.max_steps, config::at_least(1));
  v.field("max_epochs", o.max_epochs, config::at_least(0));
  v.field("grad_clip", o.grad_clip, config::at_least(0));
  v.field("log_every", o.log_every, config::at_least(1));
  v.field("validate_every", o.validate_every, config::at_least(0));
  v.field("checkpoint_every", o.checkpoint_every, config::at_least(0));
  v.field("keep_last", o.keep_last, config::at_least(1));
  v.field("best_metric", o.best_metric);
  v.field("best_mode", o.best_mode, config::one_of({"min", "max"}));
  v.field("stage", o.stage);
}

template <class V>
void describe(V& v, ExperimentConfig& o) {
  v.section("run", o.run);
  v.section("train", o.train);
  v.field("needs", o.needs);
  v.field("model", o.model);
  v.field("data", o.data);
  v.field("eval", o.eval);
  v.field("sample", o.sample);
}

}  // namespace ude2
