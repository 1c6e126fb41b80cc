// The "generator" model kind: trains the unified generator (encoders + condition encoder + hierarchical decoder)
// through the Trainer, one curriculum stage per run (paper 4.2).
//   data:  {"datasets": [...], "domains": [{"domain": "text", "weight": 1.0}, ...] (the stage's mix: each step draws
//           ONE domain by these weights and a batch of it), "batch_size", "text_max_frames" (text: whole clips up to
//           this many frames), "window"/"window_stride" (music, speech: windows tiled over each clip), ...}
//   model: {"kind": "generator", "generator": {...}, "encoders": {...}, "tokenizers": {"torso/text": DIR, ...},
//           "motion_prior": DIR, "init_from": DIR}
// At start-up every training clip / window is tokenized once by the frozen tokenizers (and embedded once by the
// frozen motion prior), each head's input codebook is set from its tokenizer, and init_from is loaded by parameter
// name and shape (new heads and encoders are logged). Validation: per-domain teacher-forced token cross-entropy and
// top-1 accuracy on the val split (val_loss, the mean over domains, picks the best checkpoint), and a few greedy
// samples decoded into BVH files under <run>/samples/step_N/ with an index.txt of their conditions.
// Every checkpoint is a self-contained generator (see unified.h): tokenizers/ and assets/ are written beside model.pt.
#pragma once

#include <memory>
#include <string>
#include <vector>

#include "data/dataset.h"
#include "generator/unified.h"
#include "train/task.h"

namespace ude2::generator {

struct DomainMix {
  std::string domain = "text";  // a domain with heads in model.generator.heads
  double weight = 1.0;          // relative probability that a step trains on this domain
};

template <class V>
void describe(V& v, DomainMix& o) {
  v.field("domain", o.domain);
  v.field("weight", o.weight, config::greater_than(0));
}

struct GeneratorDataOptions {
  std::vector<DatasetOptions> datasets;  // where the clips come from (synth: the mix's domains are read)
  std::vector<DomainMix> domains;        // the stage's mix (empty: every domain with heads, weight 1)
  int64_t batch_size = 32;               // items per step (all of one domain)
  int64_t text_max_frames = 200;         // text: clips longer than this are cut to their first N frames (paper 200)
  int64_t min_frames = 16;               // clips shorter than this are skipped
  int64_t window = 160;                  // music / speech: frames per window (paper 160)
  int64_t window_stride = 80;            // music / speech: hop between consecutive training windows
  int64_t max_train_clips = 0;           // per domain (0: all)
  int64_t max_val_clips = 32;            // per domain (0: all)
  int64_t samples = 2;                   // greedy samples per domain written at each validation (0: none)
  int64_t load_workers = 2;              // threads parsing the clips at start-up
  // Ours, not the paper's (T2M-GPT's 1 - pkeep): each teacher-forced input motion token is replaced by a
  // uniformly random motion code with this probability at every training step (SOS, EOS and PAD stay; the
  // targets stay), so the decoder learns to recover from its own sampling errors. 0: off (the paper configs).
  double input_noise = 0.0;
  // Ours (in-betweening, docs/compose.md; fill-in-the-middle as code models train it): this share of the training
  // rows is cut at a uniform token b in [1, T): the tokens from b on are moved into the memory
  // (HierarchicalDecoderImpl::with_suffix) and leave the loss, so the decoder learns to lead into the motion
  // that follows a gap. Needs generator.decoder.infill. 0: off (the paper configs).
  double infill_share = 0.0;
};

template <class V>
void describe(V& v, GeneratorDataOptions& o) {
  v.sections("datasets", o.datasets);
  v.sections("domains", o.domains);
  v.field("batch_size", o.batch_size, config::in_range(1, 65536));
  v.field("text_max_frames", o.text_max_frames, config::in_range(4, 100000));
  v.field("min_frames", o.min_frames, config::in_range(1, 100000));
  v.field("window", o.window, config::in_range(4, 100000));
  v.field("window_stride", o.window_stride, config::in_range(1, 100000));
  v.field("max_train_clips", o.max_train_clips, config::at_least(0));
  v.field("max_val_clips", o.max_val_clips, config::at_least(0));
  v.field("samples", o.samples, config::in_range(0, 1000));
  v.field("load_workers", o.load_workers, config::in_range(1, 64));
  v.field("input_noise", o.input_noise, config::in_range(0, 1));
  v.field("infill_share", o.infill_share, config::in_range(0, 1));
}

// Cross-field rules of a generator config that need no data: the mix's domains have heads, every head has a
// tokenizer entry and every entry a head. UserError naming the key.
void check(const UnifiedOptions& model, const GeneratorDataOptions& data);

class GeneratorTask : public Task {
 public:
  // `samples`: in-memory samples used in place of data.datasets (tests, tools); null: read the datasets.
  GeneratorTask(UnifiedOptions model, GeneratorDataOptions data, uint64_t seed, std::string run_dir,
                std::shared_ptr<const std::vector<Sample>> samples = nullptr);
  ~GeneratorTask() override;
  std::string kind() const override { return "generator"; }
  torch::nn::Module& module() override { return *model_; }
  std::vector<torch::Tensor> trainable_parameters() override;
  int64_t steps_per_epoch() const override;
  void start_epoch(int64_t epoch, uint64_t seed) override;
  Losses step(int64_t index) override;
  Metrics after_step(int64_t step) override;
  Metrics validate() override;
  void save_files(const std::string& dir) override;

  UnifiedModel& model() { return model_; }
  tokenizers::TokenizerSet& tokenizer_set() { return *tokenizers_; }
  const TransferReport& init_report() const { return init_report_; }
  // The domain of the batch at `index` of the current epoch.
  const std::string& batch_domain(int64_t index) const;
  // Directory of the samples written by the last validation ("" when none).

  struct Data;  // items per domain (tokens, conditions, prior embeddings)

 private:
  // The phases of construction, in order.
  void load_tokenizers();
  void load_data();
  void build_model();
  void embed_priors();
  // The phases of validate(): teacher-forced token cross-entropy and accuracy per domain; greedy samples as BVH.
  Metrics teacher_forced_metrics();
  void write_samples();

  UnifiedOptions model_options_;
  GeneratorDataOptions data_;
  uint64_t seed_;
  std::string run_dir_;
  std::shared_ptr<const std::vector<Sample>> samples_;
  std::unique_ptr<Data> items_;
  std::shared_ptr<tokenizers::TokenizerSet> tokenizers_;
  UnifiedModel model_{nullptr};
  TransferReport init_report_;
  std::vector<std::pair<size_t, std::vector<int64_t>>> plan_;  // (domain index, item indices) per step
  int64_t step_ = 0;
  uint64_t noise_seed_ = 0;  // this epoch's part of the token-corruption stream's seed (start_epoch)
};

// The planner of the "generator" model kind (the registry of kinds is cli/kinds.cpp).
TaskPlan plan_generator(const ExperimentConfig& cfg, const config::Document& doc);

}  // namespace ude2::generator
