#!/usr/bin/env bash
# Reproduce the baseline entries of submissions/ on the embedded synthetic benchmark, then re-render
# LEADERBOARD.md and the reproduced tables of docs/baseline-results.md. One command, from the repository root:
#
#     scripts/reproduce_submissions.sh            # all entries: prior; MonoScene and ISO at 10 %, 50 %, 100 %
#                                                 # of the training rooms, and at 100 % with a second seed
#     scripts/reproduce_submissions.sh prior      # only the entries whose slug contains "prior"
#
# Each entry runs `occbench run-baseline NAME --train-fraction F --seed S --threads $THREADS --out RUNS/<slug>` (the
# baseline trains for the cpu preset's fixed step budget, predicts the synthetic evaluation split and scores it
# as `occbench eval --ci` does), then copies RUNS/<slug>/results.json into submissions/<slug>/ next to a
# generated meta.json (source "reproduced"). Predictions stay in RUNS (out of git); their digest is in the
# result. Result files are never edited by hand. The paired comparisons listed in submissions/comparisons.json
# are computed by `occbench leaderboard render` from the result files.
#
# Runs are single-threaded by default (THREADS=1): a single-threaded CPU run is bit-for-bit repeatable on the
# same machine, a multi-threaded one is not (parallel reductions), and on 2 cores two single-threaded runs side
# by side (JOBS=2) finish sooner than one 2-thread run after the other (a second thread speeds an ISO step up
# ~1.6x, two runs side by side ~2x). Each run's log is RUNS/<slug>.log. Every run starts from scratch (its
# RUNS/<slug> is removed first: a checkpoint left by older code would otherwise be resumed, since the settings
# hash does not cover the code); FRESH=0 resumes interrupted runs instead.
#
# Environment: OCCBENCH (default: occbench on PATH, else .venv/bin/occbench), PYTHON (default: the python next
# to OCCBENCH), RUNS (default: runs/reproduce), RUN_ARGS (extra run-baseline arguments, e.g. "--device cuda"),
# THREADS (default 1), FRESH (default 1), JOBS (runs at once, default: 2 when THREADS=1 and the machine has >= 2 cores, else 1),
# SUBMISSIONS (default: submissions), LEADERBOARD (default: LEADERBOARD.md), TABLES (default:
# docs/baseline-results.md; set TABLES= to leave it alone; only the shipped submissions/ rewrite it). The
# synthetic data are generated on first
# use into $OCCBENCH_CACHE (default ~/.cache/occbench), once: a parallel run waits for the generating one's lock.
# MonoScene and ISO need the baselines extra (torch).
# The generated meta.json describes the default settings; if RUN_ARGS changes what a method uses (e.g.
# --set depth_source=gt), edit the entries table (occbench/leaderboard/reproduced_entries.txt) to say so. Afterwards
# `occbench leaderboard verify --runs "$RUNS"` re-scores the predictions each run left in RUNS/<slug>/predictions
# and checks them against the entry's results.json.
set -euo pipefail

cd "$(dirname "$0")/.."
OCCBENCH=${OCCBENCH:-$(command -v occbench || echo .venv/bin/occbench)}
PYTHON=${PYTHON:-$(dirname "$OCCBENCH")/python}
RUNS=${RUNS:-runs/reproduce}
RUN_ARGS=${RUN_ARGS:-}
THREADS=${THREADS:-1}
FRESH=${FRESH:-1}
CORES=$(nproc 2>/dev/null || echo 1)
if [[ "$THREADS" == "1" && "$CORES" -ge 2 ]]; then JOBS=${JOBS:-2}; else JOBS=${JOBS:-1}; fi
SUBMISSIONS=${SUBMISSIONS:-submissions}
LEADERBOARD=${LEADERBOARD:-LEADERBOARD.md}
# the tables of docs/baseline-results.md describe the shipped entries: rewritten only when the shipped
# submissions/ are
if [[ "$SUBMISSIONS" == "submissions" ]]; then TABLES=${TABLES-docs/baseline-results.md}; else TABLES=${TABLES-}; fi
ONLY=${1:-}
DATASET=synth-occscannet
PROTOCOL=synth-occscannet

