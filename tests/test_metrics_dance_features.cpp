// AIST++'s Bailando metrics as ude2 computes them: the kinetic and geometric features of fixed joints and the
// metrics of fixed feature sets, equal to Bailando's own code (fixtures by scripts/bailando_fixtures.py), the
// protocol's crop and zero start, and bad input in one line.
#include <catch2/catch.hpp>

#include <torch/torch.h>

#include "core/config.h"
#include "core/fs.h"
#include "data/humanml3d.h"
#include "helpers.h"
#include "io/motion_file.h"
#include "io/npy.h"
#include "metrics/dance_features.h"

using namespace ude2;
using namespace ude2::metrics;
using Catch::Matchers::Contains;

namespace {

const std::string kFixtures = std::string(UDE2_SOURCE_DIR) + "/tests/data/bailando";

torch::Tensor load(const Json& j, const char* key) {
  return io::read_npy(fs::join(kFixtures, j.at(key).get<std::string>()));
}

// Relative to the reference's largest magnitude (at least 1).
double relative_difference(const torch::Tensor& ours, const torch::Tensor& ref) {
  const auto r = ref.to(torch::kDouble);
  return (ours.to(torch::kDouble) - r).abs().max().item<double>() / std::max(1.0, r.abs().max().item<double>());
}

}  // namespace

TEST_CASE("Bailando's kinetic and geometric features of fixed joints, as its code computes them", "[metrics]") {
  const Json cases = config::parse_json(fs::read_file(fs::join(kFixtures, "cases.json")), "cases.json");
  double kinetic = 0, manual = 0;
  int64_t relations_seen = 0;
  for (const auto& c : cases.at("clips")) {
    const auto p = bailando_positions(load(c, "joints"));
    CHECK(p[0][0].abs().max().item<double>() == 0.0);  // zero start
    const auto k = bailando_kinetic_features(p), m = bailando_manual_features(p);
    REQUIRE(k.sizes() == torch::IntArrayRef({72}));
    REQUIRE(m.sizes() == torch::IntArrayRef({32}));
    kinetic = std::max(kinetic, relative_difference(k, load(c, "kinetic")));
    manual = std::max(manual, (m - load(c, "manual")).abs().max().item<double>());
    relations_seen += (m > 0).sum().item<int64_t>();
  }
  WARN("kinetic features of 4 clips: largest relative difference " << kinetic << "; geometric: largest difference "
                                                                   << manual);
  CHECK(kinetic < 1e-5);
  CHECK(manual < 1e-6);        // means of booleans over 119 frames: equal
  CHECK(relations_seen > 40);  // the fixture's motions make many of the 32 relations hold somewhere
  // The protocol reads the first 1200 frames.
  CHECK(bailando_positions(torch::zeros({1300, 24, 3})).size(0) == 1200);
  CHECK_THAT(test::error_of([&] {
               bailando_kinetic_features(torch::zeros({10, 22, 3}));
             }),
             Contains("[10, 22, 3], expected [T >= 2, 24, 3]"));
  CHECK_THAT(test::error_of([&] { bailando_manual_features(torch::zeros({1, 24, 3})); }), Contains("T >= 2"));
}

TEST_CASE("Bailando's FID_k, FID_g and diversities of fixed feature sets, as its code computes them", "[metrics]") {
  const Json cases = config::parse_json(fs::read_file(fs::join(kFixtures, "cases.json")), "cases.json");
  const auto& m = cases.at("metrics");
  const auto q = bailando_quality(load(m, "gt_kinetic"), load(m, "gt_manual"), load(m, "kinetic"), load(m, "manual"));
  const std::vector<std::pair<const char*, double>> got = {{"fid_k", q.fid_k},       {"fid_g", q.fid_g},
                                                           {"div_k", q.div_k},       {"div_g", q.div_g},
                                                           {"div_k_gt", q.div_k_gt}, {"div_g_gt", q.div_g_gt}};
  for (const auto& [name, value] : got) {
    const double ref = m.at(name).get<double>();
    INFO(name << ": ude2 " << value << ", Bailando " << ref);
    CHECK(std::abs(value - ref) <= 1e-6 * std::max(1.0, std::abs(ref)));
    WARN(name << ": ude2 " << value << ", Bailando " << ref);
  }
  CHECK(mean_pairwise_distance(torch::tensor({{0.0, 0.0}, {3.0, 4.0}, {0.0, 4.0}})) == Approx((5.0 + 4.0 + 3.0) / 3));
  CHECK_THAT(test::error_of([&] { mean_pairwise_distance(torch::zeros({1, 3})); }), Contains("expected [N >= 2, D]"));
}

