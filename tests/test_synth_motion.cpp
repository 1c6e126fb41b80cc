#include <catch2/catch.hpp>

#include <algorithm>
#include <array>
#include <cmath>
#include <torch/torch.h>

#include "synth/dance.h"
#include "synth/gesture.h"
#include "synth/motion.h"
#include "synth/music.h"
#include "synth/speech.h"

using namespace ude2;
using namespace ude2::synth;

namespace {

struct Frames {
  std::vector<float> p;
  int64_t t = 0, j = 0;
  double fps = 30;
  double x(int64_t f, int64_t k, int c) const { return p[(f * j + k) * 3 + c]; }
};

Frames frames_of(const MotionClip& clip) {
  Frames f;
  f.p = positions_flat(clip);
  f.t = clip.num_frames();
  f.j = clip.skeleton.num_joints();
  f.fps = clip.fps;
  return f;
}

// Facing (+z of the root) and left (+x of the root) of frame 0, on the floor.
std::array<double, 3> root_axis(const MotionClip& clip, double ax, double ay, double az) {
  const auto r = clip.rotations[0][0].to(torch::kDouble).contiguous();
  const double* v = r.data_ptr<double>();
  auto d = quat_rotate(quat_from_rotvec(v[0], v[1], v[2]), {ax, ay, az});
  d[1] = 0;
  const double n = std::hypot(d[0], d[2]);
  return {d[0] / n, 0, d[2] / n};
}

std::array<double, 2> displacement(const MotionClip& clip) {
  const auto tr = clip.root_translation;
  const int64_t last = clip.num_frames() - 1;
  return {tr[last][0].item<double>() - tr[0][0].item<double>(), tr[last][2].item<double>() - tr[0][2].item<double>()};
}

double along(const MotionClip& clip, double ax, double az) {
  const auto d = displacement(clip);
  const auto a = root_axis(clip, ax, 0, az);
  return d[0] * a[0] + d[1] * a[2];
}

Primitive prim(Action a, Direction d = Direction::none, Side s = Side::none) {
  Primitive p;
  p.action = a;
  p.direction = d;
  p.side = s;
  return p;
}

// Total path length of a joint.
double travel(const Frames& f, int64_t joint) {
  double sum = 0;
  for (int64_t t = 1; t < f.t; ++t) {
    double d2 = 0;
    for (int c = 0; c < 3; ++c) d2 += std::pow(f.x(t, joint, c) - f.x(t - 1, joint, c), 2);
    sum += std::sqrt(d2);
  }
  return sum;
}

double median(std::vector<double> v) {
  if (v.empty()) return 1e9;
  std::sort(v.begin(), v.end());
  return v[v.size() / 2];
}

// Mean joint speed per frame (central differences, m/s).
std::vector<double> mean_speed(const Frames& f) {
  std::vector<double> s(f.t, 0.0);
  for (int64_t t = 1; t + 1 < f.t; ++t) {
    double sum = 0;
    for (int64_t k = 0; k < 22; ++k) {
      double d2 = 0;
      for (int c = 0; c < 3; ++c) d2 += std::pow(f.x(t + 1, k, c) - f.x(t - 1, k, c), 2);
      sum += std::sqrt(d2) * f.fps / 2;
    }
    s[t] = sum / 22;
  }
  s[0] = s[1];
  s[f.t - 1] = s[f.t - 2];
  return s;
}

std::vector<double> joint_speed(const Frames& f, int64_t joint) {
  std::vector<double> s(f.t, 0.0);
  for (int64_t t = 1; t + 1 < f.t; ++t) {
    double d2 = 0;
    for (int c = 0; c < 3; ++c) d2 += std::pow(f.x(t + 1, joint, c) - f.x(t - 1, joint, c), 2);
    s[t] = std::sqrt(d2) * f.fps / 2;
  }
  return s;
}

}  // namespace

