#!/usr/bin/env bash
# ude2 fuzzing: every parser (fuzz/targets.h) under libFuzzer with AddressSanitizer + UBSan, from a seed corpus
# of real files.
#   bash scripts/fuzz.sh SECONDS [TARGET...]   run each target (default: all) for SECONDS, two at a time
# Builds build-fuzz/ (scripts/setup.sh --fuzz); the corpus grows in build-fuzz/corpus/<target>/ from run to run.
# A finding is a crash, an internal error (anything but the input's UserError), a hang past 10 s per input, a
# leak, or more than 2 GB of memory for one input (the targets' baseline, LibTorch + ASan, is ~0.7 GB). Findings
# land in build-fuzz/findings/<target>/; once fixed, move each to tests/fuzz/<target>/, where the tests replay
# it. Exit status 0: no finding; 1: findings (listed); 2: usage.
set -euo pipefail
cd "$(dirname "$0")/.."

seconds=${1:-}
case "$seconds" in
  '' | *[!0-9]*) echo "error: fuzz.sh: expected the seconds per target, e.g. bash scripts/fuzz.sh 600" >&2; exit 2 ;;
esac
shift
all=(bvh npy npz pickle audio textgrid config checkpoint_state clip_vocab clip_text yaml torch_file gltf serve_request)
targets=("$@")
[ ${#targets[@]} -gt 0 ] || targets=("${all[@]}")
for t in "${targets[@]}"; do
  [[ " ${all[*]} " == *" $t "* ]] || { echo "error: fuzz.sh: unknown target '$t' (expected: ${all[*]})" >&2; exit 2; }
done

bash scripts/setup.sh --fuzz
shared=../shared/data
out=build-fuzz
[ -d "$shared" ] || echo "[fuzz] $shared is absent: seeding from the repository's files only"

# max_len per target: the inputs libFuzzer builds stay within it (real files are cut to it as seeds).
max_len() {
  case "$1" in
    config | checkpoint_state | clip_text) echo 16384 ;;
    *) echo 65536 ;;
  esac
}

