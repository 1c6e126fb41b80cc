// The four evaluator model kinds, trained through the one Trainer:
//   motion_ae    data.domains (default text, music, speech); val_recon, val_kl
//   text_motion  data.domains (default text); val_r_top1..5, val_matching (R-precision in batches of 32)
//   mdsc         data.domains (default music); val_acc, val_music_acc, val_top1, val_i2i, val_simi
//   speaker_id   data.domains (default speech); val_acc, val_speech_acc, val_i2i
// Training windows: each clip gives data.windows_per_clip crops per epoch of a length drawn uniformly in
// [model min_frames, max_frames] (the clip's length when shorter); the audio of a window is the same time span.
// Validation of the downstream kinds goes through an Evaluator over the live modules (evaluators/evaluators.h), so it
// measures what a loaded checkpoint computes. Every checkpoint directory holds evaluator.json (+ words.txt).
#include <algorithm>
#include <random>
#include <set>

#include <torch/torch.h>

#include "core/checkpoint.h"
#include "core/error.h"
#include "core/fs.h"
#include "core/log.h"
#include "core/runtime.h"
#include "data/split.h"
#include "data/windows.h"
#include "evaluators/evaluator_models.h"
#include "evaluators/evaluators.h"
#include "evaluators/motion_features.h"
#include "evaluators/train_tasks.h"
#include "io/audio.h"
#include "metrics/metrics.h"
#include "train/data_parallel.h"
#include "train/distributed.h"
#include "train/options.h"
#include "train/task.h"

namespace ude2::evaluators {

struct EvaluatorDataOptions {
  std::vector<DatasetOptions> datasets;  // where the clips come from
  std::vector<std::string> domains;      // domains whose clips are read (empty: the kind's default)
  int64_t batch_size = 32;               // windows per batch
  int64_t windows_per_clip = 1;          // training crops per clip and epoch
  int64_t max_train_clips = 0;           // training clips (0: all)
  int64_t max_val_clips = 0;             // validation clips (0: all of the val split)
  int64_t load_workers = 2;              // threads parsing the clips at start-up
};

template <class V>
void describe(V& v, EvaluatorDataOptions& o) {
  v.sections("datasets", o.datasets);
  v.field("domains", o.domains, config::one_of({"text", "music", "speech"}));
  v.field("batch_size", o.batch_size, config::in_range(2, 65536));
  v.field("windows_per_clip", o.windows_per_clip, config::in_range(1, 1000));
  v.field("max_train_clips", o.max_train_clips, config::at_least(0));
  v.field("max_val_clips", o.max_val_clips, config::at_least(0));
  v.field("load_workers", o.load_workers, config::in_range(1, 64));
}

namespace {

struct Clip {
  std::string name;
  Condition condition;
  torch::Tensor features;  // raw motion features [T, F]
  double fps = 30.0;
  int64_t label = -1;  // class index (clustering kinds)
};

struct Crop {
  int64_t clip = 0, begin = 0, length = 0, caption = 0;
};

std::vector<Clip> load_clips(const EvaluatorDataOptions& d, const std::string& split, int64_t max_clips, bool audio,
                             bool hands) {
  SplitQuery q;
  q.datasets = d.datasets;
  q.split = split;
  for (const auto& name : d.domains) q.domains.push_back(parse_domain(name, "data.domains"));
  q.load_audio = audio;
  q.max_clips = max_clips;
  q.workers = d.load_workers;
  using Loaded = std::pair<Clip, std::string>;  // the clip and its motion file
  auto loaded = load_split<Loaded>(q, [hands](Sample&& s, const SampleRef& ref) {
    if (s.clip.num_frames() == 0 || !s.clip.rotations.defined())
      throw UserError(ref.motion_path + ": no joint rotations (the evaluator features need rotations; for "
                                        "HumanML3D use the amass kind with HumanML3D's index.csv)");
    Clip c;
    c.name = s.name;
    c.condition = std::move(s.condition);
    c.features = motion_features(s.clip, hands);
    c.fps = s.clip.fps;
    return Loaded{std::move(c), ref.motion_path};
  });
  std::vector<Clip> clips;
  for (auto& [c, path] : loaded) {
    const Clip& first = clips.empty() ? c : clips[0];
    if (c.features.size(1) != first.features.size(1) || c.fps != first.fps)
      throw UserError(path + ": motion features of width " + std::to_string(c.features.size(1)) + " at " +
                      fmt::format("{}", c.fps) + " fps differ from the first clip's (" +
                      std::to_string(first.features.size(1)) + " at " + fmt::format("{}", first.fps) +
                      " fps); an evaluator needs one skeleton and frame rate");
    clips.push_back(std::move(c));
  }
  return clips;
}

std::string resolve_evaluator_dir(const std::string& path, const std::string& key) {
  if (path.empty()) throw UserError(key + ": not set; expected the checkpoint or run directory of a motion_ae");
  if (!fs::exists(path))
    throw UserError(key + " = " + quote(path) + ": does not exist (train configs/evaluators/motion_ae.json first)");
  // The model it names, verified: a corrupt best checkpoint stops here naming the file (never a silent latest).
  return resolve_checkpoint(path, "best");
}

// The motion AE a downstream kind starts from (its statistics come with it, as buffers).
MotionVae load_motion_ae(const std::string& path, const std::string& key, EvaluatorMeta& meta) {
  const std::string dir = resolve_evaluator_dir(path, key);
  const auto m = read_evaluator_meta(dir);
  if (m.kind != "motion_ae")
    throw UserError(key + " = " + quote(path) + ": a " + m.kind + " checkpoint; expected a motion_ae");
  if (m.ae.architecture == "official")
    throw UserError(key + " = " + quote(path) +
                    ": the official motion prior (an encoder only, over the official body "
                    "vector); the evaluators train from a motion_ae of ude2's architecture");
  MotionVae vae(m.feature_dim, m.ae);
  load_module(*vae, fs::join(dir, "model.pt"));
  meta.ae = m.ae;
  meta.feature_dim = m.feature_dim;
  meta.fps = m.fps;
  log::info("eval", "motion AE from {} ({} features, d {}, max_frames {}, hands {})", dir, m.feature_dim, m.ae.d_model,
            m.ae.max_frames, m.ae.hands);
  return vae;
}

// ------------------------------------------------------------------------------------------ the shared base

class EvaluatorTask : public Task {
 public:
  EvaluatorTask(std::string kind, EvaluatorDataOptions data, MotionAeOptions ae, uint64_t seed)
      : kind_(std::move(kind)), data_(std::move(data)), seed_(seed) {
    meta_.kind = kind_;
    meta_.ae = ae;
  }
  std::string kind() const override { return kind_; }
  int64_t steps_per_epoch() const override { return static_cast<int64_t>(epoch_.size()); }

