#include "core/cpu.h"

#include <atomic>
#include <cstdlib>
#include <string>

#if defined(__x86_64__)
#include <cpuid.h>
#endif

#include "core/error.h"

namespace ude2::cpu {

bool has_avx2() {
#if defined(__x86_64__)
  static const bool ok = [] {
    unsigned a = 0, b = 0, c = 0, d = 0;
    if (!__get_cpuid(1, &a, &b, &c, &d)) return false;
    const bool fma = c & (1u << 12), osxsave = c & (1u << 27), avx = c & (1u << 28), f16c = c & (1u << 29);
    if (!(fma && osxsave && avx && f16c)) return false;
    unsigned lo = 0, hi = 0;
    __asm__("xgetbv" : "=a"(lo), "=d"(hi) : "c"(0));
    if ((lo & 6u) != 6u) return false;  // XMM and YMM state enabled by the OS
    if (!__get_cpuid_count(7, 0, &a, &b, &c, &d)) return false;
    return (b & (1u << 5)) != 0;
  }();
  return ok;
#else
  return false;
#endif
}

namespace {

Isa best() { return has_avx2() ? Isa::avx2 : Isa::portable; }

// The environment's choice, read once: UDE2_FORCE_CPU_ISA=portable|avx2 (unset or empty: the best).
Isa from_environment() {
  const char* v = std::getenv("UDE2_FORCE_CPU_ISA");
  const std::string s = v ? v : "";
  if (s.empty()) return best();
  if (s == "portable") return Isa::portable;
  if (s == "avx2") {
    if (!has_avx2()) throw UserError("UDE2_FORCE_CPU_ISA=avx2: this CPU has no AVX2, FMA and F16C");
    return Isa::avx2;
  }
  throw UserError("UDE2_FORCE_CPU_ISA=" + s + ": expected portable or avx2");
}

std::atomic<int>& current() {
  static std::atomic<int> isa{static_cast<int>(from_environment())};
  return isa;
}

}  // namespace

Isa isa() { return static_cast<Isa>(current().load(std::memory_order_relaxed)); }

const char* isa_name(Isa isa) { return isa == Isa::avx2 ? "avx2" : "portable"; }

Isa force_isa(Isa isa) {
  if (isa == Isa::avx2 && !has_avx2())
    throw UserError("cpu: AVX2 kernels asked for, but this CPU has no AVX2, FMA and F16C");
  return static_cast<Isa>(current().exchange(static_cast<int>(isa)));
}

}  // namespace ude2::cpu
