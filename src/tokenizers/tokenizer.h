// A motion tokenizer: the VQ-VAE of one (part, domain) pair with everything needed to turn clips into token ids
// and back: the part (joints, root, PCA), the normalisation statistics of both representations, the skeleton
// and the frame rate.
//
// Canonical facing (model.canonical_facing, default on; a part with the skeleton's root): every window is turned
// about +y so that its first frame faces +z, translation and root orientation alike, the way HumanML3D-style
// representations are; the anchor keeps the first frame's root position and yaw to turn it back. The paper
// quantises world-frame windows: a codebook then has to spend codes on every heading, and after 600 steps on the
// synthetic world its reconstructions of "walks forward" and "walks backward" clips both drifted -0.23 m along the
// facing where the clips travel +3.7 m and -2.0 m. A tokenizer set holds one per (part, domain) and is saved and loaded as one directory.
//
// On disk a tokenizer is a directory with model.pt (the VQ-VAE), tokenizer.json (part, domain, skeleton, fps,
// model options) and normalizer_local.pt / normalizer_global.pt; every training checkpoint of a tokenizer is
// such a directory. A set is a directory with tokenizers.json ({"format": 1, "entries": [{"part", "domain",
// "dir"}]}) and one tokenizer directory per entry.
#pragma once

#include <map>
#include <memory>
#include <string>
#include <vector>

#include <torch/types.h>

#include "core/config.h"
#include "motion/clip.h"
#include "motion/parts.h"
#include "tokenizers/vqvae.h"

namespace ude2::tokenizers {

// Normalised features of one window (or clip) of a part.
struct PartWindow {
  torch::Tensor local;   // [..., T, C] encoder input: root offsets (two-stage) or the global representation
  torch::Tensor global;  // [..., T, C] target: window-relative root translation (trans - trans[0]) + rotations
  torch::Tensor anchor;  // [..., 4] the first frame's raw root translation and yaw (radians about +y; 0 without
                         // canonical facing); zeros for a part without a root
};

class Tokenizer {
 public:
  Tokenizer(PartSpec part, std::string domain, Skeleton skeleton, double fps, VqVaeOptions options);

  // Raw part features of a clip [T, D]: absolute root translation + rotations (part_features, global mode).
  torch::Tensor raw_input(const MotionClip& clip) const;
  // Fit both normalisers on raw windows (raw_input of the training split's windows) and hand the root
  // statistics to the model.
  void fit_normalizers(const std::vector<torch::Tensor>& raw_windows);
  // Normalised features of raw windows [..., T, D] (a batch or one clip): offsets restart at each window's first
  // frame (off[0] = 0) and the global translation is taken relative to it.
  PartWindow features(const torch::Tensor& raw) const;
  PartWindow features(const MotionClip& clip) const { return features(raw_input(clip)); }
  // Normalised global output [T, C] -> raw part features [T, D] with the root re-anchored at `anchor`: [3] a
  // position (the first frame then faces +z), or [4] a position and a yaw as in PartWindow::anchor.
  torch::Tensor raw_output(const torch::Tensor& output, const torch::Tensor& anchor) const;
  // Write a decoded part into `clip` (which has this skeleton and T frames).
  void apply(MotionClip& clip, const torch::Tensor& output, const torch::Tensor& anchor) const;

  // Token ids [T'] of a clip (any length), and the clip's part decoded back from ids.
  torch::Tensor encode(const MotionClip& clip);
  // Decode ids [T'] into `frames` frames (-1: T' * factor) of normalised output [frames, C].
  torch::Tensor decode(const torch::Tensor& ids, int64_t frames = -1);

  void save(const std::string& dir) const;        // tokenizer.json + normalisers + model.pt
  void save_meta(const std::string& dir) const;   // tokenizer.json + normalisers (the trainer writes model.pt)
  void load_normalizers(const std::string& dir);  // the normalisers of a tokenizer directory
  // The official tokenizers' un-normalised features: mean 0, std 1 in both representations, with the hands' PCA
  // basis [R, K] and mean [R] when given (MANO's, from an SMPL-X model file; without one the hands stay PCA
  // coefficients, PartNormalizer::set).
  void set_identity_normalizers(const torch::Tensor& pca_mean = {}, const torch::Tensor& pca_basis = {});
  // False for PCA coefficients without a basis (an official hand tokenizer imported without an SMPL-X model file).
  bool writes_rotations() const;
  // A tokenizer directory (a set entry or a training checkpoint); UserError naming the file otherwise.
  static std::unique_ptr<Tokenizer> load(const std::string& dir);

  VqVae& model() { return model_; }
  const PartSpec& part() const { return part_; }
  const std::string& domain() const { return domain_; }
  const Skeleton& skeleton() const { return skeleton_; }
  double fps() const { return fps_; }
  int64_t codebook_size() const { return options_.quantizer.codebook_size; }
  int64_t factor() const { return int64_t{1} << options_.down_layers; }
  const VqVaeOptions& options() const { return options_; }
  const PartNormalizer& local_normalizer() const { return local_; }

 private:
  PartSpec part_;
  std::string domain_;
  Skeleton skeleton_;
  double fps_ = 30.0;
  VqVaeOptions options_;
  PartNormalizer local_, global_;
  VqVae model_{nullptr};
  int64_t root_column_ = -1;  // column of the root joint's rotation in the raw features (-1: no canonical facing)

  // Raw windows [..., T, D] -> the root translation relative to the first frame and, with canonical facing,
  // translation and root orientation turned by minus the first frame's yaw; anchor [..., 4] as in PartWindow.
  torch::Tensor canonical(const torch::Tensor& raw, torch::Tensor& anchor) const;
};

// One warning per process that a part whose tokenizer does not write rotations is left at rest, and why.
void warn_left_at_rest(const Tokenizer& tokenizer);

// Token ids of every part of one clip.
using PartTokens = std::map<std::string, torch::Tensor>;

class TokenizerSet {
 public:
  // Add a tokenizer directory (copied into the set on save). UserError on a duplicate (part, domain).
  void add(const std::string& tokenizer_dir);
  void add(std::unique_ptr<Tokenizer> tokenizer, const std::string& source_dir = "");
  // A set directory (tokenizers.json) or a single tokenizer directory.
  static TokenizerSet load(const std::string& dir);
  void save(const std::string& dir) const;

  // The tokenizer of (part, domain); UserError listing the pairs it has otherwise.
  Tokenizer& at(const std::string& part, const std::string& domain);
  std::vector<std::pair<std::string, std::string>> keys() const;

  // Every part of `domain`: ids per part name, and a clip (the first tokenizer's skeleton) decoded from them.
  PartTokens encode(const MotionClip& clip, const std::string& domain);
  // The anchor (first root position and yaw, PartWindow::anchor) a clip's tokens decode back onto: from the
  // domain's tokenizer of the part with the root, else the first root position.
  torch::Tensor anchor(const MotionClip& clip, const std::string& domain) const;
  MotionClip decode(const PartTokens& ids, const std::string& domain, int64_t frames = -1,
                    const torch::Tensor& anchor = {});

 private:
  struct Entry {
    std::unique_ptr<Tokenizer> tokenizer;
    std::string source_dir;
  };
  std::map<std::pair<std::string, std::string>, Entry> entries_;  // (part, domain)
};

// Skeletons in JSON (names, parents, offsets, units, end sites) for tokenizer.json.
Json skeleton_to_json(const Skeleton& s);
Skeleton skeleton_from_json(const Json& j, const std::string& where);

}  // namespace ude2::tokenizers
