#include <catch2/catch.hpp>

#include <torch/torch.h>

#include <set>

#include "data/windows.h"

using namespace ude2;

TEST_CASE("epoch plans are seeded, full-batch and within the clips", "[windows]") {
  const std::vector<int64_t> lengths = {100, 30, 64, 200, 5, 80, 90, 70, 66, 120, 64};
  WindowOptions o;
  o.length = 64;
  o.batch_size = 4;
  o.min_length = 10;  // the 5-frame clip is skipped
  const auto a = plan_epoch(lengths, o, 1, 0);
  const auto b = plan_epoch(lengths, o, 1, 0);
  const auto c = plan_epoch(lengths, o, 1, 1);
  REQUIRE(a.size() == 2);  // 10 usable clips -> 2 full batches, the rest dropped
  std::set<int64_t> seen;
  for (const auto& batch : a) {
    CHECK(batch.size() == 4);
    for (const auto& w : batch) {
      seen.insert(w.sample);
      CHECK(w.sample != 4);
      CHECK(w.begin >= 0);
      CHECK(w.begin + w.valid <= lengths[w.sample]);
      CHECK(w.valid == std::min<int64_t>(64, lengths[w.sample]));
    }
  }
  CHECK(seen.size() == 8);
  auto same = [](const std::vector<std::vector<Window>>& x, const std::vector<std::vector<Window>>& y) {
    if (x.size() != y.size()) return false;
    for (size_t i = 0; i < x.size(); ++i)
      for (size_t j = 0; j < x[i].size(); ++j)
        if (x[i][j].sample != y[i][j].sample || x[i][j].begin != y[i][j].begin) return false;
    return true;
  };
  CHECK(same(a, b));
  CHECK_FALSE(same(a, c));
}

TEST_CASE("short clips are padded and masked", "[windows]") {
  MotionClip clip;
  clip.skeleton = smpl24();
  clip.fps = 20;
  clip.root_translation = torch::arange(30, torch::kFloat).reshape({10, 3});
  clip.rotations = torch::randn({10, 24, 3});
  const auto b = make_clip_batch({clip}, {Window{0, 2, 6}}, 8);
  REQUIRE(b.clips.size() == 1);
  CHECK(b.clips[0].num_frames() == 8);
  CHECK(b.mask[0].sum().item<int64_t>() == 6);
  CHECK_FALSE(b.mask[0][6].item<bool>());
  CHECK(torch::equal(b.clips[0].root_translation[0], clip.root_translation[2]));
  CHECK(torch::equal(b.clips[0].root_translation[7], clip.root_translation[7]));  // padding repeats frame 2+5
  CHECK(torch::equal(b.clips[0].rotations[6], clip.rotations[7]));
}

TEST_CASE("the prefetcher returns results in order and rethrows errors at their index", "[windows]") {
  Prefetcher<int64_t> p(
      50,
      [](int64_t i) {
        if (i == 37) throw std::runtime_error("bad clip 37");
        std::this_thread::sleep_for(std::chrono::microseconds((i * 7919) % 300));
        return i * i;
      },
      /*depth=*/4, /*workers=*/3);
  for (int64_t i = 0; i < 50; ++i) {
    if (i == 37) {
      CHECK_THROWS_WITH(p.next(), "bad clip 37");
      continue;
    }
    CHECK(p.next() == i * i);
  }
  CHECK(p.done());
}

TEST_CASE("an every_start epoch holds every window start of every clip once, shuffled", "[windows]") {
  // The official dataloaders' epoch: clips of 10, 4 (shorter than the window: one padded window) and 7 frames,
  // windows of 5: 6 + 1 + 3 = 10 windows, batches of 3: 3 full batches (the last partial one is dropped).
  WindowOptions o;
  o.length = 5;
  o.batch_size = 3;
  o.epoch = "every_start";
  o.batch_size = 1;
  const auto all = plan_epoch({10, 4, 7}, o, 3, 0);
  REQUIRE(all.size() == 10);
  std::set<std::pair<int64_t, int64_t>> seen;
  for (const auto& b : all) {
    const auto& w = b.at(0);
    CHECK(w.valid == (w.sample == 1 ? 4 : 5));
    CHECK(w.begin + w.valid <= std::vector<int64_t>{10, 4, 7}[static_cast<size_t>(w.sample)]);
    seen.insert({w.sample, w.begin});
  }
  CHECK(seen.size() == 10);
  CHECK(seen.count({0, 5}) == 1);
  CHECK(seen.count({2, 2}) == 1);
  o.batch_size = 3;
  CHECK(plan_epoch({10, 4, 7}, o, 3, 0).size() == 3);
  // Seeded: the same epoch twice, another epoch in another order.
  o.batch_size = 1;
  const auto again = plan_epoch({10, 4, 7}, o, 3, 0), next = plan_epoch({10, 4, 7}, o, 3, 1);
  bool same = true, differs = false;
  for (size_t i = 0; i < all.size(); ++i) {
    same = same && all[i][0].sample == again[i][0].sample && all[i][0].begin == again[i][0].begin;
    differs = differs || all[i][0].sample != next[i][0].sample || all[i][0].begin != next[i][0].begin;
  }
  CHECK(same);
  CHECK(differs);
  // one_per_clip (ours): one window a clip.
  o.epoch = "one_per_clip";
  CHECK(plan_epoch({10, 4, 7}, o, 3, 0).size() == 3);
}
