// Motion files by content: the one npz layout ude2 writes for motion (read back by every program that reads
// motion), AMASS-like npz, BVH and AIST++ pickles; and the sniffing of a file's format from its first bytes.
#pragma once

#include <string>

#include "motion/clip.h"

namespace ude2::io {

// A file's format from its first bytes (a BVH's HIERARCHY, the npy magic, a zip header, pickle protocol 2+,
// a Praat TextGrid in UTF-8 or UTF-16), whatever its extension.
enum class FileKind { bvh, npy, npz, pickle, textgrid, other };
FileKind sniff(const std::string& path);

// Motion npz written by ude2: trans [T,3], poses [T,3J] axis-angle, fps, parents [J], offsets [J,3],
// metres_per_unit, joint_names (UTF-8 bytes, '\n'-separated), joint_offsets [T,J,3] when the joints'
// offsets move per frame (BVH position channels), end_sites [J] flags, and optionally joints [T,J,3].
void write_motion_npz(const std::string& path, const MotionClip& clip, bool with_joints);
// Read a motion npz: ude2's own layout, or AMASS-like (poses/trans/mocap_framerate) with `skeleton_preset`.
MotionClip read_motion_npz(const std::string& path, const std::string& skeleton_preset = "");
// Read any motion file by content (.bvh, motion .npz, AIST++ .pkl).
MotionClip read_motion(const std::string& path, const std::string& skeleton_preset = "");

}  // namespace ude2::io
