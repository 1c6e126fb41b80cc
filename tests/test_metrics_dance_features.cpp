// AIST++'s Bailando metrics as ude2 computes them: the kinetic and geometric features of fixed joints and the
// metrics of fixed feature sets, equal to Bailando's own code (fixtures by scripts/bailando_fixtures.py), the
// protocol's crop and zero start, and bad input in one line.
#include <catch2/catch.hpp>

#include <torch/torch.h>

#include "core/config.h"
#include "core/fs.h"
#include "helpers.h"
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
