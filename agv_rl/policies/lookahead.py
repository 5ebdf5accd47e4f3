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
from agv_rl.policies.guard import FIRST_COME, TOLERANCE, FirstComeGuard, Outcome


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
        return best_completion(process, Outcome(*_outcome(process, FIRST_COME)))[0]

    def rank(self, process: DispatchProcess, mask: np.ndarray | None = None) -> list[int]:
        """Every candidate, best completion first (arrival order among equals): the runner-ups
        the ranked guard tries. Each completion runs to its end here."""
        decision = process.decision
        if decision is None:
            raise ValueError("the process is finished: there is nothing to rank")
        outcome = process.first_come_outcomes()  # the state read once for all the candidates
        outcomes = [outcome(index) for index in range(len(decision.candidates))]  # no limits: no give-up
        return sorted(range(len(outcomes)), key=lambda index: outcomes[index])  # a stable sort


def best_completion(process: DispatchProcess, first_come: Outcome) -> tuple[int, Outcome]:
    """The first candidate whose FCFS completion is best, and that completion; ``first_come`` is
    the completion after FCFS's own choice (the standing one, for a guard)."""
    best_index, best = FIRST_COME, first_come
    if len(process.decision.candidates) < 2:
        return best_index, best
    outcome = process.first_come_outcomes()  # the state read once for all the candidates
    for index in range(1, len(process.decision.candidates)):
        found = outcome(
            index,
            excess_above=best.window_excess,
            excess_floor=best.window_excess,
            objective_above=best.objective + TOLERANCE,
        )
        if found is not None and _strictly_better(Outcome(*found), best):
            best_index, best = index, Outcome(*found)
    return best_index, best


class LookaheadGuard(FirstComeGuard):
    """The ranked guard with the one-step look-ahead as its fallback (``@lookguard``).

    The policy's choice and its runner-ups are vetted as the ranked guard vets them; where the
    policy would take FCFS's choice, or none of its tries stands, the candidate with the best FCFS
    completion passes instead of FCFS's (:func:`best_completion`, the standing completion being
    the one after FCFS's choice). That completion is at least as good as the standing one, so it
    becomes the standing one and the guarantee holds: never worse than FCFS.

    Why. Alone, the look-ahead was as good as the policy; the policy where its choices stand and
    the look-ahead where they do not were better than either, but with Smith's rule's ranking in
    the policy's place nearly as good (README "Where learning helps").
    """

    def _fallback(self, process: DispatchProcess) -> int:
        chosen, outcome = best_completion(process, self.standing)
        self.checks += len(process.decision.candidates) - 1
        self.standing = outcome
        return chosen


def _outcome(process: DispatchProcess, index: int) -> tuple[float, float]:
    found = process.first_come_outcome(index)
    assert found is not None  # no give-up without limits
    return found
