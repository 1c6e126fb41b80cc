// Evaluator motion features: one HumanML3D-like vector per frame, computed from forward kinematics, so every
// motion source (ground truth, tokenizer reconstructions, generated clips) is embedded the same way by the
// evaluator models (evaluators/evaluators.h).
//
// Joints: the skeleton's default parts (motion/parts.h default_parts): the torso part's joints, and with
// `hands` also the left_hand and right_hand parts' joints, in that order (K joints). The heading joint h is the
// first selected joint with at least two children (the pelvis of SMPL / SMPL-X, the hips of a BVH skeleton whose
// root is a virtual joint above the hips). Its facing is its global rotation applied to +z, projected on the
// floor (y up): yaw[t] = atan2(f_x, f_z). All positions are in metres (skeleton.metres_per_unit).
//
// Layout of a frame t (F = 6 K + 1 values), velocities as forward differences times fps (the last frame repeats
// the one before; a single frame has zero velocities), every vector turned into the heading frame of t (rotated
// by -yaw[t] about y, so that +z is the facing direction):
//   [0]                 root yaw velocity (rad/s): wrap(yaw[t+1] - yaw[t]) * fps
//   [1, 2]              root planar velocity (m/s): x and z of R(-yaw[t]) (p_h[t+1] - p_h[t]) * fps
//   [3]                 root height (m): y of p_h[t]
//   [4, 4 + 3(K-1))     joint positions relative to the heading joint, R(-yaw[t]) (p_j[t] - p_h[t]), for the K
//                       selected joints except h, in selection order
//   [4 + 3(K-1), F)     joint velocities (m/s), R(-yaw[t]) (p_j[t+1] - p_j[t]) * fps, all K joints
#pragma once

#include <string>
#include <vector>

#include <torch/types.h>

#include "motion/clip.h"

namespace ude2::evaluators {

struct MotionFeatureJoints {
  std::vector<int64_t> joints;  // selected joint indices (K)
  int64_t heading = 0;          // position of the heading joint within `joints`
};

// The joints of `skeleton` the features read; UserError naming the skeleton when `hands` is asked of a
// skeleton without hand parts, or when no joint has two children.
MotionFeatureJoints motion_feature_joints(const Skeleton& skeleton, bool hands);

// F for a skeleton (6 K + 1).
int64_t motion_feature_dim(const Skeleton& skeleton, bool hands);

// [T, F] float32 features of a clip (layout above). UserError for an empty clip.
torch::Tensor motion_features(const MotionClip& clip, bool hands);

// The official UDE-2 body vector [T, 75] (the released motion prior's input, the official data's "body"): the
// root translation, then the axis-angles of SMPL's 24 joints (pelvis .. right_hand), un-normalised, as the
// clip's skeleton holds them. A skeleton without SMPL's two hand joints (SMPL-X) reads those as the identity, as
// the official speech data (and ude2's import of its tokenizer) does. UserError naming the skeleton and the
// joint when one of the other 22 is missing.
torch::Tensor official_body_features(const MotionClip& clip);

}  // namespace ude2::evaluators
