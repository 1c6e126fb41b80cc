#include "motion/clip.h"

#include <cmath>

#include "core/error.h"
#include "motion/rotations.h"

namespace ude2 {

namespace {

std::string shape_of(const torch::Tensor& t) { return t.defined() ? c10::str(t.sizes()) : std::string("none"); }

}  // namespace

void MotionClip::validate(const std::string& where) const {
  skeleton.validate();
  const int64_t j = skeleton.num_joints();
  if (!(fps > 0) || !std::isfinite(fps))
    throw UserError(where + ": fps = " + std::to_string(fps) + ", expected a finite number > 0");
  if (!root_translation.defined() || root_translation.dim() != 2 || root_translation.size(1) != 3)
    throw UserError(where + ": root_translation is " + shape_of(root_translation) + ", expected [T, 3]");
  const int64_t t = root_translation.size(0);
  if (!rotations.defined() || rotations.dim() != 3 || rotations.size(0) != t || rotations.size(1) != j ||
      rotations.size(2) != 3)
    throw UserError(where + ": rotations are " + shape_of(rotations) + ", expected [" + std::to_string(t) + ", " +
                    std::to_string(j) + ", 3] (frames, joints of " + quote(skeleton.name) + ", axis-angle)");
  if (joint_offsets.defined() && (joint_offsets.dim() != 3 || joint_offsets.size(0) != t ||
                                  joint_offsets.size(1) != j || joint_offsets.size(2) != 3))
    throw UserError(where + ": joint_offsets are " + shape_of(joint_offsets) + ", expected [" + std::to_string(t) +
                    ", " + std::to_string(j) + ", 3] or none");
  // One reduction per tensor: the clip is whole or it is not.
  if (!torch::isfinite(root_translation).all().item<bool>())
    throw UserError(where + ": root_translation has non-finite values, expected finite numbers");
  if (!torch::isfinite(rotations).all().item<bool>())
    throw UserError(where + ": rotations have non-finite values, expected finite numbers");
  if (joint_offsets.defined() && !torch::isfinite(joint_offsets).all().item<bool>())
    throw UserError(where + ": joint_offsets have non-finite values, expected finite numbers");
}

MotionClip slice(const MotionClip& clip, int64_t begin, int64_t end) {
  const int64_t t = clip.num_frames();
  if (begin < 0 || begin > end || end > t)
    throw UserError("slice [" + std::to_string(begin) + ", " + std::to_string(end) + ") of a clip of " +
                    std::to_string(t) + " frames: expected 0 <= begin <= end <= " + std::to_string(t));
  MotionClip out = clip;
  out.root_translation = clip.root_translation.slice(0, begin, end);
  out.rotations = clip.rotations.slice(0, begin, end);
  if (clip.joint_offsets.defined()) out.joint_offsets = clip.joint_offsets.slice(0, begin, end);
  return out;
}

MotionClip resample(const MotionClip& clip, double fps) {
  if (!(fps > 0) || !std::isfinite(fps))
    throw UserError("resample to " + std::to_string(fps) + " fps: expected a finite fps > 0");
  if (!(clip.fps > 0)) throw UserError("resample: the clip's fps is " + std::to_string(clip.fps) + ", expected > 0");
  MotionClip out = clip;
  out.fps = fps;
  const int64_t t = clip.num_frames();
  if (t == 0) return out;
  const double ratio = clip.fps / fps;  // source frames per output frame
  // The tiny epsilon keeps e.g. (T-1) * 30/120 = 2.9999999 from losing the last frame.
  const auto count = static_cast<int64_t>(std::floor((t - 1) / ratio + 1e-9)) + 1;
  const double n = std::round(ratio);
  if (n >= 1 && std::abs(ratio - n) <= 1e-6 * ratio) {
    const auto step = static_cast<int64_t>(n);
    out.root_translation = clip.root_translation.slice(0, 0, t, step).contiguous();
    out.rotations = clip.rotations.slice(0, 0, t, step).contiguous();
    if (clip.joint_offsets.defined()) out.joint_offsets = clip.joint_offsets.slice(0, 0, t, step).contiguous();
    return out;
  }
  // Source position of output frame k is k * ratio: blend frames i0 = floor and i0 + 1 (clamped).
  auto src = torch::arange(count, torch::kDouble) * ratio;
  auto i0 = src.floor().clamp_max(static_cast<double>(t - 1));
  auto w = (src - i0).to(torch::kFloat32);
  auto i0l = i0.to(torch::kLong);
  auto i1l = (i0l + 1).clamp_max(t - 1);
  auto lerp = [&](const torch::Tensor& x) {
    auto a = x.index_select(0, i0l), b = x.index_select(0, i1l);
    std::vector<int64_t> shape(x.dim(), 1);
    shape[0] = count;
    return a + (b - a) * w.to(x.scalar_type()).view(shape);
  };
  out.root_translation = lerp(clip.root_translation);
  if (clip.joint_offsets.defined()) out.joint_offsets = lerp(clip.joint_offsets);
  auto q = axis_angle_to_quaternion(clip.rotations);  // [T, J, 4]
  auto q0 = q.index_select(0, i0l), q1 = q.index_select(0, i1l);
  auto tw = w.to(q.scalar_type()).view({-1, 1}).expand({count, q.size(1)});
  out.rotations = quaternion_to_axis_angle(quaternion_slerp(q0, q1, tw));
  return out;
}

MotionClip fold_root_motion(const MotionClip& clip, double tolerance) {
  if (!clip.joint_offsets.defined() || clip.num_frames() == 0) return clip;
  const auto children = clip.skeleton.children();
  if (children.empty() || children[0].size() != 1) return clip;
  const int64_t c = children[0][0];
  MotionClip out = clip;
  auto offsets = clip.joint_offsets.clone();
  const auto rest = clip.skeleton.offsets[c].to(offsets.dtype());
  const auto delta = offsets.select(1, c) - rest;  // [T, 3]
  const auto r0 = axis_angle_to_matrix(clip.rotations.select(1, 0));
  out.root_translation = clip.root_translation + matvec3(r0, delta.to(r0.dtype())).to(clip.root_translation.dtype());
  offsets.select(1, c).copy_(rest.expand_as(delta));
  const auto moved = (offsets - clip.skeleton.offsets.to(offsets.dtype()).unsqueeze(0)).abs().max().item<double>();
  out.joint_offsets = moved <= tolerance ? torch::Tensor() : offsets;
  return out;
}

MotionClip mirror(const MotionClip& clip) {
  MotionClip out = clip;
  const auto pairs = mirror_pairs(clip.skeleton);
  auto perm = torch::tensor(pairs, torch::kLong);
  const auto opts = clip.rotations.options();
  // Reflection M = diag(-1, 1, 1): positions p -> M p; rotations R -> M R M, i.e. axis-angle (x, y, z) ->
  // (x, -y, -z) (an axial vector flips the components parallel to the mirror plane).
  auto rot_sign = torch::tensor({1.0, -1.0, -1.0}, opts);
  auto pos_sign = torch::tensor({-1.0, 1.0, 1.0}, clip.root_translation.options());
  out.rotations = clip.rotations.index_select(1, perm.to(clip.rotations.device())) * rot_sign;
  out.root_translation = clip.root_translation * pos_sign;
  if (clip.joint_offsets.defined())
    out.joint_offsets = clip.joint_offsets.index_select(1, perm.to(clip.joint_offsets.device())) *
                        pos_sign.to(clip.joint_offsets.options());
  return out;
}

MotionClip retarget(const MotionClip& clip, const Skeleton& target) {
  const Skeleton& from = clip.skeleton;
  if (from.joints != target.joints || from.parents != target.parents)
    throw UserError("retarget: skeleton " + quote(from.name) + " (" + std::to_string(from.num_joints()) +
                    " joints) and " + quote(target.name) + " (" + std::to_string(target.num_joints()) +
                    " joints) differ in their joints or hierarchy; expected the same hierarchy");
  const double hs = standing_height(from), ht = standing_height(target);
  const double ratio = hs > 0 && ht > 0 ? ht / hs : 1.0;
  MotionClip out = clip;
  out.skeleton = target;
  out.root_translation = clip.root_translation * ratio;
  if (clip.joint_offsets.defined()) {
    const auto rest_from = from.offsets.to(clip.joint_offsets.dtype()).unsqueeze(0);
    const auto rest_to = target.offsets.to(clip.joint_offsets.dtype()).unsqueeze(0);
    out.joint_offsets = rest_to + (clip.joint_offsets - rest_from) * ratio;
  }
  return out;
}

}  // namespace ude2
