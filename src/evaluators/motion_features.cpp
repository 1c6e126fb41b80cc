#include "evaluators/motion_features.h"

#include <cmath>

#include <torch/torch.h>

#include "core/error.h"
#include "motion/fk.h"
#include "motion/parts.h"
#include "motion/rotations.h"

namespace ude2::evaluators {

MotionFeatureJoints motion_feature_joints(const Skeleton& skeleton, bool hands) {
  const auto parts = default_parts(skeleton);
  MotionFeatureJoints out;
  bool left = false, right = false;
  for (const auto& p : parts) {
    const bool is_hand = p.name == "left_hand" || p.name == "right_hand";
    if (p.name != "torso" && !(hands && is_hand)) continue;
    left = left || p.name == "left_hand";
    right = right || p.name == "right_hand";
    for (const auto& j : p.joints) out.joints.push_back(skeleton.require(j));
  }
  if (hands && !(left && right))
    throw UserError("motion features with hands: skeleton " + quote(skeleton.name) +
                    " has no left_hand/right_hand parts (set hands to false for it)");
  if (out.joints.empty()) throw UserError("motion features: skeleton " + quote(skeleton.name) + " has no torso joints");
  const auto children = skeleton.children();
  for (size_t k = 0; k < out.joints.size(); ++k) {
    int64_t real = 0;
    for (int64_t c : children[static_cast<size_t>(out.joints[k])])
      if (!skeleton.is_end_site(c)) ++real;
    if (real >= 2) {
      out.heading = static_cast<int64_t>(k);
      return out;
    }
  }
  throw UserError("motion features: skeleton " + quote(skeleton.name) +
                  " has no joint with two children (no heading joint)");
}

int64_t motion_feature_dim(const Skeleton& skeleton, bool hands) {
  return 6 * static_cast<int64_t>(motion_feature_joints(skeleton, hands).joints.size()) + 1;
}

namespace {
// Forward difference times fps along dim 0, the last row repeating the one before (zeros for one frame).
torch::Tensor velocity(const torch::Tensor& x, double fps) {
  const int64_t t = x.size(0);
  if (t < 2) return torch::zeros_like(x);
  auto d = (x.slice(0, 1) - x.slice(0, 0, t - 1)) * fps;
  return torch::cat({d, d.slice(0, t - 2, t - 1)}, 0);
}

// Rotate [T, ..., 3] vectors by -yaw[t] about y (into the heading frame of frame t).
torch::Tensor to_heading(const torch::Tensor& v, const torch::Tensor& yaw) {
  auto shape = std::vector<int64_t>{yaw.size(0)};
  for (int64_t d = 1; d < v.dim() - 1; ++d) shape.push_back(1);
  const auto c = torch::cos(yaw).reshape(shape), s = torch::sin(yaw).reshape(shape);
  const auto x = v.select(-1, 0), y = v.select(-1, 1), z = v.select(-1, 2);
  return torch::stack({c * x - s * z, y, s * x + c * z}, -1);
}
}  // namespace

torch::Tensor motion_features(const MotionClip& clip, bool hands) {
  const int64_t t = clip.num_frames();
  if (t == 0 || !clip.rotations.defined()) throw UserError("motion features: the clip has no frames");
  const auto sel = motion_feature_joints(clip.skeleton, hands);
  torch::NoGradGuard no_grad;
  const auto rot = axis_angle_to_matrix(clip.rotations.to(torch::kDouble));
  const auto offsets = clip.joint_offsets.defined() ? clip.joint_offsets.to(torch::kDouble) : torch::Tensor();
  const auto fk = forward_kinematics(clip.skeleton, rot, clip.root_translation.to(torch::kDouble), offsets);
  const auto idx = torch::tensor(sel.joints, torch::kLong);
  const auto pos = fk.positions.index_select(1, idx) * clip.skeleton.metres_per_unit;  // [T, K, 3]
  const int64_t h = sel.heading;
  const auto head_rot = fk.rotations.select(1, sel.joints[static_cast<size_t>(h)]);                       // [T, 3, 3]
  const auto yaw = torch::atan2(head_rot.select(1, 0).select(1, 2), head_rot.select(1, 2).select(1, 2));  // [T]
  const double fps = clip.fps;
  const auto root = pos.select(1, h);  // [T, 3]

  auto dyaw = torch::zeros({t}, torch::kDouble);
  if (t > 1) {
    auto d = yaw.slice(0, 1) - yaw.slice(0, 0, t - 1);
    d = torch::remainder(d + M_PI, 2 * M_PI) - M_PI;  // wrap into [-pi, pi)
    dyaw = torch::cat({d, d.slice(0, t - 2, t - 1)}) * fps;
  }
  const auto root_vel = to_heading(velocity(root, fps), yaw);  // [T, 3]
  std::vector<int64_t> others;
  for (int64_t k = 0; k < static_cast<int64_t>(sel.joints.size()); ++k)
    if (k != h) others.push_back(k);
  const auto rel = to_heading(pos.index_select(1, torch::tensor(others, torch::kLong)) - root.unsqueeze(1), yaw);
  const auto vel = to_heading(velocity(pos, fps), yaw);
  auto out = torch::cat({dyaw.unsqueeze(1), root_vel.select(1, 0).unsqueeze(1), root_vel.select(1, 2).unsqueeze(1),
                         root.select(1, 1).unsqueeze(1), rel.reshape({t, -1}), vel.reshape({t, -1})},
                        1);
  return out.to(torch::kFloat).contiguous();
}

torch::Tensor official_body_features(const MotionClip& clip) {
  static const PartSpec smpl_torso = default_parts(smpl24()).at(0);
  PartSpec spec = smpl_torso;
  for (size_t i = 0; i < spec.joints.size(); ++i) {
    if (clip.skeleton.index_of(spec.joints[i]) >= 0) continue;
    if (i < 22)
      throw UserError("official motion prior: skeleton " + quote(clip.skeleton.name) + " has no joint " +
                      quote(spec.joints[i]) + " (the official body vector is SMPL's 24 joints)");
    spec.joints[i] = "";  // SMPL's hand joints on SMPL-X: the identity
  }
  return part_features(clip, spec, RootMode::global).to(torch::kFloat);
}

}  // namespace ude2::evaluators
