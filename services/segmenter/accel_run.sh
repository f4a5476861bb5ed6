#!/usr/bin/env bash
# Train the segmenter on an accelerator machine that has torch, transformers, numpy and OpenCV but
# none of this repository's packages installed: run from anywhere in a copy of the repository.
#   bash services/segmenter/accel_run.sh --out "$OUT" --minutes 9
# Arguments go to `python -m nsl_segmenter.accel` (see its --help).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
export PYTHONPATH="$ROOT/schemas:$ROOT/sim:$ROOT/services/segmenter${PYTHONPATH:+:$PYTHONPATH}"
export PYTHONUNBUFFERED=1
exec "${PYTHON:-python3}" -m nsl_segmenter.accel "$@"
