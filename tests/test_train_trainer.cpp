#include <catch2/catch.hpp>

#include <csignal>
#include <filesystem>
#include <fstream>
#include <map>

#include "core/checkpoint.h"
#include "core/fs.h"
#include "helpers.h"
#include "trainer_fixture.h"

using namespace ude2;
using Catch::Matchers::Contains;
namespace stdfs = std::filesystem;

TEST_CASE("a small real model's loss falls and validation beats the mean predictor", "[trainer]") {
  test::TempDir dir("trainer-learn");
  auto run = test::make_run(dir.file("run"), R"({"train": {"max_steps": 300, "log_every": 20}})");
  const auto r = test::train(run);
  CHECK(r.steps == 300);
  CHECK(r.last_loss < 0.5 * r.first_loss);
  CHECK(r.last_validation.at("val_r2") > 0.5);
  CHECK(fs::exists(dir.file("run/config.json")));
  CHECK(fs::exists(dir.file("run/train.log")));
  CHECK(fs::exists(r.last_checkpoint + "/model.pt"));
  CHECK(fs::exists(r.last_checkpoint + "/optimizer.pt"));
  CHECK(fs::exists(r.last_checkpoint + "/config.json"));
  const auto state = read_checkpoint_state(r.last_checkpoint);
  CHECK(state.step == 300);
  CHECK(state.kind == "mlp_regression");
  CHECK(state.reason == "final");
  CHECK(read_checkpoint_config(r.last_checkpoint) == run.resolved);

  // metrics.jsonl: one JSON object per line with the documented fields.
  std::ifstream in(dir.file("run/metrics.jsonl"));
  int lines = 0, val_lines = 0;
  for (std::string line; std::getline(in, line); ++lines) {
    const auto j = Json::parse(line);
    for (const char* key : {"step", "epoch", "stage", "name", "value", "wall_time"}) REQUIRE(j.contains(key));
    if (j["name"] == "val/val_mse") ++val_lines;
  }
  CHECK(lines > 30);
  CHECK(val_lines == 1);
}

TEST_CASE("N steps + resume + N steps equals 2N uninterrupted steps", "[trainer]") {
  test::TempDir dir("trainer-resume");
  // 40 steps = 5 epochs of 8 batches; the cut at 20 falls mid-epoch.
  auto whole = test::make_run(dir.file("whole"), R"({"train": {"max_steps": 40}})");
  test::train(whole);

  auto first = test::make_run(dir.file("split"), R"({"train": {"max_steps": 20}})");
  const auto r1 = test::train(first);
  CHECK(r1.steps == 20);
  auto second = test::make_run(dir.file("split"), R"({"train": {"max_steps": 40}})");
  const auto r2 = test::train(second);
  CHECK(r2.resumed_from == 20);
  CHECK(r2.steps_this_run == 20);
  CHECK(torch::equal(test::flat_parameters(*whole.task), test::flat_parameters(*second.task)));
  // And a run with a different seed really is different (the comparison can fail).
  auto other = test::make_run(dir.file("other"), R"({"run": {"seed": 4}, "train": {"max_steps": 40}})");
  test::train(other);
  CHECK_FALSE(torch::equal(test::flat_parameters(*whole.task), test::flat_parameters(*other.task)));
}

namespace {
// (step, name) -> how many rows of metrics.jsonl carry them.
std::map<std::pair<int64_t, std::string>, int> metric_rows(const std::string& path) {
  std::map<std::pair<int64_t, std::string>, int> rows;
  std::ifstream in(path);
  for (std::string line; std::getline(in, line);) {
    const auto j = Json::parse(line);
    ++rows[{j["step"].get<int64_t>(), j["name"].get<std::string>()}];
  }
  return rows;
}
}  // namespace

