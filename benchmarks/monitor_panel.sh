#!/bin/bash
# The monitor evaluation's panel of policies (benchmarks/results/monitor_eval/): the bundles are not
# in git; this script makes them. Two stages, each resumable (rerun it: finished steps are kept):
#
#   STAGE=train  bash benchmarks/monitor_panel.sh   # data + training runs (about 55 min on 2 cores, alone)
#   STAGE=export bash benchmarks/monitor_panel.sh   # the bundles (a few minutes)
#
# Data: the study's recording (town01, training weathers 1, 3, 6, 8; 100 expert episodes, seed 0;
# 12 validation episodes, seed 10 000). Runs, the study's settings (default preset, batch 64, fp32
# so both CPU classes train the same numbers), checkpoints every 300 steps, all kept:
#   sncm-s0  1800 steps, w_a = 0.1     cil-s0  900 steps, w_a = 0     sncm-s1  600 steps, w_a = 0.1
#   and the second held-out part: sncm-s2 1200 steps, w_a = 0.1; cil-s1 900 steps, w_a = 0
#   and the third: sncm-s3 1800 steps, w_a = 0.1; cil-s2 900 steps, w_a = 0 (BEST=DIR: the best policy's
#   bundle, copied in as bundles/best for the hours entry)
#   and the fourth: sncm-s4 1800 steps, w_a = 0.1; cil-s3 900 steps, w_a = 0 (BEST3=CHECKPOINT: the best
#   policy's checkpoint, NoCrash recipe v3's last, exported like the others as bundles/best3)
# (fp32 on a 2-core AVX-512 Xeon without bf16 trains about 1 step/s: 1800 steps take 30 minutes,
# which is why the panel is no bigger; on an AMD EPYC with AVX-512-BF16, fp32, with a suite run beside it,
# sncm-s0's 1800 steps took 31 minutes and the whole train stage, 5 runs, 100 with drives beside it.)
# Bundles (R/bundles/NAME): each run's end, sncm-s0's earlier
# checkpoints (300, 600), sncm-s1's int8 twin, and the command-blind twins (every branch = follow_lane's
# weights) of sncm-s0 and sncm-s1; the second held-out part's sncm-s2 (1200, 600), cil-s1, blind-sncm-s2. Which of them are the development part and which are held out is written in
# evaluation/monitor_panel.py (PANEL), before any held-out figure.
#
# DATA=DIR VAL=DIR: train on these CIL recordings instead of collecting them.
# ONLY="NAME ...": train (or export) only these runs (or bundles), e.g. a new split's entries on a
# machine where the earlier ones are not needed (their traffic is committed).
# QUICK=1: a smoke run of the same stages (the suite's tests/test_benchmarks.py): the tiny model
# preset, a few steps per run, one bundle of each export form; nothing of it is a result.
set -euo pipefail
R=$(realpath -m "${R:-runs/panel}")
PY=${PY:-$(command -v python)}
B=${B:-$(dirname "$PY")}
STAGE=${STAGE:-train}
QUICK=${QUICK:-0}
if [ "$QUICK" = 1 ]; then EPISODES="2 --max-frames 300"; VAL_EPISODES=8; SCALE=300; EXTRA="--config tiny"; else
  EPISODES=100; VAL_EPISODES=12; SCALE=1; EXTRA=""; fi
stage() { echo "=== $(date -u +%FT%TZ) $*"; }
resume() { ls "$1"/checkpoints/step_*.pt >/dev/null 2>&1 && echo --resume || true; }  # $1 = run folder
mkdir -p "$R"
$PY -c "import json; from sncm import machine; print(json.dumps(machine.describe()))" > "$R/machine_$STAGE.json"
# the commit of the code that runs (a frozen install's COMMIT file, else the checkout's HEAD)
$PY -c "from sncm import provenance; print(provenance.source_commit()[0] or 'unknown')" > "$R/commit_$STAGE.txt"

only() { [ -z "${ONLY:-}" ] || [[ " $ONLY " =~ " $1 " ]]; }  # $1 = run or bundle name

train() {  # $1 = name, $2 = seed, $3 = matching weight, $4 = steps
  only "$1" || return 0
  if [ ! -e "$R/runs/$1/done" ]; then
    stage "train $1 (seed $2, w_a $3, $4 steps)"
    $PY $B/sncm-train --data "$R/data/train" --val "$R/data/val" --out "$R/runs/$1" $(resume "$R/runs/$1") --seed $2 \
      --matching-weight $3 --steps $(( $4 / SCALE )) --precision fp32 --threads 2 --workers 1 \
      --val-every $(( 600 / SCALE )) --ckpt-every $(( 300 / SCALE )) --keep-checkpoints 0 --no-progress $EXTRA
    touch "$R/runs/$1/done"
  fi
}

