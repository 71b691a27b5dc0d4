#!/usr/bin/env bash
# Prepares what the MobileSAM tests (tests/sam.rs) need and prints the
# `export` lines to use it:   eval "$(scripts/sam-test-env.sh)"
#  - libonnxruntime from the PyPI `onnxruntime` wheel (ort loads it at run time),
#  - a Python with the `onnx` package, for scripts/sam_standin.py, and Pillow,
#    the reference of the preprocessing (scripts/pil_resize.py).
# Everything comes from PyPI into a venv (default ~/.cache/lcec-sam-venv).
set -euo pipefail
venv="${LCEC_SAM_VENV:-$HOME/.cache/lcec-sam-venv}"
if [ ! -x "$venv/bin/python" ]; then
    python3 -m venv "$venv" >&2
fi
"$venv/bin/pip" install -q --disable-pip-version-check "onnx==1.23.2" "onnxruntime==1.32.0" "numpy>=2" "pillow>=10" >&2
lib=$(ls "$venv"/lib/python3*/site-packages/onnxruntime/capi/libonnxruntime.so.1.* | head -n 1)
echo "export ORT_DYLIB_PATH=$lib"
echo "export LCEC_SAM_PYTHON=$venv/bin/python"