  void start_epoch(int64_t epoch, uint64_t seed) override {
    std::mt19937_64 rng(seed * 1000003ULL + static_cast<uint64_t>(epoch) * 7919ULL + 17ULL);
    std::vector<int64_t> order;
    for (int64_t r = 0; r < data_.windows_per_clip; ++r)
      for (int64_t i = 0; i < static_cast<int64_t>(train_.size()); ++i) order.push_back(i);
    std::shuffle(order.begin(), order.end(), rng);
    std::vector<Crop> crops;
    for (int64_t i : order) {
      const auto& c = train_[static_cast<size_t>(i)];
      const int64_t t = c.features.size(0);
      const int64_t hi = std::min(meta_.ae.max_frames, t);
      const int64_t lo = std::min(meta_.ae.min_frames, hi);
      Crop k;
      k.clip = i;
      k.length = std::uniform_int_distribution<int64_t>(lo, hi)(rng);
      k.begin = std::uniform_int_distribution<int64_t>(0, t - k.length)(rng);
      const auto ncap = static_cast<int64_t>(c.condition.captions.size());
      k.caption = ncap > 1 ? std::uniform_int_distribution<int64_t>(0, ncap - 1)(rng) : 0;
      crops.push_back(k);
    }
    epoch_.clear();
    const auto bs = static_cast<size_t>(data_.batch_size);
    for (size_t b = 0; b + bs <= crops.size(); b += bs)
      epoch_.emplace_back(crops.begin() + static_cast<long>(b), crops.begin() + static_cast<long>(b + bs));
    if (epoch_.empty() && crops.size() >= 2) epoch_.push_back(crops);
    if (epoch_.empty()) throw UserError("data: fewer than 2 training clips; an evaluator needs at least a batch of 2");
  }

  // Tuned parts with a learning-rate multiplier: the trainer's step moves them by the full lr, after_step takes
  // back (1 - multiplier) of that move. Exact for Adam(W), whose update (decay included) is linear in the lr.
  Metrics after_step(int64_t) override {
    torch::NoGradGuard no_grad;
    for (size_t i = 0; i < tuned_.size(); ++i) {
      if (!snapshot_[i].defined()) continue;
      auto& p = tuned_[i];
      p.copy_(snapshot_[i] + tuned_lr_ * (p - snapshot_[i]));
    }
    return {};
  }

