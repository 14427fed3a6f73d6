"""Every Numba setting of the project, in one place.

The engine's kernels are compiled with :func:`jit`. ``fastmath`` stays off so that
results are bit-identical between runs, machines and numbers of workers. Set the
environment variable ``NUMBA_DISABLE_JIT=1`` to run the kernels as plain Python
(slow, but debuggable).
"""

from __future__ import annotations

import numba

JIT_OPTIONS = {
    "cache": True,
    "nogil": True,
    "fastmath": False,
    "boundscheck": False,
    "error_model": "numpy",
}


def jit(func=None, **overrides):
    """``numba.njit`` with the project's options (``overrides`` wins)."""
    options = {**JIT_OPTIONS, **overrides}
    if func is None:
        return lambda f: numba.njit(**options)(f)
    return numba.njit(**options)(func)
