"""Loopback load test of the HTTP service: warm (policy) against cold at the same time limit.

Starts the service in this process on 127.0.0.1 (an ephemeral port) with the bundled policy
loaded, then, for each instance and each arm, sends a bounded number of POST /schedule requests
with a fixed number in flight (and stops issuing new ones once the duration bound is reached):

* **cold**: ``warm_start=none``, CP-SAT alone;
* **warm**: ``warm_start=ppo`` (the loaded policy, ``mode=hint``). Where the proposer refuses an
  instance (the shipped bundle encodes at most 64 AGVs) the warm arm uses ``--fallback`` (default
  ``rule:fcfs@guard``) and the row says so.

Both arms get the same ``time_limit``, which bounds the whole solve, proposal included (only a
proposal that alone takes longer, which cannot be interrupted, overruns it). Per
row: requests/s, latency p50/p90/p99 (client side: queueing, proposal, solve, transfer), the
median time to the first valid timetable (the solver's first solution, counted from the start
of the request's solve, proposal included, queueing not), and the median objective. Every
timetable that comes back is checked by our validator; a row with any non-200 or invalid answer
makes the exit status 1 (an answer without a timetable, none found within the limit, is counted
in its own column). Only 127.0.0.1 is ever contacted.

    nice -n 10 python benchmarks/load.py --requests 12 --concurrency 4 --pool 2 --time-limit 3
"""

from __future__ import annotations

import argparse
import asyncio
import json
import statistics
import sys
import threading
import time
from pathlib import Path
from typing import Any

import httpx
import uvicorn

from agv_rl.catalog import load_instance
from agv_rl.errors import InputError
from agv_rl.generators import generate
from agv_rl.instance import Instance
from agv_rl.proposers import propose
from agv_rl.schedule import Schedule
from agv_rl.service import Settings, create_app

HOST = "127.0.0.1"  # loopback only, by design


