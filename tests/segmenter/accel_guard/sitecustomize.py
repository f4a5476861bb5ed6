"""Import guard for the accelerator dry run: put this folder on PYTHONPATH and Python loads it at start.

The accelerator machine has only the standard library, numpy, OpenCV, torch and transformers (plus
whatever those two bring along), and this repository's packages on PYTHONPATH. So a module of
ours, or the main script, that imports any other third-party package gets ImportError here, as it
would there; imports made by torch / transformers themselves pass. Each refusal is appended to
$NSL_IMPORT_GUARD_LOG (one line: the module and its importer), so a refusal that a caller's
fallback swallowed is still visible to the test.
"""

from __future__ import annotations

import os
import sys

ALLOWED = {"numpy", "cv2", "torch", "transformers", "nsl_schemas", "nsl_sim", "nsl_segmenter"}
OURS = ("nsl_", "__main__")


def _importer() -> str:
    f = sys._getframe(2)
    while f is not None:
        name = f.f_globals.get("__name__", "")
        if not f.f_code.co_filename.startswith("<frozen") and not name.startswith("importlib"):
            return name
        f = f.f_back
    return ""


class _Guard:
    @staticmethod
    def find_spec(name, path=None, target=None):
        top = name.partition(".")[0]
        if top in ALLOWED or top in sys.stdlib_module_names:
            return None
        who = _importer()
        if who.startswith(OURS):
            log = os.environ.get("NSL_IMPORT_GUARD_LOG")
            if log:
                with open(log, "a") as fh:
                    fh.write(f"{name} imported by {who}\n")
            raise ImportError(f"import guard: {name!r} (imported by {who}) is not on the accelerator machine")
        return None


sys.meta_path.insert(0, _Guard())