  std::vector<torch::Tensor> trainable_parameters() override {
    std::vector<torch::Tensor> out;
    for (auto& p : module().parameters())
      if (p.requires_grad()) out.push_back(p);
    return out;
  }

  void save_files(const std::string& dir) override { write_evaluator_meta(dir, meta_); }

 protected:
  // Normalised features [B, L, F] and mask [B, L] of crops of the training clips.
  std::pair<torch::Tensor, torch::Tensor> batch(const std::vector<Crop>& crops, const std::vector<Clip>& clips) const {
    int64_t longest = 1;
    for (const auto& k : crops) longest = std::max(longest, k.length);
    const auto b = static_cast<int64_t>(crops.size());
    auto x = torch::zeros({b, longest, meta_.feature_dim});
    auto mask = torch::zeros({b, longest}, torch::kBool);
    for (int64_t r = 0; r < b; ++r) {
      const auto& k = crops[static_cast<size_t>(r)];
      x[r].narrow(0, 0, k.length).copy_(clips[static_cast<size_t>(k.clip)].features.narrow(0, k.begin, k.length));
      mask[r].narrow(0, 0, k.length).fill_(true);
    }
    // On the run's device (normalize() moves x to its statistics' device, the mask follows).
    const auto m = mask.to(runtime::device());
    return {vae_->normalize(x) * m.unsqueeze(-1).to(torch::kFloat), m};
  }

  void prepare_tuning(const std::vector<torch::Tensor>& tuned, double multiplier) {
    tuned_ = tuned;
    tuned_lr_ = multiplier;
    snapshot_.assign(tuned_.size(), torch::Tensor());
  }
  void snapshot() {
    if (tuned_lr_ == 1.0) return;
    for (size_t i = 0; i < tuned_.size(); ++i) snapshot_[i] = tuned_[i].detach().clone();
  }

  // Consecutive windows (at most max_frames, the remainder kept when at least min_frames) of the val clips.
  std::vector<Crop> val_windows() const {
    std::vector<Crop> out;
    for (int64_t i = 0; i < static_cast<int64_t>(val_.size()); ++i) {
      const int64_t t = val_[static_cast<size_t>(i)].features.size(0);
      for (int64_t b = 0; b < t; b += meta_.ae.max_frames) {
        const int64_t l = std::min(meta_.ae.max_frames, t - b);
        if (l < std::min(meta_.ae.min_frames, t)) break;
        out.push_back({i, b, l, 0});
      }
    }
    return out;
  }

  void log_data(const std::string& what) const {
    int64_t frames = 0;
    for (const auto& c : train_) frames += c.features.size(0);
    log::info("data", "{}: {} training clips ({:.1f} min), {} validation clips, {} motion features per frame", what,
              train_.size(), frames / meta_.fps / 60.0, val_.size(), meta_.feature_dim);
  }

  std::string kind_;
  EvaluatorDataOptions data_;
  uint64_t seed_;
  EvaluatorMeta meta_;
  MotionVae vae_{nullptr};
  std::vector<Clip> train_, val_;
  std::vector<std::vector<Crop>> epoch_;
  std::vector<torch::Tensor> tuned_, snapshot_;
  double tuned_lr_ = 1.0;
};

// ------------------------------------------------------------------------------------------ motion_ae

class MotionAeTask : public EvaluatorTask {
 public:
  MotionAeTask(MotionAeOptions o, EvaluatorDataOptions data, uint64_t seed)
      : EvaluatorTask("motion_ae", std::move(data), o, seed) {
    train_ = load_clips(data_, "train", data_.max_train_clips, false, o.hands);
    if (train_.empty()) throw UserError("data.datasets: no training clips in the domains of data.domains");
    val_ = load_clips(data_, "val", data_.max_val_clips, false, o.hands);
    meta_.feature_dim = train_[0].features.size(1);
    meta_.fps = train_[0].fps;
    vae_ = MotionVae(meta_.feature_dim, o);
    // Mean / std over every training frame, accumulated per clip in double (no copy of the whole set).
    auto sum = torch::zeros({meta_.feature_dim}, torch::kDouble),
         sq = torch::zeros({meta_.feature_dim}, torch::kDouble);
    double n = 0;
    for (const auto& c : train_) {
      const auto f = c.features.to(torch::kDouble);
      sum += f.sum(0);
      sq += f.pow(2).sum(0);
      n += static_cast<double>(f.size(0));
    }
    const auto mean = sum / n;
    const auto var = (sq / n - mean.pow(2)).clamp_min(0) * (n / std::max(1.0, n - 1));
    vae_->set_statistics(mean.to(torch::kFloat), var.sqrt().to(torch::kFloat));
    log_data("motion_ae");
    start_epoch(0, seed);
  }
  torch::nn::Module& module() override { return *vae_; }

