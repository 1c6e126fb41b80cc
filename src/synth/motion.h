// Procedural SMPL-X motion for the synthetic world (text -> motion): parametric body primitives built from
// joint-angle curves on the smplx55 skeleton (body and fingers), modifiers with visible effects, per-clip random
// variation, root motion integrated from the stance foot (no skating) and floor contact after FK.
// Conventions of the smplx55 preset: y up, the body faces +z, its left side is +x; heading (yaw) > 0 turns the
// body to its left, i.e. counterclockwise seen from above. Everything is drawn from a seeded std::mt19937_64.
#pragma once

#include <array>
#include <cstdint>
#include <random>
#include <string>
#include <vector>

#include <torch/types.h>

#include "motion/clip.h"

namespace ude2::synth {

constexpr double kMotionFps = 30.0;  // every synthetic motion is 30 fps
constexpr int kSmplxJoints = 55;

// ---------------------------------------------------------------- rotations in plain C++ (no torch in loops)

struct Quat {
  double w = 1, x = 0, y = 0, z = 0;
};
Quat quat_mul(const Quat& a, const Quat& b);
Quat quat_axis(double ax, double ay, double az, double angle);  // unit axis * angle
Quat quat_from_rotvec(double rx, double ry, double rz);
std::array<double, 3> quat_to_rotvec(const Quat& q);
std::array<double, 3> quat_rotate(const Quat& q, const std::array<double, 3>& v);
Quat quat_slerp(const Quat& a, const Quat& b, double t);

using JointQuats = std::array<Quat, kSmplxJoints>;  // local rotation per joint; [0] = pelvis without heading

// ---------------------------------------------------------------- pose parameters

enum class HandShape { relaxed, open, fist, point };

// Joint angles (radians) of one frame. Arrays are [left, right]; every sided angle is given for the left side
// and mirrored for the right, so the same value means the same movement on either side.
struct Pose {
  double pelvis_pitch = 0, pelvis_roll = 0, pelvis_yaw = 0;  // whole body, relative to the heading
  double spine_bend = 0, spine_side = 0, spine_twist = 0;    // forward bend, lean to the left, twist to the left
  double neck_pitch = 0, head_pitch = 0, head_yaw = 0, head_roll = 0;  // pitch > 0 looks down
  double hip_flex[2] = {0, 0};                                         // thigh forward
  double hip_abd[2] = {0, 0};                                          // thigh out to the side
  double knee[2] = {0, 0};                                             // knee bend
  double ankle[2] = {0, 0};                                            // toes up
  double collar_up[2] = {0, 0};                                        // shoulder shrug
  double arm_down[2] = {1.3, 1.3};  // upper arm lowered from the T-pose (about 75 degrees: arms at the sides)
  double arm_fwd[2] = {0, 0};       // upper arm swung forward
  double elbow[2] = {0, 0};         // forearm bent forward
  double elbow_up[2] = {0, 0};      // forearm bent upward in the arm's plane (waving)
  double wrist_flex[2] = {0, 0};    // hand bent towards the palm
  double wrist_side[2] = {0, 0};    // hand bent sideways
  double curl[2][5] = {{0.3, 0.3, 0.3, 0.3, 0.2}, {0.3, 0.3, 0.3, 0.3, 0.2}};  // index middle pinky ring thumb
  double spread[2] = {0.05, 0.05};                                             // fingers spread apart
};
constexpr int kPoseDims = static_cast<int>(sizeof(Pose) / sizeof(double));

// Componentwise a + w (b - a).
Pose lerp(const Pose& a, const Pose& b, double w);
// Set side's (0 left, 1 right) finger curl/spread to a shape, blended with weight w.
void set_hand(Pose& p, int side, HandShape shape, double w = 1.0);
// Local joint rotations of the smplx55 skeleton for a pose.
JointQuats pose_to_joints(const Pose& p);

// ---------------------------------------------------------------- tracks: per-frame poses and root drive

struct Track {
  std::vector<JointQuats> joints;  // per frame
  std::vector<double> loco;        // 0..1: share of the horizontal root motion taken from the stance foot
  std::vector<double> vx, vz;      // explicit body-frame velocity (m/s): x to the body's left, z forward
  std::vector<double> yaw_rate;    // rad/s, > 0 turns left (counterclockwise from above)
  std::vector<double> lift;        // metres above floor contact (airborne frames)
  int64_t size() const { return static_cast<int64_t>(joints.size()); }
  void push(const Pose& p, double loco = 0, double vx = 0, double vz = 0, double yaw_rate = 0, double lift = 0);
};

// Append b to a, cross-fading the last `blend` frames of a with the first of b (slerp with a smooth-step
// weight); the result has a.size() + b.size() - blend frames.
void append_blended(Track& a, const Track& b, int64_t blend);

// Per-frame poses from keyframes (time in seconds, pose): eased (cosine) interpolation, so every joint's speed
// is zero at each key and peaks between keys. Holds the first/last pose outside the keys.
std::vector<Pose> interpolate_keys(const std::vector<std::pair<double, Pose>>& keys, int64_t frames, double fps);

// A smplx55 skeleton with per-clip body proportions (overall size 0.92-1.08, limbs +-4%).
Skeleton varied_skeleton(std::mt19937_64& rng);

// Integrate the root and build the clip: heading starts at `heading0` (radians, 0 faces +z); horizontal motion
// keeps the stance foot (the lower foot) in place where loco = 1; the root height puts the lowest joint on the
// floor (y = 0) plus `lift`.
MotionClip assemble_clip(const Track& track, const Skeleton& skeleton, double heading0, double fps = kMotionFps);

// Smooth per-clip noise: a few slow sinusoids per pose parameter, amplitude `scale` radians.
class PoseNoise {
 public:
  PoseNoise(std::mt19937_64& rng, double scale);
  void apply(Pose& p, double t) const;

