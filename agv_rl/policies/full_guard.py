"""The full guard (suffix ``@fullguard``): the auto guard's rollout, improved by looking ahead
from every legal action at every decision, the driving policy's choice first.

The auto guard (:func:`agv_rl.policies.policy_guard.auto_guarded_rollout`, ``ppo`` as a solver)
looks ahead only from the driving policy's choice: the choice stands if a look-ahead from it
finishes at least as well as the standing completion, else the standing completion's next action
is taken. The full guard runs the auto guard first, then, on instances of at most
:data:`FULL_GUARD_AGVS` AGVs, a second rollout whose standing completion starts as the auto
guard's (so it never ends worse than ``ppo``): it vets the driving choice the same way and then
looks ahead from every other legal action as well, waiting included, the policy's likelier ones
first (a rule's in candidate order, then the wait); each replaces the choice only if it finishes
strictly better. Every look-ahead is finished first come, first served and by each of the five
finishing rules, with no budget: the rollout algorithm (Bertsekas, Tsitsiklis and Wu) over all
of them, with the policy breaking ties. It costs the auto guard's rollout and about one
look-ahead per legal action and decision.

Why every action, and why the wait. A probe on selection instances (seeds 13,000,000 on, sizes by
seed 7; scratch scripts, not benchmarks) of the second rollout alone, from the auto guard's two
starting rollouts, ratio of objectives to ``ppo``'s on the same instance:

- 41 to 100 AGVs (10): the driving choice and every other candidate, no wait, 0.9912 for both the
  network and Smith's rule driving; the wait added, **0.9829** with the network driving (better on
  10 of 10) and 0.9862 with Smith's rule (the network over Smith's rule 0.9966, better on 7,
  worse on 2), at 7.6 s a rollout against 1.5 s. The wait alone as the other action: 0.9923, 2.5 s.
- 20 to 40 AGVs (8): 0.9958 (Smith's rule driving 0.9981), 4.0 s against 0.6 s.
- 101 to 200 AGVs (4, the first two rules finishing): 0.9980 (Smith's rule driving 0.9964), 34 s
  against 3.4 s: not worth it, so above :data:`FULL_GUARD_AGVS` AGVs this guard is the auto guard.

That second rollout alone was then read on the held-out instances of ``benchmarks/learning.py``;
it was worse than ``ppo`` on 2 of 50 and on paper-21agv (17.65 against 17.575), so it now starts
from the auto guard's rollout instead of the auto guard's two starting rollouts, for the
guarantee. Both readings: README "Where learning helps", "The full guard".
"""

from __future__ import annotations

import time

import numpy as np

from agv_rl.instance import Instance
from agv_rl.policies.base import Policy, Progress, Rollout, out_of_time
from agv_rl.policies.policy_guard import (
    EVERY_ACTION,
    FINISHING_RULES,
    LookAhead,
    auto_guarded_rollout,
    policy_guarded_rollout,
)

FULL_GUARD_AGVS = 100  # the largest instance it looks ahead from every action on (docstring)
UNLIMITED = 10**9  # look-aheads per finishing rule and rollout: no budget
AUTO_SHARE = 0.2  # of the progress bar: the auto guard's rollout, before the full look-ahead's


def full_guarded_rollout(
    policy: Policy,
    instance: Instance,
    *,
    max_agvs: int | None = None,
    rng: np.random.Generator | None = None,
    stop_at: float | None = None,
    progress: Progress | None = None,
    full_guard_agvs: int = FULL_GUARD_AGVS,
) -> Rollout:
    """``policy`` rolled out under the full guard (module docstring): the auto guard's rollout,
    then, on an instance of at most ``full_guard_agvs`` AGVs, a policy guard that starts from it
    (so never worse) and looks ahead from every legal action. ``rng``, ``stop_at`` and
    ``progress`` as for :func:`agv_rl.policies.policy_guard.auto_guarded_rollout`: once
    ``stop_at`` has passed, the rest follows the standing completion."""
    start = time.perf_counter()
    looks_further = len(instance.agvs) <= full_guard_agvs
    auto = auto_guarded_rollout(
        policy,
        instance,
        max_agvs=max_agvs,
        rng=rng,
        stop_at=stop_at,
        progress=_share(progress, 0.0, AUTO_SHARE if looks_further else 1.0),
    )
    if not looks_further or out_of_time(stop_at):
        return auto
    return policy_guarded_rollout(
        policy,
        instance,
        base="best",
        max_agvs=max_agvs,
        rng=rng,
        also_from=(auto,),
        started=start,
        stop_at=stop_at,
        look_aheads=tuple(LookAhead(rule, UNLIMITED) for rule in FINISHING_RULES),
        progress=_share(progress, AUTO_SHARE, 1.0),
        runner_ups=EVERY_ACTION,
    )


def _share(progress: Progress | None, low: float, high: float) -> Progress | None:
    """``progress`` for a part of the work that fills the bar from ``low`` to ``high``."""
    if progress is None:
        return None
    return lambda share: progress(low + (high - low) * share)
