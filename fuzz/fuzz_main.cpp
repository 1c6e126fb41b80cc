// libFuzzer's entry for one target (UDE2_FUZZ_TARGET, a name of fuzz/targets.h); built per target by the
// UDE2_FUZZ option of the build (scripts/fuzz.sh).
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <exception>

#include "targets.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  try {
    ude2::fuzz::run_one(UDE2_FUZZ_TARGET, data, size);
  } catch (const std::exception& e) {
    // Not a UserError: what ude2 would report as an internal error (exit 1). A finding.
    std::fprintf(stderr, "ude2 fuzz: internal error: %s\n", e.what());
    std::abort();
  }
  return 0;
}
