// What the CPU can run, for code with a vector path beside its portable one.
#pragma once

namespace ude2::cpu {

// x86-64 with AVX2, FMA and F16C, and an OS that saves the YMM registers (cpuid + xgetbv, checked once).
bool has_avx2();

}  // namespace ude2::cpu
