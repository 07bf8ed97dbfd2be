#!/bin/bash
# The recipe run of benchmarks/results/recipe/ (DAgger): start from a checkpoint of the default recipe
# trained on expert data (START, here the study's sncm seed-0 run: 1800 steps, 13.8 min), then two
# DAgger rounds of 100 policy-driven episodes each, training resumed over everything up to 37 and
# 60 minutes in all; export the final checkpoint; junction test; CoRL2017 at 10 episodes per cell.
#
#   START=runs/study/runs/sncm-s0/train/checkpoints/step_0001800.pt EXPERT=runs/recipe/data/train \
#   VAL=runs/recipe/data/val R=runs/dagger bash benchmarks/dagger_recipe.sh
#
# It was run from a frozen, non-editable install of the commit (PYTHONPATH=that folder, B=its bin/),
# so edits made while it ran could not change it. Resumable: rerun it and finished rounds are kept.
#
# QUICK=1: a smoke run of the same stages (tests/test_benchmarks.py) from a checkpoint of the tiny
# preset (START; sncm-train --config tiny): 1 episode
# a round, a few steps, the junction test in one town and weather, CoRL straight only; not a result.
set -euo pipefail
R=$(realpath -m "${R:-runs/dagger}")
EXPERT=$(realpath "${EXPERT:-runs/recipe/data/train}")
VAL=$(realpath "${VAL:-runs/recipe/data/val}")
START=$(realpath "${START:-runs/study/runs/sncm-s0/train/checkpoints/step_0001800.pt}")
PY=${PY:-$(command -v python)}
B=${B:-$(dirname "$PY")}
stage() { echo "=== $(date -u +%FT%TZ) $*"; }
QUICK=${QUICK:-0}
if [ "$QUICK" = 1 ]; then
  EPISODES="1 --max-frames 200"; JUNCTIONS="--conditions new_town --weathers 1 --max-probes 4"
  CORL="--episodes 1 --tasks straight --conditions new_weather"  # 2 episodes
else
  EPISODES=100; JUNCTIONS=""; CORL="--episodes 10"
fi
mkdir -p $R/data/expert $R/train/checkpoints
# the machine the figures come from (sncm.machine: CPU, class, the flags that matter)
$PY -c "import json; from sncm import machine; print(json.dumps(machine.describe()))" | tee $R/machine.json
if ! ls $R/train/checkpoints/step_*.pt >/dev/null 2>&1; then
  cp "$START" $R/train/checkpoints/
fi
for f in $EXPERT/*.h5; do ln -sf $f $R/data/expert/; done
latest() { ls $R/train/checkpoints/step_*.pt | sort | tail -1; }
train_to() {  # $1 = total minutes (QUICK: 2 more steps)
  local budget="--steps 100000 --max-minutes $1" every="--val-every 1000 --ckpt-every 500"
  if [ "$QUICK" = 1 ]; then
    local at; at=$(basename "$(latest)" .pt); at=$((10#${at#step_}))
    budget="--steps $((at + 2)) --max-minutes 0 --config tiny"; every="--val-every 1000 --ckpt-every 1"
  fi
  $PY $B/sncm-train --data $R/data --val $VAL --out $R/train --resume $budget --workers 1 --threads 2 $every --no-progress
}
round() {  # $1 = round, $2 = seed, $3 = total minutes after it
  local ck; ck=$(latest)
  if [ ! -e $R/data/r$1/done ]; then
    stage "round $1: export $ck"
    rm -rf $R/bundle_r$1 && $PY $B/sncm-export $ck --out $R/bundle_r$1 --val $VAL
    stage "round $1: collect"
    rm -rf $R/data/r$1 && $PY $B/sncm-sim collect --policy $R/bundle_r$1 --episodes $EPISODES --seed $2 --workers 2 --out $R/data/r$1 --quiet
    touch $R/data/r$1/done
  fi
  stage "round $1: train to $3 min"
  train_to $3
}
round 1 20000 37
round 2 30000 60
ck=$(latest)
stage "final export $ck"
rm -rf $R/bundle && $PY $B/sncm-export $ck --out $R/bundle --val $VAL
stage "junction test"
$PY $B/sncm-bench junctions --bundle $R/bundle --out $R/junctions --workers 2 $JUNCTIONS --no-progress
stage "CoRL2017 ($CORL)"
$PY $B/sncm-bench --bundle $R/bundle $CORL --out $R/corl10 --workers 2 --no-progress
stage done
