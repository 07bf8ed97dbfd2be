#!/bin/bash
# Step-matched control for DAgger round 1: the same start (study sncm-s0, step 1800), expert data only, to step 6667
# (where DAgger round 1 ended); junction test in the training conditions for it and for the DAgger step-6667 bundle.
# Run from the repository root; FROZEN is the frozen, non-editable install of the commit it ran from
# (PYTHONPATH=that folder, its bin/ for the commands), as for benchmarks/dagger_recipe.sh.
set -euo pipefail
ROOT=$(pwd)
FROZEN=${FROZEN:?the frozen install folder of the commit}
export PYTHONPATH=$FROZEN
PY=${PY:-$ROOT/.venv/bin/python}
B=$FROZEN/bin
R=$ROOT/runs/control
VAL=$ROOT/runs/recipe/data/val
cd "$(mktemp -d)"
while pgrep -f "sncm-bench --bundle runs/demo/bundle" >/dev/null; do sleep 10; done
echo "=== $(date -u +%FT%TZ) train"
$PY $B/sncm-train --data $ROOT/runs/recipe/data/train --val $VAL --out $R/train --resume --steps 6667 \
   --workers 1 --threads 2 --val-every 1000 --ckpt-every 500 --no-progress
echo "=== $(date -u +%FT%TZ) export"
rm -rf $R/bundle && $PY $B/sncm-export $R/train/checkpoints/step_0006667.pt --out $R/bundle --val $VAL > $R/export.log
echo "=== $(date -u +%FT%TZ) junction tests"
$PY $B/sncm-bench junctions --bundle $R/bundle --out $R/junctions --workers 2 --conditions training
$PY $B/sncm-bench junctions --bundle $ROOT/runs/dagger/bundle_r2 --out $R/junctions_dagger6667 --workers 2 --conditions training
echo "=== $(date -u +%FT%TZ) done"
