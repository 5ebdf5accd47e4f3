"""Every public path that returns a Result refuses a timetable our validator rejects.

CP-SAT is made to hand back a corrupted value (as a backend bug would); each entry point must
raise InvalidSolverOutput instead of returning the timetable.
"""

from __future__ import annotations

import pytest
from ortools.sat.python import cp_model

from agv_rl.catalog import load_instance
from agv_rl.result import InvalidSolverOutput, Result
from agv_rl.scheduler import Scheduler
from agv_rl.solvers import solve
from agv_rl.solvers.cpsat import solve_cpsat
from agv_rl.warmstart import Proposal, solve_warm

INSTANCE = "paper-4agv"


def corrupt(monkeypatch: pytest.MonkeyPatch, prefix: str, shift: int) -> None:
    """CP-SAT's values of variables named ``prefix...`` come back shifted by ``shift``."""
    original = cp_model.CpSolver.value

    def shifted(self: cp_model.CpSolver, expression: object) -> int:
        value = original(self, expression)
        return value + shift if str(getattr(expression, "name", "")).startswith(prefix) else value

    monkeypatch.setattr(cp_model.CpSolver, "value", shifted)


def fcfs_proposal() -> Proposal:
    orders = solve(INSTANCE, solver="rule:fcfs").schedule.zone_orders
    return Proposal("rule:fcfs", orders)


def public_paths() -> dict[str, object]:
    instance = load_instance(INSTANCE)
    plan = solve(instance, time_limit=5, workers=1)  # computed before any corruption
    proposal = fcfs_proposal()
    return {
        "solve_cpsat": lambda: solve_cpsat(instance, time_limit=5, workers=1),
        "solve_cpsat/paper": lambda: solve_cpsat(instance, formulation="paper", time_limit=5, workers=1),
        "solve": lambda: solve(instance, time_limit=5, workers=1),
        "solve_warm/hint": lambda: solve_warm(instance, proposal, time_limit=5, workers=1),
        "solve_warm/fix": lambda: solve_warm(instance, proposal, mode="fix", time_limit=5, workers=1),
        "Scheduler.schedule": lambda: Scheduler(time_limit=5, workers=1).schedule(instance),
        "Scheduler.reschedule": lambda: Scheduler(time_limit=5, workers=1, warm_start=None).reschedule(
            plan, now=0
        ),
    }


@pytest.mark.parametrize("path", list(public_paths()))
def test_a_corrupted_time_is_refused_on_every_public_path(monkeypatch, path):
    call = public_paths()[path]
    corrupt(monkeypatch, "enter[", -1000)  # every enter before its release: the validator objects
    with pytest.raises(InvalidSolverOutput, match="invalid timetable"):
        call()


def test_a_solver_objective_that_differs_from_the_timetable_is_refused(monkeypatch):
    corrupt(monkeypatch, "leave[", 1)  # later leaves: the recomputed objective grows
    with pytest.raises(InvalidSolverOutput, match="recomputes to"):
        solve_cpsat(load_instance(INSTANCE), time_limit=5, workers=1)


def test_checked_refuses_a_claimed_timetable_that_is_missing_or_misreported():
    good = solve(INSTANCE, time_limit=5, workers=1)
    with pytest.raises(InvalidSolverOutput, match="no timetable"):
        Result("feasible", "made-up", 0.0, objective=1.0).checked()
    with pytest.raises(InvalidSolverOutput, match="recomputes to"):
        Result("feasible", "made-up", 0.0, objective=good.objective - 1, schedule=good.schedule).checked()
    assert good.checked() is good
