// The field's HumanML3D evaluator: the text-motion matching model of Guo et al. (2022, "Generating Diverse and
// Natural 3D Human Motions from Text"), whose released checkpoint (t2m/text_mot_match/model/finest.tar) T2M,
// T2M-GPT, MoMask and others score with. Read from its code (networks/modules.py, networks/evaluator_wrapper.py,
// utils/word_vectorizer.py of EricGuo5513/text-to-motion), written here:
//   movement encoder: the 263-D vector without its 4 foot contacts, normalised by the evaluator's mean and std,
//     through Conv1d(k 4, s 2, p 1) -> LeakyReLU 0.2 twice (hidden 512, latent 512) and a Linear;
//   motion encoder: Linear(latent, 1024), a bidirectional GRU (1024) from a learned initial state over the
//     movements of the length // 4 first positions, the two directions' last states -> Linear(2048, 1024) ->
//     LayerNorm -> LeakyReLU 0.2 -> Linear(1024, 512);
//   text encoder: each token "word/POS" as its GloVe vector (300) plus Linear(15, 300) of a one-hot of its part of
//     speech (a word of the five VIP lists takes that list's tag; a word outside the vocabulary is "unk" with OTHER),
//     "sos/OTHER" and "eos/OTHER" around at most 20 tokens, then Linear(300, 512), a bidirectional GRU (512) from a
//     learned initial state and the same head to 512.
// Evaluated in eval mode (the dropouts off). Both embeddings live in one 512-D space: R-precision and MM-Dist
// compare them, FID and diversity use the motion embeddings.
#pragma once

#include <cstdint>
#include <map>
#include <string>
#include <vector>

#include <torch/nn/module.h>
#include <torch/nn/modules/container/sequential.h>
#include <torch/nn/modules/conv.h>
#include <torch/nn/modules/linear.h>
#include <torch/nn/modules/normalization.h>
#include <torch/nn/modules/rnn.h>
#include <torch/nn/pimpl.h>
#include <torch/types.h>

#include "core/config.h"
#include "data/dataset.h"
#include "motion/clip.h"

namespace ude2::evaluators {

struct T2mMatchingSizes {
  int64_t dim_pose = 263;           // HumanML3D vector (the movement encoder reads dim_pose - 4)
  int64_t movement_hidden = 512;    // dim_movement_enc_hidden
  int64_t movement_latent = 512;    // dim_movement_latent
  int64_t word = 300;               // GloVe width
  int64_t pos = 15;                 // parts of speech (POS_enumerator)
  int64_t text_hidden = 512;        // dim_text_hidden
  int64_t motion_hidden = 1024;     // dim_motion_hidden
  int64_t embedding = 512;          // dim_coemb_hidden
  int64_t unit_length = 4;          // frames per movement step
  int64_t max_text_len = 20;        // tokens kept between sos and eos
  int64_t max_motion_length = 196;  // frames (the protocol's crop)
};

template <class V>
void describe(V& v, T2mMatchingSizes& o) {
  const auto width = config::in_range(1, 1 << 16);
  v.field("dim_pose", o.dim_pose, width);
  v.field("movement_hidden", o.movement_hidden, width);
  v.field("movement_latent", o.movement_latent, width);
  v.field("word", o.word, width);
  v.field("pos", o.pos, width);
  v.field("text_hidden", o.text_hidden, width);
  v.field("motion_hidden", o.motion_hidden, width);
  v.field("embedding", o.embedding, width);
  v.field("unit_length", o.unit_length, width);
  v.field("max_text_len", o.max_text_len, width);
  v.field("max_motion_length", o.max_motion_length, width);
}

// The 15 tags in the evaluator's order (VERB .. OTHER), and the tag a token gets: its VIP list's for a word of one,
// else its own (OTHER for one not in the list).
const std::vector<std::string>& t2m_pos_tags();
std::string t2m_pos_of(const std::string& word, const std::string& pos);

// The released GloVe subset (our_vab_data.npy [N, 300], our_vab_words.pkl, our_vab_idx.pkl): word -> vector.
class GloveVectors {
 public:
  // `dir` holds the three files (prefix our_vab). UserError naming the file and what disagrees: a missing file,
  // a vocabulary and an index of other lengths, an index past the vectors, no "unk".
  static GloveVectors load(const std::string& dir, const std::string& prefix = "our_vab");
  // The word's vector, "unk"'s for a word outside the vocabulary.
  torch::Tensor vector(const std::string& word) const;
  bool contains(const std::string& word) const { return index_.count(word) > 0; }
  int64_t size() const { return static_cast<int64_t>(index_.size()); }
  int64_t width() const { return vectors_.size(1); }

