#!/usr/bin/env bash
# ude2 tests: set-up (installs what is missing, rebuilds what is stale), then every CTest entry.
#   bash scripts/test.sh              all tests into build/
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
