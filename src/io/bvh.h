// BVH (Biovision hierarchy) motion files: a raw reader/writer and conversion to/from MotionClip.
//
// Conventions (what the conversion decides; see bvh.cpp for the why):
// - Rotation channels are intrinsic Euler angles in degrees in the listed order: "Zrotation Xrotation
//   Yrotation" means R = Rz * Rx * Ry acting on column vectors (euler_to_matrix with order "ZXY").
// - Position channels replace the OFFSET component they name for that frame, on the root as on every other joint:
//   assimp, Blender (whose exporter writes the rest position as the root's OFFSET and the absolute position as its
//   channels) and the motion-learning readers take the root's channels as its position. The clip's
//   root_translation is the root's position (OFFSET where it has no position channel), and forward_kinematics does
//   not add the root offset again. The writer writes the skeleton's root offset and root_translation as the
//   channels.
// - Below the root, BVH exporters write OFFSET into the position channels of a still bone. When every non-root
//   position channel equals its OFFSET within options.offset_tolerance, the clip keeps only the rest offsets;
//   otherwise MotionClip::joint_offsets holds [T, J, 3] local offsets for every joint.
// - Accepted as the clients accept them: LF, CRLF or CR line ends, tabs and spaces in any mix, no final newline,
//   "Frames:2" and "Frame Time:0.033" as well as the spaced forms, "ROOT Hips {" (the brace on the name's line),
//   a name after "End Site", channels in any order, 0 to 6 channels per joint (absent rotation axes read 0),
//   frame lines past Frames: (ignored with a warning). Still refused, each with "PATH:LINE: what, expected ...":
//   a frame split over several lines, lower-case keywords or channel names.
// - End Sites become leaf joints named "<parent>_end" with zero rotation, flagged in Skeleton::end_sites so the
//   writer writes them back as End Site (BvhReadOptions::keep_end_sites = false drops them).
// - Units: metres_per_unit is guessed from the body size unless given: the largest extent along any axis of
//   the joint positions other than the root (per frame, max over up to 16 evenly spaced frames, or the rest pose
//   without frames) is taken as the height, and the unit among metre, centimetre, millimetre, inch and the CMU
//   unit (1/0.45 inch = 0.056444 m) that makes it nearest 1.7 m on a log scale wins.
// - fps = 1 / Frame Time, rounded to the nearest integer when within 1e-4 relative (0.0333333 s -> 30 fps).
#pragma once

#include <array>
#include <cstdint>
#include <cstdio>
#include <string>
#include <vector>

#include "motion/clip.h"

namespace ude2::io {

enum class BvhChannel : uint8_t { x_position, y_position, z_position, x_rotation, y_rotation, z_rotation };

// "Xposition", "Zrotation", ...
const char* channel_name(BvhChannel c);

struct BvhJoint {
  std::string name;                  // as in the file; End Sites get "<parent>_end"
  int64_t parent = -1;               // index into BvhData::joints, -1 for the root
  std::array<double, 3> offset{};    // OFFSET, file units
  std::vector<BvhChannel> channels;  // CHANNELS in file order (empty for End Sites)
  bool end_site = false;             // an "End Site" block
};

struct BvhData {
  std::vector<BvhJoint> joints;  // in file order: parents before children
  double frame_time = 1.0 / 30;  // seconds per frame
  int64_t num_frames = 0;
  std::vector<double> frames;  // [num_frames, num_channels()] row-major, as written (degrees, file units)

  int64_t num_channels() const;
  // Column of joint j's first channel in a frame row.
  std::vector<int64_t> channel_starts() const;
};

// Parse BVH text; `path` names the source in errors ("PATH:LINE: what, expected ...").
BvhData parse_bvh(const std::string& text, const std::string& path);
BvhData read_bvh_data(const std::string& path);
// BVH text of `data` (tab-indented, values with `precision` decimals): the hierarchy through "MOTION\n", the
// "Frames: N" line, the "Frame Time:" line and the frame lines; the pieces on their own for a stream.
std::string format_bvh(const BvhData& data, int precision = 6);
std::string format_bvh_hierarchy(const BvhData& data, int precision = 6);
std::string format_bvh_frame_time(const BvhData& data);
std::string format_bvh_frames(const BvhData& data, int precision = 6);
// Write atomically (temporary name + rename).
void write_bvh_data(const std::string& path, const BvhData& data, int precision = 6);

// Rotation order of a joint's rotation channels ("ZXY"); missing axes are appended ("ZX" + "Y"), "" when the
// joint has no rotation channel.
std::string rotation_order(const BvhJoint& joint);

struct BvhReadOptions {
  double metres_per_unit = 0.0;    // scale of the file's units; 0: guess from the body size (see above)
  bool keep_end_sites = true;      // keep End Sites as flagged leaf joints
  double offset_tolerance = 1e-4;  // non-root position channels within this * height of OFFSET are constant
};

// Convert parsed data to a clip (skeleton named `name`, offsets and translation in file units).
MotionClip bvh_to_clip(const BvhData& data, const std::string& name, const BvhReadOptions& options = {});
// read_bvh_data + bvh_to_clip, skeleton named after the file's stem.
MotionClip read_bvh(const std::string& path, const BvhReadOptions& options = {});

struct BvhWriteOptions {
  std::string rotation_order = "ZXY";  // Euler order of every joint's rotation channels
  int precision = 6;                   // decimals of every value
};

// Root: 3 position + 3 rotation channels; other joints 3 rotation channels, or 6 (positions first) where
// clip.joint_offsets differ from the rest offset; End Site joints (skeleton.end_sites) become End Site blocks.
// Leaf joints that are not End Sites are written without an End Site block.
BvhData clip_to_bvh(const MotionClip& clip, const BvhWriteOptions& options = {});
// clip_to_bvh for a clip its caller has validated (MotionClip::validate; io::write_motion validates once, at
// its entry, naming the file).
BvhData validated_clip_to_bvh(const MotionClip& clip, const BvhWriteOptions& options = {});
void write_bvh(const std::string& path, const MotionClip& clip, const BvhWriteOptions& options = {});

// A BVH written as its frames come, chunk after chunk of one skeleton (ude2-generate --stream). To a file: the
// frame lines go to PATH.frames-<pid> as each chunk arrives and close() writes PATH in one rename with its exact
// "Frames:" line, the bytes write_bvh gives for the chunks joined; destroyed without close(), it leaves no PATH (an
// existing one as it was) and removes the side file. To "-": the hierarchy without a "Frames:" line (a stream has
// no count), then each chunk's frame lines on stdout, flushed.
class BvhStreamWriter {
 public:
  explicit BvhStreamWriter(std::string path, BvhWriteOptions options = {});
  ~BvhStreamWriter();
  BvhStreamWriter(const BvhStreamWriter&) = delete;
  BvhStreamWriter& operator=(const BvhStreamWriter&) = delete;
  void write(const MotionClip& chunk);
  void close();
  int64_t frames() const { return frames_; }

 private:
  void put(const std::string& s);
  std::string path_;
  BvhWriteOptions options_;
  std::string aside_, hierarchy_, frame_time_;
  std::FILE* file_ = nullptr;
  bool started_ = false;
  int64_t frames_ = 0;
};

// The unit guess described above, from a body size (largest extent, file units).
double guess_metres_per_unit(double height_in_units);

}  // namespace ude2::io
