"""The command line's parser class and its option types.

Every subcommand's parser is a :class:`CliParser` (argparse gives subparsers the class of their
parent), so a bad option anywhere prints exactly one line, ``agv-rl solve: error: --time-limit:
must be a positive number of seconds (got -1)``, and exits 2: no usage block, which would push
the one line that matters off a small terminal. ``agv-rl COMMAND --help`` still shows the usage.

The option types raise :class:`argparse.ArgumentTypeError` with "problem (got value)", the same
shape as :class:`agv_rl.errors.InputError`, so that the CLI's messages read alike whoever finds
the problem, the parser or the library.
"""

from __future__ import annotations

import argparse
import json
import math
import re
from typing import Any, NoReturn

EXIT_BAD_INPUT = 2

# argparse's own wordings, rewritten to "OPTION: problem (got value)"
_ARGUMENT_PREFIX = re.compile(r"^argument (?P<option>[^:]+): ")
_INVALID_CHOICE = re.compile(r"^invalid choice: (?P<got>.+?) \(choose from (?P<choices>.*)\)$")
_INVALID_VALUE = re.compile(r"^invalid (?P<kind>\w+) value: (?P<got>.+)$")


class CliParser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line on stderr and exit status 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {one_line(message, self.prog)}\n")

    def parse_args(self, args: Any = None, namespace: Any = None) -> argparse.Namespace:  # type: ignore[override]
        """As argparse's, but a stray argument is blamed on the subcommand it was given to
        (``agv-rl solve: error: unrecognized arguments: ...``), whose --help lists the options."""
        parsed, extras = self.parse_known_args(args, namespace)
        if extras:
            self._subcommand_parser(parsed).error(f"unrecognized arguments: {' '.join(extras)}")
        return parsed

    def _subcommand_parser(self, parsed: argparse.Namespace) -> argparse.ArgumentParser:
        for action in self._actions:
            if isinstance(action, argparse._SubParsersAction):
                chosen = action.choices.get(getattr(parsed, action.dest, None) or "")
                if isinstance(chosen, CliParser):
                    return chosen._subcommand_parser(parsed)
                return chosen or self
        return self


def one_line(message: str, prog: str = "agv-rl") -> str:
    """argparse's error message in the CLI's "OPTION: problem (got value)" form, on one line."""
    text = " ".join(message.split())
    match = _ARGUMENT_PREFIX.match(text)
    if match is None:  # e.g. "the following arguments are required: --out"
        return f"{text} (see {prog} --help)"
    option = match["option"].split("/")[-1]  # "-o/--out" -> "--out", the spelling users type
    problem = text[match.end() :]
    choice = _INVALID_CHOICE.match(problem)
    if choice is not None:
        choices = ", ".join(part.strip().strip("'") for part in choice["choices"].split(","))
        problem = f"must be one of {choices} (got {choice['got']})"
    value = _INVALID_VALUE.match(problem)
    if value is not None:
        kinds = {"int": "a whole number", "float": "a number"}
        problem = f"must be {kinds.get(value['kind'], 'a ' + value['kind'])} (got {value['got']})"
    return f"{option}: {problem}"


def _got(text: str) -> str:
    """The value as the user typed it: numbers bare, anything else quoted."""
    try:
        float(text)
    except ValueError:
        return repr(text)
    return text


def positive_float(text: str) -> float:
    """Seconds: a finite number above 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number of seconds (got {_got(text)})") from None
    if not value > 0 or not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a positive number of seconds (got {_got(text)})")
    return value


def positive_int(text: str) -> int:
    return _whole_number(text, minimum=1)


def non_negative_int(text: str) -> int:
    return _whole_number(text, minimum=0)


def _whole_number(text: str, *, minimum: int) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a whole number >= {minimum} (got {_got(text)})") from None
    if value < minimum:
        raise argparse.ArgumentTypeError(f"must be a whole number >= {minimum} (got {_got(text)})")
    return value


def fraction(text: str) -> float:
    """A share: a number from 0 to 1."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not 0 <= value <= 1:
        raise argparse.ArgumentTypeError(f"must be a number from 0 to 1 (got {_got(text)})")
    return value


def key_value(text: str) -> tuple[str, Any]:
    """``KEY=VALUE``; VALUE is read as JSON when it parses (64, true, [1, 2]), else as a string."""
    key, equals, raw = text.partition("=")
    if not equals or not key.strip():
        raise argparse.ArgumentTypeError(f"must be KEY=VALUE (got {_got(text)})")
    try:
        value = json.loads(raw)
    except json.JSONDecodeError:
        value = raw
    return key.strip(), value