# The entries (slug | baseline | train fraction | seed | method shown | input modality | depth prior (JSON) |
# extra data (JSON) | floor) are data: occbench/leaderboard/reproduced_entries.txt, which the leaderboard reads as well (an
# entry is "reproduced here" only when it is listed there and its result records that line's run). The file is
# parsed by the leaderboard's own parser (`occbench leaderboard reproduced-entries`: fields trimmed, a line
# without 9 non-empty fields refused), so the script runs exactly the entries the leaderboard labels.
ENTRIES_TEXT=$("$OCCBENCH" leaderboard reproduced-entries)
mapfile -t ENTRIES <<< "$ENTRIES_TEXT"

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
  "notes": ["written by scripts/reproduce_submissions.sh; baseline run settings, step budget and threads are in results.json 'extra'"]
}
JSON
  mv "$SUBMISSIONS/$1/meta.json.tmp" "$SUBMISSIONS/$1/meta.json"
}

run_entry() {  # one entry: run, then copy the result and write meta.json (all or nothing)
  local slug=$1 baseline=$2 fraction=$3 seed=$4 method=$5 modality=$6 depth=$7 extra=$8 floor=$9
  local started=$SECONDS
  if [[ "$FRESH" == "1" ]]; then rm -rf "${RUNS:?}/$slug"; fi
  echo "== $slug: occbench run-baseline $baseline --train-fraction $fraction --seed $seed --threads $THREADS $RUN_ARGS" >&2
  # shellcheck disable=SC2086  # RUN_ARGS is a list of words on purpose
  if ! "$OCCBENCH" run-baseline "$baseline" --dataset "$DATASET" --train-fraction "$fraction" --seed "$seed" \
      --threads "$THREADS" $RUN_ARGS --out "$RUNS/$slug" > "$RUNS/$slug.log" 2>&1; then
    echo "== $slug: FAILED (log: $RUNS/$slug.log)" >&2
    tail -n 5 "$RUNS/$slug.log" >&2
    return 1
  fi
  mkdir -p "$SUBMISSIONS/$slug"
  # copy then rename: never a half-written result in submissions/
  install -m 0644 "$RUNS/$slug/results.json" "$SUBMISSIONS/$slug/results.json.tmp"
  mv "$SUBMISSIONS/$slug/results.json.tmp" "$SUBMISSIONS/$slug/results.json"
  write_meta "$slug" "$method" "$modality" "$depth" "$fraction" "$floor" "$extra"
  echo "== $slug: done in $((SECONDS - started)) s" >&2
}

mkdir -p "$RUNS"
failed=0
running=0
for entry in "${ENTRIES[@]}"; do
  IFS='|' read -r slug baseline fraction seed method modality depth extra floor <<< "$entry"
  if [[ -n "$ONLY" && "$slug" != *"$ONLY"* ]]; then continue; fi
  if (( running >= JOBS )); then
    wait -n || failed=1
    running=$((running - 1))
  fi
  run_entry "$slug" "$baseline" "$fraction" "$seed" "$method" "$modality" "$depth" "$extra" "$floor" &
  running=$((running + 1))
done
while (( running > 0 )); do
  wait -n || failed=1
  running=$((running - 1))
done
if (( failed )); then
  echo "some entries failed; LEADERBOARD.md not re-rendered" >&2
  exit 1
fi

"$OCCBENCH" leaderboard render --submissions "$SUBMISSIONS" --out "$LEADERBOARD"
"$OCCBENCH" leaderboard render --check --submissions "$SUBMISSIONS" --out "$LEADERBOARD"
if [[ -n "$TABLES" ]]; then
  "$PYTHON" scripts/readme_tables.py --submissions "$SUBMISSIONS" --doc "$TABLES"
  "$PYTHON" scripts/readme_tables.py --submissions "$SUBMISSIONS" --doc "$TABLES" --check
fi
