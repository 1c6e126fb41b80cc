#include <catch2/catch.hpp>

#include <cmath>

#include "core/error.h"
#include "motion/clip.h"
#include "motion/fk.h"
#include "motion/rotations.h"
#include "motion/skeleton.h"

using namespace ude2;
using Catch::Matchers::Contains;

namespace {

constexpr double kPi = 3.14159265358979323846;

double max_abs(const torch::Tensor& a, const torch::Tensor& b) {
  return (a.to(torch::kDouble) - b.to(torch::kDouble)).abs().max().item<double>();
}

Skeleton chain3() {
  Skeleton s;
  s.name = "chain3";
  s.joints = {"root", "a", "b"};
  s.parents = {-1, 0, 1};
  s.offsets = torch::tensor({5.0f, 5.0f, 5.0f, 1.0f, 0.0f, 0.0f, 0.0f, 1.0f, 0.0f}).view({3, 3});
  return s;
}

}  // namespace

TEST_CASE("smpl24: REFERENCE.md joints, parents and offsets", "[skeleton]") {
  const auto s = smpl24();
  REQUIRE(s.num_joints() == 24);
  CHECK(s.name == "smpl24");
  CHECK(s.joints[0] == "pelvis");
  CHECK(s.joints[15] == "head");
  CHECK(s.joints[23] == "right_hand");
  CHECK(s.parents ==
        std::vector<int64_t>{-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21});
  CHECK(s.offsets.sizes() == torch::IntArrayRef({24, 3}));
  CHECK(s.offsets.scalar_type() == torch::kFloat32);
  CHECK(s.offsets[1][0].item<float>() == 0.05858135f);
  CHECK(s.offsets[7][1].item<float>() == -0.42687458f);
  CHECK(s.offsets[23][2].item<float>() == -0.01010708f);
  CHECK(s.offsets[0].abs().sum().item<float>() == 0.0f);
  CHECK(s.metres_per_unit == 1.0);
  CHECK_NOTHROW(s.validate());
  CHECK(s.children()[9] == std::vector<int64_t>{12, 13, 14});
  CHECK(skeleton_preset("smpl24").joints == s.joints);
}

TEST_CASE("smplx55: SMPL body, jaw, eyes, 15 + 15 finger joints", "[skeleton]") {
  const auto s = smplx55();
  const auto body = smpl24();
  REQUIRE(s.num_joints() == 55);
  CHECK_NOTHROW(s.validate());
  for (int j = 0; j < 22; ++j) {
    CHECK(s.joints[j] == body.joints[j]);
    CHECK(s.parents[j] == body.parents[j]);
  }
  CHECK(max_abs(s.offsets.narrow(0, 0, 22), body.offsets.narrow(0, 0, 22)) == 0.0);
  CHECK(s.joints[22] == "jaw");
  CHECK(s.joints[23] == "left_eye_smplhf");
  CHECK(s.joints[24] == "right_eye_smplhf");
  CHECK(s.parents[22] == 15);
  const std::vector<std::string> fingers = {"index", "middle", "pinky", "ring", "thumb"};
  for (int side = 0; side < 2; ++side) {
    const std::string prefix = side == 0 ? "left_" : "right_";
    for (int f = 0; f < 5; ++f) {
      for (int k = 0; k < 3; ++k) {
        const int64_t j = 25 + side * 15 + f * 3 + k;
        CHECK(s.joints[j] == prefix + fingers[f] + std::to_string(k + 1));
        CHECK(s.parents[j] == (k == 0 ? 20 + side : j - 1));
        // Left fingers point along +x, right ones along -x; bone lengths of 1.5 to 10 cm.
        const float x = s.offsets[j][0].item<float>();
        CHECK((side == 0 ? x > 0 : x < 0));
        const double len = s.offsets[j].norm().item<double>();
        CHECK(len > 0.015);
        CHECK(len < 0.10);
      }
    }
  }
  CHECK(s.index_of("right_thumb3") == 54);
}

