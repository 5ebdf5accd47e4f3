"""OR-Tools CP-SAT backend for both formulations, with hints and fixed orders.

``paper`` translates the paper's sparse :class:`LinearModel` row by row (big-M included);
``tight`` builds :class:`TightFormulation`. Both expose the same time variables and an order
literal per (first, second, zone), which is all that hints, fixings and decoding need.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import replace
from itertools import combinations
from typing import Any

from ortools.sat.python import cp_model

from agv_rl.errors import InputError
from agv_rl.formulations.paper import before_var, build_paper_model, enter_var, leave_var, paper_values
from agv_rl.formulations.tight import TightFormulation, in_dominance_order
from agv_rl.instance import AgvId, Instance, OrderPair
from agv_rl.result import InvalidSolverOutput, Result
from agv_rl.schedule import Schedule

FORMULATIONS = ("tight", "paper")
_STATUS = {
    cp_model.OPTIMAL: "optimal",
    cp_model.FEASIBLE: "feasible",
    cp_model.INFEASIBLE: "infeasible",
    cp_model.UNKNOWN: "unknown",
    cp_model.MODEL_INVALID: "unknown",
}
# Above this common denominator the objective is left to CP-SAT's floating-point scaling.
_MAX_SCALE = 10**9
# the least search CP-SAT gets when building the model used up the time limit (it can still
# take up a hint then, or prove a small model); the whole run overruns the limit by this at most
MIN_SEARCH_S = 0.2


class _PaperModel:
    """The paper's LinearModel on CP-SAT: variables by label, rows as linear constraints."""

    def __init__(self, instance: Instance, model: cp_model.CpModel) -> None:
        self.instance = instance
        self.linear = build_paper_model(instance)
        self.vars = {
            name: model.new_int_var(v.lower, v.upper, name) for name, v in self.linear.variables.items()
        }
        for row in self.linear.constraints:
            expression = sum(coef * self.vars[name] for name, coef in row.terms)
            if row.sense == "==":
                model.add(expression == row.rhs)
            elif row.sense == ">=":
                model.add(expression >= row.rhs)
            else:
                model.add(expression <= row.rhs)
        self.enter = {(a.id, z): self.vars[enter_var(a.id, z)] for a in instance.agvs for z in a.route}
        self.leave = {(a.id, z): self.vars[leave_var(a.id, z)] for a in instance.agvs for z in a.route}

    def before(self, first: AgvId, second: AgvId, zone: str) -> Any:
        return self.vars[before_var(first, second, zone)]

    def hints(self, hint: Schedule) -> Iterable[tuple[Any, int]]:
        """Every variable of the model, valued from the timetable."""
        values = paper_values(self.instance, hint)
        return ((variable, values[name]) for name, variable in self.vars.items())


class _TightModel:
    def __init__(
        self, instance: Instance, model: cp_model.CpModel, dominance: bool = True, exempt: Iterable[Any] = ()
    ) -> None:
        self.exempt = frozenset(exempt)
        self.formulation = TightFormulation(instance, model, dominance, self.exempt).build()
        self.enter = self.formulation.enter
        self.leave = self.formulation.leave

    def before(self, first: AgvId, second: AgvId, zone: str) -> Any:
        return self.formulation.before(first, second, zone)

    def hints(self, hint: Schedule) -> Iterable[tuple[Any, int]]:
        """Every variable of the model: times, stays, and each merged order literal once.

        With the dominance fixing on, identical AGVs' trajectories (those no fixing names) are
        first handed out in release order; otherwise a good hint that has two of them the other
        way round would contradict the model and be lost.
        """
        if self.formulation.dominance:
            hint = in_dominance_order(hint, self.exempt)
        for key, variable in self.enter.items():
            yield variable, hint.enter[key]
        for key, variable in self.leave.items():
            yield variable, hint.leave[key]
        for key, variable in self.formulation.stay.items():
            yield variable, hint.leave[key] - hint.enter[key]
        seen: set[int] = set()
        for zone, order in hint.zone_orders.items():
            for first, second in combinations(order, 2):
                variable, value = _plain_literal(self.before(first, second, zone), 1)
                if variable.index not in seen:
                    seen.add(variable.index)
                    yield variable, value


class _History(cp_model.CpSolverSolutionCallback):
    """Records every improving solution as (seconds since start, objective)."""

    def __init__(self, scale: int, start: float) -> None:
        super().__init__()
        self.scale = scale
        self.start = start
        self.points: list[tuple[float, float]] = []

    def on_solution_callback(self) -> None:
        self.points.append((time.perf_counter() - self.start, self.objective_value / self.scale))


def objective_weights(instance: Instance) -> tuple[dict[AgvId, int], int]:
    """Integer objective weights and their common scale: ``weight/d_max = coef/scale``.

    Integer coefficients let CP-SAT prove optimality exactly; weights like 0.1 are read as the
    decimals they were written as.
    """
    coefficients, scale = instance.objective_coefficients
    if scale > _MAX_SCALE:
        raise InputError(
            "agvs[].weight",
            [a.weight for a in instance.agvs][:5],
            "weights/d_max need too fine a common denominator for an exact objective",
        )
    return {agv.id: c for agv, c in zip(instance.agvs, coefficients, strict=True)}, scale


