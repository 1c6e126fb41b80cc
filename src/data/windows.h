// Windows and batches: seeded random crops of a fixed length, padding with masks, and a background
// prefetcher that prepares the next batches while a step runs (results always come back in order).
#pragma once

#include <atomic>
#include <condition_variable>
#include <exception>
#include <functional>
#include <map>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include <torch/types.h>

#include "core/config.h"
#include "motion/clip.h"

namespace ude2 {

struct WindowOptions {
  int64_t length = 64;                 // frames per window
  int64_t batch_size = 32;             // windows per batch
  bool random_crop = true;             // random start per epoch (false: start of the clip)
  int64_t min_length = 1;              // clips shorter than this are skipped
  int64_t prefetch = 4;                // batches prepared ahead
  int64_t workers = 1;                 // background threads preparing batches
  std::string epoch = "one_per_clip";  // what an epoch is: one_per_clip (one window of every clip, at a random
                                       // start; ours) | every_start (every window start of every clip, once:
                                       // the official dataloaders' epoch, len - length + 1 windows a clip)
};

template <class V>
void describe(V& v, WindowOptions& o) {
  v.field("length", o.length, config::in_range(1, 100000));
  v.field("batch_size", o.batch_size, config::in_range(1, 65536));
  v.field("random_crop", o.random_crop);
  v.field("min_length", o.min_length, config::at_least(1));
  v.field("prefetch", o.prefetch, config::in_range(0, 256));
  v.field("workers", o.workers, config::in_range(1, 64));
  v.field("epoch", o.epoch, config::one_of({"one_per_clip", "every_start"}));
}

struct Window {
  int64_t sample = 0;  // index into the clip list
  int64_t begin = 0;   // first frame
  int64_t valid = 0;   // frames taken from the clip (< length when the clip is short: the rest is padding)
};

// The windows of one epoch, grouped into full batches: clip order shuffled and crops drawn from a generator
// seeded by (seed, epoch), so an epoch's batches are a pure function of both (exact resume).
std::vector<std::vector<Window>> plan_epoch(const std::vector<int64_t>& clip_lengths, const WindowOptions& o,
                                            uint64_t seed, int64_t epoch);

struct ClipBatch {
  std::vector<MotionClip> clips;  // each `length` frames (short clips padded by repeating the last frame)
  torch::Tensor mask;             // [B, length] bool: true on real frames
  std::vector<int64_t> samples;   // clip index of each row
};

ClipBatch make_clip_batch(const std::vector<MotionClip>& clips, const std::vector<Window>& windows, int64_t length);

// Runs make(i) for i = 0..count-1 on background threads, at most `depth` ahead of the consumer, and hands
// the results back in index order. Exceptions thrown by make(i) are rethrown by next() for that index.
template <class T>
class Prefetcher {
 public:
  Prefetcher(int64_t count, std::function<T(int64_t)> make, int64_t depth, int64_t workers)
      : count_(count), make_(std::move(make)), depth_(std::max<int64_t>(1, depth)) {
    for (int64_t w = 0; w < std::max<int64_t>(1, workers); ++w) threads_.emplace_back([this] { work(); });
  }
  ~Prefetcher() {
    {
      std::lock_guard<std::mutex> lock(mu_);
      stop_ = true;
    }
    cv_.notify_all();
    for (auto& t : threads_) t.join();
  }
  Prefetcher(const Prefetcher&) = delete;
  Prefetcher& operator=(const Prefetcher&) = delete;

  bool done() const { return consumed_ >= count_; }
  T next() {
    std::unique_lock<std::mutex> lock(mu_);
    const int64_t want = consumed_;
    cv_.wait(lock, [&] { return ready_.count(want) || errors_.count(want); });
    if (errors_.count(want)) {
      auto e = errors_[want];
      errors_.erase(want);
      ++consumed_;
      cv_.notify_all();
      std::rethrow_exception(e);
    }
    T out = std::move(ready_.at(want));
    ready_.erase(want);
    ++consumed_;
    cv_.notify_all();
    return out;
  }

 private:
  void work() {
    while (true) {
      int64_t job;
      {
        std::unique_lock<std::mutex> lock(mu_);
        cv_.wait(lock, [&] { return stop_ || (claimed_ < count_ && claimed_ < consumed_ + depth_); });
        if (stop_) return;
        job = claimed_++;
      }
      std::optional<T> result;
      std::exception_ptr error;
      try {
        result.emplace(make_(job));
      } catch (...) {
        error = std::current_exception();
      }
      {
        std::lock_guard<std::mutex> lock(mu_);
        if (error) errors_[job] = error;
        else ready_.emplace(job, std::move(*result));
      }
      cv_.notify_all();
    }
  }

  int64_t count_;
  std::function<T(int64_t)> make_;
  int64_t depth_;
  std::mutex mu_;
  std::condition_variable cv_;
  std::map<int64_t, T> ready_;
  std::map<int64_t, std::exception_ptr> errors_;
  int64_t claimed_ = 0;
  int64_t consumed_ = 0;
  bool stop_ = false;
  std::vector<std::thread> threads_;
};

}  // namespace ude2