TEST_CASE("skeleton errors: require, presets, validate", "[skeleton]") {
  const auto s = smpl24();
  CHECK(s.require("left_wrist") == 20);
  CHECK(s.index_of("nope") == -1);
  CHECK_THROWS_WITH(s.require("left_toe"), Contains("'smpl24'") && Contains("'left_toe'"));
  CHECK_THROWS_WITH(skeleton_preset("smpl99"), Contains("'smpl99'") && Contains("smpl24, smplx55"));

  auto bad = chain3();
  bad.parents = {-1, 2, 0};
  CHECK_THROWS_WITH(bad.validate(), Contains("'chain3'") && Contains("joint 1 'a' has parent 2") &&
                                        Contains("expected a parent before it"));
  bad = chain3();
  bad.parents = {-1, 0};
  CHECK_THROWS_WITH(bad.validate(), Contains("2 parents for 3 joints"));
  bad = chain3();
  bad.joints[2] = "a";
  CHECK_THROWS_WITH(bad.validate(), Contains("'a' appears twice"));
  bad = chain3();
  bad.offsets = torch::zeros({2, 3});
  CHECK_THROWS_WITH(bad.validate(), Contains("offsets must be [3, 3]"));
}

TEST_CASE("mirror_pairs match left/right by name in the usual spellings", "[skeleton]") {
  const auto s = smpl24();
  const auto p = mirror_pairs(s);
  CHECK(p[0] == 0);
  CHECK(p[1] == 2);
  CHECK(p[2] == 1);
  CHECK(p[3] == 3);
  CHECK(p[20] == 21);
  CHECK(p[22] == 23);
  CHECK(p[13] == 14);
  const auto x = smplx55();
  const auto px = mirror_pairs(x);
  CHECK(px[23] == 24);
  CHECK(px[22] == 22);
  CHECK(px[x.require("left_ring2")] == x.require("right_ring2"));

  Skeleton b;
  b.name = "names";
  b.joints = {"joint_Root", "Hips",       "LHipJoint", "RHipJoint", "LeftUpLeg",  "RightUpLeg", "Hand_L",   "Hand_R",
              "Hand_L_end", "Hand_R_end", "lShoulder", "rShoulder", "LowerArm_L", "LowerArm_R", "Lonely_L", "Head"};
  b.parents = {-1, 0, 1, 1, 2, 3, 1, 1, 6, 7, 1, 1, 1, 1, 1, 1};
  b.offsets = torch::zeros({16, 3});
  b.validate();
  const auto pb = mirror_pairs(b);
  const std::vector<int64_t> expected = {0, 1, 3, 2, 5, 4, 7, 6, 9, 8, 11, 10, 13, 12, 14, 15};
  CHECK(pb == expected);
}

TEST_CASE("forward kinematics of a 3-joint chain equals hand-computed positions", "[fk]") {
  const auto s = chain3();
  // Root rotated 90 degrees about z, joint a 90 degrees about x, b unrotated; root at (1, 2, 3).
  auto aa = torch::tensor({0.0, 0.0, kPi / 2, kPi / 2, 0.0, 0.0, 0.0, 0.0, 0.0}, torch::kDouble).view({3, 3});
  auto r = forward_kinematics(s, axis_angle_to_matrix(aa), torch::tensor({1.0, 2.0, 3.0}, torch::kDouble));
  // a = root + Rz (1, 0, 0) = (1, 3, 3); b = a + Rz Rx (0, 1, 0) = a + Rz (0, 0, 1) = (1, 3, 4).
  // The root's own offset (5, 5, 5) is not added: root_translation is the root position.
  auto expected = torch::tensor({1.0, 2.0, 3.0, 1.0, 3.0, 3.0, 1.0, 3.0, 4.0}, torch::kDouble).view({3, 3});
  CHECK(max_abs(r.positions, expected) < 1e-12);
  auto rz = axis_angle_to_matrix(aa[0]);
  CHECK(max_abs(r.rotations[0], rz) < 1e-12);
  CHECK(max_abs(r.rotations[2], rz.matmul(axis_angle_to_matrix(aa[1]))) < 1e-12);
}

