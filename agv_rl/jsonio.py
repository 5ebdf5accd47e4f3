"""Reading JSON from untrusted sources: size and depth limits, one-line errors.

Python's decoder recurses once per nesting level (a body of 100,000 ``[`` raises
``RecursionError``), turns a 5,000-digit number into a ``ValueError`` of its own, accepts
``NaN`` and ``Infinity`` (which are not JSON) and guesses UTF-16 or UTF-32 from byte patterns.
:func:`decode` refuses all of these as :class:`~agv_rl.errors.InputError` naming ``where``:

* text must be UTF-8 (RFC 8259 section 8.1), at most ``max_bytes`` long;
* nesting is checked *before* decoding by a scan that skips string literals, so no input
  reaches the recursive decoder deeper than ``max_depth`` (an instance document is 4 deep, a
  re-plan body 6);
* ``NaN``, ``Infinity`` and ``-Infinity`` are refused by name.
"""

from __future__ import annotations

import json
import re
from typing import Any

import numpy as np

from agv_rl.errors import InputError

MAX_DEPTH = 32
MAX_BYTES = 64 * 1024 * 1024  # a default for files; the service passes its own, smaller cap

# A string literal, escapes included; an unterminated one runs to the end of the text. The
# possessive quantifier and the end-of-text alternative keep the scan linear on any input.
_STRING = re.compile(rb'"(?:[^"\\]|\\.)*+(?:"|\\?\Z)', re.DOTALL)
_NOT_BRACKETS = bytes(set(range(256)) - set(b"[]{}"))


def nesting_depth(data: bytes) -> int:
    """The deepest bracket nesting outside string literals (0 for a scalar); vectorised, so a
    megabyte of brackets costs milliseconds, not a Python loop."""
    brackets = _STRING.sub(b"", data).translate(None, _NOT_BRACKETS)
    if not brackets:
        return 0
    codes = np.frombuffer(brackets, dtype=np.uint8)
    steps = np.where((codes == ord("[")) | (codes == ord("{")), 1, -1)
    return int(max(0, np.cumsum(steps).max()))


def _refuse_constant(name: str) -> Any:
    raise ValueError(f"{name} is not JSON")


def decode(
    data: bytes | str, where: str = "body", *, max_depth: int = MAX_DEPTH, max_bytes: int = MAX_BYTES
) -> Any:
    """``data`` decoded as JSON within the limits; :class:`InputError` naming ``where`` if not."""
    raw = data.encode("utf-8", "surrogatepass") if isinstance(data, str) else bytes(data)
    if len(raw) > max_bytes:
        raise InputError(where, f"{len(raw)} bytes", f"exceeds the limit of {max_bytes} bytes")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as error:
        raise InputError(
            where, raw[max(0, error.start - 10) : error.start + 10], f"is not UTF-8 text (byte {error.start})"
        ) from None
    if text.startswith("\ufeff"):  # a byte-order mark: tolerated, as json.load tolerates it
        text = text[1:]
    depth = nesting_depth(raw)
    if depth > max_depth:
        raise InputError(where, f"depth {depth}", f"JSON nested deeper than {max_depth} levels")
    try:
        return json.loads(text, parse_constant=_refuse_constant)
    except json.JSONDecodeError as error:
        raise InputError(
            where,
            text[max(0, error.pos - 20) : error.pos + 20],
            f"malformed JSON at line {error.lineno} column {error.colno}: {error.msg}",
        ) from None
    except (ValueError, RecursionError) as error:  # huge integers, NaN; depth is checked above
        raise InputError(where, text[:40], f"malformed JSON: {error}") from None
