#include "core/progress.h"

#include <unistd.h>

#include <cmath>

#include <spdlog/fmt/fmt.h>

namespace ude2 {

std::string format_duration(double seconds) {
  if (!std::isfinite(seconds) || seconds < 0) return "?";
  const int64_t s = static_cast<int64_t>(std::llround(seconds));
  if (s >= 3600) return fmt::format("{}h{:02d}m", s / 3600, (s % 3600) / 60);
  if (s >= 60) return fmt::format("{}m{:02d}s", s / 60, s % 60);
  return fmt::format("{}s", s);
}

Progress::Progress(std::string label, int64_t total, std::string unit, int interactive)
    : label_(std::move(label)), total_(total), unit_(std::move(unit)) {
  silent_ = interactive == 2;
  interactive_ = interactive < 0 ? ::isatty(::fileno(stderr)) != 0 : interactive != 0;
  start_ = last_draw_ = std::chrono::steady_clock::now();
}

Progress::~Progress() {
  if (interactive_ && !finished_ && start_done_ >= 0) std::fputc('\n', stream_);
}

std::string Progress::line(const std::string& note) const {
  const double elapsed = std::chrono::duration<double>(std::chrono::steady_clock::now() - start_).count();
  const int64_t counted = start_done_ < 0 ? 0 : done_ - start_done_;
  const double rate = elapsed > 0 ? counted / elapsed : 0.0;
  std::string out = label_ + " ";
  if (total_ > 0) {
    const double frac = std::min(1.0, static_cast<double>(done_) / static_cast<double>(total_));
    const int width = 24;
    const int filled = static_cast<int>(frac * width);
    out += "[" + std::string(filled, '#') + std::string(width - filled, '.') + "] ";
    out += fmt::format("{}/{} {:3.0f}% ", done_, total_, 100.0 * frac);
    const double eta = rate > 0 ? (total_ - done_) / rate : NAN;
    out += fmt::format("{:.2f} {}/s ETA {}", rate, unit_, format_duration(eta));
  } else {
    out += fmt::format("{} {:.2f} {}/s", done_, rate, unit_);
  }
  if (!note.empty()) out += " | " + note;
  return out;
}

void Progress::update(int64_t done, const std::string& note) {
  if (silent_) return;
  if (start_done_ < 0) {
    start_done_ = done;  // rate counts from where this run started (a resumed run starts mid-way)
    start_ = std::chrono::steady_clock::now();
  }
  done_ = done;
  const auto now = std::chrono::steady_clock::now();
  const double since = std::chrono::duration<double>(now - last_draw_).count();
  if (interactive_) {
    if (since < 0.2 && done_ != total_) return;
    std::fprintf(stream_, "\r\033[K%s", line(note).c_str());
    std::fflush(stream_);
    last_draw_ = now;
    return;
  }
  const int decile = total_ > 0 ? static_cast<int>(10 * done_ / total_) : -1;
  if (since >= plain_interval_ || (decile != last_decile_ && decile > 0)) {
    std::fprintf(stream_, "%s\n", line(note).c_str());
    std::fflush(stream_);
    last_draw_ = now;
    last_decile_ = decile;
  }
}

void Progress::finish(const std::string& note) {
  if (finished_ || silent_) return;
  finished_ = true;
  if (start_done_ < 0) return;
  if (interactive_) std::fprintf(stream_, "\r\033[K%s\n", line(note).c_str());
  else std::fprintf(stream_, "%s\n", line(note).c_str());
  std::fflush(stream_);
}

}  // namespace ude2
