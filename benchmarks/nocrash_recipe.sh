#!/bin/bash
# The NoCrash recipe (issue 22): the default recipe with two DAgger rounds, as benchmarks/dagger_recipe.sh,
# but with traffic in the demonstrations and the rounds, and a take-over when the time to collision
# with the car or pedestrian ahead falls below TTC seconds, so "about to hit something" states are
# labelled with the expert's braking instead of ending the episode. Its settings were fixed before
# anything of it was measured (2026-12-20) and are not tuned on NoCrash's test routes:
#
#   - demonstrations: 100 expert episodes at CoRL2017's town01 traffic (20 cars, 50 pedestrians; seeds
#     0-99) + 100 at dense traffic (60 / 150; seeds 50000-50099), training weathers; validation: 16
#     episodes at 20 / 50 (seed 10000);
#   - the default preset (SNCM w_a = 0.1, CIL's speed head and augmentations), fp32 (the same on
#     every CPU class), 1800 steps on the demonstrations;
#   - DAgger round 1: the policy drives 100 episodes (seeds 20000+) at 40 cars / 100 pedestrians,
#     take-overs as the DAgger recipe (1 m off the route, sidewalk, 2 s stall) plus TTC = 1.5 s;
#     training resumed over everything to step 6667;
#   - round 2: 100 more (seeds 30000+), the same traffic and take-overs; training to step 11 438;
#   - the final checkpoint exported (not best.pt: validation is on expert frames only).
#
# Version 2 (2026-12-20), after version 1's figure on the validation routes (its bundle:
# benchmarks/results/nocrash/policy/; regular 26 of 56 episodes, dense 5 of 55 before it was stopped,
# the expert 100 % on the same episodes; no test-route figure of it was taken). Its collisions were
# traced on validation episodes (ego speed, the policy's and the expert's brake, step by step): at
# junctions it must yield at and in turns, the policy braked 0.2-0.3 where the expert braked 0.8-1.0,
# so it arrived at 4-8 m/s. Two changes, both arms of the study alike:
#   - the action MSE weights brake as throttle: 0.5 / 0.25 / 0.25 (CIL's 0.5 / 0.45 / 0.05 gives the
#     brake a tenth of the throttle's gradient) -- ACTION_WEIGHTS=S,T,B;
#   - a third take-over in the DAgger rounds: the expert drives when it brakes at least 0.5 harder
#     than the policy would (sncm-sim collect --takeover-brake; SafeDAgger's disagreement rule on the
#     brake) -- BRAKE_GAP.
# VERSION=1 runs version 1's settings (CIL's weights, no brake take-over).
#
# Version 3 (2026-12-20), after version 2's figure on the validation routes (regular 74 %, dense 9 %;
# benchmarks/results/nocrash/policy_v2/validation/). Its dense collisions were traced the same way
# (trace_collisions.py --task dense, 10 weather-1 episodes): 6 of 10 ran into a car standing or
# crawling ahead at 7-8 m/s, the expert's label going from no brake to 0.97 within the last ~1 s (the
# benchmarks' expert plans 4 m/s^2 and starts ~10 m behind a stopped car); 3 were side hits in a
# junction the world had not granted, where the expert brakes for a car the camera may not show yet.
# One change, both arms alike: the demonstrator and the DAgger labeller is the *cautious* expert
# (sncm-sim collect --expert cautious: 2 m/s^2 planned for what is ahead, so braking starts ~17 m
# behind a stopped car and grows as it nears; every junction taken at <= 4.5 m/s) -- EXPERT. The
# benchmarks' expert, and its frozen NoCrash ceiling, are unchanged. Version 2's weights and
# take-overs stay. The recordings differ, so DEMOS_DIR must come from a run with the same expert.
# Step boundaries are today's DAgger recipe's, so the study at convergence trains the same runs on
# either CPU class. Then NoCrash on the *validation* routes (regular and dense, all four training
# weathers, one repetition): the figure a recipe is chosen on. The test protocol is a separate command
# (README), run once the recipe is fixed.
#
#   R=runs/nocrash_recipe bash benchmarks/nocrash_recipe.sh      # resumable: finished stages are kept
#
# SEED (default 0: the trainer's seed of weights, data order, augmentation, dropout) and WA (the SNCM
# matching weight w_a, default 0.1; 0 = plain CIL) let the study at convergence run both arms through
# the same recipe; each arm's DAgger rounds are driven by its own policy on the same episode seeds.
# CURVE=S1,S2,... (default 1800,3600,7200): training checkpoints kept at these steps besides the last
# three (sncm-train --keep-steps), for the study's learning curve; keeping them changes no step.
# DEMOS_DIR=DIR: the expert recordings (expert/corl, expert/dense, val) of an earlier run, hard-linked instead
# of collected again (they depend on the seeds above only).
#
# COMMIT=<sha>: the commit of the code that runs, for commit.txt (a frozen install: the checkout's HEAD may differ).
# UNTIL=s1: stop after the first training stage (the study's extra seeds at the learning curve's first
# point); NOVAL=1: skip the closing NoCrash validation run (the study evaluates on its own).
#
# QUICK=1: a smoke run of the same stages on the tiny preset (tests/test_benchmarks.py); not a result.
set -euo pipefail
R=$(realpath -m "${R:-runs/nocrash_recipe}")
PY=${PY:-$(command -v python)}
B=${B:-$(dirname "$PY")}
TTC=${TTC:-1.5}
VERSION=${VERSION:-3}
if [ "$VERSION" = 1 ]; then
  ACTION_WEIGHTS=${ACTION_WEIGHTS:-0.5,0.45,0.05}; BRAKE=""
