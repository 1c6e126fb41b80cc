#include "io/pcm_stream.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cstring>
#include <thread>

#include <fmt/format.h>

#include "core/error.h"
#include "core/fs.h"
#include "io/audio.h"

namespace ude2::io {

namespace {

uint32_t le32(const unsigned char* p) {
  return p[0] | (p[1] << 8) | (p[2] << 16) | (static_cast<uint32_t>(p[3]) << 24);
}
uint16_t le16(const unsigned char* p) { return static_cast<uint16_t>(p[0] | (p[1] << 8)); }

}  // namespace

PcmStreamReader::PcmStreamReader(const std::string& input, double idle_s)
    : name_(input == "-" ? "stdin" : input), idle_s_(idle_s) {
  if (input == "-") {
    fd_ = 0;
  } else {
    fd_ = ::open(input.c_str(), O_RDONLY | O_CLOEXEC);
    if (fd_ < 0) throw UserError(input + ": " + fs::errno_message(errno));
    owned_ = true;
  }
  struct stat st {};
  regular_ = ::fstat(fd_, &st) == 0 && S_ISREG(st.st_mode);
}

PcmStreamReader::~PcmStreamReader() {
  if (owned_) ::close(fd_);
}

std::vector<float> PcmStreamReader::next() {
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
    for (size_t i = 0; i < usable; i += 2) out.push_back(static_cast<int16_t>(le16(pending_.data() + i)) / 32768.0f);
    pending_.erase(pending_.begin(), pending_.begin() + static_cast<std::ptrdiff_t>(usable));
    data_left_ -= usable;
    if (data_left_ == 0) pending_.clear();  // past the WAV's data chunk: trailing chunks are not audio
    if (!out.empty()) return out;
  }
}

bool PcmStreamReader::parse_header() {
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
      if ((format != 1 && format != 0xFFFE) || channels != 1 || rate != kAudioRate || bits != 16)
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

}  // namespace ude2::io
