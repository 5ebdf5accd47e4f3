"""Two searches as one: the policy's rollouts raced against Smith's rule's (``ppo-race``).

A best-of-K proposal of ``ppo`` draws its rollouts from the network's distribution (with Smith's
rule as a prior), the strongest cheap search, ``rule:weighted_shortest_sampled``, from Smith's
rule's own. On held-out instances neither search was better everywhere: the policy's led on the
line family, Smith's on the loop family that training never saw (README "The policy's search
against Smith's rule's"). A race runs both greedy rollouts first, and the search whose greedy
rollout is better (the policy's on a tie) makes all the rest: the greedy rollouts say which
search suits this instance. Each search draws from its own generator, seeded as it would be
alone, so a race makes exactly the rollouts the two searches would make alone (tests check
this), and ``benchmarks/portfolio.py`` can read it, and other schedules, from recorded
searches without solving again.

How the schedule was chosen: ``benchmarks/portfolio.py``'s module text and the README section
"Two searches raced".
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

from agv_rl.policies.base import Policy, Progress, Rollout


@dataclass(frozen=True)
class Race:
    """Two policies whose rollouts one search shares: ``runners[0]`` (the policy) first."""

    runners: tuple[Policy, Policy]

    def __getattr__(self, name: str) -> Any:  # max_agvs, metadata: the first runner's
        if name == "runners":  # not set yet (a copy or unpickling under way): no recursion
            raise AttributeError(name)
        return getattr(self.runners[0], name)


def raced_best(
    streams: Sequence[Iterator[Rollout]],
    samples: int,
    *,
    out_of_time: Callable[[], bool] = lambda: False,
    progress: Progress | None = None,
    each: Callable[[Rollout], None] | None = None,
) -> Rollout:
    """The best of ``samples`` rollouts taken from two ``streams`` (each: its greedy rollout, then
    its sampled ones): both greedy rollouts, then the rest from the stream whose greedy rollout
    is better (the first on a tie). No rollout starts once ``out_of_time()``; ``each``: called
    with every rollout as it finishes, in order; ``progress``: with the share of ``samples`` done."""
    if len(streams) != 2:
        raise ValueError(f"a race takes two searches, not {len(streams)}")
    done: list[Rollout] = []
    for index in range(samples):
        if index and out_of_time():
            break
        if progress is not None:
            progress(index / samples)
        done.append(next(streams[next_runner(done)]))
        if each is not None:
            each(done[-1])
    if progress is not None:
        progress(1.0)
    return min(done, key=lambda rollout: rollout.score)


def next_runner(done: Sequence[Rollout]) -> int:
    """Which stream the next rollout comes from, after ``done``: the first, then the second
    (their greedy rollouts), then the one whose greedy rollout was better, the first on a tie."""
    if len(done) < 2:
        return len(done)
    return 0 if done[0].score <= done[1].score else 1