else
  ACTION_WEIGHTS=${ACTION_WEIGHTS:-0.5,0.25,0.25}; BRAKE="--takeover-brake ${BRAKE_GAP:-0.5}"
fi
if [ "$VERSION" -ge 3 ]; then EXPERT=${EXPERT:-cautious}; else EXPERT=${EXPERT:-default}; fi
SEED=${SEED:-0}
WA=${WA:-0.1}
QUICK=${QUICK:-0}
stage() { echo "=== $(date -u +%FT%TZ) $*"; }
if [ "$QUICK" = 1 ]; then
  DEMOS="2 --max-frames 150"; VALEP="8 --max-frames 300"; ROUND="1 --max-frames 150"; S1=2; S2=3; S3=4
  EXTRA="--config tiny --val-every 1000 --ckpt-every 1"; VALNC="--routes-per-town 1 --tasks regular --weathers 1"
  CURVE=${CURVE:-2,3}
else
  DEMOS=100; VALEP=16; ROUND=100; S1=1800; S2=6667; S3=11438
  EXTRA="--val-every 1000 --ckpt-every 500"; VALNC="--tasks regular,dense"
  CURVE=${CURVE:-1800,3600,7200}  # checkpoints kept for the study's learning curve (train/checkpoints/)
fi
mkdir -p "$R/data" "$R/train/checkpoints"
$PY -c "import json; from sncm import machine; print(json.dumps(machine.describe()))" > "$R/machine.json"
# the code that runs: COMMIT when given (a frozen install outside the checkout has no git), else the checkout's HEAD
if [ -n "${COMMIT:-}" ]; then echo "$COMMIT" > "$R/commit.txt"; else git rev-parse HEAD > "$R/commit.txt" 2>/dev/null || true; fi
echo "version=$VERSION expert=$EXPERT action_weights=$ACTION_WEIGHTS take-overs: ttc=$TTC ${BRAKE:-no brake rule} seed=$SEED w_a=$WA" > "$R/settings.txt"
collect() {  # $1 = folder under data/, the rest: sncm-sim collect arguments
  local d=$R/data/$1; shift
  if [ ! -e "$d/done" ]; then
    stage "collect $(basename "$d")"
    rm -rf "$d" && $PY $B/sncm-sim collect --town town01 --weathers 1,3,6,8 --workers 2 --out "$d" --quiet --expert $EXPERT "$@"
    touch "$d/done"
  fi
}
if [ -n "${DEMOS_DIR:-}" ] && [ ! -e "$R/data/expert/corl/done" ]; then  # an earlier run's recordings
  theirs=$(grep -o 'expert=[a-z]*' "$DEMOS_DIR/settings.txt" 2>/dev/null || echo expert=default)
  if [ "$theirs" != "expert=$EXPERT" ]; then
    echo "DEMOS_DIR=$DEMOS_DIR was recorded with $theirs; this run's demonstrator is expert=$EXPERT" >&2; exit 2
  fi
  mkdir -p "$R/data/expert"
  # hard links (the trainer's recursive search does not enter linked folders); a copy across filesystems
  for d in corl dense; do rm -rf "$R/data/expert/$d"; cp -rl "$DEMOS_DIR/data/expert/$d" "$R/data/expert/$d" 2>/dev/null || cp -r "$DEMOS_DIR/data/expert/$d" "$R/data/expert/$d"; done
  rm -rf "$R/val"; cp -rl "$DEMOS_DIR/val" "$R/val" 2>/dev/null || cp -r "$DEMOS_DIR/val" "$R/val"
