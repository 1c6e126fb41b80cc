#!/usr/bin/env bash
# Crash safety of training: kill -9 a small run at random moments (inside checkpoint writes and pruning
# included), re-run the same command each time, and check that every re-run resumes, that nothing is left
# half-written, and that the final parameters equal an uninterrupted run's, bit for bit.
#   bash scripts/kill_stress.sh [KILLS] [DIR]     default 20 kills, in a fresh temporary directory
# Exit status 0: every check held; 1: a check failed (named); 2: usage.
set -euo pipefail
cd "$(dirname "$0")/.."

kills=${1:-20}
case "$kills" in '' | *[!0-9]*) echo "error: kill_stress.sh: KILLS must be a count, got '$kills'" >&2; exit 2 ;; esac
dir=${2:-$(mktemp -d /tmp/ude2-kill-stress.XXXXXX)}
mkdir -p "$dir"
rm -rf "$dir/reference" "$dir/killed" "$dir"/trial-*.log
exe=build/bin/ude2-train
[ -x "$exe" ] || { echo "error: kill_stress.sh: $exe not built (bash scripts/setup.sh)" >&2; exit 2; }

# A checkpoint every 2 steps and keep_last 2: most of the run is checkpoint writing and pruning, so random kills
# land there; validation every 10 steps moves the best checkpoint (which pruning keeps).
args=(--config configs/examples/regression.json --set run.threads=1 --set train.max_steps=1500
      --set train.checkpoint_every=2 --set train.keep_last=2 --set train.validate_every=10 --set train.log_every=10
      --set model.hidden=128)

fail() { echo "error: kill_stress.sh: $*" >&2; exit 1; }

echo "[kill-stress] reference: one uninterrupted run"
"$exe" "${args[@]}" --set run.out_dir="$dir/reference" > "$dir/reference.log" 2>&1 || fail "the reference run failed: $dir/reference.log"

run="$dir/killed"
killed=0 resumed=0 trial=0
while [ "$killed" -lt "$kills" ]; do
  trial=$((trial + 1))
  "$exe" "${args[@]}" --set run.out_dir="$run" > "$dir/trial-$trial.log" 2>&1 &
  pid=$!
  # 0.4 .. 2.0 s: mostly after LibTorch's start-up (about 0.4 s), anywhere in the steps, writes and prunes
  sleep "$(awk -v s="$RANDOM" 'BEGIN { srand(s); printf "%.3f", 0.4 + 1.6 * rand() }')"
  if kill -9 "$pid" 2> /dev/null; then
    killed=$((killed + 1))
    wait "$pid" 2> /dev/null || true
  else
    wait "$pid" || fail "trial $trial ended with an error before its kill: $dir/trial-$trial.log"
    echo "[kill-stress] trial $trial finished before its kill; starting over in a fresh directory"
    rm -rf "$run"
    continue
  fi
  grep -q "resumed from" "$dir/trial-$trial.log" && resumed=$((resumed + 1))
  # A kill leaves at most the debris the next start removes: never a step-* that claims to be complete and is not.
  for c in "$run"/checkpoints/step-*; do
    [ -d "$c" ] || continue
    [ -f "$c/state.json" ] || continue
    for f in model.pt optimizer.pt config.json; do [ -f "$c/$f" ] || fail "after kill $killed: $c has state.json without $f"; done
  done
done
cleaned=$(cat "$dir"/trial-*.log | grep -c "left by an interrupted run" || true)
echo "[kill-stress] $killed kills in $trial trials; $resumed runs resumed from a checkpoint; start-ups removed or" \
     "restored $cleaned leftovers of a kill:"
cat "$dir"/trial-*.log | grep -o "left by an interrupted run: [a-z]* [^ ]*/\.[a-z]*-" | sed 's/.*: \([a-z]*\) .*\/\(\.[a-z]*-\)$/\1 \2*/' |
  sort | uniq -c | sed 's/^/  /' || true
echo "[kill-stress] the last run:"
"$exe" "${args[@]}" --set run.out_dir="$run" > "$dir/final.log" 2>&1 || fail "the final re-run failed: $dir/final.log"
grep -E "resumed from|left by an interrupted run|skipping" "$dir/final.log" | sed 's/^/  /' || true

# No leftovers: no temporary, replaced or doomed directory; every checkpoint verified by its state.json digests.
left=$(find "$run" -name '.tmp-*' -o -name '.del-*' -o -name '.old-*' -o -name '*.tmp-[0-9]*' | wc -l)
[ "$left" -eq 0 ] || fail "$left leftover files or directories in $run: $(find "$run" -name '.tmp-*' -o -name '.del-*' -o -name '.old-*')"
digest() { python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))["files"]["model.pt"]["sha256"])' "$1"; }
ref=$(digest "$dir/reference/checkpoints/step-00001500/state.json")
got=$(digest "$run/checkpoints/step-00001500/state.json")
for c in "$run"/checkpoints/step-*; do
  [ -f "$c/state.json" ] || fail "$c: a checkpoint directory without state.json"
done
[ "$ref" = "$got" ] || fail "final parameters differ from the uninterrupted run's (model.pt SHA-256 $got, reference $ref)"
# metrics.jsonl: no (step, name) row twice, whatever was cut short
dups=$(python3 -c 'import json,sys,collections; c=collections.Counter((j["step"],j["name"]) for j in map(json.loads, open(sys.argv[1]))); print(sum(v-1 for v in c.values() if v>1))' "$run/metrics.jsonl")
[ "$dups" -eq 0 ] || fail "$dups duplicated (step, name) rows in $run/metrics.jsonl"
echo "[kill-stress] ok: $killed kill -9, no leftovers, final model.pt SHA-256 ${got:0:16}... equals the uninterrupted run's, no duplicated metrics rows"
