#include "motion/fk.h"

#include <ATen/Dispatch.h>

#include <algorithm>

#include "core/error.h"
#include "core/parallel.h"
#include "motion/clip.h"
#include "motion/rotations.h"

namespace ude2 {

namespace {

torch::Tensor index_tensor(const std::vector<int64_t>& v) { return torch::tensor(v, torch::kLong); }

// Frames per parallel task (a frame of 25 joints takes well under a microsecond): a clip of a few hundred frames
// stays on one thread.
constexpr int64_t kFrameGrain = 1024;

// The loop form of the level-by-level tensor code below, frame by frame in joint order (parents first), with the
// same products (rot3::matmul and rot3::matvec follow matmul3 and matvec3). rotmats [F, J, 3, 3], root [F, 3],
// offsets [F, J, 3] (offsets_per_frame) or [J, 3], all contiguous and of the same dtype.
FkResult plain_forward_kinematics(const std::vector<int64_t>& parents, const torch::Tensor& rotmats,
                                  const torch::Tensor& root, const torch::Tensor& offsets, bool offsets_per_frame,
                                  const std::vector<int64_t>& rot_sizes, const std::vector<int64_t>& pos_sizes) {
  const int64_t n = static_cast<int64_t>(parents.size());
  const int64_t frames = root.size(0);
  auto global_rot = torch::empty(rot_sizes, rotmats.options());
  auto global_pos = torch::empty(pos_sizes, rotmats.options());
  AT_DISPATCH_FLOATING_TYPES(rotmats.scalar_type(), "forward_kinematics", [&] {
    const scalar_t* local = rotmats.data_ptr<scalar_t>();
    const scalar_t* trans = root.data_ptr<scalar_t>();
    const scalar_t* off = offsets.data_ptr<scalar_t>();
    scalar_t* grot = global_rot.data_ptr<scalar_t>();
    scalar_t* gpos = global_pos.data_ptr<scalar_t>();
    parallel::chunks(frames, kFrameGrain, [&](int64_t begin, int64_t end) {
      for (int64_t f = begin; f < end; ++f) {
        const scalar_t* lr = local + f * n * 9;
        const scalar_t* of = off + (offsets_per_frame ? f * n * 3 : 0);
        scalar_t* gr = grot + f * n * 9;
        scalar_t* gp = gpos + f * n * 3;
        std::copy(lr, lr + 9, gr);
        std::copy(trans + f * 3, trans + f * 3 + 3, gp);
        for (int64_t j = 1; j < n; ++j) {
          const int64_t p = parents[j];
          rot3::matmul(gr + p * 9, lr + j * 9, gr + j * 9);
          scalar_t moved[3];
          rot3::matvec(gr + p * 9, of + j * 3, moved);
          for (int a = 0; a < 3; ++a) gp[j * 3 + a] = gp[p * 3 + a] + moved[a];
        }
      }
    });
  });
  return {global_pos, global_rot};
}

}  // namespace

FkResult forward_kinematics(const Skeleton& skeleton, const torch::Tensor& local_rotmats,
                            const torch::Tensor& root_translation, const torch::Tensor& joint_offsets) {
  const int64_t n = skeleton.num_joints();
  TORCH_CHECK(local_rotmats.dim() >= 3 && local_rotmats.size(-3) == n && local_rotmats.size(-2) == 3 &&
                  local_rotmats.size(-1) == 3,
              "forward_kinematics: local_rotmats must be [..., ", n, ", 3, 3], got ", local_rotmats.sizes());
  TORCH_CHECK(root_translation.size(-1) == 3, "forward_kinematics: root_translation must be [..., 3], got ",
              root_translation.sizes());
  const auto dtype = local_rotmats.scalar_type();
  const int64_t joint_dim = local_rotmats.dim() - 3;  // index of J in [..., J, 3, 3]
  auto lead = local_rotmats.sizes().slice(0, joint_dim).vec();

  // Local offsets broadcast to [..., J, 3].
  torch::Tensor offsets;
  if (joint_offsets.defined()) {
    TORCH_CHECK(joint_offsets.size(-2) == n && joint_offsets.size(-1) == 3,
                "forward_kinematics: joint_offsets must be [..., ", n, ", 3], got ", joint_offsets.sizes());
    offsets = joint_offsets.to(dtype);
  } else {
    offsets = skeleton.offsets.to(local_rotmats.device(), dtype);
  }
  auto pos_sizes = lead;
  pos_sizes.push_back(n);
  pos_sizes.push_back(3);
  offsets = offsets.expand(pos_sizes);

  auto rot_sizes = lead;
  rot_sizes.push_back(n);
  rot_sizes.push_back(3);
  rot_sizes.push_back(3);
  auto trans_sizes = lead;
  trans_sizes.push_back(3);

  if (plain_rotations(local_rotmats) && plain_rotations(root_translation) &&
      (!joint_offsets.defined() || plain_rotations(joint_offsets))) {
    TORCH_CHECK(static_cast<int64_t>(skeleton.parents.size()) == n, "forward_kinematics: ", skeleton.parents.size(),
                " parents for ", n, " joints");
    for (int64_t j = 1; j < n; ++j)
      TORCH_CHECK(skeleton.parents[j] >= 0 && skeleton.parents[j] < j, "forward_kinematics: joint ", j, " has parent ",
                  skeleton.parents[j], ", expected a joint before it");
    const int64_t frames = c10::multiply_integers(lead);
    const auto rot = local_rotmats.contiguous().view({frames, n, 3, 3});
    const auto root = root_translation.to(dtype).expand(trans_sizes).contiguous().view({frames, 3});
    const bool per_frame = joint_offsets.defined();
    const auto off = per_frame ? offsets.contiguous().view({frames, n, 3})
                               : skeleton.offsets.to(torch::kCPU, dtype).contiguous();
    return plain_forward_kinematics(skeleton.parents, rot, root, off, per_frame, rot_sizes, pos_sizes);
  }

  // Joints grouped by depth; parents come before children, so one pass assigns depths.
  std::vector<int64_t> depth(n, 0);
  int64_t max_depth = 0;
  for (int64_t j = 1; j < n; ++j) {
    depth[j] = depth[skeleton.parents[j]] + 1;
    max_depth = std::max(max_depth, depth[j]);
  }
  std::vector<std::vector<int64_t>> level_joints(max_depth + 1), level_parents(max_depth + 1);
  for (int64_t j = 1; j < n; ++j) {
    level_joints[depth[j]].push_back(j);
    level_parents[depth[j]].push_back(skeleton.parents[j]);
  }

  auto global_rot = torch::empty(rot_sizes, local_rotmats.options());
  auto global_pos = torch::empty(pos_sizes, local_rotmats.options());
  global_rot.select(joint_dim, 0).copy_(local_rotmats.select(joint_dim, 0));
  global_pos.select(joint_dim, 0).copy_(root_translation.to(dtype).expand(trans_sizes));
  for (int64_t d = 1; d <= max_depth; ++d) {
    const auto& js = level_joints[d];
    if (js.empty()) continue;
    auto idx = index_tensor(js).to(local_rotmats.device());
    auto pidx = index_tensor(level_parents[d]).to(local_rotmats.device());
    auto parent_rot = global_rot.index_select(joint_dim, pidx);  // [..., k, 3, 3]
    auto parent_pos = global_pos.index_select(joint_dim, pidx);  // [..., k, 3]
    auto local = local_rotmats.index_select(joint_dim, idx);     // [..., k, 3, 3]
    auto off = offsets.index_select(joint_dim, idx);             // [..., k, 3]
    global_rot.index_copy_(joint_dim, idx, matmul3(parent_rot, local));
    global_pos.index_copy_(joint_dim, idx, parent_pos + matvec3(parent_rot, off));
  }
  return {global_pos, global_rot};
}

torch::Tensor joint_positions(const MotionClip& clip) {
  auto rotmats = axis_angle_to_matrix(clip.rotations);
  return forward_kinematics(clip.skeleton, rotmats, clip.root_translation, clip.joint_offsets).positions;
}

}  // namespace ude2