# seed TARGET FILE...: the first max_len bytes of each file (and of the kept findings) into the corpus.
seed() {
  local t=$1 dir=$out/corpus/$1 n=0
  shift
  mkdir -p "$dir"
  for f in "$@" tests/fuzz/"$t"/*; do
    [ -f "$f" ] || continue
    [ "$(basename "$f")" = README.md ] && continue
    n=$((n + 1))
    head -c "$(max_len "$t")" "$f" > "$dir/seed-$n-$(basename "$f")"
  done
  echo "[fuzz] $t: $n seed files, $(ls "$dir" | wc -l) in the corpus"
}

# pick N DIR PATTERN: the first N files under DIR named PATTERN (none when DIR is absent).
pick() { [ -d "$2" ] && find "$2" -type f -name "$3" | sort | head -n "$1" || true; }

prepare() {
  local t=$1 tmp
  case "$t" in
    bvh) seed bvh $(pick 8 "$shared"/bvh '*.bvh') $(pick 24 "$shared"/bandai-namco-2 '*.bvh') $(pick 8 data/synth '*.bvh') ;;
    npy) seed npy $(pick 8 "$shared"/humanml3d '*.npy') ;;
    npz)
      tmp=$out/seeds/npz
      mkdir -p "$tmp"
      # A small npz of every kind of entry ude2 reads (stored and deflated), when numpy is at hand.
      /usr/bin/python3 -c 'import numpy as n, sys
n.savez(sys.argv[1] + "/small.npz", poses=n.zeros((4, 9), "f4"), trans=n.ones((4, 3)), fps=n.array(30), names=n.array(["a", "bc"]))
n.savez_compressed(sys.argv[1] + "/small_deflated.npz", poses=n.arange(24, dtype="f8").reshape(2, 12))' "$tmp" 2> /dev/null || true
      seed npz $(pick 4 "$tmp" '*.npz') $(pick 4 "$shared"/amass '*.npz') $(pick 16 data/synth '*.npz') ;;
    pickle) seed pickle $(pick 4 "$shared"/aistpp '*.pkl') ;;
    audio) seed audio $(pick 4 "$shared"/beat '*.wav') $(pick 4 "$shared"/music '*.*') $(pick 8 data/synth '*.wav') ;;
    textgrid)
      tmp=$out/seeds/textgrid
      mkdir -p "$tmp"
      cat > "$tmp/words.TextGrid" << 'TEXTGRID'
File type = "ooTextFile"
Object class = "TextGrid"

xmin = 0
xmax = 1.5
tiers? <exists>
size = 1
item []:
    item [1]:
        class = "IntervalTier"
        name = "words"
        xmin = 0
        xmax = 1.5
        intervals: size = 3
        intervals [1]:
            xmin = 0
            xmax = 0.4
            text = "hello"
        intervals [2]:
            xmin = 0.4
            xmax = 0.9
            text = ""
        intervals [3]:
            xmin = 0.9
            xmax = 1.5
            text = "world"
TEXTGRID
      seed textgrid "$tmp/words.TextGrid" $(pick 16 data/synth '*.TextGrid') ;;
    config)
      tmp=$out/seeds/config
      mkdir -p "$tmp"
      for f in $(pick 40 configs '*.json'); do
        # line 1 is a --set override, the rest the config
        { echo "train.max_steps=7"; cat "$f"; } > "$tmp/$(echo "$f" | tr / _)"
      done
      seed config "$tmp"/* ;;
    checkpoint_state)
      tmp=$out/seeds/checkpoint_state
      mkdir -p "$tmp"
      cat > "$tmp/state.json" << 'JSON'
{"format_version": 1, "step": 40, "epoch": 1, "step_in_epoch": 8, "stage": "text", "kind": "vqvae", "rng": "AAAA",
 "world_size": 2, "rank_rngs": ["AAAA"], "best_metric": "val_mpjpe", "best_value": 0.25, "best_step": 30,
 "reason": "periodic", "task": {},
 "files": {"model.pt": {"bytes": 280854, "sha256": "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855"}}}
JSON
      seed checkpoint_state "$tmp/state.json" $(pick 8 runs state.json) ;;
    yaml) seed yaml tests/data/official/config.yaml tests/data/official/full/config_exp1.yaml ;;
    torch_file)
      tmp=$out/seeds/torch_file
      mkdir -p "$tmp"
      # Small torch.save files of both formats (tests/fixtures/torch_files.py), when Python's torch is at hand.
      /usr/bin/python3 tests/fixtures/torch_files.py "$tmp" > /dev/null 2>&1 || true
      seed torch_file $(pick 12 "$tmp" '*.pt*') ;;
    gltf)
      tmp=$out/seeds/gltf
      mkdir -p "$tmp"
      # ude2's own glTF of a short BVH (.glb and .gltf), when the main build is at hand.
      for f in $(pick 2 "$shared"/bandai-namco-2 '*.bvh'); do
        [ -x build/bin/ude2-data ] || break
        build/bin/ude2-data convert "$f" "$tmp/$(basename "$f" .bvh).glb" --fps 5 > /dev/null 2>&1 || true
        build/bin/ude2-data convert "$f" "$tmp/$(basename "$f" .bvh).gltf" --fps 5 > /dev/null 2>&1 || true
      done
      seed gltf $(pick 4 "$tmp" '*.gl*') ;;
    serve_request)
      tmp=$out/seeds/serve_request
      mkdir -p "$tmp"
      # line 1 is the Content-Type, the rest the body of POST /v1/generate
      printf 'application/json\n{"text": "a person waves", "seconds": 3, "num": 2, "sampling": {"kind": "topp", "temperature": 0.8}, "formats": ["bvh", "glb"]}' > "$tmp/text.txt"
      printf 'application/json\n{"modality": "music", "audio_base64": "UklGRiQAAABXQVZFZm10IBAAAAABAAEAgD4AAAB9AAACABAAZGF0YQAAAAA="}' > "$tmp/b64.txt"
      { printf 'multipart/form-data; boundary=xYz\n--xYz\r\nContent-Disposition: form-data; name="request"\r\n\r\n{"speaker": 1}\r\n--xYz\r\nContent-Disposition: form-data; name="audio"; filename="a.wav"\r\nContent-Type: audio/wav\r\n\r\n'
        head -c 400 tests/data/golden/generate/speech.wav; printf '\r\n--xYz--\r\n'; } > "$tmp/multipart.txt"
      seed serve_request "$tmp"/*.txt ;;
    clip_vocab)
      tmp=$out/seeds/clip_vocab
      mkdir -p "$tmp"
      printf '"bpe_simple_vocab_16e6.txt#version: 0.2\ni n\nt h\na n\nr e\n' | gzip -c > "$tmp/small.txt.gz"
      seed clip_vocab "$tmp/small.txt.gz" ;;
    clip_text)
      tmp=$out/seeds/clip_text
      mkdir -p "$tmp"
      if [ -f "$shared/beat/beat_words.txt" ]; then head -c 2000 "$shared/beat/beat_words.txt" > "$tmp/words.txt"; fi
      printf 'a person walks forward &amp; waves their right hand, then sits down.' > "$tmp/caption.txt"
      printf 'Caf\xc3\xa9 d\xc3\xa9j\xc3\xa0 vu: \xe2\x80\x9cquoted\xe2\x80\x9d 12 steps &#x263a;' > "$tmp/unicode.txt"
      seed clip_text "$tmp"/* ;;
  esac
}

# run TARGET: one libFuzzer run; its log in build-fuzz/logs/<target>.log.
run() {
  local t=$1 status
  mkdir -p "$out/findings/$t" "$out/logs"
  # libFuzzer checks each input for leaks (-detect_leaks=1); fuzz/lsan.supp names the system libraries' own.
  ASAN_OPTIONS=detect_leaks=1:abort_on_error=0 UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1 \
  LSAN_OPTIONS=suppressions=fuzz/lsan.supp:print_suppressions=0 \
    "$out/bin/fuzz-$t" -max_total_time="$seconds" -timeout=10 -rss_limit_mb=2048 -max_len="$(max_len "$t")" \
    -print_final_stats=1 -detect_leaks=1 -artifact_prefix="$out/findings/$t/" "$out/corpus/$t" \
    > "$out/logs/$t.log" 2>&1 && status=0 || status=$?
  echo "$status" > "$out/logs/$t.status"
}

for t in "${targets[@]}"; do prepare "$t"; done
echo "[fuzz] ${#targets[@]} targets x ${seconds} s, two at a time"
start=$(date +%s)
running=0
for t in "${targets[@]}"; do
  run "$t" &
  running=$((running + 1))
  if [ "$running" -ge 2 ]; then
    wait -n || true
    running=$((running - 1))
  fi
done
wait || true

found=0
printf '%-18s %10s %10s %8s %9s %s\n' target execs execs/s peak_MB findings status
for t in "${targets[@]}"; do
  log=$out/logs/$t.log
  execs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "$log" | grep -o '[0-9]*$' || echo '?')
  rate=$(grep -o 'stat::average_exec_per_sec: *[0-9]*' "$log" | grep -o '[0-9]*$' || echo '?')
  rss=$(grep -o 'stat::peak_rss_mb: *[0-9]*' "$log" | grep -o '[0-9]*$' || echo '?')
  n=$(ls "$out/findings/$t" | wc -l)
  status=$(cat "$out/logs/$t.status")
  [ "$n" -eq 0 ] && [ "$status" -eq 0 ] || found=1
  printf '%-18s %10s %10s %8s %9s %s\n' "$t" "$execs" "$rate" "$rss" "$n" \
    "$([ "$status" -eq 0 ] && echo ok || echo "exit $status: see $log")"
done
echo "[fuzz] done in $(( $(date +%s) - start )) s"
if [ "$found" -ne 0 ]; then
  echo "error: fuzz.sh: findings in $out/findings/ (reproduce: $out/bin/fuzz-TARGET FILE)" >&2
  ls -1 "$out"/findings/*/* 2> /dev/null | sed 's/^/  /' >&2 || true
  exit 1
fi
