// What ude2-data info / convert / stats print: file summaries, BVH <-> npz conversion, dataset statistics.
#pragma once

#include <string>

#include "core/config.h"
#include "motion/clip.h"

namespace ude2 {

// One or more lines describing a file, chosen by its content (BVH, npy, npz, pickle, audio, TextGrid).
std::string describe_file(const std::string& path);

// Motion npz written by ude2: trans [T,3], poses [T,3J] axis-angle, fps, parents [J], offsets [J,3],
// metres_per_unit, joint_names (UTF-8 bytes, '\n'-separated), joint_offsets [T,J,3] when the joints'
// offsets move per frame (BVH position channels), end_sites [J] flags, and optionally joints [T,J,3].
void write_motion_npz(const std::string& path, const MotionClip& clip, bool with_joints);
// Read a motion npz: ude2's own layout, or AMASS-like (poses/trans/mocap_framerate) with `skeleton_preset`.
MotionClip read_motion_npz(const std::string& path, const std::string& skeleton_preset = "");
// Read any motion file by content (.bvh, motion .npz, AIST++ .pkl).
MotionClip read_motion(const std::string& path, const std::string& skeleton_preset = "");

// Convert `in` to `out` (format from out's extension); returns a one-line summary.
std::string convert_motion(const std::string& in, const std::string& out, bool with_joints,
                           const std::string& skeleton_preset, double fps);

// Markdown: per dataset and split, clip counts, total and mean duration, and label balance.
std::string dataset_stats(const config::Document& doc);

}  // namespace ude2
