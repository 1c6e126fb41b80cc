#include <catch2/catch.hpp>

#include <torch/torch.h>

#include <algorithm>

#include "helpers.h"
#include "motion/parts.h"

using namespace ude2;
using Catch::Matchers::Contains;

using test::random_clip;

TEST_CASE("root offsets (Eq. 1) start at zero and sum back to the translation", "[parts]") {
  const auto trans = torch::tensor({{1.0f, 0.0f, 2.0f}, {1.5f, 0.0f, 2.0f}, {1.5f, 1.0f, 1.0f}});
  const auto off = translation_to_offsets(trans);
  CHECK(torch::equal(off[0], torch::zeros({3})));
  CHECK(torch::allclose(off[1], torch::tensor({0.5f, 0.0f, 0.0f})));
  CHECK(torch::allclose(off[2], torch::tensor({0.0f, 1.0f, -1.0f})));
  CHECK(torch::allclose(offsets_to_translation(off, trans[0]), trans));
}

TEST_CASE("part features invert exactly back into a clip", "[parts]") {
  const auto s = smplx55();
  const auto parts = default_parts(s);
  REQUIRE(parts.size() == 3);
  CHECK(parts[0].joints.size() == 22);
  CHECK(parts[0].root);
  CHECK(parts[1].name == "left_hand");
  CHECK(parts[1].joints.size() == 15);
  CHECK(parts[1].pca_components == 12);
  CHECK(part_feature_dim(parts[0]) == 69);  // REFERENCE.md: SMPL-X torso keeps 69 values
  // A BVH file's skeleton with SMPL-X joints (the synthetic world's speech) gets the same parts by joint names;
  // any other skeleton is one torso of its channel-carrying joints.
  Skeleton bvh = s;
  bvh.name = "0_kalm_0_0_0";
  std::swap(bvh.joints[1], bvh.joints[2]);  // depth-first BVH order differs from the preset's
  const auto bvh_parts = default_parts(bvh);
  REQUIRE(bvh_parts.size() == 3);
  CHECK(bvh_parts[1].joints == parts[1].joints);
  Skeleton other = s;
  other.name = "other";
  other.joints[0] = "Hips";
  REQUIRE(default_parts(other).size() == 1);
  CHECK(default_parts(other)[0].joints.size() == 55);
  CHECK(part_feature_dim(parts[1]) == 45);
  const auto clip = random_clip(s, 20, 1);
  MotionClip rebuilt = clip;
  rebuilt.rotations = torch::zeros_like(clip.rotations);
  rebuilt.root_translation = torch::zeros_like(clip.root_translation);
  for (const auto& p : parts)
    for (const auto mode : {RootMode::offsets, RootMode::global}) {
      const auto f = part_features(clip, p, mode);
      CHECK(f.size(1) == part_feature_dim(p));
      apply_part_features(rebuilt, p, f, mode, clip.root_translation[0]);
    }
  // Jaw and eyes belong to no default part; everything else came back.
  CHECK(torch::allclose(rebuilt.rotations.slice(1, 0, 22), clip.rotations.slice(1, 0, 22)));
  CHECK(torch::allclose(rebuilt.rotations.slice(1, 25), clip.rotations.slice(1, 25)));
  CHECK(torch::allclose(rebuilt.root_translation, clip.root_translation, 1e-5, 1e-6));

  PartSpec bad{"torso", {"pelvis", "tail"}, true, 0};
  CHECK_THROWS_WITH(part_features(clip, bad, RootMode::offsets), Contains("joint 'tail' is not in skeleton 'smplx55'"));
  CHECK_THROWS_WITH(apply_part_features(rebuilt, parts[1], torch::zeros({20, 44}), RootMode::offsets,
                                        torch::zeros({3})),
                    Contains("expected [20, 45]"));
}

TEST_CASE("normaliser: standardises, PCA keeps low-rank hands, save/load round trip", "[parts]") {
  const auto s = smplx55();
  auto hand = default_parts(s)[1];
  // Hand poses on a 5-D manifold: 12 components must keep essentially all the variance.
  torch::manual_seed(3);
  const auto basis = torch::randn({5, 45});
  const auto latent = torch::randn({400, 5});
  const auto raw = latent.matmul(basis) * 0.1 + 0.2;
  PartNormalizer n(hand, RootMode::offsets);
  n.fit({raw.slice(0, 0, 200), raw.slice(0, 200)});
  CHECK(n.dim() == 12);
  CHECK(n.explained_variance() > 0.9999);
  const auto z = n.normalize(raw);
  CHECK(z.size(1) == 12);
  CHECK(torch::allclose(z.slice(1, 0, 5).mean(0), torch::zeros({5}), 1e-4, 1e-4));
  CHECK(torch::allclose(z.slice(1, 0, 5).std(0), torch::ones({5}), 1e-3, 1e-3));
  CHECK((n.denormalize(z) - raw).abs().max().item<double>() < 1e-4);

  test::TempDir dir("parts-normalizer");
  n.save(dir.file("left_hand.pt"));
  PartNormalizer m(hand, RootMode::offsets);
  m.load(dir.file("left_hand.pt"));
  CHECK(torch::equal(m.normalize(raw), n.normalize(raw)));

  // Without PCA the inverse is exact, and a constant dimension does not divide by zero.
  auto torso = default_parts(s)[0];
  auto feats = torch::randn({50, 69});
  feats.select(1, 10).fill_(0.5);
  PartNormalizer t(torso, RootMode::offsets);
  t.fit({feats});
  CHECK(t.dim() == 69);
  CHECK(torch::allclose(t.denormalize(t.normalize(feats)), feats, 1e-5, 1e-5));
  CHECK(std::isfinite(t.normalize(feats).abs().max().item<double>()));

  PartNormalizer wrong(hand, RootMode::offsets);
  hand.pca_components = 7;
  PartNormalizer seven(hand, RootMode::offsets);
  CHECK_THROWS_WITH(seven.load(dir.file("left_hand.pt")),
                    Contains("stats have 12 dimensions") && Contains("expects 7"));
  CHECK_THROWS_WITH(wrong.load(dir.file("absent.pt")), Contains("absent.pt: no such file"));
}

