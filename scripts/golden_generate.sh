#!/usr/bin/env bash
# Record what one build's ude2-generate writes for the cases of tests/data/golden/generate/cases.txt:
#   bash scripts/golden_generate.sh BIN_DIR OUT_DIR
# BIN_DIR holds the ude2-generate to record (another commit's build: git worktree add /tmp/old COMMIT, build it,
# pass /tmp/old/build/bin); OUT_DIR receives one file per case and their SHA256SUMS. tests/test_generator_
# synthesis.cpp runs the same commands with today's build and compares the digests of its files with
# tests/data/golden/generate/SHA256SUMS, which this script wrote from commit 61b5dd4's build (cases.txt says so;
# change it with the file). To see what differs: run this with both builds and diff the two OUT_DIRs.
set -euo pipefail
if [ $# -ne 2 ]; then echo "usage: bash scripts/golden_generate.sh BIN_DIR OUT_DIR" >&2; exit 2; fi
bin=$(cd "$1" && pwd)
out=$2
here=$(cd "$(dirname "$0")/.." && pwd)
golden=$here/tests/data/golden/generate
[ -x "$bin/ude2-generate" ] || { echo "$bin/ude2-generate: no such program" >&2; exit 2; }
mkdir -p "$out"
out=$(cd "$out" && pwd)
while IFS= read -r line; do
  case "$line" in ''|'#'*) continue ;; esac
  name=${line%%|*}
  args=${line#*|}
  args=${args//\{checkpoint\}/$golden/checkpoint}
  args=${args//\{speech\}/$golden/speech.wav}
  args=${args//\{out\}/$out/$name}
  echo "$name: ude2-generate --threads 1 $args"
  eval "\"$bin/ude2-generate\" --threads 1 $args" > /dev/null
done < "$golden/cases.txt"
(cd "$out" && sha256sum $(sed -n 's/^\([^#|][^|]*\)|.*/\1/p' "$golden/cases.txt") > SHA256SUMS)
echo "wrote $(($(ls "$out" | wc -l) - 1)) files and their SHA256SUMS to $out"