  Losses step(int64_t index) override {
    const auto [x, mask] = batch(local_part(epoch_.at(static_cast<size_t>(index)), shard_), train_);
    const auto out = vae_->forward(x, mask);
    const auto rec = masked_mse(out.reconstruction, x, mask);
    const auto kl = kl_divergence(out.mu, out.logvar);
    return {rec + meta_.ae.kl_weight * kl, {{"recon", rec.detach()}, {"kl", kl.detach()}}};
  }

  Metrics validate() override {
    const auto& clips = val_.empty() ? train_ : val_;
    std::vector<Crop> crops;
    for (int64_t i = 0; i < static_cast<int64_t>(clips.size()); ++i)
      crops.push_back({i, 0, std::min(meta_.ae.max_frames, clips[static_cast<size_t>(i)].features.size(0)), 0});
    double rec = 0, kl = 0, frames = 0;
    for (size_t b0 = 0; b0 < crops.size(); b0 += 64) {
      std::vector<Crop> chunk(crops.begin() + static_cast<long>(b0),
                              crops.begin() + static_cast<long>(std::min(crops.size(), b0 + 64)));
      const auto [x, mask] = batch(chunk, clips);
      const auto out = vae_->forward(x, mask);
      const double n = mask.sum().item<double>();
      rec += masked_mse(out.reconstruction, x, mask).item<double>() * n;
      kl += kl_divergence(out.mu, out.logvar).item<double>() * static_cast<double>(chunk.size());
      frames += n;
    }
    return {{"val_recon", rec / std::max(1.0, frames)}, {"val_kl", kl / std::max<double>(1, crops.size())}};
  }
};

// ------------------------------------------------------------------------------------------ text_motion

class TextMotionTask : public EvaluatorTask {
 public:
  TextMotionTask(TextMotionOptions o, Json model_json, EvaluatorDataOptions data, uint64_t seed)
      : EvaluatorTask("text_motion", std::move(data), MotionAeOptions{}, seed), options_(std::move(o)) {
    vae_ = load_motion_ae(options_.motion_ae, "model.motion_ae", meta_);
    meta_.model = model_json;
    train_ = load_clips(data_, "train", data_.max_train_clips, false, meta_.ae.hands);
    val_ = load_clips(data_, "val", data_.max_val_clips, false, meta_.ae.hands);
    if (train_.empty()) throw UserError("data.datasets: no training clips in the domains of data.domains");
    std::vector<std::string> captions;
    for (const auto& c : train_) {
      if (c.condition.captions.empty())
        throw UserError("text_motion: clip " + quote(c.name) + " has no caption (the dataset gives no captions)");
      for (const auto& cap : c.condition.captions) captions.push_back(cap.text);
    }
    for (const auto& c : val_)
      if (c.condition.captions.empty())
        throw UserError("text_motion: validation clip " + quote(c.name) + " has no caption");
    check_width();
    auto text = encoders::make_text_encoder(options_.text, "model.text", captions);
    net_ = make_align_net("text_motion", vae_, text, meta_.model, 0);
    net_->set_frozen(!options_.tune_encoder, !options_.tune_decoder);
    std::vector<torch::Tensor> tuned;
    for (auto& p : vae_->encoder->parameters())
      options_.tune_encoder ? tuned.push_back(p) : (void)p.requires_grad_(false);
    for (auto& p : vae_->decoder->parameters())
      options_.tune_decoder ? tuned.push_back(p) : (void)p.requires_grad_(false);
    if (text->frozen())
      for (auto& p : text->parameters()) p.requires_grad_(false);
    prepare_tuning(tuned, options_.tuned_lr);
    evaluator_ = make_evaluator(meta_, vae_, net_, "text_motion (training)");
    log_data("text_motion");
    log::info("eval", "text_motion: E_m {}, D_m {} (lr x {}), text encoder {} ({})",
              options_.tune_encoder ? "tuned" : "frozen", options_.tune_decoder ? "tuned" : "frozen", options_.tuned_lr,
              options_.text.kind, text->frozen() ? "frozen" : "trained");
    start_epoch(0, seed);
  }
  torch::nn::Module& module() override { return *net_; }

