#!/bin/bash
# The study at convergence (issue 25): CIL (w_a = 0) and SNCM (w_a = 0.1) through the same recipe --
# benchmarks/nocrash_recipe.sh, version 3: expert demonstrations with traffic, two DAgger rounds each
# driven by the arm's own policy, step boundaries 1800 / 6667 / 11 438, fp32 -- 3 seeds per arm, and
# evaluated alike through /act (onnxruntime fp32 whatever the CPU, so jobs resumed on another CPU class
# serve the same numerics). Resumable: every stage is kept once finished; run the same command again.
#
#   DEMOS_DIR=runs/nocrash_recipe_v3 ADOPT=runs/nocrash_recipe_v3 OUT=runs/study_converged \
#     bash benchmarks/study_converged.sh
#
# Fixed before any result, in $OUT/study.json (StudySettings, so `sncm study report $OUT` reads it) and
# $OUT/protocol.json (what StudySettings has no field for), both refused if a rerun would change them:
#   - data: the recipe's expert recordings of DEMOS_DIR (a finished recipe run with the same
#     demonstrator, hard-linked), shared by every job; each job's DAgger rounds are its own;
#   - ADOPT (optional): a finished recipe run of seed 0, w_a 0.1, this version, taken as sncm-s0
#     instead of training it again (its settings.txt is checked);
#   - primary endpoint: NoCrash *regular* success on the test routes, training conditions (town01,
#     weathers 1, 3, 6, 8; one repetition per seed: the seeds are the repetitions), paired SNCM - CIL;
#     everything else is secondary;
#   - learning curve: the junction test at weathers 1 and 4 (272 probes) at steps 1800, 3600, 7200
#     (checkpoints the recipe keeps) and at the end; seeds 3 and 4 of each arm trained to 1800 only
#     (UNTIL=s1) for the spread at that point (folder curve_runs/, outside the end-point report);
#   - end point (the final checkpoint, 11 438 steps): the full junction test (816 probes), CoRL2017 at
#     5 episodes per task and weather, NoCrash regular and dense (test routes, training conditions).
# Layout: runs/<arm>-s<seed>/{recipe/ (the recipe's run), curve/<step>/{bundle,junctions}/, junctions/,
# bench/, nocrash/, done.json}, which `sncm study report` reads for the end point's Table 2 / 3.
#
# ONLY="cil-s1 sncm-s2": just these jobs (curve-only jobs are named e.g. cil-s3). COMMIT: the commit the
# study is fixed at (default: the code's own, sncm.provenance.source_commit: the checkout's HEAD, or a
# frozen install's COMMIT file); a later run from other code is refused unless
# ALLOW_OTHER_COMMIT=1. QUICK=1: the same stages at smoke size (tests/benchmarks); not a result.
set -euo pipefail
OUT=$(realpath -m "${OUT:-runs/study_converged}")
DEMOS_AS_GIVEN=${DEMOS_DIR:?a finished recipe run whose expert recordings the jobs share}
DEMOS_DIR=$(realpath -m "$DEMOS_AS_GIVEN")
ADOPT=${ADOPT:-}
PY=${PY:-$(command -v python)}
B=${B:-$(dirname "$PY")}
HERE=$(cd "$(dirname "$0")" && pwd)
ARMS=${ARMS:-cil sncm}
SEEDS=${SEEDS:-0 1 2}
CURVE_SEEDS=${CURVE_SEEDS:-3 4}
QUICK=${QUICK:-0}
if [ -z "${COMMIT:-}" ]; then  # the code that runs: its checkout's HEAD, or a frozen install's COMMIT file
  read -r COMMIT DIRTY < <($PY -c "from sncm import provenance; c, d = provenance.source_commit(); print(c or 'unknown', 'true' if d else 'false')")
