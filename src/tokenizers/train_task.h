// The "vqvae" model kind: trains the tokenizer of one (part, domain) pair through the Trainer.
//   data:  {"datasets": [...], "part": "torso", "domain": "text", "window": {...}, "val_window": 64, ...}
//   model: {"kind": "vqvae", "width": 512, "two_stage": true, "quantizer": {...}, "loss": {...}}
// Every checkpoint directory it writes is a loadable tokenizer directory (tokenizer.json + normalisers).
#pragma once

#include <memory>
#include <random>
#include <string>
#include <vector>

#include "data/dataset.h"
#include "data/windows.h"
#include "motion/parts.h"
#include "tokenizers/tokenizer.h"
#include "train/task.h"

namespace ude2::tokenizers {

struct TokenizerDataOptions {
  std::vector<DatasetOptions> datasets;  // where the clips come from
  std::string part = "torso";            // which part this tokenizer encodes
  std::vector<PartSpec> parts;           // the skeleton's parts (empty: default_parts of the skeleton)
  std::string domain = "text";           // the domain this tokenizer serves (the clips of that domain are read)
  WindowOptions window;                  // training windows (paper: 40 frames text/music, 160 speech)
  int64_t val_window = 0;                // validation tiles (0: window.length)
  int64_t max_val_clips = 0;             // validation clips (0: all of the val split)
  int64_t load_workers = 2;              // threads parsing the clips at start-up
};

template <class V>
void describe(V& v, TokenizerDataOptions& o) {
  v.sections("datasets", o.datasets);
  v.field("part", o.part);
  v.sections("parts", o.parts);
  v.field("domain", o.domain, config::one_of({"text", "music", "speech"}));
  v.section("window", o.window);
  v.field("val_window", o.val_window, config::at_least(0));
  v.field("max_val_clips", o.max_val_clips, config::at_least(0));
  v.field("load_workers", o.load_workers, config::in_range(1, 64));
}

struct TokenizerModelOptions {
  std::string kind = "vqvae";  // model kind
  VqVaeOptions vqvae;          // the rest of the model section
};

// The clips of one split of the datasets, for the tokenizer's domain, parsed in parallel. UserError when a
// clip has no rotations (HumanML3D's vector-only route: use the amass kind with HumanML3D's index instead).
std::vector<MotionClip> load_split_clips(const TokenizerDataOptions& data, const std::string& split, int64_t max_clips);

// Part spec of data.part for `skeleton`; UserError naming data.part and the parts there are.
PartSpec find_part(const TokenizerDataOptions& data, const Skeleton& skeleton);

class TokenizerTask : public Task {
 public:
  TokenizerTask(VqVaeOptions model, TokenizerDataOptions data, uint64_t seed);
  std::string kind() const override { return "vqvae"; }
  torch::nn::Module& module() override { return *tokenizer_->model(); }
  int64_t steps_per_epoch() const override { return static_cast<int64_t>(epoch_.size()); }
  void start_epoch(int64_t epoch, uint64_t seed) override;
  Losses step(int64_t index) override;
  Metrics after_step(int64_t step) override;
  Metrics validate() override;
  int64_t validation_items() const override { return val_clips_; }
  void save_files(const std::string& dir) override { tokenizer_->save_meta(dir); }
  void load_files(const std::string& dir) override;

  Tokenizer& tokenizer() { return *tokenizer_; }

 private:
  torch::Tensor batch_raw(const std::vector<Window>& windows, torch::Tensor& mask) const;

  VqVaeOptions model_;
  TokenizerDataOptions data_;
  uint64_t seed_;
  std::vector<MotionClip> train_, val_;
  std::vector<torch::Tensor> train_raw_;  // raw part features per training clip [T, D]
  std::vector<int64_t> lengths_;
  std::vector<std::vector<Window>> epoch_;
  std::unique_ptr<Tokenizer> tokenizer_;
  int64_t val_clips_ = 1;  // validation clips of this rank's shard
};

// The planner of the "vqvae" model kind (the registry of kinds is cli/kinds.cpp).
TaskPlan plan_vqvae(const ExperimentConfig& cfg, const config::Document& doc);

}  // namespace ude2::tokenizers