TEST_CASE("synth motion: forward moves along the facing, backward against it; sideways and circles too", "[synth]") {
  for (uint64_t seed : {1, 2, 3}) {
    const auto fwd = generate_motion({prim(Action::walk, Direction::forward)}, seed).clip;
    const auto back = generate_motion({prim(Action::walk, Direction::backward)}, seed).clip;
    const auto run = generate_motion({prim(Action::run, Direction::forward)}, seed).clip;
    const auto left = generate_motion({prim(Action::walk, Direction::left)}, seed).clip;
    const auto right = generate_motion({prim(Action::walk, Direction::right)}, seed).clip;
    INFO("seed " << seed << ": forward " << along(fwd, 0, 1) << " m, backward " << along(back, 0, 1) << " m, run "
                 << along(run, 0, 1) << " m, left " << along(left, 1, 0) << " m, right " << along(right, 1, 0) << " m");
    CHECK(along(fwd, 0, 1) > 1.0);
    CHECK(along(back, 0, 1) < -0.5);
    CHECK(along(run, 0, 1) > along(fwd, 0, 1) * 0.8);
    CHECK(along(left, 1, 0) > 0.3);
    CHECK(along(right, 1, 0) < -0.3);
  }
  // Circles: the heading turns counterclockwise (yaw > 0, seen from above) or clockwise.
  // Heading change integrated frame by frame (+ = towards the body's left, counterclockwise from above).
  auto turned = [](const MotionClip& c) {
    const auto r = c.rotations.select(1, 0).to(torch::kDouble).contiguous();
    const double* v = r.data_ptr<double>();
    double total = 0, prev = 0;
    for (int64_t t = 0; t < c.num_frames(); ++t) {
      const auto f = quat_rotate(quat_from_rotvec(v[3 * t], v[3 * t + 1], v[3 * t + 2]), {0, 0, 1});
      const double h = std::atan2(f[0], f[2]);
      if (t > 0) total += std::remainder(h - prev, 2 * 3.14159265358979323846);
      prev = h;
    }
    return total;
  };
  const auto ccw = generate_motion({prim(Action::walk, Direction::counterclockwise)}, 5).clip;
  const auto cw = generate_motion({prim(Action::walk, Direction::clockwise)}, 5).clip;
  const auto tl = generate_motion({prim(Action::turn, Direction::left)}, 6).clip;
  const auto trn = generate_motion({prim(Action::turn, Direction::right)}, 6).clip;
  INFO("heading change: ccw " << turned(ccw) << ", cw " << turned(cw) << ", turn left " << turned(tl) << ", right "
                              << turned(trn));
  CHECK(turned(ccw) > 0.5);
  CHECK(turned(cw) < -0.5);
  CHECK(turned(tl) > 1.0);
  CHECK(turned(trn) < -1.0);
}

TEST_CASE("synth motion: a left-hand wave or raise moves the left wrist more than the right, and vice versa",
          "[synth]") {
  for (Action a : {Action::wave, Action::raise_hand}) {
    for (uint64_t seed : {1, 2}) {
      const auto l = frames_of(generate_motion({prim(a, Direction::none, Side::left)}, seed).clip);
      const auto r = frames_of(generate_motion({prim(a, Direction::none, Side::right)}, seed).clip);
      const double ratio_l = travel(l, 20) / travel(l, 21), ratio_r = travel(r, 21) / travel(r, 20);
      INFO(action_name(a) << " seed " << seed << ": left-hand clip L/R wrist travel " << ratio_l
                          << ", right-hand clip R/L " << ratio_r);
      CHECK(ratio_l > 2.5);
      CHECK(ratio_r > 2.5);
    }
  }
  // Kick: the kicking foot travels more.
  const auto kl = frames_of(generate_motion({prim(Action::kick, Direction::none, Side::left)}, 3).clip);
  CHECK(travel(kl, 10) > 2 * travel(kl, 11));
}

