"""What every solver returns: status, objective, bound, runtime and the best timetable."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

from agv_rl.errors import AgvRlError
from agv_rl.schedule import STATUSES, Schedule


class InvalidSolverOutput(AgvRlError):
    """A backend produced a timetable that our validator rejects (a bug, never shown as a result)."""


@dataclass(frozen=True)
class Result:
    """The outcome of one solve.

    ``schedule`` is the best timetable found and has passed :meth:`Schedule.violations`
    (``solve`` enforces that). ``history`` lists the improving objectives as
    ``(seconds since start, objective)``. ``info`` carries backend-specific figures
    (feasible share of samples, warm-start contribution, solver counters, ...).
    """

    status: str
    solver: str
    runtime: float
    objective: float | None = None
    bound: float | None = None
    schedule: Schedule | None = None
    history: tuple[tuple[float, float], ...] = ()
    info: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.status not in STATUSES:
            raise ValueError(f"status must be one of {STATUSES}, got {self.status!r}")

    @property
    def gap(self) -> float | None:
        """Relative gap between objective and bound (0 when proven optimal)."""
        if self.objective is None or self.bound is None:
            return None
        if self.objective == 0:
            return 0.0 if self.bound == 0 else math.inf
        return max(0.0, (self.objective - self.bound) / abs(self.objective))

    @property
    def time_to_best(self) -> float | None:
        return self.history[-1][0] if self.history else None

    def checked(self) -> Result:
        """This result, after our own validator has accepted its timetable and its objective.

        A claim of a timetable (status feasible or optimal) without one, or an objective that
        differs from the timetable's recomputed one, is refused like an invalid timetable.
        """
        if self.schedule is None:
            if self.status in ("feasible", "optimal"):
                raise InvalidSolverOutput(
                    f"solver {self.solver} says {self.status} but returned no timetable"
                )
            return self
        recomputed = self.schedule.objective
        if self.objective is None or not math.isclose(self.objective, recomputed, rel_tol=1e-9, abs_tol=1e-9):
            raise InvalidSolverOutput(
                f"solver {self.solver} reports objective {self.objective}, "
                f"its timetable recomputes to {recomputed}"
            )
        problems = self.schedule.violations()
        if problems:
            listed = "; ".join(str(p) for p in problems[:3])
            raise InvalidSolverOutput(
                f"solver {self.solver} returned an invalid timetable ({len(problems)} violations: {listed})"
            )
        return self

    def with_info(self, **info: Any) -> Result:
        return replace(self, info={**self.info, **info})

    def to_dict(self) -> dict[str, Any]:
        """An ``agv-schedule/1`` document with the solve's figures added."""
        data: dict[str, Any] = (
            self.schedule.to_dict() if self.schedule is not None else {"format": "agv-schedule/1"}
        )
        data.update(
            objective=self.objective,
            status=self.status,
            bound=self.bound,
            gap=self.gap,
            solver=self.solver,
            runtime_s=round(self.runtime, 4),
            history=[[round(t, 4), value] for t, value in self.history],
        )
        if self.info:
            data["info"] = dict(self.info)
        return data