TEST_CASE("running a finished run's command again logs its last validation once, and reports it", "[trainer]") {
  test::TempDir dir("trainer-rerun");
  // The last step is validated and checkpointed by the loop (as a run killed after its last checkpoint leaves it).
  const std::string extra = R"({"train": {"max_steps": 20, "validate_every": 10, "checkpoint_every": 10}})";
  auto first = test::make_run(dir.file("run"), extra);
  const auto r1 = test::train(first);
  const auto before = metric_rows(dir.file("run/metrics.jsonl"));
  CHECK(before.at({20, "val/val_mse"}) == 1);
  CHECK(read_checkpoint_state(r1.last_checkpoint).validated_step == 20);

  auto again = test::make_run(dir.file("run"), extra);
  const auto r2 = test::train(again);
  CHECK(r2.resumed_from == 20);
  CHECK(r2.steps_this_run == 0);
  CHECK(metric_rows(dir.file("run/metrics.jsonl")) == before);
  REQUIRE(r2.last_validation.count("val_mse") == 1);
  CHECK(r2.last_validation.at("val_mse") == r1.last_validation.at("val_mse"));

  // A checkpoint at an unvalidated step (a stop between validations): the resumed run validates its end and logs it.
  const std::string longer = R"({"train": {"max_steps": 25, "validate_every": 10, "checkpoint_every": 10}})";
  auto third = test::make_run(dir.file("run"), longer);
  test::train(third);
  const auto after = metric_rows(dir.file("run/metrics.jsonl"));
  CHECK(after.at({20, "val/val_mse"}) == 1);
  CHECK(after.at({25, "val/val_mse"}) == 1);
}

TEST_CASE("SIGTERM saves a checkpoint, and resuming it gives the uninterrupted result", "[trainer]") {
  test::TempDir dir("trainer-signal");
  const std::string extra = R"({"train": {"max_steps": 30, "schedule": {"kind": "cosine", "warmup_steps": 5}}})";
  auto whole = test::make_run(dir.file("whole"), extra);
  test::train(whole);

  auto cut = test::make_run(dir.file("cut"), extra);
  {
    Trainer trainer(cut.cfg, cut.resolved, *cut.task);
    trainer.on_step.push_back([](const TrainEvent& ev) {
      if (ev.step == 13) std::raise(SIGTERM);  // a real signal, delivered to our handler
    });
    try {
      trainer.run();
      FAIL("training was not interrupted");
    } catch (const InterruptedError& e) {
      CHECK(e.signal == SIGTERM);
      CHECK_THAT(e.what(), Contains("interrupted by SIGTERM at step 13") && Contains("step-00000013"));
    }
  }
  const auto state = read_checkpoint_state(dir.file("cut/checkpoints/step-00000013"));
  CHECK(state.step == 13);
  CHECK(state.reason == "SIGTERM");
  auto resumed = test::make_run(dir.file("cut"), extra);
  const auto r = test::train(resumed);
  CHECK(r.resumed_from == 13);
  CHECK(torch::equal(test::flat_parameters(*whole.task), test::flat_parameters(*resumed.task)));
}

namespace {
// A task whose loss turns NaN at a chosen step: the NaN stop must name it and keep the last checkpoint.
class NanAtStep : public Task {
 public:
  explicit NanAtStep(int64_t bad) : bad_(bad), lin_(torch::nn::Linear(2, 1)) {}
  std::string kind() const override { return "nan_test"; }
  torch::nn::Module& module() override { return *lin_; }
  int64_t steps_per_epoch() const override { return 4; }
  void start_epoch(int64_t, uint64_t) override {}
  Losses step(int64_t) override {
    ++calls_;
    auto y = lin_->forward(torch::ones({3, 2})).pow(2).mean();
    if (calls_ == bad_) y = y * std::numeric_limits<float>::quiet_NaN();
    return {y, {}};
  }
  Metrics validate() override { return {{"zero", 0.0}}; }

 private:
  int64_t bad_;
  int64_t calls_ = 0;
  torch::nn::Linear lin_;
};
}  // namespace

TEST_CASE("a non-finite loss stops training, naming the step, keeping the last good checkpoint", "[trainer]") {
  test::TempDir dir("trainer-nan");
  auto setup = test::make_run(dir.file("run"), R"({"train": {"max_steps": 20, "checkpoint_every": 5}})");
  NanAtStep task(8);
  Trainer trainer(setup.cfg, setup.resolved, task);
  try {
    trainer.run();
    FAIL("no divergence reported");
  } catch (const DivergedError& e) {
    CHECK_THAT(e.what(), Contains("non-finite loss (nan) at step 8") && Contains("step-00000005"));
  }
  CheckpointStore store(dir.file("run"));
  REQUIRE(store.latest());
  CHECK(*store.latest() == dir.file("run/checkpoints/step-00000005"));
  CHECK(read_checkpoint_state(*store.latest()).step == 5);
  CHECK(store.list().size() == 1);
}

namespace {
// A finite loss whose gradient is not: d sqrt(w) / dw at w = 0 is +inf.
class InfiniteGradient : public Task {
 public:
  std::string kind() const override { return "inf_grad_test"; }
  InfiniteGradient() {
    net_ = std::make_shared<torch::nn::Module>();
    net_->register_parameter("fine", torch::ones({2}));
    net_->register_parameter("kink", torch::zeros({3}));
  }
  torch::nn::Module& module() override { return *net_; }
  int64_t steps_per_epoch() const override { return 4; }
  void start_epoch(int64_t, uint64_t) override {}
  Losses step(int64_t) override {
    const auto p = net_->named_parameters();
    return {p["fine"].pow(2).sum() + p["kink"].sqrt().sum(), {}};
  }
  Metrics validate() override { return {}; }

