#include "synth/motion.h"

#include <torch/torch.h>

#include <algorithm>
#include <cmath>

#include "core/error.h"
#include "motion/fk.h"
#include "motion/rotations.h"

namespace ude2::synth {

namespace {

constexpr double kPi = 3.14159265358979323846;

double smoothstep(double x) {
  x = std::clamp(x, 0.0, 1.0);
  return x * x * (3 - 2 * x);
}
double ease(double x) { return 0.5 - 0.5 * std::cos(kPi * std::clamp(x, 0.0, 1.0)); }
// 0 -> 1 over [0, fade], 1 until end - fade, then back to 0.
double envelope(double t, double end, double fade) { return smoothstep(t / fade) * smoothstep((end - t) / fade); }
double uniform(std::mt19937_64& rng, double a, double b) {
  return a + (b - a) * (static_cast<double>(rng() >> 11) * (1.0 / 9007199254740992.0));
}

Quat qx(double a) { return {std::cos(a / 2), std::sin(a / 2), 0, 0}; }
Quat qy(double a) { return {std::cos(a / 2), 0, std::sin(a / 2), 0}; }
Quat qz(double a) { return {std::cos(a / 2), 0, 0, std::sin(a / 2)}; }

// Rotation of the left side's joint given as x, y, z angles (applied z first, then y, then x); the right side's
// is its mirror image through x = 0 (y and z angles negated).
Quat sided(int side, double ax, double ay, double az) {
  const double s = side == 0 ? 1.0 : -1.0;
  return quat_mul(qx(ax), quat_mul(qy(s * ay), qz(s * az)));
}

constexpr int kFingerBase[2] = {25, 40};  // first finger joint of the left / right hand

}  // namespace

// ---------------------------------------------------------------- quaternions

Quat quat_mul(const Quat& a, const Quat& b) {
  return {a.w * b.w - a.x * b.x - a.y * b.y - a.z * b.z, a.w * b.x + a.x * b.w + a.y * b.z - a.z * b.y,
          a.w * b.y - a.x * b.z + a.y * b.w + a.z * b.x, a.w * b.z + a.x * b.y - a.y * b.x + a.z * b.w};
}

Quat quat_axis(double ax, double ay, double az, double angle) {
  const double s = std::sin(angle / 2);
  return {std::cos(angle / 2), ax * s, ay * s, az * s};
}

Quat quat_from_rotvec(double rx, double ry, double rz) {
  const double a = std::sqrt(rx * rx + ry * ry + rz * rz);
  if (a < 1e-12) return {1, rx / 2, ry / 2, rz / 2};
  return quat_axis(rx / a, ry / a, rz / a, a);
}

std::array<double, 3> quat_to_rotvec(const Quat& q0) {
  Quat q = q0;
  if (q.w < 0) q = {-q.w, -q.x, -q.y, -q.z};
  const double n = std::sqrt(q.x * q.x + q.y * q.y + q.z * q.z);
  if (n < 1e-12) return {2 * q.x, 2 * q.y, 2 * q.z};
  const double angle = 2 * std::atan2(n, q.w);
  return {q.x / n * angle, q.y / n * angle, q.z / n * angle};
}

std::array<double, 3> quat_rotate(const Quat& q, const std::array<double, 3>& v) {
  const Quat p{0, v[0], v[1], v[2]};
  const Quat r = quat_mul(quat_mul(q, p), {q.w, -q.x, -q.y, -q.z});
  return {r.x, r.y, r.z};
}

Quat quat_slerp(const Quat& a, const Quat& b0, double t) {
  Quat b = b0;
  double d = a.w * b.w + a.x * b.x + a.y * b.y + a.z * b.z;
  if (d < 0) {
    b = {-b.w, -b.x, -b.y, -b.z};
    d = -d;
  }
  double wa, wb;
  if (d > 0.9995) {
    wa = 1 - t;
    wb = t;
  } else {
    const double th = std::acos(std::min(1.0, d));
    wa = std::sin((1 - t) * th) / std::sin(th);
    wb = std::sin(t * th) / std::sin(th);
  }
  Quat r{wa * a.w + wb * b.w, wa * a.x + wb * b.x, wa * a.y + wb * b.y, wa * a.z + wb * b.z};
  const double n = std::sqrt(r.w * r.w + r.x * r.x + r.y * r.y + r.z * r.z);
  return {r.w / n, r.x / n, r.y / n, r.z / n};
}

// ---------------------------------------------------------------- poses

// Pose is a plain aggregate of doubles; lerp and the noise treat it as kPoseDims numbers.
static_assert(sizeof(Pose) == kPoseDims * sizeof(double), "Pose must hold doubles only");

Pose lerp(const Pose& a, const Pose& b, double w) {
  Pose out;
  const double* pa = reinterpret_cast<const double*>(&a);
  const double* pb = reinterpret_cast<const double*>(&b);
  double* po = reinterpret_cast<double*>(&out);
  for (int i = 0; i < kPoseDims; ++i) po[i] = pa[i] + w * (pb[i] - pa[i]);
  return out;
}

void set_hand(Pose& p, int side, HandShape shape, double w) {
  double c[5], spread;
  switch (shape) {
    case HandShape::open:
      c[0] = c[1] = c[2] = c[3] = 0.05;
      c[4] = 0.0;
      spread = 0.22;
      break;
    case HandShape::fist:
      c[0] = c[1] = c[2] = c[3] = 1.5;
      c[4] = 1.0;
      spread = 0.0;
      break;
    case HandShape::point:
      c[0] = 0.05;
      c[1] = c[2] = c[3] = 1.5;
      c[4] = 0.9;
      spread = 0.0;
      break;
    case HandShape::relaxed:
    default:
      c[0] = 0.35;
      c[1] = 0.42;
      c[2] = 0.55;
      c[3] = 0.48;
      c[4] = 0.25;
      spread = 0.06;
      break;
  }
  for (int f = 0; f < 5; ++f) p.curl[side][f] += w * (c[f] - p.curl[side][f]);
  p.spread[side] += w * (spread - p.spread[side]);
}

JointQuats pose_to_joints(const Pose& p) {
  JointQuats j;
  j[0] = quat_mul(qy(p.pelvis_yaw), quat_mul(qx(p.pelvis_pitch), qz(-p.pelvis_roll)));
  const Quat spine = quat_mul(qy(p.spine_twist / 3), quat_mul(qx(p.spine_bend / 3), qz(-p.spine_side / 3)));
  j[3] = j[6] = j[9] = spine;
  j[12] = qx(p.neck_pitch);
  j[15] = quat_mul(qy(p.head_yaw), quat_mul(qx(p.head_pitch), qz(-p.head_roll)));
  for (int s = 0; s < 2; ++s) {
    j[1 + s] = sided(s, -p.hip_flex[s], 0, p.hip_abd[s]);
    j[4 + s] = qx(p.knee[s]);
    j[7 + s] = qx(-p.ankle[s]);
    j[13 + s] = sided(s, 0, 0, p.collar_up[s]);
    j[16 + s] = sided(s, -p.arm_fwd[s], 0, -p.arm_down[s]);
    j[18 + s] = sided(s, 0, -p.elbow[s], p.elbow_up[s]);
    j[20 + s] = sided(s, 0, p.wrist_side[s], -p.wrist_flex[s]);
    // Fingers: index, middle, pinky, ring, thumb; three joints each.
    const double spread_of[4] = {-1.0, 0.0, 1.0, 0.5};
    const double weight_of[3] = {0.9, 1.0, 0.7};
    for (int f = 0; f < 5; ++f) {
      for (int k = 0; k < 3; ++k) {
        const int joint = kFingerBase[s] + 3 * f + k;
        const double c = p.curl[s][f] * weight_of[k];
        if (f == 4) {
          j[joint] = k == 0 ? sided(s, 0, 0.6 * p.curl[s][4], -0.4 * p.curl[s][4]) : sided(s, 0, 0.3 * c, -0.6 * c);
        } else {
          j[joint] = sided(s, 0, k == 0 ? spread_of[f] * p.spread[s] : 0.0, -c);
        }
      }
    }
  }
  return j;
}

// ---------------------------------------------------------------- tracks

void Track::push(const Pose& p, double l, double x, double z, double yaw, double up) {
  joints.push_back(pose_to_joints(p));
  loco.push_back(l);
  vx.push_back(x);
  vz.push_back(z);
  yaw_rate.push_back(yaw);
  lift.push_back(up);
}

void append_blended(Track& a, const Track& b, int64_t blend) {
  blend = std::min({blend, a.size(), b.size()});
  const int64_t start = a.size() - blend;
  for (int64_t i = 0; i < b.size(); ++i) {
    if (i < blend) {
      const double w = smoothstep((i + 1.0) / (blend + 1.0));
      const int64_t k = start + i;
      for (int j = 0; j < kSmplxJoints; ++j) a.joints[k][j] = quat_slerp(a.joints[k][j], b.joints[i][j], w);
      auto mix = [&](std::vector<double>& x, const std::vector<double>& y) { x[k] += w * (y[i] - x[k]); };
      mix(a.loco, b.loco);
      mix(a.vx, b.vx);
      mix(a.vz, b.vz);
      mix(a.yaw_rate, b.yaw_rate);
      mix(a.lift, b.lift);
    } else {
      a.joints.push_back(b.joints[i]);
      a.loco.push_back(b.loco[i]);
      a.vx.push_back(b.vx[i]);
      a.vz.push_back(b.vz[i]);
      a.yaw_rate.push_back(b.yaw_rate[i]);
      a.lift.push_back(b.lift[i]);
    }
  }
}

std::vector<Pose> interpolate_keys(const std::vector<std::pair<double, Pose>>& keys, int64_t frames, double fps) {
  if (keys.empty()) throw std::invalid_argument("interpolate_keys: no keys");
  std::vector<Pose> out;
  out.reserve(frames);
  size_t k = 0;
  for (int64_t f = 0; f < frames; ++f) {
    const double t = f / fps;
    while (k + 1 < keys.size() && keys[k + 1].first <= t) ++k;
    if (t <= keys.front().first || k + 1 >= keys.size()) {
      out.push_back(t <= keys.front().first ? keys.front().second : keys.back().second);
      continue;
    }
    const double t0 = keys[k].first, t1 = keys[k + 1].first;
    out.push_back(lerp(keys[k].second, keys[k + 1].second, t1 > t0 ? ease((t - t0) / (t1 - t0)) : 1.0));
  }
  return out;
}

Skeleton varied_skeleton(std::mt19937_64& rng) {
  Skeleton s = smplx55();
  const double overall = uniform(rng, 0.92, 1.08);
  const double legs = overall * uniform(rng, 0.96, 1.04);
  const double arms = overall * uniform(rng, 0.96, 1.04);
  const double trunk = overall * uniform(rng, 0.96, 1.04);
  auto off = s.offsets.contiguous();
  std::vector<float> v(off.data_ptr<float>(), off.data_ptr<float>() + off.numel());
  for (int64_t j = 0; j < s.num_joints(); ++j) {
    double f = overall;
    if (j == 1 || j == 2 || j == 4 || j == 5 || j == 7 || j == 8 || j == 10 || j == 11) f = legs;
    else if (j == 3 || j == 6 || j == 9 || j == 12 || j == 15) f = trunk;
    else if ((j >= 16 && j <= 21) || j >= 25) f = arms;
    for (int c = 0; c < 3; ++c) v[j * 3 + c] = static_cast<float>(v[j * 3 + c] * f);
  }
  s.offsets = torch::tensor(v, torch::kFloat32).view({-1, 3});
  return s;
}

std::vector<float> positions_flat(const MotionClip& clip) {
  // The tensor-op rotation form, not the loops joint_positions takes: the world's float32 data is defined by it.
  const auto rotmats = axis_angle_to_matrix_tensor_ops(clip.rotations);
  const auto p = forward_kinematics(clip.skeleton, rotmats, clip.root_translation, clip.joint_offsets)
                     .positions.to(torch::kFloat32)
                     .contiguous();
  return std::vector<float>(p.data_ptr<float>(), p.data_ptr<float>() + p.numel());
}

MotionClip assemble_clip(const Track& track, const Skeleton& skeleton, double heading0, double fps) {
  const int64_t t_count = track.size();
  if (t_count == 0) throw std::invalid_argument("assemble_clip: empty track");
  const int64_t nj = skeleton.num_joints();
  std::vector<float> rot(t_count * nj * 3);
  for (int64_t t = 0; t < t_count; ++t)
    for (int64_t j = 0; j < nj; ++j) {
      const auto r = quat_to_rotvec(track.joints[t][j]);
      for (int c = 0; c < 3; ++c) rot[(t * nj + j) * 3 + c] = static_cast<float>(r[c]);
    }
  MotionClip local;
  local.skeleton = skeleton;
  local.fps = fps;
  local.rotations = torch::tensor(rot, torch::kFloat32).view({t_count, nj, 3});
  local.root_translation = torch::zeros({t_count, 3}, torch::kFloat32);
  const auto p = positions_flat(local);
  auto at = [&](int64_t t, int64_t j, int c) { return static_cast<double>(p[(t * nj + j) * 3 + c]); };

  std::vector<double> heading(t_count), px(t_count, 0.0), pz(t_count, 0.0), root_y(t_count);
  heading[0] = heading0;
  for (int64_t t = 1; t < t_count; ++t) heading[t] = heading[t - 1] + track.yaw_rate[t - 1] / fps;
  auto turn = [&](double h, double x, double z) {
    return std::array<double, 2>{x * std::cos(h) + z * std::sin(h), -x * std::sin(h) + z * std::cos(h)};
  };
  for (int64_t t = 0; t < t_count; ++t) {
    double lowest = 1e9;
    for (int64_t j = 0; j < nj; ++j) lowest = std::min(lowest, at(t, j, 1));
    root_y[t] = -lowest + track.lift[t];
  }
  for (int64_t t = 0; t + 1 < t_count; ++t) {
    // Stance foot: the side whose ankle/foot is lower at frame t; it keeps its world position to frame t + 1.
    const double left = std::min(at(t, 7, 1), at(t, 10, 1)), right = std::min(at(t, 8, 1), at(t, 11, 1));
    const int64_t foot = left <= right ? 10 : 11;
    const auto a = turn(heading[t], at(t, foot, 0), at(t, foot, 2));
    const auto b = turn(heading[t + 1], at(t + 1, foot, 0), at(t + 1, foot, 2));
    const auto v = turn(heading[t], track.vx[t] / fps, track.vz[t] / fps);
    const double l = track.loco[t];
    px[t + 1] = px[t] + l * (a[0] - b[0]) + (1 - l) * v[0];
    pz[t + 1] = pz[t] + l * (a[1] - b[1]) + (1 - l) * v[1];
  }
  std::vector<float> trans(t_count * 3);
  for (int64_t t = 0; t < t_count; ++t) {
    trans[t * 3] = static_cast<float>(px[t]);
    trans[t * 3 + 1] = static_cast<float>(root_y[t]);
    trans[t * 3 + 2] = static_cast<float>(pz[t]);
    const auto r = quat_to_rotvec(quat_mul(qy(heading[t]), track.joints[t][0]));
    for (int c = 0; c < 3; ++c) rot[(t * nj) * 3 + c] = static_cast<float>(r[c]);
  }
  MotionClip clip;
  clip.skeleton = skeleton;
  clip.fps = fps;
  clip.root_translation = torch::tensor(trans, torch::kFloat32).view({t_count, 3});
  clip.rotations = torch::tensor(rot, torch::kFloat32).view({t_count, nj, 3});
  return clip;
}

PoseNoise::PoseNoise(std::mt19937_64& rng, double scale) {
  terms_.resize(kPoseDims);
  for (auto& t : terms_) {
    t = {scale * uniform(rng, 0.3, 1.0),       uniform(rng, 0.1, 0.5), uniform(rng, 0, 2 * kPi),
         0.5 * scale * uniform(rng, 0.3, 1.0), uniform(rng, 0.5, 1.3), uniform(rng, 0, 2 * kPi)};
  }
}

void PoseNoise::apply(Pose& p, double t) const {
  double* v = reinterpret_cast<double*>(&p);
  for (int i = 0; i < kPoseDims; ++i) {
    const auto& a = terms_[i];
    v[i] += a[0] * std::sin(2 * kPi * a[1] * t + a[2]) + a[3] * std::sin(2 * kPi * a[4] * t + a[5]);
  }
}

// ---------------------------------------------------------------- vocabulary

std::string action_name(Action a) {
  switch (a) {
    case Action::idle: return "idle";
    case Action::walk: return "walk";
    case Action::run: return "run";
    case Action::jump: return "jump";
    case Action::turn: return "turn";
    case Action::wave: return "wave";
    case Action::raise_hand: return "raise_hand";
    case Action::kick: return "kick";
    case Action::squat: return "squat";
    case Action::sit_down: return "sit_down";
    case Action::crawl: return "crawl";
    case Action::bow: return "bow";
    case Action::dance: return "dance";
    case Action::gesture: return "gesture";
  }
  return "?";
}
std::string direction_name(Direction d) {
  switch (d) {
    case Direction::none: return "none";
    case Direction::forward: return "forward";
    case Direction::backward: return "backward";
    case Direction::left: return "left";
    case Direction::right: return "right";
    case Direction::clockwise: return "clockwise";
    case Direction::counterclockwise: return "counterclockwise";
  }
  return "?";
}
std::string speed_name(Speed s) { return s == Speed::slow ? "slow" : s == Speed::fast ? "fast" : "normal"; }
std::string side_name(Side s) {
  return s == Side::left ? "left" : s == Side::right ? "right" : s == Side::both ? "both" : "none";
}
std::string style_name(Style s) {
  switch (s) {
    case Style::energetic: return "energetic";
    case Style::tired: return "tired";
    case Style::elderly: return "elderly";
    case Style::happy: return "happy";
    default: return "neutral";
  }
}
std::vector<Action> all_actions() {
  return {Action::idle, Action::walk,  Action::run,      Action::jump,  Action::turn, Action::wave,  Action::raise_hand,
          Action::kick, Action::squat, Action::sit_down, Action::crawl, Action::bow,  Action::dance, Action::gesture};
}

std::vector<Direction> directions_for(Action a) {
  switch (a) {
    case Action::walk:
      return {Direction::forward, Direction::backward,  Direction::left,
              Direction::right,   Direction::clockwise, Direction::counterclockwise};
    case Action::run:
      return {Direction::forward, Direction::backward, Direction::clockwise, Direction::counterclockwise};
    case Action::jump: return {Direction::none, Direction::forward, Direction::backward};
    case Action::turn: return {Direction::left, Direction::right};
    case Action::crawl: return {Direction::forward};
    default: return {Direction::none};
  }
}

std::vector<Side> sides_for(Action a) {
  switch (a) {
    case Action::wave:
    case Action::raise_hand:
    case Action::gesture: return {Side::right, Side::left, Side::both};
    case Action::kick: return {Side::right, Side::left};
    default: return {Side::none};
  }
}

Primitive random_primitive(std::mt19937_64& rng) {
  // Locomotion and hand actions are drawn more often: they carry the paired modifiers.
  static const std::vector<std::pair<Action, int>> weights = {
      {Action::walk, 8},       {Action::run, 4},   {Action::jump, 3},    {Action::turn, 3},     {Action::wave, 4},
      {Action::raise_hand, 4}, {Action::kick, 3},  {Action::squat, 2},   {Action::sit_down, 2}, {Action::crawl, 1},
      {Action::bow, 2},        {Action::dance, 2}, {Action::gesture, 2}, {Action::idle, 1}};
  int total = 0;
  for (const auto& w : weights) total += w.second;
  int pick = static_cast<int>(rng() % static_cast<uint64_t>(total));
  Primitive p;
  for (const auto& w : weights) {
    if (pick < w.second) {
      p.action = w.first;
      break;
    }
    pick -= w.second;
  }
  const auto dirs = directions_for(p.action);
  p.direction = dirs[rng() % dirs.size()];
  const auto sides = sides_for(p.action);
  p.side = sides[rng() % sides.size()];
  const uint64_t sp = rng() % 5;
  p.speed = sp == 0 ? Speed::slow : sp == 1 ? Speed::fast : Speed::normal;
  const uint64_t st = rng() % 10;
  p.style = st == 0   ? Style::energetic
            : st == 1 ? Style::tired
            : st == 2 ? Style::elderly
            : st == 3 ? Style::happy
                      : Style::neutral;
  p.amplitude = uniform(rng, 0.85, 1.15);
  return p;
}

// ---------------------------------------------------------------- primitive curves

namespace {

struct Ctx {
  double tempo = 1, amp = 1;
  Pose base;
};

Ctx make_ctx(const Primitive& p, std::mt19937_64& rng) {
  Ctx c;
  c.tempo = uniform(rng, 0.92, 1.08) * (p.speed == Speed::slow ? 0.65 : p.speed == Speed::fast ? 1.45 : 1.0);
  c.amp = p.amplitude * uniform(rng, 0.92, 1.08) * (p.speed == Speed::slow ? 0.9 : p.speed == Speed::fast ? 1.15 : 1.0);
  Pose& b = c.base;
  for (int s = 0; s < 2; ++s) {
    b.elbow[s] = 0.15;
    set_hand(b, s, HandShape::relaxed);
  }
  switch (p.style) {
    case Style::energetic:
      c.tempo *= 1.2;
      c.amp *= 1.3;
      b.spine_bend = -0.05;
      b.head_pitch = -0.08;
      break;
    case Style::tired:
      c.tempo *= 0.8;
      c.amp *= 0.75;
      b.spine_bend = 0.25;
      b.head_pitch = 0.3;
      b.arm_down[0] = b.arm_down[1] = 1.42;
      break;
    case Style::elderly:
      c.tempo *= 0.7;
      c.amp *= 0.6;
      b.spine_bend = 0.4;
      b.neck_pitch = -0.15;
      b.head_pitch = 0.1;
      for (int s = 0; s < 2; ++s) {
        b.knee[s] = 0.15;
        b.hip_flex[s] = 0.1;
        b.elbow[s] = 0.35;
      }
      break;
    case Style::happy:
      c.tempo *= 1.1;
      c.amp *= 1.1;
      b.head_pitch = -0.12;
      b.spine_bend = -0.03;
      break;
    default: break;
  }
  return c;
}

double default_duration(Action a, std::mt19937_64& rng) {
  switch (a) {
    case Action::walk: return uniform(rng, 3.0, 5.0);
    case Action::run: return uniform(rng, 2.5, 4.0);
    case Action::jump: return uniform(rng, 1.8, 2.3);
    case Action::turn: return uniform(rng, 1.6, 2.4);
    case Action::wave: return uniform(rng, 2.5, 3.5);
    case Action::raise_hand: return uniform(rng, 2.5, 3.5);
    case Action::kick: return uniform(rng, 1.5, 2.0);
    case Action::squat: return uniform(rng, 3.0, 4.5);
    case Action::sit_down: return uniform(rng, 3.0, 4.0);
    case Action::crawl: return uniform(rng, 3.5, 5.0);
    case Action::bow: return uniform(rng, 2.2, 3.0);
    case Action::dance: return uniform(rng, 3.5, 5.0);
    case Action::gesture: return uniform(rng, 3.0, 4.5);
    case Action::idle: return uniform(rng, 2.0, 3.5);
  }
  return 3.0;
}

// One walking/running step cycle on top of `b`: phase in radians (left leg forward at sin = 1).
void legs_cycle(Pose& q, double phase, double hip_amp, double knee_amp, double arm_amp, bool sideways, bool to_left) {
  for (int s = 0; s < 2; ++s) {
    const double ph = phase + (s == 0 ? 0.0 : kPi);
    if (!sideways) {
      // Stance (u < stance): the hip extends at a constant rate, so the body moves at a steady speed and the two
      // feet move alike in double support; swing: a C1 Hermite back to the front, the knee lifting the foot.
      const double stance = hip_amp > 0.5 ? 0.5 : 0.6;
      double u = ph / (2 * kPi);
      u -= std::floor(u);
      const double c = 2 * hip_amp / stance;  // hip rate in stance, per cycle
      double hip, knee;
      if (u < stance) {
        hip = hip_amp * (1 - 2 * u / stance);
        knee = 0.08 + 0.12 * std::sin(kPi * u / stance);
      } else {
        const double x = (u - stance) / (1 - stance), m = -c * (1 - stance);
        const double x2 = x * x, x3 = x2 * x;
        hip = (2 * x3 - 3 * x2 + 1) * -hip_amp + (x3 - 2 * x2 + x) * m + (-2 * x3 + 3 * x2) * hip_amp + (x3 - x2) * m;
        knee = 0.08 + knee_amp * std::pow(std::sin(kPi * x), 2);
      }
      q.hip_flex[s] += hip;
      q.knee[s] += knee;
      q.ankle[s] += 0.12 * std::sin(ph + 0.6);
      q.arm_fwd[s] += -arm_amp * std::sin(ph + kPi / 2);
      q.elbow[s] += 0.5 * arm_amp * (1 + std::sin(-ph - kPi / 2)) * 0.5;
    } else {
      // Side steps: both hips open together (feet apart) while the leading leg is lifted, close while the other is.
      const bool leading = (s == 0) == to_left;
      q.hip_abd[s] += hip_amp * 0.6 * (0.5 + 0.5 * std::sin(phase));
      const double lift = leading ? std::max(0.0, std::cos(phase)) : std::max(0.0, -std::cos(phase));
      q.knee[s] += 0.08 + 0.7 * knee_amp * std::pow(lift, 1.5);
      q.hip_flex[s] += 0.35 * knee_amp * std::pow(lift, 1.5);
    }
  }
  q.pelvis_yaw += 0.06 * hip_amp * std::sin(phase);
  q.spine_twist += -0.1 * hip_amp * std::sin(phase);
}

}  // namespace

Track primitive_track(const Primitive& prim, std::mt19937_64& rng) {
  Ctx c = make_ctx(prim, rng);
  const double duration = prim.duration > 0 ? prim.duration : default_duration(prim.action, rng) / std::sqrt(c.tempo);
  const int64_t frames = std::max<int64_t>(8, static_cast<int64_t>(std::lround(duration * kMotionFps)));
  const double phase0 = uniform(rng, 0, 2 * kPi);
  const PoseNoise noise(rng, 0.02);
  const double a = c.amp;
  const bool left_side = prim.side == Side::left || prim.side == Side::both;
  const bool right_side = prim.side == Side::right || prim.side == Side::both || prim.side == Side::none;
  const bool use_side[2] = {left_side, prim.action == Action::kick ? prim.side == Side::right : right_side};
  Track tr;
  std::vector<std::pair<double, Pose>> keys;  // for keyed actions (jump, kick, bow, sit)
  auto key_pose = [&](double t) -> Pose {
    // Pose at time t of a keyed action (linear search: few keys).
    size_t k = 0;
    while (k + 1 < keys.size() && keys[k + 1].first <= t) ++k;
    if (t <= keys.front().first) return keys.front().second;
    if (k + 1 >= keys.size()) return keys.back().second;
    const double t0 = keys[k].first, t1 = keys[k + 1].first;
    return lerp(keys[k].second, keys[k + 1].second, ease((t - t0) / (t1 - t0)));
  };

  const double D = frames / kMotionFps;
  switch (prim.action) {
    case Action::jump: {
      Pose stand = c.base, crouch = c.base, push = c.base, land = c.base;
      for (int s = 0; s < 2; ++s) {
        crouch.hip_flex[s] = 0.75 * a;
        crouch.knee[s] = 1.4 * a;
        crouch.ankle[s] = 0.6 * a;
        crouch.arm_fwd[s] = -0.5;
        crouch.elbow[s] = 0.3;
        push.hip_flex[s] = 0.05;
        push.knee[s] = 0.05;
        push.ankle[s] = -0.4;
        push.arm_fwd[s] = 1.3 * a;
        push.elbow[s] = 0.3;
        land.hip_flex[s] = 0.6 * a;
        land.knee[s] = 1.1 * a;
        land.ankle[s] = 0.5 * a;
        land.arm_fwd[s] = 0.6;
      }
      crouch.spine_bend = 0.4 * a;
      land.spine_bend = 0.3 * a;
      const double s = D / 2.0;
      keys = {{0, stand}, {0.55 * s, crouch}, {0.8 * s, push}, {1.25 * s, push}, {1.4 * s, land}, {1.95 * s, stand}};
      const double h = 0.3 * a, t_up = 0.8 * s, t_down = 1.3 * s;
      const double dir = prim.direction == Direction::forward    ? 1.0
                         : prim.direction == Direction::backward ? -0.6
                                                                 : 0.0;
      for (int64_t f = 0; f < frames; ++f) {
        const double t = f / kMotionFps;
        Pose q = key_pose(t);
        noise.apply(q, t);
        const bool air = t > t_up && t < t_down;
        const double u = (t - t_up) / (t_down - t_up);
        tr.push(q, 0, 0, air ? dir * 1.6 * a * 1.5708 * std::sin(kPi * u) : 0.0, 0, air ? 4 * h * u * (1 - u) : 0.0);
      }
      return tr;
    }
    case Action::kick: {
      const int s = prim.side == Side::left ? 0 : 1;
      Pose stand = c.base, chamber = c.base, extend = c.base;
      chamber.hip_flex[s] = 1.0 * a;
      chamber.knee[s] = 1.5;
      extend.hip_flex[s] = 1.35 * a;
      extend.knee[s] = 0.05;
      extend.ankle[s] = -0.4;
      for (Pose* q : {&chamber, &extend}) {
        q->spine_bend = -0.2;
        q->arm_down[0] = q->arm_down[1] = 0.9;
        q->elbow[0] = q->elbow[1] = 0.8;
        q->hip_abd[1 - s] = 0.05;
      }
      const double s1 = D / 1.6;
      keys = {{0.1 * s1, stand}, {0.45 * s1, chamber}, {0.62 * s1, extend}, {0.85 * s1, chamber}, {1.35 * s1, stand}};
      break;
    }
    case Action::bow: {
      Pose stand = c.base, down = c.base;
      const double pitch = 0.45 * a, bend = 0.55 * a;
      down.pelvis_pitch = pitch;
      down.spine_bend = c.base.spine_bend + bend;
      down.head_pitch = 0.3;
      for (int s = 0; s < 2; ++s) {
        down.hip_flex[s] = c.base.hip_flex[s] + pitch;
        down.arm_fwd[s] = 0.25;
      }
      keys = {{0.15 * D, stand}, {0.42 * D, down}, {0.62 * D, down}, {0.92 * D, stand}};
      break;
    }
    case Action::sit_down: {
      Pose stand = c.base, sit = c.base;
      for (int s = 0; s < 2; ++s) {
        sit.hip_flex[s] = 1.5;
        sit.knee[s] = 1.5;
        sit.ankle[s] = 0.0;
        sit.hip_abd[s] = 0.08;
        sit.arm_fwd[s] = 0.5;
        sit.elbow[s] = 0.9;
        sit.wrist_flex[s] = 0.2;
      }
      sit.spine_bend = c.base.spine_bend + 0.15;
      keys = {{0.1 * D, stand}, {0.3 * D, lerp(stand, sit, 0.3)}, {0.6 * D, sit}, {D, sit}};
      break;
    }
    default: break;
  }

  const double circle = 2 * kPi / D * uniform(rng, 0.5, 1.0);  // yaw rate on a circle: a half to a full turn
  const double turn_angle = (rng() % 2 ? kPi / 2 : kPi) * (prim.direction == Direction::right ? -1.0 : 1.0);
  const int squats = std::max(1, static_cast<int>(D / (1.6 / c.tempo)));
  for (int64_t f = 0; f < frames; ++f) {
    const double t = f / kMotionFps;
    Pose q = keys.empty() ? c.base : key_pose(t);
    double loco = 0, vx = 0, vz = 0, yaw = 0, lift = 0;
    switch (prim.action) {
      case Action::walk:
      case Action::run: {
        const bool run = prim.action == Action::run;
        const double freq = (run ? 1.35 : 0.9) * c.tempo;
        const bool back = prim.direction == Direction::backward;
        const bool side = prim.direction == Direction::left || prim.direction == Direction::right;
        const double ramp = smoothstep(t / 0.4) * smoothstep((D - t) / 0.4);
        const double phase = phase0 + (back ? -1.0 : 1.0) * 2 * kPi * freq * t;
        const double hip = (run ? 0.65 : 0.42) * std::min(a, 1.4) * (back ? 0.8 : 1.0);
        const double knee = (run ? 1.5 : 0.85) * std::min(a, 1.3);
        legs_cycle(q, phase, hip * (0.3 + 0.7 * ramp), knee * (0.3 + 0.7 * ramp), (run ? 0.7 : 0.35) * a * ramp, side,
                   prim.direction == Direction::left);
        if (run) {
          q.spine_bend += 0.15;
          for (int s = 0; s < 2; ++s) {
            q.elbow[s] += 1.2;
            set_hand(q, s, HandShape::fist, 0.7);
          }
          lift = 0.04 * ramp * std::max(0.0, -std::cos(2 * phase));
        }
        loco = 1;
        if (prim.direction == Direction::clockwise) yaw = -circle * ramp;
        if (prim.direction == Direction::counterclockwise) yaw = circle * ramp;
        break;
      }
      case Action::turn: {
        const double bump = std::sin(kPi * std::clamp(t / D, 0.0, 1.0));
        yaw = turn_angle * kPi / (2 * D) * bump;
        legs_cycle(q, phase0 + 2 * kPi * 1.1 * c.tempo * t, 0.08 * bump, 0.55 * bump, 0.05, false, false);
        q.head_yaw += 0.25 * (turn_angle > 0 ? 1 : -1) * bump;
        break;
      }
      case Action::wave:
      case Action::raise_hand: {
        const double e = envelope(t, D, 0.6 / c.tempo);
        for (int s = 0; s < 2; ++s) {
          if (!use_side[s]) continue;
          Pose up = q;
          if (prim.action == Action::wave) {
            up.arm_down[s] = -0.35 * a;
            up.arm_fwd[s] = 0.35;
            up.elbow[s] = 0.1;
            up.elbow_up[s] = 1.25 + 0.4 * a * std::sin(2 * kPi * 2.0 * c.tempo * t + phase0);
            up.wrist_side[s] = 0.2 * std::sin(2 * kPi * 2.0 * c.tempo * t + phase0);
          } else {
            up.arm_down[s] = -1.35 * std::min(a, 1.15);
            up.arm_fwd[s] = 0.15;
            up.elbow[s] = 0.05;
          }
          set_hand(up, s, HandShape::open);
          const Pose mixed = lerp(q, up, e);
          q.arm_down[s] = mixed.arm_down[s];
          q.arm_fwd[s] = mixed.arm_fwd[s];
          q.elbow[s] = mixed.elbow[s];
          q.elbow_up[s] = mixed.elbow_up[s];
          q.wrist_side[s] = mixed.wrist_side[s];
          for (int k = 0; k < 5; ++k) q.curl[s][k] = mixed.curl[s][k];
          q.spread[s] = mixed.spread[s];
        }
        q.spine_side += 0.06 * e * ((use_side[1] ? -1 : 0) + (use_side[0] ? 1 : 0));
        break;
      }
      case Action::squat: {
        const double u = 0.5 - 0.5 * std::cos(2 * kPi * squats * t / D);
        const double hip = 1.3 * std::min(a, 1.15) * u, knee = 1.9 * std::min(a, 1.15) * u;
        for (int s = 0; s < 2; ++s) {
          q.hip_flex[s] += hip;
          q.knee[s] += knee;
          q.ankle[s] += knee - hip;
          q.arm_fwd[s] += 1.4 * u;
          q.elbow[s] += 0.1 * u;
        }
        q.spine_bend += 0.45 * u;
        break;
      }
      case Action::crawl: {
        const double phase = phase0 + 2 * kPi * 0.7 * c.tempo * t;
        q = c.base;
        q.pelvis_pitch = 1.4;
        q.spine_bend = -0.15;
        q.neck_pitch = -0.4;
        q.head_pitch = -0.5;
        for (int s = 0; s < 2; ++s) {
          const double ph = phase + (s == 0 ? 0.0 : kPi);
          q.hip_flex[s] = 1.45 + 0.25 * a * std::sin(ph);
          q.knee[s] = 1.45 + 0.2 * std::max(0.0, std::cos(ph));
          q.ankle[s] = -0.3;
          q.arm_down[s] = 1.35;
          q.arm_fwd[s] = 1.45 + 0.25 * a * std::sin(ph + kPi);
          q.elbow[s] = 0.1;
          set_hand(q, s, HandShape::open);
        }
        vz = 0.35 * c.tempo * a * smoothstep(t / 0.5) * smoothstep((D - t) / 0.5);
        break;
      }
      case Action::dance: {
        const double beat = 2 * kPi * 1.9 * c.tempo * t + phase0;
        const double bounce = 0.5 - 0.5 * std::cos(beat);
        for (int s = 0; s < 2; ++s) {
          q.knee[s] += 0.35 * a * bounce;
          q.hip_flex[s] += 0.18 * a * bounce;
          q.ankle[s] += 0.17 * a * bounce;
          const double arm = std::sin(beat / 2 + (s == 0 ? 0.0 : kPi));
          q.arm_down[s] = 0.6 - 0.9 * a * arm;
          q.elbow[s] = 0.9 + 0.3 * arm;
          set_hand(q, s, HandShape::fist, 0.6);
        }
        q.pelvis_roll += 0.08 * a * std::sin(beat / 2);
        q.head_pitch += 0.1 * a * bounce;
        vx = 0.25 * a * std::cos(beat / 4);
        break;
      }
      case Action::gesture: {
        const double beat = 2 * kPi * 1.4 * c.tempo * t + phase0;
        const double e = envelope(t, D, 0.5);
        for (int s = 0; s < 2; ++s) {
          if (!use_side[s]) continue;
          const double stroke = std::pow(0.5 - 0.5 * std::cos(beat + s), 2.0);
          q.arm_fwd[s] += e * (0.6 + 0.35 * a * stroke);
          q.elbow[s] += e * (1.1 + 0.3 * a * stroke);
          q.arm_down[s] -= e * 0.15;
          q.wrist_flex[s] -= e * 0.3 * stroke;
          set_hand(q, s, (static_cast<int>(t * 1.4 * c.tempo) % 3 == 2) ? HandShape::point : HandShape::open, e * 0.8);
        }
        q.head_pitch += 0.08 * std::sin(beat);
        break;
      }
      case Action::idle: {
        q.pelvis_roll += 0.04 * std::sin(2 * kPi * 0.25 * t + phase0);
        q.spine_bend += 0.02 * std::sin(2 * kPi * 0.3 * t);
        q.head_yaw += 0.35 * a * std::sin(2 * kPi * 0.15 * t + phase0);
        for (int s = 0; s < 2; ++s) q.knee[s] += 0.06 * (1 + std::sin(2 * kPi * 0.25 * t + phase0 + s * kPi));
        break;
      }
      default: break;
    }
    noise.apply(q, t);
    tr.push(q, loco, vx, vz, yaw, lift);
  }
  return tr;
}

GeneratedMotion generate_motion(const std::vector<Primitive>& primitives, uint64_t seed) {
  if (primitives.empty()) throw UserError("synth: generate_motion needs at least one primitive");
  std::mt19937_64 rng(seed);
  const Skeleton skeleton = varied_skeleton(rng);
  const double heading0 = uniform(rng, -kPi, kPi);
  const int64_t blend = 12;  // 0.4 s at 30 fps
  GeneratedMotion out;
  Track all;
  for (const auto& p : primitives) {
    Track t = primitive_track(p, rng);
    const int64_t begin = all.size() == 0 ? 0 : all.size() - std::min<int64_t>(blend, std::min(all.size(), t.size()));
    if (all.size() == 0) all = std::move(t);
    else append_blended(all, t, blend);
    out.spans.push_back({begin / kMotionFps, all.size() / kMotionFps});
  }
  out.clip = assemble_clip(all, skeleton, heading0);
  return out;
}

}  // namespace ude2::synth