fi
collect expert/corl --episodes $DEMOS --seed 0 --vehicles 20 --pedestrians 50
collect expert/dense --episodes $DEMOS --seed 50000 --vehicles 60 --pedestrians 150
collect ../val --episodes $VALEP --seed 10000 --vehicles 20 --pedestrians 50
latest() { ls "$R"/train/checkpoints/step_*.pt 2>/dev/null | sort | tail -1; }
train_to() {  # $1 = total steps
  local resume="" at=0; [ -n "$(latest)" ] && resume=--resume && at=$((10#$(basename "$(latest)" .pt | sed 's/step_//')))
  [ "$at" -ge "$1" ] && return 0  # a resumed run that is already past this stage
  stage "train to step $1"
  $PY $B/sncm-train --data "$R/data" --val "$R/val" --out "$R/train" $resume --steps $1 --max-minutes 0 \
    --seed $SEED --matching-weight $WA --action-weights $ACTION_WEIGHTS --keep-steps $CURVE --precision fp32 --workers 1 --threads 2 --no-progress $EXTRA
}
round() {  # $1 = round, $2 = seed, $3 = steps after it
  if [ ! -e "$R/data/r$1/done" ]; then
    local ck; ck=$(latest)
    stage "round $1: export $ck"
    rm -rf "$R/bundle_r$1" && $PY $B/sncm-export "$ck" --out "$R/bundle_r$1" --val "$R/val"
    collect r$1 --policy "$R/bundle_r$1" --episodes $ROUND --seed $2 --vehicles 40 --pedestrians 100 --takeover-ttc $TTC $BRAKE
  fi
  train_to $3
}
train_to $S1
if [ "${UNTIL:-}" = s1 ]; then stage "done (UNTIL=s1)"; exit 0; fi
round 1 20000 $S2
round 2 30000 $S3
if [ ! -e "$R/bundle/manifest.json" ]; then
  stage "final export $(latest)"
  rm -rf "$R/bundle" && $PY $B/sncm-export "$(latest)" --out "$R/bundle" --val "$R/val"
fi
if [ "${NOVAL:-0}" = 1 ]; then stage "done (NOVAL=1: no validation run)"; exit 0; fi
stage "NoCrash, validation routes"
$PY $B/sncm-bench nocrash --bundle "$R/bundle" --routes validation --repetitions 1 --conditions training \
  $VALNC --out "$R/nocrash_val" --workers 2 --no-progress
stage done
