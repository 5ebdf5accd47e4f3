"""``rule:lookahead``: a one-step look-ahead with first come, first served as its base heuristic.

At every decision each candidate is let pass in turn and the rest of the instance finished first
come, first served (FCFS, :meth:`agv_rl.dispatch.DispatchProcess.first_come_outcome`, the
first-come guard's compiled completion); the candidate whose completion is best (the least
window excess, then the least objective) passes. Ties go to the candidate that arrived first, so
FCFS's own choice wins every tie. This is the rollout algorithm of Bertsekas, Tsitsiklis and Wu
(1997), the pilot method of Duin and Voss (1999), with FCFS as the base.

Why it is here. It is a cheap alternative that a learned policy must beat to earn its place: on
the held-out instances of ``benchmarks/learning.py`` it was as good as the shipped policy, and
quicker (README "Where learning helps"). It needs no guard: FCFS's choice is always one of the
candidates and its completion is the standing one, so the standing completion never gets worse
from one decision to the next and the rollout is never worse than FCFS, as a guarded one is
(tested). Under ``@guard`` every choice would stand, so that suffix only repeats the completions.

Like the other rules it never waits. Unlike them it reads the dispatch process, not an
observation: it has ``choose(process)`` and ``rank(process)``, which is what rollouts and the
ranked guard call; ``predict`` on an observation alone is refused.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from agv_rl.dispatch import DispatchProcess
from agv_rl.policies.guard import TOLERANCE, Outcome


def _strictly_better(new: Outcome, best: Outcome) -> bool:
    return new.at_least_as_good_as(best) and not best.at_least_as_good_as(new)


@dataclass(frozen=True)
class LookaheadPolicy:
    """The candidate whose FCFS completion is best passes (FCFS's choice on ties)."""

    name: str = "lookahead"

    def predict(
        self,
        observation: Mapping[str, np.ndarray],
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
        action_masks: np.ndarray | None = None,
    ) -> tuple[Any, Any]:
        raise TypeError(
            "rule:lookahead looks ahead from the dispatch process, which an observation does not "
            "carry: roll it out (agv_rl.policies.rollout, or solve(..., solver='rule:lookahead'))"
        )

    def choose(self, process: DispatchProcess) -> int:
        """The candidate whose FCFS completion is best; a completion gives up as soon as it is sure
        not to beat the best so far (the guard's bounds), which is most of them."""
        decision = process.decision
        if decision is None:
            raise ValueError("the process is finished: there is nothing to choose")
        if len(decision.candidates) == 1:
            return 0  # nothing to weigh
        best_index, best = 0, Outcome(*_outcome(process, 0))
        for index in range(1, len(decision.candidates)):
            found = process.first_come_outcome(
                index,
                excess_above=best.window_excess,
                excess_floor=best.window_excess,
                objective_above=best.objective + TOLERANCE,
            )
            if found is not None and _strictly_better(Outcome(*found), best):
                best_index, best = index, Outcome(*found)
        return best_index

    def rank(self, process: DispatchProcess, mask: np.ndarray | None = None) -> list[int]:
        """Every candidate, best completion first (arrival order among equals): the runner-ups
        the ranked guard tries. Each completion runs to its end here."""
        decision = process.decision
        if decision is None:
            raise ValueError("the process is finished: there is nothing to rank")
        outcomes = [_outcome(process, index) for index in range(len(decision.candidates))]
        return sorted(range(len(outcomes)), key=lambda index: outcomes[index])  # a stable sort


def _outcome(process: DispatchProcess, index: int) -> tuple[float, float]:
    found = process.first_come_outcome(index)
    assert found is not None  # no give-up without limits
    return found
