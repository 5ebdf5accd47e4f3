"""Warm-started against cold exact solves, measured honestly.

Every method runs on every instance and repeat with the same workers, time limit and seed;
runs are interleaved (repeat, instance, method) so that machine noise hits all methods alike.
Methods:

* ``cold``: CP-SAT alone;
* ``rule:NAME`` / ``ppo``: the rollout alone (its own timetable, if it keeps the windows);
* ``rule:NAME+hint``, ``rule:NAME+fix``, ``ppo+hint``, ``ppo+fix``: the rollout warm-starts CP-SAT;
* any other registered solver (``qubo-sa``, ``dwave-cqm``, ...), and ``SOLVER+PROPOSER`` for the
  solvers that take a ``warm_start`` option.
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from agv_rl.catalog import published_objective
from agv_rl.errors import InputError
from agv_rl.instance import Instance
from agv_rl.result import Result
from agv_rl.solvers import SOLVERS, solve, supported_options
from agv_rl.warmstart import MODES, solve_warm

CHECKPOINTS = (0.1, 0.5, 1.0, 5.0)


@dataclass(frozen=True)
class Method:
    """A parsed method name: a proposer (rule/policy), a solver, and how they combine."""

    name: str
    proposer: str | None  # "rule:fcfs", "ppo", "ppo:PATH" or None
    solver: str | None  # "cpsat", "qubo-sa", ... or None for a rollout alone
    mode: str | None  # "hint" / "fix" for CP-SAT warm starts

    @classmethod
    def parse(cls, name: str) -> Method:
        method = cls._parse(name)
        if method.proposer is not None:
            _check_proposer(name, method.proposer)
        return method

    @classmethod
    def _parse(cls, name: str) -> Method:
        head, plus, tail = name.partition("+")
        if name == "cold":
            return cls(name, None, "cpsat", None)
        if _is_proposer(head) and not plus:
            return cls(name, head, None, None)
        if _is_proposer(head) and tail in MODES:
            return cls(name, head, "cpsat", tail)
        if head in SOLVERS and not plus:
            return cls(name, None, head, None)
        if head in SOLVERS and _is_proposer(tail):
            return cls(name, tail, head, "warm_start")
        raise InputError(
            "methods",
            name,
            "unknown method; use cold, rule:NAME, rule:NAME+hint|fix|lns, ppo, ppo+hint|fix|lns, "
            f"a solver ({', '.join(sorted(SOLVERS))}) or SOLVER+PROPOSER",
        )


def _check_proposer(method: str, proposer: str) -> None:
    """Refuse an unknown rule (``rule:nope+hint``) now, before any run of the evaluation."""
    from agv_rl.proposers import ProposerSpec

    try:
        ProposerSpec.parse(proposer)
    except InputError as error:
        raise InputError("methods", method, error.problem) from None


def _is_proposer(text: str) -> bool:
    from agv_rl.proposers import is_proposer

    return is_proposer(text)


@dataclass
class Record:
    instance: str
    method: str
    repeat: int
    status: str
    objective: float | None
    bound: float | None
    wall_s: float
    history: list[tuple[float, float]]
    time_to_best_s: float | None = None
    info: dict[str, Any] = field(default_factory=dict)
    # the paper's CPLEX objective for exactly this instance (matched by content, not name)
    published: float | None = None
    time_limit: float | None = None  # of the run, proposing included: the plot's time axis ends there


def run_method(
    method: Method,
    instance: Instance,
    *,
    time_limit: float,
    workers: int,
    seed: int,
    samples: int,
    deterministic_time: float | None = None,
) -> Result:
    """One run of one method (validated like every result)."""
    common: dict[str, Any] = {"time_limit": time_limit, "workers": workers, "seed": seed}
    if deterministic_time is not None:  # CP-SAT's work units; other solvers do not take it
        common["deterministic_time"] = deterministic_time
    if method.proposer is None:
        solver = method.solver or "cpsat"
        return solve(instance, solver, **supported_options(solver, common))
    from agv_rl.proposers import proposal_budget, propose, rollout_result

    if method.solver is None:
        return rollout_result(instance, method.proposer, seed=seed, samples=samples).checked()
    if method.mode == "warm_start":
        options = supported_options(method.solver, common)
        return solve(instance, method.solver, warm_start=method.proposer, **options)
    lns = method.mode == "lns"
    proposal = propose(
        method.proposer,
        instance,
        seed=seed,
        samples=samples,
        fallback=lns,
        # a wall-clock cut would make a deterministic-time run depend on the machine's load
        time_budget=proposal_budget(time_limit) if deterministic_time is None else None,
    )
    budget = max(0.05, time_limit - proposal.seconds)  # proposing counts against the limit
    work = {} if deterministic_time is None else {"deterministic_time": deterministic_time}
    return solve_warm(
        instance, proposal, mode=method.mode or "hint", time_limit=budget, workers=workers, seed=seed, **work
    ).checked()


@dataclass(frozen=True)
class RecordTask:
    """Everything one (instance, method, repeat) run needs: plain data, so that it can be
    shipped to another process or machine."""

    instance: Instance
    method: Method
    repeat: int
    time_limit: float
    workers: int
    seed: int
    samples: int
    deterministic_time: float | None = None

    @property
    def cpus(self) -> int:
        """What the run keeps busy: the solver's workers, or one core for a rollout alone."""
        return self.workers if self.method.solver is not None else 1


