// Evaluator models (paper section 4.3, Appendices A and B) and the API that loads them.
//
// Four model kinds, each trained with ude2-train (src/evaluators/train_tasks.cpp):
//   motion_ae   ACTOR-style transformer VAE over the evaluator motion features (evaluators/motion_features.h); its mu is
//               the FID feature space and the generator's semantic prior e_m.
//   text_motion motion encoder (+ decoder) from a motion_ae checkpoint, a text encoder, two adapters into a shared
//               space; loss = reconstruction + InfoNCE with false negatives masked (Appendix A, Table 6).
//   mdsc        music encoder + the motion_ae encoder (frozen or tuned) + two adapters, one learned centre per
//               genre; loss = clustering + cross-entropy over genres (MDSC, Table 2).
//   speaker_id  the same over speech and speaker ids, hands included (Appendix B, Table 3).
//
// Every checkpoint of these kinds is loadable by Evaluator::load: model.pt holds the parameters and the feature
// normaliser (mean/std fitted on the training split, as buffers), evaluator.json the architecture and the class
// names, words.txt the built-in text encoder's vocabulary.
//
// Long motion: a clip longer than max_frames() is cut into n = ceil(T / max_frames) consecutive windows of
// near-equal length (ceil(T / n) frames, the last one possibly shorter) and embedded as the mean of the
// windows' embeddings. Long audio (mdsc, speaker_id) is cut the same way into windows of max_frames / fps
// seconds.
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include <torch/types.h>

#include "data/dataset.h"
#include "motion/clip.h"

namespace ude2::evaluators {

class Evaluator {
 public:
  // A checkpoint directory or a run directory (its best checkpoint when it tracks one, else latest), verified.
  // UserError naming the path when it is not an evaluator checkpoint, and naming the file when the checkpoint
  // fails its SHA-256 check; with `fallback`, a run directory's best checkpoint that fails is replaced by its
  // latest (a warning, and source() says so).
  static std::unique_ptr<Evaluator> load(const std::string& path, bool fallback = false);

  struct Impl;
  explicit Evaluator(std::unique_ptr<Impl> impl);
  ~Evaluator();
  Evaluator(const Evaluator&) = delete;
  Evaluator& operator=(const Evaluator&) = delete;

  std::string kind() const;  // motion_ae | text_motion | mdsc | speaker_id
  int64_t dim() const;       // embedding width

  // [N, dim] embeddings, eval mode, no grad, batched internally; a clip longer than max_frames() is embedded as
  // the mean over consecutive windows (see above). Clips of any skeleton whose motion features have the width
  // the model was trained on (UserError otherwise, naming both widths).
  torch::Tensor embed_motion(const std::vector<MotionClip>& clips);
  // The same from precomputed raw (not normalised) motion features: feats [B, T, F] as motion_features() gives
  // them, zero-padded, mask [B, T] bool (true = real frame). T may exceed max_frames() (windows as above). [B, dim].
  torch::Tensor embed_features(const torch::Tensor& feats, const torch::Tensor& mask);
  // Raw motion features of a clip for this model ([T, F], the layout of evaluators/motion_features.h with or without
  // hands as the model was trained).
  torch::Tensor features(const MotionClip& clip) const;

  // text_motion: caption `caption` of each condition (0 = first, clamped to the captions it has); mdsc: music;
  // speaker_id: speech; motion_ae: UserError. [N, dim].
  torch::Tensor embed_condition(const std::vector<const Condition*>& conditions, int64_t caption = 0);

  torch::Tensor centres() const;               // mdsc / speaker_id: [C, dim] learned centres (else UserError)
  std::vector<std::string> classes() const;    // genre names / speaker ids as strings, in centre order
  int64_t class_of(const Condition& c) const;  // the condition's class index, -1 when unknown (or no classes)
  int64_t max_frames() const;                  // longest window the motion encoder reads
  double fps() const;                          // frame rate of the training motion (audio windows use it)
  bool hands() const;                          // the motion features include the hand joints
  std::string checkpoint() const;              // the checkpoint directory it was loaded from
  std::string source() const;                  // checkpoint(), and the fallback taken to it, if any

  // Move the model (default CPU); inputs are moved to it and outputs come back on it.
  void to(torch::Device device);

 private:
  std::unique_ptr<Impl> impl_;
};

// The generator's semantic prior (paper Eq. 4): e_m of a ground-truth motion from a frozen, pre-trained
// evaluator, normally kind motion_ae (its mu). A thin wrapper over Evaluator for per-batch use.
class MotionPrior {
 public:
  // Any evaluator checkpoint (or run directory); motion_ae is the paper's choice.
  static MotionPrior load(const std::string& path);
  explicit MotionPrior(std::shared_ptr<Evaluator> evaluator) : evaluator_(std::move(evaluator)) {}

  torch::Tensor embed_motion(const std::vector<MotionClip>& clips) { return evaluator_->embed_motion(clips); }
  torch::Tensor embed_features(const torch::Tensor& feats, const torch::Tensor& mask) {
    return evaluator_->embed_features(feats, mask);
  }
  torch::Tensor features(const MotionClip& clip) const { return evaluator_->features(clip); }
  int64_t dim() const { return evaluator_->dim(); }
  Evaluator& evaluator() { return *evaluator_; }

 private:
  std::shared_ptr<Evaluator> evaluator_;
};

}  // namespace ude2::evaluators
