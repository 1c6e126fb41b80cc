#include "encoders/feature_cache.h"

#include <cstdio>
#include <filesystem>
#include <map>
#include <mutex>
#include <torch/torch.h>
#include <tuple>

#include "core/config.h"
#include "core/error.h"
#include "core/fs.h"
#include "core/log.h"
#include "io/npy.h"

namespace ude2::encoders {

namespace {
uint64_t fnv1a(const std::string& bytes, uint64_t offset, uint64_t prime) {
  uint64_t h = offset;
  for (unsigned char c : bytes) h = (h ^ c) * prime;
  return h;
}
std::string hex(uint64_t v) {
  char buf[17];
  std::snprintf(buf, sizeof buf, "%016llx", static_cast<unsigned long long>(v));
  return buf;
}
}  // namespace

std::string content_hash(const std::string& bytes) {
  // FNV-1a 64 with its standard offset basis, and a second pass with another basis and another odd multiplier (2^64 / golden ratio),
  // so a collision needs both 64-bit hashes to collide.
  return hex(fnv1a(bytes, 1469598103934665603ULL, 1099511628211ULL)) +
         hex(fnv1a(bytes, 0x84222325cbf29ce4ULL, 0x9E3779B97F4A7C15ULL));
}

std::string file_content_hash(const std::string& path) {
  static std::mutex mu;
  static std::map<std::tuple<std::string, uintmax_t, int64_t>, std::string> known;
  std::error_code ec;
  const auto size = std::filesystem::file_size(path, ec);
  const auto time = std::filesystem::last_write_time(path, ec).time_since_epoch().count();
  if (ec) return content_hash(fs::read_file(path));  // read_file names the file when it cannot be read
  const auto key = std::make_tuple(path, size, static_cast<int64_t>(time));
  {
    std::lock_guard<std::mutex> lock(mu);
    const auto it = known.find(key);
    if (it != known.end()) return it->second;
  }
  const std::string hash = content_hash(fs::read_file(path));
  std::lock_guard<std::mutex> lock(mu);
  known[key] = hash;
  return hash;
}

FeatureCache::FeatureCache(std::string dir) : dir_(std::move(dir)) {
  if (dir_.empty()) throw UserError("feature cache: the folder name is empty");
  fs::make_directories(dir_);
}

std::string FeatureCache::entry(const std::string& audio_path, const AudioFrontEndOptions& options) const {
  const std::string config = config::to_json(options).dump();
  return fs::join(dir_, file_content_hash(audio_path) + "-" + content_hash(config).substr(0, 16) + ".npz");
}

AudioFeatures FeatureCache::get(const std::string& audio_path, const AudioFrontEndOptions& options,
                                const std::function<AudioFeatures()>& compute) {
  const std::string file = entry(audio_path, options);
  if (fs::exists(file)) {
    try {
      const auto arrays = io::read_npz(file);
      AudioFeatures f;
      f.frames = io::require(arrays, "frames", file).to(torch::kFloat32);
      f.fps = io::require(arrays, "fps", file).to(torch::kFloat64).item<double>();
      f.bpm = io::require(arrays, "bpm", file).to(torch::kFloat64).item<double>();
      const auto beats = io::require(arrays, "beats", file).to(torch::kFloat64).contiguous();
      f.beat_times.assign(beats.data_ptr<double>(), beats.data_ptr<double>() + beats.numel());
      ++hits_;
      return f;
    } catch (const UserError& e) {
      log::warn("encoders", "feature cache entry {} is unreadable ({}); computing it again", file, e.what());
    }
  }
  ++misses_;
  AudioFeatures f = compute();
  std::map<std::string, torch::Tensor> arrays;
  arrays["frames"] = f.frames.contiguous();
  arrays["fps"] = torch::tensor({f.fps}, torch::kFloat64);
  arrays["bpm"] = torch::tensor({f.bpm}, torch::kFloat64);
  arrays["beats"] = torch::tensor(f.beat_times, torch::kFloat64);
  io::write_npz(file, arrays);
  return f;
}

}  // namespace ude2::encoders
