// The evaluator networks behind evaluators/evaluators.h and the four training kinds (evaluators/train_tasks.cpp):
// options, the ACTOR-style motion VAE, the alignment / clustering network, and their losses.
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include <torch/nn/module.h>
#include <torch/nn/modules/linear.h>
#include <torch/nn/modules/transformer.h>

#include "core/config.h"
#include "encoders/encoders.h"

namespace ude2::evaluators {

// ----- options

struct MotionAeOptions {
  std::string kind = "motion_ae";  // model kind
  int64_t d_model = 256;           // transformer width = width of mu (the embedding)
  int64_t layers = 4;              // encoder layers (the decoder has as many)
  int64_t heads = 4;               // attention heads
  int64_t ff_dim = 1024;           // feed-forward width
  double dropout = 0.1;            // dropout in the transformer layers
  int64_t max_frames = 196;        // longest window the encoder reads
  int64_t min_frames = 40;         // shortest training window (lengths drawn uniformly in [min, max])
  double kl_weight = 1e-4;         // weight of the KL term
  bool hands = true;               // features include the hand joints (needs a skeleton with hand parts)
  // ude2 (ACTOR-style, below) | official: the released UDE-2 prior (perception/motionvae_best.pth, the official
  // MotionEncoderV1), an encoder only, over the official body vector (official_body_features), imported by
  // ude2-data import-official; it embeds (the semantic term's e_m) and is not trained here.
  std::string architecture = "ude2";
};

template <class V>
void describe(V& v, MotionAeOptions& o) {
  v.field("kind", o.kind, config::one_of({"motion_ae"}));
  v.field("d_model", o.d_model, config::in_range(8, 4096));
  v.field("layers", o.layers, config::in_range(1, 32));
  v.field("heads", o.heads, config::in_range(1, 64));
  v.renamed("ff", "ff_dim");
  v.field("ff_dim", o.ff_dim, config::in_range(8, 65536));
  v.field("dropout", o.dropout, config::in_range(0, 0.9));
  v.field("max_frames", o.max_frames, config::in_range(2, 10000));
  v.field("min_frames", o.min_frames, config::in_range(1, 10000));
  v.field("kl_weight", o.kl_weight, config::at_least(0));
  v.field("hands", o.hands);
  v.field("architecture", o.architecture, config::one_of({"ude2", "official"}));
}

// text_motion (Appendix A): the Table 6 variants are tune_encoder/tune_decoder = false/false, false/true, true/true.
struct TextMotionOptions {
  std::string kind = "text_motion";          // model kind
  std::string motion_ae;                     // checkpoint or run directory of the motion AE it starts from
  bool tune_encoder = true;                  // train the motion encoder E_m (else frozen)
  bool tune_decoder = true;                  // train the motion decoder D_m (else frozen)
  double tuned_lr = 0.1;                     // learning-rate multiplier of the tuned E_m / D_m
  int64_t d = 256;                           // width of the shared space
  int64_t adapter_hidden = 512;              // hidden width of both adapters (0: one Linear)
  double tau = 0.1;                          // InfoNCE temperature
  double false_negative_threshold = 0.85;    // captions at least this similar are not negatives of each other
  std::string caption_similarity = "words";  // words: cosine of word counts; encoder: of the text encoder's states
  double recon_weight = 1.0;                 // weight of the reconstruction of the motion from its aligned embedding
  encoders::TextEncoderOptions text;         // the text encoder (builtin trains; a CLIP TorchScript is frozen)
};

template <class V>
void describe(V& v, TextMotionOptions& o) {
  v.field("kind", o.kind, config::one_of({"text_motion"}));
  v.field("motion_ae", o.motion_ae);
  v.field("tune_encoder", o.tune_encoder);
  v.field("tune_decoder", o.tune_decoder);
  v.field("tuned_lr", o.tuned_lr, config::in_range(0, 10));
  v.field("d", o.d, config::in_range(2, 8192));
  v.field("adapter_hidden", o.adapter_hidden, config::at_least(0));
  v.field("tau", o.tau, config::greater_than(0));
  v.field("false_negative_threshold", o.false_negative_threshold, config::in_range(0, 1.01));
  v.field("caption_similarity", o.caption_similarity, config::one_of({"words", "encoder"}));
  v.field("recon_weight", o.recon_weight, config::at_least(0));
  v.section("text", o.text);
}

// mdsc (genres of music) and speaker_id (speaker ids of speech).
struct ClusterModelOptions {
  std::string kind = "mdsc";     // mdsc or speaker_id
  std::string motion_ae;         // checkpoint or run directory of the motion AE (its encoder is the dance encoder)
  bool tune_encoder = false;     // train the motion encoder (the paper freezes it)
  double tuned_lr = 0.1;         // learning-rate multiplier of a tuned motion encoder
  int64_t d = 128;               // width of the shared space
  int64_t adapter_hidden = 256;  // hidden width of both adapters (0: one Linear)
  double margin = 1.0;           // clustering: distance to the other centres below which it is pushed away
  double cluster_weight = 1.0;   // weight of the clustering loss
  double ce_weight = 1.0;        // weight of the cross-entropy over classes (logits = -distance to centres)
  double pair_weight = 0.0;      // optional InfoNCE between paired audio and motion (0: off, the paper's loss)
  double tau = 0.1;              // its temperature
  encoders::AudioEncoderOptions audio;  // the music (mdsc) or speech (speaker_id) encoder
};

template <class V>
void describe(V& v, ClusterModelOptions& o) {
  v.field("kind", o.kind, config::one_of({"mdsc", "speaker_id"}));
  v.field("motion_ae", o.motion_ae);
  v.field("tune_encoder", o.tune_encoder);
  v.field("tuned_lr", o.tuned_lr, config::in_range(0, 10));
  v.field("d", o.d, config::in_range(2, 8192));
  v.field("adapter_hidden", o.adapter_hidden, config::at_least(0));
  v.field("margin", o.margin, config::greater_than(0));
  v.field("cluster_weight", o.cluster_weight, config::at_least(0));
  v.field("ce_weight", o.ce_weight, config::at_least(0));
  v.field("pair_weight", o.pair_weight, config::at_least(0));
  v.field("tau", o.tau, config::greater_than(0));
  v.section("audio", o.audio);
}

// ----- the motion VAE (ACTOR, paper [22])

// Learned mu and sigma tokens prepended to the projected frames, transformer encoder with a padding mask;
// the outputs at the two tokens give mu and log sigma^2. Architecture "official" (networks/perception/
// motion_vae/model.py: MotionEncoderV1): the same tokens and input Linear, then the sinusoidal table (1000 rows,
// imported) added to [mu, sigma, frames], post-norm GELU layers with no final norm and no output Linear: mu and
// log sigma^2 are the outputs at the two tokens themselves.
class MotionEncoderImpl : public torch::nn::Module {
 public:
  MotionEncoderImpl(int64_t feature_dim, const MotionAeOptions& o);
  struct Output {
    torch::Tensor mu;      // [B, d]
    torch::Tensor logvar;  // [B, d]
  };
  Output forward(const torch::Tensor& x, const torch::Tensor& mask);  // x [B, T, F] normalised, mask [B, T]

