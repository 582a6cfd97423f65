#!/usr/bin/env bash
# The pretrain-vla quality run on these CPUs (docs/vla.md): synthetic loco and mani stores, a LAM on each,
# then the VLA on both with its baselines. Every leg is stopped by --minutes; the budget is in the log.
# Legs already in RUNS_ROOT are reused, so a second call with another DECODING (joint | autoregressive)
# compares the decodings on the same stores and LAMs.
#   [DECODING=joint] [THREADS=2] [LAM_MINUTES=8] [BASELINE=1] bash examples/vla_quality_run.sh [RUNS_ROOT] [VLA_MINUTES]
set -euo pipefail
ROOT=${1:-runs/vla-quality}
VLA_MIN=${2:-30}
DECODING=${DECODING:-joint}
THREADS=${THREADS:-2}
LAM_MIN=${LAM_MINUTES:-8}
W=${WBVLA:-wbvla}
last() { ls -d "$ROOT/$1"/*-"$2" 2>/dev/null | tail -n 1; }
[ -n "$(last collect-ego loco)" ] || $W collect-ego --synthetic loco --clips 240 --seed 1 --runs-root "$ROOT" --name loco --quiet
[ -n "$(last collect-ego mani)" ] || $W collect-ego --synthetic mani --clips 120 --seed 2 --runs-root "$ROOT" --name mani --quiet
LAM="--steps 2400 --width 128 --depth 2 --decoder-depth 2 --threads $THREADS --quiet"
for kind in loco mani; do
  [ -n "$(last train-lam $kind)" ] || $W train-lam --kind $kind --data "$(last collect-ego $kind)" \
    --minutes "$LAM_MIN" $LAM --runs-root "$ROOT" --name $kind
done
if [ "${BASELINE:-1}" = 1 ]; then BASE=--language-only; else BASE=--no-language-only; fi
$W pretrain-vla --lam-loco "$(last train-lam loco)" --lam-mani "$(last train-lam mani)" \
  --data "$(last collect-ego loco)" "$(last collect-ego mani)" --decoding "$DECODING" $BASE \
  --steps 20000 --minutes "$VLA_MIN" --val-every 250 --checkpoint-every 250 --threads "$THREADS" \
  --runs-root "$ROOT" --name "quality-$DECODING" --json
