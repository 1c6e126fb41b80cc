#!/usr/bin/env bash
# Table 4 of the paper for one dataset: the 2 x 2 of {two-stage decoder, weight re-initialisation} for the torso
# tokenizer, trained with the same config, budget (steps) and seed, evaluated on the held-out test split.
#   bash scripts/ablate_tokenizer.sh DATASET [--steps N] [--seed S] [--out DIR] [--threads T] [--jobs J] [--resume]
#                                    [--motion-ae DIR] [--set KEY=VALUE ...]
# --jobs J trains J variants at once (each with --threads T, default 1 then): on 2 cores two single-threaded
# runs beat one two-threaded run, and a loaded machine makes two-threaded OpenMP runs crawl.
# DATASET: bandai (../shared/data/bandai-namco-2), synth (the synthetic world), or a config file.
# --motion-ae DIR adds the reconstruction FID (whole clips, in that motion AE's space: the paper's Table 4 FID);
# --set passes an override to every variant's training (e.g. --set model.canonical_facing=false for the paper's
# world-frame windows; configs/bandai/tokenizers/torso_text_paper.json is the paper's tokenizer at paper scale).
# Prints a Markdown table (tiled MPJPE/MPJVE/MPJAE, whole-clip MPJPE with one anchor per clip, FID); each variant's
# run, eval JSON and Fig. 12 PNG stay under DIR/<variant>/.
set -euo pipefail
cd "$(dirname "$0")/.."

usage() { echo "usage: $0 DATASET [--steps N] [--seed S] [--out DIR] [--threads T] [--jobs J] [--resume] [--motion-ae DIR] [--set K=V ...]" >&2; exit 2; }
[ $# -ge 1 ] || usage
dataset=$1; shift
steps=""; seed=1; out=""; threads=""; jobs=1; resume=0; motion_ae=""; extra=()
while [ $# -gt 0 ]; do
  case $1 in
    --steps) steps=$2; shift 2 ;;
    --seed) seed=$2; shift 2 ;;
    --out) out=$2; shift 2 ;;
    --threads) threads=$2; shift 2 ;;
    --jobs) jobs=$2; shift 2 ;;
    --resume) resume=1; shift ;;
    --motion-ae) motion_ae=$2; shift 2 ;;
    --set) extra+=(--set "$2"); shift 2 ;;
    *) echo "error: ablate_tokenizer.sh: unknown option '$1'" >&2; usage ;;
  esac
done
case $dataset in
  bandai) config=configs/bandai/tokenizers/torso_text.json ;;
  synth) config=configs/tokenizers/torso_text.json ;;
  *) config=$dataset ;;
esac
[ -f "$config" ] || { echo "error: ablate_tokenizer.sh: $config: no such config (expected bandai, synth or a file)" >&2; exit 2; }
name=$(basename "$config" .json)
out=${out:-runs/ablate_tokenizer/$(basename "$(dirname "$(dirname "$config")")")_$name}
[ -x build/bin/ude2-train ] || bash scripts/setup.sh

num() { sed -n "s/^  \"$2\": \([-0-9.eE+]*\),\{0,1\}$/\1/p" "$1"; }

[ -n "$threads" ] || { [ "$jobs" -gt 1 ] && threads=1 || threads=0; }
variants=()
for two_stage in false true; do for reinit in false true; do variants+=("$two_stage:$reinit"); done; done

train_variant() {
  local two_stage=${1%:*} reinit=${1#*:}
  local variant="two_stage-${two_stage}_reinit-${reinit}" run
  run="$out/$variant"
  [ $resume = 1 ] || rm -rf "$run"
  mkdir -p "$run"
  local sets=(--set "run.out_dir=$run" --set "run.name=$variant" --set "run.seed=$seed" --set "run.threads=$threads"
              --set "model.two_stage=$two_stage" --set "model.quantizer.reinit.enabled=$reinit")
  [ -z "$steps" ] || sets+=(--set "train.max_steps=$steps")
  sets+=("${extra[@]}")
  local start
  start=$(date +%s)
  build/bin/ude2-train --config "$config" "${sets[@]}" > "$run/train.out" 2>&1 ||
    { echo "error: ablate_tokenizer.sh: training $variant failed; see $run/train.out" >&2; tail -3 "$run/train.out" >&2; return 1; }
  echo $(( $(date +%s) - start )) > "$run/train_seconds"
  echo "== $variant: trained in $(cat "$run/train_seconds") s" >&2
}

echo "== training ${#variants[@]} variants of $config ($jobs at a time, $threads threads each; logs in $out/*/train.out)" >&2
pids=()
for v in "${variants[@]}"; do
  train_variant "$v" &
  pids+=($!)
  if [ ${#pids[@]} -ge "$jobs" ]; then wait "${pids[0]}" || exit 1; pids=("${pids[@]:1}"); fi
done
for p in "${pids[@]}"; do wait "$p" || exit 1; done

rows=()
for v in "${variants[@]}"; do
  two_stage=${v%:*}; reinit=${v#*:}
  variant="two_stage-${two_stage}_reinit-${reinit}"
  run="$out/$variant"
  echo "== $variant: evaluating the best checkpoint (val MPJPE) on the test split" >&2
  fid_args=()
  [ -z "$motion_ae" ] || fid_args=(--motion-ae "$motion_ae")
  build/bin/ude2-eval --log-level warn tokenizer --checkpoint "$run" --which best --split test \
    --out "$run/eval" --json "$run/eval/report.json" "${fid_args[@]}" >&2
  j="$run/eval/report.json"
  fid=$(num "$j" fid); fid=${fid:--}
  [ "$fid" = - ] || fid=$(printf '%.4f' "$fid")
  rows+=("$(printf '| %s | %s | %.4f | %.4f | %.5f | %.5f | %.4f / %.5f / %.5f | %s | %.1f%% | %.1f | %s | %ss |' \
    "$([ $two_stage = true ] && echo yes || echo no)" "$([ $reinit = true ] && echo yes || echo no)" \
    "$(num "$j" mpjpe)" "$(num "$j" whole_clip_mpjpe)" "$(num "$j" mpjve)" "$(num "$j" mpjae)" \
    "$(num "$j" mpjpe_l1)" "$(num "$j" mpjve_l1)" "$(num "$j" mpjae_l1)" "$fid" \
    "$(awk "BEGIN {print 100 * $(num "$j" activation_rate)}")" "$(num "$j" perplexity)" "$(num "$j" step)" \
    "$(cat "$run/train_seconds")")")
done

echo
echo "Table 4 ($name, test split, seed $seed${extra[*]:+, ${extra[*]}}): MPJPE (tiled) and whole-clip MPJPE in metres," \
  "MPJVE m/frame, MPJAE m/frame^2 (per-joint norms), their official F.l1_loss forms (mean absolute coordinate: the" \
  "scale of the paper's 0.054 / 0.087 / 0.018), FID${motion_ae:+ in the space of $motion_ae}"
echo
echo "| Two-stage | Re-init | MPJPE | whole-clip MPJPE | MPJVE | MPJAE | L1 MPJPE / MPJVE / MPJAE (official) | FID | code activation | perplexity | best step | train time |"
echo "|---|---|---|---|---|---|---|---|---|---|---|---|"
printf '%s\n' "${rows[@]}"
