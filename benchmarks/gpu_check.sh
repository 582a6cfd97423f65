#!/usr/bin/env bash
# The device check of the MuJoCo Warp backend, for a machine with one NVIDIA GPU (about 10 minutes in all):
#   bash benchmarks/gpu_check.sh [OUT_DIR]
# 1. physics and environment steps/s of MuJoCo Warp at 4096 worlds against the C backend on this machine's CPUs
#    (benchmarks/warp_throughput.py);
# 2. the accuracy protocol with the shipped x2-lmo (trained and exported on the C backend) run on the GPU, and
#    the same on the C backend, for the agreement at scale.
# Training x2-lmo on the Warp backend is not yet wired (train-lmo's environment reads numpy state; docs/simulation.md).
set -euo pipefail
OUT=${1:-${OUT:-gpu_check_out}}
mkdir -p "$OUT"
PY=${PY:-python}
$PY -m pip install -q -e '.[warp]' >/dev/null 2>&1 || $PY -m pip install -q -e '.[warp]'
$PY benchmarks/warp_throughput.py --worlds 4096 --threads "$(nproc)" --seconds 20 --json | tee "$OUT/throughput.json"
for backend in warp mujoco; do
  timeout 240 wbvla eval-sim --metric accuracy --policy x2-lmo --trials 10 --backend "$backend" \
    --threads "$(nproc)" --runs-root "$OUT/runs-$backend" --json --quiet | tee "$OUT/accuracy-$backend.json"
done
