"""Build hook for the optional C builder of the codec's column tables (nsl_schemas/_columns.c).

`optional=True`: without a C compiler or Python headers the build of the extension is skipped and
the package works in pure Python (same objects, slower decode). The module records the SHA-256 of
the source it was built from (`_columns.SOURCE_SHA256`); `nsl_schemas.codec` refuses to load it
once `_columns.c` has changed (rebuild: `make install`, or `python setup.py build_ext --inplace`
here). Metadata lives in pyproject.toml.
"""

import hashlib
from pathlib import Path

from setuptools import Extension, setup

SOURCE = "nsl_schemas/_columns.c"
DIGEST = hashlib.sha256((Path(__file__).resolve().parent / SOURCE).read_bytes()).hexdigest()

setup(ext_modules=[Extension("nsl_schemas._columns", [SOURCE], optional=True, extra_compile_args=["-O2"],
                             define_macros=[("NSL_COLUMNS_SOURCE_SHA256", f'"{DIGEST}"')])])