def pairs_of_orders(orders: Mapping[str, Sequence[AgvId]]) -> list[OrderPair]:
    """Every (first, second, zone) implied by (possibly partial) zone orders."""
    return [
        (first, second, zone) for zone, order in orders.items() for first, second in combinations(order, 2)
    ]


def solve_cpsat(
    instance: Instance,
    *,
    formulation: str = "tight",
    time_limit: float = 10.0,
    workers: int = 2,
    seed: int = 0,
    log: bool = False,
    deterministic_time: float | None = None,
    hint: Schedule | None = None,
    fixed_orders: Mapping[str, Sequence[AgvId]] | None = None,
    fixed_pairs: Iterable[OrderPair] = (),
    fixed_times: Mapping[tuple[AgvId, str, str], int] | None = None,
) -> Result:
    """Solve with CP-SAT; the result has passed our validator.

    ``deterministic_time``: an extra limit in CP-SAT's deterministic work units; with
    ``workers=1`` it makes a run reproducible under any machine load.
    ``hint``: a complete timetable whose times and orders hint every model variable.
    ``fixed_orders`` (zone -> AGVs in order, possibly only some of them) and ``fixed_pairs``
    force orders. ``fixed_times`` maps (AGV, zone, "enter"|"leave") to a time that must hold,
    for re-planning with a frozen past. AGVs named by any fixing are left out of the tight
    model's dominance fixing (see :mod:`agv_rl.formulations.tight`), so no fixing contradicts it;
    an "infeasible" under fixings is confirmed by the tight model without any dominance fixing.
    """
    if formulation not in FORMULATIONS:
        raise InputError("formulation", formulation, f"must be one of {', '.join(FORMULATIONS)}")
    start = time.perf_counter()
    solver = _configured_solver(time_limit, workers, seed, log, deterministic_time)
    pairs = _checked_pairs(instance, fixed_orders, fixed_pairs)
    times = dict(fixed_times or {})
    named = {agv for first, second, _ in pairs for agv in (first, second)} | {key[0] for key in times}
    run = _Run(instance, formulation, pairs, times, hint, deadline=start + time_limit)
    result = run.solve(solver, start, exempt=named)
    if result.status == "infeasible" and formulation == "tight" and named:
        result = _confirmed_infeasible(run, result, start, time_limit, workers, seed, deterministic_time)
    return result.checked()


class _Run:
    """One model of the instance with the caller's fixings and hint, solved by a given solver."""

    def __init__(
        self,
        instance: Instance,
        formulation: str,
        pairs: list[OrderPair],
        times: Mapping[tuple[AgvId, str, str], int],
        hint: Schedule | None,
        deadline: float,
    ) -> None:
        self.instance, self.formulation = instance, formulation
        self.pairs, self.times, self.hint = pairs, times, hint
        self.deadline = deadline  # time_limit counts building the model (10 s at 500 AGVs) too

    def solve(
        self, solver: cp_model.CpSolver, start: float, exempt: set[AgvId], dominance: bool = True
    ) -> Result:
        instance = self.instance
        model = cp_model.CpModel()
        built: _PaperModel | _TightModel = (
            _PaperModel(instance, model)
            if self.formulation == "paper"
            else _TightModel(instance, model, dominance=dominance, exempt=exempt)
        )
        weights, scale = objective_weights(instance)
        model.minimize(sum(weights[a.id] * built.leave[(a.id, a.route[-1])] for a in instance.agvs))
        for first, second, zone in self.pairs:
            model.add(built.before(first, second, zone) == 1)
        _fix_times(built, model, self.times)
        if self.hint is not None:
            _add_hint(built, model, self.hint)
        history = _History(scale, start)
        built_at = time.perf_counter()
        left = max(MIN_SEARCH_S, self.deadline - built_at)
        solver.parameters.max_time_in_seconds = min(solver.parameters.max_time_in_seconds, left)
        status = solver.solve(model, history)
        runtime = time.perf_counter() - start
        result = _result(
            instance,
            built,
            solver,
            status,
            history,
            scale,
            runtime,
            self.formulation,
            len(self.pairs),
            self.hint,
        )
        return result.with_info(build_s=round(built_at - start, 4))


def _confirmed_infeasible(
    run: _Run,
    result: Result,
    start: float,
    time_limit: float,
    workers: int,
    seed: int,
    deterministic_time: float | None,
) -> Result:
    """Cross-check an "infeasible" under caller fixings with no dominance fixing at all.

    The exemption makes the two models agree; a disagreement is a bug and is raised, never
    answered. If the check runs out of time, infeasibility is not proven: "unknown".
    """
    left = max(MIN_SEARCH_S, time_limit - (time.perf_counter() - start))
    solver = _configured_solver(left, workers, seed, False, deterministic_time)
    check = run.solve(solver, start, exempt=set(), dominance=False)
    if check.status == "infeasible":
        return result.with_info(infeasible_confirmed=True)
    if check.schedule is not None:
        raise InvalidSolverOutput(
            f"cpsat/tight called fixings infeasible, but without dominance fixing it found {check.objective}"
        )
    return replace(result, status="unknown", info={**result.info, "infeasible_confirmed": False})


