"""Loopback load test of the HTTP service: requests/second and latency percentiles.

Starts the service in this process on 127.0.0.1 (an ephemeral port), then, for each instance,
sends a bounded number of POST /schedule requests with a fixed number in flight, and stops
issuing new ones once the duration bound is reached. Only 127.0.0.1 is ever contacted.

    python benchmarks/load.py --requests 60 --concurrency 6 --pool 2 --out load.json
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

import httpx
import uvicorn

from agv_rl.catalog import load_instance
from agv_rl.service import Settings, create_app

HOST = "127.0.0.1"  # loopback only, by design


def start_server(settings: Settings) -> tuple[uvicorn.Server, threading.Thread, str]:
    server = uvicorn.Server(uvicorn.Config(create_app(settings), host=HOST, port=0, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not server.started:
        if time.monotonic() > deadline or not thread.is_alive():
            raise RuntimeError("the service did not start")
        time.sleep(0.05)
    port = server.servers[0].sockets[0].getsockname()[1]
    return server, thread, f"http://{HOST}:{port}"


def percentile(values: list[float], share: float) -> float:
    """Nearest-rank percentile (no interpolation: every value reported was measured)."""
    ordered = sorted(values)
    rank = max(1, round(share * len(ordered)))
    return ordered[min(rank, len(ordered)) - 1]


async def load(url: str, name: str, args: argparse.Namespace) -> dict:
    body = load_instance(name).to_dict()
    params = {"time_limit": args.time_limit, "workers": args.solver_workers}
    latencies: list[float] = []
    statuses: dict[int, int] = {}
    objectives: list[float] = []
    issued = 0
    began = time.perf_counter()
    gate = asyncio.Semaphore(args.concurrency)

    async def one(session: httpx.AsyncClient) -> None:
        async with gate:
            sent = time.perf_counter()
            answer = await session.post("/schedule", params=params, json=body)
            latencies.append(time.perf_counter() - sent)
            statuses[answer.status_code] = statuses.get(answer.status_code, 0) + 1
            if answer.status_code == 200 and answer.json().get("objective") is not None:
                objectives.append(answer.json()["objective"])

    async with httpx.AsyncClient(base_url=url, timeout=args.time_limit * args.requests + 30) as session:
        tasks = []
        while issued < args.requests and time.perf_counter() - began < args.max_seconds:
            await gate.acquire()  # issue only when a slot is free, so the duration bound holds
            gate.release()
            tasks.append(asyncio.create_task(one(session)))
            issued += 1
            await asyncio.sleep(0)
        await asyncio.gather(*tasks)
    elapsed = time.perf_counter() - began
    return {
        "instance": name,
        "requests": issued,
        "concurrency": args.concurrency,
        "time_limit_s": args.time_limit,
        "statuses": {str(code): count for code, count in sorted(statuses.items())},
        "elapsed_s": round(elapsed, 3),
        "requests_per_s": round(len(latencies) / elapsed, 2),
        "latency_p50_s": round(percentile(latencies, 0.50), 4),
        "latency_p90_s": round(percentile(latencies, 0.90), 4),
        "latency_p99_s": round(percentile(latencies, 0.99), 4),
        "median_objective": statistics.median(objectives) if objectives else None,
    }


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--instances", nargs="+", default=["paper-7agv", "paper-21agv"])
    parser.add_argument("--requests", type=int, default=60, help="requests per instance (a bound)")
    parser.add_argument("--max-seconds", type=float, default=60.0, help="stop issuing after this long")
    parser.add_argument("--concurrency", type=int, default=6, help="requests in flight")
    parser.add_argument("--pool", type=int, default=2, help="the service's solve pool size")
    parser.add_argument("--solver-workers", type=int, default=1, help="CP-SAT workers per solve")
    parser.add_argument("--time-limit", type=float, default=0.5, help="per-request solve limit (s)")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    settings = Settings(pool_size=args.pool, max_pending=max(64, args.concurrency), max_solver_workers=4)
    server, thread, url = start_server(settings)
    try:
        rows = [asyncio.run(load(url, name, args)) for name in args.instances]
    finally:
        server.should_exit = True
        thread.join(timeout=30)
    for row in rows:
        print(
            f"{row['instance']:<12} {row['requests']:>4} requests, {row['concurrency']} in flight, "
            f"pool {args.pool}, time_limit {row['time_limit_s']} s: {row['requests_per_s']:>6} req/s, "
            f"latency p50 {row['latency_p50_s']:.3f} s, p90 {row['latency_p90_s']:.3f} s, "
            f"p99 {row['latency_p99_s']:.3f} s, statuses {row['statuses']}, "
            f"median objective {row['median_objective']}"
        )
    if args.out:
        args.out.write_text(json.dumps({"pool": args.pool, "rows": rows}, indent=2) + "\n")
    return 0 if all(set(row["statuses"]) == {"200"} for row in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
