#include "synth/gesture.h"

#include <torch/torch.h>

#include <algorithm>
#include <cmath>
#include <random>

#include "core/error.h"

namespace ude2::synth {

namespace {

constexpr double kPi = 3.14159265358979323846;

double uniform01(std::mt19937_64& rng) { return static_cast<double>(rng() >> 11) * (1.0 / 9007199254740992.0); }

// The speaker's resting pose (arms as the style holds them), and hands ready in front of the belly, raised from it.
Pose rest_pose(const GestureStyle& st) {
  Pose p;
  for (int s = 0; s < 2; ++s) {
    p.arm_down[s] = st.rest_arm_down[s];
    p.arm_fwd[s] = st.rest_arm_fwd[s];
    p.elbow[s] = st.rest_elbow[s];
    set_hand(p, s, st.rest_shape);
  }
  return p;
}

Pose ready_pose(const Pose& rest) {
  Pose p = rest;
  for (int s = 0; s < 2; ++s) {
    p.arm_down[s] = std::min(rest.arm_down[s], 1.2);
    p.arm_fwd[s] = std::max(rest.arm_fwd[s], 0.45);
    p.elbow[s] = std::max(rest.elbow[s], 1.2);
  }
  return p;
}

}  // namespace

const std::vector<GestureStyle>& gesture_styles() {
  static const std::vector<GestureStyle> styles = [] {
    std::vector<GestureStyle> v(6);
    // speaker, amplitude, right share, both share, shapes, stroke s, threshold, min gap, lead, nod, sway
    auto set = [&](int i, double amp, double right, double both, HandShape a, HandShape b, double stroke,
                   double threshold, double gap, double lead, double nod, double sway, const char* text) {
      v[i].speaker = i;
      v[i].amplitude = amp;
      v[i].right_share = right;
      v[i].both_share = both;
      v[i].shapes[0] = a;
      v[i].shapes[1] = b;
      v[i].stroke_seconds = stroke;
      v[i].threshold = threshold;
      v[i].min_gap = gap;
      v[i].lead = lead;
      v[i].nod = nod;
      v[i].sway = sway;
      v[i].description = text;
    };
    // speaker, rest arm down / forward / elbow (left, right), rest hand shape, lean, side lean, head pitch/yaw/roll
    auto posture = [&](int i, double down_l, double down_r, double fwd_l, double fwd_r, double elbow_l, double elbow_r,
                       HandShape shape, double lean, double side, double pitch, double yaw, double roll) {
      GestureStyle& g = v[i];
      g.rest_arm_down[0] = down_l;
      g.rest_arm_down[1] = down_r;
      g.rest_arm_fwd[0] = fwd_l;
      g.rest_arm_fwd[1] = fwd_r;
      g.rest_elbow[0] = elbow_l;
      g.rest_elbow[1] = elbow_r;
      g.rest_shape = shape;
      g.lean = lean;
      g.side_lean = side;
      g.head_pitch = pitch;
      g.head_yaw = yaw;
      g.head_roll = roll;
    };
    set(0, 0.70, 0.85, 0.10, HandShape::relaxed, HandShape::open, 0.32, 0.70, 0.50, 0.08, 0.10, 0.02,
        "calm, right-handed, relaxed hands, moderate nods; arms hang at the sides, head level");
    posture(0, 1.32, 1.32, 0.10, 0.10, 0.30, 0.30, HandShape::relaxed, 0.02, 0.0, 0.0, 0.0, 0.0);
    set(1, 0.50, 0.55, 0.40, HandShape::open, HandShape::relaxed, 0.40, 0.80, 0.70, 0.10, 0.05, 0.015,
        "restrained and slow, often both hands, few strokes; hands held together in front, leans back, head "
        "tilted right");
    posture(1, 1.25, 1.25, 0.40, 0.40, 1.45, 1.45, HandShape::fist, -0.08, 0.0, -0.05, 0.0, -0.15);
    set(2, 1.00, 0.15, 0.20, HandShape::point, HandShape::fist, 0.28, 0.65, 0.45, 0.07, 0.15, 0.03,
        "left-handed, pointing and fists, firm nods; elbows bent at the sides, leans left, looks to the left");
    posture(2, 1.30, 1.30, 0.05, 0.05, 0.85, 0.85, HandShape::fist, 0.0, 0.08, 0.0, 0.25, 0.0);
    set(3, 1.35, 0.60, 0.30, HandShape::open, HandShape::point, 0.22, 0.60, 0.35, 0.06, 0.20, 0.05,
        "lively and fast, large open-handed strokes, strong nods; hands kept up in front, leans forward");
    posture(3, 1.15, 1.15, 0.55, 0.55, 1.35, 1.35, HandShape::open, 0.15, 0.0, 0.05, 0.0, 0.0);
    set(4, 0.90, 0.90, 0.05, HandShape::point, HandShape::relaxed, 0.30, 0.70, 0.45, 0.08, 0.08, 0.025,
        "right-handed pointer, medium size; left arm folded up, the hand at the chest, head down");
    posture(4, 1.00, 1.32, -0.25, 0.10, 1.70, 0.30, HandShape::fist, 0.03, 0.0, 0.22, 0.0, 0.0);
    set(5, 1.20, 0.25, 0.30, HandShape::open, HandShape::fist, 0.24, 0.60, 0.40, 0.06, 0.18, 0.04,
        "expressive, mostly left hand, quick strokes; arms held out from the body, leans right, looks right");
    posture(5, 1.05, 1.05, 0.20, 0.20, 0.60, 0.60, HandShape::open, -0.03, -0.08, -0.08, -0.22, 0.10);
    return v;
  }();
  return styles;
}

const GestureStyle& gesture_style(int speaker) {
  const auto& s = gesture_styles();
  if (speaker < 0 || speaker >= static_cast<int>(s.size()))
    throw UserError("gesture speaker " + std::to_string(speaker) + ": unknown, expected 0.." +
                    std::to_string(s.size() - 1));
  return s[speaker];
}

Gestures make_gestures(const SpeechClip& speech, uint64_t seed) {
  const GestureStyle& st = gesture_style(speech.speaker);
  std::mt19937_64 rng(seed ^ 0x6765'7374'7572ULL);
  Gestures out;
  const Skeleton skeleton = varied_skeleton(rng);
  const double duration = std::max(speech.duration, 0.2);
  const int64_t frames = std::max<int64_t>(2, std::llround(duration * kMotionFps));
  const Pose rest = rest_pose(st);
  const Pose ready = ready_pose(rest);
  const double half = st.stroke_seconds / 2;

  // Keys: rest, then for each stroke word a preparation (hand raised, wrist back) and a stroke end (hand
  // lowered, wrist flexed) either side of the speed peak at word start - lead; retract in pauses.
  std::vector<std::pair<double, Pose>> keys = {{0.0, rest}};
  bool raised = false;
  double last_end = 0.0;
  Pose held = rest;
  for (size_t i = 0; i < speech.words.size(); ++i) {
    const auto& w = speech.words[i];
    if (w.emphasis < st.threshold) continue;
    const double apex = w.start - st.lead;
    const double t0 = apex - half, t1 = apex + half;
    if (t0 < keys.back().first + 0.12 || apex < last_end + st.min_gap - half || t1 >= duration) continue;
    // Retract first if the hands have been still for long (a pause in the gestures).
    if (raised && t0 - keys.back().first > 1.6) {
      const double back = keys.back().first + 0.6;
      keys.push_back({back, rest});
      raised = false;
      if (t0 < back + 0.3) continue;
    }
    const double u = uniform01(rng);
    const int hand = u < st.both_share ? 2 : uniform01(rng) < st.right_share ? 1 : 0;
    const HandShape shape = uniform01(rng) < 0.7 ? st.shapes[0] : st.shapes[1];
    const double a = st.amplitude * (0.75 + 0.5 * w.emphasis) * (0.9 + 0.2 * uniform01(rng));
    Pose prep = ready, hit = ready;
    for (int s = 0; s < 2; ++s) {
      const bool active = hand == 2 || hand == s;
      if (!active) continue;
      prep.arm_fwd[s] = 0.55 + 0.35 * a;
      prep.elbow[s] = 1.45 + 0.3 * a;
      prep.arm_down[s] = 1.15 - 0.15 * a;
      prep.wrist_flex[s] = -0.35 * a;
      hit.arm_fwd[s] = 0.45 + 0.05 * a;
      hit.elbow[s] = 1.05 - 0.1 * a;
      hit.arm_down[s] = 1.22;
      hit.wrist_flex[s] = 0.3 * a;
      set_hand(prep, s, shape);
      set_hand(hit, s, shape);
    }
    const double lean = hand == 2 ? 0.0 : hand == 1 ? -1.0 : 1.0;
    prep.spine_twist = 0.06 * lean * a;
    hit.spine_twist = 0.1 * lean * a;
    prep.head_pitch = -0.3 * st.nod;
    hit.head_pitch = st.nod * (0.6 + 0.4 * w.emphasis);
    hit.spine_bend = 0.05 * a;
    if (!raised && t0 - keys.back().first > 0.5) keys.push_back({std::max(keys.back().first + 0.1, t0 - 0.45), ready});
    keys.push_back({t0, prep});
    keys.push_back({t1, hit});
    held = hit;
    raised = true;
    last_end = t1;
    out.stroke_times.push_back(apex);
    out.stroke_words.push_back(w.start);
    out.stroke_hands.push_back(hand);
    // A pause after the word: hold a moment, then go back towards rest.
    if (w.before_pause) {
      const double next = i + 1 < speech.words.size() ? speech.words[i + 1].start : duration;
      if (next - t1 > 0.7 && t1 + 0.5 < duration) {
        keys.push_back({t1 + 0.5, lerp(ready, rest, 0.7)});
        raised = false;
      }
    }
  }
  if (keys.back().first + 0.6 < duration) keys.push_back({keys.back().first + 0.6, rest});

  const auto poses = interpolate_keys(keys, frames, kMotionFps);
  const PoseNoise noise(rng, 0.01);
  const double sway_freq = 0.2 + 0.2 * uniform01(rng), sway_phase = uniform01(rng) * 2 * kPi;
  Track tr;
  for (int64_t f = 0; f < frames; ++f) {
    const double t = f / kMotionFps;
    Pose q = poses[f];
    q.spine_bend += st.lean;
    q.spine_side += st.side_lean;
    q.head_pitch += st.head_pitch;
    q.head_yaw += st.head_yaw;
    q.head_roll += st.head_roll;
    q.pelvis_roll += st.sway * std::sin(2 * kPi * sway_freq * t + sway_phase);
    q.spine_twist += st.sway * std::sin(2 * kPi * 0.7 * sway_freq * t);
    for (int s = 0; s < 2; ++s) q.knee[s] += 0.05 + 0.04 * std::sin(2 * kPi * sway_freq * t + sway_phase + s * kPi);
    noise.apply(q, t);
    tr.push(q);
  }
  out.clip = assemble_clip(tr, skeleton, (uniform01(rng) - 0.5) * 0.4);
  return out;
}

}  // namespace ude2::synth
