"""A progress bar on stderr for one long piece of work that reports the share it has done."""

from __future__ import annotations

import sys
from collections.abc import Iterator
from contextlib import contextmanager

from agv_rl.policies.base import Progress


@contextmanager
def share_bar(description: str, *, enabled: bool) -> Iterator[Progress | None]:
    """A ``progress(share)`` callback (share from 0 to 1) that draws a percentage bar on stderr,
    or None when not ``enabled`` or tqdm is not installed (so that the work pays nothing)."""
    if not enabled:
        yield None
        return
    try:
        from tqdm import tqdm
    except ImportError:
        yield None
        return
    bar = tqdm(total=100, desc=description, unit="%", file=sys.stderr, dynamic_ncols=True, leave=False)
    shown = 0

    def advance(share: float) -> None:
        nonlocal shown
        percent = min(100, int(100 * share))
        if percent > shown:  # the rollouts call this per decision: redraw on whole percents only
            bar.update(percent - shown)
            shown = percent

    try:
        yield advance
    finally:
        bar.close()
