#include <catch2/catch.hpp>
#include <cmath>
#include <torch/torch.h>

#include "helpers.h"
#include "io/npy.h"

using namespace ude2;
using Catch::Matchers::Contains;

namespace {

test::CommandResult metric(const std::string& args) {
  return test::run_command(test::program("ude2-eval") + " metric " + args);
}

size_t lines(const std::string& s) { return static_cast<size_t>(std::count(s.begin(), s.end(), '\n')); }

}  // namespace

TEST_CASE("metric cli: values on feature files", "[metric_cli]") {
  test::TempDir dir("eval-metric-cli");
  torch::manual_seed(5);
  const auto feats = torch::randn({400, 8});
  io::write_npy(dir.file("a.npy"), feats);
  io::write_npy(dir.file("shifted.npy"), feats + 1);

  auto r = metric("fid --a " + dir.file("a.npy") + " --b " + dir.file("a.npy"));
  CHECK(r.status == 0);
  CHECK(r.output == "fid: 0.0000\n");
  r = metric("fid --a " + dir.file("a.npy") + " --b " + dir.file("shifted.npy"));
  CHECK(r.output == "fid: 8.0000\n");  // |(1, ..., 1)|^2 in 8-D

  r = metric("diversity --a " + dir.file("a.npy") + " --repeats 5 --seed 3");
  CHECK(r.status == 0);
  CHECK_THAT(r.output, Contains("diversity: ") && Contains(" \u00b1 ") && Contains("(5 repeats)"));

  r = metric("r_precision --a " + dir.file("a.npy") + " --b " + dir.file("a.npy"));
  CHECK(r.status == 0);
  CHECK_THAT(r.output, Contains("r_precision top-1 (%): 100.00\n") && Contains("r_precision top-5 (%): 100.00\n") &&
                           Contains("matching_score: 0.0000\n"));

  // MPJPE hand case: one clip, 3 frames, 1 joint, error (0,0,0), (3,4,0), (0,0,0).
  auto gt = torch::zeros({1, 3, 1, 3});
  auto pred = gt.clone();
  pred[0][1][0][0] = 3;
  pred[0][1][0][1] = 4;
  io::write_npy(dir.file("pred.npy"), pred);
  io::write_npy(dir.file("gt.npy"), gt);
  r = metric("mpjpe --a " + dir.file("pred.npy") + " --b " + dir.file("gt.npy"));
  CHECK(r.status == 0);
  CHECK(r.output == "mpjpe (m): 1.66667\nmpjve (m/frame): 5.00000\nmpjae (m/frame^2): 10.00000\n");

  io::write_npy(dir.file("counts.npy"), torch::tensor({4, 0, 4, 0}, torch::kLong));
  r = metric("activation_rate --a " + dir.file("counts.npy"));
  CHECK(r.output == "activation_rate (%): 50.00\nactive codes: 2\nperplexity: 2.00\n");

  // BAS: one joint slowest at frames 15, 45, 75 (speed 1.1 - cos); music beats at 1.5 s and 2.6 s at 30 fps
  // are frames 45 and 78: (1 + exp(-9 / 18)) / 2.
  auto joints = torch::zeros({91, 1, 3});
  float pos = 0;
  for (int t = 1; t < 91; ++t) {
    pos += static_cast<float>(1.1 - std::cos(2 * M_PI * (t - 1 - 15) / 30.0));
    joints[t][0][0] = pos;
  }
  io::write_npy(dir.file("joints.npy"), joints);
  io::write_npy(dir.file("beats_s.npy"), torch::tensor({1.5, 2.6, -1.0}));
  r = metric("bas --a " + dir.file("joints.npy") + " --b " + dir.file("beats_s.npy") + " --fps 30");
  CHECK(r.status == 0);
  char expect[64];
  std::snprintf(expect, sizeof expect, "bas: %.4f\n", (1 + std::exp(-0.5)) / 2);
  CHECK(r.output == expect);

  io::write_npy(dir.file("logits.npy"), torch::tensor({2.0, 1.0, 0.0, 3.0, 1.0, 0.0, 0.0, 1.0}).view({4, 2}));
  io::write_npy(dir.file("labels.npy"), torch::tensor({0, 1, 1, 1}, torch::kLong));
  r = metric("mdsc_acc --a " + dir.file("logits.npy") + " --labels " + dir.file("labels.npy"));
  CHECK(r.output == "mdsc_acc (%): 75.00\n");
}

TEST_CASE("metric cli: errors are one line and exit 2", "[metric_cli]") {
  test::TempDir dir("eval-metric-cli-err");
  io::write_npy(dir.file("a.npy"), torch::randn({50, 4}));
  io::write_npy(dir.file("c.npy"), torch::randn({50, 4, 1}));
  io::write_npy(dir.file("labels.npy"), torch::zeros({49}, torch::kLong));

  auto r = metric("fdi --a " + dir.file("a.npy"));
  CHECK(r.status == 2);
  CHECK_THAT(r.output, Contains("unknown metric 'fdi' (did you mean 'fid'?)") && Contains("activation_rate"));
  CHECK(lines(r.output) == 1);

  r = metric("fid --a " + dir.file("missing.npy") + " --b " + dir.file("a.npy"));
  CHECK(r.status == 2);
  CHECK_THAT(r.output, Contains("missing.npy"));
  CHECK(lines(r.output) == 1);

  r = metric("fid --a " + dir.file("a.npy"));
  CHECK(r.status == 2);
  CHECK_THAT(r.output, Contains("fid needs --b"));

  r = metric("fid --a " + dir.file("a.npy") + " --b " + dir.file("c.npy"));
  CHECK(r.status == 2);
  CHECK_THAT(r.output, Contains("--b " + dir.file("c.npy") + ": shape [50, 4, 1], expected features [M, D]"));
  CHECK(lines(r.output) == 1);

  r = metric("i2i --a " + dir.file("a.npy") + " --labels " + dir.file("labels.npy"));
  CHECK(r.status == 2);
  CHECK_THAT(r.output, Contains("labels.npy: 49 rows, but --a "));

  r = metric("fid --a " + dir.file("a.npy") + " --b " + dir.file("a.npy") + " --repeats 3");
  CHECK(r.status == 2);
  CHECK_THAT(r.output, Contains("fid is deterministic"));

  r = metric("diversity --a " + dir.file("a.npy"));
  CHECK(r.status == 2);
  CHECK_THAT(r.output, Contains("50 samples, diversity needs at least 300"));

  r = metric("bas --a " + dir.file("c.npy") + " --b " + dir.file("a.npy"));
  CHECK(r.status == 2);
  CHECK_THAT(r.output, Contains("expected joint positions [T, J, 3]"));
}
