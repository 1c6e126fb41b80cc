#include "cli/stream.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cstdio>
#include <cstring>
#include <memory>
#include <thread>
#include <vector>

#include <fmt/format.h>

#include "core/error.h"
#include "core/fs.h"
#include "io/audio.h"
#include "io/bvh.h"
#include "io/motion_file.h"

namespace ude2::cli {

namespace {

using Clock = std::chrono::steady_clock;

uint32_t le32(const unsigned char* p) { return p[0] | (p[1] << 8) | (p[2] << 16) | (static_cast<uint32_t>(p[3]) << 24); }
uint16_t le16(const unsigned char* p) { return static_cast<uint16_t>(p[0] | (p[1] << 8)); }

// 16-bit PCM from a file descriptor, a WAV header skipped and checked; follows a growing regular file.
class PcmReader {
 public:
  explicit PcmReader(const StreamIo& io) : name_(io.input == "-" ? "stdin" : io.input), idle_s_(io.idle_s) {
    if (io.input == "-") {
      fd_ = 0;
    } else {
      fd_ = ::open(io.input.c_str(), O_RDONLY | O_CLOEXEC);
      if (fd_ < 0) throw UserError(io.input + ": " + fs::errno_message(errno));
      owned_ = true;
    }
    struct stat st {};
    regular_ = ::fstat(fd_, &st) == 0 && S_ISREG(st.st_mode);
  }
  ~PcmReader() {
    if (owned_) ::close(fd_);
  }

  // Samples that arrived (blocking until some do); empty at the end of the stream.
  std::vector<float> next() {
    for (;;) {
      unsigned char buf[8192];
      const ssize_t got = ::read(fd_, buf, sizeof buf);
      if (got < 0) {
        if (errno == EINTR) continue;
        throw UserError(name_ + ": " + fs::errno_message(errno));
      }
      if (got == 0) {
        if (!regular_ || waited_s_ >= idle_s_) return {};
        std::this_thread::sleep_for(std::chrono::milliseconds(20));  // a file that grows: wait for more
        waited_s_ += 0.02;
        continue;
      }
      waited_s_ = 0;
      pending_.insert(pending_.end(), buf, buf + got);
      if (!header_done_ && !parse_header()) continue;
      std::vector<float> out;
      const size_t usable = std::min(pending_.size(), static_cast<size_t>(data_left_)) / 2 * 2;
      out.reserve(usable / 2);
      for (size_t i = 0; i < usable; i += 2)
        out.push_back(static_cast<int16_t>(le16(pending_.data() + i)) / 32768.0f);
      pending_.erase(pending_.begin(), pending_.begin() + static_cast<std::ptrdiff_t>(usable));
      data_left_ -= usable;
      if (data_left_ == 0) pending_.clear();  // past the WAV's data chunk: trailing chunks are not audio
      if (!out.empty()) return out;
    }
  }

