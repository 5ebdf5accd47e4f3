"""The ``agv-rl`` command line: one module per group of subcommands, each with ``register``.

Bad input of any kind prints one line on stderr and exits 2; no traceback reaches the user.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence

from agv_rl.cli.parsing import EXIT_BAD_INPUT, CliParser
from agv_rl.errors import AgvRlError

# Each module defines register(subparsers); a subcommand's parser sets `handler`.
COMMAND_MODULES = (
    "agv_rl.cli.core",
    "agv_rl.cli.replan",
    "agv_rl.cli.quantum",
    "agv_rl.cli.generate",
    "agv_rl.cli.plot",
    "agv_rl.cli.serve",
    "agv_rl.cli.train",
    "agv_rl.cli.evaluate",
    "agv_rl.cli.sweep",
)


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("agv-rl")
    except PackageNotFoundError:  # running from a source tree that was never installed
        return "unknown"


def build_parser() -> argparse.ArgumentParser:
    # every subcommand's parser inherits CliParser: one-line errors, exit 2
    parser = CliParser(
        prog="agv-rl",
        description="RL-assisted hybrid scheduling of automated guided vehicles (AGVs).",
    )
    parser.add_argument("--version", action="version", version=f"agv-rl {_version()}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.handler(args) or 0)
    except AgvRlError as error:
        print(f"agv-rl: error: {error}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except BrokenPipeError:  # output piped into `head` and the like: not an error
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except OSError as error:
        print(f"agv-rl: error: {error.filename or ''}: {error.strerror or error}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("agv-rl: interrupted", file=sys.stderr)
        return 130
    except Exception as error:  # a bug: one line for users, the traceback on request
        if os.environ.get("AGV_RL_DEBUG"):
            raise
        print(
            f"agv-rl: internal error: {type(error).__name__}: {error} "
            "(set AGV_RL_DEBUG=1 for the traceback, and please report it)",
            file=sys.stderr,
        )
        return 1


if __name__ == "__main__":
    sys.exit(main())
