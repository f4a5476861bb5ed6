"""Build hook for the optional C accelerator of the topkproofs provenance (nsl_engine/_topk.c).

`optional=True`: without a C compiler or Python headers the build of the extension is skipped and
the package works in pure Python (same results, slower). Metadata lives in pyproject.toml.
"""

from setuptools import Extension, setup

setup(ext_modules=[Extension("nsl_engine._topk", ["nsl_engine/_topk.c"], optional=True,
                             extra_compile_args=["-O2"])])
