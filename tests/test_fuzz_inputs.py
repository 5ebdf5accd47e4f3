"""Random mutations of valid documents never give a 500, a traceback or an internal error.

Each example takes a valid document (an instance, or a re-plan body), mutates it (a value
swapped for another JSON value, huge numbers and NaN included, a key or element deleted, an
element duplicated) or its bytes (truncated, a byte overwritten, bytes inserted), and sends it
to the service and to ``agv-rl solve``. Whatever comes back is a 200 whose timetable our
validator accepts, or a 4xx / exit 2 with one line naming a field. Derandomised: runs repeat.
"""

from __future__ import annotations

import contextlib
import io
import json
import random
from pathlib import Path
from typing import Any

import httpx
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agv_rl.catalog import load_instance
from agv_rl.cli import main
from agv_rl.errors import InputError
from agv_rl.instance import Instance
from agv_rl.schedule import Schedule
from agv_rl.service import create_app
from agv_rl.solvers import solve
from tests.test_service import RL, SETTINGS, running

pytestmark = pytest.mark.slow  # some hundreds of solves

BASE = load_instance("paper-4agv").to_dict()
PLAN = solve("paper-4agv", "cpsat", time_limit=2, workers=1).to_dict()
REPLAN = {
    "instance": BASE,
    "schedule": PLAN,
    "now": 12,
    "changes": [{"kind": "delay", "agv": BASE["agvs"][0]["id"], "zone": "s2", "earliest_enter": 30}],
}
FUZZ = settings(
    max_examples=300,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)

numbers = st.one_of(
    st.integers(-5, 60),
    st.integers(-(2**70), 2**70),
    st.sampled_from([0, 1, 10**9, 10**9 + 1, 2**31, 2**53, 2**62, 2**63, 2**64]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([1e30, -1e30, 1e300, 0.5, 2.0**62]),
)
scalars = st.one_of(
    numbers, st.booleans(), st.none(), st.text(max_size=8), st.sampled_from(["s0", "s1", "s2"])
)
values = st.recursive(
    scalars,
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=6), inner, max_size=3),
    max_leaves=6,
)


def _paths(document: Any, prefix: tuple = ()) -> list[tuple]:
    """Every place in ``document`` (the root excluded)."""
    found = []
    items = document.items() if isinstance(document, dict) else enumerate(document)
    for key, value in items:
        found.append((*prefix, key))
        if isinstance(value, dict | list):
            found.extend(_paths(value, (*prefix, key)))
    return found


@st.composite
def mutated(draw: Any, base: dict) -> bytes:
    document = json.loads(json.dumps(base))
    # uniform over places: hypothesis's own choices lean towards the first one, its "simplest"
    chance = random.Random(draw(st.integers(0, 2**32)))
    for _ in range(draw(st.integers(1, 3))):
        paths = _paths(document)
        if not paths:
            break
        path = chance.choice(paths)
        parent = document
        for key in path[:-1]:
            parent = parent[key]
        action = draw(st.sampled_from(["replace", "replace", "replace", "delete", "duplicate"]))
        if action == "replace":
            parent[path[-1]] = draw(values)
        elif action == "delete":
            del parent[path[-1]]
        elif isinstance(parent[path[-1]], list) and parent[path[-1]]:
            parent[path[-1]].append(parent[path[-1]][0])
    body = json.dumps(document).encode()
    cut = draw(st.sampled_from(["none", "none", "none", "truncate", "overwrite", "insert"]))
    if cut == "truncate":
        body = body[: draw(st.integers(0, len(body)))]
    elif cut == "overwrite" and body:
        at = draw(st.integers(0, len(body) - 1))
        body = body[:at] + bytes([draw(st.integers(0, 255))]) + body[at + 1 :]
    elif cut == "insert":
        at = draw(st.integers(0, len(body)))
        body = body[:at] + draw(st.binary(min_size=1, max_size=8)) + body[at:]
    return body


@pytest.fixture(scope="module")
def fuzz_client():
    with (
        running(create_app(SETTINGS, policy="bundled" if RL else None)) as url,
        httpx.Client(base_url=url, timeout=60) as client,
    ):
        yield client


def _check_answer(answer: httpx.Response, instance_data: Any) -> None:
    assert answer.status_code < 500, answer.text
    assert "Traceback" not in answer.text
    if answer.status_code != 200:
        error = answer.json()
        assert set(error) == {"detail", "field"} and "\n" not in error["detail"]
        return
    document = answer.json()
    if document.get("objective") is not None:
        instance = Instance.from_dict(instance_data)
        assert Schedule.from_dict(document, instance).violations() == []


def _decoded(body: bytes) -> Any:
    try:
        return json.loads(body)
    except (ValueError, RecursionError):
        return None


@FUZZ
@given(body=mutated(BASE))
def test_mutated_instances_never_break_the_service(fuzz_client, body):
    answer = fuzz_client.post(
        "/schedule", params={"time_limit": 0.3}, content=body, headers={"content-type": "application/json"}
    )
    _check_answer(answer, _decoded(body))


@FUZZ
@given(body=mutated(REPLAN))
def test_mutated_replan_bodies_never_break_the_service(fuzz_client, body):
    answer = fuzz_client.post(
        "/reschedule", params={"time_limit": 0.3}, content=body, headers={"content-type": "application/json"}
    )
    if answer.status_code == 200 and answer.json().get("objective") is not None:
        _check_answer(answer, answer.json()["replan_instance"])  # a timetable carries its instance
    else:  # an error, or no timetable within the limit (under load, a 0.3 s re-plan may find none)
        _check_answer(answer, None)


@settings(FUZZ, max_examples=200)
@given(body=mutated(BASE))
def test_mutated_instances_never_break_the_cli(tmp_path_factory, body):
    path = Path(tmp_path_factory.mktemp("fuzz")) / "instance.json"
    path.write_bytes(body)
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(["solve", str(path), "--time-limit", "0.3", "--workers", "1"])
    assert code in (0, 1, 2), err.getvalue()
    assert "internal error" not in err.getvalue() and "Traceback" not in err.getvalue() + out.getvalue()
    if code == 2:
        assert err.getvalue().count("\n") == 1 and err.getvalue().startswith("agv-rl: error: ")
    if code == 0:  # a timetable was printed, so the instance parsed and the answer validated
        try:
            Instance.from_json(body)
        except InputError:
            pytest.fail("the CLI solved an instance that does not parse")
