#include <catch2/catch.hpp>

#include <torch/torch.h>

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
  CHECK_THROWS_WITH(apply_part_features(rebuilt, parts[1], torch::zeros({20, 44}), RootMode::offsets, torch::zeros({3})),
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
  CHECK_THROWS_WITH(seven.load(dir.file("left_hand.pt")), Contains("stats have 12 dimensions") && Contains("expects 7"));
  CHECK_THROWS_WITH(wrong.load(dir.file("absent.pt")), Contains("absent.pt: no such file"));
}
