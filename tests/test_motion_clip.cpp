#include <catch2/catch.hpp>

#include <cmath>

#include "core/error.h"
#include "motion/clip.h"
#include "motion/fk.h"
#include "motion/rotations.h"

using namespace ude2;
using Catch::Matchers::Contains;

namespace {

constexpr double kPi = 3.14159265358979323846;

double max_abs(const torch::Tensor& a, const torch::Tensor& b) {
  return (a.to(torch::kDouble) - b.to(torch::kDouble)).abs().max().item<double>();
}

MotionClip random_clip(const Skeleton& s, int64_t frames, double fps, uint64_t seed) {
  torch::manual_seed(seed);
  MotionClip c;
  c.skeleton = s;
  c.fps = fps;
  c.root_translation = torch::randn({frames, 3});
  c.rotations = torch::randn({frames, s.num_joints(), 3}) * 0.6;
  return c;
}

// A left/right symmetric 8-joint body: pelvis, two legs, spine, two arms (lateral axis x).
Skeleton symmetric_body() {
  Skeleton s;
  s.name = "sym8";
  s.joints = {"pelvis", "left_hip", "right_hip", "left_knee", "right_knee", "spine", "left_shoulder", "right_shoulder"};
  s.parents = {-1, 0, 0, 1, 2, 0, 5, 5};
  s.offsets = torch::tensor({0.0f,   0.0f,  0.0f,  0.1f, -0.1f, 0.02f,  -0.1f, -0.1f, 0.02f, 0.01f, -0.4f, 0.03f,
                             -0.01f, -0.4f, 0.03f, 0.0f, 0.3f,  -0.02f, 0.2f,  0.1f,  0.01f, -0.2f, 0.1f,  0.01f})
                  .view({8, 3});
  return s;
}

}  // namespace

TEST_CASE("validate names the clip and the rule", "[clip]") {
  auto c = random_clip(smpl24(), 4, 30, 1);
  CHECK_NOTHROW(c.validate("clip"));
  CHECK(c.num_frames() == 4);
  CHECK(c.duration() == Approx(4.0 / 30));
  auto bad = c;
  bad.rotations = torch::zeros({4, 23, 3});
  CHECK_THROWS_WITH(bad.validate("walk.bvh"), Contains("walk.bvh") && Contains("expected [4, 24, 3]"));
  bad = c;
  bad.root_translation = torch::zeros({4, 2});
  CHECK_THROWS_WITH(bad.validate("x"), Contains("expected [T, 3]"));
  bad = c;
  bad.rotations = c.rotations.clone();
  bad.rotations[2][3][1] = std::nanf("");
  CHECK_THROWS_WITH(bad.validate("x"), Contains("non-finite"));
  bad = c;
  bad.fps = 0;
  CHECK_THROWS_WITH(bad.validate("x"), Contains("fps"));
  bad = c;
  bad.joint_offsets = torch::zeros({3, 24, 3});
  CHECK_THROWS_WITH(bad.validate("x"), Contains("joint_offsets"));
}

TEST_CASE("slice keeps frames [begin, end) and checks the range", "[clip]") {
  auto c = random_clip(smpl24(), 10, 30, 2);
  c.joint_offsets = c.skeleton.offsets.expand({10, 24, 3}).clone();
  auto s = slice(c, 3, 7);
  CHECK(s.num_frames() == 4);
  CHECK(max_abs(s.rotations, c.rotations.narrow(0, 3, 4)) == 0.0);
  CHECK(max_abs(s.root_translation[0], c.root_translation[3]) == 0.0);
  CHECK(s.joint_offsets.size(0) == 4);
  CHECK(slice(c, 5, 5).num_frames() == 0);
  CHECK_THROWS_WITH(slice(c, 4, 11), Contains("[4, 11)") && Contains("10 frames"));
  CHECK_THROWS_AS(slice(c, -1, 2), UserError);
  CHECK_THROWS_AS(slice(c, 5, 4), UserError);
}

TEST_CASE("resample: exact integer ratios pick every n-th frame", "[clip]") {
  auto c = random_clip(smpl24(), 21, 120, 3);
  auto r = resample(c, 30);
  CHECK(r.fps == 30);
  CHECK(r.num_frames() == 6);  // floor(20 * 30 / 120) + 1
  CHECK(max_abs(r.rotations, c.rotations.slice(0, 0, 21, 4)) == 0.0);
  CHECK(max_abs(r.root_translation, c.root_translation.slice(0, 0, 21, 4)) == 0.0);
  // Same rate: unchanged.
  CHECK(max_abs(resample(c, 120).rotations, c.rotations) == 0.0);
  CHECK_THROWS_AS(resample(c, 0), UserError);
}

