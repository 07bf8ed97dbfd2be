#!/bin/bash
# Make the converged study's working folders again on a machine that does not have them (a fresh
# machine: `runs/` is not kept between machines), from what is committed, so the same resume command
# goes on with the jobs not yet finished:
#
#   bash benchmarks/study_converged_restore.sh     # then the resume command it prints
#
# 1. the frozen install of the commit `study.json` names (benchmarks/freeze.sh), unless there;
# 2. the shared expert recordings, recorded again with that install and the recipe's seeds and
#    settings (benchmarks/nocrash_recipe.sh v3: 100 episodes at 20 cars / 50 pedestrians from seed 0,
#    100 at 60 / 150 from seed 50000, validation 16 at 20 / 50 from seed 10000, the cautious expert),
#    and checked against the counts the committed records keep (below); a mismatch stops here;
# 3. study.json and protocol.json copied into OUT, and every committed job (runs/<job>/,
#    curve_runs/<job>/, with done.json) copied in as finished, so the script does not run it again;
#    a job packed with its bundle (`sncm study pack --bundles`) brings it for the report's Fig. 6.
# Finished steps are kept: running it again on a machine that has them changes nothing.
set -euo pipefail
cd "$(dirname "$0")/.."
RESULTS=${RESULTS:-benchmarks/results/study_converged}
OUT=${OUT:-runs/study_converged}
FROZEN=${FROZEN:-runs/frozen_study}
DEMOS=${DEMOS_DIR:-runs/nocrash_recipe_v3}
PY=${PY:-$PWD/.venv/bin/python}
SHOWN_PY=${PY/#$PWD/\$PWD}  # the resume line names the checkout as $PWD
stage() { echo "=== $(date -u +%FT%TZ) $*"; }
COMMIT=$($PY -c "import json, sys; print(json.load(open(sys.argv[1]))['commit'])" "$RESULTS/study.json")
if [ ! -e "$FROZEN/COMMIT" ]; then
  stage "frozen install of ${COMMIT:0:12} in $FROZEN"
  PY=$PY bash benchmarks/freeze.sh "$COMMIT" "$FROZEN"
fi
[ "$(cat "$FROZEN/COMMIT")" = "$COMMIT" ] || { echo "$FROZEN is a frozen install of another commit" >&2; exit 2; }

# the recordings: files and frames as the committed records count them -- cil-s1's final
# data_summary.json (1401 files, 279 679 frames) less its two DAgger rounds (346 + 326 files,
# 69 017 + 65 041 frames) is the expert data's 729 files / 145 621 frames; every export's monitor line
# counts the validation episodes' 10 962 frames. Recorded again on 2026-12-21: corl 304 / 60 662 and
# dense 425 / 84 959, the same totals.
record() {  # $1 = folder, $2 = files, $3 = frames, rest: sncm-sim collect arguments
  local d=$1 files=$2 frames=$3; shift 3
  if [ ! -e "$d/done" ]; then
    stage "record $d"
    rm -rf "$d"
    PYTHONSAFEPATH=1 PYTHONPATH="$PWD/$FROZEN" $PY "$FROZEN/bin/sncm-sim" collect --town town01 \
      --weathers 1,3,6,8 --workers 2 --out "$d" --quiet --expert cautious "$@"
  fi
  $PY - "$d" "$files" "$frames" <<'EOF'
import sys
from pathlib import Path

import h5py

d, files, frames = Path(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
h5 = sorted(d.glob("*.h5"))
n = 0
for f in h5:
    with h5py.File(f, "r") as h:
        n += len(h["rgb"])
if (len(h5), n) != (files, frames):
    sys.exit(f"{d}: {len(h5)} files, {n} frames; the study's recordings have {files}, {frames}")
print(f"{d}: {len(h5)} files, {n} frames, as the study's")
EOF
  touch "$d/done"
}
mkdir -p "$DEMOS/data/expert"
[ -e "$DEMOS/settings.txt" ] || echo "version=3 expert=cautious (the expert recordings only, recorded again by benchmarks/study_converged_restore.sh from a frozen install of ${COMMIT:0:12})" > "$DEMOS/settings.txt"
record "$DEMOS/data/expert/corl" 304 60662 --episodes 100 --seed 0 --vehicles 20 --pedestrians 50
record "$DEMOS/data/expert/dense" 425 84959 --episodes 100 --seed 50000 --vehicles 60 --pedestrians 150
record "$DEMOS/val" 55 10962 --episodes 16 --seed 10000 --vehicles 20 --pedestrians 50

mkdir -p "$OUT/runs" "$OUT/curve_runs"
for f in study.json protocol.json; do
  if [ -e "$OUT/$f" ]; then
    cmp -s "$OUT/$f" "$RESULTS/$f" || { echo "$OUT/$f differs from $RESULTS/$f" >&2; exit 2; }
  else
    cp "$RESULTS/$f" "$OUT/$f"
  fi
done
restored=()
for group in runs curve_runs; do
  for job in "$RESULTS/$group"/*/; do
    job=${job%/}; name=$(basename "$job")
    [ -e "$job/done.json" ] || continue
    if [ ! -e "$OUT/$group/$name/done.json" ]; then
      rm -rf "${OUT:?}/$group/$name" && cp -r "$job" "$OUT/$group/$name" && restored+=("$group/$name")
    fi
  done
done
stage "restored ${#restored[@]} finished jobs from $RESULTS: ${restored[*]:-none}"
cat <<EOF
resume (finished jobs and stages are kept):
  DEMOS_DIR=$DEMOS ADOPT=$DEMOS OUT=$OUT PYTHONSAFEPATH=1 PYTHONPATH=\$PWD/$FROZEN PY=$SHOWN_PY \\
    B=\$PWD/$FROZEN/bin nohup setsid bash $FROZEN/study_converged.sh >> runs/study_converged.log 2>&1 &
EOF