 private:
  std::shared_ptr<torch::nn::Module> net_;
};
}  // namespace

TEST_CASE("a non-finite gradient stops training, naming the parameter", "[trainer]") {
  test::TempDir dir("trainer-inf-grad");
  auto setup = test::make_run(dir.file("run"), R"({"train": {"max_steps": 5}})");
  InfiniteGradient task;
  Trainer trainer(setup.cfg, setup.resolved, task);
  try {
    trainer.run();
    FAIL("no divergence reported");
  } catch (const DivergedError& e) {
    CHECK_THAT(e.what(), Contains("non-finite gradient norm at step 1 (epoch 0; largest: kink inf, fine 2.83)") &&
                             Contains("the step was not applied"));
  }
  // Nothing was applied: the parameters are as they started.
  CHECK(torch::equal(task.module().named_parameters()["fine"], torch::ones({2})));
}

TEST_CASE("the same seed reproduces a run exactly", "[trainer]") {
  test::TempDir dir("trainer-seed");
  auto a = test::make_run(dir.file("a"));
  auto b = test::make_run(dir.file("b"));
  const auto ra = test::train(a);
  const auto rb = test::train(b);
  CHECK(torch::equal(test::flat_parameters(*a.task), test::flat_parameters(*b.task)));
  CHECK(ra.last_loss == rb.last_loss);
  CHECK(ra.last_validation == rb.last_validation);
}

TEST_CASE("keep_last prunes old checkpoints but keeps the best", "[trainer]") {
  test::TempDir dir("trainer-prune");
  auto run = test::make_run(dir.file("run"), R"({"train": {"max_steps": 60, "checkpoint_every": 10,
      "validate_every": 10, "keep_last": 2, "best_metric": "val_mse", "optimizer": {"lr": 0.003}}})");
  const auto r = test::train(run);
  CheckpointStore store(dir.file("run"));
  const auto all = store.list();
  const auto last = read_checkpoint_state(all.back());
  REQUIRE(last.best_step >= 0);
  CHECK(last.best_metric == "val_mse");
  const std::string best_dir = dir.file("run/checkpoints/" + CheckpointStore::name_for(last.best_step));
  CHECK(fs::exists(best_dir + "/state.json"));
  CHECK(all.size() <= 3);
  CHECK(all.back() == dir.file("run/checkpoints/step-00000060"));
  CHECK(resolve_checkpoint(dir.file("run"), "best") == best_dir);
  CHECK(resolve_checkpoint(dir.file("run"), "latest") == all.back());
  CHECK(r.last_validation.count("val_mse") == 1);
}

TEST_CASE("best_metric must be a metric the validation reports, checked before any work", "[trainer]") {
  test::TempDir dir("trainer-best-missing");
  // Planning the config refuses it: before a model is built, not after the training at the first validation.
  CHECK_THAT(test::error_of([&] {
               test::make_run(dir.file("run"), R"({"train": {"max_steps": 5, "best_metric": "val_mes"}})");
             }),
             Contains("train.best_metric = \"val_mes\": validation of model kind 'mlp_regression' reports val_mse, "
                      "val_mae, val_r2 (did you mean \"val_mse\"?)"));
  CHECK_FALSE(fs::exists(dir.file("run")));
}

namespace {
// Flip `n` bytes spread over the middle of a file, as a bad disk or a bad copy would.
void flip_bytes(const std::string& path, int n) {
  std::string bytes = fs::read_file(path);
  for (int i = 0; i < n; ++i) bytes[bytes.size() / 4 + static_cast<size_t>(i) * (bytes.size() / 2 / n)] ^= 0x5a;
  fs::write_file_atomic(path, bytes);
}
}  // namespace

