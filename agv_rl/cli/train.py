"""``agv-rl train``: train a PPO zone-order policy from a config file.

The training code lives in the top-level ``training`` package; it is imported only when this
subcommand runs, so the library itself never depends on it.
"""

from __future__ import annotations

import argparse
import importlib
from dataclasses import replace
from pathlib import Path

from agv_rl.errors import InputError, MissingDependency


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "train",
        help="train a PPO policy bundle from a config",
        description="Train MaskablePPO on generated instances as the config describes "
        "(training/configs/*.toml) and write a policy bundle (.safetensors).",
    )
    parser.add_argument("--config", type=Path, required=True, metavar="FILE", help="TOML config")
    parser.add_argument(
        "--resume",
        type=Path,
        metavar="CHECKPOINT",
        help="continue from a checkpoint .zip written by an earlier run",
    )
    parser.add_argument(
        "--out",
        type=Path,
        metavar="BUNDLE",
        help="where to write the bundle (default: OUTPUT_DIR/policy.safetensors)",
    )
    parser.add_argument(
        "--ray",
        nargs="?",
        const="local",
        metavar="ADDRESS",
        help="solve the imitation labels as Ray tasks: 'local' (the default) starts Ray here, "
        "'auto' or ray://HOST:PORT joins a cluster (overrides imitation.ray; needs agv-rl[cluster])",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.set_defaults(handler=_train)


def _train(args: argparse.Namespace) -> int:
    try:
        config_module = importlib.import_module("training.config")
        train_module = importlib.import_module("training.train")
    except ModuleNotFoundError as error:
        if (error.name or "").split(".")[0] != "training":
            raise MissingDependency(error.name or "stable-baselines3", "rl") from None
        raise InputError(
            "train",
            str(error),
            "the training package is not installed: pip install -e '.[rl]' from a checkout of agv-rl",
        ) from None
    config = config_module.load_config(args.config)
    if args.ray is not None:
        config = replace(config, imitation=replace(config.imitation, ray=args.ray))
    if args.resume is not None and not args.resume.is_file():
        raise InputError("--resume", str(args.resume), "no such checkpoint")
    bundle = train_module.train(
        config, resume=args.resume, progress_bar=not args.no_progress, bundle=args.out
    )
    print(f"policy bundle written to {bundle}")
    return 0
