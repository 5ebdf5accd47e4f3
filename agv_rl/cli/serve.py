"""``agv-rl serve``: the HTTP service on uvicorn (see agv_rl.service)."""

from __future__ import annotations

import argparse
import importlib.util
import sys

from agv_rl.cli.core import positive_float, positive_int
from agv_rl.errors import MissingDependency

LOOPBACK = ("127.0.0.1", "localhost", "::1")
RL_PACKAGES = ("torch", "safetensors", "stable_baselines3")  # what loading a bundle imports


def rl_installed() -> bool:
    return all(importlib.util.find_spec(name) is not None for name in RL_PACKAGES)


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "serve",
        help="run the HTTP scheduling service",
        description="Serve POST /schedule, POST /reschedule, POST /plot and GET /health (OpenAPI "
        "docs at /docs). Every cap also reads an environment variable (AGV_RL_MAX_AGVS, "
        "AGV_RL_MAX_BODY_BYTES, AGV_RL_MAX_TIME_LIMIT, AGV_RL_DEFAULT_TIME_LIMIT, AGV_RL_POOL_SIZE, "
        "AGV_RL_SOLVER_WORKERS, AGV_RL_MAX_SOLVER_WORKERS, AGV_RL_MAX_PENDING); a flag wins.",
    )
    parser.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    parser.add_argument(
        "--policy",
        default=None,
        metavar="bundled|PATH|none",
        help="the PPO bundle behind warm_start=ppo, which /schedule uses unless told otherwise: "
        "bundled = the shipped one, PATH = a bundle file, none = no policy (default: bundled "
        "when the rl extra is installed, else none); loaded once at start-up",
    )
    parser.add_argument("--port", type=int, default=8000, help="port (default 8000)")
    parser.add_argument(
        "--workers",
        type=positive_int,
        default=None,
        metavar="N",
        help="solves run at once, in a thread pool (default 2)",
    )
    parser.add_argument(
        "--solver-workers",
        type=positive_int,
        default=None,
        metavar="N",
        help="CP-SAT workers per solve (default 1)",
    )
    parser.add_argument(
        "--max-agvs", type=positive_int, default=None, metavar="N", help="AGVs per instance (500)"
    )
    parser.add_argument(
        "--max-body-bytes", type=positive_int, default=None, metavar="N", help="body size (1000000)"
    )
    parser.add_argument(
        "--max-time-limit",
        type=positive_float,
        default=None,
        metavar="S",
        help="largest time_limit a request may ask (30)",
    )
    parser.add_argument(
        "--default-time-limit",
        type=positive_float,
        default=None,
        metavar="S",
        help="time_limit if none is asked (5)",
    )
    parser.add_argument(
        "--max-pending",
        type=positive_int,
        default=None,
        metavar="N",
        help="requests running or waiting (64); then 503",
    )
    parser.add_argument(
        "--log-level",
        default="info",
        choices=("critical", "error", "warning", "info", "debug"),
        help="uvicorn's log level (default: info)",
    )
    parser.set_defaults(handler=_serve)


def _serve(args: argparse.Namespace) -> int:
    from agv_rl.service import Settings, create_app, load_policy

    try:
        import uvicorn
    except ImportError:
        raise MissingDependency("uvicorn", "serve") from None
    settings = Settings.from_env(
        pool_size=args.workers,
        solver_workers=args.solver_workers,
        max_agvs=args.max_agvs,
        max_body_bytes=args.max_body_bytes,
        max_time_limit=args.max_time_limit,
        default_time_limit=args.default_time_limit,
        max_pending=args.max_pending,
    )
    policy = args.policy or ("bundled" if rl_installed() else "none")
    served = load_policy(policy)  # a broken bundle stops the start here, with one line
    if served is not None:
        print(
            f"agv-rl: serving policy {served.name} ({served.path}, sha256 {served.sha256[:12]})",
            file=sys.stderr,
        )
    if args.host not in LOOPBACK:
        print(f"agv-rl: warning: serving on {args.host}, reachable beyond this machine", file=sys.stderr)
    uvicorn.run(create_app(settings, served), host=args.host, port=args.port, log_level=args.log_level)
    return 0