TEST_CASE("a corrupt latest checkpoint is reported and the newest valid one resumed, unless fallback is off",
          "[trainer][errors]") {
  test::TempDir dir("trainer-fallback");
  const std::string cfg = R"({"train": {"max_steps": 40, "checkpoint_every": 10, "keep_last": 3}})";
  auto reference = test::make_run(dir.file("ref"), cfg);
  test::train(reference);
  auto first = test::make_run(dir.file("run"), cfg);
  test::train(first);
  const std::string latest = dir.file("run/checkpoints/step-00000040");
  flip_bytes(latest + "/model.pt", 20);
  {
    auto strict = test::make_run(dir.file("run"), cfg);
    Trainer trainer(strict.cfg, strict.resolved, *strict.task);
    trainer.fallback = false;
    CHECK_THAT(test::error_of([&] { trainer.run(); }),
               Contains(latest + "/model.pt: SHA-256") &&
                   Contains("(--no-fallback: the older checkpoints are not tried)"));
  }
  auto again = test::make_run(dir.file("run"), cfg);
  const auto r = test::train(again);
  CHECK(r.resumed_from == 30);  // step 40 was skipped; 30 is the newest valid one
  CHECK(r.steps_this_run == 10);
  CHECK(torch::equal(test::flat_parameters(*again.task), test::flat_parameters(*reference.task)));
  CHECK(verify_checkpoint(latest).step == 40);  // written anew
  for (const auto& c : CheckpointStore(dir.file("run")).list()) flip_bytes(c + "/optimizer.pt", 3);
  auto broken = test::make_run(dir.file("run"), cfg);
  CHECK_THAT(test::error_of([&] { test::train(broken); }),
             Contains("every checkpoint is corrupt (3 of them, newest step-00000040); move") &&
                 Contains("/checkpoints away to train afresh"));
}

TEST_CASE("a corrupt checkpoint skipped on resume is moved aside and never counted as kept", "[trainer][errors]") {
  // keep_last = 1 after a fallback: on 61b5dd4 the corrupt step 40 stayed the newest, so pruning after the resumed
  // run deleted the good step 35 it had just written and kept the corrupt one.
  test::TempDir dir("trainer-aside");
  auto first =
      test::make_run(dir.file("run"), R"({"train": {"max_steps": 40, "checkpoint_every": 10, "keep_last": 2}})");
  test::train(first);
  const std::string corrupt = dir.file("run/checkpoints/step-00000040");
  flip_bytes(corrupt + "/model.pt", 20);
  auto again =
      test::make_run(dir.file("run"), R"({"train": {"max_steps": 35, "checkpoint_every": 10, "keep_last": 1}})");
  const auto r = test::train(again);
  CHECK(r.resumed_from == 30);
  CheckpointStore store(dir.file("run"));
  const auto kept = store.list();
  REQUIRE(kept.size() == 1);
  CHECK(kept[0] == dir.file("run/checkpoints/step-00000035"));
  CHECK(verify_checkpoint(kept[0]).step == 35);
  CHECK_FALSE(stdfs::exists(corrupt));
  int aside = 0;
  for (const auto& e : stdfs::directory_iterator(dir.file("run/checkpoints")))
    if (e.path().filename().string().rfind("corrupt-step-00000040-", 0) == 0) {
      ++aside;
      CHECK(stdfs::exists(e.path() / "model.pt"));  // kept for a post-mortem, not deleted
    }
  CHECK(aside == 1);
  CHECK(r.last_checkpoint == kept[0]);
}

TEST_CASE("a cosine schedule anneals to its floor at the last step when max_epochs ends the run", "[trainer]") {
  // On 61b5dd4 the horizon was train.max_steps: with 10^6 steps and 2 epochs of 8 steps, the last lr was 0.99999+
  // of the peak instead of the floor.
  test::TempDir dir("trainer-horizon");
  auto setup = test::make_run(dir.file("run"), R"({"train": {"max_steps": 1000000, "max_epochs": 2, "log_every": 1,
      "schedule": {"kind": "cosine", "warmup_steps": 2, "min_lr_ratio": 0.1}}})");
  const auto r = test::train(setup);
  REQUIRE(r.steps == 16);  // 256 / 32 = 8 steps an epoch
  std::vector<double> lrs;
  std::ifstream metrics(dir.file("run/metrics.jsonl"));
  for (std::string line; std::getline(metrics, line);) {
    const Json j = Json::parse(line);
    if (j.value("name", "") == "train/lr") lrs.push_back(j.at("value").get<double>());
  }
  REQUIRE(lrs.size() == 16);
  // The update after step 15 of a 16-step horizon: 0.1 + 0.9 * 0.5 * (1 + cos(pi * 13/14)), times the peak 0.003.
  CHECK(lrs.back() == Approx(0.003 * (0.1 + 0.45 * (1 + std::cos(M_PI * 13.0 / 14.0)))));
  CHECK(lrs.back() < 0.003 * 0.12);  // on 61b5dd4: 0.003 * 0.99999
}
