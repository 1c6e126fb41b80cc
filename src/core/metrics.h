// Metrics as JSON lines in <run>/metrics.jsonl: {"step","epoch","stage","name","value","wall_time"}.
#pragma once

#include <chrono>
#include <string>

namespace ude2 {

class MetricsLog {
 public:
  MetricsLog() = default;
  explicit MetricsLog(std::string path);
  void write(int64_t step, int64_t epoch, const std::string& stage, const std::string& name, double value);
  // Drop lines with step > `step` (after resuming from a checkpoint at `step`, so no line is doubled).
  void truncate_after(int64_t step);
  const std::string& path() const { return path_; }

 private:
  std::string path_;
  std::chrono::steady_clock::time_point start_ = std::chrono::steady_clock::now();
};

}  // namespace ude2
