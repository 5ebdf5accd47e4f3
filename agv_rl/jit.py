"""numba, where it is installed: the one switch and decorator every compiled kernel shares.

Kernels are optional speed-ups of a plain-Python reference that stays the fallback: without
numba (``pip install 'agv-rl[fast]'``), or with ``AGV_RL_NO_JIT=1``, the reference runs.
"""

from __future__ import annotations

import os
from typing import Any


def _compiler() -> Any:
    if os.environ.get("AGV_RL_NO_JIT"):
        return None
    try:
        import numba
    except ImportError:
        return None
    return numba


NUMBA = _compiler()


def compiled(function: Any) -> Any:
    """``function`` compiled (lazily, at its first call), cached on disk where numba finds a
    writable place (next to its module, else its user-wide cache), else compiled per process."""
    if NUMBA is None:
        return function
    try:
        return NUMBA.njit(cache=True, nogil=True)(function)
    except RuntimeError:  # "cannot cache function ...: no locator available" (read-only install)
        return NUMBA.njit(nogil=True)(function)
