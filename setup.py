"""Build the compiled kernels (colmap_linf._ckernels); everything else is in pyproject.toml."""

import sys

from setuptools import Extension, setup

# the kernels must compute what the numba kernels compute, bit for bit: no fused multiply-add, no reassociation
FLAGS = [] if sys.platform == "win32" else ["-O3", "-ffp-contract=off", "-fno-fast-math", "-fno-math-errno"]

# optional: without a C compiler the install still works, and `fast` runs on numba (the `fast` extra) or numpy
setup(ext_modules=[Extension("colmap_linf._ckernels", ["colmap_linf/_ckernels.c"], extra_compile_args=FLAGS,
                             optional=True)])
