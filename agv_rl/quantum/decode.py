"""Samples in, validated timetables and one :class:`Result` out.

Whatever sampler produced them (Leap's hybrid CQM solver, dimod's exact solver, annealing on the
QUBO), samples are values of the paper model's variables. A timetable is read from the
``enter[...]`` / ``leave[...]`` values alone and judged by :meth:`Schedule.violations`; the
sampler's own ``is_feasible`` flag is reported next to it, never trusted.
"""

from __future__ import annotations

import statistics
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from agv_rl.formulations.paper import enter_var, leave_var
from agv_rl.instance import AgvId, Instance
from agv_rl.quantum.transform import ModelView
from agv_rl.result import Result
from agv_rl.schedule import Schedule

# a sample's time within this of an integer counts as that integer (Leap returns floats)
INTEGRALITY_TOLERANCE = 1e-6


@dataclass(frozen=True)
class DecodedSample:
    """One distinct sample: its timetable (None if its times are not integral), how often the
    sampler returned it, and the sampler's feasibility verdict (None if it gave none)."""

    schedule: Schedule | None
    occurrences: int
    sampler_feasible: bool | None
    violations: int

    @property
    def valid(self) -> bool:
        return self.schedule is not None and self.violations == 0


def time_labels(instance: Instance) -> list[tuple[bool, AgvId, str, str]]:
    """(is_leave, AGV, zone, variable label) of every time variable, in a fixed order."""
    labels = []
    for agv in instance.agvs:
        for zone in agv.route:
            labels.append((False, agv.id, zone, enter_var(agv.id, zone)))
            labels.append((True, agv.id, zone, leave_var(agv.id, zone)))
    return labels


def schedule_from_times(instance: Instance, times: Sequence[int]) -> Schedule:
    """The timetable whose times are ``times``, in the order of :func:`time_labels`."""
    enter: dict[tuple[AgvId, str], int] = {}
    leave: dict[tuple[AgvId, str], int] = {}
    for (is_leave, agv, zone, _), time in zip(time_labels(instance), times, strict=True):
        (leave if is_leave else enter)[(agv, zone)] = int(time)
    return Schedule(instance, enter, leave, "feasible")


def schedule_from_values(instance: Instance, values: Mapping[str, float]) -> Schedule | None:
    """The timetable in one sample of the paper model; None if a time is not an integer."""
    row = np.array([[float(values[label]) for *_, label in time_labels(instance)]])
    integral, times = _integral_rows(row)
    return schedule_from_times(instance, times[0]) if integral[0] else None