TEST_CASE("ude2-data bailando-features and ude2-eval metric bailando: AIST++ motions to FID_k and FID_g",
          "[metrics][cli]") {
  if (!ude2::test::have_input(!test::shared_data().empty(), "../shared/data")) return;
  test::TempDir dir("bailando-cli");
  const std::string sample = test::shared_data() + "/aistpp/sample.pkl";
  // Four versions of the AIST++ sample: as it is and through other frame rates (resampled back to 60 fps).
  std::vector<std::string> files = {sample};
  for (const char* fps : {"30", "20", "45"}) {
    const auto r = test::run_command(test::program("ude2-data") + " convert " + sample + " " +
                                     dir.file(std::string("s") + fps + ".npz") + " --fps " + fps + " 2>&1");
    REQUIRE(r.status == 0);
    files.push_back(dir.file(std::string("s") + fps + ".npz"));
  }
  const auto gt = test::run_command(test::program("ude2-data") + " bailando-features " + dir.file("gt.npy") + " " +
                                    files[0] + " " + files[1] + " 2>&1");
  INFO(gt.output);
  REQUIRE(gt.status == 0);
  CHECK_THAT(gt.output, Contains("2 x 104 Bailando features"));
  const auto gen = test::run_command(test::program("ude2-data") + " bailando-features " + dir.file("gen.npy") + " " +
                                     files[2] + " " + files[3] + " 2>&1");
  REQUIRE(gen.status == 0);
  const auto features = io::read_npy(dir.file("gt.npy"));
  REQUIRE(features.sizes() == torch::IntArrayRef({2, 104}));
  CHECK(torch::isfinite(features).all().item<bool>());
  // The first row is the sample's features, computed here from its joints.
  const auto clip = io::read_motion(sample);
  const auto p = bailando_positions(smpl_joint_positions(clip, 24, 60.0, "sample"));
  CHECK(torch::allclose(features[0], torch::cat({bailando_kinetic_features(p), bailando_manual_features(p)}), 1e-6,
                        1e-6));
  const auto m = test::run_command(test::program("ude2-eval") + " metric bailando --a " + dir.file("gt.npy") + " --b " +
                                   dir.file("gen.npy") + " 2>&1");
  INFO(m.output);
  REQUIRE(m.status == 0);
  CHECK_THAT(m.output,
             Contains("fid_k: ") && Contains("fid_g: ") && Contains("div_k: ") && Contains("div_g (ground truth): "));
  // Bad input: one line, exit 2.
  const auto bvh = test::run_command(test::program("ude2-data") + " bailando-features " + dir.file("b.npy") + " " +
                                     test::shared_data() + "/bvh/01_01.bvh 2>&1");
  CHECK(bvh.status == 2);
  CHECK_THAT(bvh.output, Contains("01_01.bvh: skeleton '01_01' has no joint 'pelvis'"));
  const auto one = test::run_command(test::program("ude2-eval") + " metric bailando --a " + dir.file("gt.npy") +
                                     " --b " + dir.file("gt.npy").substr(0, 0) + dir.file("none.npy") + " 2>&1");
  CHECK(one.status == 2);
  CHECK_FALSE(fs::exists(dir.file("b.npy")));
}
