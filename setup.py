"""Build of ptca's one compiled module, the observer's hot path (actuator/_kernels.c).

Everything else about the package is in pyproject.toml.  The extension is optional: without a C compiler (or
Python's headers) the install still succeeds and the observer runs its pure-Python reference of the same
functions (bit-identical, 1.6-2.2x slower per sample on a rig's input: bench/bench_observer.py prints which one ran).
"""

import sys

from setuptools import Extension, setup

# No FMA contraction: the compiled arithmetic must round like the Python reference (see _kernels.c).
flags = [] if sys.platform == "win32" else ["-O2", "-ffp-contract=off", "-fno-fast-math"]

setup(ext_modules=[Extension("actuator._kernels", ["actuator/_kernels.c"], optional=True,
                             extra_compile_args=flags)])
