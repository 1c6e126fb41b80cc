// Progress for long loops: a redrawn bar with rate and ETA on a terminal, plain periodic lines otherwise.
#pragma once

#include <chrono>
#include <cstdio>
#include <string>

namespace ude2 {

class Progress {
 public:
  // `total` units (0: unknown), `unit` names them ("step", "clip"). `interactive`: 1 bar, 0 plain lines,
  // -1 bar when stderr is a terminal, 2 silent.
  Progress(std::string label, int64_t total, std::string unit = "it", int interactive = -1);
  ~Progress();
  // Set the position to `done` units; `note` is shown after the rate (e.g. "loss 0.31").
  void update(int64_t done, const std::string& note = "");
  void finish(const std::string& note = "");
  // The line as it would be drawn now (for tests and plain mode).
  std::string line(const std::string& note) const;
  // Plain mode prints at most every `seconds` (default 10 s) and at each 10% mark.
  void set_plain_interval(double seconds) { plain_interval_ = seconds; }
  void set_stream(std::FILE* stream) { stream_ = stream; }

 private:
  std::string label_;
  int64_t total_;
  std::string unit_;
  bool interactive_;
  bool silent_ = false;
  std::FILE* stream_ = stderr;
  int64_t start_done_ = -1;
  int64_t done_ = 0;
  int last_decile_ = -1;
  double plain_interval_ = 10.0;
  bool finished_ = false;
  std::chrono::steady_clock::time_point start_, last_draw_;
};

// "1h02m", "3m07s", "12s".
std::string format_duration(double seconds);

}  // namespace ude2