TEST_CASE("resample: arbitrary ratios slerp rotations and lerp translation", "[clip]") {
  // A joint turning about z by 0.1 rad per frame, the root moving 1 unit per frame along x.
  MotionClip c;
  c.skeleton = smpl24();
  c.fps = 30;
  const int64_t t = 10;
  c.rotations = torch::zeros({t, 24, 3});
  c.root_translation = torch::zeros({t, 3});
  for (int64_t k = 0; k < t; ++k) {
    c.rotations[k][5][2] = 0.1f * k;
    c.root_translation[k][0] = static_cast<float>(k);
  }
  auto r = resample(c, 20);      // source step 1.5 frames
  REQUIRE(r.num_frames() == 7);  // floor(9 * 20 / 30) + 1
  for (int64_t k = 0; k < 7; ++k) {
    CHECK(r.rotations[k][5][2].item<float>() == Approx(0.15 * k).margin(1e-5));
    CHECK(r.root_translation[k][0].item<float>() == Approx(1.5 * k).margin(1e-5));
  }
  CHECK(r.rotations.select(1, 4).abs().max().item<float>() < 1e-6);
  // Up-sampling 30 -> 60: 2T - 1 frames; odd frames are midpoints.
  auto up = resample(c, 60);
  REQUIRE(up.num_frames() == 19);
  CHECK(up.rotations[3][5][2].item<float>() == Approx(0.15).margin(1e-5));
  CHECK(up.root_translation[18][0].item<float>() == Approx(9.0).margin(1e-5));
  // A general rotation: the midpoint is the slerp midpoint of the neighbours.
  auto g = random_clip(smpl24(), 3, 30, 4);
  auto gu = resample(g, 60);
  auto q0 = axis_angle_to_quaternion(g.rotations[0]), q1 = axis_angle_to_quaternion(g.rotations[1]);
  auto mid = quaternion_slerp(q0, q1, torch::full({24}, 0.5));
  CHECK(max_abs(axis_angle_to_matrix(gu.rotations[1]), quaternion_to_matrix(mid)) < 1e-5);
}

TEST_CASE("mirror twice is the identity; mirrored FK = reflected and swapped FK on a symmetric skeleton", "[clip]") {
  auto sym = symmetric_body();
  sym.validate();
  auto c = random_clip(sym, 6, 30, 5);
  auto m = mirror(c);
  auto mm = mirror(m);
  CHECK(max_abs(mm.rotations, c.rotations) < 1e-7);
  CHECK(max_abs(mm.root_translation, c.root_translation) < 1e-7);
  // Axis-angle (x, y, z) -> (x, -y, -z) on the partner joint; translation x -> -x.
  CHECK(m.rotations[0][1][0].item<float>() == c.rotations[0][2][0].item<float>());
  CHECK(m.rotations[0][1][1].item<float>() == -c.rotations[0][2][1].item<float>());
  CHECK(m.root_translation[0][0].item<float>() == -c.root_translation[0][0].item<float>());

  auto p = joint_positions(c);
  auto pm = joint_positions(m);
  const auto pairs = mirror_pairs(sym);
  auto swapped = p.index_select(1, torch::tensor(pairs, torch::kLong)) * torch::tensor({-1.0f, 1.0f, 1.0f});
  CHECK(max_abs(pm, swapped) < 1e-5);
  // The mirrored left knee is where the right knee was, reflected.
  CHECK(max_abs(pm.select(1, 3), p.select(1, 4) * torch::tensor({-1.0f, 1.0f, 1.0f})) < 1e-5);

  // SMPL's rest offsets are nearly but not exactly symmetric: the same identity holds to a few centimetres.
  auto s = random_clip(smpl24(), 4, 30, 6);
  s.rotations = s.rotations * 0.5;
  auto ps = joint_positions(s);
  auto pms = joint_positions(mirror(s));
  auto sw = ps.index_select(1, torch::tensor(mirror_pairs(s.skeleton), torch::kLong)) *
            torch::tensor({-1.0f, 1.0f, 1.0f});
  CHECK(max_abs(pms, sw) < 0.1);
  CHECK(max_abs(mirror(mirror(s)).rotations, s.rotations) < 1e-7);

  // Per-frame offsets are swapped and reflected too.
  c.joint_offsets = sym.offsets.expand({6, 8, 3}).clone() * 1.5;
  auto po = joint_positions(c);
  auto pmo = joint_positions(mirror(c));
  CHECK(max_abs(pmo, po.index_select(1, torch::tensor(pairs, torch::kLong)) * torch::tensor({-1.0f, 1.0f, 1.0f})) <
        1e-5);
}

