// HumanML3D: the 263-D motion vector and joint recovery from it (REFERENCE.md section 2).
#pragma once

#include <torch/types.h>

namespace ude2 {

// Joint positions [T, J, 3] from HumanML3D vectors [T, 4 + (J-1)*3 + ...]: integrate the root's y-rotation
// velocity and xz velocity, take the root height, and rotate the root-relative joint positions into place.
torch::Tensor humanml3d_recover_joints(const torch::Tensor& vectors, int64_t joints = 22);

// Rotate vectors v [..., 3] by unit quaternions q [..., 4] (w, x, y, z).
torch::Tensor quaternion_rotate(const torch::Tensor& q, const torch::Tensor& v);

}  // namespace ude2