def _integral_rows(times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    nearest = np.rint(times)
    integral = np.all(np.isfinite(times) & (np.abs(times - nearest) <= INTEGRALITY_TOLERANCE), axis=1)
    return integral, np.where(np.isfinite(nearest), nearest, 0).astype(np.int64)


def decode_rows(
    instance: Instance,
    times: np.ndarray,
    occurrences: np.ndarray,
    sampler_feasible: np.ndarray | None = None,
) -> list[DecodedSample]:
    """Decode samples given as a matrix of their times (columns in :func:`time_labels` order).

    Samples with the same times and flag are merged (their occurrences add up), so each distinct
    timetable is validated once: an exhaustive enumeration repeats every timetable once per
    assignment of the order variables.
    """
    integral, rounded = _integral_rows(np.asarray(times, dtype=float))
    flags = (
        np.full(len(rounded), -1, dtype=np.int64)
        if sampler_feasible is None
        else np.asarray(sampler_feasible, dtype=np.int64)
    )
    keys = np.column_stack([rounded, integral.astype(np.int64), flags])
    distinct, inverse = np.unique(keys, axis=0, return_inverse=True)
    counts = np.bincount(inverse.ravel(), weights=np.asarray(occurrences, dtype=float))
    decoded = []
    for key, count in zip(distinct, counts, strict=True):
        *row, is_integral, flag = (int(value) for value in key)
        schedule = schedule_from_times(instance, row) if is_integral else None
        violations = len(schedule.violations()) if schedule is not None else 1
        decoded.append(DecodedSample(schedule, int(count), None if flag < 0 else bool(flag), violations))
    return decoded


def cqm_sample_times(instance: Instance, sampleset: Any, view: ModelView | None = None) -> np.ndarray:
    """The time columns of a SampleSet over (a view of) the paper CQM, found by label, never by
    position; a ``view``'s offsets (times shifted to lower bound 0) and fixed values are undone."""
    offsets = view.offsets if view is not None else {}
    fixed = view.fixed if view is not None else {}
    samples = sampleset.record.sample
    columns = []
    for *_, label in time_labels(instance):
        if label in fixed:
            columns.append(np.full(len(samples), float(fixed[label])))
        else:
            column = samples[:, sampleset.variables.index(label)].astype(float)
            columns.append(column + offsets.get(label, 0))
    return np.column_stack(columns) if columns else np.zeros((len(samples), 0))


def decode_cqm_sampleset(
    instance: Instance, sampleset: Any, view: ModelView | None = None
) -> list[DecodedSample]:
    """Decode a ``dimod.SampleSet`` over the paper CQM (Leap, ExactCQMSolver): timetables by our
    validator, next to the sampler's ``is_feasible`` field where it has one."""
    fields = sampleset.record.dtype.names
    flags = sampleset.record.is_feasible if "is_feasible" in fields else None
    times = cqm_sample_times(instance, sampleset, view)
    return decode_rows(instance, times, sampleset.record.num_occurrences, flags)


# ----- summary ---------------------------------------------------------------------------------
def objective_spread(objectives: Sequence[float], weights: Sequence[int]) -> dict[str, Any] | None:
    """Min, median, max and a histogram (at most 10 bins) of the valid samples' objectives,
    each sample counted as often as the sampler returned it: the paper's histograms."""
    if not objectives:
        return None
    expanded = [value for value, weight in zip(objectives, weights, strict=True) for _ in range(weight)]
    distinct = len(set(objectives))
    if distinct == 1:  # numpy would invent a range of +-0.5 around the single value
        counts, edges = np.array([sum(weights)]), np.array([objectives[0], objectives[0]])
    else:
        counts, edges = np.histogram(objectives, bins=min(10, distinct), weights=weights)
    return {
        "min": min(objectives),
        "median": statistics.median(expanded),
        "max": max(objectives),
        "histogram": {"edges": [float(e) for e in edges], "counts": [int(c) for c in counts]},
    }


def sample_statistics(decoded: Sequence[DecodedSample]) -> dict[str, Any]:
    """Shares of feasible samples by our validator and by the sampler's flag, and the spread."""
    total = sum(d.occurrences for d in decoded)
    valid = [d for d in decoded if d.valid]
    ours = sum(d.occurrences for d in valid)
    flagged = [d for d in decoded if d.sampler_feasible is not None]
    stats: dict[str, Any] = {
        "samples": total,
        "distinct_samples": len(decoded),
        "valid_samples": ours,
        "feasible_share": ours / total if total else 0.0,
        "sampler_feasible_share": (
            sum(d.occurrences for d in flagged if d.sampler_feasible) / total if flagged and total else None
        ),
        # a disagreement is worth seeing: e.g. a big-M too small rejects a valid timetable
        "flag_disagreements": sum(d.occurrences for d in flagged if d.sampler_feasible != d.valid),
        "objective_spread": objective_spread(
            [d.schedule.objective for d in valid if d.schedule is not None],
            [d.occurrences for d in valid],
        ),
    }
    return stats


def best_valid(decoded: Iterable[DecodedSample]) -> Schedule | None:
    """The valid timetable with the least objective (ties: the first in ``decoded``)."""
    best: Schedule | None = None
    for sample in decoded:
        if not sample.valid or sample.schedule is None:
            continue
        if best is None or sample.schedule.objective < best.objective - 1e-12:
            best = sample.schedule
    return best


def summarise(
    solver: str,
    decoded: Sequence[DecodedSample],
    runtime: float,
    info: Mapping[str, Any],
    *,
    status_if_found: str = "feasible",
    status_if_none: str = "unknown",
) -> Result:
    """One Result: the best valid timetable (or none) with the sample statistics in ``info``.

    ``status_if_none`` is "unknown" for heuristic samplers (finding no valid sample proves
    nothing about the instance) and "infeasible" only for exhaustive enumeration.
    """
    schedule = best_valid(decoded)
    status = status_if_found if schedule is not None else status_if_none
    if schedule is not None:
        schedule = schedule.with_status(status)
    return Result(
        status=status,
        solver=solver,
        runtime=runtime,
        objective=schedule.objective if schedule is not None else None,
        schedule=schedule,
        info={**sample_statistics(decoded), **info},
    )