TEST_CASE("BEAT's BVH skeleton gets hand parts by joint name: the 18 finger joints below each wrist", "[parts]") {
  const Skeleton s = test::beat_skeleton();
  int64_t channels = 0;
  for (int64_t j = 0; j < s.num_joints(); ++j) channels += s.is_end_site(j) ? 0 : 1;
  REQUIRE(channels == 75);  // BEAT v0.2.1: 75 joints, 228 values per frame
  const auto parts = default_parts(s);
  REQUIRE(parts.size() == 3);
  CHECK(parts[0].name == "torso");
  CHECK(parts[0].root);
  CHECK(parts[1].name == "left_hand");
  CHECK(parts[2].name == "right_hand");
  CHECK(parts[1].pca_components == 12);
  // The field's beat_141 subset per hand: M1-M3, R, R1-R3, P, P1-P3, I, I1-I3, T1-T3; the tips (x4) are in no part.
  const std::vector<std::string> left = {"LHandM1", "LHandM2", "LHandM3", "LHandR",  "LHandR1", "LHandR2",
                                         "LHandR3", "LHandP",  "LHandP1", "LHandP2", "LHandP3", "LHandI",
                                         "LHandI1", "LHandI2", "LHandI3", "LHandT1", "LHandT2", "LHandT3"};
  CHECK(parts[1].joints == left);
  CHECK(parts[2].joints.size() == 18);
  CHECK(parts[2].joints.front() == "RHandM1");
  const auto& torso = parts[0].joints;
  CHECK(torso.size() == 75 - 2 * 23);                                    // every joint but the fingers (tips included)
  CHECK(std::find(torso.begin(), torso.end(), "LHand") != torso.end());  // the wrist stays in the torso
  CHECK(std::find(torso.begin(), torso.end(), "LHandM4") == torso.end());  // a finger tip is in no part
  CHECK(std::find(torso.begin(), torso.end(), "HeadEnd") != torso.end());
  // The hands' features invert into the clip like SMPL-X's.
  const auto clip = random_clip(s, 12, 3);
  const auto f = part_features(clip, parts[1], RootMode::global);
  CHECK(f.size(1) == 54);
  MotionClip back = clip;
  back.rotations = torch::zeros_like(clip.rotations);
  apply_part_features(back, parts[1], f, RootMode::global, torch::zeros({3}));
  CHECK(torch::allclose(part_features(back, parts[1], RootMode::global), f));
}

TEST_CASE("a skeleton with too few finger joints stays one torso part", "[parts]") {
  // CMU's layout: LeftHand -> LeftFingerBase -> LeftHandIndex1 (a tip) and LThumb (a tip): one finger joint a hand.
  Skeleton s;
  s.name = "cmu_like";
  s.joints = {"Hips",      "LeftHand",        "LeftFingerBase",  "LeftHandIndex1", "LThumb",
              "RightHand", "RightFingerBase", "RightHandIndex1", "RThumb"};
  s.parents = {-1, 0, 1, 2, 1, 0, 5, 6, 5};
  s.offsets = torch::ones({9, 3});
  const auto parts = default_parts(s);
  REQUIRE(parts.size() == 1);
  CHECK(parts[0].joints.size() == 9);
}

TEST_CASE("a placeholder joint (\"\") is read as the identity and written nowhere", "[parts]") {
  const Skeleton s = smpl24();
  auto clip = test::random_clip(s, 4, 3);
  PartSpec spec{"torso", {"pelvis", "", "left_hip"}, true, 0};
  spec.joints[0] = s.joints[0];
  spec.joints[2] = s.joints[1];
  const auto f = part_features(clip, spec, RootMode::global);
  REQUIRE(f.sizes() == torch::IntArrayRef({4, 12}));
  CHECK(torch::equal(f.narrow(1, 6, 3), torch::zeros({4, 3})));
  CHECK(torch::allclose(f.narrow(1, 9, 3), clip.rotations.select(1, 1).to(torch::kFloat)));
  auto written = clip;
  auto g = f.clone();
  g.narrow(1, 6, 3).fill_(1.0);  // the placeholder's values go nowhere
  g.narrow(1, 9, 3).fill_(0.25);
  apply_part_features(written, spec, g, RootMode::global, torch::zeros({3}));
  CHECK(torch::allclose(written.rotations.select(1, 1).to(torch::kFloat), torch::full({4, 3}, 0.25f)));
  for (int64_t j = 2; j < s.num_joints(); ++j)
    CHECK(torch::equal(written.rotations.select(1, j), clip.rotations.select(1, j)));
}
