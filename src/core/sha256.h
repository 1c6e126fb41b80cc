// SHA-256 (FIPS 180-4), for the integrity of checkpoint files: incremental, and of a whole file. On x86-64 CPUs
// with the SHA extensions (cpuid 7.EBX bit 29) the compression runs on them (sha256rnds2/msg1/msg2, about 1.1
// GB/s on one core here); elsewhere in portable C++ (about 0.2 GB/s; ude2-bench-checkpoint).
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
  void blocks(const uint8_t* p, size_t n);  // n whole 64-byte blocks
  std::array<uint32_t, 8> h_;
  std::array<uint8_t, 64> buf_{};
  size_t used_ = 0;
  uint64_t bytes_ = 0;
};

std::string sha256_hex(const std::string& bytes);
// Whether this CPU's SHA extensions are used (for benchmarks and the tests that compare both paths).
bool sha256_uses_cpu_extensions();
// The portable path forced on (true) or back to the default (false), for those tests.
void sha256_force_portable(bool on);
// Of a file, read in chunks; `size` receives its length. UserError naming the path when it cannot be read.
std::string sha256_file(const std::string& path, uint64_t* size = nullptr);

}  // namespace ude2