 private:
  // True once the header is consumed (raw PCM has none); false while more bytes are needed.
  bool parse_header() {
    if (pending_.size() < 4) return false;
    if (std::memcmp(pending_.data(), "RIFF", 4) != 0) {
      header_done_ = true;  // raw s16le
      return true;
    }
    if (pending_.size() < 12) return false;
    if (std::memcmp(pending_.data() + 8, "WAVE", 4) != 0) throw UserError(name_ + ": a RIFF stream that is not WAVE");
    size_t at = 12;
    bool fmt_seen = false;
    while (at + 8 <= pending_.size()) {
      const unsigned char* c = pending_.data() + at;
      const uint32_t size = le32(c + 4);
      if (std::memcmp(c, "fmt ", 4) == 0) {
        if (at + 8 + 16 > pending_.size()) return false;
        const uint16_t format = le16(c + 8), channels = le16(c + 10), bits = le16(c + 22);
        const uint32_t rate = le32(c + 12);
        if ((format != 1 && format != 0xFFFE) || channels != 1 || rate != io::kAudioRate || bits != 16)
          throw UserError(fmt::format("{}: WAV of {} channel(s) at {} Hz, {} bits (format {}); a stream must be "
                                      "16 kHz mono 16-bit PCM (resample it, e.g. ude2-data pcm FILE)",
                                      name_, channels, rate, bits, format));
        fmt_seen = true;
      } else if (std::memcmp(c, "data", 4) == 0) {
        if (!fmt_seen) throw UserError(name_ + ": WAV data chunk before its fmt chunk");
        // Streaming writers put 0 or 0xFFFFFFFF in the size when they do not know it yet: read to the end.
        data_left_ = size == 0 || size == 0xFFFFFFFFu ? UINT64_MAX : size;
        pending_.erase(pending_.begin(), pending_.begin() + static_cast<std::ptrdiff_t>(at + 8));
        header_done_ = true;
        return true;
      }
      at += 8 + size + (size & 1);
      if (at > (1u << 20)) throw UserError(name_ + ": no WAV data chunk in the first MB");
    }
    return false;
  }

  std::string name_;
  double idle_s_;
  int fd_ = -1;
  bool owned_ = false, regular_ = false, header_done_ = false;
  double waited_s_ = 0;
  uint64_t data_left_ = UINT64_MAX;
  std::vector<unsigned char> pending_;
};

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

double percentile(std::vector<double> v, double q) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  const auto i = static_cast<size_t>(std::min<double>(v.size() - 1, std::floor(q * (v.size() - 1) + 0.5)));
  return v[i];
}

}  // namespace

StreamReport run_stream(generator::StreamingSynthesis& stream, const StreamIo& io) {
  PcmReader reader(io);
  FrameSink sink(io.output);
  StreamReport r;
  std::vector<std::pair<int64_t, Clock::time_point>> arrivals;  // (samples received so far, when)
  Clock::time_point first{};
  auto emit = [&](const std::vector<MotionClip>& chunks) {
    for (const auto& c : chunks) {
      sink.write(c);
      ++r.windows;
    }
    const auto now = Clock::now();
    // Each new frame's latency: from the arrival of the sample at its time.
    for (; r.frames < stream.frames(); ++r.frames) {
      const int64_t s = std::min(stream.sample_of_frame(r.frames), stream.samples() - 1);
      const auto it = std::upper_bound(arrivals.begin(), arrivals.end(), s,
                                       [](int64_t v, const auto& a) { return v < a.first; });
      const auto arrived = it == arrivals.end() ? arrivals.back().second : it->second;
      r.latency_ms.push_back(std::chrono::duration<double, std::milli>(now - arrived).count());
    }
  };
  for (;;) {
    auto samples = reader.next();
    if (samples.empty()) break;
    const auto now = Clock::now();
    if (arrivals.empty()) first = now;
    arrivals.emplace_back(stream.samples() + static_cast<int64_t>(samples.size()), now);
    const auto t0 = Clock::now();
    auto chunks = stream.push(samples.data(), static_cast<int64_t>(samples.size()));
    r.compute_s += std::chrono::duration<double>(Clock::now() - t0).count();
    emit(chunks);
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
  return fmt::format("stream: {:.2f} s of audio, {} frames ({:.2f} s at {:g} fps) in {} windows, {:.2f} s wall\n"
                     "stream: latency from a sample's arrival to its frame: median {:.0f} ms, p95 {:.0f} ms, max {:.0f} ms\n"
                     "stream: generation {:.2f} s: real-time factor {:.2f}\n",
                     audio_s, r.frames, r.frames / fps, fps, r.windows, r.wall_s, percentile(r.latency_ms, 0.5),
                     percentile(r.latency_ms, 0.95), percentile(r.latency_ms, 1.0), r.compute_s,
                     r.compute_s > 0 ? audio_s / r.compute_s : 0.0);
}

}  // namespace ude2::cli