if [ "$STAGE" = train ]; then
  if [ -n "${DATA:-}" ] && [ ! -e "$R/data/done" ]; then  # recordings given (DATA, VAL): no collection
    mkdir -p "$R/data" && ln -sfn "$(realpath "$DATA")" "$R/data/train" && ln -sfn "$(realpath "$VAL")" "$R/data/val"
    touch "$R/data/done"
  fi
  if [ ! -e "$R/data/done" ]; then
    stage "collect"
    rm -rf "$R/data"
    $PY $B/sncm-sim collect --town town01 --weathers 1,3,6,8 --episodes $EPISODES --seed 0 --workers 2 --out "$R/data/train" --quiet
    $PY $B/sncm-sim collect --town town01 --weathers 1,3,6,8 --episodes $VAL_EPISODES --seed 10000 --workers 2 --out "$R/data/val" --quiet
    touch "$R/data/done"
  fi
  train sncm-s0 0 0.1 1800
  train cil-s0 0 0 900
  train sncm-s1 1 0.1 600
  # the second held-out part (2026-12-20, written before any of its figures): a new seed of each arm
  if [ "$QUICK" != 1 ]; then train sncm-s2 2 0.1 1200; train cil-s1 1 0 900; fi
  # the third held-out part (2026-12-20, written before any of its figures; evaluation/monitor_panel.py)
  if [ "$QUICK" != 1 ]; then train sncm-s3 3 0.1 1800; train cil-s2 2 0 900; fi
  # the fourth held-out part (2026-12-21, written before any of its figures; evaluation/monitor_panel.py)
  if [ "$QUICK" != 1 ]; then train sncm-s4 4 0.1 1800; train cil-s3 3 0 900; fi
  stage "train done"
fi

bundle() {  # $1 = name, $2 = checkpoint, extra sncm-export flags after
  local name=$1 ck=$2; shift 2
  only "$name" || return 0
  # QUICK: one bundle of each export form (plain, --int8, --command-blind): exports take ~30 s each
  if [ "$QUICK" = 1 ] && [[ ! " sncm-s0 sncm-s1-int8 blind-sncm-s1 " =~ " $name " ]]; then return 0; fi
  if [ ! -e "$R/bundles/$name/manifest.json" ]; then
    stage "export $name"
    $PY $B/sncm-export "$ck" --out "$R/bundles/$name" --val "$R/data/val" --reference "$R/data/train" --force "$@"
  fi
}

if [ "$STAGE" = export ]; then
  ck() { echo "$R/runs/$1/checkpoints/step_$(printf %07d $(( $2 / SCALE ))).pt"; }
  bundle sncm-s0 "$(ck sncm-s0 1800)"
  bundle sncm-s0-300 "$(ck sncm-s0 300)"
  bundle sncm-s0-600 "$(ck sncm-s0 600)"
  bundle cil-s0 "$(ck cil-s0 900)"
  bundle blind-sncm-s0 "$(ck sncm-s0 1800)" --command-blind
  bundle sncm-s1 "$(ck sncm-s1 600)"
  bundle sncm-s1-int8 "$(ck sncm-s1 600)" --int8
  bundle blind-sncm-s1 "$(ck sncm-s1 600)" --command-blind
  bundle sncm-s2 "$(ck sncm-s2 1200)"
  bundle sncm-s2-600 "$(ck sncm-s2 600)"
  bundle cil-s1 "$(ck cil-s1 900)"
  bundle blind-sncm-s2 "$(ck sncm-s2 1200)" --command-blind
  if [ "$QUICK" != 1 ]; then
    bundle sncm-s3 "$(ck sncm-s3 1800)"
    bundle sncm-s3-600 "$(ck sncm-s3 600)"
    bundle cil-s2 "$(ck cil-s2 900)"
    bundle blind-sncm-s3 "$(ck sncm-s3 1800)" --command-blind
    # the project's best policy (the hours entry): the NoCrash recipe's committed bundle, as it is
    if [ -n "${BEST:-}" ] && [ ! -e "$R/bundles/best/manifest.json" ]; then
      mkdir -p "$R/bundles" && cp -r "$(realpath "$BEST")" "$R/bundles/best"
    fi
    bundle sncm-s4 "$(ck sncm-s4 1800)"
    bundle sncm-s4-600 "$(ck sncm-s4 600)"
    bundle cil-s3 "$(ck cil-s3 900)"
    bundle blind-sncm-s4 "$(ck sncm-s4 1800)" --command-blind
    # the best policy now, with the panel's reference (the fourth split's best3 and best3-hours)
    if [ -n "${BEST3:-}" ]; then bundle best3 "$(realpath "$BEST3")"; fi
  fi
  stage "export done"
fi