TEST_CASE("forward kinematics: rest pose sums offsets, batched [B, T] equals per-frame, per-frame offsets", "[fk]") {
  const auto s = smpl24();
  auto rest = forward_kinematics(s, torch::eye(3).expand({24, 3, 3}), torch::zeros({3}));
  const auto off = s.offsets;
  CHECK(max_abs(rest.positions[7], off[1] + off[4] + off[7]) < 1e-6);
  CHECK(max_abs(rest.positions[20], off[3] + off[6] + off[9] + off[13] + off[16] + off[18] + off[20]) < 1e-6);

  torch::manual_seed(11);
  auto rot = axis_angle_to_matrix(torch::randn({2, 5, 24, 3}, torch::kDouble) * 0.5);
  auto trans = torch::randn({2, 5, 3}, torch::kDouble);
  auto batched = forward_kinematics(s, rot, trans);
  CHECK(batched.positions.sizes() == torch::IntArrayRef({2, 5, 24, 3}));
  CHECK(batched.rotations.sizes() == torch::IntArrayRef({2, 5, 24, 3, 3}));
  for (int b = 0; b < 2; ++b) {
    for (int t = 0; t < 5; ++t) {
      auto single = forward_kinematics(s, rot[b][t], trans[b][t]);
      CHECK(max_abs(single.positions, batched.positions[b][t]) < 1e-12);
    }
  }
  // Bone lengths are preserved by any rotation.
  auto p = batched.positions;
  auto bone = (p.select(2, 4) - p.select(2, 1)).norm(2, -1);
  CHECK(max_abs(bone, off[4].norm().to(torch::kDouble).expand({2, 5})) < 1e-6);

  // Per-frame offsets replace the rest offsets: doubling every offset doubles root-relative positions.
  auto doubled = (s.offsets.to(torch::kDouble) * 2).expand({2, 5, 24, 3});
  auto big = forward_kinematics(s, rot, trans, doubled);
  CHECK(max_abs(big.positions - trans.unsqueeze(2), 2 * (p - trans.unsqueeze(2))) < 1e-12);
}

TEST_CASE("forward kinematics: the plain loops equal the level-by-level tensor ops", "[fk]") {
  // Inputs that require grad take the tensor ops; the same values without grad take the plain loops.
  const auto tensor_path = [](const torch::Tensor& t) { return t.detach().clone().requires_grad_(true); };
  const auto s = smpl24();
  torch::manual_seed(12);
  for (auto dtype : {torch::kDouble, torch::kFloat32}) {
    INFO("dtype " << dtype);
    const double tol = dtype == torch::kDouble ? 1e-12 : 1e-5;
    // [3, 700] frames: more than one parallel task.
    auto rot = axis_angle_to_matrix(torch::randn({3, 700, 24, 3}, torch::kDouble) * 0.8).to(dtype);
    auto trans = torch::randn({3, 700, 3}, torch::kDouble).to(dtype);
    auto offsets = (s.offsets.to(torch::kDouble) + 0.01 * torch::randn({3, 700, 24, 3}, torch::kDouble)).to(dtype);
    const auto plain = forward_kinematics(s, rot, trans);
    const auto ref = forward_kinematics(s, tensor_path(rot), tensor_path(trans));
    CHECK(plain.positions.sizes() == ref.positions.sizes());
    CHECK(plain.rotations.sizes() == ref.rotations.sizes());
    CHECK(plain.positions.scalar_type() == dtype);
    CHECK(max_abs(plain.positions, ref.positions.detach()) < tol);
    CHECK(max_abs(plain.rotations, ref.rotations.detach()) < tol);
    // Per-frame offsets, and a root translation broadcast over the leading dims.
    const auto root = trans[0][0];
    const auto plain_off = forward_kinematics(s, rot, root, offsets);
    const auto ref_off = forward_kinematics(s, tensor_path(rot), root, tensor_path(offsets));
    CHECK(max_abs(plain_off.positions, ref_off.positions.detach()) < tol);
    CHECK(max_abs(plain_off.positions.select(2, 0), root.expand({3, 700, 3})) == 0);
  }
}

TEST_CASE("joint_positions(clip) is FK of the axis-angle rotations, with per-frame offsets", "[fk]") {
  MotionClip clip;
  clip.skeleton = chain3();
  clip.fps = 30;
  clip.root_translation = torch::tensor({1.0f, 2.0f, 3.0f, 0.0f, 0.0f, 0.0f}).view({2, 3});
  clip.rotations = torch::zeros({2, 3, 3});
  clip.rotations[0][0][2] = static_cast<float>(kPi / 2);
  auto p = joint_positions(clip);
  CHECK(p.sizes() == torch::IntArrayRef({2, 3, 3}));
  CHECK(max_abs(p[0][2], torch::tensor({0.0f, 3.0f, 3.0f})) < 1e-6);  // Rz: (1,0,0)+(0,1,0) -> (0,1,0)+(-1,0,0)
  CHECK(max_abs(p[1][2], torch::tensor({1.0f, 1.0f, 0.0f})) < 1e-6);
  clip.joint_offsets = clip.skeleton.offsets.expand({2, 3, 3}).clone();
  clip.joint_offsets[1][2] = torch::tensor({0.0f, 0.0f, 2.0f});
  auto q = joint_positions(clip);
  CHECK(max_abs(q[1][2], torch::tensor({1.0f, 0.0f, 2.0f})) < 1e-6);
  CHECK(max_abs(q[0], p[0]) < 1e-6);
}
