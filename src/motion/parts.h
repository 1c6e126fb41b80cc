// Body parts and their per-frame features (paper section 3.1).
//   torso: root translation as offsets (Eq. 1: off[0] = 0, off[t] = trans[t] - trans[t-1]) or absolute
//          (the single-stage baseline), then the axis-angle rotations of the torso joints;
//   hands: the axis-angle rotations of the 15 finger joints, optionally reduced by a PCA fitted on the
//          training data (our stand-in for MANO's licensed PCA basis; 12 components by default).
// Features are normalised per dimension with mean/std fitted on the training split; the fitted
// normaliser (PCA included) is saved with the model that uses it.
#pragma once

#include <string>
#include <vector>

#include <torch/types.h>

#include "core/config.h"
#include "motion/clip.h"

namespace ude2 {

struct PartSpec {
  std::string name;                 // torso, left_hand, right_hand, ...
  std::vector<std::string> joints;  // joints whose local rotations the part carries; "" is a placeholder channel,
                                    // read as the identity and written nowhere (the official speech torso's two
                                    // SMPL hand joints, which SMPL-X does not have)
  bool root = false;                // carries the root translation (the torso does)
  int64_t pca_components = 0;       // > 0: rotations reduced to this many PCA components
};

template <class V>
void describe(V& v, PartSpec& o) {
  v.field("name", o.name);
  v.field("joints", o.joints);
  v.field("root", o.root);
  v.field("pca_components", o.pca_components, config::in_range(0, 1024));
}

enum class RootMode { offsets, global };

// torso / left_hand / right_hand for smplx55 (hands: 15 finger joints each, 12 PCA components) and
// smpl24 (torso only: SMPL has no fingers), recognised by name or by their joint names (a BVH file with SMPL-X
// joints counts). A mocap skeleton with named wrists (BEAT's LHand / RHand, or LeftHand / RightHand) gets the
// finger joints below each wrist as its hands (12 PCA components; finger tips, whose children are only End
// Sites, left out; at least five joints a hand) and the other joints as its torso. Any other skeleton (a BVH
// file's) is one torso part of all its joints that carry channels (End Sites left out).
std::vector<PartSpec> default_parts(const Skeleton& skeleton);

// Raw features [T, D]: [root 3 when spec.root] + 3 per joint. UserError when a joint is missing.
torch::Tensor part_features(const MotionClip& clip, const PartSpec& spec, RootMode mode);
int64_t part_feature_dim(const PartSpec& spec);

// Write raw features back into `clip` (which must have the part's joints and T frames): the part's joint
// rotations and, for a root part, the translation (offsets are summed from `anchor` [3]).
void apply_part_features(MotionClip& clip, const PartSpec& spec, const torch::Tensor& features, RootMode mode,
                         const torch::Tensor& anchor);

// Root translation [T,3] -> offsets (Eq. 1) and back.
torch::Tensor translation_to_offsets(const torch::Tensor& translation);
torch::Tensor offsets_to_translation(const torch::Tensor& offsets, const torch::Tensor& anchor);

// Per-part PCA (rotation block only) + per-dimension standardisation.
class PartNormalizer {
 public:
  PartNormalizer() = default;
  PartNormalizer(PartSpec spec, RootMode mode) : spec_(std::move(spec)), mode_(mode) {}

  // Fit on raw feature matrices of the training split (rows = frames).
  void fit(const std::vector<torch::Tensor>& features);
  // Given statistics instead of fitted ones ([dim()] each; pca_mean [R] and pca_basis [R, K] with PCA), e.g. the
  // identity of the official tokenizers' un-normalised features and MANO's hand PCA. A PCA part given no basis
  // works on its PCA coefficients only: normalize / denormalize then refuse rotations in one line.
  void set(torch::Tensor mean, torch::Tensor stddev, torch::Tensor pca_mean = {}, torch::Tensor pca_basis = {});
  bool has_pca_basis() const { return pca_basis_.defined(); }
  bool fitted() const { return mean_.defined(); }
  // Raw [.., D] -> normalised [.., dim()] and back (exact without PCA; the PCA projection with it).
  torch::Tensor normalize(const torch::Tensor& raw) const;
  torch::Tensor denormalize(const torch::Tensor& normalized) const;
  int64_t dim() const;
  // Fraction of the rotation variance the PCA keeps (1 without PCA).
  double explained_variance() const { return explained_; }
  // Per-dimension statistics of the normalised space ([dim()]: root dims first for a root part).
  const torch::Tensor& mean() const { return mean_; }
  const torch::Tensor& stddev() const { return std_; }

  void save(const std::string& path) const;
  void load(const std::string& path);
  RootMode mode() const { return mode_; }

 private:
  void require_basis() const;

  PartSpec spec_;
  RootMode mode_ = RootMode::offsets;
  torch::Tensor pca_mean_, pca_basis_;  // [R], [R, K] over the rotation block
  torch::Tensor mean_, std_;            // [dim()]
  double explained_ = 1.0;
};

}  // namespace ude2