fi
DIRTY=${DIRTY:-false}
export SNCM_BACKEND=onnxruntime SNCM_INT8=false
stage() { echo "=== $(date -u +%FT%TZ) $*"; }
if [ "$QUICK" = 1 ]; then
  CURVE=${CURVE:-2,3}; CURVE_W="--max-probes 2 --conditions training --weathers 1"
  JUNC="--max-probes 2 --conditions training --weathers 1"; CORL="--episodes 1 --tasks straight --conditions training"
  NC="--routes-per-town 1 --tasks regular --weathers 1"; PRESET=tiny
else
  CURVE=${CURVE:-1800,3600,7200}; CURVE_W="--weathers 1,4"; JUNC=""; CORL="--episodes 5"
  NC="--tasks regular,dense"; PRESET=default
fi
for f in corl dense; do
  [ -e "$DEMOS_DIR/data/expert/$f/done" ] || { echo "DEMOS_DIR=$DEMOS_DIR has no finished data/expert/$f" >&2; exit 2; }
done
mkdir -p "$OUT/runs" "$OUT/curve_runs"

# -- the settings, fixed at the first run ------------------------------------------------------------
write_settings() {  # $1 = folder: study.json and protocol.json as this run would write them
  $PY - "$1" "$DEMOS_AS_GIVEN" "$COMMIT" "$PRESET" "$CURVE" "$CURVE_SEEDS" "$ARMS" "$SEEDS" "${ADOPT:+adopt}" "$DIRTY" <<'EOF'
import json, sys
from pathlib import Path
from sncm.workflows.study import StudySettings
out, demos, commit, preset, curve, curve_seeds, arms, seeds, adopt, dirty = sys.argv[1:11]
st = StudySettings(
    arms=tuple(arms.split()), seeds=len(seeds.split()), steps=11438, train_minutes=0.0,
    data=f"{demos}/data/expert", val=f"{demos}/val", episodes=200, val_episodes=16,
    junction_weathers=None, bench_episodes=5, preset=preset,
)
pin = {"commit": commit, "dirty": dirty == "true"}  # dirty: uncommitted changes to tracked files at the start
Path(out, "study.json").write_text(json.dumps({**st.to_dict(), **pin}, indent=1) + "\n")
protocol = {
    "recipe": "benchmarks/nocrash_recipe.sh version 3 (expert=cautious), steps 1800 / 6667 / 11438, fp32",
    "matching_weight": {"cil": 0.0, "sncm": 0.1},
    "seeds": [int(s) for s in seeds.split()],
    "curve_steps": [int(s) for s in curve.split(",")] + [11438],
    "curve_junction_weathers": [1, 4],
    "curve_only_seeds": [int(s) for s in curve_seeds.split()],
    "primary_endpoint": "NoCrash regular success, test routes, training conditions (town01, weathers 1 3 6 8), "
    "one repetition per seed; the paired SNCM - CIL difference over seeds and episodes",
    "secondary": ["NoCrash dense, same conditions", "junction test (816 probes) and its learning curve",
                  "CoRL2017 at 5 episodes per task and weather", "validation action MSE"],
    "serving": "onnxruntime fp32, 1 intra-op thread (SNCM_BACKEND=onnxruntime SNCM_INT8=false)",
    "adopted_sncm_s0": bool(adopt),
}
Path(out, "protocol.json").write_text(json.dumps(protocol, indent=1) + "\n")
EOF
}
if [ ! -e "$OUT/study.json" ]; then
  write_settings "$OUT"
  stage "study fixed at commit ${COMMIT:0:12}: $OUT/study.json, $OUT/protocol.json"
else
  tmp=$(mktemp -d); write_settings "$tmp"
  # the same settings (dirty aside; the commit aside too with ALLOW_OTHER_COMMIT=1), or refuse
  if ! $PY - "$OUT" "$tmp" "${ALLOW_OTHER_COMMIT:-0}" <<'EOF'
