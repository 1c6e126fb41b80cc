// The fuzz targets: one per parser of files that users download or write by hand. Each takes the bytes of one
// input, parses them as ude2 does and returns; a UserError (the input's fault, with its message) is the expected
// outcome of a bad input and is swallowed. Anything else escapes: an internal error, a crash, a hang or an
// allocation beyond the budget is a finding. Built into the libFuzzer programs (fuzz/fuzz_main.cpp, build option
// UDE2_FUZZ) and into the tests, which replay the findings kept under tests/fuzz/<target>/.
#pragma once

#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

namespace ude2::fuzz {

// The targets by name: bvh, npy, npz, pickle, audio, textgrid, config, checkpoint_state, clip_vocab, clip_text.
const std::vector<std::string>& target_names();

// Run one input through `target`: true when it parsed, false when it was refused with a UserError (its message in
// `refusal` when given); std::invalid_argument for an unknown target name.
bool run_one(const std::string& target, const uint8_t* data, size_t size, std::string* refusal = nullptr);

// The targets that read a path write the input to <scratch>/ude2-fuzz-<pid>/ (scratch: /dev/shm, else /tmp), which
// the process removes at exit. This removes the ones whose process is gone (killed, crashed); returns how many.
int remove_stale_scratch();

}  // namespace ude2::fuzz
