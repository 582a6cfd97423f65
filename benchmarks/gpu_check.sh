#!/usr/bin/env bash
# The device check of the MuJoCo Warp backend, for a machine with one NVIDIA GPU (about 10 minutes in all):
#   bash benchmarks/gpu_check.sh [OUT_DIR]
# 1. physics and environment steps/s of MuJoCo Warp at 4096 worlds against the C backend on this machine's CPUs,
#    and the training environment (LmoEnv) on both (benchmarks/warp_throughput.py --lmo-envs 4096);
# 2. x2-lmo trained from scratch on the GPU with the reference recipe (Stage I, then a short Stage II) at 4096
#    environments, within 6 minutes;
# 3. the accuracy protocol with that controller, and with the shipped x2-lmo (trained and exported on the C
#    backend) on both backends, for the agreement at scale.
set -euo pipefail
OUT=${1:-${OUT:-gpu_check_out}}
mkdir -p "$OUT"
PY=${PY:-python}
$PY -c "import mujoco_warp" 2>/dev/null || $PY -m pip install -q -e '.[warp]'
$PY benchmarks/warp_throughput.py --worlds 4096 --threads "$(nproc)" --seconds 20 --lmo-envs 4096 --json \
  | tee "$OUT/throughput.json"
timeout 420 wbvla train-lmo --config examples/train_lmo_reference.yaml --controller lmo --backend warp \
  --num-envs 4096 --iterations 100 --iterations-stage2 20 --device cuda --runs-root "$OUT/runs-train" \
  --name x2-lmo-gpu --json --quiet | tee "$OUT/train.json" || echo '{"train": "did not finish in 420 s"}'
RUN=$(ls -d "$OUT"/runs-train/train-lmo/*-x2-lmo-gpu 2>/dev/null | tail -1)
if [ -n "$RUN" ] && [ -f "$RUN/COMPLETE" ]; then
  timeout 120 wbvla eval-sim --metric accuracy --policy "$RUN" --trials 3 --backend warp \
    --runs-root "$OUT/runs-eval" --json --quiet | tee "$OUT/accuracy-trained.json"
fi
for backend in warp mujoco; do
  timeout 240 wbvla eval-sim --metric accuracy --policy x2-lmo --trials 10 --backend "$backend" \
    --threads "$(nproc)" --runs-root "$OUT/runs-$backend" --json --quiet | tee "$OUT/accuracy-$backend.json"
done