def _configured_solver(
    time_limit: float, workers: int, seed: int, log: bool, deterministic_time: float | None = None
) -> cp_model.CpSolver:
    if not time_limit > 0:
        raise InputError("time_limit", time_limit, "must be a positive number of seconds")
    if workers < 1:
        raise InputError("workers", workers, "must be at least 1")
    solver = cp_model.CpSolver()
    solver.parameters.max_time_in_seconds = float(time_limit)
    solver.parameters.num_workers = int(workers)
    solver.parameters.random_seed = int(seed)
    if log:
        solver.parameters.log_search_progress = True
        solver.parameters.log_to_stdout = False
        solver.log_callback = lambda line: print(line, file=sys.stderr)
    if deterministic_time is not None:
        # CP-SAT's own work units: with one worker and a seed, the search is reproducible
        # whatever the machine's load, unlike a wall-clock limit
        if not deterministic_time > 0:
            raise InputError("deterministic_time", deterministic_time, "must be a positive number")
        solver.parameters.max_deterministic_time = float(deterministic_time)
    return solver


def _checked_pairs(
    instance: Instance,
    fixed_orders: Mapping[str, Sequence[AgvId]] | None,
    fixed_pairs: Iterable[OrderPair],
) -> list[OrderPair]:
    """The caller's fixed orders as (first, second, zone) pairs, each naming a real passage."""
    pairs = pairs_of_orders(fixed_orders or {}) + list(fixed_pairs)
    for first, second, zone in pairs:
        at_zone = instance.agvs_at.get(zone)
        if at_zone is None:
            raise InputError("fixed_orders", zone, "unknown zone")
        for agv_id in (first, second):
            if agv_id not in at_zone:
                raise InputError("fixed_orders", agv_id, f"this AGV does not pass zone {zone}")
        if first == second:
            raise InputError("fixed_orders", first, f"an AGV cannot pass zone {zone} before itself")
    return pairs


def _fix_times(
    built: _PaperModel | _TightModel,
    model: cp_model.CpModel,
    fixed_times: Mapping[tuple[AgvId, str, str], int],
) -> None:
    for (agv_id, zone, which), value in fixed_times.items():
        table = {"enter": built.enter, "leave": built.leave}.get(which)
        if table is None or (agv_id, zone) not in table:
            raise InputError("fixed_times", (agv_id, zone, which), "no such time variable")
        model.add(table[(agv_id, zone)] == int(value))


def _add_hint(built: _PaperModel | _TightModel, model: cp_model.CpModel, hint: Schedule) -> None:
    for variable, value in built.hints(hint):
        model.add_hint(variable, value)


def _plain_literal(literal: Any, value: int) -> tuple[Any, int]:
    """A negated literal hints its variable with the opposite value."""
    if isinstance(literal, cp_model.IntVar):
        return literal, value
    return literal.negated(), 1 - value


def _result(
    instance: Instance,
    built: _PaperModel | _TightModel,
    solver: cp_model.CpSolver,
    status: int,
    history: _History,
    scale: int,
    runtime: float,
    formulation: str,
    fixed: int,
    hint: Schedule | None,
) -> Result:
    name = _STATUS.get(status, "unknown")
    info: dict[str, Any] = {
        "formulation": formulation,
        "fixed_order_pairs": fixed,
        "hinted": hint is not None,
        "conflicts": solver.num_conflicts,
        "branches": solver.num_branches,
    }
    if history.points:
        info["first_solution"] = {"seconds": history.points[0][0], "objective": history.points[0][1]}
    if name not in ("optimal", "feasible"):
        bound = solver.best_objective_bound / scale if name == "unknown" and history.points else None
        return Result(name, f"cpsat/{formulation}", runtime, bound=bound, info=info)
    enter = {key: solver.value(var) for key, var in built.enter.items()}
    leave = {key: solver.value(var) for key, var in built.leave.items()}
    schedule = Schedule(instance, enter, leave, name, {"solver": f"cpsat/{formulation}"})
    objective = solver.objective_value / scale
    if not math.isclose(objective, schedule.objective, rel_tol=1e-9, abs_tol=1e-9):
        raise InvalidSolverOutput(
            f"cpsat/{formulation} reports objective {objective}, "
            f"its timetable recomputes to {schedule.objective}"
        )
    bound = objective if name == "optimal" else solver.best_objective_bound / scale
    return Result(
        status=name,
        solver=f"cpsat/{formulation}",
        runtime=runtime,
        objective=schedule.objective,
        bound=min(bound, schedule.objective),
        schedule=schedule,
        history=tuple(history.points),
        info={**info, "solver_objective": objective},
    )
