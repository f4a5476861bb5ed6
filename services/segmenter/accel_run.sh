#!/usr/bin/env bash
# Train the segmenter on an accelerator machine that has torch, transformers, numpy and OpenCV but
# none of this repository's packages installed: run from anywhere in a copy of the repository.
#   bash services/segmenter/accel_run.sh --out "$OUT" --minutes 9
# Arguments go to `python -m nsl_segmenter.accel` (see its --help); PYTHON=... picks the interpreter
# (default: the first of python3, python that imports torch).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
PY="${PYTHON:-}"
if [ -z "$PY" ]; then
    for c in python3 python; do
        if command -v "$c" >/dev/null 2>&1 && "$c" -c "import torch" >/dev/null 2>&1; then PY="$c"; break; fi
    done
fi
[ -n "$PY" ] || { echo "accel_run.sh: no python3 / python that imports torch; set PYTHON=/path/to/python" >&2; exit 2; }
export PYTHONPATH="$ROOT/schemas:$ROOT/sim:$ROOT/services/segmenter${PYTHONPATH:+:$PYTHONPATH}"
export PYTHONUNBUFFERED=1
# one thread per render worker process (numpy / OpenCV / torch each default to all cores)
export OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}" OPENBLAS_NUM_THREADS="${OPENBLAS_NUM_THREADS:-1}" MKL_NUM_THREADS="${MKL_NUM_THREADS:-1}"
exec "$PY" -m nsl_segmenter.accel "$@"
