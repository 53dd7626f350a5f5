#!/usr/bin/env bash
# Our TPE vs Optuna's TPESampler vs random search on the twin objective (issue 10, item 5):
# median and IQR of the best J at trials 24 and TRIALS, one-sided Mann-Whitney p, time per
# suggestion, trials per second. Not a test. Knobs: SEEDS (30), TRIALS (79), JOBS (2),
# STUDY (config/studies/stage-a.toml), OUT.
set -euo pipefail
cd "$(dirname "$0")/../.."
SEEDS="${SEEDS:-30}" TRIALS="${TRIALS:-79}" JOBS="${JOBS:-2}"
STUDY="${STUDY:-config/studies/stage-a.toml}"
target="${CARGO_TARGET_DIR:-$PWD/target}"
OUT="${OUT:-$target/tuner-vs-optuna-$(date +%Y%m%d-%H%M%S)}"
echo "# building npid-tuner (release)" >&2
cargo build --release -q -p tuner --bin npid-tuner >&2
python="$(ops/python-env.sh)"
"$python" ops/bench/tuner_vs_optuna.py "$target/release/npid-tuner" "$STUDY" "$OUT" \
    --seeds "$SEEDS" --trials "$TRIALS" --jobs "$JOBS"
echo "# per-seed rows: $OUT/bench.csv" >&2
