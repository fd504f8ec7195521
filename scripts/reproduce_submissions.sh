#!/usr/bin/env bash
# Reproduce the baseline entries of submissions/ on the embedded synthetic benchmark, then re-render
# LEADERBOARD.md. One command, from the repository root:
#
#     scripts/reproduce_submissions.sh            # all entries: prior, MonoScene and ISO at 10 %, 50 % and 100 %
#     scripts/reproduce_submissions.sh prior      # only the entries whose slug contains "prior"
#
# Each entry runs `occbench run-baseline NAME [--train-fraction F] --out RUNS/<slug>` (the baseline trains,
# predicts the synthetic evaluation split and scores it with `occbench eval`), then copies RUNS/<slug>/results.json
# into submissions/<slug>/ next to a generated meta.json (source "reproduced"). Predictions stay in RUNS (out of
# git); their digest is in the result. Result files are never edited by hand.
#
# Environment: OCCBENCH (default: occbench on PATH, else /work/venv/bin/occbench), RUNS (default: runs/reproduce),
# RUN_ARGS (extra run-baseline arguments, e.g. "--device cuda"), SUBMISSIONS (default: submissions) and
# LEADERBOARD (default: LEADERBOARD.md). The synthetic data are generated on
# first use into $OCCBENCH_CACHE (default ~/.cache/occbench). MonoScene and ISO need the baselines extra (torch).
# The generated meta.json describes the default settings; if RUN_ARGS changes what a method uses (e.g.
# --set depth_source=gt), edit the ENTRIES table below to say so.
set -euo pipefail

cd "$(dirname "$0")/.."
OCCBENCH=${OCCBENCH:-$(command -v occbench || echo /work/venv/bin/occbench)}
RUNS=${RUNS:-runs/reproduce}
RUN_ARGS=${RUN_ARGS:-}
SUBMISSIONS=${SUBMISSIONS:-submissions}
LEADERBOARD=${LEADERBOARD:-LEADERBOARD.md}
ONLY=${1:-}
DATASET=synth-occscannet
PROTOCOL=synth-occscannet

# slug | baseline | train fraction | method shown | input modality | depth prior (JSON) | extra data (JSON) | floor
# ISO's cpu preset on the synthetic data uses depth_source=simulated: GT depth corrupted like a monocular
# estimate (occbench_baselines.iso.depth_prior.SimulatedPrior), no pretrained network; meta.json says so.
SIM='["depth prior simulated from the ground-truth depth (depth_source=simulated)"]'
ENTRIES=(
  "synth-prior|prior|1.0|prior (non-learned)|none (no image; non-learned prior)|null|[]|true"
  "synth-monoscene|monoscene|1.0|MonoScene (re-implemented)|rgb|null|[]|false"
  "synth-monoscene-10pct|monoscene|0.1|MonoScene (re-implemented)|rgb|null|[]|false"
  "synth-monoscene-50pct|monoscene|0.5|MonoScene (re-implemented)|rgb|null|[]|false"
  "synth-iso|iso|1.0|ISO (re-implemented)|rgb+simulated-depth|null|$SIM|false"
  "synth-iso-10pct|iso|0.1|ISO (re-implemented)|rgb+simulated-depth|null|$SIM|false"
  "synth-iso-50pct|iso|0.5|ISO (re-implemented)|rgb+simulated-depth|null|$SIM|false"
)

write_meta() {  # slug method modality depth fraction floor extra
  cat > "$SUBMISSIONS/$1/meta.json.tmp" <<JSON
{
  "method": "$2",
  "paper": null,
  "venue": null,
  "year": null,
  "code_url": null,
  "input_modality": "$3",
  "pretrained_depth_prior": $4,
  "extra_data": $7,
  "training_data_fraction": $5,
  "protocol": "$PROTOCOL",
  "protocol_verified": true,
  "dataset": "$DATASET",
  "split": "val",
  "source": "reproduced",
  "floor": $6,
  "notes": ["written by scripts/reproduce_submissions.sh; baseline run settings are in results.json 'extra'"]
}
JSON
  mv "$SUBMISSIONS/$1/meta.json.tmp" "$SUBMISSIONS/$1/meta.json"
}

for entry in "${ENTRIES[@]}"; do
  IFS='|' read -r slug baseline fraction method modality depth extra floor <<< "$entry"
  if [[ -n "$ONLY" && "$slug" != *"$ONLY"* ]]; then continue; fi
  echo "== $slug: occbench run-baseline $baseline --train-fraction $fraction $RUN_ARGS" >&2
  # shellcheck disable=SC2086  # RUN_ARGS is a list of words on purpose
  "$OCCBENCH" run-baseline "$baseline" --dataset "$DATASET" --train-fraction "$fraction" $RUN_ARGS \
      --out "$RUNS/$slug"
  mkdir -p "$SUBMISSIONS/$slug"
  # copy then rename: never a half-written result in submissions/
  install -m 0644 "$RUNS/$slug/results.json" "$SUBMISSIONS/$slug/results.json.tmp"
  mv "$SUBMISSIONS/$slug/results.json.tmp" "$SUBMISSIONS/$slug/results.json"
  write_meta "$slug" "$method" "$modality" "$depth" "$fraction" "$floor" "$extra"
done

"$OCCBENCH" leaderboard render --submissions "$SUBMISSIONS" --out "$LEADERBOARD"
"$OCCBENCH" leaderboard render --check --submissions "$SUBMISSIONS" --out "$LEADERBOARD"