TEST_CASE("synth motion: no joint below the floor, and no foot skating while walking", "[synth]") {
  std::mt19937_64 rng(7);
  double lowest = 1e9;
  for (Action a : all_actions()) {
    Primitive p = prim(a, directions_for(a)[0], sides_for(a)[0]);
    const auto f = frames_of(generate_motion({p}, 11).clip);
    double m = 1e9, m_foot = 1e9;
    for (int64_t t = 0; t < f.t; ++t) {
      for (int64_t k = 0; k < f.j; ++k) m = std::min(m, f.x(t, k, 1));
      for (int64_t k : {7, 8, 10, 11}) m_foot = std::min(m_foot, f.x(t, k, 1));
    }
    INFO(action_name(a) << ": lowest joint y " << m);
    CHECK(m >= -0.01);
    lowest = std::min(lowest, m);
  }
  for (Direction d : {Direction::forward, Direction::backward, Direction::left, Direction::clockwise}) {
    const auto f = frames_of(generate_motion({prim(Action::walk, d)}, 21).clip);
    std::vector<double> stance, pelvis;
    for (int64_t t = 0; t + 1 < f.t; ++t) {
      const int64_t foot = f.x(t, 10, 1) <= f.x(t, 11, 1) ? 10 : 11;
      stance.push_back(std::hypot(f.x(t + 1, foot, 0) - f.x(t, foot, 0), f.x(t + 1, foot, 2) - f.x(t, foot, 2)) *
                       f.fps);
      pelvis.push_back(std::hypot(f.x(t + 1, 0, 0) - f.x(t, 0, 0), f.x(t + 1, 0, 2) - f.x(t, 0, 2)) * f.fps);
    }
    INFO(direction_name(d) << ": median stance-foot speed " << median(stance) << " m/s, pelvis " << median(pelvis)
                           << " m/s");
    CHECK(median(stance) < 0.05);
    CHECK(median(pelvis) > 0.2);
  }
}

TEST_CASE("synth motion: transitions between primitives have no pops; seeds vary the clip", "[synth]") {
  const std::vector<std::vector<Primitive>> seqs = {
      {prim(Action::walk, Direction::forward), prim(Action::wave, Direction::none, Side::right), prim(Action::squat)},
      {prim(Action::jump, Direction::forward), prim(Action::turn, Direction::left), prim(Action::bow)},
      {prim(Action::sit_down), prim(Action::raise_hand, Direction::none, Side::both),
       prim(Action::walk, Direction::backward)}};
  for (size_t i = 0; i < seqs.size(); ++i) {
    const auto g = generate_motion(seqs[i], 30 + i);
    const auto f = frames_of(g.clip);
    REQUIRE(g.spans.size() == 3);
    // A pop is a jump in velocity: bound the second difference of every body joint (m per frame^2).
    double worst = 0;
    for (int64_t t = 1; t + 1 < f.t; ++t)
      for (int64_t k = 0; k < 22; ++k) {
        double d2 = 0;
        for (int c = 0; c < 3; ++c) d2 += std::pow(f.x(t + 1, k, c) - 2 * f.x(t, k, c) + f.x(t - 1, k, c), 2);
        worst = std::max(worst, std::sqrt(d2));
      }
    INFO("sequence " << i << ": max per-frame velocity change of a body joint " << worst << " m/frame");
    CHECK(worst < 0.16);  // measured 0.11-0.15 (fast swings of a foot or an arm, no discontinuity)
  }
  const auto a = generate_motion({prim(Action::walk, Direction::forward)}, 1).clip;
  const auto b = generate_motion({prim(Action::walk, Direction::forward)}, 2).clip;
  const auto a2 = generate_motion({prim(Action::walk, Direction::forward)}, 1).clip;
  CHECK(torch::equal(a.rotations, a2.rotations));
  CHECK(torch::equal(a.root_translation, a2.root_translation));
  CHECK(!torch::equal(a.skeleton.offsets, b.skeleton.offsets));
}

TEST_CASE("synth dance: kinematic beats (minima of mean joint speed) land on the music's beats", "[synth][slow]") {
  for (const std::string genre : {"house", "hiphop", "waltz", "techno"}) {
    const auto piece = compose_music(genre, 3, 10.0);
    const auto dance = make_dance(piece, 4);
    const auto f = frames_of(dance.clip);
    CHECK(f.t == std::llround(piece.duration * 30));
    const auto s = mean_speed(f);
    std::vector<double> dist;
    for (int64_t t = 2; t + 2 < f.t; ++t) {
      if (!(s[t] < s[t - 1] && s[t] <= s[t + 1])) continue;
      // Only clear minima: well below the local peak speed within +-0.3 s.
      double peak = 0;
      for (int64_t u = std::max<int64_t>(0, t - 9); u < std::min(f.t, t + 10); ++u) peak = std::max(peak, s[u]);
      if (s[t] > 0.5 * peak) continue;
      double best = 1e9;
      for (double b : piece.beat_times) best = std::min(best, std::fabs(t / 30.0 - b));
      dist.push_back(best);
    }
    INFO(genre << ": " << dist.size() << " kinematic beats for " << piece.beat_times.size()
               << " music beats, median distance " << median(dist) * 1000 << " ms");
    CHECK(dist.size() >= piece.beat_times.size() / 2);
    CHECK(median(dist) < 0.08);
  }
  CHECK(genre_code("house") == "HO");
  CHECK(dance_moves("waltz").size() >= 2);
}

