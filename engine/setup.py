"""Build hook for the optional C accelerator of the topkproofs provenance (nsl_engine/_topk.c).

`optional=True`: without a C compiler or Python headers the build of the extension is skipped and
the package works in pure Python (same results, slower). The module records the SHA-256 of the
source it was built from (`_topk.SOURCE_SHA256`); `nsl_engine.provenance` refuses to load it once
`_topk.c` has changed (rebuild: `make install`, or `python setup.py build_ext --inplace` here).
Metadata lives in pyproject.toml.
"""

import hashlib
from pathlib import Path

from setuptools import Extension, setup

SOURCE = "nsl_engine/_topk.c"
DIGEST = hashlib.sha256((Path(__file__).resolve().parent / SOURCE).read_bytes()).hexdigest()

setup(ext_modules=[Extension("nsl_engine._topk", [SOURCE], optional=True, extra_compile_args=["-O2"],
                             define_macros=[("NSL_TOPK_SOURCE_SHA256", f'"{DIGEST}"')])])