def run_record(task: RecordTask) -> Record:
    """One record; a plain function of its task (see ``agv_rl.cluster``)."""
    started = time.perf_counter()
    result = run_method(
        task.method,
        task.instance,
        time_limit=task.time_limit,
        workers=task.workers,
        seed=task.seed,
        samples=task.samples,
        deterministic_time=task.deterministic_time,
    )
    return _record(task.instance, task.method, task.repeat, result, time.perf_counter() - started)


# (function, tasks) -> (task index, record) pairs in the order the runs finish
MapRecords = Callable[[Callable[[RecordTask], Record], Sequence[RecordTask]], Iterable[tuple[int, Record]]]


def _in_order(
    fn: Callable[[RecordTask], Record], tasks: Sequence[RecordTask]
) -> Iterator[tuple[int, Record]]:
    for index, task in enumerate(tasks):
        yield index, fn(task)


def evaluate(
    instances: Sequence[Instance],
    methods: Sequence[str],
    *,
    time_limit: float,
    repeats: int = 1,
    workers: int = 2,
    seed: int = 0,
    samples: int = 1,
    deterministic_time: float | None = None,
    progress: Callable[[str], None] | None = None,
    map_records: MapRecords | None = None,
) -> list[Record]:
    """Every (repeat, instance, method) record, in that order whatever order they finish in.

    ``map_records`` runs the tasks (default: one after another here); ``agv_rl.cluster`` has
    one for Ray. ``deterministic_time`` bounds CP-SAT in work units (reproducible with one
    worker); PROPOSER+lns runs have a wall-clock budget only, so they refuse it.
    """
    parsed = [Method.parse(name) for name in methods]
    _check_names(instances)
    if deterministic_time is not None:
        for method in parsed:
            if method.mode == "lns":
                raise InputError(
                    "deterministic_time", method.name, "PROPOSER+lns runs take a wall-clock limit only"
                )
    yardsticks = {instance.name: published_objective(instance) for instance in instances}
    tasks = [
        RecordTask(instance, method, repeat, time_limit, workers, seed + repeat, samples, deterministic_time)
        for repeat in range(repeats)
        for instance in instances
        for method in parsed
    ]
    slots: list[Record | None] = [None] * len(tasks)
    for done, (index, record) in enumerate((map_records or _in_order)(run_record, tasks), start=1):
        record.published, record.time_limit = yardsticks[record.instance], time_limit
        slots[index] = record
        if progress is not None:
            progress(
                f"[{done}/{len(tasks)}] {record.instance} {record.method} "
                f"repeat {record.repeat}: {record.status} {record.objective}"
            )
    records = [record for record in slots if record is not None]
    if len(records) != len(tasks):
        raise RuntimeError(f"{len(tasks) - len(records)} of {len(tasks)} records never came back")
    _fill_time_to_best(records)
    return records


