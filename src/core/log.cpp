#include "core/log.h"

#include <fcntl.h>
#include <unistd.h>

#include <spdlog/sinks/base_sink.h>
#include <spdlog/sinks/stdout_color_sinks.h>

#include <cerrno>
#include <memory>
#include <mutex>

#include "core/error.h"
#include "core/fs.h"

namespace ude2::log {

namespace {
std::shared_ptr<spdlog::logger>& logger_slot() {
  static std::shared_ptr<spdlog::logger> logger;
  return logger;
}
std::once_flag g_once;

std::mutex g_failure_mutex;
std::string g_failure;

// A file sink that checks every write: on a failure it cuts the file back to the length it had before the
// message and keeps the first failure for file_failure().
class CheckedFileSink final : public spdlog::sinks::base_sink<std::mutex> {
 public:
  explicit CheckedFileSink(std::string path) : path_(std::move(path)) {
    fd_ = ::open(path_.c_str(), O_CREAT | O_WRONLY | O_APPEND | O_CLOEXEC, 0644);
    if (fd_ < 0) throw UserError(file_error(path_, "cannot append: " + fs::errno_message(errno)));
  }
  ~CheckedFileSink() override {
    if (fd_ >= 0) ::close(fd_);
  }

 protected:
  void sink_it_(const spdlog::details::log_msg& msg) override {
    if (failed_) return;
    spdlog::memory_buf_t line;
    formatter_->format(msg, line);
    const off_t before = ::lseek(fd_, 0, SEEK_END);
    const char* p = line.data();
    size_t n = line.size();
    while (n > 0) {
      const ssize_t w = ::write(fd_, p, n);
      if (w < 0 && errno == EINTR) continue;
      if (w <= 0) {
        const int err = w < 0 ? errno : ENOSPC;
        if (before >= 0 && ::ftruncate(fd_, before) != 0) {
          // the message below names the first failure
        }
        failed_ = true;
        std::lock_guard<std::mutex> lock(g_failure_mutex);
        if (g_failure.empty()) g_failure = file_error(path_, fs::errno_message(err));
        return;
      }
      p += w;
      n -= static_cast<size_t>(w);
    }
  }
  void flush_() override {}

 private:
  std::string path_;
  int fd_ = -1;
  bool failed_ = false;
};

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
  auto file = std::make_shared<CheckedFileSink>(path);
  file->set_pattern("%Y-%m-%d %H:%M:%S.%e %l %v");
  remove_files();
  logger_slot()->sinks().push_back(file);
}

std::string file_failure() {
  std::lock_guard<std::mutex> lock(g_failure_mutex);
  return g_failure;
}

void throw_if_file_failed() {
  const std::string f = file_failure();
  if (!f.empty()) throw UserError(f);
}

void remove_files() {
  ensure();
  {
    std::lock_guard<std::mutex> lock(g_failure_mutex);
    g_failure.clear();
  }
  auto& sinks = logger_slot()->sinks();
  while (sinks.size() > 1) sinks.pop_back();
}

spdlog::logger& get() {
  ensure();
  return *logger_slot();
}

}  // namespace ude2::log
