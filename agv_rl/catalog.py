"""The bundled instances and their published reference figures.

Wherever agv-rl accepts an instance path it also accepts a bundled name (``paper-21agv``).

A published figure (the paper's CPLEX objective, its model sizes) belongs to one instance's
data, not to its name: a file called ``paper-21agv`` with one release moved is another problem,
and judging it against 17.625 would be wrong. So ``reference.json`` stores, with each paper
instance's figures, the SHA-256 of that instance's canonical JSON (:func:`content_hash`), and
:func:`published` finds figures by that hash. :func:`reference` (by name) is only for the
bundled instances themselves, e.g. in tests of the paper's tables.
"""

from __future__ import annotations

import hashlib
import json
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any

from agv_rl.errors import InstanceError
from agv_rl.instance import Instance

_PAPER = "paper"


def _paper_dir() -> Any:
    return resources.files("agv_rl").joinpath("data", _PAPER)


def bundled_names() -> list[str]:
    """Names of the bundled instances, smallest first."""
    names = [
        entry.name.removesuffix(".json")
        for entry in _paper_dir().iterdir()
        if entry.name.endswith(".json") and entry.name != "reference.json"
    ]
    return sorted(names, key=lambda name: (load_instance(name).agvs.__len__(), name))


@cache
def _load_bundled(name: str) -> Instance:
    text = _paper_dir().joinpath(f"{name}.json").read_text(encoding="utf-8")
    return Instance.from_json(text)


def load_instance(source: str | Path | Instance) -> Instance:
    """An instance from a bundled name, a path to ``agv-instance/1`` JSON, or as given."""
    if isinstance(source, Instance):
        return source
    text_source = str(source)
    if _paper_dir().joinpath(f"{text_source}.json").is_file():
        return _load_bundled(text_source)
    path = Path(text_source)
    if not path.is_file():
        raise InstanceError(
            "instance", text_source, "is neither a bundled name (see 'agv-rl instances') nor a file"
        )
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as error:
        raise InstanceError("instance", text_source, f"cannot be read: {error}") from None
    return Instance.from_json(text)


@cache
def _reference() -> dict[str, Any]:
    text = _paper_dir().joinpath("reference.json").read_text(encoding="utf-8")
    return json.loads(text)["instances"]


def reference(name: str) -> dict[str, Any]:
    """Published figures of the bundled paper instance ``name`` (ILP sizes, CPLEX and D-Wave
    results); {} if none. For an instance from elsewhere use :func:`published`."""
    return dict(_reference().get(name, {}))


# identity fields: renaming or re-describing an instance does not change the problem
_NOT_CONTENT = ("name", "description", "source")


def canonical_json(instance: Instance) -> str:
    """The instance's problem data as one canonical string: its ``agv-instance/1`` document
    without name, description and source, keys sorted, no whitespace, weights as floats (so
    that ``1`` and ``1.0`` read alike). Lists keep their order, so a file that lists the same
    AGVs in another order hashes differently: it then has no yardstick, the safe side."""
    data = instance.to_dict()
    for key in _NOT_CONTENT:
        data.pop(key, None)
    for agv in data["agvs"]:
        agv["weight"] = float(agv["weight"])
    return json.dumps(data, sort_keys=True, separators=(",", ":"), ensure_ascii=True)


def content_hash(instance: Instance) -> str:
    """``sha256:`` and the hex digest of :func:`canonical_json`; stored in reference.json."""
    return "sha256:" + hashlib.sha256(canonical_json(instance).encode("ascii")).hexdigest()


@cache
def _reference_by_hash() -> dict[str, str]:
    return {entry["sha256"]: name for name, entry in _reference().items() if "sha256" in entry}


def published(instance: Instance) -> dict[str, Any]:
    """The published figures of exactly this problem (matched by :func:`content_hash`, whatever
    the instance is called), with ``"name"``, the paper instance's name; {} if none."""
    name = _reference_by_hash().get(content_hash(instance))
    if name is None:
        return {}
    return {**reference(name), "name": name}


def published_objective(instance: Instance) -> float | None:
    """The paper's CPLEX objective for exactly this problem; None for any other instance."""
    return published(instance).get("cplex_objective")