def _check_names(instances: Sequence[Instance]) -> None:
    """Records are keyed by instance name, so two different instances must not share one."""
    seen: dict[str, Instance] = {}
    for instance in instances:
        other = seen.setdefault(instance.name, instance)
        if other is not instance and other != instance:
            raise InputError("instances", instance.name, "two different instances have this name")


def _record(instance: Instance, method: Method, repeat: int, result: Result, wall: float) -> Record:
    return Record(
        instance=instance.name,
        method=method.name,
        repeat=repeat,
        status=result.status,
        objective=result.objective,
        bound=result.bound,
        wall_s=round(wall, 4),
        history=[(round(t, 4), v) for t, v in result.history],
        info=json.loads(json.dumps(dict(result.info), default=str)),
    )


def best_known(records: Sequence[Record], instance: str) -> float | None:
    """The best objective any run found, or the published one if better (CPLEX's big-M
    model can only be worse, so a lower published value would mean a bug here). The published
    figure is the one the records carry, found by the instance's content when they were made."""
    runs = [r for r in records if r.instance == instance]
    found = [r.objective for r in runs if r.objective is not None]
    found += [r.published for r in runs[:1] if r.published is not None]
    return min(found) if found else None


def _fill_time_to_best(records: list[Record]) -> None:
    for record in records:
        target = best_known(records, record.instance)
        record.time_to_best_s = None
        if target is None:
            continue
        for seconds, objective in record.history:
            if objective <= target + 1e-9:
                record.time_to_best_s = seconds
                break


def objective_at(record: Record | Result, seconds: float) -> float | None:
    """The best objective the run (a Record, or a Result's history) had by ``seconds`` (None if
    none yet)."""
    value = None
    for at, objective in record.history:
        if at <= seconds:
            value = objective
    return value


