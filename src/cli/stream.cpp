#include "cli/stream.h"

#include <algorithm>
#include <chrono>
#include <memory>
#include <vector>

#include <fmt/format.h>

#include "core/error.h"
#include "core/fs.h"
#include "io/audio.h"
#include "io/bvh.h"
#include "io/motion_file.h"
#include "io/pcm_stream.h"

namespace ude2::cli {

namespace {

using Clock = std::chrono::steady_clock;

// Where the frames go: BVH (a file or stdout, io::BvhStreamWriter) or an npz per window.
class FrameSink {
 public:
  explicit FrameSink(const std::string& output) : output_(output) {
    if (output_ != "-") format_ = generator::motion_format(output_);
    if (format_ == "bvh") bvh_ = std::make_unique<io::BvhStreamWriter>(output_);
  }

  void write(const MotionClip& chunk) {
    if (bvh_) {
      bvh_->write(chunk);
      return;
    }
    // An npz per window (the one motion layout or SMPL-X, as the name says).
    const auto [stem, ext] = io::split_motion_name(output_);
    const std::string name = fmt::format("{}_{:05d}{}", stem, chunks_, ext);
    if (!fs::parent_dir(name).empty()) fs::make_directories(fs::parent_dir(name));
    generator::write_motion(name, chunk);
    ++chunks_;
  }

  void close() {
    if (bvh_) bvh_->close();
  }

 private:
  std::string output_, format_ = "bvh";
  std::unique_ptr<io::BvhStreamWriter> bvh_;
  int64_t chunks_ = 0;
};

}  // namespace

StreamReport run_stream(generator::StreamingSynthesis& stream, const StreamIo& io) {
  io::PcmStreamReader reader(io.input, io.idle_s);
  FrameSink sink(io.output);
  StreamReport r;
  generator::ArrivalLog arrivals;
  Clock::time_point first{};
  size_t next_switch = 0;
  auto emit = [&](const std::vector<MotionClip>& chunks) {
    for (const auto& c : chunks) {
      sink.write(c);
      ++r.windows;
    }
    const auto now = Clock::now();
    // Each new frame's latency: from the arrival of the sample at its time.
    for (; r.frames < stream.frames(); ++r.frames) {
      const int64_t s = std::min(stream.sample_of_frame(r.frames), stream.samples() - 1);
      r.latency_ms.push_back(arrivals.latency_ms(s, now));
    }
  };
  for (;;) {
    auto samples = reader.next();
    if (samples.empty()) break;
    const auto now = Clock::now();
    if (arrivals.empty()) first = now;
    arrivals.arrived(stream.samples() + static_cast<int64_t>(samples.size()), now);
    // The piece up to a scripted switch goes in under the old signal, the rest under the new one.
    size_t done = 0;
    while (done < samples.size()) {
      size_t n = samples.size() - done;
      const bool switching = next_switch < io.switches.size();
      int64_t at = 0;
      if (switching) {
        at = std::llround(io.switches[next_switch].at_s * io::kAudioRate);
        n = std::min<size_t>(n, static_cast<size_t>(std::max<int64_t>(0, at - stream.samples())));
      }
      const auto t0 = Clock::now();
      auto chunks = n ? stream.push(samples.data() + done, static_cast<int64_t>(n)) : std::vector<MotionClip>{};
      if (switching && stream.samples() >= at) {
        const auto& sw = io.switches[next_switch++];
        for (auto& c : stream.switch_signal(sw.base, sw.domain)) chunks.push_back(std::move(c));
      }
      r.compute_s += std::chrono::duration<double>(Clock::now() - t0).count();
      emit(chunks);
      done += n;
    }
  }
  const auto t0 = Clock::now();
  auto chunks = stream.finish();
  r.compute_s += std::chrono::duration<double>(Clock::now() - t0).count();
  emit(chunks);
  sink.close();
  r.samples = stream.samples();
  r.wall_s = std::chrono::duration<double>(Clock::now() - first).count();
  return r;
}

std::string describe(const StreamReport& r, double fps) {
  const double audio_s = r.samples / static_cast<double>(io::kAudioRate);
  return fmt::format(
      "stream: {:.2f} s of audio, {} frames ({:.2f} s at {:g} fps) in {} windows, {:.2f} s wall\n"
      "stream: latency from a sample's arrival to its frame: median {:.0f} ms, p95 {:.0f} ms, max {:.0f} ms\n"
      "stream: generation {:.2f} s: real-time factor {:.2f}\n",
      audio_s, r.frames, r.frames / fps, fps, r.windows, r.wall_s, generator::nearest_rank(r.latency_ms, 0.5),
      generator::nearest_rank(r.latency_ms, 0.95), generator::nearest_rank(r.latency_ms, 1.0), r.compute_s,
      r.compute_s > 0 ? audio_s / r.compute_s : 0.0);
}

}  // namespace ude2::cli
