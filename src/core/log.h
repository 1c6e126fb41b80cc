// Logging: spdlog to the console (stderr) and, once a run directory is known, to <run>/train.log.
// Messages carry a "[subsystem]" prefix: log::info("train", "step {}", n) -> "[train] step 12".
#pragma once

#include <string>

#include <spdlog/spdlog.h>

namespace ude2::log {

// Console logger at `level` (trace, debug, info, warn, error, off); UserError for another name.
void init(const std::string& level);
// Also write everything to `path` (appending, one write(2) per message). A failed write (a full disk) cuts the
// file back to its last whole line and is kept, not thrown: spdlog calls sinks where exceptions are swallowed.
void add_file(const std::string& path);
// The first write failure of the log file as "<path>: <reason>" ("" when none); throw_if_file_failed() throws
// it as a UserError (the trainer calls it after each step).
std::string file_failure();
void throw_if_file_failed();
// Stop writing to the file added last (tests run several trainers in one process).
void remove_files();
spdlog::logger& get();

template <class... Args>
void info(const char* subsystem, fmt::format_string<Args...> f, Args&&... args) {
  get().info("[{}] {}", subsystem, fmt::format(f, std::forward<Args>(args)...));
}
template <class... Args>
void warn(const char* subsystem, fmt::format_string<Args...> f, Args&&... args) {
  get().warn("[{}] {}", subsystem, fmt::format(f, std::forward<Args>(args)...));
}
template <class... Args>
void debug(const char* subsystem, fmt::format_string<Args...> f, Args&&... args) {
  get().debug("[{}] {}", subsystem, fmt::format(f, std::forward<Args>(args)...));
}
template <class... Args>
void error(const char* subsystem, fmt::format_string<Args...> f, Args&&... args) {
  get().error("[{}] {}", subsystem, fmt::format(f, std::forward<Args>(args)...));
}

}  // namespace ude2::log
