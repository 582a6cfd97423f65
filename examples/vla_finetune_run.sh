#!/usr/bin/env bash
# The finetune measurement on these CPUs (docs/vla.md): teleop demonstrations of the four tasks, the
# LAM-pretrained VLA finetuned with LoRA beside the same architecture from scratch (--vla none), each at the
# same --minutes budget, then both evaluated closed loop in the task suite (paper Table 2 protocol).
#   bash examples/vla_finetune_run.sh RUNS_ROOT PRETRAIN_VLA_RUN [MINUTES] [EPISODES] [SEEDS]
# Legs already in RUNS_ROOT are reused (demos; finetune runs by name). --steps is sized to the budget
# (STEPS_PER_MIN_LAM / STEPS_PER_MIN_NONE, measured on one thread of this project's CPUs) so that the cosine
# schedule decays within it; STEPS=N trains N steps instead, whatever the time. FT_ARGS go to both rows'
# finetune, NONE_ARGS to the scratch row's alone. docs/vla.md's 25-episode table of December 23:
#   STEPS=3000 FT_ARGS="--time-state --chunk 10 --lr 1e-3" NONE_ARGS="--stem conv" \
#     bash examples/vla_finetune_run.sh RUNS <pretrain-vla run, --stem conv> 0 25 "0 1"
set -euo pipefail
ROOT=$1
VLA=$2
MIN=${3:-20}
EPISODES=${4:-25}
SEEDS=${5:-0}
THREADS=${THREADS:-1}
DEMOS=${DEMOS:-50}
ROWS=${ROWS:-lam none}
RATE_LAM=${STEPS_PER_MIN_LAM:-70}
RATE_NONE=${STEPS_PER_MIN_NONE:-50}
STEPS=${STEPS:-}
FT_ARGS=${FT_ARGS:-}
NONE_ARGS=${NONE_ARGS:-}
W=${WBVLA:-wbvla}
last() { ls -d "$ROOT/$1"/*-"$2" 2>/dev/null | tail -n 1; }
TASKS="bag-packing box-loading cart-pushing pick-place"
for t in $TASKS; do
  [ -n "$(last collect-ego demo-$t)" ] || $W collect-ego --synthetic teleop --task "$t" --episodes "$DEMOS" \
    --workers 1 --seed 100 --runs-root "$ROOT" --name "demo-$t" --quiet
done
STORES=$(for t in $TASKS; do echo "$(last collect-ego demo-$t)"; done)
for seed in $SEEDS; do
  for row in $ROWS; do
    name="$row-s$seed"
    if [ -z "$(last finetune "$name")" ]; then
      src=$VLA; rate=$RATE_LAM; extra=$FT_ARGS
      [ "$row" = none ] && src=none && rate=$RATE_NONE && extra="$FT_ARGS $NONE_ARGS"
      budget="--steps $((MIN * rate)) --minutes $MIN"
      [ -n "$STEPS" ] && budget="--steps $STEPS"
      # shellcheck disable=SC2086  # the option strings split into words on purpose
      $W finetune --vla "$src" --data $STORES $budget $extra --threads "$THREADS" \
        --seed "$seed" --val-every 250 --checkpoint-every 250 --runs-root "$ROOT" --name "$name" --json
    fi
  done
done
for seed in $SEEDS; do
  for row in $ROWS; do
    $W eval-sim --metric tasks --task all --policy "$(last finetune "$row-s$seed")" --executor kinematic \
      --episodes "$EPISODES" --runs-root "$ROOT" --name "tasks-$row-s$seed" --threads "$THREADS" --json
  done
done
