// Audio as it is recorded: 16 kHz mono 16-bit PCM, raw (s16le) or with a WAV header, from stdin ("-"), a pipe or
// a file that grows (read to its end, then followed until it has not grown for `idle_s` seconds). The WAV header
// is checked as it arrives: 16 kHz, mono, 16-bit PCM (format 1 or WAVE_FORMAT_EXTENSIBLE); a data chunk of size
// 0 or 0xFFFFFFFF (what streaming writers put there before they know it) is read to the end, and bytes after a
// sized data chunk (trailing chunks) are not audio.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

namespace ude2::io {

class PcmStreamReader {
 public:
  // UserError "PATH: <why>" when `input` cannot be opened.
  explicit PcmStreamReader(const std::string& input, double idle_s = 1.0);
  ~PcmStreamReader();
  PcmStreamReader(const PcmStreamReader&) = delete;
  PcmStreamReader& operator=(const PcmStreamReader&) = delete;

  // The samples that arrived, in [-1, 1) (blocking until some do); empty at the end of the stream. UserError
  // naming the input for a read error, a RIFF stream that is not WAVE, a WAV of another format, or a data chunk
  // before its fmt chunk or past the first MB.
  std::vector<float> next();

 private:
  bool parse_header();  // true once the header is consumed (raw PCM has none); false while bytes are missing

  std::string name_;  // the path, or "stdin"
  double idle_s_;
  int fd_ = -1;
  bool owned_ = false, regular_ = false, header_done_ = false;
  double waited_s_ = 0;
  uint64_t data_left_ = UINT64_MAX;
  std::vector<unsigned char> pending_;
};

}  // namespace ude2::io