 private:
  torch::nn::Linear input{nullptr}, to_mu{nullptr}, to_logvar{nullptr};
  torch::Tensor tokens;  // [2, d]
  encoders::SequenceEncoder encoder{nullptr};
  torch::Tensor sinusoid;                 // official: [1000, d] buffer
  torch::nn::ModuleList layers{nullptr};  // official: TransformerEncoderLayer (post-norm, GELU)
};
TORCH_MODULE(MotionEncoder);

// Queries are sinusoidal encodings of the frame times; they self-attend (padding masked) and cross-attend to z.
class MotionDecoderImpl : public torch::nn::Module {
 public:
  MotionDecoderImpl(int64_t feature_dim, const MotionAeOptions& o);
  torch::Tensor forward(const torch::Tensor& z, const torch::Tensor& mask);  // z [B, d], mask [B, T] -> [B, T, F]

 private:
  int64_t d_;
  torch::Tensor queries;  // [max_frames, d] buffer
  torch::nn::Linear latent{nullptr}, output{nullptr};
  torch::nn::TransformerDecoder decoder{nullptr};
};
TORCH_MODULE(MotionDecoder);

class MotionVaeImpl : public torch::nn::Module {
 public:
  MotionVaeImpl(int64_t feature_dim, const MotionAeOptions& o);
  // Raw features [.., F] -> normalised with the training statistics (buffers saved in model.pt).
  torch::Tensor normalize(const torch::Tensor& raw) const;
  void set_statistics(const torch::Tensor& mean, const torch::Tensor& stddev);

  struct Output {
    torch::Tensor mu, logvar, z;   // [B, d]
    torch::Tensor reconstruction;  // [B, T, F] normalised
  };
  // Training forward on normalised features: z = mu + eps * sigma in training mode, mu in eval mode.
  Output forward(const torch::Tensor& x, const torch::Tensor& mask);

  const MotionAeOptions& options() const { return options_; }

  MotionEncoder encoder{nullptr};
  MotionDecoder decoder{nullptr};  // none for the official architecture (an encoder only)

