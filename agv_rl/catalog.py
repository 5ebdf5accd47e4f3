"""The bundled instances and their published reference figures.

Wherever agv-rl accepts an instance path it also accepts a bundled name (``paper-21agv``).
"""

from __future__ import annotations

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
    """Published figures for a paper instance (ILP sizes, CPLEX and D-Wave results); {} if none."""
    return dict(_reference().get(name, {}))
