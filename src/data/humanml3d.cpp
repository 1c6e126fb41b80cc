#include "data/humanml3d.h"

#include <torch/torch.h>

#include "core/error.h"

namespace ude2 {

torch::Tensor quaternion_rotate(const torch::Tensor& q, const torch::Tensor& v) {
  const auto w = q.narrow(-1, 0, 1);
  const auto u = q.narrow(-1, 1, 3);
  const auto uv = torch::cross(u, v, -1);
  const auto uuv = torch::cross(u, uv, -1);
  return v + 2.0 * (w * uv + uuv);
}

torch::Tensor humanml3d_recover_joints(const torch::Tensor& vectors, int64_t joints) {
  const int64_t needed = 4 + (joints - 1) * 3;
  if (vectors.dim() != 2 || vectors.size(1) < needed)
    throw UserError("HumanML3D vectors of shape " + c10::str(vectors.sizes()) +
                    ": expected [T, >= " + std::to_string(needed) + "] for " + std::to_string(joints) + " joints");
  const auto data = vectors.to(torch::kFloat);
  const int64_t t = data.size(0);
  // Root heading: the angle before frame i is the sum of the velocities of frames < i.
  const auto rot_vel = data.select(1, 0);
  auto angle = torch::zeros({t});
  if (t > 1) angle.slice(0, 1) = rot_vel.slice(0, 0, -1);
  angle = torch::cumsum(angle, 0);
  auto quat = torch::zeros({t, 4});
  quat.select(1, 0) = torch::cos(angle);
  quat.select(1, 2) = torch::sin(angle);
  auto quat_inv = quat.clone();
  quat_inv.slice(1, 1) *= -1;
  // Root position: xz velocities (expressed in the heading frame) rotated to world and integrated.
  auto root = torch::zeros({t, 3});
  if (t > 1) {
    root.slice(0, 1).select(1, 0) = data.slice(0, 0, -1).select(1, 1);
    root.slice(0, 1).select(1, 2) = data.slice(0, 0, -1).select(1, 2);
  }
  root = torch::cumsum(quaternion_rotate(quat_inv, root), 0);
  root.select(1, 1) = data.select(1, 3);
  // Root-relative joints (heading-aligned) back to world.
  auto local = data.slice(1, 4, needed).reshape({t, joints - 1, 3});
  auto world = quaternion_rotate(quat_inv.unsqueeze(1).expand({t, joints - 1, 4}), local);
  world.select(2, 0) += root.select(1, 0).unsqueeze(1);
  world.select(2, 2) += root.select(1, 2).unsqueeze(1);
  return torch::cat({root.unsqueeze(1), world}, 1);
}

}  // namespace ude2
