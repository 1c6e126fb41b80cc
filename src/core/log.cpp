#include "core/log.h"

#include <spdlog/sinks/basic_file_sink.h>
#include <spdlog/sinks/stdout_color_sinks.h>

#include <memory>
#include <mutex>

#include "core/error.h"

namespace ude2::log {

namespace {
std::shared_ptr<spdlog::logger>& logger_slot() {
  static std::shared_ptr<spdlog::logger> logger;
  return logger;
}
std::once_flag g_once;

void ensure() {
  std::call_once(g_once, [] {
    auto console = std::make_shared<spdlog::sinks::stderr_color_sink_mt>();
    console->set_pattern("%H:%M:%S %^%l%$ %v");
    auto logger = std::make_shared<spdlog::logger>("ude2", console);
    logger->set_level(spdlog::level::info);
    logger->flush_on(spdlog::level::info);
    logger_slot() = logger;
  });
}
}  // namespace

void init(const std::string& level) {
  ensure();
  const auto parsed = spdlog::level::from_str(level);
  if (parsed == spdlog::level::off && level != "off")
    throw UserError("--log-level " + quote(level) + ": expected one of trace, debug, info, warn, error, off");
  logger_slot()->set_level(parsed);
}

void add_file(const std::string& path) {
  ensure();
  auto file = std::make_shared<spdlog::sinks::basic_file_sink_mt>(path, /*truncate=*/false);
  file->set_pattern("%Y-%m-%d %H:%M:%S.%e %l %v");
  remove_files();
  logger_slot()->sinks().push_back(file);
}

void remove_files() {
  ensure();
  auto& sinks = logger_slot()->sinks();
  while (sinks.size() > 1) sinks.pop_back();
}

spdlog::logger& get() {
  ensure();
  return *logger_slot();
}

}  // namespace ude2::log
