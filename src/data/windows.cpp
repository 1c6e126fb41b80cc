#include "data/windows.h"

#include <torch/torch.h>

#include <algorithm>
#include <numeric>
#include <random>

namespace ude2 {

std::vector<std::vector<Window>> plan_epoch(const std::vector<int64_t>& clip_lengths, const WindowOptions& o,
                                            uint64_t seed, int64_t epoch) {
  std::mt19937_64 rng(seed * 0x9E3779B97F4A7C15ULL + static_cast<uint64_t>(epoch) * 1000003ULL + 11);
  std::vector<int64_t> order;
  for (size_t i = 0; i < clip_lengths.size(); ++i)
    if (clip_lengths[i] >= o.min_length) order.push_back(static_cast<int64_t>(i));
  std::shuffle(order.begin(), order.end(), rng);
  std::vector<std::vector<Window>> batches;
  std::vector<Window> current;
  const auto add = [&](const Window& w) {
    current.push_back(w);
    if (static_cast<int64_t>(current.size()) == o.batch_size) {
      batches.push_back(std::move(current));
      current.clear();
    }
  };
  if (o.epoch == "every_start") {
    // Every (clip, start) once, in one shuffled order: the official epoch.
    std::vector<Window> all;
    for (const int64_t i : order) {
      const int64_t len = clip_lengths[static_cast<size_t>(i)];
      for (int64_t b = 0; b <= std::max<int64_t>(0, len - o.length); ++b)
        all.push_back(Window{i, b, std::min(len, o.length)});
    }
    std::shuffle(all.begin(), all.end(), rng);
    for (const auto& w : all) add(w);
    return batches;
  }
  for (const int64_t i : order) {
    const int64_t len = clip_lengths[static_cast<size_t>(i)];
    Window w;
    w.sample = i;
    w.valid = std::min(len, o.length);
    if (o.random_crop && len > o.length) w.begin = std::uniform_int_distribution<int64_t>(0, len - o.length)(rng);
    add(w);
  }
  // A last partial batch is dropped: every step sees the same batch size (the clips come back next epoch).
  return batches;
}

ClipBatch make_clip_batch(const std::vector<MotionClip>& clips, const std::vector<Window>& windows, int64_t length) {
  ClipBatch b;
  b.mask = torch::zeros({static_cast<int64_t>(windows.size()), length}, torch::kBool);
  for (size_t r = 0; r < windows.size(); ++r) {
    const auto& w = windows[r];
    MotionClip c = slice(clips[static_cast<size_t>(w.sample)], w.begin, w.begin + w.valid);
    if (w.valid < length) {
      const auto last = torch::tensor({w.valid - 1}, torch::kLong);
      const int64_t pad = length - w.valid;
      c.root_translation =
          torch::cat({c.root_translation, c.root_translation.index_select(0, last).expand({pad, 3})}, 0);
      c.rotations =
          torch::cat({c.rotations, c.rotations.index_select(0, last).expand({pad, c.rotations.size(1), 3})}, 0);
      if (c.joint_offsets.defined())
        c.joint_offsets = torch::cat(
            {c.joint_offsets, c.joint_offsets.index_select(0, last).expand({pad, c.joint_offsets.size(1), 3})}, 0);
    }
    b.mask[static_cast<int64_t>(r)].slice(0, 0, w.valid).fill_(true);
    b.clips.push_back(std::move(c));
    b.samples.push_back(w.sample);
  }
  return b;
}

}  // namespace ude2
