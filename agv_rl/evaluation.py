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
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from agv_rl.catalog import reference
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


def run_method(
    method: Method, instance: Instance, *, time_limit: float, workers: int, seed: int, samples: int
) -> Result:
    """One run of one method (validated like every result)."""
    if method.proposer is None:
        solver = method.solver or "cpsat"
        common = {"time_limit": time_limit, "workers": workers, "seed": seed}
        return solve(instance, solver, **supported_options(solver, common))
    from agv_rl.proposers import propose, rollout_result

    if method.solver is None:
        return rollout_result(instance, method.proposer, seed=seed, samples=samples).checked()
    if method.mode == "warm_start":
        common = {"time_limit": time_limit, "workers": workers, "seed": seed}
        options = supported_options(method.solver, common)
        return solve(instance, method.solver, warm_start=method.proposer, **options)
    proposal = propose(method.proposer, instance, seed=seed, samples=samples)
    budget = max(0.05, time_limit - proposal.seconds)  # proposing counts against the limit
    return solve_warm(
        instance, proposal, mode=method.mode or "hint", time_limit=budget, workers=workers, seed=seed
    ).checked()


def evaluate(
    instances: Sequence[Instance],
    methods: Sequence[str],
    *,
    time_limit: float,
    repeats: int = 1,
    workers: int = 2,
    seed: int = 0,
    samples: int = 1,
    progress: Callable[[str], None] | None = None,
) -> list[Record]:
    parsed = [Method.parse(name) for name in methods]
    records: list[Record] = []
    total = repeats * len(instances) * len(parsed)
    for repeat in range(repeats):
        for instance in instances:
            for method in parsed:
                started = time.perf_counter()
                result = run_method(
                    method,
                    instance,
                    time_limit=time_limit,
                    workers=workers,
                    seed=seed + repeat,
                    samples=samples,
                )
                records.append(_record(instance, method, repeat, result, time.perf_counter() - started))
                if progress is not None:
                    progress(
                        f"[{len(records)}/{total}] {instance.name} {method.name} "
                        f"repeat {repeat}: {result.status} {result.objective}"
                    )
    _fill_time_to_best(records)
    return records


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
    model can only be worse, so a lower published value would mean a bug here)."""
    found = [r.objective for r in records if r.instance == instance and r.objective is not None]
    published = reference(instance).get("cplex_objective")
    candidates = found + ([published] if published is not None else [])
    return min(candidates) if candidates else None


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


def objective_at(record: Record, seconds: float) -> float | None:
    """The best objective the run had by ``seconds`` (None if none yet)."""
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
    header = "| instance | method | " + " | ".join(f"obj @ {t:g} s" for t in CHECKPOINTS)
    header += " | final obj | median time to best (s) | reached best | wins |"
    lines = [header, "|" + "---|" * (len(CHECKPOINTS) + 6)]
    win_counts = wins(records)
    for instance in dict.fromkeys(r.instance for r in records):
        target = best_known(records, instance)
        for method in dict.fromkeys(r.method for r in records):
            runs = [r for r in records if r.instance == instance and r.method == method]
            if not runs:
                continue
            cells = [_fmt(median_missing_last([objective_at(r, t) for r in runs])) for t in CHECKPOINTS]
            reached = sum(r.time_to_best_s is not None for r in runs)
            instance_wins = len(
                [1 for rep in {r.repeat for r in runs} if _won(records, instance, rep, method)]
            )
            lines.append(
                f"| {instance} | {method} | "
                + " | ".join(cells)
                + f" | {_fmt(median_missing_last([r.objective for r in runs]))}"
                + f" | {_fmt(median_missing_last([r.time_to_best_s for r in runs]))}"
                + f" | {reached}/{len(runs)} | {instance_wins} |"
            )
        lines.append(f"| {instance} | best known | {_fmt(target)} |" + " |" * (len(CHECKPOINTS) + 4))
    lines.append("")
    lines.append(
        "Wins over all instances and repeats: "
        + ", ".join(f"{method} {count}" for method, count in win_counts.items())
    )
    lines.append("A missing value ('-') counts as worse than any number in the medians.")
    samplers = sampler_table(records)
    return "\n".join(lines) + ("\n\n" + samplers if samplers else "")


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
            spread = f"{low:.4g} / {_fmt(middle)} / {high:.4g}"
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
    """One panel per instance: every run's best objective against time, one colour a method."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        from agv_rl.errors import MissingDependency

        raise MissingDependency("matplotlib", "plot") from None
    instances = list(dict.fromkeys(r.instance for r in records))
    methods = list(dict.fromkeys(r.method for r in records))
    columns = min(3, len(instances))
    rows = math.ceil(len(instances) / columns)
    figure, axes = plt.subplots(rows, columns, figsize=(5 * columns, 3.6 * rows), squeeze=False)
    colours = plt.get_cmap("tab10")
    for panel, instance in zip(axes.flat, instances, strict=False):
        for index, method in enumerate(methods):
            for n, record in enumerate(r for r in records if r.instance == instance and r.method == method):
                if not record.history:
                    continue
                times = [max(t, 1e-3) for t, _ in record.history] + [max(record.wall_s, 1e-3)]
                values = [v for _, v in record.history] + [record.history[-1][1]]
                panel.step(
                    times,
                    values,
                    where="post",
                    color=colours(index % 10),
                    alpha=0.8,
                    label=method if n == 0 else None,
                )
        target = best_known(records, instance)
        if target is not None:
            panel.axhline(target, color="grey", linestyle=":", linewidth=1)
        panel.set_xscale("log")
        panel.set_title(instance)
        panel.set_xlabel("seconds")
        panel.set_ylabel("objective")
        panel.legend(fontsize=7)
    for panel in list(axes.flat)[len(instances) :]:
        panel.set_visible(False)
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)
    return path


def stderr_progress(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def median_time_to_best(records: Sequence[Record], instance: str, method: str) -> float | None:
    """Median time to the best-known objective of one method on one instance (None: never)."""
    runs = [r for r in records if r.instance == instance and r.method == method]
    return median_missing_last([r.time_to_best_s for r in runs])