  void save_files(const std::string& dir) override {
    EvaluatorTask::save_files(dir);
    net_->condition->save_assets(dir);
  }

  Losses step(int64_t index) override {
    snapshot();
    // This rank embeds its part of the global batch; the contrastive loss sees the whole batch (every rank's
    // embeddings, see gather_batch_rows), so the negatives are the same at any world size.
    const auto& global = epoch_.at(static_cast<size_t>(index));
    const auto crops = local_part(global, shard_);
    const auto [x, mask] = batch(crops, train_);
    std::vector<Condition> conds(crops.size());
    for (size_t r = 0; r < crops.size(); ++r) {
      const auto& src = train_[static_cast<size_t>(crops[r].clip)].condition;
      conds[r].domain = Domain::text;
      conds[r].captions = {src.captions[static_cast<size_t>(crops[r].caption)]};
    }
    std::vector<std::string> texts;
    for (const auto& k : global)
      texts.push_back(train_[static_cast<size_t>(k.clip)].condition.captions[static_cast<size_t>(k.caption)].text);
    std::vector<const Condition*> ptrs;
    for (const auto& c : conds) ptrs.push_back(&c);
    const auto zm = net_->embed_motion(x, mask);
    const auto pooled = net_->pooled_condition(ptrs, 0);
    const auto zt = net_->condition_adapter(pooled);
    torch::Tensor sim;
    if (options_.caption_similarity == "words") {
      sim = word_similarity(texts);
    } else {
      const auto p = torch::nn::functional::normalize(dist::all_gather_rows(pooled.detach()),
                                                      torch::nn::functional::NormalizeFuncOptions().dim(1));
      sim = torch::matmul(p, p.t());
    }
    const auto exclude = sim >= options_.false_negative_threshold;
    const auto nce = info_nce(gather_batch_rows(zm), gather_batch_rows(zt), options_.tau, exclude);
    const auto rec = masked_mse(net_->reconstruct(zm, mask), x, mask);
    const auto n = static_cast<int64_t>(global.size());
    const auto masked = (exclude.sum() - n).to(torch::kDouble) / static_cast<double>(n);
    return {nce + options_.recon_weight * rec, {{"nce", nce.detach()}, {"recon", rec.detach()}, {"false_neg", masked}}};
  }

  Metrics validate() override {
    const auto& clips = val_.empty() ? train_ : val_;
    std::vector<torch::Tensor> feats;
    std::vector<const Condition*> conds;
    int64_t longest = 1;
    for (const auto& c : clips) longest = std::max(longest, c.features.size(0));
    auto x = torch::zeros({static_cast<int64_t>(clips.size()), longest, meta_.feature_dim});
    auto mask = torch::zeros({static_cast<int64_t>(clips.size()), longest}, torch::kBool);
    for (size_t i = 0; i < clips.size(); ++i) {
      const int64_t t = clips[i].features.size(0);
      x[static_cast<int64_t>(i)].narrow(0, 0, t).copy_(clips[i].features);
      mask[static_cast<int64_t>(i)].narrow(0, 0, t).fill_(true);
      conds.push_back(&clips[i].condition);
    }
    const auto motion = evaluator_->embed_features(x, mask);
    const auto text = evaluator_->embed_condition(conds, 0);
    Metrics m;
    if (motion.size(0) < 32) {
      log::warn("eval",
                "text_motion: {} validation clips, fewer than the 32 of an R-precision batch; R-precision "
                "is not measured",
                motion.size(0));
      return {{"val_r_top1", 0}, {"val_r_top3", 0}};
    }
    const auto r = metrics::r_precision(text, motion, 32, 0);
    for (int k = 0; k < 5; ++k) m["val_r_top" + std::to_string(k + 1)] = r.top[static_cast<size_t>(k)];
    m["val_matching"] = r.matching_score;
    return m;
  }

