"""The search's annealing chains (:mod:`agv_rl.lns.search`, "Annealing first"): each a step in
its pool, from its own start, offering its best so far as it goes.

Why several. Which basin a chain ends in depends on where it starts, and the better start to
anneal from is not always the better timetable: on factory-200 seed 2 annealing from FCFS's
start ends lowest, on seed 4 from Smith's rule's, on seed 1 from the policy's (README, "Three
chains from three starts"). So the search anneals its own start, the other start (the proposal
or its FCFS fallback) and Smith's rule's rollout at once (``LnsSettings.anneal_chains``).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from agv_rl.errors import AgvRlError
from agv_rl.instance import Instance
from agv_rl.lns.anneal import anneal_orders
from agv_rl.schedule import Schedule
from agv_rl.solvers.submodel import SubSolution
from agv_rl.warmstart import evaluate_proposal

if TYPE_CHECKING:
    from agv_rl.lns.search import LnsSettings


@dataclass(frozen=True)
class Annealing:
    """One annealing chain of the search's first steps (``LnsSettings.anneal_share``): not an
    arm of the bandit, but a step in its pool."""

    name: str = "anneal"


@dataclass(frozen=True)
class AnnealSolution(SubSolution):
    """What a chain ended at, as a sub-solution, with its counts."""

    trials: int = 0  # moves tried
    accepted: int = 0  # moves taken, worse ones included
    start: float = 0.0  # the objective it started from


def annealed(
    instance: Instance,
    incumbent: Schedule,
    seconds: float,
    settings: LnsSettings,
    seed: int,
    so_far: AnnealBest,
    rule: str | None = None,
) -> AnnealSolution:
    """The annealing step, as a sub-solution (``feasible`` when it ended better); its best so
    far is offered to ``so_far`` as it goes. With ``rule`` (a proposer) it anneals from that
    rule's rollout instead of ``incumbent`` when the rollout keeps the windows, in the same
    ``seconds``."""
    ends = time.perf_counter() + seconds
    if rule is not None:
        incumbent = rolled_out(instance, rule) or incumbent
    outcome = anneal_orders(
        instance,
        incumbent,
        seconds=max(0.01, ends - time.perf_counter()),
        temperatures=settings.anneal_temperatures,
        reach=settings.move_reach,
        seed=seed,
        on_better=so_far.offer,
    )
    better = outcome.schedule if outcome.improved else None
    status = "feasible" if better is not None else "unknown"
    return AnnealSolution(
        status, better, outcome.seconds, outcome.trials, outcome.accepted, incumbent.objective
    )


def rolled_out(instance: Instance, rule: str) -> Schedule | None:
    """``rule``'s timetable, if it keeps every window; None also when the rollout fails (an
    extra start is not worth the search)."""
    from agv_rl.proposers import propose

    try:
        evaluated = evaluate_proposal(instance, propose(rule, instance))
    except AgvRlError:
        return None
    return evaluated.schedule if evaluated.objective is not None else None


@dataclass
class AnnealBest:
    """The best an annealing chain in flight has passed through, offered from its thread
    (``anneal_orders``' ``on_better``) for the search to take before the chain ends."""

    objective: float = float("inf")
    visits: Any = None  # its orders, as the kernel's visits
    taken: int = 0  # times the search took it before the chain ended
    lock: threading.Lock = field(default_factory=threading.Lock)

    def offer(self, objective: float, visits: Any) -> None:
        with self.lock:
            self.objective, self.visits = objective, visits

    def latest(self) -> tuple[float, Any]:
        with self.lock:
            return self.objective, self.visits


def fate(gain: float, early: int) -> str:
    """How the search's log says a chain ended: ``gain`` at its end, ``early`` takes before."""
    if gain > 0:
        return "taken"
    return "taken as it went" if early else "not better than the incumbent"
