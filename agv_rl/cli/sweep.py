"""``agv-rl sweep``: several training configs as Ray Tune trials; the best trial's bundle kept.

Like ``agv-rl train``, the training code (``training.sweep``) is imported only when this runs.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path

from agv_rl.errors import InputError, MissingDependency


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "sweep",
        help="run a grid or samples of training configs on Ray Tune",
        description="Run every trial of a sweep file (a training config with a [sweep] table: "
        "see training/sweep.py) as one training run on Ray Tune, and write the bundle of the "
        "trial with the best validation score to sweep.bundle.",
    )
    parser.add_argument("--config", type=Path, required=True, metavar="FILE", help="sweep TOML")
    parser.add_argument(
        "--ray",
        nargs="?",
        const="local",
        default="local",
        metavar="ADDRESS",
        help="'local' (the default) starts Ray here, 'auto' or ray://HOST:PORT joins a cluster",
    )
    parser.add_argument(
        "--resume", action="store_true", help="go on with the sweep in sweep.storage/sweep.name"
    )
    parser.add_argument("--quiet", action="store_true", help="no trial status from Tune")
    parser.set_defaults(handler=_sweep)


def _sweep(args: argparse.Namespace) -> int:
    from agv_rl.cluster import connect, require_ray

    require_ray()
    try:
        sweeps = importlib.import_module("training.sweep")
    except ModuleNotFoundError as error:
        if (error.name or "").split(".")[0] != "training":
            raise MissingDependency(error.name or "stable-baselines3", "rl") from None
        raise InputError("sweep", str(error), "the training package is not installed") from None
    sweep = sweeps.load_sweep(args.config)
    owned = connect(args.ray)
    try:
        bundle, best = sweeps.run_sweep(sweep, resume=args.resume, verbose=0 if args.quiet else 1)
    finally:
        if owned:
            require_ray().shutdown()
    print(f"best trial: {best['overrides']} ({sweeps.METRIC} {best[sweeps.METRIC]:.4f})")
    print(f"policy bundle written to {bundle}")
    if best["unfinished"]:  # Tune stopped on Ctrl-C and saved its state
        print(
            f"agv-rl: {best['unfinished']} trial(s) unfinished; the bundle is the best so far: "
            "run again with --resume to go on",
            file=sys.stderr,
        )
        return 130
    return 0
