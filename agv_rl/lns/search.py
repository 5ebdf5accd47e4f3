"""Large-neighbourhood search (LNS) on CP-SAT, starting from a proposer's timetable.

The loop: free a neighbourhood of AGVs (:mod:`agv_rl.lns.neighbourhoods`), keep every other AGV
where the incumbent has it, let CP-SAT re-optimise the small sub-model of the freed AGVs
(:mod:`agv_rl.solvers.submodel`, built from their variables and the constraints touching them
only), then take the earliest timetable of the resulting zone orders (which can only move the
fixed AGVs earlier too) and keep it only if our validator accepts it and it is better. The search
stops at the time limit and returns the best timetable, with the history of improvements and
per-kind figures in ``info["lns"]``.

Which kind of neighbourhood to try next is an epsilon-greedy bandit rewarded by improvement per
second (each kind is tried once first). Beside the kinds that free AGVs for a CP-SAT sub-model,
the bandit has an arm of order moves (:mod:`agv_rl.lns.order_moves`, ``LnsSettings.order_moves``):
a step of it tries thousands of single-AGV re-sequencings on the incumbent, each costed by the
compiled earliest timetable, in the same pool (the kernel releases the GIL), one such step in
flight at a time; what it finds is accepted or merged as a sub-solution is. The neighbourhood
size adapts: it grows while CP-SAT proves sub-models optimal well within the step limit and
shrinks when it runs out of time.

Annealing first. Order moves that keep only improvements stall in a local optimum well above
the best known; simulated annealing on the same moves (:mod:`agv_rl.lns.anneal`) does not. The
search's first steps anneal for ``LnsSettings.anneal_share`` of the time, ``anneal_chains``
chains at once (three, up to ``anneal_chains_agvs`` AGVs; one above, or with one worker), each
in a pool thread of its own (:mod:`agv_rl.lns.chains`): the first from the search's start, the
second from the other start (the proposal or its FCFS fallback, whichever the search did not
start from), the third from Smith's rule's rollout. Which basin a chain ends in depends on where
it began, and which start anneals lowest differs from instance to instance. Pool threads
beyond the chains (with one chain on two or more workers) solve sub-models on the start
meanwhile; with one worker the one chain runs before them. Every ``PEEK_S`` the search takes a
chain's best so far if it beats the incumbent, once our validator accepts it, so the history
shows what the search had by then; when a chain ends, what it found replaces the incumbent if
it is better, however far the sub-models took the incumbent meanwhile (it changed most orders,
so it is never merged). The rest of the time polishes whichever won.

Rounds. With ``parallel`` above 1 (by default one per CP-SAT worker), each round frees that many
disjoint neighbourhoods of the same incumbent and solves their sub-models at once, one CP-SAT
worker each, in threads (CP-SAT releases the GIL while it searches, so two sub-models on two
cores take the time of one). The best sub-solution is accepted as a sequential step would be;
each other one is then merged: its freed AGVs' times replace theirs in the new incumbent, and
the earliest timetable of the zone orders that follow is kept if our validator accepts it and it
is better. Two neighbourhoods far apart in the schedule rarely interact, so most merges hold.

Pipelined (the default with ``parallel`` above 1). A round waits for its slowest sub-model while
the other workers idle, and sub-model solve times vary several-fold. Instead, ``parallel``
sub-models are kept in flight: as soon as one is solved it is settled (accepted when the
incumbent is still the one it was built on, merged into the new one otherwise) and the next is
built on the current incumbent, freeing AGVs that no sub-model in flight has freed. Which
sub-models finish first depends on the wall clock, so a pipelined run is reproducible only as
far as the time limits allow (as any time-limited CP-SAT run); ``pipelined=False`` runs rounds.

Dominance (issue 14): sub-models are built WITHOUT the tight model's release-order fixing
between freed and fixed AGVs (see :mod:`agv_rl.solvers.submodel`), so no incumbent, whatever
order it puts identical AGVs in, is contradicted; nothing needs relabelling here.

Step limits. ``LnsSettings.step_times`` gives CP-SAT several time limits per sub-model to
choose among, by a second epsilon-greedy bandit over gain per second, each limit with its own
adaptive neighbourhood size. Measured with one limit each (benchmarks/lns_speed.py, 30 s at 200
AGVs, seeds 1-3), 0.2 s ended better than 0.4 s on the three factory instances (0.980 to 0.991)
and worse on two of three line ones (up to 1.024), so the search may find out which fits the
instance at hand; with both it ended at 0.9971 of 0.4 s alone, which one run's noise covers.

An LNS result never claims optimality: its status is ``feasible`` and its bound is None (the
benchmark ``benchmarks/scale.py`` reports gaps against a separate whole-model bound).
"""

from __future__ import annotations

import random
import sys
import time
from collections.abc import Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from dataclasses import dataclass, field, replace
from typing import Any, Generic, Protocol, TypeVar

from agv_rl.errors import InputError, OrdersInfeasible
from agv_rl.instance import AgvId, Instance
from agv_rl.lns.anneal import TEMPERATURES, checked_temperatures
from agv_rl.lns.chains import AnnealBest, Annealing, AnnealSolution, annealed, fate
from agv_rl.lns.neighbourhoods import Context, Neighbourhood, default_neighbourhoods
from agv_rl.lns.order_moves import OrderMoves, improve_orders, orders_of
from agv_rl.result import Result
from agv_rl.schedule import Schedule
from agv_rl.solvers.submodel import (
    InstanceIndex,
    SubModel,
    SubSolution,
    Timeline,
    build_submodel,
    solve_submodel,
)
from agv_rl.timetable import earliest_timetable
from agv_rl.timetable_jit import kernel, tables_of
from agv_rl.warmstart import Evaluated, Proposal, clipped_to_windows, evaluate_proposal

