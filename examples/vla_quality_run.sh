#!/usr/bin/env bash
# The pretrain-vla quality run on these CPUs (docs/vla.md): synthetic loco and mani stores, a LAM on each,
# then the VLA on both with its baselines. Every leg is stopped by --minutes; the budget is in the log.
#   bash examples/vla_quality_run.sh [RUNS_ROOT] [VLA_MINUTES]
set -euo pipefail
ROOT=${1:-runs/vla-quality}
VLA_MIN=${2:-30}
W=${WBVLA:-wbvla}
last() { ls -d "$ROOT/$1"/*-"$2" | tail -n 1; }
$W collect-ego --synthetic loco --clips 240 --seed 1 --runs-root "$ROOT" --name loco --quiet
$W collect-ego --synthetic mani --clips 120 --seed 2 --runs-root "$ROOT" --name mani --quiet
LAM="--steps 2400 --width 128 --depth 2 --decoder-depth 2 --threads 2 --quiet"
$W train-lam --kind loco --data "$(last collect-ego loco)" --minutes 8 $LAM --runs-root "$ROOT" --name loco
$W train-lam --kind mani --data "$(last collect-ego mani)" --minutes 8 $LAM --runs-root "$ROOT" --name mani
$W pretrain-vla --lam-loco "$(last train-lam loco)" --lam-mani "$(last train-lam mani)" \
  --data "$(last collect-ego loco)" "$(last collect-ego mani)" \
  --steps 20000 --minutes "$VLA_MIN" --val-every 250 --checkpoint-every 250 --threads 2 \
  --runs-root "$ROOT" --name quality --json
