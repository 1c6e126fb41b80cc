// Co-speech gestures for the synthetic world (speech -> gesture): beat gestures of both hands (finger shapes
// included), head nods and torso shifts whose strokes (wrist-speed peaks) land just before emphasised words,
// retractions to rest in pauses, and a speaker-specific style: stroke size, tempo, handedness and hand shapes, and
// a habitual posture (where the arms rest, how the torso leans, how the head is held) that shows in every frame,
// as the speakers of BEAT differ most visibly in their idle posture.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "motion/clip.h"
#include "synth/motion.h"
#include "synth/speech.h"

namespace ude2::synth {

struct GestureStyle {
  int speaker = 0;                                              // index into speakers()
  double amplitude = 1.0;                                       // size of the strokes
  double right_share = 0.5;                                     // share of one-handed strokes made with the right hand
  double both_share = 0.2;                                      // share of strokes made with both hands
  HandShape shapes[2] = {HandShape::open, HandShape::relaxed};  // preferred hand shapes (first: most often)
  double stroke_seconds = 0.3;                                  // duration of one stroke (tempo)
  double threshold = 0.7;                                       // words with emphasis >= this get a stroke
  double min_gap = 0.45;                                        // seconds between two strokes at least
  double lead = 0.08;  // the stroke's speed peak comes this long before the word starts
  double nod = 0.1;    // head nod on each stroke (radians)
  double sway = 0.03;  // torso sway while speaking (radians)
  // Habitual posture, [left, right] where sided (radians, the Pose conventions).
  double rest_arm_down[2] = {1.32, 1.32};              // upper arms lowered from the T-pose while resting
  double rest_arm_fwd[2] = {0.1, 0.1};                 // upper arms forward while resting
  double rest_elbow[2] = {0.3, 0.3};                   // elbows bent while resting
  HandShape rest_shape = HandShape::relaxed;           // hands while resting
  double lean = 0;                                     // torso bent forward (< 0: leaning back)
  double side_lean = 0;                                // torso leaning to the left (< 0: right)
  double head_pitch = 0, head_yaw = 0, head_roll = 0;  // head held down / turned left / tilted left
  std::string description;                             // one line
};

// One style per speaker of speakers(), in speaker order.
const std::vector<GestureStyle>& gesture_styles();
// The style of `speaker`; UserError for an unknown speaker.
const GestureStyle& gesture_style(int speaker);

struct Gestures {
  MotionClip clip;                   // 30 fps smplx55, covering the speech's duration
  std::vector<double> stroke_times;  // seconds: the speed peak of each stroke
  std::vector<double> stroke_words;  // seconds: the start of the word each stroke is on
  std::vector<int> stroke_hands;     // 0 left, 1 right, 2 both
};

// Gestures for `speech` in its speaker's style; a pure function of (speech timing, speaker, seed).
Gestures make_gestures(const SpeechClip& speech, uint64_t seed);

}  // namespace ude2::synth