 private:
  torch::Tensor vectors_;  // [N, width] float32
  std::map<std::string, int64_t> index_;
};

// One caption's evaluator inputs: word vectors [L, 300] and POS one-hots [L, 15] of "sos/OTHER", its tokens
// ("word/POS", cut to max_text_len), "eos/OTHER", padded with "unk/OTHER" to max_text_len + 2; `length` the
// tokens before the padding. UserError naming the token when it has no "/POS".
struct T2mTextInput {
  torch::Tensor words, pos;
  int64_t length = 0;
};
T2mTextInput t2m_text_input(const std::vector<std::string>& tokens, const GloveVectors& glove,
                            const T2mMatchingSizes& sizes = {});

class T2mMatchingImpl : public torch::nn::Module {
 public:
  explicit T2mMatchingImpl(const T2mMatchingSizes& sizes = {});
  // Motion embeddings [B, 512] of raw HumanML3D vectors [B, T, 263] (zero-padded) with lengths [B] (frames; each
  // a multiple of unit_length: the protocol crops them), normalised here by mean/std and zero past each length.
  torch::Tensor embed_motion(const torch::Tensor& vectors, const torch::Tensor& lengths);
  // Text embeddings [B, 512] of word vectors [B, L, 300], POS one-hots [B, L, 15] and lengths [B].
  torch::Tensor embed_text(const torch::Tensor& words, const torch::Tensor& pos, const torch::Tensor& lengths);
  const T2mMatchingSizes& sizes() const { return sizes_; }

  // Mean and std [dim_pose] of the evaluator's normalisation (the checkpoints' meta/mean.npy, std.npy).
  void set_statistics(const torch::Tensor& mean, const torch::Tensor& stddev);

 private:
  // One GRU encoder (text or motion): its modules, registered under the released checkpoint's names.
  struct Encoder {
    torch::nn::Linear pos_emb{nullptr}, input_emb{nullptr};
    torch::nn::GRU gru{nullptr};
    torch::nn::Sequential output_net{nullptr};  // Linear, LayerNorm, LeakyReLU, Linear: output_net.0, .1, .3
    torch::Tensor hidden;                       // [2, 1, H] learned initial state
  };
  Encoder make_encoder(const std::string& name, int64_t input, int64_t hidden, bool with_pos);
  torch::Tensor encode(Encoder& e, const torch::Tensor& inputs, const torch::Tensor& lengths);
  T2mMatchingSizes sizes_;
  torch::nn::Sequential movement_main_{nullptr};  // movement_encoder.main.0 / .3: the two convolutions
  torch::nn::Linear movement_out_{nullptr};       // movement_encoder.out_net
  Encoder motion_, text_;
  torch::Tensor mean_, std_;  // [dim_pose] buffers
};
TORCH_MODULE(T2mMatching);

// ----- the evaluator as ude2-eval uses it: an evaluator directory

// `ude2-data import-t2m-evaluator`: the released files of the evaluator, copied into `out` (written under a
// temporary name, renamed when complete): model.pt (the three encoders and the statistics), glove/ (the three
// GloVe files), target.npy (HumanML3D's target skeleton offsets, from frame 0 of a new_joints file) and
// evaluator.json (its kind, sizes, and the source files with their SHA-256).
struct T2mImportOptions {
  std::string checkpoint;  // t2m/text_mot_match/model/finest.tar
  std::string glove;       // the folder of our_vab_data.npy, our_vab_words.pkl, our_vab_idx.pkl
  std::string mean, std;   // the evaluator's statistics (t2m/Comp_v6_KLD01/meta/mean.npy, std.npy)
  std::string target;      // a HumanML3D new_joints file (HumanML3D uses 000021.npy)
  std::string out;
};
// The one-line summary; UserError (exit 2) naming the file for anything missing or malformed.
std::string import_t2m_evaluator(const T2mImportOptions& o);

// A loaded evaluator directory: motion and caption embeddings in its 512-D space (eval mode, no grad).
class T2mEvaluator {
 public:
  static T2mEvaluator load(const std::string& dir);  // UserError naming the file otherwise
  // Clips -> their HumanML3D vectors (humanml3d_clip_features with the directory's target), each cut to at
  // most max_motion_length frames and to a multiple of unit_length (the first frames: the protocol's crop
  // without its random variation), -> [N, 512]. UserError for a clip of fewer than unit_length + 1 frames.
  torch::Tensor embed_clips(const std::vector<MotionClip>& clips);
  // The first caption's "word/POS" tokens of each condition -> [N, 512]. UserError naming the caption when it
  // has no tokens (HumanML3D's texts carry them; other captions cannot be scored by this evaluator).
  torch::Tensor embed_captions(const std::vector<const Condition*>& conditions);
  // "t2m text-motion matching (Guo et al. 2022), DIR, finest.tar sha256 ..." for the tables.
  std::string describe() const;

 private:
  T2mMatching model_{nullptr};
  GloveVectors glove_;
  torch::Tensor target_;
  std::string dir_, files_;
};

// The released checkpoint (finest.tar: the state dicts movement_encoder, text_encoder, motion_encoder; its other
// entries, epoch and the optimizers, are not weights) as a T2mMatching, in eval mode, its sizes read from the
// tensors' shapes. Read by the restricted unpickler. UserError naming the file and the key for a missing, extra
// or mis-shaped tensor; `left_out` gets the entries that are not weights.
T2mMatching load_t2m_matching(const std::string& path, std::vector<std::string>* left_out = nullptr);

}  // namespace ude2::evaluators
