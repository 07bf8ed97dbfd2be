#!/bin/bash
# A frozen install of one commit, for long background jobs (the study at convergence, NoCrash
# evaluations, the monitor panel): the job imports this copy of the code, so commits made while it
# runs (even to the modules it imports) change nothing in it, and its records name the commit.
#
#   bash benchmarks/freeze.sh COMMIT DIR      # e.g. bash benchmarks/freeze.sh HEAD /tmp/frozen
#   PYTHONSAFEPATH=1 PYTHONPATH=DIR PY=$PWD/.venv/bin/python B=DIR/bin bash DIR/study_converged.sh
#
# DIR gets: the package (pip install --no-deps --target of a clean checkout of COMMIT; the
# environment's dependencies are used as they are), its console scripts in DIR/bin, a COMMIT file
# (sncm.provenance.source_commit reads it: the records of a job run from DIR carry the commit),
# sitecustomize.py (drops the editable install's import hook, so `import sncm` resolves to DIR and not
# to the work tree), and the benchmarks/ shell scripts of that commit (each finds the others beside it).
set -euo pipefail
REV=${1:?usage: freeze.sh COMMIT DIR}
DIR=${2:?usage: freeze.sh COMMIT DIR}
PY=${PY:-$(command -v python)}
SHA=$(git rev-parse --verify "$REV^{commit}")
[ ! -e "$DIR" ] || { echo "$DIR exists: give a new folder (a frozen install is never updated in place)" >&2; exit 2; }
SRC=$(mktemp -d)
trap 'git worktree remove --force "$SRC" >/dev/null 2>&1 || rm -rf "$SRC"' EXIT
git worktree add --detach -q "$SRC" "$SHA"
$PY -m pip install -q --no-deps --no-build-isolation --target "$DIR" "$SRC"
echo "$SHA" > "$DIR/COMMIT"
cat > "$DIR/sitecustomize.py" <<'EOF'
# A frozen install (benchmarks/freeze.sh): drop the editable install's import hook, so that
# "import sncm" resolves to this folder (on PYTHONPATH), not to the live work tree.
import sys

sys.meta_path[:] = [
    f
    for f in sys.meta_path
    if "__editable__" not in getattr(f, "__module__", "") and "__editable__" not in type(f).__module__
]
EOF
cp "$SRC"/benchmarks/*.sh "$DIR/"
PYTHONSAFEPATH=1 PYTHONPATH="$DIR" "$PY" -c "
from sncm import provenance
commit, dirty = provenance.source_commit()
assert commit == '$SHA' and dirty is False, (commit, dirty)
print('frozen', commit[:12], 'at', provenance.SOURCE_ROOT)"
