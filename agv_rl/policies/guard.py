"""The first-come guard: a policy's choice stands only if first come, first served can finish it
at least as well as it could finish the choice first come, first served would have made.

Why. A policy that is right most of the time still meets windows this tight with the odd choice
that dooms an AGV many decisions later (issue 4: the shipped policy broke a window on 31 of 50
generated instances). Action masks cannot see that far, so the guard looks ahead: before a
choice other than first come, first served (FCFS) is carried out, a copy of the process is
finished FCFS from it. The choice stands if that completion keeps at least as much of the
windows as the *standing completion* (the FCFS completion of the choices made so far), and, when
their window excess is equal, costs no more; otherwise FCFS's own choice is taken instead.

What that guarantees. The standing completion only ever improves, and the rollout ends on it, so
a guarded rollout is never worse than plain FCFS in the guard's own order, window excess first
and objective second (the rollout-algorithm argument, Bertsekas' "rollout" with FCFS as base
heuristic): its window excess is no higher than FCFS's, and when the two are equal (in particular
whenever FCFS keeps every window) its objective is no higher. When FCFS itself breaks a window,
the guard trades objective for less excess, so the objective may then be higher than FCFS's.
What it costs: one FCFS completion for every decision where the policy disagrees
with FCFS, run over flat arrays (:mod:`agv_rl.first_come`) and given up as soon as it is sure to
be overruled (its excess passes the standing one, or its objective is bound to). What it does
not say is how much of the gain the policy brings: the benchmark
``benchmarks/policy_vs_rules.py`` runs the same guard over random choices for that comparison.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from agv_rl.dispatch import DispatchProcess
from agv_rl.encoding import Encoder, action_index

FIRST_COME = 0  # candidates are sorted by arrival, so action 0 is always the FCFS choice
TOLERANCE = 1e-9
# runner-ups the ranked guard tries before FCFS's choice: benchmarks/rank_guard.py measured 0, 1,
# 2 and 4 on 20 held-out instances (mean ratio to the best guarded heuristic 0.9991, 0.9821,
# 0.9774, 0.9747): 2 keeps most of 4's gain (README "Learned warm starts")
RUNNER_UPS = 2
# the ranked guard whose fallback is the one-step look-ahead, not FCFS's choice
# (agv_rl.policies.lookahead.LookaheadGuard)
LOOK_AHEAD_GUARD = "@lookguard"
# how a policy's name asks for a guard or not: suffix -> (guarded, runner-ups tried)
GUARD_SUFFIXES = {
    "@guard": (True, 0),
    "@rankguard": (True, RUNNER_UPS),
    LOOK_AHEAD_GUARD: (True, RUNNER_UPS),
    "@raw": (False, 0),
}


def split_guard_suffix(name: str) -> tuple[str, bool | None, int]:
    """``("rule:x", True, 0)`` for ``"rule:x@guard"``, ``(name, None, 0)`` when there is no
    suffix; the third value is the runner-ups the guard tries (``@rankguard``)."""
    for suffix, (guarded, runner_ups) in GUARD_SUFFIXES.items():
        if name.endswith(suffix):
            return name.removesuffix(suffix), guarded, runner_ups
    return name, None, 0


@dataclass(frozen=True)
class Outcome:
    """How a finished process turned out: its window excess first, then its objective."""

    window_excess: float
    objective: float

    def at_least_as_good_as(self, other: Outcome) -> bool:
        if abs(self.window_excess - other.window_excess) > TOLERANCE:
            return self.window_excess < other.window_excess
        return self.objective <= other.objective + TOLERANCE


def finish_first_come(process: DispatchProcess) -> Outcome:
    """Finish ``process`` first come, first served, and say how it turned out (``process`` itself
    is untouched)."""
    found = process.first_come_outcome()
    assert found is not None  # no give-up without limits
    return Outcome(*found)


def _finish_within(
    process: DispatchProcess, action: int, standing: Outcome, encoder: Encoder
) -> Outcome | None:
    """The FCFS completion of ``process`` after ``action``; None as soon as it is sure not to be
    at least as good as ``standing`` (an outcome only ever kept if it is).

    It gives up once its window excess is sure to pass the standing one (excess only grows), or
    once its excess has reached the standing one and its objective is sure to exceed the standing
    one's by more than the tolerance (:mod:`agv_rl.first_come` bounds both from below): in both
    cases :meth:`Outcome.at_least_as_good_as` would say no. The completion starts from the
    process itself, no copy needed; an action the encoder would refuse is refused as it would.
    """
    limits = dict(
        excess_above=standing.window_excess,
        excess_floor=standing.window_excess,
        objective_above=standing.objective + TOLERANCE,
    )
    index = action_index(action)
    decision = process.decision
    if decision is not None and 0 <= index < len(decision.candidates):
        found = process.first_come_outcome(index, **limits)
    elif decision is not None and index == encoder.wait_action and decision.can_wait:
        found = process.first_come_outcome(wait=True, **limits)
    else:
        twin = process.clone(bounds=False)
        encoder.apply(twin, action)  # raises IllegalAction
        found = twin.first_come_outcome(**limits)
    return None if found is None else Outcome(*found)


class FirstComeGuard:
    """Vets each choice of one rollout against the standing FCFS completion."""

    def __init__(self, process: DispatchProcess, encoder: Encoder) -> None:
        self._encoder = encoder
        self.standing = finish_first_come(process)
        self.checks = 0  # FCFS completions run
        self.overruled = 0  # choices replaced by FCFS's

    def vet(self, process: DispatchProcess, action: int) -> int:
        """The action to carry out: ``action`` if it stands, else the FCFS choice."""
        return self.vet_ranked(process, (action,), 0)

    def vet_ranked(self, process: DispatchProcess, ranked: Sequence[int], runner_ups: int) -> int:
        """The first of ``ranked[0]`` (the policy's choice) and the next ``runner_ups`` of its
        preferences that stands, else the FCFS choice (the ranked guard, ``@rankguard``).

        Each try is vetted as :meth:`vet` vets one choice, against the standing completion that
        a choice which stands replaces, so the rollout argument (and the guarantee of the module's
        docstring) holds whichever of them is carried out; it costs one FCFS completion per try.
        ``overruled`` counts the decisions where the policy's own choice did not stand. FCFS's own
        choice, wanted or reached as a runner-up, needs no check: :meth:`_fallback` takes it."""
        for action in ranked[: 1 + runner_ups]:
            if action == FIRST_COME:
                break
            if self._stands(process, action):
                if action != ranked[0]:
                    self.overruled += 1
                return action
        if ranked[0] != FIRST_COME:  # the policy's own choice did not stand
            self.overruled += 1
        return self._fallback(process)

    def _fallback(self, process: DispatchProcess) -> int:
        """What passes where no try stands, or FCFS's choice is wanted: that choice, whose FCFS
        completion is the standing one."""
        return FIRST_COME

    def would_stand(self, process: DispatchProcess, action: int) -> bool:
        """Whether ``action`` would stand, without carrying it out or moving the standing
        completion on (so that several actions of one state are vetted alike)."""
        return self._vetted(process, action) is not None

    def _stands(self, process: DispatchProcess, action: int) -> bool:
        outcome = self._vetted(process, action)
        if outcome is None:
            return False
        self.standing = outcome
        return True

    def _vetted(self, process: DispatchProcess, action: int) -> Outcome | None:
        """The FCFS completion after ``action`` if it stands, else None."""
        if action == FIRST_COME:
            return self.standing  # its FCFS completion is the standing one
        outcome = _finish_within(process, action, self.standing, self._encoder)
        self.checks += 1
        if outcome is not None and outcome.at_least_as_good_as(self.standing):
            return outcome
        return None
