#!/usr/bin/env bash
# ude2 tests: set-up (installs what is missing, rebuilds what is stale), then every CTest entry.
#   bash scripts/test.sh              all tests into build/, then the fuzz targets for 20 s each
#   bash scripts/test.sh --sanitize   the fast tests in build-asan/ (ASan + UBSan)
set -euo pipefail
cd "$(dirname "$0")/.."

if [ "${1:-}" = "--sanitize" ]; then
  bash scripts/setup.sh --sanitize
  # LibTorch itself is not built with ASan: leak reports from its static registries are noise.
  export ASAN_OPTIONS=detect_leaks=0:abort_on_error=0 UBSAN_OPTIONS=print_stacktrace=1
  exec ctest --test-dir build-asan --output-on-failure --no-tests=error -L fast -j 2
fi

bash scripts/setup.sh
ctest --test-dir build --output-on-failure --no-tests=error -j 2
# Then every parser under libFuzzer for a short while (UDE2_FUZZ_SECONDS per target, 20 by default; 0 skips):
# any crash, internal error, hang, leak or memory blow-up fails the run (scripts/fuzz.sh).
fuzz_seconds=${UDE2_FUZZ_SECONDS:-20}
if [ "$fuzz_seconds" -gt 0 ]; then bash scripts/fuzz.sh "$fuzz_seconds"; fi