 private:
  void check_width() const {
    const int64_t f = train_[0].features.size(1);
    if (f != meta_.feature_dim)
      throw UserError("model.motion_ae = " + quote(options_.motion_ae) + ": trained on " +
                      std::to_string(meta_.feature_dim) + " motion features per frame; these clips have " +
                      std::to_string(f) + " (another skeleton, or hands on/off)");
  }
  TextMotionOptions options_;
  AlignNet net_{nullptr};
  std::unique_ptr<Evaluator> evaluator_;
};

// ------------------------------------------------------------------------------------------ mdsc, speaker_id

class ClusterTask : public EvaluatorTask {
 public:
  ClusterTask(ClusterModelOptions o, Json model_json, EvaluatorDataOptions data, uint64_t seed)
      : EvaluatorTask(o.kind, std::move(data), MotionAeOptions{}, seed), options_(std::move(o)) {
    vae_ = load_motion_ae(options_.motion_ae, "model.motion_ae", meta_);
    meta_.model = model_json;
    const bool speaker = kind_ == "speaker_id";
    if (speaker && !meta_.ae.hands)
      throw UserError("model.motion_ae = " + quote(options_.motion_ae) +
                      ": a motion AE without hands; speaker_id "
                      "reads the hands (train the motion AE with model.hands true)");
    train_ = load_clips(data_, "train", data_.max_train_clips, true, meta_.ae.hands);
    val_ = load_clips(data_, "val", data_.max_val_clips, true, meta_.ae.hands);
    if (train_.empty()) throw UserError("data.datasets: no training clips in the domains of data.domains");
    if (train_[0].features.size(1) != meta_.feature_dim)
      throw UserError("model.motion_ae = " + quote(options_.motion_ae) + ": trained on " +
                      std::to_string(meta_.feature_dim) + " motion features per frame; these clips have " +
                      std::to_string(train_[0].features.size(1)));
    // Classes: genre names / speaker ids of the training split, sorted (speaker ids numerically).
    std::set<std::string> genres;
    std::set<int64_t> speakers;
    for (const auto& c : train_) {
      if (speaker && c.condition.speaker >= 0) speakers.insert(c.condition.speaker);
      if (!speaker && !c.condition.genre.empty()) genres.insert(c.condition.genre);
    }
    if (speaker)
      for (int64_t s : speakers) meta_.classes.push_back(std::to_string(s));
    else meta_.classes.assign(genres.begin(), genres.end());
    if (meta_.classes.size() < 2)
      throw UserError(std::string("data: ") + std::to_string(meta_.classes.size()) + (speaker ? " speaker" : " genre") +
                      " label(s) in the training clips; " + kind_ + " needs at least 2 classes");
    auto label_all = [&](std::vector<Clip>& clips) {
      std::vector<Clip> kept;
      for (auto& c : clips) {
        const std::string name = speaker ? (c.condition.speaker >= 0 ? std::to_string(c.condition.speaker) : "")
                                         : c.condition.genre;
        const auto it = std::find(meta_.classes.begin(), meta_.classes.end(), name);
        if (it == meta_.classes.end()) continue;  // a class the training split lacks
        c.label = it - meta_.classes.begin();
        if (!c.condition.waveform.defined() || c.condition.waveform.numel() == 0)
          c.condition.waveform = io::decode_audio(c.condition.audio_path, io::kAudioRate).samples;
        kept.push_back(std::move(c));
      }
      clips = std::move(kept);
    };
    label_all(train_);
    label_all(val_);
    auto audio = encoders::make_audio_encoder(speaker ? Domain::speech : Domain::music, options_.audio, "model.audio");
    net_ = make_align_net(kind_, vae_, audio, meta_.model, static_cast<int64_t>(meta_.classes.size()));
    net_->set_frozen(!options_.tune_encoder, true);
    std::vector<torch::Tensor> tuned;
    for (auto& p : vae_->encoder->parameters())
      options_.tune_encoder ? tuned.push_back(p) : (void)p.requires_grad_(false);
    for (auto& p : vae_->decoder->parameters()) p.requires_grad_(false);  // unused here
    if (audio->frozen())
      for (auto& p : audio->parameters()) p.requires_grad_(false);
    prepare_tuning(tuned, options_.tuned_lr);
    evaluator_ = make_evaluator(meta_, vae_, net_, kind_ + " (training)");
    log_data(kind_);
    log::info("eval", "{}: {} classes; motion encoder {}; {} encoder {} ({})", kind_, meta_.classes.size(),
              options_.tune_encoder ? "tuned" : "frozen", speaker ? "speech" : "music", options_.audio.kind,
              audio->frozen() ? "frozen" : "trained");
    start_epoch(0, seed);
  }
  torch::nn::Module& module() override { return *net_; }