IMPROVEMENT = 1e-9  # smaller objective changes are not improvements
MAX_PARALLEL = 8  # sub-models per round by default, however many workers there are
# how often, at most, the search takes what an annealing chain in flight has found so far, so
# that the history (and a log) show the search's best by then, not only when the chain ends
PEEK_S = 0.5


@dataclass(frozen=True)
class LnsSettings:
    """How the search runs; the defaults suit 100 to 500 AGVs on two cores."""

    step_time: float = 0.4  # CP-SAT's limit per sub-model, seconds
    # several limits to choose among instead, by a bandit of their own (gain per second, each
    # limit with its own adaptive size); None: step_time alone. See "Step limits" in the module
    # docstring. Not the default: (0.2, 0.4) against 0.4 alone ended at 0.9971 of its objective at
    # 30 s (factory and line-200, seeds 1-3; 0.978 to 1.011 per instance), inside the 2 to 5% that
    # one configuration varies between runs here
    step_times: tuple[float, ...] | None = None
    size: int = 16  # AGVs freed at first
    min_size: int = 4
    max_size: int = 60
    epsilon: float = 0.15  # share of steps that try a kind at random
    # CP-SAT workers per sub-model: a sub-model is small, and one worker solves more of them in
    # the same time than a portfolio does (measured on factory-200: 41 steps in 15 s against 22)
    sub_workers: int = 1
    # freed times stay within this many time units of the incumbent's (None: the whole window);
    # fewer pairs can then meet, so sub-models are smaller and many more of them fit the time
    band: int | None = 30
    # up to this many AGVs the whole model is the neighbourhood: hinted CP-SAT on it beats
    # freeing part of it (paper-21agv: 17.55 reached slower by LNS steps than by the hinted model)
    whole_model_agvs: int = 40
    # start each sub-model from the incumbent with identical freed AGVs relabelled into release
    # order (agv_rl.solvers.submodel, "Dominance"); False: the incumbent as it is, whose hint
    # the freed AGVs' release-order fixing then often cuts off (the behaviour before)
    relabel_identical: bool = True
    # hint each sub-model's order literals with their values in its start, not only the times
    hint_literals: bool = True
    # CP-SAT's probing on sub-models (None: CP-SAT's default, 2): off, a hinted 200-AGV sub-model
    # of 20 to 30 AGVs gets a solution within the step where with it (level 1 or 2) CP-SAT often
    # ends the step with none (measured: benchmarks/lns_speed.py)
    sub_probing_level: int | None = 0
    # CP-SAT's linearization on sub-models (None: its default, 1). Measured not better: 0 solves
    # fixed 20-AGV sub-models at 200 AGVs 10 to 15% faster, but in the search it ended at 1.0013
    # of the default's objective at 30 s (factory/line-200, seeds 1-2; benchmarks/lns_speed.py)
    sub_linearization_level: int | None = None
    # sub-models solved at once per round (module docstring, "Rounds"); None: one per CP-SAT
    # worker (workers // sub_workers, at most MAX_PARALLEL); 1: one step at a time. Measured on
    # 2 cores (benchmarks/lns_speed.py --proposer ppo --old '{"parallel": 1}'; factory and
    # line-200, seeds 1-5, 30 s): 2 against 1 took 1.45 times the steps per second and ended at
    # 0.9949 of its objective on average, better on 8 of 10 (0.986 to 1.003 per instance)
    parallel: int | None = None
    # keep ``parallel`` sub-models in flight, each settled as soon as it is solved (module
    # docstring, "Pipelined"), instead of in rounds that wait for their slowest sub-model.
    # Measured on 2 cores (benchmarks/lns_speed.py --proposer ppo --old '{"pipelined": false}'
    # --seeds 1 2 3; factory and line-200, 30 s): 1.275 times the steps per second, objective
    # at 30 s 0.9954 of the rounds' on average, better on 6 of 6 (0.989 to 0.998)
    pipelined: bool = True
    # an arm of order moves beside the CP-SAT kinds (agv_rl.lns.order_moves): each step tries up
    # to ``move_trials`` moves of an AGV up to ``move_reach`` places at its zone on the incumbent.
    # Measured at 30 s (ppo+lns, factory-200 seeds 2, 3, 5, line-200 seed 1, one run each): without
    # it 287.1 and 286.1 on factory 2 and 3; reach 8, drawn uniformly: 277.7, 276.8, 362.8, 130.5;
    # 32 uniformly: 272.2, 273.7, 363.4, 131.0; up to 32 and up to 128 on a scale of powers of
    # two (the kernel's draw): 274.2, 276.4, 359.6, 130.3 and 269.0, 274.6, 362.4, 129.3. With
    # against without (benchmarks/lns_speed.py --proposer ppo --old '{"order_moves": false}',
    # factory and line-200, seeds 1-5, 30 s): 0.9728 of the objective, better on 10 of 10
    order_moves: bool = True
    move_trials: int = 4000
    move_reach: int = 128
    # a first step of simulated annealing on the start's orders (agv_rl.lns.anneal) for this share
    # of the time left, in the pool beside the sub-models (with one worker, before them); what it
    # ends at becomes the incumbent when it is better. 0: none. Needs numba, as the moves do.
    # Measured at 30 s (ppo+lns, factory and line-200, seeds 1-5, one run each, ratio to the
    # objective without it): share 0.5 0.9929 (better on 7 of 10), 0.8 0.9898 (8 of 10), 1.0
    # 0.9904 (9 of 10); factory seeds 2 and 3 (not rerun without it: against the sixth run's
    # 271.0 and 277.3) to 265.5 and 267.9 with 0.8
    anneal_share: float = 0.8
    # annealing runs at once, each with its own seed and in its own pool thread (the pool has
    # as many, and solves no sub-models until they end; with one worker, one chain); the best is
    # taken, and so is each chain's best so far when it beats the incumbent (PEEK_S). Measured
    # at 30 s (benchmarks/lns_speed.py --proposer ppo, factory and line-200, seeds 1-5, one
    # process each): from the same start, 2 chains against 1 ended at 1.0002 of its objective,
    # better on 5 of 10 (0.990 to 1.010); with the second from the other start (below), 0.9979,
    # better on 5 of 10 (0.972 on factory seed 2, where annealing from FCFS ends lower; 1.015 on
    # line seed 1; --old '{"anneal_chains": 1}' --new '{"anneal_chains": 2}'); a third from
    # Smith's rule (anneal_rule_start) against two, 0.9968, better on 5 of 10 (0.980 on factory
    # seed 2, 0.988 on seed 4, where Smith's start anneals lowest; 1.0041 at worst, line seed 4;
    # --old '{"anneal_chains": 2}' --new '{}'), 1.0013 at 10 s. Three since the fifteenth stop
    anneal_chains: int = 3
    # above this many AGVs, one chain: a move costs more there and a run is far from done in 30 s,
    # so a third of the moves each is worth less than three starts. At 500 AGVs (factory and line
    # seeds 1-3, Smith's start, 30 s, a throwaway) three chains ended worse than one on 6 of 6:
    # by 0.9%, 0.8% and 0.1% on factory, 0.05%, 0.06% and 0.25% on line; at 200 three are better
    # (above). 300 lies between the sizes measured, and was not measured itself
    anneal_chains_agvs: int = 300
    # the second chain anneals from the other start, where there is one that keeps the windows:
    # the proposal when the search starts from its fallback (rule:fcfs), else that fallback. On
    # factory-200 seed 2, 500,000 moves of annealing alone (4 seeds each) ended at 258.98 on
    # average from FCFS's start and at 264.78 from the policy's (seed 1: 405.6 and 399.5)
    anneal_other_start: bool = True
    # the third chain anneals from this proposer's rollout, made in its own thread (Smith's rule
    # under the ranked guard: 0.1 to 0.5 s at 200 AGVs), when it keeps the windows; None: from
    # the search's start. A third chain shares 2 cores with the other two
    anneal_rule_start: str | None = "rule:weighted_shortest@rankguard"
    # its temperatures, first and last, as shares of the start's mean cost per AGV
    anneal_temperatures: tuple[float, float] = TEMPERATURES

    @property
    def limits(self) -> tuple[float, ...]:
        """The step limits the search chooses among (``step_time`` alone unless ``step_times``)."""
        return self.step_times or (self.step_time,)

    def sub_models_per_round(self, workers: int) -> int:
        """How many sub-models a round solves at once with ``workers`` CP-SAT workers."""
        if self.parallel is not None:
            return self.parallel
        return max(1, min(MAX_PARALLEL, workers // self.sub_workers))

    @property
    def sub_parameters(self) -> dict[str, int]:
        """The CP-SAT parameters these settings set on every sub-model."""
        chosen = {
            "cp_model_probing_level": self.sub_probing_level,
            "linearization_level": self.sub_linearization_level,
        }
        return {name: value for name, value in chosen.items() if value is not None}

    def __post_init__(self) -> None:
        if not self.step_time > 0:
            raise InputError("step_time", self.step_time, "must be a positive number of seconds")
        if self.step_times is not None and (
            not self.step_times or not all(isinstance(t, int | float) and t > 0 for t in self.step_times)
        ):
            raise InputError("step_times", self.step_times, "must be positive numbers of seconds, or None")
        if self.step_times is not None:  # a list (from JSON) as a tuple: the settings stay hashable
            object.__setattr__(self, "step_times", tuple(float(t) for t in self.step_times))
        if not 1 <= self.min_size <= self.size <= self.max_size:
            raise InputError("size", self.size, "needs 1 <= min_size <= size <= max_size")
        if self.band is not None and self.band < 0:
            raise InputError("band", self.band, "must be a non-negative number of time units, or None")
        if self.sub_workers < 1:
            raise InputError("sub_workers", self.sub_workers, "must be at least 1")
        if self.parallel is not None and (
            isinstance(self.parallel, bool) or not isinstance(self.parallel, int) or self.parallel < 1
        ):
            raise InputError("parallel", self.parallel, "must be a whole number >= 1, or None")
        for name in ("sub_probing_level", "sub_linearization_level"):
            value = getattr(self, name)
            if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 0):
                raise InputError(name, value, "must be a whole number >= 0, or None for CP-SAT's default")
        if not 0 <= self.epsilon <= 1:
            raise InputError("epsilon", self.epsilon, "must lie between 0 and 1")
        for name in ("move_trials", "move_reach", "anneal_chains", "anneal_chains_agvs"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise InputError(name, value, "must be a whole number >= 1")
        if not isinstance(self.anneal_other_start, bool):
            raise InputError("anneal_other_start", self.anneal_other_start, "must be true or false")
        if self.anneal_rule_start is not None:
            from agv_rl.proposers import ProposerSpec

            try:
                ProposerSpec.parse(self.anneal_rule_start)
            except InputError as error:
                raise InputError("anneal_rule_start", self.anneal_rule_start, error.problem) from None
        share = self.anneal_share
        if isinstance(share, bool) or not isinstance(share, int | float) or not 0 <= share <= 1:
            raise InputError("anneal_share", share, "must lie between 0 and 1")
        # a list (from JSON) as a tuple: the settings stay hashable
        object.__setattr__(
            self, "anneal_temperatures", checked_temperatures("anneal_temperatures", self.anneal_temperatures)
        )

    def kinds(self) -> tuple[Neighbourhood, ...]:
        """The arms a search with these settings chooses among by default."""
        moves: tuple[Neighbourhood, ...] = (OrderMoves(),) if self.order_moves else ()
        return (*moves, *default_neighbourhoods())


@dataclass
class KindStats:
    tries: int = 0
    improvements: int = 0
    gain: float = 0.0  # objective gained in total
    seconds: float = 0.0  # building, solving and checking its sub-models
    build_s: float = 0.0
    solve_s: float = 0.0
    literals: int = 0
    forced_keys: int = 0

    def record(self, gain: float, seconds: float) -> None:
        """One more try of this arm, which took ``seconds`` and gained ``gain`` (0: none)."""
        self.tries += 1
        self.seconds += seconds
        if gain > 0:
            self.improvements += 1
            self.gain += gain

    @property
    def rate(self) -> float:
        """Improvement per second: the bandit's estimate of this kind's value."""
        return self.gain / self.seconds if self.seconds > 0 else 0.0

    def to_dict(self) -> dict[str, Any]:
        tries = max(1, self.tries)
        return {
            "tries": self.tries,
            "improvements": self.improvements,
            "gain": self.gain,
            "seconds": round(self.seconds, 4),
            "gain_per_s": self.rate,
            "mean_build_s": round(self.build_s / tries, 5),
            "mean_solve_s": round(self.solve_s / tries, 5),
            "mean_literals": self.literals / tries,
            "mean_forced_keys": self.forced_keys / tries,
        }


class Named(Protocol):
    @property
    def name(self) -> str: ...


Arm = TypeVar("Arm", bound=Named)


@dataclass(frozen=True)
class StepLimit:
    """CP-SAT's time limit for one sub-model, as a bandit arm (``LnsSettings.step_times``)."""

    seconds: float

    @property
    def name(self) -> str:
        return f"{self.seconds:g}s"


class Bandit(Generic[Arm]):
    """Epsilon-greedy over arms (neighbourhood kinds, step limits), by improvement per second;
    untried arms first."""

    def __init__(self, kinds: Sequence[Arm], epsilon: float, rng: random.Random) -> None:
        self.kinds = list(kinds)
        self.epsilon = epsilon
        self.rng = rng
        self.stats = {kind.name: KindStats() for kind in kinds}

    def pick(self, exclude: frozenset[str] = frozenset()) -> Arm | None:
        """The next arm, none of ``exclude`` (names); None if no other is left."""
        kinds = [kind for kind in self.kinds if kind.name not in exclude]
        if not kinds:
            return None
        untried = [kind for kind in kinds if self.stats[kind.name].tries == 0]
        if untried:
            return untried[0]
        if self.rng.random() < self.epsilon:
            return self.rng.choice(kinds)
        return max(kinds, key=lambda kind: (self.stats[kind.name].rate, self.rng.random()))


@dataclass
class _Step:
    """One sub-model of a round, solving in the pool."""

    kind: Neighbourhood
    freed: list[AgvId]
    sub: SubModel | None  # None for order moves
    began: float  # perf_counter() when its neighbourhood was chosen
    future: Future[SubSolution]
    limit: StepLimit
    so_far: AnnealBest | None = None  # an annealing chain's best so far
    solution: SubSolution = field(init=False)


def _moved(base: Schedule, moved: Schedule | None) -> list[AgvId]:
    """The AGVs with any time in ``moved`` other than in ``base``."""
    if moved is None:
        return []
    return [
        agv.id
        for agv in base.instance.agvs
        if any(
            base.enter[key] != moved.enter[key] or base.leave[key] != moved.leave[key]
            for key in ((agv.id, zone) for zone in agv.route)
        )
    ]


@dataclass(frozen=True)
class _MovesSolution(SubSolution):
    trials: int = 0  # order moves tried


def _moves(instance: Instance, incumbent: Schedule, trials: int, reach: int, seed: int) -> _MovesSolution:
    """One step of order moves, as a sub-solution (``feasible`` when a move was kept); it stops
    early once half its moves in a row kept none."""
    began = time.perf_counter()
    patience = trials // 2 + 1
    outcome = improve_orders(instance, incumbent, trials=trials, reach=reach, patience=patience, seed=seed)
    schedule = outcome.schedule if outcome.kept else None
    status = "feasible" if outcome.kept else "unknown"
    return _MovesSolution(status, schedule, time.perf_counter() - began, outcome.trials)


def _objective_of(solution: SubSolution) -> float:
    return solution.schedule.objective if solution.schedule is not None else float("inf")


@dataclass
class _Search:
    instance: Instance
    incumbent: Schedule
    confidence: Any
    settings: LnsSettings
    workers: int
    seed: int
    deadline: float
    started: float
    offset: float  # seconds spent before the search (proposing), for the history's clock
    history: list[tuple[float, float]] = field(default_factory=list)
    steps: int = 0
    rejected_invalid: int = 0  # sub-solutions our validator refused (a bug if ever > 0)
    accept_s: float = 0.0  # earliest timetables, validation and re-indexing after improvements
    merged: int = 0  # improvements merged into an incumbent newer than the one they were built on
    log: bool = False  # one line on stderr per new incumbent
    anneal: dict[str, Any] | None = None  # the annealing step's figures, once it settled
    other_start: Schedule | None = None  # the start not taken (LnsSettings.anneal_other_start)

    def run(self, kinds: Sequence[Neighbourhood]) -> tuple[Bandit[Neighbourhood], Bandit[StepLimit] | None]:
        rng = random.Random(self.seed)
        index = InstanceIndex.of(self.instance)
        context = Context(self.instance, self.incumbent, self.confidence)
        bandit = Bandit([k for k in kinds if k.available(context)], self.settings.epsilon, rng)
        parallel = self.settings.sub_models_per_round(self.workers)
        # the sub-models at once share the workers (at least one each)
        workers = max(1, min(self.settings.sub_workers, self.workers // parallel))
        loop = _Loop(self, bandit, index, rng, parallel, workers, context)
        with ThreadPoolExecutor(max_workers=max(parallel, loop.anneal_chains)) as pool:
            if self.settings.pipelined and parallel > 1:
                loop.pipelined(pool)
            else:
                loop.rounds(pool)
        return bandit, loop.limits

    def settle(self, step: _Step, bandit: Bandit[Neighbourhood], base: Schedule) -> float:
        """Take ``step``'s solution if it improves the incumbent: directly when it was built on
        the incumbent, else merged into it (``base``: what it was built on); its gain. A step's
        seconds run from its build to its settling, so a kind is charged the wall time it took."""
        accepting = time.perf_counter()
        if isinstance(step.solution, AnnealSolution):
            return self._annealing_settled(step, base, accepting)
        if self.incumbent is base:
            gain = self._accept(step.solution.schedule)
        else:
            freed = step.freed if step.sub is not None else _moved(base, step.solution.schedule)
            gain = self._merge(freed, step.solution.schedule, base)
        self.steps += 1
        stats = bandit.stats[step.kind.name]
        stats.solve_s += step.solution.seconds
        if step.sub is not None:
            stats.build_s += step.sub.stats.build_s
            stats.literals += step.sub.stats.literals
            stats.forced_keys += step.sub.stats.forced_keys
        stats.record(gain, time.perf_counter() - step.began)
        self.accept_s += time.perf_counter() - accepting
        return gain

    def _annealing_settled(self, step: _Step, base: Schedule, accepting: float) -> float:
        """The annealing step replaces the incumbent when it ended better than it, however far the
        sub-models took the incumbent meanwhile (it changed most orders: a merge would not hold)."""
        solution = step.solution
        assert isinstance(solution, AnnealSolution)
        gain = self._accept(solution.schedule)
        early = step.so_far.taken if step.so_far is not None else 0
        self.steps += 1
        self.accept_s += time.perf_counter() - accepting
        ended = _objective_of(solution) if solution.schedule is not None else solution.start
        if self.log:
            print(
                f"lns annealing: {solution.trials} moves in {solution.seconds:.1f} s "
                f"from {solution.start:.4f}, ended at {ended:.4f} ({fate(gain, early)})",
                file=sys.stderr,
            )
        before = self.anneal or {
            "chains": 0,
            "seconds": 0.0,
            "trials": 0,
            "accepted": 0,
            "from": base.objective,
            "starts": [],
            "ended": ended,
        }
        self.anneal = {  # over every chain so far: the longest, the sums, the best
            "chains": before["chains"] + 1,
            "seconds": max(before["seconds"], round(solution.seconds, 4)),
            "trials": before["trials"] + solution.trials,
            "accepted": before["accepted"] + solution.accepted,
            "from": before["from"],  # the incumbent when the first chain settled
            "starts": [*before["starts"], solution.start],  # what each chain started from
            "ended": min(before["ended"], ended),
            "taken": gain > 0 or early > 0 or bool(before.get("taken")),
            "taken_early": before.get("taken_early", 0) + early,  # best-so-far takes (PEEK_S)
        }
        return gain

    def take_annealed_so_far(self, so_far: AnnealBest) -> float:
        """The gain of taking what an annealing chain in flight has found so far, when our
        validator accepts it and it beats the incumbent; else 0."""
        objective, visits = so_far.latest()
        if visits is None or objective >= self.incumbent.objective - IMPROVEMENT:
            return 0.0
        offsets = tables_of(self.instance).ordered_visits(self.incumbent.zone_orders)[0]
        gain = self._accept_orders(orders_of(self.instance, offsets, visits))
        if gain > 0:
            so_far.taken += 1
        return gain

    def _accept(self, candidate: Schedule | None) -> float:
        """The gain if ``candidate``'s earliest timetable is valid and better, else 0."""
        if candidate is None or candidate.objective >= self.incumbent.objective - IMPROVEMENT:
            return 0.0
        return self._accept_orders(candidate.zone_orders, candidate)

    def _accept_orders(
        self, orders: Mapping[str, Sequence[AgvId]], candidate: Schedule | None = None
    ) -> float:
        """The gain if the earliest timetable of ``orders`` is valid and better, else 0; where the
        reference finds the orders infeasible, ``candidate``'s own times are judged instead (with
        none, the orders count as invalid: a kernel and the reference disagreed)."""
        try:  # the same orders, every AGV as early as they allow (never later than candidate)
            shifted = earliest_timetable(self.instance, orders)
        except OrdersInfeasible:
            if candidate is None:
                self.rejected_invalid += 1
                return 0.0
            shifted = candidate
        if shifted.violations():
            self.rejected_invalid += 1
            return 0.0
        gain = self.incumbent.objective - shifted.objective
        if gain <= IMPROVEMENT:
            return 0.0
        return self._take(shifted, gain)

    def _merge(self, freed: list[AgvId], candidate: Schedule | None, base: Schedule) -> float:
        """The gain of giving ``freed`` their times in ``candidate`` (a sub-solution around
        ``base``) within the current incumbent, if the earliest timetable of the orders that
        follow is valid and better; else 0 (a merge that fails is no bug: the two
        neighbourhoods interacted)."""
        if candidate is None or candidate.objective >= base.objective - IMPROVEMENT:
            return 0.0
        enter, leave = dict(self.incumbent.enter), dict(self.incumbent.leave)
        for agv_id in freed:
            for zone in self.instance.agv_by_id[agv_id].route:
                enter[(agv_id, zone)] = candidate.enter[(agv_id, zone)]
                leave[(agv_id, zone)] = candidate.leave[(agv_id, zone)]
        merged = Schedule(self.instance, enter, leave, "feasible")
        try:
            shifted = earliest_timetable(self.instance, merged.zone_orders)
        except OrdersInfeasible:
            return 0.0
        gain = self.incumbent.objective - shifted.objective
        if gain <= IMPROVEMENT or shifted.violations():
            return 0.0
        self.merged += 1
        return self._take(shifted, gain)

    def _take(self, better: Schedule, gain: float) -> float:
        """Make the validated, ``gain`` better ``better`` the incumbent, on the history's clock."""
        self.incumbent = better
        at = self.offset + time.perf_counter() - self.started
        self.history.append((at, better.objective))
        if self.log:
            print(
                f"lns {at:8.2f} s  objective {better.objective:.4f}  step {self.steps + 1}", file=sys.stderr
            )
        return gain


@dataclass
class _Loop:
    """The search's two ways to keep the pool busy: in rounds, or pipelined (module docstring)."""

    search: _Search
    bandit: Bandit[Neighbourhood]
    index: InstanceIndex
    rng: random.Random
    parallel: int
    workers: int
    context: Context
    sizes: dict[StepLimit, int] = field(init=False)  # AGVs to free next, per step limit (_resize)
    # chooses among several step limits (LnsSettings.step_times); None: there is one
    limits: Bandit[StepLimit] | None = field(init=False, default=None)
    timeline: Timeline | None = field(init=False, default=None)  # of the incumbent, once needed
    in_flight: dict[Future[SubSolution], tuple[_Step, Schedule]] = field(init=False, default_factory=dict)
    move_rate: float | None = field(init=False, default=None)  # order moves tried per second
    moves_in_flight: bool = field(init=False, default=False)
    anneal_chains: int = field(init=False)  # annealing chains of this run
    anneal_until: float | None = field(init=False, default=None)  # when they end, once launched
    anneal_launched: int = field(init=False, default=0)
    peeked: float = field(init=False, default=0.0)  # when annealing chains were last looked at

    def __post_init__(self) -> None:
        settings = self.search.settings
        annealing = settings.anneal_share > 0 and kernel() is not None
        # every chain at once, sharing the cores a while; with one thread, one (it holds the pool)
        many = self.parallel > 1 and len(self.search.instance.agvs) <= settings.anneal_chains_agvs
        chains = settings.anneal_chains if many else 1
        self.anneal_chains = chains if annealing else 0
        size = min(self.search.settings.size, len(self.search.instance.agvs))
        arms = [StepLimit(seconds) for seconds in self.search.settings.limits]
        self.sizes = dict.fromkeys(arms, size)
        if len(arms) > 1:  # one limit draws nothing from the rng: runs as before step_times
            self.limits = Bandit(arms, self.search.settings.epsilon, self.rng)

    @property
    def anneal_pending(self) -> int:
        """Annealing chains still to be launched."""
        return self.anneal_chains - self.anneal_launched

    def _time_left(self) -> bool:
        return bool(self.bandit.kinds) and time.perf_counter() < self.search.deadline - 0.02

    def rounds(self, pool: ThreadPoolExecutor) -> None:
        """Each round frees ``parallel`` disjoint neighbourhoods of one incumbent, waits for all
        their sub-models, accepts the best and merges the others."""
        while self._time_left():
            base = self.search.incumbent
            steps: list[_Step] = []
            taken: set[AgvId] = set()
            for _ in range(max(self.parallel, self.anneal_pending)):
                step = self._launch(pool, taken, first=not steps)
                if step is not None:
                    steps.append(step)
                    taken.update(step.freed)
            for step in steps:
                step.solution = self._result_of(step, steps)
            for step in sorted(steps, key=lambda step: _objective_of(step.solution)):
                self._settled(step, base)

    def pipelined(self, pool: ThreadPoolExecutor) -> None:
        """``parallel`` sub-models always in flight: each one settled as soon as it is solved
        (merged when the incumbent moved on since it was built) and replaced at once, so no
        worker waits for the slowest of a round."""
        while True:
            while (len(self.in_flight) < self.parallel or self.anneal_pending) and self._time_left():
                taken = {agv for step, _ in self.in_flight.values() for agv in step.freed}
                step = self._launch(pool, taken, first=not self.in_flight)
                if step is None:
                    break
                self.in_flight[step.future] = (step, self.search.incumbent)
            if not self.in_flight:
                return
            flying = [step for step, _ in self.in_flight.values()]
            timeout = PEEK_S if any(step.so_far is not None for step in flying) else None
            done, _ = wait(self.in_flight, timeout=timeout, return_when=FIRST_COMPLETED)
            self._take_annealed_so_far(flying)
            # solved together: the best first, as a round settles them
            finished = [self.in_flight.pop(future) for future in done]
            for step, _ in finished:
                step.solution = step.future.result()
            for step, base in sorted(finished, key=lambda pair: _objective_of(pair[0].solution)):
                self._settled(step, base)

    def _result_of(self, step: _Step, steps: list[_Step]) -> SubSolution:
        """``step``'s solution, once solved; meanwhile what annealing chains have so far."""
        while True:
            try:
                return step.future.result(timeout=PEEK_S if step.so_far is not None else None)
            except TimeoutError:
                self._take_annealed_so_far(steps)

    def _take_annealed_so_far(self, steps: list[_Step]) -> None:
        """Take the best so far of the annealing chains among ``steps`` that beats the incumbent,
        at most every PEEK_S."""
        now = time.perf_counter()
        if now - self.peeked < PEEK_S:
            return
        self.peeked = now
        for step in steps:
            if step.so_far is not None and self.search.take_annealed_so_far(step.so_far) > 0:
                self.context = Context(self.search.instance, self.search.incumbent, self.search.confidence)
                self.timeline = None

    def _launch(self, pool: ThreadPoolExecutor, taken: set[AgvId], first: bool) -> _Step | None:
        """Build and submit one sub-model around the incumbent, its freed AGVs outside ``taken``
        (None when fewer than ``min_size`` are left, unless it is the ``first``)."""
        search, settings = self.search, self.search.settings
        if self.anneal_pending:
            return self._launch_anneal(pool)
        kind = self.bandit.pick(exclude=self._moving())
        if kind is None:
            return None
        if isinstance(kind, OrderMoves):
            return self._launch_moves(pool, kind)
        limit = self.limits.pick() if self.limits is not None else next(iter(self.sizes))
        began = time.perf_counter()
        freed = [agv for agv in kind.choose(self.context, self.sizes[limit], self.rng) if agv not in taken]
        if not first and len(freed) < settings.min_size:
            return None
        if self.timeline is None:
            self.timeline = Timeline.of(self.index, search.incumbent)
        sub = build_submodel(
            self.index,
            search.incumbent,
            freed,
            band=settings.band,
            timeline=self.timeline,
            relabel=settings.relabel_identical,
        )
        left = search.deadline - time.perf_counter()
        future = pool.submit(
            solve_submodel,
            sub,
            search.incumbent,
            time_limit=min(limit.seconds, max(0.01, left)),
            workers=self.workers,
            seed=self.rng.randrange(2**31),
            parameters=settings.sub_parameters,
            hint_literals=settings.hint_literals,
        )
        return _Step(kind, freed, sub, began, future, limit)

    def _moving(self) -> frozenset[str]:
        """The arm of order moves while one of its steps is in flight (one at a time: two on the
        same incumbent would mostly find the same moves)."""
        return frozenset({OrderMoves.name}) if self.moves_in_flight else frozenset()

    def _launch_moves(self, pool: ThreadPoolExecutor, kind: Neighbourhood) -> _Step:
        """Submit one step of order moves on the incumbent; as many moves as the time left
        allows at the rate measured so far, at most ``move_trials``."""
        search, settings = self.search, self.search.settings
        trials = settings.move_trials
        if self.move_rate is not None:
            left = search.deadline - time.perf_counter()
            trials = max(1, min(trials, int(self.move_rate * left)))
        future = pool.submit(
            _moves, search.instance, search.incumbent, trials, settings.move_reach, self.rng.randrange(2**31)
        )
        self.moves_in_flight = True
        return _Step(kind, [], None, time.perf_counter(), future, StepLimit(0.0))

    def _launch_anneal(self, pool: ThreadPoolExecutor) -> _Step:
        """Submit an annealing chain on the incumbent; every chain ends after the share of the
        time left when the first was launched."""
        search, settings = self.search, self.search.settings
        now = time.perf_counter()
        if self.anneal_until is None:
            self.anneal_until = now + settings.anneal_share * (search.deadline - now)
        seconds = max(0.01, self.anneal_until - now)
        start, rule = search.incumbent, None
        if self.anneal_launched == 1 and settings.anneal_other_start and search.other_start is not None:
            start = search.other_start
        elif self.anneal_launched == 2:
            rule = settings.anneal_rule_start
        self.anneal_launched += 1
        so_far = AnnealBest()
        future = pool.submit(
            annealed, search.instance, start, seconds, settings, self.rng.randrange(2**31), so_far, rule
        )
        return _Step(Annealing(), [], None, time.perf_counter(), future, StepLimit(seconds), so_far)

    def _settled(self, step: _Step, base: Schedule) -> None:
        search = self.search
        gain = search.settle(step, self.bandit, base)
        if gain > 0:
            self.context = Context(search.instance, search.incumbent, search.confidence)
            self.timeline = None
        if isinstance(step.solution, AnnealSolution):
            return
        if isinstance(step.solution, _MovesSolution):  # no limit, no size; its rate bounds the next
            self.moves_in_flight = False
            self.move_rate = step.solution.trials / max(1e-6, step.solution.seconds)
            return
        if self.limits is not None:
            self.limits.stats[step.limit.name].record(gain, time.perf_counter() - step.began)
        self._resize(step.limit, step.solution.status, step.solution.seconds)

    def _resize(self, limit: StepLimit, status: str, seconds: float) -> None:
        """Grow the neighbourhood while sub-models are proved optimal well within the step
        limit; shrink it when one is not."""
        settings = self.search.settings
        cap = min(settings.max_size, len(self.search.instance.agvs))
        if status == "optimal" and seconds < 0.5 * limit.seconds:
            self.sizes[limit] = min(cap, self.sizes[limit] + 2)
        elif status != "optimal":
            self.sizes[limit] = max(settings.min_size, self.sizes[limit] - 3)


def solve_lns(
    instance: Instance,
    proposal: Proposal,
    *,
    time_limit: float = 10.0,
    workers: int = 2,
    seed: int = 0,
    settings: LnsSettings | None = None,
    kinds: Sequence[Neighbourhood] | None = None,
    formulation: str = "tight",
    log: bool = False,
) -> Result:
    """LNS from ``proposal``'s timetable for ``time_limit`` seconds; a validated Result.

    The incumbent is the better of the proposal and its ``fallback`` (a quicker proposal made
    first, whose timetable the history records at the time it was ready). A proposal that breaks
    the windows cannot be an incumbent: when neither keeps them, the whole model, hinted with the
    proposal, searches for a first timetable (up to half the time), and the LNS goes on from
    there. An instance of at most ``settings.whole_model_agvs`` AGVs is one neighbourhood: the
    whole model is solved, hinted with the incumbent, for the whole time (it may prove optimality).
    ``log``: CP-SAT's own log on whole-model solves, and a line on stderr per new incumbent.
    """
    from agv_rl.solvers.cpsat import solve_cpsat

    if not time_limit > 0:
        raise InputError("time_limit", time_limit, "must be a positive number of seconds")
    if workers < 1:
        raise InputError("workers", workers, "must be at least 1")
    settings = settings or LnsSettings()
    started = time.perf_counter()
    deadline = started + time_limit
    offset = proposal.seconds
    start = _Start.of(instance, proposal, started)
    options = {"workers": workers, "seed": seed, "formulation": formulation, "log": log}
    if len(instance.agvs) <= settings.whole_model_agvs:
        return _whole_model(instance, proposal, start, started, deadline, options)
    incumbent, history = start.incumbent, list(start.history)
    if incumbent is None:
        repair = solve_cpsat(
            instance,
            time_limit=max(0.05, time_limit / 2),
            hint=clipped_to_windows(start.evaluated.schedule),
            **options,
        ).checked()
        start.info["repair"] = {
            "status": repair.status,
            "objective": repair.objective,
            "runtime_s": repair.runtime,
        }
        if repair.schedule is None:
            return repair.with_info(lns={"start": start.info, "steps": 0})
        incumbent = repair.schedule
        history += [(offset + s, v) for s, v in repair.history]
    search = _Search(
        instance,
        incumbent,
        proposal.confidence,
        settings,
        workers,
        seed,
        deadline,
        started,
        offset,
        log=log,
        other_start=start.other,
    )
    search.history = history
    if log:
        print(
            f"lns {offset:8.2f} s  objective {incumbent.objective:.4f}  start ({start.info['from']})",
            file=sys.stderr,
        )
    bandit, limits = search.run(kinds if kinds is not None else settings.kinds())
    if log:
        print(
            f"lns done: {search.steps} steps, {len(search.history) - 1} improvements, "
            f"objective {search.incumbent.objective:.4f}",
            file=sys.stderr,
        )
    return _result(search, bandit, limits, proposal, start, time.perf_counter() - started)


@dataclass
class _Start:
    """Where the search starts: the better valid one of the proposal and its fallback."""

    evaluated: Evaluated  # the proposal's own earliest timetable
    incumbent: Schedule | None
    history: list[tuple[float, float]]  # when each start was ready, as validated timetables
    info: dict[str, Any]
    other: Schedule | None = None  # the valid start not taken (the proposal or its fallback)

    @classmethod
    def of(cls, instance: Instance, proposal: Proposal, started: float) -> _Start:
        evaluated = evaluate_proposal(instance, proposal)
        info: dict[str, Any] = {
            "objective": evaluated.objective,
            "window_violations": evaluated.window_violations,
        }
        incumbent, history, other = None, [], None
        quick = proposal.fallback
        if quick is not None:
            fallback = evaluate_proposal(instance, quick)
            info["fallback"] = {"source": quick.source, "objective": fallback.objective, "s": quick.seconds}
            if fallback.objective is not None:
                incumbent = fallback.schedule
                history.append((quick.seconds, fallback.objective))
        if evaluated.objective is not None:
            if incumbent is None or evaluated.objective < incumbent.objective - IMPROVEMENT:
                other, incumbent = incumbent, evaluated.schedule
                history.append((proposal.seconds + time.perf_counter() - started, evaluated.objective))
            else:
                other = evaluated.schedule
        info["from"] = (
            "none" if incumbent is None else ("proposal" if incumbent is evaluated.schedule else "fallback")
        )
        return cls(evaluated, incumbent, history, info, other)


def _whole_model(
    instance: Instance,
    proposal: Proposal,
    start: _Start,
    started: float,
    deadline: float,
    options: dict[str, Any],
) -> Result:
    """A small instance's one neighbourhood, the whole model, hinted as ``solve_warm`` hints."""
    from agv_rl.warmstart import solve_warm

    hint = proposal
    if start.info["from"] == "fallback" and proposal.fallback is not None:
        hint = proposal.fallback
    # solve_warm's history counts from the hint's seconds: everything before it, on one clock
    hint = replace(hint, seconds=proposal.seconds + time.perf_counter() - started)
    left = max(0.05, deadline - time.perf_counter())
    result = solve_warm(instance, hint, mode="hint", time_limit=left, **options)
    history = list(start.history)
    for at, objective in result.history:
        if not history or objective < history[-1][1] - IMPROVEMENT:
            history.append((at, objective))
    solver = f"lns+{proposal.source}"
    warm = dict(
        result.info.get("warm_start", {}),
        mode="lns",
        source=proposal.source,
        propose_cut_after=proposal.cut_after,
    )
    schedule = result.schedule.with_status(result.status, solver=solver) if result.schedule else None
    return replace(
        result,
        solver=solver,
        schedule=schedule,
        runtime=proposal.seconds + time.perf_counter() - started,
        history=tuple(history),
        info={
            **result.info,
            "lns": {"start": start.info, "whole_model": True, "steps": 0},
            "warm_start": warm,
        },
    ).checked()


def _result(
    search: _Search,
    bandit: Bandit[Neighbourhood],
    limits: Bandit[StepLimit] | None,
    proposal: Proposal,
    start: _Start,
    runtime: float,
) -> Result:
    best = search.incumbent
    history = search.history
    lns = {
        "start": start.info,
        "steps": search.steps,
        "improvements": len(history) - 1,
        "rejected_invalid": search.rejected_invalid,
        "parallel": search.settings.sub_models_per_round(search.workers),
        "merged": search.merged,
        "accept_s": round(search.accept_s, 4),
        "kinds": {name: stats.to_dict() for name, stats in bandit.stats.items()},
    }
    if search.anneal is not None:
        lns["anneal"] = search.anneal
    if limits is not None:
        lns["step_limits"] = {
            name: {"tries": st.tries, "improvements": st.improvements, "gain": st.gain, "gain_per_s": st.rate}
            for name, st in limits.stats.items()
        }
    warm = {
        "source": proposal.source,
        "mode": "lns",
        "objective": start.evaluated.objective,
        "propose_s": proposal.seconds,
        "propose_cut_after": proposal.cut_after,
        "first_objective": history[0][1] if history else None,
        "first_s": history[0][0] if history else None,
        "final_objective": best.objective,
        "final_s": history[-1][0] if history else None,
    }
    return Result(
        status="feasible",
        solver=f"lns+{proposal.source}",
        runtime=proposal.seconds + runtime,
        objective=best.objective,
        schedule=best.with_status("feasible", solver=f"lns+{proposal.source}"),
        history=tuple(history),
        info={"lns": lns, "warm_start": warm},
    ).checked()