 private:
  int64_t feature_dim_;
  MotionAeOptions options_;
  torch::Tensor feature_mean, feature_std;  // [F] buffers
};
TORCH_MODULE(MotionVae);

// ----- alignment / clustering network

// The motion VAE + an adapter from mu to the shared space, a condition encoder + an adapter from its mean state,
// and for the clustering kinds one learned centre per class.
class AlignNetImpl : public torch::nn::Module {
 public:
  AlignNetImpl(MotionVae motion, encoders::ConditionEncoder condition, int64_t d, int64_t adapter_hidden,
               bool layer_norm, int64_t classes, bool decode_back);
  // Motion features (normalised) [B, T, F] + mask -> shared-space embedding [B, d] (not L2-normalised).
  torch::Tensor embed_motion(const torch::Tensor& x, const torch::Tensor& mask);
  // Conditions -> the masked mean of the encoder's states [B, c'] (before the adapter).
  torch::Tensor pooled_condition(const std::vector<const Condition*>& batch, int64_t caption = -1);
  torch::Tensor embed_condition(const std::vector<const Condition*>& batch, int64_t caption = -1) {
    return condition_adapter(pooled_condition(batch, caption));
  }
  // text_motion: the decoder's reconstruction from the aligned motion embedding [B, d] -> [B, T, F].
  torch::Tensor reconstruct(const torch::Tensor& aligned, const torch::Tensor& mask);
  // Frozen parts stay in eval mode.
  void train(bool on = true) override;
  void set_frozen(bool encoder, bool decoder) { frozen_encoder_ = encoder, frozen_decoder_ = decoder; }

  MotionVae motion{nullptr};
  encoders::ConditionEncoder condition;
  encoders::Adapter motion_adapter{nullptr}, condition_adapter{nullptr};
  torch::nn::Linear to_latent{nullptr};  // text_motion: shared space -> the decoder's latent
  torch::Tensor centres;                 // [C, d] (clustering kinds)

 private:
  bool frozen_encoder_ = false, frozen_decoder_ = false;
};
TORCH_MODULE(AlignNet);

// ----- evaluator.json: what a checkpoint directory needs besides model.pt to be rebuilt

constexpr int kEvaluatorFormat = 1;

struct EvaluatorMeta {
  std::string kind;                  // motion_ae | text_motion | mdsc | speaker_id
  int64_t feature_dim = 0;           // raw motion feature width F
  double fps = 30.0;                 // frame rate of the training motion
  MotionAeOptions ae;                // the motion VAE's architecture
  Json model = Json::object();       // the kind's resolved model section (TextMotionOptions / ClusterModelOptions)
  std::vector<std::string> classes;  // genre names / speaker ids, in centre order
};

void write_evaluator_meta(const std::string& dir, const EvaluatorMeta& meta);
// UserError naming `dir` when evaluator.json is missing, unreadable or of a newer format.
EvaluatorMeta read_evaluator_meta(const std::string& dir);

// Options of a kind parsed from a resolved model section (`where` names it in errors).
TextMotionOptions text_motion_options(const Json& model, const std::string& where);
ClusterModelOptions cluster_options(const Json& model, const std::string& where);

// The untrained network of a downstream kind around `motion` and `condition`.
AlignNet make_align_net(const std::string& kind, MotionVae motion, encoders::ConditionEncoder condition,
                        const Json& model, int64_t classes);

// An Evaluator over live modules (shared, not copied): a task validates through exactly what a loaded
// checkpoint will compute. `net` is undefined for motion_ae.
class Evaluator;
std::unique_ptr<Evaluator> make_evaluator(const EvaluatorMeta& meta, MotionVae vae, AlignNet net,
                                          const std::string& where);

// ----- losses (public for the tests)

// Symmetric InfoNCE over paired rows a[i] <-> b[i] ([B, D] each, L2-normalised inside): logits = <a_i, b_j> / tau,
// cross-entropy towards the diagonal in both directions, averaged. `exclude` [B, B] bool (may be undefined):
// true where j is not a negative of i (a false negative); the diagonal is never excluded.
torch::Tensor info_nce(const torch::Tensor& a, const torch::Tensor& b, double tau, const torch::Tensor& exclude = {});

// Caption similarity by words: cosine of the lower-cased word-count vectors, [B, B] double.
torch::Tensor word_similarity(const std::vector<std::string>& captions);

struct ClusterLosses {
  torch::Tensor clustering;     // mean_n [ d(z_n, c_y)^2 + 1/(C-1) sum_{j != y} max(0, margin - d(z_n, c_j))^2 ]
  torch::Tensor cross_entropy;  // cross-entropy of logits = -d(z_n, c_j) towards y_n
  torch::Tensor logits;         // [B, C]
};
ClusterLosses cluster_losses(const torch::Tensor& z, const torch::Tensor& centres, const torch::Tensor& labels,
                             double margin);

// Masked mean squared error of [B, T, F] tensors over the real frames of mask [B, T].
torch::Tensor masked_mse(const torch::Tensor& a, const torch::Tensor& b, const torch::Tensor& mask);

// KL(N(mu, sigma^2) || N(0, 1)) summed over dims, mean over the batch.
torch::Tensor kl_divergence(const torch::Tensor& mu, const torch::Tensor& logvar);

}  // namespace ude2::evaluators
