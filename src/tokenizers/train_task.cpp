#include "tokenizers/train_task.h"

#include <torch/torch.h>

#include "core/error.h"
#include "core/log.h"
#include "core/runtime.h"
#include "data/split.h"
#include "tokenizers/evaluate.h"
#include "train/options.h"

namespace ude2::tokenizers {

template <class V>
void describe(V& v, TokenizerModelOptions& o) {
  v.field("kind", o.kind, config::one_of({"vqvae"}));
  describe(v, o.vqvae);
}

std::vector<MotionClip> load_split_clips(const TokenizerDataOptions& data, const std::string& split,
                                         int64_t max_clips) {
  SplitQuery q;
  q.datasets = data.datasets;
  q.split = split;
  q.domains = {parse_domain(data.domain, "data.domain")};
  q.load_audio = false;  // a tokenizer reads motion only
  q.max_clips = max_clips;
  q.workers = data.load_workers;
  using Loaded = std::pair<MotionClip, std::string>;  // the clip and its motion file
  auto loaded = load_split<Loaded>(q, [](Sample&& s, const SampleRef& ref) {
    if (s.clip.num_frames() == 0 || !s.clip.rotations.defined())
      throw UserError(ref.motion_path + ": no joint rotations (a tokenizer needs rotations; for HumanML3D use the "
                                        "amass kind with HumanML3D's index.csv)");
    return Loaded{std::move(s.clip), ref.motion_path};
  });
  std::vector<MotionClip> clips;
  for (auto& [clip, path] : loaded) {
    const MotionClip& first = clips.empty() ? clip : clips[0];
    if (clip.skeleton.num_joints() != first.skeleton.num_joints() || clip.fps != first.fps)
      throw UserError(path + ": skeleton or frame rate differs from the first clip's (" +
                      std::to_string(first.skeleton.num_joints()) + " joints at " + fmt::format("{}", first.fps) +
                      " fps); a tokenizer needs one skeleton");
    clips.push_back(std::move(clip));
  }
  return clips;
}

PartSpec find_part(const TokenizerDataOptions& data, const Skeleton& skeleton) {
  const auto parts = data.parts.empty() ? default_parts(skeleton) : data.parts;
  std::string names;
  for (const auto& p : parts) {
    if (p.name == data.part) return p;
    names += (names.empty() ? "" : ", ") + p.name;
  }
  throw UserError("data.part = " + quote(data.part) + ": skeleton " + quote(skeleton.name) + " has the parts " + names);
}

TokenizerTask::TokenizerTask(VqVaeOptions model, TokenizerDataOptions data, uint64_t seed)
    : model_(std::move(model)), data_(std::move(data)), seed_(seed) {
  train_ = load_split_clips(data_, "train", 0);
  if (train_.empty()) throw UserError("data.datasets: no training clips of domain " + quote(data_.domain));
  val_ = load_split_clips(data_, "val", data_.max_val_clips);
  const PartSpec part = find_part(data_, train_[0].skeleton);
  tokenizer_ = std::make_unique<Tokenizer>(part, data_.domain, train_[0].skeleton, train_[0].fps, model_);
  int64_t frames = 0;
  for (const auto& c : train_) {
    train_raw_.push_back(tokenizer_->raw_input(c));
    lengths_.push_back(c.num_frames());
    frames += c.num_frames();
  }
  // Normalisation statistics from the windows of the first epoch, so they describe what the model sees.
  const auto windows = plan_epoch(lengths_, data_.window, seed_, 0);
  std::vector<torch::Tensor> raw;
  for (const auto& batch : windows)
    for (const auto& w : batch) raw.push_back(train_raw_[static_cast<size_t>(w.sample)].narrow(0, w.begin, w.valid));
  tokenizer_->fit_normalizers(raw);
  epoch_ = windows;  // steps_per_epoch() is asked before the first start_epoch
  log::info("data",
            "tokenizer {}/{}: {} training clips ({} frames, {:.1f} min), {} validation clips, {} features -> {}",
            part.name, data_.domain, train_.size(), frames, frames / train_[0].fps / 60.0, val_.size(),
            part_feature_dim(part), tokenizer_->local_normalizer().dim());
}

void TokenizerTask::start_epoch(int64_t epoch, uint64_t seed) {
  epoch_ = plan_epoch(lengths_, data_.window, seed, epoch);
}

torch::Tensor TokenizerTask::batch_raw(const std::vector<Window>& windows, torch::Tensor& mask) const {
  const int64_t length = data_.window.length;
  std::vector<torch::Tensor> rows;
  mask = torch::zeros({static_cast<int64_t>(windows.size()), length}, torch::kBool);
  for (size_t r = 0; r < windows.size(); ++r) {
    const auto& w = windows[r];
    auto x = train_raw_[static_cast<size_t>(w.sample)].narrow(0, w.begin, w.valid);
    // Short clips: repeat the last frame (zero offsets) and mask the padding out of the losses.
    if (w.valid < length) x = torch::cat({x, x.narrow(0, w.valid - 1, 1).expand({length - w.valid, x.size(1)})}, 0);
    mask[static_cast<int64_t>(r)].narrow(0, 0, w.valid).fill_(true);
    rows.push_back(x);
  }
  return torch::stack(rows);
}

Losses TokenizerTask::step(int64_t index) {
  torch::Tensor mask;
  // This rank's part of the global batch (all of it in a plain run), on the run's device.
  auto raw = batch_raw(local_part(epoch_.at(static_cast<size_t>(index)), shard_), mask);
  raw = raw.to(runtime::device());
  mask = mask.to(runtime::device());
  const auto f = tokenizer_->features(raw);
  const auto all_real = mask.all().item<bool>();
  const auto m = all_real ? torch::Tensor() : mask;
  auto& model = tokenizer_->model();
  const auto out = model->forward(f.local, m);
  const auto l = model->losses(out, f.local, f.global, m);
  Losses losses;
  losses.total = l.total;
  losses.parts["rec"] = l.rec_global.detach();
  if (model->two_stage()) {
    losses.parts["rec_local"] = l.rec_local.detach();
    losses.parts["rec_subglobal"] = l.rec_subglobal.detach();
    if (model->options().loss.trajectory > 0) losses.parts["rec_trajectory"] = l.trajectory.detach();
  }
  losses.parts["commit"] = out.commit_loss.detach();
  losses.examples = raw.size(0);
  return losses;
}

Metrics TokenizerTask::after_step(int64_t step) {
  auto& q = tokenizer_->model()->quantizer();
  const auto& r = q->options().reinit;
  Metrics m;
  if (r.enabled && step >= r.start_after && step % r.every == 0) {
    std::mt19937_64 rng(seed_ * 7919ULL + static_cast<uint64_t>(step));
    const auto before = metrics::code_usage(q->window_counts());
    const auto moved = q->reinitialize(rng);
    log::info("vq",
              "step {} : re-initialised {} of {} codes (active over the last {} steps: {:.1f}%, perplexity {:.1f})",
              step, moved.size(), q->options().codebook_size, q->options().usage_window, 100.0 * before.activation_rate,
              before.perplexity);
    m["reinit_codes"] = static_cast<double>(moved.size());
    m["window_activation"] = before.activation_rate;
  }
  q->advance_window();
  return m;
}

Metrics TokenizerTask::validate() {
  // This rank's shard of the validation clips; the trainer weighs each rank's means by its clips. (The code
  // usage figures of a shard are the shard's: their mean over ranks is close to, not equal to, the whole set's.)
  const auto& all = val_.empty() ? train_ : val_;
  const auto [lo, hi] = shard_range(static_cast<int64_t>(all.size()), shard_);
  val_clips_ = hi - lo;
  // A rank with no clip of its own (fewer clips than ranks) measures one and counts for none.
  const std::vector<MotionClip> clips(all.begin() + (hi > lo ? lo : 0), all.begin() + (hi > lo ? hi : 1));
  const auto report = evaluate_tokenizer(*tokenizer_, clips,
                                         data_.val_window > 0 ? data_.val_window : data_.window.length,
                                         data_.window.batch_size);
  const auto window = metrics::code_usage(tokenizer_->model()->quantizer()->window_counts());
  return {{"val_mpjpe", report.errors.mpjpe},
          {"val_mpjve", report.errors.mpjve},
          {"val_mpjae", report.errors.mpjae},
          {"val_rec", report.reconstruction},
          {"val_activation", report.usage.activation_rate},
          {"val_perplexity", report.usage.perplexity},
          {"train_activation", window.activation_rate}};
}

void TokenizerTask::load_files(const std::string& dir) { tokenizer_->load_normalizers(dir); }

TaskPlan plan_vqvae(const ExperimentConfig& cfg, const config::Document& doc) {
  const uint64_t seed = static_cast<uint64_t>(cfg.run.seed);
  TaskPlan plan = plan_kind(
      doc, TokenizerModelOptions{}, TokenizerDataOptions{},
      [&](TokenizerModelOptions&, TokenizerDataOptions& d) { require_datasets(d.datasets.size(), doc); },
      [seed](const TokenizerModelOptions& m, const TokenizerDataOptions& d, const Json&) {
        return std::make_unique<TokenizerTask>(m.vqvae, d, seed);
      });
  plan.metrics = {"val_mpjpe",      "val_mpjve",      "val_mpjae",       "val_rec",
                  "val_activation", "val_perplexity", "train_activation"};
  return plan;
}

}  // namespace ude2::tokenizers