 private:
  std::vector<std::array<double, 6>> terms_;  // per dim: amp1, freq1, phase1, amp2, freq2, phase2
};

// ---------------------------------------------------------------- primitives and modifiers

enum class Action { idle, walk, run, jump, turn, wave, raise_hand, kick, squat, sit_down, crawl, bow, dance, gesture };
enum class Direction { none, forward, backward, left, right, clockwise, counterclockwise };
enum class Speed { normal, slow, fast };
enum class Side { none, left, right, both };  // hand (wave, raise, gesture) or leg (kick)
enum class Style { neutral, energetic, tired, elderly, happy };

std::string action_name(Action a);        // "walk", "raise_hand", ...
std::string direction_name(Direction d);  // "none", "forward", ..., "counterclockwise"
std::string speed_name(Speed s);
std::string side_name(Side s);
std::string style_name(Style s);
std::vector<Action> all_actions();

struct Primitive {
  Action action = Action::idle;
  Direction direction = Direction::none;
  Speed speed = Speed::normal;
  Side side = Side::none;
  Style style = Style::neutral;
  double amplitude = 1.0;  // scale of the movement (1: typical)
  double duration = 0.0;   // seconds; 0: the action's natural length
};

// Directions, sides and so on that make sense for an action (the first entry is the default).
std::vector<Direction> directions_for(Action a);
std::vector<Side> sides_for(Action a);

// Draw a random primitive with modifiers that make sense for its action.
Primitive random_primitive(std::mt19937_64& rng);

// One primitive as a track (its pose curves, root drive), `rng` giving phase/tempo/amplitude variation.
Track primitive_track(const Primitive& p, std::mt19937_64& rng);

struct GeneratedMotion {
  MotionClip clip;
  std::vector<std::pair<double, double>> spans;  // per primitive: [start, end) seconds in the clip
};

// 1..n primitives blended over ~0.4 s; a pure function of (primitives, seed).
GeneratedMotion generate_motion(const std::vector<Primitive>& primitives, uint64_t seed);

// Helpers for tests and the evaluators: joint positions [T, J, 3] as a flat std::vector (T*J*3).
std::vector<float> positions_flat(const MotionClip& clip);

}  // namespace ude2::synth
