// The figure renderer: a shaded 3D figure (capsule limbs and fingers, a sphere head) on a tiled floor with
// shadows and foot-contact cues, seen by a perspective camera that follows the root, drawn with cairo. One frame
// at a time into a cairo context: the video writer and the pose strip share it.
#pragma once

#include <array>
#include <string>
#include <vector>

#include "motion/clip.h"

typedef struct _cairo cairo_t;

namespace ude2::render {

using Vec3 = std::array<double, 3>;

struct CameraOptions {
  double azimuth_deg = 30.0;    // camera direction around the vertical, from the +z side (SMPL faces +z)
  double elevation_deg = 12.0;  // camera height angle above the horizon
  double distance = 4.2;        // metres from the look-at point, scaled by the body height / 1.7 m
  double fov_deg = 40.0;        // vertical field of view
  double follow = 0.12;         // per-frame smoothing of the followed root (1 = rigid, 0 = fixed camera)
};

// The actor: a clip prepared for drawing: joint positions in metres (y up), bone radii, colours and the followed root.
class Actor {
 public:
  explicit Actor(const MotionClip& clip, const CameraOptions& camera = {});

  int64_t num_frames() const { return frames_; }
  double fps() const { return fps_; }
  double height() const { return height_; }  // the rest skeleton's height, metres
  // Joint j of frame t, metres.
  Vec3 joint(int64_t t, int64_t j) const;
  // The camera's look-at point at frame t (the smoothed root on the floor, at half the body height).
  Vec3 look_at(int64_t t) const { return look_at_[static_cast<size_t>(t)]; }

  // Draw frame t (clamped to the clip) into the rectangle (x, y, w, h) of `cr`: sky, floor, shadows, contact
  // cues, the figure; no text.
  void draw(cairo_t* cr, int64_t t, double x, double y, double w, double h) const;

 private:
  struct Bone {
    int64_t parent, child;
    double radius;  // metres
    std::array<double, 3> rgb;
  };
  std::vector<Bone> bones_;
  std::vector<int64_t> parents_;
  std::vector<int64_t> feet_;  // joints whose floor contact is cued
  int64_t head_ = -1;
  double head_radius_ = 0.1;
  std::vector<float> positions_;  // [T, J, 3] metres
  std::vector<Vec3> look_at_;
  int64_t frames_ = 0, joints_ = 0;
  double fps_ = 30.0, height_ = 1.7;
  CameraOptions camera_;
};

// Text on a frame: `caption` wrapped into at most two lines at the top, `label` (e.g. GT, a model's name) in
// bold above it when not empty, and the time "t = 1.23 s / 10.00 s" at the bottom left.
void draw_overlay(cairo_t* cr, double x, double y, double w, double h, const std::string& label,
                  const std::string& caption, double seconds, double total_seconds);

}  // namespace ude2::render