import json, sys
from pathlib import Path
fixed, now, allow = Path(sys.argv[1]), Path(sys.argv[2]), sys.argv[3] == "1"
drop = {"dirty", "commit"} if allow else {"dirty"}
for name in ("study.json", "protocol.json"):
    a, b = (json.loads((d / name).read_text()) for d in (fixed, now))
    differ = sorted(k for k in a.keys() | b.keys() if k not in drop and a.get(k) != b.get(k))
    if differ:
        sys.exit(f"{fixed / name} was fixed with other settings ({', '.join(differ)} differ; fixed at commit "
                 f"{json.loads((fixed / 'study.json').read_text()).get('commit')}): a study's settings do not "
                 "change (use another OUT; ALLOW_OTHER_COMMIT=1 runs it from other code)")
EOF
  then rm -rf "$tmp"; exit 2; fi
  rm -rf "$tmp"
fi

# -- one job -----------------------------------------------------------------------------------------
wanted() { [ -z "${ONLY:-}" ] || [[ " $ONLY " == *" $1 "* ]]; }
step_ck() { printf '%s/train/checkpoints/step_%07d.pt' "$1" "$2"; }
junctions() {  # $1 = bundle, $2 = out, rest: options
  local b=$1 o=$2; shift 2
  $PY $B/sncm-bench junctions --bundle "$b" --out "$o" --workers 2 --no-progress "$@" | tail -1
}
same_export() {  # $1 = checkpoint, $2 = recipe run: a round's bundle exported from that checkpoint, if any
  $PY - "$1" "$2" <<'EOF'
import json, sys
from pathlib import Path
from sncm.manifest import sha256_file
want = sha256_file(Path(sys.argv[1]))
for m in sorted(Path(sys.argv[2]).glob("bundle_r*/manifest.json")):
    try:
        same = json.loads(m.read_text()).get("source_checkpoint_sha256") == want
    except (OSError, ValueError):  # an unreadable round manifest: export afresh instead of copying it
        continue
    if same:
        print(m.parent)
        break
EOF
}
curve_point() {  # $1 = job folder, $2 = recipe run, $3 = step
  local c=$1/curve/$3 ck; ck=$(step_ck "$2" "$3")
  [ -e "$c/junctions/done" ] && return 0
  [ -e "$ck" ] || { echo "$ck: missing (the recipe keeps CURVE=$CURVE)" >&2; exit 2; }
  stage "$(basename "$1") step $3: export, junction test ($CURVE_W)"
  if [ ! -e "$c/bundle/manifest.json" ]; then
    mkdir -p "$c" && rm -rf "$c/bundle"
    local same; same=$(same_export "$ck" "$2")
    if [ -n "$same" ]; then  # a DAgger round exported this very checkpoint, with the same command
      cp -r "$same" "$c/bundle" && echo "copied $same: the recipe's export of $ck (the same sha256)" > "$c/export.log"
    else
      $PY $B/sncm-export "$ck" --out "$c/bundle" --val "$2/val" > "$c/export.log" 2>&1
    fi
  fi
  junctions "$c/bundle" "$c/junctions" $CURVE_W
  touch "$c/junctions/done"
}
recipe() {  # $1 = recipe run folder, $2 = arm, $3 = seed, rest: env for the recipe
  local r=$1 arm=$2 seed=$3; shift 3
  local wa=0.1; [ "$arm" = cil ] && wa=0
  stage "$(basename "$(dirname "$r")") recipe (seed $seed, w_a $wa $*)"
  env "$@" SEED="$seed" WA="$wa" DEMOS_DIR="$DEMOS_DIR" R="$r" QUICK="$QUICK" CURVE="$CURVE" PY="$PY" B="$B" COMMIT="$COMMIT" \
    bash "$HERE/nocrash_recipe.sh" > "$r.log" 2>&1 || { echo "recipe failed: see $r.log" >&2; tail -5 "$r.log" >&2; exit 1; }
}
finish() {  # $1 = job folder, $2 = recipe run, $3 = arm, $4 = seed, $5 = end|curve
  $PY - "$@" "$COMMIT" <<'EOF'
import json, sys
from pathlib import Path
from sncm import machine
from sncm.training.checkpoint import list_checkpoints, load_checkpoint
job, run, arm, seed, kind, commit = sys.argv[1:7]
_, last = list_checkpoints(Path(run) / "train")[-1]
ck = load_checkpoint(last)
done = {
    "arm": arm, "seed": int(seed), "kind": kind, "best_step": ck.step, "final_checkpoint": last.name,
    "train_seconds": ck.extra.get("train_seconds"), "precision": ck.extra.get("precision"),
    "val_action": ck.val_metrics.get("action"), "machine": machine.describe(), "settings_commit": commit,
    "recipe_settings": (Path(run) / "settings.txt").read_text().strip(),
}
Path(job, "done.json").write_text(json.dumps(done, indent=1) + "\n")
EOF
}
job() {  # $1 = arm, $2 = seed
  local arm=$1 seed=$2 j=$OUT/runs/$1-s$2 r
  wanted "$arm-s$seed" || return 0
  [ -e "$j/done.json" ] && return 0
  mkdir -p "$j"; r=$j/recipe
  if [ "$arm" = sncm ] && [ "$seed" = 0 ] && [ -n "$ADOPT" ]; then
    grep -q "version=3 expert=cautious .*seed=0 w_a=0.1" "$ADOPT/settings.txt" \
      || { echo "ADOPT=$ADOPT: its settings.txt is not version 3, seed 0, w_a 0.1" >&2; exit 2; }
    [ -e "$ADOPT/bundle/manifest.json" ] || { echo "ADOPT=$ADOPT: not finished (no bundle)" >&2; exit 2; }
    [ -e "$r" ] || ln -s "$(realpath "$ADOPT")" "$r"
  elif [ ! -e "$r/bundle/manifest.json" ]; then
    recipe "$r" "$arm" "$seed" NOVAL=1
  fi
  for s in ${CURVE//,/ }; do curve_point "$j" "$r" "$s"; done
  if [ ! -e "$j/junctions/done" ]; then
    stage "$arm-s$seed end point: junction test"
    junctions "$r/bundle" "$j/junctions" $JUNC
    touch "$j/junctions/done"
  fi
  if [ ! -e "$j/bench/done" ]; then
    stage "$arm-s$seed end point: CoRL2017 ($CORL)"
    $PY $B/sncm-bench --bundle "$r/bundle" $CORL --out "$j/bench" --workers 2 --no-progress | tail -1
    touch "$j/bench/done"
  fi
  if [ ! -e "$j/nocrash/done" ]; then
    stage "$arm-s$seed end point: NoCrash ($NC, test routes, training conditions, 1 repetition)"
    $PY $B/sncm-bench nocrash --bundle "$r/bundle" $NC --conditions training --repetitions 1 \
      --out "$j/nocrash" --workers 2 --no-progress | tail -1
    touch "$j/nocrash/done"
  fi
  finish "$j" "$r" "$arm" "$seed" end
  stage "$arm-s$seed done"
}
curve_job() {  # $1 = arm, $2 = seed: trained to the first curve point only
  local arm=$1 seed=$2 j=$OUT/curve_runs/$1-s$2 first=${CURVE%%,*}
  wanted "$arm-s$seed" || return 0
  [ -e "$j/done.json" ] && return 0
  mkdir -p "$j"
  [ -e "$(step_ck "$j/recipe" "$first")" ] || recipe "$j/recipe" "$arm" "$seed" UNTIL=s1
  curve_point "$j" "$j/recipe" "$first"
  finish "$j" "$j/recipe" "$arm" "$seed" curve
  stage "$arm-s$seed (curve only) done"
}
for seed in $SEEDS; do for arm in $ARMS; do job "$arm" "$seed"; done; done
for seed in $CURVE_SEEDS; do for arm in $ARMS; do curve_job "$arm" "$seed"; done; done
stage done