def median_missing_last(values: Sequence[float | None]) -> float | None:
    """Median where a missing value counts as worse than any number."""
    if not values:
        return None
    ordered = sorted(values, key=lambda v: math.inf if v is None else v)
    middle = ordered[len(ordered) // 2] if len(ordered) % 2 else None
    if len(ordered) % 2 == 0:
        low, high = ordered[len(ordered) // 2 - 1], ordered[len(ordered) // 2]
        middle = None if low is None or high is None else (low + high) / 2
    return middle


def wins(records: Sequence[Record]) -> dict[str, int]:
    """Per (instance, repeat): the method(s) that reached the best-known objective first."""
    keys = {(r.instance, r.repeat) for r in records}
    return {
        method: sum(_won(records, instance, repeat, method) for instance, repeat in keys)
        for method in dict.fromkeys(r.method for r in records)
    }


def markdown_table(records: Sequence[Record]) -> str:
    columns = ["instance", "method", *(f"obj @ {t:g} s" for t in CHECKPOINTS), "final obj"]
    columns += ["median time to best (s)", "reached best", "wins"]
    lines = [_row(columns), "|" + "---|" * len(columns)]
    win_counts = wins(records)
    for instance in dict.fromkeys(r.instance for r in records):
        for method in dict.fromkeys(r.method for r in records):
            runs = [r for r in records if r.instance == instance and r.method == method]
            if not runs:
                continue
            at = [exact(median_missing_last([objective_at(r, t) for r in runs])) for t in CHECKPOINTS]
            reached = sum(r.time_to_best_s is not None for r in runs)
            instance_wins = len(
                [1 for rep in {r.repeat for r in runs} if _won(records, instance, rep, method)]
            )
            final = exact(median_missing_last([r.objective for r in runs]))
            to_best = _fmt(median_missing_last([r.time_to_best_s for r in runs]))
            lines.append(
                _row([instance, method, *at, final, to_best, f"{reached}/{len(runs)}", str(instance_wins)])
            )
        lines.append(_best_known_row(records, instance, len(columns)))
    lines.append("")
    lines.append(
        "Wins over all instances and repeats: "
        + ", ".join(f"{method} {count}" for method, count in win_counts.items())
    )
    lines.append("A missing value ('-') counts as worse than any number in the medians.")
    samplers = sampler_table(records)
    return "\n".join(lines) + ("\n\n" + samplers if samplers else "")


def _best_known_row(records: Sequence[Record], instance: str, width: int) -> str:
    """The target every time to best is measured against, under "final obj"; the label says
    whether it is the paper's CPLEX figure (for exactly this instance) or this run's best."""
    target = best_known(records, instance)
    published = next((r.published for r in records if r.instance == instance), None)
    source = "CPLEX, published" if published is not None and target == published else "this run"
    cells = [instance, f"best known ({source})", *[""] * len(CHECKPOINTS), exact(target)]
    return _row(cells + [""] * (width - len(cells)))


def _row(cells: Sequence[str]) -> str:
    return "| " + " | ".join(cells) + " |"


def exact(value: float | None) -> str:
    """An objective with all its decimals (17.625, not 17.62): objectives are sums of
    ``weight * time / d_max``, short decimals the table must not round. Rounding to 9 places
    only drops float noise, as from a median of two (17.5875000000001)."""
    return "-" if value is None else format(round(value, 9), ".15g")


def sampler_table(records: Sequence[Record]) -> str:
    """For sampling methods (CQM, QUBO): share of samples our validator accepts, and the spread
    of the valid samples' objectives, over all runs of each method ('' if none sampled)."""
    lines = [
        "| instance | method | median feasible share (ours) | (sampler's flag) "
        "| valid objectives min / median / max |",
        "|---|---|---|---|---|",
    ]
    keys = dict.fromkeys((r.instance, r.method) for r in records if "feasible_share" in r.info)
    for instance, method in keys:
        runs = [r for r in records if (r.instance, r.method) == (instance, method)]
        ours = median_missing_last([r.info.get("feasible_share") for r in runs])
        flag = median_missing_last([r.info.get("sampler_feasible_share") for r in runs])
        spreads = [r.info["objective_spread"] for r in runs if r.info.get("objective_spread")]
        spread = "-"
        if spreads:
            low = min(s["min"] for s in spreads)
            middle = median_missing_last([s["median"] for s in spreads])
            high = max(s["max"] for s in spreads)
            spread = f"{exact(low)} / {exact(middle)} / {exact(high)}"
        lines.append(f"| {instance} | {method} | {_fmt(ours)} | {_fmt(flag)} | {spread} |")
    return "\n".join(lines) if keys else ""


def _won(records: Sequence[Record], instance: str, repeat: int, method: str) -> bool:
    runs = [
        r for r in records if r.instance == instance and r.repeat == repeat and r.time_to_best_s is not None
    ]
    if not runs:
        return False
    fastest = min(r.time_to_best_s for r in runs)
    return any(r.method == method and r.time_to_best_s == fastest for r in runs)


def _fmt(value: float | None) -> str:
    """Seconds and shares: four significant digits are plenty."""
    return "-" if value is None else f"{value:.4g}"


def write_outputs(records: Sequence[Record], out: Path, *, plot: bool = True) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    written = [out / "results.json", out / "table.md"]
    written[0].write_text(json.dumps([asdict(r) for r in records], indent=2) + "\n")
    written[1].write_text(markdown_table(records) + "\n")
    if plot:
        written.append(plot_objective_over_time(records, out / "objective_over_time.png"))
    return written


def plot_objective_over_time(records: Sequence[Record], path: Path) -> Path:
    """One panel per instance: each method's median best objective over time, with a band over
    the repeats (drawn by :mod:`agv_rl.evaluation_plot`)."""
    from agv_rl.evaluation_plot import save

    return save(records, path)


def stderr_progress(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def median_time_to_best(records: Sequence[Record], instance: str, method: str) -> float | None:
    """Median time to the best-known objective of one method on one instance (None: never)."""
    runs = [r for r in records if r.instance == instance and r.method == method]
    return median_missing_last([r.time_to_best_s for r in runs])
