#include <catch2/catch.hpp>

#include "train/schedule.h"

using namespace ude2;

TEST_CASE("constant schedule with warm-up", "[schedule]") {
  ScheduleOptions o;
  o.warmup_steps = 4;
  CHECK(lr_factor(o, 0, 100) == Approx(0.25));
  CHECK(lr_factor(o, 3, 100) == Approx(1.0));
  CHECK(lr_factor(o, 50, 100) == Approx(1.0));
}

TEST_CASE("cosine decays from the peak to min_lr_ratio", "[schedule]") {
  ScheduleOptions o;
  o.kind = "cosine";
  o.warmup_steps = 10;
  o.min_lr_ratio = 0.1;
  CHECK(lr_factor(o, 4, 110) == Approx(0.5));               // warm-up: (4+1)/10
  CHECK(lr_factor(o, 10, 110) == Approx(1.0));              // peak right after warm-up
  CHECK(lr_factor(o, 60, 110) == Approx(0.1 + 0.9 * 0.5));  // half way: cos = 0
  CHECK(lr_factor(o, 110, 110) == Approx(0.1));             // the end
}

TEST_CASE("step schedule multiplies by gamma every step_size steps", "[schedule]") {
  ScheduleOptions o;
  o.kind = "step";
  o.step_size = 10;
  o.gamma = 0.5;
  CHECK(lr_factor(o, 9, 100) == Approx(1.0));
  CHECK(lr_factor(o, 10, 100) == Approx(0.5));
  CHECK(lr_factor(o, 35, 100) == Approx(0.125));
}

TEST_CASE("the schedule's horizon is the step the run stops at: max_epochs before max_steps", "[schedule]") {
  TrainOptions t;
  t.max_steps = 1000000;  // the paper configs: a step cap far beyond the epochs
  t.max_epochs = 200;
  CHECK(schedule_horizon(t, 50) == 10000);
  t.max_epochs = 0;
  CHECK(schedule_horizon(t, 50) == 1000000);
  t.max_steps = 300;
  t.max_epochs = 10;
  CHECK(schedule_horizon(t, 50) == 300);  // the step cap comes first
  t.max_steps = INT64_MAX / 2;
  t.max_epochs = INT64_MAX / 4;
  CHECK(schedule_horizon(t, 1 << 20) == INT64_MAX / 2);  // no overflow
}
