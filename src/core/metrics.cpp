#include "core/metrics.h"

#include <cmath>
#include <sstream>

#include <nlohmann/json.hpp>

#include "core/fs.h"

namespace ude2 {

MetricsLog::MetricsLog(std::string path) : path_(std::move(path)) {}

void MetricsLog::write(int64_t step, int64_t epoch, const std::string& stage, const std::string& name, double value) {
  if (path_.empty()) return;
  nlohmann::json j;
  j["step"] = step;
  j["epoch"] = epoch;
  j["stage"] = stage;
  j["name"] = name;
  j["value"] = std::isfinite(value) ? nlohmann::json(value) : nlohmann::json(std::to_string(value));
  j["wall_time"] = std::chrono::duration<double>(std::chrono::steady_clock::now() - start_).count();
  fs::append_line(path_, j.dump());
}

void MetricsLog::truncate_after(int64_t step) {
  if (path_.empty() || !fs::exists(path_)) return;
  std::istringstream in(fs::read_file(path_));
  std::string kept;
  for (std::string line; std::getline(in, line);) {
    if (line.empty()) continue;
    const auto j = nlohmann::json::parse(line, nullptr, /*allow_exceptions=*/false);
    // A line that is not ours (not an object with an integral step) is kept as it is.
    if (j.is_discarded() || !j.is_object() || !j.contains("step") || !j["step"].is_number_integer() ||
        j["step"].get<int64_t>() <= step)
      kept += line + "\n";
  }
  fs::write_file_atomic(path_, kept);
}

}  // namespace ude2