  Losses step(int64_t index) override {
    snapshot();
    const auto crops = local_part(epoch_.at(static_cast<size_t>(index)), shard_);  // this rank's part
    const auto [x, mask] = batch(crops, train_);
    std::vector<Condition> conds;
    std::vector<int64_t> labels;
    for (const auto& k : crops) {
      const auto& c = train_[static_cast<size_t>(k.clip)];
      conds.push_back(crop_condition(c.condition, meta_.fps, k.begin, k.begin + k.length));
      labels.push_back(c.label);
    }
    std::vector<const Condition*> ptrs;
    for (const auto& c : conds) ptrs.push_back(&c);
    const auto y = torch::tensor(labels, torch::kLong);
    const auto zm = net_->embed_motion(x, mask);
    const auto za = net_->embed_condition(ptrs);
    const auto lm = cluster_losses(zm, net_->centres, y, options_.margin);
    const auto la = cluster_losses(za, net_->centres, y, options_.margin);
    auto total = options_.cluster_weight * (lm.clustering + la.clustering) +
                 options_.ce_weight * (lm.cross_entropy + la.cross_entropy);
    Losses out;
    if (options_.pair_weight > 0) {
      // The pairs of the whole global batch (see gather_batch_rows).
      const auto nce = info_nce(gather_batch_rows(zm), gather_batch_rows(za), options_.tau);
      total = total + options_.pair_weight * nce;
      out.parts["nce"] = nce.detach();
    }
    out.total = total;
    out.parts["cluster"] = (lm.clustering + la.clustering).detach();
    out.parts["ce"] = (lm.cross_entropy + la.cross_entropy).detach();
    out.parts["acc"] = torch::tensor(metrics::accuracy(lm.logits.detach(), y));
    return out;
  }

  Metrics validate() override {
    const auto& clips = val_.empty() ? train_ : val_;
    std::vector<Crop> crops;
    if (&clips == &val_) {
      crops = val_windows();
    } else {
      for (int64_t i = 0; i < static_cast<int64_t>(clips.size()); ++i)
        crops.push_back({i, 0, std::min(meta_.ae.max_frames, clips[static_cast<size_t>(i)].features.size(0)), 0});
    }
    int64_t longest = 1;
    for (const auto& k : crops) longest = std::max(longest, k.length);
    auto x = torch::zeros({static_cast<int64_t>(crops.size()), longest, meta_.feature_dim});
    auto mask = torch::zeros({static_cast<int64_t>(crops.size()), longest}, torch::kBool);
    std::vector<Condition> conds;
    std::vector<int64_t> labels;
    for (size_t r = 0; r < crops.size(); ++r) {
      const auto& k = crops[r];
      const auto& c = clips[static_cast<size_t>(k.clip)];
      x[static_cast<int64_t>(r)].narrow(0, 0, k.length).copy_(c.features.narrow(0, k.begin, k.length));
      mask[static_cast<int64_t>(r)].narrow(0, 0, k.length).fill_(true);
      conds.push_back(crop_condition(c.condition, meta_.fps, k.begin, k.begin + k.length));
      labels.push_back(c.label);
    }
    std::vector<const Condition*> ptrs;
    for (const auto& c : conds) ptrs.push_back(&c);
    const auto motion = evaluator_->embed_features(x, mask);
    const auto audio = evaluator_->embed_condition(ptrs);
    const auto centres = net_->centres.detach();
    const auto y = torch::tensor(labels, torch::kLong);
    Metrics m;
    m["val_acc"] = metrics::nearest_centre_accuracy(motion, centres, y);
    m[kind_ == "mdsc" ? "val_music_acc" : "val_speech_acc"] = metrics::nearest_centre_accuracy(audio, centres, y);
    m["val_i2i"] = metrics::i2i(motion, y, centres);
    if (kind_ == "mdsc") {
      m["val_top1"] = metrics::retrieval_top1(audio, motion);
      m["val_simi"] = metrics::mean_pair_cosine(audio, motion);
    }
    m["val_windows"] = static_cast<double>(crops.size());
    return m;
  }

