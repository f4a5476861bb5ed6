"""`nsl` starts light: the command tree imports no numerical or stage package at start-up.

Every stage process starts as `python -m nsl_cli.main stage run STAGE`, so whatever the command
tree imports eagerly every stage carries; numpy imported there once cost the four stage
processes 86 MB together (docs/RESULTS.md, fourth session).
"""

from __future__ import annotations

import json
import subprocess
import sys

HEAVY = ("numpy", "cv2", "onnxruntime", "zenoh", "rerun", "pymavlink", "scipy", "matplotlib", "torch")


def test_the_command_tree_imports_nothing_heavy() -> None:
    code = ("import json, sys; import nsl_cli.main; "
            "print(json.dumps(sorted({m.split('.')[0] for m in sys.modules})))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    loaded = set(json.loads(out.stdout))
    assert not loaded & set(HEAVY), f"nsl_cli.main imports {sorted(loaded & set(HEAVY))} at start-up"
    assert not {m for m in loaded if m.startswith("nsl_") and m not in ("nsl_cli", "nsl_schemas")}, \
        sorted(m for m in loaded if m.startswith("nsl_"))