TEST_CASE("synth gestures: strokes follow emphasised words; speakers' styles differ", "[synth][slow]") {
  const std::string text =
      "I *really* think that this is the *best* idea we have had. Today, we *start*; tomorrow we *finish* it, "
      "and then we will *celebrate* together.";
  double amp[6] = {0}, left_share[6] = {0};
  std::array<std::array<double, 5>, 6> posture{};  // frame 0 (at rest), metres
  for (int speaker = 0; speaker < 6; ++speaker) {
    const auto speech = synthesize_speech(text, speaker);
    const auto g = make_gestures(speech, 9);
    const auto f = frames_of(g.clip);
    // Rest posture, unchanged by the heading: wrist heights above the pelvis, the wrists' horizontal distance,
    // the head's horizontal offset from the pelvis and its height.
    auto horizontal = [&](int64_t a, int64_t b) {
      return std::hypot(f.x(0, a, 0) - f.x(0, b, 0), f.x(0, a, 2) - f.x(0, b, 2));
    };
    posture[speaker] = {f.x(0, 20, 1) - f.x(0, 0, 1), f.x(0, 21, 1) - f.x(0, 0, 1), horizontal(20, 21),
                        horizontal(15, 0), f.x(0, 15, 1) - f.x(0, 0, 1)};
    const auto sl = joint_speed(f, 20), sr = joint_speed(f, 21);
    std::vector<double> speed(f.t);
    for (int64_t t = 0; t < f.t; ++t) speed[t] = std::max(sl[t], sr[t]);
    std::vector<double> dist;
    for (double w : g.stroke_words) {
      // The speed peak nearest the word start, within [-0.4, +0.2] s.
      int64_t best = -1;
      for (int64_t t = std::max<int64_t>(1, std::llround((w - 0.4) * 30));
           t < std::min<int64_t>(f.t - 1, std::llround((w + 0.2) * 30)); ++t)
        if (speed[t] >= speed[t - 1] && speed[t] >= speed[t + 1] && (best < 0 || speed[t] > speed[best])) best = t;
      if (best >= 0) dist.push_back(std::fabs(best / 30.0 - w));
    }
    const double tl = travel(f, 20), tr = travel(f, 21);
    amp[speaker] = (tl + tr) / speech.duration;
    left_share[speaker] = tl / (tl + tr);
    INFO("speaker " << speaker << ": " << g.stroke_words.size() << " strokes, median |peak - word start| "
                    << median(dist) * 1000 << " ms, wrist travel " << amp[speaker] << " m/s, left share "
                    << left_share[speaker]);
    CHECK(g.stroke_words.size() >= 3);
    CHECK(dist.size() >= g.stroke_words.size() * 3 / 4);
    CHECK(median(dist) < 0.15);
  }
  INFO("restrained speaker 1 " << amp[1] << " m/s vs lively speaker 3 " << amp[3] << " m/s; left share: speaker 2 "
                               << left_share[2] << ", speaker 4 " << left_share[4]);
  CHECK(amp[3] > 1.5 * amp[1]);
  CHECK(left_share[2] > left_share[4] + 0.2);
  // Each speaker's habitual posture tells them apart at rest: every pair differs by over 4 cm in some measure.
  for (int a = 0; a < 6; ++a)
    for (int b = a + 1; b < 6; ++b) {
      double most = 0;
      for (int k = 0; k < 5; ++k) most = std::max(most, std::fabs(posture[a][k] - posture[b][k]));
      INFO("speakers " << a << " and " << b << ": largest posture difference " << most * 100 << " cm");
      CHECK(most > 0.04);
    }
}