 private:
  ClusterModelOptions options_;
  AlignNet net_{nullptr};
  std::unique_ptr<Evaluator> evaluator_;
};

}  // namespace

// ------------------------------------------------------------------------------------------ planners

namespace {

void default_domains(EvaluatorDataOptions& d, std::vector<std::string> domains) {
  if (d.domains.empty()) d.domains = std::move(domains);
}

void check_ae(const MotionAeOptions& o, const config::Document& doc) {
  if (o.d_model % o.heads != 0)
    throw UserError(doc.sources.of("model.heads") + ": model.heads = " + std::to_string(o.heads) +
                    ": must divide model.d_model = " + std::to_string(o.d_model));
  if (o.d_model % 2 != 0)
    throw UserError(doc.sources.of("model.d_model") + ": model.d_model = " + std::to_string(o.d_model) +
                    ": must be even");
  if (o.min_frames > o.max_frames)
    throw UserError(doc.sources.of("model.min_frames") + ": model.min_frames = " + std::to_string(o.min_frames) +
                    ": must be at most model.max_frames = " + std::to_string(o.max_frames));
}

void check_transformer(const encoders::TransformerOptions& t, const std::string& key, const config::Document& doc) {
  if (t.d_model % t.heads != 0)
    throw UserError(doc.sources.of(key) + ": " + key + ".heads = " + std::to_string(t.heads) + ": must divide " + key +
                    ".d_model = " + std::to_string(t.d_model));
}

void require_motion_ae(const std::string& motion_ae, const config::Document& doc) {
  if (motion_ae.empty())
    throw UserError(doc.sources.of("model") + ": model.motion_ae: not set; expected the motion_ae run or checkpoint "
                                              "directory to start from (and its config in \"needs\")");
}

}  // namespace

TaskPlan plan_motion_ae(const ExperimentConfig& cfg, const config::Document& doc) {
  const uint64_t seed = static_cast<uint64_t>(cfg.run.seed);
  TaskPlan plan = plan_kind(
      doc, MotionAeOptions{}, EvaluatorDataOptions{},
      [&](MotionAeOptions& m, EvaluatorDataOptions& d) {
        require_datasets(d.datasets.size(), doc);
        check_ae(m, doc);
        default_domains(d, {"text", "music", "speech"});
      },
      [seed](const MotionAeOptions& m, const EvaluatorDataOptions& d, const Json&) {
        return std::make_unique<MotionAeTask>(m, d, seed);
      });
  plan.metrics = {"val_recon", "val_kl"};
  return plan;
}

TaskPlan plan_text_motion(const ExperimentConfig& cfg, const config::Document& doc) {
  const uint64_t seed = static_cast<uint64_t>(cfg.run.seed);
  TaskPlan plan = plan_kind(
      doc, TextMotionOptions{}, EvaluatorDataOptions{},
      [&](TextMotionOptions& m, EvaluatorDataOptions& d) {
        require_datasets(d.datasets.size(), doc);
        require_motion_ae(m.motion_ae, doc);
        if (m.text.kind == "builtin") check_transformer(m.text.transformer, "model.text.transformer", doc);
        default_domains(d, {"text"});
      },
      [seed](const TextMotionOptions& m, const EvaluatorDataOptions& d, const Json& model_json) {
        return std::make_unique<TextMotionTask>(m, model_json, d, seed);
      });
  plan.metrics = {"val_r_top1", "val_r_top2", "val_r_top3", "val_r_top4", "val_r_top5", "val_matching"};
  return plan;
}

TaskPlan plan_cluster(const ExperimentConfig& cfg, const config::Document& doc) {
  const Json model = doc.json.contains("model") ? doc.json["model"] : Json::object();
  ClusterModelOptions defaults;
  const std::string kind = model.value("kind", std::string("mdsc"));
  defaults.audio = kind == "speaker_id" ? encoders::default_speech_options() : encoders::default_music_options();
  const uint64_t seed = static_cast<uint64_t>(cfg.run.seed);
  TaskPlan plan = plan_kind(
      doc, defaults, EvaluatorDataOptions{},
      [&](ClusterModelOptions& m, EvaluatorDataOptions& d) {
        require_datasets(d.datasets.size(), doc);
        require_motion_ae(m.motion_ae, doc);
        if (m.audio.num_speakers > 0)
          throw UserError(doc.sources.of("model.audio.num_speakers") +
                          ": model.audio.num_speakers = " + std::to_string(m.audio.num_speakers) +
                          ": must be 0 (a speaker token would give the label away)");
        if (m.audio.kind == "builtin") check_transformer(m.audio.transformer, "model.audio.transformer", doc);
        default_domains(d, {m.kind == "mdsc" ? "music" : "speech"});
      },
      [seed](const ClusterModelOptions& m, const EvaluatorDataOptions& d, const Json& model_json) {
        return std::make_unique<ClusterTask>(m, model_json, d, seed);
      });
  const bool mdsc = kind != "speaker_id";
  plan.metrics = {"val_acc", mdsc ? "val_music_acc" : "val_speech_acc", "val_i2i", "val_windows"};
  if (mdsc) plan.metrics.insert(plan.metrics.end(), {"val_top1", "val_simi"});
  return plan;
}

}  // namespace ude2::evaluators