TEST_CASE("fold_root_motion moves the hips' position channels into the root, keeping every joint", "[clip]") {
  // root -> hips -> spine; the static root is rotated 90 degrees about y, the hips move in their channels.
  Skeleton s;
  s.name = "fold3";
  s.joints = {"root", "hips", "spine"};
  s.parents = {-1, 0, 1};
  s.offsets = torch::tensor({0.0f, 0.0f, 0.0f, 0.0f, 1.0f, 0.0f, 0.0f, 0.5f, 0.0f}).view({3, 3});
  MotionClip c;
  c.skeleton = s;
  c.fps = 30;
  c.root_translation = torch::zeros({2, 3});
  c.rotations = torch::zeros({2, 3, 3});
  c.rotations.select(1, 0).select(1, 1).fill_(static_cast<float>(kPi / 2));
  c.joint_offsets = s.offsets.unsqueeze(0).repeat({2, 1, 1});
  c.joint_offsets[1][1] = torch::tensor({2.0f, 1.0f, 0.0f});  // frame 1: the hips 2 units along the root's x
  const auto folded = fold_root_motion(c);
  CHECK_FALSE(folded.joint_offsets.defined());
  // R_y(90) maps x to -z: the root now carries the walk.
  CHECK(max_abs(folded.root_translation[1], torch::tensor({0.0f, 0.0f, -2.0f})) < 1e-5);
  const auto before = joint_positions(c), after = joint_positions(folded);
  CHECK(max_abs(before.narrow(1, 1, 2), after.narrow(1, 1, 2)) < 1e-5);
  // A clip without per-frame offsets is returned as it is.
  c.joint_offsets = torch::Tensor();
  CHECK(torch::equal(fold_root_motion(c).root_translation, c.root_translation));
}

TEST_CASE("retarget keeps the rotations, takes the target's offsets and scales the root by the height ratio",
          "[clip]") {
  const Skeleton s = symmetric_body();  // the knees lie 0.1 + 0.4 = 0.5 below the pelvis
  Skeleton big = s;
  big.name = "sym8_big";
  big.offsets = s.offsets * 1.5;  // 0.75 below
  MotionClip c = random_clip(s, 6, 30, 11);
  const MotionClip r = retarget(c, big);
  CHECK(r.skeleton.name == "sym8_big");
  CHECK(max_abs(r.rotations, c.rotations) == 0.0);
  CHECK(max_abs(r.root_translation, c.root_translation * 1.5) < 1e-6);
  // Every length scaled by 1.5: forward kinematics scales by 1.5 exactly.
  CHECK(max_abs(joint_positions(r), joint_positions(c) * 1.5) < 1e-5);
  // And back.
  CHECK(max_abs(retarget(r, s).root_translation, c.root_translation) < 1e-6);

  // Another body shape: the ratio is the standing heights' (legs 0.45 long: 0.55 / 0.5 = 1.1), not the arms'.
  Skeleton legs = s;
  auto off = legs.offsets.clone();
  off[3][1] = -0.45f;
  off[4][1] = -0.45f;
  off[6][0] = 0.5f;  // a longer left arm changes nothing below the root
  legs.offsets = off;
  CHECK(max_abs(retarget(c, legs).root_translation, c.root_translation * 1.1) < 1e-6);

  // Per-frame offsets keep their deviation from rest, scaled.
  c.joint_offsets = s.offsets.unsqueeze(0).repeat({6, 1, 1});
  c.joint_offsets[2][1][0] += 0.02f;
  const auto jo = retarget(c, big).joint_offsets;
  REQUIRE(jo.defined());
  CHECK(jo[0][1][0].item<double>() == Approx(big.offsets[1][0].item<double>()));
  CHECK(jo[2][1][0].item<double>() == Approx(big.offsets[1][0].item<double>() + 0.03).margin(1e-6));

  Skeleton other = s;
  other.name = "sym8_other";
  other.parents[7] = 0;
  CHECK_THROWS_WITH(retarget(c, other), Contains("retarget: skeleton 'sym8'") && Contains("'sym8_other'") &&
                                            Contains("expected the same hierarchy"));
}
