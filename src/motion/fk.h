// Forward kinematics: local joint rotations + root translation -> global joint positions and rotations.
#pragma once

#include <torch/types.h>

#include "motion/skeleton.h"

namespace ude2 {

struct FkResult {
  torch::Tensor positions;  // [..., J, 3] global joint positions, in skeleton units
  torch::Tensor rotations;  // [..., J, 3, 3] global joint rotations (local-to-world)
};

// Batched over any leading dims ([T], [B, T], ...). local_rotmats [..., J, 3, 3]; root_translation [..., 3]
// is the root joint's position (the skeleton's root offset is NOT added: readers fold it into the
// translation, see io/bvh.h). joint_offsets, when defined, [..., J, 3] replaces skeleton.offsets frame by frame
// (BVH position channels on non-root joints). Joint j's position is parent position + parent global rotation
// * offset_j; its global rotation is parent global rotation * local rotation. On CPU float32/float64 inputs that
// autograd does not track (plain_rotations in motion/rotations.h) it runs as loops over frames and joints, split
// over LibTorch's threads; otherwise as tensor ops vectorised over all joints of one tree depth (a few ops per
// level, no loop over frames). The two agree to float rounding.
FkResult forward_kinematics(const Skeleton& skeleton, const torch::Tensor& local_rotmats,
                            const torch::Tensor& root_translation, const torch::Tensor& joint_offsets = {});

}  // namespace ude2
