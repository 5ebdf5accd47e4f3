"""The ``agv-rl`` command line: one module per group of subcommands, each with ``register``.

Bad input of any kind prints one line on stderr and exits 2; no traceback reaches the user.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import logging
import os
import sys
from collections.abc import Iterator, Sequence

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


class _StderrNotice(logging.Handler):
    """The package's notices as ``agv-rl: ...`` lines on whatever ``sys.stderr`` is when they come."""

    def emit(self, record: logging.LogRecord) -> None:
        print(f"agv-rl: {record.getMessage()}", file=sys.stderr, flush=True)


@contextlib.contextmanager
def _notices_on_stderr() -> Iterator[None]:
    """For one command: the ``agv_rl`` logger's INFO notices (a kernel compiling) on stderr."""
    logger = logging.getLogger("agv_rl")
    handler, level = _StderrNotice(), logger.level
    logger.addHandler(handler)
    logger.setLevel(logging.INFO)
    try:
        yield
    finally:
        logger.removeHandler(handler)
        logger.setLevel(level)


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        with _notices_on_stderr():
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
