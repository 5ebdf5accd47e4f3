"""numba, where it is installed: the one switch and decorator every compiled kernel shares.

Kernels are optional speed-ups of a plain-Python reference that stays the fallback: without
numba (``pip install 'agv-rl[fast]'``), or with ``AGV_RL_NO_JIT=1``, the reference runs.
"""

from __future__ import annotations

import logging
import os
import time
from typing import Any

_LOG = logging.getLogger("agv_rl.jit")


def _compiler() -> Any:
    if os.environ.get("AGV_RL_NO_JIT"):
        return None
    try:
        import numba
    except ImportError:
        return None
    return numba


NUMBA = _compiler()


def _compile_notices() -> Any:
    """A listener to numba's compile events that says on logger ``agv_rl.jit`` (level INFO: the
    CLI shows it on stderr) when one of this package's kernels compiles, and how long it took.
    Why: a kernel's first call after an install or an upgrade compiles it, 10 to 30 s on 2 cores
    with nothing to show for it; numba caches it on disk, and a cache hit fires no event. The
    kernels a kernel calls compile inside it: only the outermost compile is told."""
    from numba.core import event

    class CompileNotices(event.Listener):  # type: ignore[misc]
        def __init__(self) -> None:
            self.depth = 0
            self.began = 0.0
            self.name = ""

        def on_start(self, happened: Any) -> None:
            # it hears every compile in the process, anyone's: it must never raise (a function
            # made by exec has no module)
            self.depth += 1
            function = getattr(happened.data.get("dispatcher"), "py_func", None)
            module = getattr(function, "__module__", None) or ""
            if self.depth == 1 and module.startswith("agv_rl."):
                self.began, self.name = time.perf_counter(), f"{module}.{getattr(function, '__name__', '?')}"
                _LOG.info(
                    "compiling %s with numba (once per install, cached after that; AGV_RL_NO_JIT=1 "
                    "runs the Python reference instead)",
                    self.name,
                )

        def on_end(self, happened: Any) -> None:
            self.depth -= 1
            if self.depth == 0 and self.name:
                _LOG.info("compiled %s in %.1f s", self.name, time.perf_counter() - self.began)
                self.name = ""

    listener = CompileNotices()
    event.register("numba:compile", listener)
    return listener


COMPILE_NOTICES = None if NUMBA is None else _compile_notices()


def compiled(function: Any) -> Any:
    """``function`` compiled (lazily, at its first call), cached on disk where numba finds a
    writable place (next to its module, else its user-wide cache), else compiled per process."""
    if NUMBA is None:
        return function
    try:
        return NUMBA.njit(cache=True, nogil=True)(function)
    except RuntimeError:  # "cannot cache function ...: no locator available" (read-only install)
        return NUMBA.njit(nogil=True)(function)
