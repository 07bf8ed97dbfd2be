#!/bin/sh
# install-serve.sh VENV SRC: build sncm's wheel from SRC and install it into a new venv VENV with the
# [serve,grpc,openvino] extras only, pinned by SRC/constraints.txt; fail if torch can be imported there. The checks
# run with python -I so a source tree in the working directory cannot shadow the installed package.
# docker/Dockerfile runs this; tests/docker runs the very same script in a temporary venv.
set -eu
venv=$1
src=$2
dist=$(mktemp -d)
python3 -m venv "$venv"
"$venv/bin/pip" wheel --no-deps --wheel-dir "$dist" "$src"
# The wheel, not the source tree: a non-editable install of exactly what the image ships.
"$venv/bin/pip" install -c "$src/constraints.txt" "$(ls "$dist"/sncm-*.whl)[serve,grpc,openvino]"
rm -rf "$dist"
if "$venv/bin/python" -I -c "import torch" 2>/dev/null; then
    echo "install-serve.sh: torch is importable in $venv; the serving path must not pull it in" >&2
    exit 1
fi
"$venv/bin/python" -I -c "import onnxruntime, sncm.service, sncm.service.grpc_server; print('sncm serve install ok, onnxruntime', onnxruntime.__version__)"
