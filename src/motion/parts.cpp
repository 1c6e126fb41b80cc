#include "motion/parts.h"

#include <algorithm>

#include <torch/torch.h>

#include "core/checkpoint.h"
#include "core/error.h"
#include "core/fs.h"

namespace ude2 {

namespace {
std::vector<int64_t> joint_indices(const Skeleton& s, const PartSpec& spec) {
  std::vector<int64_t> idx;
  for (const auto& j : spec.joints) {
    if (j.empty()) {  // a placeholder channel (PartSpec::joints)
      idx.push_back(-1);
      continue;
    }
    const int64_t i = s.index_of(j);
    if (i < 0)
      throw UserError("part " + quote(spec.name) + ": joint " + quote(j) + " is not in skeleton " + quote(s.name));
    idx.push_back(i);
  }
  return idx;
}

std::vector<std::string> names_of(const Skeleton& s, int64_t begin, int64_t end) {
  return std::vector<std::string>(s.joints.begin() + begin, s.joints.begin() + end);
}

// Small positive floor on std: constant dimensions (a never-moving joint) would divide by zero.
constexpr double kMinStd = 1e-4;
}  // namespace

std::vector<PartSpec> default_parts(const Skeleton& skeleton) {
  // By joint names, in any order, so a BVH file with SMPL-X or SMPL joints (the synthetic world's speech, written
  // depth-first) gets the same parts as the preset; the parts name the preset's joints.
  static const Skeleton smplx = smplx55(), smpl = smpl24();
  auto same_joints = [&](const Skeleton& preset) {
    if (skeleton.name == preset.name) return true;
    std::vector<std::string> a = skeleton.joints, b = preset.joints;
    std::sort(a.begin(), a.end());
    std::sort(b.begin(), b.end());
    return a == b;
  };
  if (same_joints(smplx)) {
    return {PartSpec{"torso", names_of(smplx, 0, 22), true, 0},
            PartSpec{"left_hand", names_of(smplx, 25, 40), false, 12},
            PartSpec{"right_hand", names_of(smplx, 40, 55), false, 12}};
  }
  if (same_joints(smpl)) return {PartSpec{"torso", names_of(smpl, 0, 24), true, 0}};
  // A mocap skeleton with named wrists (BEAT: LHand / RHand; Mixamo-style: LeftHand / RightHand): the finger joints
  // below each wrist are that hand's part, finger tips (joints whose children are only End Sites) left out as in
  // the field's BEAT subset ("beat_141": M1-M3, R-R3, P-P3, I-I3, T1-T3); the wrist stays in the torso, as in SMPL-X.
  const auto kids = skeleton.children();
  auto channels = [&](int64_t j) { return !skeleton.is_end_site(j); };
  auto tip = [&](int64_t j) {
    for (const int64_t c : kids[static_cast<size_t>(j)])
      if (channels(c)) return false;
    return true;
  };
  std::vector<int> hand(static_cast<size_t>(skeleton.num_joints()), 0);  // 0 torso, 1 left, 2 right, -1 tip
  bool hands = false;
  for (const auto& [left, right] : {std::pair<const char*, const char*>{"LHand", "RHand"}, {"LeftHand", "RightHand"}}) {
    const int64_t l = skeleton.index_of(left), r = skeleton.index_of(right);
    if (l < 0 || r < 0 || kids[static_cast<size_t>(l)].empty() || kids[static_cast<size_t>(r)].empty()) continue;
    for (int64_t j = 0; j < skeleton.num_joints(); ++j) {
      const int64_t p = skeleton.parents[static_cast<size_t>(j)];
      if (p >= 0 && (p == l || p == r || hand[static_cast<size_t>(p)] != 0))  // parents come first
        hand[static_cast<size_t>(j)] = hand[static_cast<size_t>(p)] != 0 ? std::abs(hand[static_cast<size_t>(p)])
                                                                         : (p == l ? 1 : 2);
    }
    for (int64_t j = 0; j < skeleton.num_joints(); ++j)
      if (hand[static_cast<size_t>(j)] != 0 && (!channels(j) || tip(j))) hand[static_cast<size_t>(j)] = -1;
    hands = true;
    break;
  }
  PartSpec torso{"torso", {}, true, 0}, left_hand{"left_hand", {}, false, 12}, right_hand{"right_hand", {}, false, 12};
  for (int64_t j = 0; j < skeleton.num_joints(); ++j) {
    if (!channels(j)) continue;
    const auto& name = skeleton.joints[static_cast<size_t>(j)];
    switch (hand[static_cast<size_t>(j)]) {
      case 0: torso.joints.push_back(name); break;
      case 1: left_hand.joints.push_back(name); break;
      case 2: right_hand.joints.push_back(name); break;
      default: break;
    }
  }
  // Fewer than five finger joints a hand (CMU's LeftFingerBase + two tips) is no hand to tokenise: one torso part.
  if (!hands || left_hand.joints.size() < 5 || right_hand.joints.size() < 5) {
    torso.joints.clear();
    for (int64_t j = 0; j < skeleton.num_joints(); ++j)
      if (channels(j)) torso.joints.push_back(skeleton.joints[static_cast<size_t>(j)]);
    return {torso};
  }
  return {torso, left_hand, right_hand};
}

int64_t part_feature_dim(const PartSpec& spec) {
  return (spec.root ? 3 : 0) + 3 * static_cast<int64_t>(spec.joints.size());
}

torch::Tensor translation_to_offsets(const torch::Tensor& translation) {
  auto off = torch::zeros_like(translation);
  if (translation.size(0) > 1) off.slice(0, 1) = translation.slice(0, 1) - translation.slice(0, 0, -1);
  return off;
}

torch::Tensor offsets_to_translation(const torch::Tensor& offsets, const torch::Tensor& anchor) {
  return torch::cumsum(offsets, 0) + anchor.reshape({1, 3}).to(offsets.dtype());
}

namespace {
// The part's joints that the skeleton has (placeholders left out): their positions in the part and in the skeleton.
std::pair<torch::Tensor, torch::Tensor> present_joints(const Skeleton& s, const PartSpec& spec) {
  std::vector<int64_t> in_part, in_skeleton;
  const auto idx = joint_indices(s, spec);
  for (size_t k = 0; k < idx.size(); ++k)
    if (idx[k] >= 0) {
      in_part.push_back(static_cast<int64_t>(k));
      in_skeleton.push_back(idx[k]);
    }
  return {torch::tensor(in_part, torch::kLong), torch::tensor(in_skeleton, torch::kLong)};
}
}  // namespace

torch::Tensor part_features(const MotionClip& clip, const PartSpec& spec, RootMode mode) {
  const auto [in_part, idx] = present_joints(clip.skeleton, spec);
  const int64_t t = clip.num_frames(), joints = static_cast<int64_t>(spec.joints.size());
  auto rot = torch::zeros({t, joints, 3}, torch::kFloat);
  rot.index_copy_(1, in_part, clip.rotations.index_select(1, idx).to(torch::kFloat));
  rot = rot.reshape({t, -1});
  if (!spec.root) return rot;
  const auto trans = clip.root_translation.to(torch::kFloat);
  return torch::cat({mode == RootMode::offsets ? translation_to_offsets(trans) : trans, rot}, 1);
}

void apply_part_features(MotionClip& clip, const PartSpec& spec, const torch::Tensor& features, RootMode mode,
                         const torch::Tensor& anchor) {
  const int64_t t = clip.num_frames();
  if (features.dim() != 2 || features.size(0) != t || features.size(1) != part_feature_dim(spec))
    throw UserError("part " + quote(spec.name) + ": features of shape " + c10::str(features.sizes()) + ", expected [" +
                    std::to_string(t) + ", " + std::to_string(part_feature_dim(spec)) + "]");
  const auto [in_part, idx] = present_joints(clip.skeleton, spec);
  auto f = features.to(clip.rotations.dtype());
  int64_t col = 0;
  if (spec.root) {
    auto root = f.slice(1, 0, 3);
    clip.root_translation = mode == RootMode::offsets ? offsets_to_translation(root, anchor) : root.clone();
    col = 3;
  }
  clip.rotations = clip.rotations.clone();
  clip.rotations.index_copy_(1, idx, f.slice(1, col).reshape({t, -1, 3}).index_select(1, in_part));
}

void PartNormalizer::fit(const std::vector<torch::Tensor>& features) {
  if (features.empty()) throw UserError("part " + quote(spec_.name) + ": no training frames to fit the normaliser on");
  auto all = torch::cat(features, 0).to(torch::kDouble);
  const int64_t root_cols = spec_.root ? 3 : 0;
  if (spec_.pca_components > 0) {
    auto rot = all.slice(1, root_cols);
    const int64_t r = rot.size(1);
    if (spec_.pca_components > r)
      throw UserError("part " + quote(spec_.name) + ": pca_components = " + std::to_string(spec_.pca_components) +
                      " exceeds the " + std::to_string(r) + " rotation values");
    pca_mean_ = rot.mean(0);
    auto centred = rot - pca_mean_;
    // Right singular vectors of the centred data are the principal axes.
    auto svd = torch::linalg::svd(centred, /*full_matrices=*/false, c10::nullopt);
    auto s = std::get<1>(svd);
    auto vh = std::get<2>(svd);
    pca_basis_ = vh.slice(0, 0, spec_.pca_components).t().contiguous();  // [R, K]
    const auto var = s.pow(2);
    explained_ = (var.slice(0, 0, spec_.pca_components).sum() / var.sum().clamp_min(1e-30)).item<double>();
    all = torch::cat({all.slice(1, 0, root_cols), centred.matmul(pca_basis_)}, 1);
  }
  mean_ = all.mean(0);
  std_ = all.std(0).clamp_min(kMinStd);
  mean_ = mean_.to(torch::kFloat);
  std_ = std_.to(torch::kFloat);
  if (pca_mean_.defined()) {
    pca_mean_ = pca_mean_.to(torch::kFloat);
    pca_basis_ = pca_basis_.to(torch::kFloat);
  }
}

void PartNormalizer::set(torch::Tensor mean, torch::Tensor stddev, torch::Tensor pca_mean, torch::Tensor pca_basis) {
  const int64_t r = part_feature_dim(spec_) - (spec_.root ? 3 : 0);
  if (mean.numel() != dim() || stddev.numel() != dim())
    throw UserError("part " + quote(spec_.name) + ": statistics of " + std::to_string(mean.numel()) + " and " +
                    std::to_string(stddev.numel()) + " values, expected " + std::to_string(dim()));
  if (pca_basis.defined() && (spec_.pca_components == 0 || pca_basis.dim() != 2 || pca_basis.size(0) != r ||
                              pca_basis.size(1) != spec_.pca_components || pca_mean.numel() != r))
    throw UserError("part " + quote(spec_.name) + ": a PCA basis of shape " + c10::str(pca_basis.sizes()) +
                    ", expected [" + std::to_string(r) + ", " + std::to_string(spec_.pca_components) +
                    "] with a mean of " + std::to_string(r));
  mean_ = mean.reshape({-1}).to(torch::kFloat).clone();
  std_ = stddev.reshape({-1}).to(torch::kFloat).clone();
  pca_mean_ = pca_basis.defined() ? pca_mean.reshape({-1}).to(torch::kFloat).clone() : torch::Tensor();
  pca_basis_ = pca_basis.defined() ? pca_basis.to(torch::kFloat).contiguous() : torch::Tensor();
  explained_ = 1.0;
}

void PartNormalizer::require_basis() const {
  if (spec_.pca_components > 0 && !pca_basis_.defined())
    throw UserError(
        "part " + quote(spec_.name) + ": its features are " + std::to_string(spec_.pca_components) +
        " PCA coefficients without a basis (an official hand tokenizer imported without an SMPL-X model "
        "file: MANO's hands_components turn them into rotations: ude2-data import-official --smplx-model SMPLX_NEUTRAL.npz)");
}

int64_t PartNormalizer::dim() const {
  return spec_.pca_components > 0 ? (spec_.root ? 3 : 0) + spec_.pca_components : part_feature_dim(spec_);
}

torch::Tensor PartNormalizer::normalize(const torch::Tensor& raw) const {
  if (!fitted()) throw std::logic_error("PartNormalizer::normalize before fit/load");
  require_basis();
  auto x = raw.to(torch::kFloat);
  if (pca_basis_.defined()) {
    const int64_t root_cols = spec_.root ? 3 : 0;
    x = torch::cat({x.narrow(-1, 0, root_cols),
                    (x.narrow(-1, root_cols, x.size(-1) - root_cols) - pca_mean_).matmul(pca_basis_)},
                   -1);
  }
  return (x - mean_) / std_;
}

torch::Tensor PartNormalizer::denormalize(const torch::Tensor& normalized) const {
  if (!fitted()) throw std::logic_error("PartNormalizer::denormalize before fit/load");
  require_basis();
  auto x = normalized.to(torch::kFloat) * std_ + mean_;
  if (pca_basis_.defined()) {
    const int64_t root_cols = spec_.root ? 3 : 0;
    x = torch::cat({x.narrow(-1, 0, root_cols),
                    x.narrow(-1, root_cols, x.size(-1) - root_cols).matmul(pca_basis_.t()) + pca_mean_},
                   -1);
  }
  return x;
}

void PartNormalizer::save(const std::string& path) const {
  torch::serialize::OutputArchive ar;
  ar.write("mean", mean_);
  ar.write("std", std_);
  ar.write("root_mode", torch::tensor(mode_ == RootMode::offsets ? 0 : 1));
  ar.write("explained", torch::tensor(explained_, torch::kDouble));
  if (pca_basis_.defined()) {
    ar.write("pca_mean", pca_mean_);
    ar.write("pca_basis", pca_basis_);
  }
  save_archive(ar, path);
}

void PartNormalizer::load(const std::string& path) {
  if (!fs::exists(path))
    throw UserError(path + ": no such file (expected the normalisation stats of part " + quote(spec_.name) + ")");
  torch::serialize::InputArchive ar;
  try {
    ar.load_from(path);
    ar.read("mean", mean_);
    ar.read("std", std_);
    torch::Tensor mode, explained;
    ar.read("root_mode", mode);
    ar.read("explained", explained);
    mode_ = mode.item<int64_t>() == 0 ? RootMode::offsets : RootMode::global;
    explained_ = explained.item<double>();
    // A PCA part without a basis (PartNormalizer::set) saved none.
    if (spec_.pca_components > 0 && ar.try_read("pca_basis", pca_basis_)) ar.read("pca_mean", pca_mean_);
  } catch (const c10::Error& e) {
    throw UserError(path + ": cannot read normalisation stats: " + e.what_without_backtrace());
  }
  if (mean_.size(0) != dim())
    throw UserError(path + ": stats have " + std::to_string(mean_.size(0)) + " dimensions, part " + quote(spec_.name) +
                    " expects " + std::to_string(dim()));
}

}  // namespace ude2
