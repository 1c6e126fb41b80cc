#!/usr/bin/env bash
# Table 5 of the paper on the synthetic world: semantic enhancement (SemE, Eq. 4) and semantic-aware sampling
# (SaS, Eq. 5). Two generators go through the whole curriculum (text -> music -> speech) with the same configs,
# budget and seed, one with the semantic loss and one without; the first is also sampled without SaS (plain top-k
# sampling). Then Tables 1-3 are printed with the rows GT, Tokenizer (Ours' tokenizers' reconstructions), Ours,
# Ours w/o SaS, Ours w/o SemE and ground truth with shuffled conditions (the chance baseline).
#   bash scripts/ablate_generator.sh [--steps N] [--seed S] [--out DIR] [--threads T] [--repeats R] [--resume] [--parallel-tables]
# Without --steps, "Ours" is the main curriculum itself, runs/stage{1,2,3}_* (the stage configs' budgets and seed
# 1): `ude2-train --config configs/stage3_speech.json` trains whatever of it (and of its tokenizers and
# evaluators) is missing, and only the variant without SemE trains under DIR/no_seme/stage{1,2,3}.
# --steps N trains both variants under DIR/<variant>/stage{1,2,3} with every stage's train.max_steps set to N.
# --resume keeps DIR and continues (finished runs are not trained again); --parallel-tables evaluates the three
# tables at once, one thread each. The tables go to DIR/tables/ as Markdown, JSON, CSV. UDE2_BIN names the folder of the binaries (build/bin).
set -euo pipefail
cd "$(dirname "$0")/.."

usage() { echo "usage: $0 [--steps N] [--seed S] [--out DIR] [--threads T] [--repeats R] [--resume] [--parallel-tables]" >&2; exit 2; }
steps=""; seed=1; out=runs/ablate_generator; threads=0; repeats=20; resume=0; parallel=0; pids=()
while [ $# -gt 0 ]; do
  case $1 in
    --steps) steps=$2; shift 2 ;;
    --seed) seed=$2; shift 2 ;;
    --out) out=$2; shift 2 ;;
    --threads) threads=$2; shift 2 ;;
    --repeats) repeats=$2; shift 2 ;;
    --resume) resume=1; shift ;;
    --parallel-tables) parallel=1; shift ;;
    -h|--help) usage ;;
    *) echo "error: ablate_generator.sh: unknown option '$1'" >&2; usage ;;
  esac
done
bin=${UDE2_BIN:-build/bin}
[ -x "$bin/ude2-train" ] || bash scripts/setup.sh
stages=(configs/stage1_text.json configs/stage2_music.json configs/stage3_speech.json)
for c in "${stages[@]}" configs/eval/text.json configs/eval/music.json configs/eval/speech.json; do
  [ -f "$c" ] || { echo "error: ablate_generator.sh: $c: missing" >&2; exit 2; }
done
[ $resume = 1 ] || rm -rf "$out"
mkdir -p "$out/tables"

if [ -z "$steps" ]; then
  # The main curriculum is "Ours": trained (or finished, if interrupted) with everything it needs.
  echo "== the main curriculum (configs/stage3_speech.json and what it needs)" >&2
  "$bin/ude2-train" --config configs/stage3_speech.json --set "run.threads=$threads" >> "$out/main.out" 2>&1 ||
    { echo "error: ablate_generator.sh: training the main curriculum failed; see $out/main.out" >&2; tail -3 "$out/main.out" >&2; exit 1; }
else
  # What every stage needs besides the previous stage (tokenizers, the motion prior): trained once, shared.
  echo "== building what the stages need (tokenizers, evaluators)" >&2
  for c in "${stages[@]}"; do
    "$bin/ude2-train" --config "$c" --needs-only --set "run.threads=$threads" >> "$out/needs.out" 2>&1 ||
      { echo "error: ablate_generator.sh: building the needs of $c failed; see $out/needs.out" >&2; tail -3 "$out/needs.out" >&2; exit 1; }
  done
fi

# train_variant NAME SEMANTIC_WEIGHT: stages 1-3 under $out/NAME, each starting from the one before.
train_variant() {
  local name=$1 weight=$2 prev="" i=1 start
  for c in "${stages[@]}"; do
    local run="$out/$name/stage$i"
    local sets=(--set "run.out_dir=$run" --set "run.name=${name}_stage$i" --set "run.seed=$seed"
                --set "run.threads=$threads" --set "needs=[]")
    [ -z "$weight" ] || sets+=(--set "model.generator.semantic.weight=$weight")
    [ -z "$prev" ] || sets+=(--set "model.init_from=$prev")
    [ -z "$steps" ] || sets+=(--set "train.max_steps=$steps")
    start=$(date +%s)
    "$bin/ude2-train" --config "$c" "${sets[@]}" > "$run.out" 2>&1 ||
      { echo "error: ablate_generator.sh: training $name stage $i failed; see $run.out" >&2; tail -3 "$run.out" >&2; return 1; }
    echo "== $name stage $i ($c): $(tail -2 "$run.out" | head -1) in $(( $(date +%s) - start )) s" >&2
    prev=$run
    i=$((i + 1))
  done
}

mkdir -p "$out/no_seme"
if [ -z "$steps" ]; then
  ours=runs/stage3_speech
else
  mkdir -p "$out/seme"
  train_variant seme ""    # the stage configs' semantic weight
  ours=$out/seme/stage3
fi
train_variant no_seme 0
no_seme=$out/no_seme/stage3

for domain in text music speech; do
  cfg="$out/tables/eval_$domain.json"
  cat > "$cfg" <<EOF
{
  "extends": "$(pwd)/configs/eval/$domain.json",
  "run": {"out_dir": "$out/tables", "seed": $seed},
  "needs": [],
  "eval": {
    "repeats": $repeats,
    "rows": [
      {"name": "GT", "source": "ground_truth"},
      {"name": "Tokenizer", "source": "tokenizer", "path": "$ours"},
      {"name": "Ours", "source": "generator", "path": "$ours", "seed": $seed},
      {"name": "Ours w/o SaS", "source": "generator", "path": "$ours", "seed": $seed, "sample": {"kind": "sample"}},
      {"name": "Ours w/o SemE", "source": "generator", "path": "$no_seme", "seed": $seed},
      {"name": "Shuffled conditions", "source": "shuffled"}
    ]
  }
}
EOF
  if [ $parallel = 1 ]; then
    # One process per table, one thread each: the tables' work is many small ops, and three single-threaded
    # processes finish sooner than one after the other with all cores.
    echo "== evaluating $domain (in the background)" >&2
    "$bin/ude2-eval" --log-level warn --config "$cfg" --set "run.threads=1" > "$out/tables/table_$domain.out" 2>&1 &
    pids+=($!)
  else
    echo "== evaluating $domain" >&2
    "$bin/ude2-eval" --log-level warn --config "$cfg" --set "run.threads=$threads" | tee "$out/tables/table_$domain.out"
    echo
  fi
done
if [ $parallel = 1 ]; then
  failed=0
  for pid in "${pids[@]}"; do wait "$pid" || failed=1; done
  for domain in text music speech; do cat "$out/tables/table_$domain.out"; echo; done
  [ $failed = 0 ] || { echo "error: ablate_generator.sh: a table failed; see $out/tables/table_*.out" >&2; exit 1; }
fi
echo "tables: $out/tables/table_{text,music,speech}.{md,json,csv}"
