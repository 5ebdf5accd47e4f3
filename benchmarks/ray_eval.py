"""The same evaluate sweep run locally and on a local Ray: wall time, Ray's cost per record, and
whether the objectives agree under CP-SAT's deterministic budget.

Every paper instance, three methods (cold CP-SAT, the FCFS rollout, the shipped PPO rollout),
three repeats, one worker per record and a deterministic budget (``--deterministic-time``
work units, with a wall-clock limit far above it), so that a record's objective depends on
its seed alone. Three runs in this one process:

1. local: ``evaluate`` in this process, one record after another;
2. Ray with 1 CPU: the tasks run one at a time, so Ray's cost per record is
   (time from the first submit to the last record - sum of the records' own times) / records;
3. Ray with ``--cpus`` CPUs (default: this machine's cores): the records run side by side.

Ray's start-up (``ray.init``) is timed apart. Objectives are compared record by record.

    nice -n 10 python benchmarks/ray_eval.py --deterministic-time 1 --repeats 3
"""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import asdict
from pathlib import Path

from agv_rl.catalog import bundled_names, load_instance
from agv_rl.cluster import RayExecutor, require_ray
from agv_rl.evaluation import Record, evaluate

METHODS = ["cold", "rule:fcfs", "ppo"]


def timed_evaluate(args: argparse.Namespace, executor: RayExecutor | None) -> tuple[list[Record], float]:
    instances = [load_instance(name) for name in args.instances]
    started = time.perf_counter()
    records = evaluate(
        instances,
        args.methods,
        time_limit=args.time_limit,
        repeats=args.repeats,
        workers=1,
        deterministic_time=args.deterministic_time,
        map_records=None if executor is None else (lambda run, tasks: executor.map(run, tasks, cpus=1)),
    )
    return records, time.perf_counter() - started


def on_ray(args: argparse.Namespace, cpus: int) -> dict:
    ray = require_ray()
    started = time.perf_counter()
    executor = RayExecutor(num_cpus=cpus)
    startup = time.perf_counter() - started
    try:
        records, wall = timed_evaluate(args, executor)
    finally:
        executor.close()
    assert not ray.is_initialized()
    return {"cpus": cpus, "startup_s": startup, "wall_s": wall, "records": records}


def mismatches(first: list[Record], second: list[Record]) -> list[str]:
    differ = []
    for a, b in zip(first, second, strict=True):
        if (a.instance, a.method, a.repeat) != (b.instance, b.method, b.repeat):
            differ.append(f"order: {a.instance} {a.method} {a.repeat} vs {b.instance} {b.method} {b.repeat}")
        elif (a.status, a.objective) != (b.status, b.objective):
            differ.append(f"{a.instance} {a.method} repeat {a.repeat}: {a.objective} vs {b.objective}")
    return differ


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--instances", nargs="*", default=[n for n in bundled_names() if n != "paper-tiny"])
    parser.add_argument("--methods", nargs="*", default=METHODS)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--deterministic-time", type=float, default=1.0)
    parser.add_argument("--time-limit", type=float, default=120.0, help="far above the budget")
    parser.add_argument("--cpus", type=int, default=os.cpu_count() or 2)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/ray_eval.json"))
    args = parser.parse_args()

    local, local_wall = timed_evaluate(args, None)
    serial = on_ray(args, 1)
    parallel = on_ray(args, args.cpus)
    n = len(local)
    own = sum(r.wall_s for r in serial["records"])
    overhead = (serial["wall_s"] - own) / n
    summary = {
        "records": n,
        "instances": args.instances,
        "methods": args.methods,
        "repeats": args.repeats,
        "deterministic_time": args.deterministic_time,
        "local_wall_s": round(local_wall, 2),
        "local_sum_of_records_s": round(sum(r.wall_s for r in local), 2),
        "ray_startup_s": [round(serial["startup_s"], 2), round(parallel["startup_s"], 2)],
        "ray_1cpu_wall_s": round(serial["wall_s"], 2),
        "ray_1cpu_sum_of_records_s": round(own, 2),
        "ray_overhead_per_record_s": round(overhead, 3),
        f"ray_{args.cpus}cpu_wall_s": round(parallel["wall_s"], 2),
        "objective_mismatches_1cpu": mismatches(local, serial["records"]),
        f"objective_mismatches_{args.cpus}cpu": mismatches(local, parallel["records"]),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(
        json.dumps({"summary": summary, "local": [asdict(r) for r in local]}, indent=2, default=str) + "\n"
    )
    print(json.dumps(summary, indent=2))
    print(
        f"\n{n} records: local {local_wall:.1f} s; Ray 1 CPU {serial['wall_s']:.1f} s "
        f"(+{serial['startup_s']:.1f} s start-up), {overhead * 1000:.0f} ms of Ray per record; "
        f"Ray {args.cpus} CPUs {parallel['wall_s']:.1f} s (+{parallel['startup_s']:.1f} s); "
        f"objectives identical: {not summary['objective_mismatches_1cpu']} (1 CPU), "
        f"{not summary[f'objective_mismatches_{args.cpus}cpu']} ({args.cpus} CPUs)"
    )


if __name__ == "__main__":
    main()
