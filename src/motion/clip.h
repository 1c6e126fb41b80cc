// MotionClip: the one in-memory motion every loader produces and every model consumes.
#pragma once

#include <string>

#include <torch/types.h>

#include "motion/skeleton.h"

namespace ude2 {

struct MotionClip {
  Skeleton skeleton;
  double fps = 30.0;               // frames per second
  torch::Tensor root_translation;  // [T, 3] float32, root (joint 0) position, in skeleton units
  torch::Tensor rotations;         // [T, J, 3] float32, local joint rotations, axis-angle (radians)
  torch::Tensor joint_offsets;     // [T, J, 3] float32 per-frame local offsets (BVH position channels on
                                   // non-root joints); undefined when skeleton.offsets hold for every frame

  int64_t num_frames() const { return root_translation.defined() ? root_translation.size(0) : 0; }
  double duration() const { return fps > 0 ? num_frames() / fps : 0.0; }
  // Throws UserError (naming `where`) when shapes disagree with the skeleton or values are not finite.
  void validate(const std::string& where) const;
};

// Frames [begin, end) of a clip; UserError unless 0 <= begin <= end <= T.
MotionClip slice(const MotionClip& clip, int64_t begin, int64_t end);

// Resample to `fps`: slerp between neighbouring frames for rotations, linear for translation.
// Exact integer down-sampling ratios (120 -> 30) pick every n-th frame. Output frames:
// floor((T - 1) * fps / clip.fps) + 1, frame k at source time k / fps.
MotionClip resample(const MotionClip& clip, double fps);

// Left/right mirror through the x = 0 plane (the skeleton's lateral axis is x), swapping paired joints
// (mirror_pairs): axis-angle (x, y, z) -> (x, -y, -z), translation and per-frame offsets x -> -x. The skeleton
// is kept as it is, so the result is an exact reflection only for a left/right symmetric rest skeleton
// (SMPL's offsets are nearly, not exactly, symmetric). mirror(mirror(c)) == c.
MotionClip mirror(const MotionClip& clip);

// Moves the per-frame translation of the root's only child into the root translation, exactly: some BVH files
// (Bandai-Namco) keep a static root on the floor while the hips carry the walk in their position channels, which
// would hide the trajectory from every model that reads root_translation. root_translation += R_root(t) *
// (offset_child(t) - rest_child); the child's offsets become its rest offset; joint_offsets is dropped when no
// other joint moves by more than `tolerance` (file units). Every joint but the (virtual) root keeps its position.
MotionClip fold_root_motion(const MotionClip& clip, double tolerance = 1e-4);

// The clip performed by another body of the same joint hierarchy: the local rotations are kept, the rest offsets
// become `target`'s, and the root translation (and any per-frame offsets' deviation from rest) is scaled by the
// ratio of the bodies' standing heights, h(target) / h(clip.skeleton), where h is how far the lowest joint of the
// rest pose lies below the root, in each skeleton's own units (so strides and the root height follow the legs,
// and the feet stay on the floor). A ratio of 1 where either height is not positive. UserError naming both
// skeletons when their joint names or parents differ.
MotionClip retarget(const MotionClip& clip, const Skeleton& target);

// Global joint positions [T, J, 3] in skeleton units (forward kinematics of the clip).
torch::Tensor joint_positions(const MotionClip& clip);

}  // namespace ude2