def start_server(settings: Settings, policy: str) -> tuple[uvicorn.Server, threading.Thread, str]:
    app = create_app(settings, policy=policy)
    server = uvicorn.Server(uvicorn.Config(app, host=HOST, port=0, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 60
    while not server.started:
        if time.monotonic() > deadline or not thread.is_alive():
            raise RuntimeError("the service did not start")
        time.sleep(0.05)
    port = server.servers[0].sockets[0].getsockname()[1]
    return server, thread, f"http://{HOST}:{port}"


def percentile(values: list[float], share: float) -> float | None:
    """Nearest-rank percentile (no interpolation: every value reported was measured)."""
    if not values:
        return None
    ordered = sorted(values)
    rank = max(1, round(share * len(ordered)))
    return ordered[min(rank, len(ordered)) - 1]


def instance_named(name: str) -> Instance:
    """A bundled name, or FAMILY-NagvS: a generated instance (``line-100agv`` = seed 0)."""
    try:
        return load_instance(name)
    except InputError:
        family, _, rest = name.partition("-")
        agvs = int(rest.removesuffix("agv").split("-s")[0])
        seed = int(rest.split("-s")[1]) if "-s" in rest else 0
        return generate(family, agvs, seed)


def warm_start_for(instance: Instance, wanted: str, fallback: str) -> str:
    """``wanted`` if its proposer takes this instance, else ``fallback``."""
    try:
        propose(wanted, instance)
    except InputError:
        return fallback
    return wanted


async def load(url: str, instance: Instance, warm_start: str, args: argparse.Namespace) -> dict[str, Any]:
    body = instance.to_dict()
    params = {"time_limit": args.time_limit, "workers": args.solver_workers, "warm_start": warm_start}
    latencies: list[float] = []
    first_valid: list[float] = []
    objectives: list[float] = []
    statuses: dict[int, int] = {}
    invalid = unsolved = 0
    issued = 0
    began = time.perf_counter()
    gate = asyncio.Semaphore(args.concurrency)

    async def one(session: httpx.AsyncClient) -> None:
        nonlocal invalid, unsolved
        async with gate:
            sent = time.perf_counter()
            answer = await session.post("/schedule", params=params, json=body)
            latencies.append(time.perf_counter() - sent)
        statuses[answer.status_code] = statuses.get(answer.status_code, 0) + 1
        if answer.status_code != 200:
            return
        document = answer.json()
        if document.get("objective") is None:  # no timetable within the limit: said, not hidden
            unsolved += 1
            return
        if Schedule.from_dict(document, instance).violations():
            invalid += 1
            return
        objectives.append(document["objective"])
        if document["history"]:  # on the solve's clock (proposal included), not the queue's
            first_valid.append(document["history"][0][0])

    timeout = args.time_limit * args.requests + 60
    async with httpx.AsyncClient(base_url=url, timeout=timeout) as session:
        tasks = []
        while issued < args.requests and time.perf_counter() - began < args.max_seconds:
            await gate.acquire()  # issue only when a slot is free, so the duration bound holds
            gate.release()
            tasks.append(asyncio.create_task(one(session)))
            issued += 1
            await asyncio.sleep(0)
        await asyncio.gather(*tasks)
    elapsed = time.perf_counter() - began

    def rounded(value: float | None, digits: int = 3) -> float | None:
        return None if value is None else round(value, digits)

    return {
        "instance": instance.name,
        "agvs": len(instance.agvs),
        "warm_start": warm_start,
        "requests": issued,
        "concurrency": args.concurrency,
        "time_limit_s": args.time_limit,
        "statuses": {str(code): count for code, count in sorted(statuses.items())},
        "invalid": invalid,
        "no_timetable": unsolved,
        "elapsed_s": round(elapsed, 3),
        "requests_per_s": round(len(latencies) / elapsed, 3),
        "latency_p50_s": rounded(percentile(latencies, 0.50)),
        "latency_p90_s": rounded(percentile(latencies, 0.90)),
        "latency_p99_s": rounded(percentile(latencies, 0.99)),
        "first_valid_median_s": rounded(statistics.median(first_valid) if first_valid else None),
        "objective_median": statistics.median(objectives) if objectives else None,
        "objective_worst": max(objectives) if objectives else None,
    }


def table(rows: list[dict[str, Any]]) -> str:
    header = (
        "| instance | AGVs | warm start | req | req/s | p50 s | p90 s | p99 s | first valid s "
        "| objective (median / worst) | no timetable | statuses |"
    )
    lines = [header, "|" + "---|" * 12]
    for row in rows:
        lines.append(
            f"| {row['instance']} | {row['agvs']} | {row['warm_start']} | {row['requests']} "
            f"| {row['requests_per_s']} | {row['latency_p50_s']} | {row['latency_p90_s']} "
            f"| {row['latency_p99_s']} | {row['first_valid_median_s']} "
            f"| {row['objective_median']} / {row['objective_worst']} | {row['no_timetable']} "
            f"| {row['statuses']} |"
        )
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--instances",
        nargs="+",
        default=["paper-21agv", "line-64agv", "line-100agv"],
        help="bundled names or FAMILY-Nagv[-sSEED] (generated, e.g. line-100agv, factory-64agv-s3)",
    )
    parser.add_argument("--requests", type=int, default=12, help="requests per instance and arm (a bound)")
    parser.add_argument("--max-seconds", type=float, default=120.0, help="stop issuing after this long")
    parser.add_argument("--concurrency", type=int, default=4, help="requests in flight")
    parser.add_argument("--pool", type=int, default=2, help="the service's solve pool size")
    parser.add_argument("--solver-workers", type=int, default=1, help="CP-SAT workers per solve")
    parser.add_argument("--time-limit", type=float, default=3.0, help="per-request limit (s), both arms")
    parser.add_argument("--warm", default="ppo", help="the warm arm's warm start (default ppo)")
    parser.add_argument(
        "--fallback", default="rule:fcfs@guard", help="warm start where --warm refuses the instance"
    )
    parser.add_argument("--out", type=Path, help="write the rows as JSON here")
    args = parser.parse_args()
    instances = [instance_named(name) for name in args.instances]
    largest = max(len(instance.agvs) for instance in instances)
    settings = Settings(
        pool_size=args.pool,
        max_pending=max(64, args.concurrency),
        max_solver_workers=max(4, args.solver_workers),
        max_agvs=max(64, largest),
        max_time_limit=max(30.0, args.time_limit),
    )
    server, thread, url = start_server(settings, "bundled")
    rows = []
    try:
        for instance in instances:
            warm = warm_start_for(instance, args.warm, args.fallback)
            for arm in ("none", warm):
                row = asyncio.run(load(url, instance, arm, args))
                rows.append(row)
                print(
                    f"{row['instance']:<20} {arm:<16} {row['requests_per_s']:>6} req/s, p50 "
                    f"{row['latency_p50_s']} s, p90 {row['latency_p90_s']} s, p99 {row['latency_p99_s']} s, "
                    f"first valid {row['first_valid_median_s']} s, objective {row['objective_median']}, "
                    f"statuses {row['statuses']}, invalid {row['invalid']}",
                    flush=True,
                )
    finally:
        server.should_exit = True
        thread.join(timeout=30)
    print()
    print(table(rows))
    if args.out:
        meta = {"pool": args.pool, "time_limit_s": args.time_limit, "concurrency": args.concurrency}
        args.out.write_text(json.dumps({**meta, "rows": rows}, indent=2) + "\n")
    return 0 if all(set(row["statuses"]) == {"200"} and not row["invalid"] for row in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
