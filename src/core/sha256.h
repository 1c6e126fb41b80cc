// SHA-256 (FIPS 180-4), for the integrity of checkpoint files: incremental, and of a whole file.
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>
#include <string>

namespace ude2 {

class Sha256 {
 public:
  Sha256();
  void update(const void* data, size_t n);
  // The digest as 64 lowercase hex digits; the object is spent afterwards.
  std::string hex_digest();

 private:
  void block(const uint8_t* p);
  std::array<uint32_t, 8> h_;
  std::array<uint8_t, 64> buf_{};
  size_t used_ = 0;
  uint64_t bytes_ = 0;
};

std::string sha256_hex(const std::string& bytes);
// Of a file, read in chunks; `size` receives its length. UserError naming the path when it cannot be read.
std::string sha256_file(const std::string& path, uint64_t* size = nullptr);

}  // namespace ude2
