#include "synth/dance.h"

#include <torch/torch.h>

#include <algorithm>
#include <cmath>
#include <random>

#include "core/error.h"
#include "synth/motion.h"

namespace ude2::synth {

namespace {

constexpr double kPi = 3.14159265358979323846;

double uniform01(std::mt19937_64& rng) { return static_cast<double>(rng() >> 11) * (1.0 / 9007199254740992.0); }
double gaussian(std::mt19937_64& rng) {
  const double u1 = std::max(uniform01(rng), 1e-300), u2 = uniform01(rng);
  return std::sqrt(-2 * std::log(u1)) * std::cos(2 * kPi * u2);
}

struct GenreMoves {
  const char* genre;
  const char* code;
  std::vector<const char*> moves;
};

const std::vector<GenreMoves>& genre_table() {
  static const std::vector<GenreMoves> table = {
      {"house", "HO", {"jack", "side_step", "jack_arms"}},
      {"hiphop", "HH", {"bounce", "arm_pump", "head_nod"}},
      {"waltz", "WA", {"box_step", "sway", "turn"}},
      {"rock", "RO", {"headbang", "air_guitar", "stomp"}},
      {"salsa", "SA", {"basic_step", "hip_sway", "side_basic"}},
      {"techno", "TE", {"stomp", "punch", "pump"}},
      {"reggae", "RE", {"skank", "arm_swing", "step_touch"}},
      {"ballet", "BA", {"plie", "arm_arc", "releve"}},
  };
  return table;
}

const GenreMoves& genre_moves(const std::string& genre) {
  for (const auto& g : genre_table())
    if (genre == g.genre) return g;
  std::string names;
  for (const auto& g : genre_table()) names += std::string(names.empty() ? "" : ", ") + g.genre;
  throw UserError("dance genre " + quote(genre) + ": unknown, expected one of " + names);
}

struct Key {
  double t = 0;
  Pose pose;
  double x = 0, z = 0, h = 0;  // root offset (metres) and heading (radians) in the dancer's starting frame
};

// The pose of `move` at a beat: `p` alternates 0/1 from beat to beat, `b` is the beat within its bar, `size`
// scales the move (accents and downbeats are bigger). Root steps are added to x/z/h.
void move_key(const std::string& move, int p, int b, int beats_per_bar, double size, Pose& q, Key& k) {
  const double sg = p == 0 ? 1.0 : -1.0;  // alternating sign
  const int s = p;                        // the side that moves on this beat (0 left, 1 right)
  if (move == "jack" || move == "jack_arms") {
    q.spine_bend += p == 0 ? 0.35 * size : -0.05;
    for (int i = 0; i < 2; ++i) {
      q.knee[i] += p == 0 ? 0.45 * size : 0.1;
      q.hip_flex[i] += p == 0 ? 0.3 * size : 0.05;
      q.ankle[i] += p == 0 ? 0.3 * size : 0.05;
    }
    q.head_pitch += p == 0 ? 0.25 * size : -0.1;
    if (move == "jack_arms")
      for (int i = 0; i < 2; ++i) {
        q.arm_down[i] = p == 0 ? 0.9 : 0.2 - 0.4 * size;
        q.elbow[i] = 1.2;
        set_hand(q, i, HandShape::open);
      }
  } else if (move == "side_step" || move == "side_basic" || move == "step_touch") {
    k.x += 0.22 * size * sg;
    q.hip_abd[s] += 0.25 * size;
    q.knee[s] += 0.25;
    q.knee[1 - s] += 0.15;
    q.pelvis_roll += 0.08 * sg * size;
    q.arm_down[s] -= 0.3 * size;
    q.elbow[s] += 0.5;
    q.spine_side -= 0.08 * sg * size;
  } else if (move == "bounce" || move == "skank") {
    for (int i = 0; i < 2; ++i) {
      q.knee[i] += p == 0 ? 0.55 * size : 0.1;
      q.hip_flex[i] += p == 0 ? 0.3 * size : 0.05;
      q.ankle[i] += p == 0 ? 0.3 * size : 0.0;
    }
    q.spine_bend += p == 0 ? 0.2 * size : 0.0;
    q.head_pitch += p == 0 ? 0.25 * size : -0.05;
    if (move == "skank")
      for (int i = 0; i < 2; ++i) {
        q.arm_fwd[i] = (i == s ? 0.9 : -0.3) * size;
        q.elbow[i] = 1.3;
        q.wrist_flex[i] = 0.5;
      }
  } else if (move == "arm_pump" || move == "pump") {
    for (int i = 0; i < 2; ++i) {
      q.knee[i] += p == 0 ? 0.35 * size : 0.1;
      q.hip_flex[i] += p == 0 ? 0.2 * size : 0.05;
      q.ankle[i] += p == 0 ? 0.2 * size : 0.0;
    }
    for (int i = 0; i < 2; ++i) {
      q.arm_down[i] = p == 0 ? -0.6 * size : 0.8;
      q.arm_fwd[i] = 0.5;
      q.elbow[i] = p == 0 ? 0.3 : 1.6;
      set_hand(q, i, HandShape::fist);
    }
  } else if (move == "head_nod" || move == "headbang") {
    const double big = move == "headbang" ? 1.6 : 1.0;
    q.neck_pitch += (p == 0 ? 0.35 : -0.15) * size * big;
    q.head_pitch += (p == 0 ? 0.35 : -0.2) * size * big;
    q.spine_bend += (p == 0 ? 0.25 : 0.0) * size * big;
    for (int i = 0; i < 2; ++i) q.knee[i] += p == 0 ? 0.3 * size : 0.08;
  } else if (move == "air_guitar") {
    q.arm_down[0] = 0.6;
    q.arm_fwd[0] = 1.0;
    q.elbow[0] = 1.4;
    q.arm_down[1] = 1.0 + 0.4 * sg * size;
    q.arm_fwd[1] = 0.6;
    q.elbow[1] = 1.5 - 0.5 * sg;
    set_hand(q, 0, HandShape::fist);
    set_hand(q, 1, HandShape::fist);
    q.spine_bend += p == 0 ? 0.3 * size : -0.1;
    q.head_pitch += p == 0 ? 0.3 * size : -0.1;
    for (int i = 0; i < 2; ++i) q.knee[i] += 0.2 + (p == 0 ? 0.25 * size : 0.0);
  } else if (move == "stomp") {
    q.hip_flex[s] += 0.8 * size;
    q.knee[s] += 1.2 * size;
    q.knee[1 - s] += 0.15;
    q.spine_bend += 0.15;
    q.arm_down[s] = 0.9;
    q.elbow[s] = 1.3;
    q.elbow[1 - s] = 0.6;
    set_hand(q, 0, HandShape::fist);
    set_hand(q, 1, HandShape::fist);
  } else if (move == "punch") {
    q.arm_down[s] = 1.45;
    q.arm_fwd[s] = 1.5 * std::min(size, 1.1);
    q.elbow[s] = 0.05;
    q.arm_down[1 - s] = 1.2;
    q.arm_fwd[1 - s] = 0.6;
    q.elbow[1 - s] = 1.8;
    q.spine_twist += 0.3 * sg * size;
    for (int i = 0; i < 2; ++i) {
      q.knee[i] += 0.3;
      set_hand(q, i, HandShape::fist);
    }
  } else if (move == "basic_step") {
    // Salsa basic: forward on 1, back on 5; the hips follow the stepping leg.
    const int phase = b % 4;
    k.z += phase == 0 ? 0.18 * size : phase == 2 ? -0.18 * size : 0.0;
    q.hip_flex[s] += 0.35 * size;
    q.knee[s] += 0.35;
    q.pelvis_roll += 0.12 * sg * size;
    q.spine_side -= 0.1 * sg * size;
    for (int i = 0; i < 2; ++i) {
      q.arm_down[i] = 1.0;
      q.arm_fwd[i] = 0.5;
      q.elbow[i] = 1.5 + 0.2 * sg;
    }
  } else if (move == "hip_sway") {
    q.pelvis_roll += 0.18 * sg * size;
    q.spine_side -= 0.2 * sg * size;
    q.knee[s] += 0.35;
    q.knee[1 - s] += 0.05;
    for (int i = 0; i < 2; ++i) {
      q.arm_down[i] = 0.8;
      q.elbow[i] = 1.3;
      set_hand(q, i, HandShape::open);
    }
    q.arm_down[s] = 0.3;
  } else if (move == "arm_swing") {
    for (int i = 0; i < 2; ++i) {
      q.arm_fwd[i] = (i == s ? 1.0 : -0.5) * size;
      q.elbow[i] = 0.6;
      q.knee[i] += 0.2;
    }
    q.pelvis_roll += 0.06 * sg;
    q.head_pitch += 0.1 * sg;
  } else if (move == "box_step" || move == "turn" || move == "sway") {
    // Waltz: a step on the downbeat, rise on 2, close on 3; arms held as in a closed frame.
    const double step = (b == 0 ? 0.3 : b == 1 ? 0.12 : 0.0) * size;
    if (move == "box_step") {
      k.z += (p == 0 ? 1 : -1) * (b == 0 ? 0.22 : 0.0) * size;
      k.x += (b == 1 ? 0.18 : 0.0) * sg * size;
    }
    if (move == "turn") k.h += b == 0 ? 0.5 * size : 0.2;
    q.hip_flex[s] += step;
    q.knee[s] += step;
    for (int i = 0; i < 2; ++i) q.ankle[i] -= b == 1 ? 0.25 * size : 0.0;  // rise onto the toes on 2
    q.spine_side += (move == "sway" ? 0.15 : 0.06) * sg * size;
    q.arm_down[0] = 0.3;
    q.arm_fwd[0] = 0.6;
    q.elbow[0] = 1.4;
    q.arm_down[1] = 0.6;
    q.arm_fwd[1] = 0.5;
    q.elbow[1] = 0.9;
    q.head_yaw += 0.2 * sg;
  } else if (move == "plie") {
    const double d = b == 0 ? 1.0 : p == 0 ? 0.6 : 0.1;
    for (int i = 0; i < 2; ++i) {
      q.hip_abd[i] += 0.35 + 0.2 * d * size;
      q.knee[i] += 0.9 * d * size;
      q.hip_flex[i] += 0.5 * d * size;
      q.ankle[i] += 0.4 * d * size;
      q.arm_down[i] = 0.6 - 0.3 * d;
      q.arm_fwd[i] = 0.4 + 0.4 * d;
      q.elbow[i] = 0.5;
      set_hand(q, i, HandShape::open);
    }
  } else if (move == "arm_arc" || move == "releve") {
    const double up = p == 0 ? 1.0 : 0.0;
    q.arm_down[s] = 1.2 - 2.5 * up * size;
    q.arm_fwd[s] = 0.6;
    q.elbow[s] = 0.4;
    q.arm_down[1 - s] = 0.2;
    q.arm_fwd[1 - s] = 0.2;
    q.elbow[1 - s] = 0.3;
    q.spine_side += 0.12 * sg;
    q.head_pitch -= 0.15 * up;
    for (int i = 0; i < 2; ++i) set_hand(q, i, HandShape::open);
    if (move == "releve")
      for (int i = 0; i < 2; ++i) {
        q.ankle[i] -= 0.6 * up * size;
        q.hip_abd[i] += 0.15;
      }
  }
  (void)beats_per_bar;
}

}  // namespace

std::string genre_code(const std::string& genre) { return genre_moves(genre).code; }

std::vector<std::string> dance_moves(const std::string& genre) {
  const auto& g = genre_moves(genre);
  return std::vector<std::string>(g.moves.begin(), g.moves.end());
}

Dance make_dance(const MusicPiece& piece, uint64_t seed, double jitter_ms) {
  const auto& g = genre_moves(piece.genre);
  std::mt19937_64 rng(seed ^ 0x6461'6e63'6500ULL);
  Dance out;
  const Skeleton skeleton = varied_skeleton(rng);
  const int64_t frames = std::max<int64_t>(2, std::llround(piece.duration * kMotionFps));
  const double size_scale = 0.85 + 0.3 * uniform01(rng);  // this dancer's movement size

  Pose base;
  for (int i = 0; i < 2; ++i) {
    base.elbow[i] = 0.3;
    set_hand(base, i, HandShape::relaxed);
  }
  const PoseNoise noise(rng, 0.01);

  // One move per two bars, drawn from the genre's vocabulary.
  const int bpb = std::max(1, piece.beats_per_bar);
  std::vector<Key> keys;
  double x = 0, z = 0, h = 0;
  std::string move;
  for (size_t i = 0; i < piece.beat_times.size(); ++i) {
    const int bar = static_cast<int>(i) / bpb, b = static_cast<int>(i) % bpb;
    if (b == 0 && bar % 2 == 0) {
      move = g.moves[rng() % g.moves.size()];
    }
    if (b == 0) out.moves.push_back(move);
    const double accent = i < piece.accents.size() ? piece.accents[i] : 0.5;
    const double size = size_scale * (0.6 + 0.6 * accent) * (0.95 + 0.1 * uniform01(rng));
    double t = piece.beat_times[i] + gaussian(rng) * jitter_ms / 1000.0;
    const double prev = keys.empty() ? -1.0 : keys.back().t;
    t = std::max(t, prev + 0.15);
    if (t < 0) t = 0;
    if (t >= piece.duration) break;
    Key k;
    k.t = t;
    k.pose = base;
    k.x = x;
    k.z = z;
    k.h = h;
    move_key(move, static_cast<int>(i % 2), b, bpb, size, k.pose, k);
    // Steps accumulate only where the move goes somewhere (turns); sideways steps return around the start.
    h = k.h;
    keys.push_back(k);
    out.key_times.push_back(t);
  }
  if (keys.empty()) keys.push_back({0, base, 0, 0, 0});

  // Eased interpolation of pose and root between keys: zero speed at every key.
  Track tr;
  std::vector<double> rx(frames), rz(frames), rh(frames);
  std::vector<Pose> poses(frames);
  size_t k = 0;
  for (int64_t f = 0; f < frames; ++f) {
    const double t = f / kMotionFps;
    while (k + 1 < keys.size() && keys[k + 1].t <= t) ++k;
    const Key* a = &keys[k];
    const Key* b = k + 1 < keys.size() ? &keys[k + 1] : &keys[k];
    double w = 0;
    if (t <= keys.front().t) b = a;
    else if (b != a) w = 0.5 - 0.5 * std::cos(kPi * std::clamp((t - a->t) / (b->t - a->t), 0.0, 1.0));
    poses[f] = lerp(a->pose, b->pose, w);
    noise.apply(poses[f], t);
    rx[f] = a->x + w * (b->x - a->x);
    rz[f] = a->z + w * (b->z - a->z);
    rh[f] = a->h + w * (b->h - a->h);
  }
  const double heading0 = (uniform01(rng) - 0.5) * 0.6;
  for (int64_t f = 0; f < frames; ++f) {
    const int64_t n = std::min(f + 1, frames - 1);
    const double dx = (rx[n] - rx[f]) * kMotionFps, dz = (rz[n] - rz[f]) * kMotionFps;
    // Keyed offsets are in the starting frame; assemble_clip turns body-frame velocities by the heading, which
    // is heading0 + (rh - rh[0]): undo the keyed part of it.
    const double rel = rh[f] - rh[0];
    const double vx = dx * std::cos(rel) - dz * std::sin(rel), vz = dx * std::sin(rel) + dz * std::cos(rel);
    tr.push(poses[f], 0, vx, vz, (rh[n] - rh[f]) * kMotionFps, 0);
  }
  out.clip = assemble_clip(tr, skeleton, heading0);
  return out;
}

}  // namespace ude2::synth
