// What the CPU can run, and the one point that picks the instruction set of the vector kernels (packed
// decoding's linears, attention and conversions, semantic-aware sampling's distances), as CTranslate2's
// cpu/ ISA dispatch: every kernel with an AVX2 path asks isa(), never the hardware, so a test or a user can run
// the portable path on any machine.
//
// isa() is the best the CPU has, unless forced: by force_isa() (tests run every kernel on both paths;
// ude2-bench-generator's kernel table measures both), or once at the first call by UDE2_FORCE_CPU_ISA=portable|avx2
// in the environment (a bug report's reproduction; `ude2-data env` prints the ISA in use). SHA-256 has its own
// switch (core/sha256.h): it needs the SHA extensions, not AVX2.
#pragma once

namespace ude2::cpu {

// x86-64 with AVX2, FMA and F16C, and an OS that saves the YMM registers (cpuid + xgetbv, checked once).
bool has_avx2();

enum class Isa { portable, avx2 };

// The instruction set the vector kernels run now.
Isa isa();
const char* isa_name(Isa isa);  // "portable" | "avx2"
// Run the kernels on `isa` from now on (all threads); returns the previous one. UserError for avx2 on a CPU
// without it.
Isa force_isa(Isa isa);

// Forces an ISA for a scope (tests), the previous one restored after.
class ScopedIsa {
 public:
  explicit ScopedIsa(Isa isa) : previous_(force_isa(isa)) {}
  ~ScopedIsa() { force_isa(previous_); }
  ScopedIsa(const ScopedIsa&) = delete;
  ScopedIsa& operator=(const ScopedIsa&) = delete;

 private:
  Isa previous_;
};

}  // namespace ude2::cpu
