"""The HTTP service, run for real: uvicorn on a loopback port, httpx as the client."""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import json
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import pytest
import uvicorn

from agv_rl.catalog import load_instance
from agv_rl.cli.serve import rl_installed
from agv_rl.errors import InputError
from agv_rl.instance import MAX_TIME, Instance
from agv_rl.policies.ppo import bundled_policy_path, read_metadata
from agv_rl.schedule import Schedule
from agv_rl.service import HttpError, Settings, SolvePool, create_app, warm_start_of
from agv_rl.solvers import SOLVERS

SETTINGS = Settings(
    max_agvs=30,
    max_body_bytes=100_000,
    max_time_limit=5.0,
    default_time_limit=1.0,
    pool_size=2,
    solver_workers=1,
    max_pending=64,
)
PAPER7 = load_instance("paper-7agv").to_dict()
RL = rl_installed()  # the policy's tests need the rl extra; the rest run without it
# the shipped bundle's name as its own metadata gives it (the config's name)
SHIPPED = read_metadata(bundled_policy_path())["config"]["name"] if RL else None
needs_rl = pytest.mark.skipif(not RL, reason="needs the rl extra (torch, safetensors, stable-baselines3)")


def exploding_solver(instance: Instance, **options: object) -> None:
    """A backend with a bug, registered for one test."""
    raise RuntimeError("the backend fell over")


@contextlib.contextmanager
def running(app):
    """``app`` on uvicorn in a thread on a loopback port; yields its base URL."""
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=0, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not server.started:
        if time.monotonic() > deadline or not thread.is_alive():
            pytest.fail("the test server did not start")
        time.sleep(0.05)
    port = server.servers[0].sockets[0].getsockname()[1]
    try:
        yield f"http://127.0.0.1:{port}"
    finally:
        server.should_exit = True
        thread.join(timeout=15)


@pytest.fixture(scope="module")
def base_url():
    """The service with the bundled policy, as ``agv-rl serve`` runs it by default."""
    with running(create_app(SETTINGS, policy="bundled" if RL else None)) as url:
        yield url


@pytest.fixture
def client(base_url):
    with httpx.Client(base_url=base_url, timeout=30) as session:
        yield session


def validated(document: dict, instance_data: dict) -> Schedule:
    """The answer read back against its instance and passed through our validator."""
    schedule = Schedule.from_dict(document, Instance.from_dict(instance_data))
    assert schedule.violations() == []
    return schedule


def test_health_and_docs(client):
    health = client.get("/health")
    assert health.status_code == 200 and health.json()["status"] == "ok"
    assert health.json()["limits"]["max_agvs"] == 30
    spec = client.get("/openapi.json").json()
    assert {"/schedule", "/reschedule", "/plot", "/health"} <= set(spec["paths"])
    assert "requestBody" in spec["paths"]["/schedule"]["post"]
    assert client.get("/docs").status_code == 200


@needs_rl
def test_health_names_the_loaded_policy(client):
    policy = client.get("/health").json()["policy"]
    assert policy["name"] == SHIPPED and policy["format"] == "agv-rl-policy/1"
    assert policy["file"] == bundled_policy_path().name and isinstance(policy["training_steps"], int)
    assert policy["learned_guard"] is True  # the shipped bundle carries one: ppo@learnedguard works
    assert policy["raw_actor"] is True  # and a raw actor, which ppo@raw runs
    assert policy["rule_prior"] == {"rule": "weighted_shortest", "strength": 4.0}
    assert policy["sha256"] == hashlib.sha256(bundled_policy_path().read_bytes()).hexdigest()


def test_schedule_returns_a_validated_timetable_with_timings(client):
    answer = client.post("/schedule", params={"time_limit": 2}, json=PAPER7)
    assert answer.status_code == 200
    document = answer.json()
    assert document["format"] == "agv-schedule/1" and document["status"] == "optimal"
    assert document["objective"] == pytest.approx(4.25)
    assert set(document["timings"]) == {"queue_s", "solve_s", "total_s"}
    validated(document, PAPER7)


@needs_rl
def test_schedule_is_warm_started_by_the_loaded_policy_by_default(client):
    document = client.post("/schedule", params={"time_limit": 2}, json=PAPER7).json()
    warm = document["info"]["warm_start"]
    assert warm["source"] == "ppo" and warm["mode"] == "hint"
    assert warm["policy"] == SHIPPED and len(warm["policy_sha256"]) == 64
    assert warm["propose_s"] > 0 and warm["objective"] is not None  # the policy's own timetable
    assert warm["first_objective"] >= warm["final_objective"] == document["objective"]
    assert 0 < warm["first_s"] <= warm["final_s"] <= document["runtime_s"]
    assert document["solver"] == "cpsat/tight+ppo:hint"
    validated(document, PAPER7)


@pytest.mark.parametrize(
    ("params", "solver", "fixed"),
    [
        ({"warm_start": "rule:fcfs", "mode": "fix"}, "cpsat/tight+rule:fcfs:fix", True),
        ({"warm_start": "ppo@raw"}, "cpsat/tight+ppo@raw:hint", False),
        ({"warm_start": "ppo-alone@guard"}, "cpsat/tight+ppo-alone@guard:hint", False),
        (
            {"warm_start": "rule:least-slack@guard", "mode": "hint"},
            "cpsat/tight+rule:least-slack@guard:hint",
            False,
        ),
    ],
)
def test_the_request_chooses_the_warm_start_and_mode(client, params, solver, fixed):
    if "ppo" in params["warm_start"] and not RL:
        pytest.skip("needs the rl extra")
    document = client.post("/schedule", params={"time_limit": 1, **params}, json=PAPER7).json()
    assert document["solver"] == solver
    assert (document["info"]["warm_start"]["fixed_pairs"] > 0) is fixed
    validated(document, PAPER7)


def test_the_proposals_timetable_answers_when_the_solver_finds_none(client, monkeypatch):
    import agv_rl.warmstart
    from agv_rl.result import Result

    def finds_nothing(instance, **options):  # CP-SAT out of time before any timetable
        return Result("unknown", "cpsat/tight", 0.1)

    monkeypatch.setattr(agv_rl.warmstart, "solve_cpsat", finds_nothing)
    document = client.post("/schedule", params={"warm_start": "rule:fcfs"}, json=PAPER7).json()
    assert document["status"] == "feasible" and document["objective"] == pytest.approx(4.35)  # FCFS's own
    assert "proposal" in document["info"]["warm_start"]["answer"]
    validated(document, PAPER7)


def test_warm_start_none_solves_cold(client):
    document = client.post("/schedule", params={"time_limit": 1, "warm_start": "none"}, json=PAPER7).json()
    assert document["solver"] == "cpsat/tight" and "warm_start" not in document.get("info", {})
    validated(document, PAPER7)


@pytest.mark.parametrize(
    ("params", "field", "says"),
    [
        ({"warm_start": "rule:no-such"}, "warm_start", "unknown rule"),
        ({"warm_start": "dqn"}, "warm_start", "ppo, ppo-alone, ppo-race, rule:NAME or none"),
        ({"warm_start": "ppo:/etc/passwd"}, "warm_start", "not taken over HTTP"),
        ({"warm_start": "ppo-alone:/etc/passwd@raw"}, "warm_start", "not taken over HTTP"),
        ({"mode": "sometimes"}, "mode", "hint, fix"),
        ({"solver": "qubo-sa", "mode": "fix"}, "mode", "cpsat only"),
        ({"solver": "qubo-sa", "workers": 2}, "workers", "not an option of solver qubo-sa"),
        ({"solver": "dimod-exact", "time_limit": 1}, "time_limit", "not an option of solver dimod-exact"),
        ({"solver": "rule:fcfs", "warm_start": "rule:fcfs"}, "warm_start", "not an option of solver"),
    ],
)
def test_warm_start_and_solver_options_are_refused_by_name(client, params, field, says):
    answer = client.post("/schedule", params=params, json=load_instance("paper-2agv").to_dict())
    assert answer.status_code == 422, answer.text
    assert answer.json()["field"] == field and says in answer.json()["detail"]


def test_without_a_loaded_policy_ppo_is_refused_and_the_default_is_cold():
    with pytest.raises(HttpError) as refused:
        warm_start_of("ppo", None, None, ("hint", "fix"))
    assert refused.value.status == 422 and "no policy is loaded" in refused.value.message
    assert warm_start_of(None, None, None, ("hint", "fix")).spec is None
    assert warm_start_of("rule:fcfs", None, None, ("hint", "fix", "lns")).mode == "hint"
    assert warm_start_of(None, "lns", None, ("hint", "fix", "lns")).mode == "lns"  # modes come from warmstart


@pytest.mark.parametrize(
    ("solver", "name", "status"),
    [("qubo-sa", "paper-2agv", 200), ("dimod-exact", "paper-tiny", 200)],
)
def test_annealers_and_the_exact_sampler_answer_over_http(client, solver, name, status):
    pytest.importorskip("dwave.samplers" if solver == "qubo-sa" else "dimod")
    data = load_instance(name).to_dict()
    answer = client.post("/schedule", params={"solver": solver}, json=data)
    assert answer.status_code == status, answer.text
    assert answer.json()["objective"] is not None
    validated(answer.json(), data)


def test_dwave_cqm_without_a_token_is_one_clear_line(client, monkeypatch):
    pytest.importorskip("dwave.system")
    import agv_rl.quantum.leap as leap

    monkeypatch.setattr(leap, "configured_token", lambda: None)
    answer = client.post(
        "/schedule", params={"solver": "dwave-cqm"}, json=load_instance("paper-tiny").to_dict()
    )
    assert answer.status_code == 503
    assert "no D-Wave Leap API token" in answer.json()["detail"] and "\n" not in answer.json()["detail"]


def test_every_registered_solver_is_reachable_with_the_defaults(client, monkeypatch):
    import agv_rl.quantum.leap as leap  # imports no optional package itself

    monkeypatch.setattr(leap, "configured_token", lambda: None)
    data = load_instance("paper-tiny").to_dict()
    for solver in [*SOLVERS, "rule:fcfs"]:
        answer = client.post("/schedule", params={"solver": solver}, json=data)
        # 503: Leap out of reach; 501: the solver's optional package is not installed
        assert answer.status_code in (200, 501, 503), f"{solver}: {answer.text}"
        if answer.status_code == 200:
            validated(answer.json(), data)


@pytest.fixture(scope="module")
def replan_body(base_url) -> dict:
    """A re-plan of paper-7agv at 16 with AGV 0 delayed to 30 on its way to s2."""
    with httpx.Client(base_url=base_url, timeout=30) as session:
        plan = session.post("/schedule", params={"time_limit": 1, "warm_start": "none"}, json=PAPER7).json()
    delay = {"kind": "delay", "agv": 0, "zone": "s2", "earliest_enter": 30}
    return {"instance": PAPER7, "schedule": plan, "now": 16, "changes": [delay]}


def replanned_answer(client, body: dict, **params) -> dict:
    """The answer of a /reschedule, validated, with the past before ``now`` kept."""
    answer = client.post("/reschedule", params={"time_limit": 1, **params}, json=body)
    assert answer.status_code == 200, answer.text
    document = answer.json()
    replanned = validated(document, document["replan_instance"])
    previous = Schedule.from_dict(body["schedule"], Instance.from_dict(body["instance"]))
    for key, time_in in previous.enter.items():
        if time_in < body["now"]:
            assert replanned.enter[key] == time_in
    return document


@pytest.mark.parametrize("mode", ["hint", "fix", "lns"])
def test_reschedule_takes_a_rule_warm_start_and_every_mode(client, replan_body, mode):
    document = replanned_answer(client, replan_body, warm_start="rule:fcfs", mode=mode)
    warm = document["info"]["warm_start"]
    assert warm["source"] == "rule:fcfs" and warm["mode"] == mode
    assert warm["objective"] is not None and warm["propose_s"] >= 0
    assert warm["used_as_hint"] == (warm["hint"] == "proposer")
    assert document["objective"] <= warm["objective"] + 1e-9
    assert document["objective"] <= document["info"]["replan"]["hint_objective"] + 1e-9


@needs_rl
@pytest.mark.parametrize("params", [{"warm_start": "ppo"}, {}])
def test_reschedule_is_warm_started_by_the_loaded_policy(client, replan_body, params):
    document = replanned_answer(client, replan_body, **params)
    warm = document["info"]["warm_start"]
    assert warm["source"] == "ppo" and warm["mode"] == "hint"
    loaded = client.get("/health").json()["policy"]
    assert warm["policy"] == loaded["name"] and warm["policy_sha256"] == loaded["sha256"]
    assert warm["objective"] is not None and document["objective"] <= warm["objective"] + 1e-9


def test_reschedule_warm_start_none_is_cold(client, replan_body):
    document = replanned_answer(client, replan_body, warm_start="none")
    assert "warm_start" not in document["info"]


@pytest.mark.parametrize(
    ("params", "field", "says"),
    [
        ({"warm_start": "rule:no-such"}, "warm_start", "unknown rule"),
        ({"warm_start": "dqn"}, "warm_start", "ppo, ppo-alone, ppo-race, rule:NAME or none"),
        ({"warm_start": "ppo:/etc/passwd"}, "warm_start", "not taken over HTTP"),
        ({"warm_start": "ppo-alone:/etc/passwd@raw"}, "warm_start", "not taken over HTTP"),
        ({"mode": "sometimes"}, "mode", "hint, fix, lns"),
    ],
)
def test_reschedule_refuses_bad_warm_starts_by_name(client, replan_body, params, field, says):
    answer = client.post("/reschedule", params=params, json=replan_body)
    assert answer.status_code == 422, answer.text
    assert answer.json()["field"] == field and says in answer.json()["detail"]
    far = client.post("/reschedule", json={**replan_body, "now": 2**62})
    assert far.status_code == 422 and far.json()["field"] == "now"


def test_reschedule_after_a_delay_keeps_the_past(client):
    plan = client.post("/schedule", params={"time_limit": 2}, json=PAPER7).json()
    body = {
        "instance": PAPER7,
        "schedule": plan,
        "now": 16,
        "changes": [{"kind": "delay", "agv": 0, "zone": "s2", "earliest_enter": 30}],
    }
    answer = client.post("/reschedule", params={"time_limit": 1}, json=body)
    assert answer.status_code == 200, answer.text
    document = answer.json()
    replanned = validated(document, document["replan_instance"])
    previous = Schedule.from_dict(plan, Instance.from_dict(PAPER7))
    for key, time_in in previous.enter.items():
        if time_in < 16:
            assert replanned.enter[key] == time_in
    assert replanned.enter[(0, "s2")] >= 30
    assert document["info"]["replan"]["now"] == 16
    assert (
        client.post("/reschedule", params={"time_limit": 1, "elastic_windows": "true"}, json=body).status_code
        == 200
    )
    # the answer is enough to re-plan again
    again = {"instance": document["replan_instance"], "schedule": document, "now": 20, "changes": []}
    assert client.post("/reschedule", params={"time_limit": 1}, json=again).status_code == 200


def test_reschedule_with_a_bad_change_names_the_field(client):
    plan = client.post("/schedule", params={"time_limit": 1}, json=PAPER7).json()
    body = {"instance": PAPER7, "schedule": plan, "now": 16, "changes": [{"kind": "remove_agv", "agv": 99}]}
    answer = client.post("/reschedule", json=body)
    assert answer.status_code == 422
    assert answer.json()["field"] == "changes[0].agv"
    missing = client.post("/reschedule", json={"instance": PAPER7, "schedule": plan})
    assert missing.status_code == 422 and missing.json()["field"] == "now"


@pytest.mark.parametrize(
    ("body", "field"),
    [
        (b"{not json", "body"),
        (json.dumps({**PAPER7, "format": "agv-instance/9"}).encode(), "format"),
        (
            json.dumps({**PAPER7, "agvs": [{"id": 0, "route": ["s0", "s9"], "release": 0}]}).encode(),
            "agvs[0].route[1]",
        ),
        (json.dumps({**PAPER7, "d_max": -3}).encode(), "d_max"),
    ],
)
def test_malformed_bodies_get_422_naming_the_field(client, body, field):
    answer = client.post("/schedule", content=body, headers={"content-type": "application/json"})
    assert answer.status_code == 422
    error = answer.json()
    assert error["field"] == field and field in error["detail"]
    assert "Traceback" not in answer.text


def _paper2_with(**agv0: object) -> dict:
    data = load_instance("paper-2agv").to_dict()
    data["agvs"][0].update(agv0)
    return data


@pytest.mark.parametrize(
    ("data", "field"),
    [
        (_paper2_with(release=1e30), "agvs[0].release"),
        (_paper2_with(release=2**62), "agvs[0].release"),
        (_paper2_with(d_max=MAX_TIME + 1), "agvs[0].d_max"),
        (_paper2_with(weight=1e30), "agvs[0].weight"),
        ({**load_instance("paper-2agv").to_dict(), "zone_time": 2**70}, "zone_time"),
    ],
)
def test_numbers_beyond_the_limits_are_422_naming_the_field(client, data, field):
    answer = client.post("/schedule", json=data)
    assert answer.status_code == 422 and answer.json()["field"] == field, answer.text


def test_the_largest_numbers_allowed_still_solve(client):
    """At the limits CP-SAT, the rules and the policy work, far from any overflow."""
    data = load_instance("paper-4agv").to_dict()
    data.update(d_max=MAX_TIME, big_m=MAX_TIME)
    for agv in data["agvs"]:
        agv["release"] = MAX_TIME - agv["release"]
    for lane in data["lanes"]:
        lane.update(length=MAX_TIME // 2, headway=MAX_TIME // 3)
    for params in ({}, {"warm_start": "none", "formulation": "paper"}, {"solver": "rule:fcfs"}):
        answer = client.post("/schedule", params={"time_limit": 2, **params}, json=data)
        assert answer.status_code == 200, answer.text
        assert answer.json()["status"] in ("optimal", "feasible"), params
        validated(answer.json(), data)


@pytest.mark.parametrize(
    "body",
    [
        b"[" * 100_000,
        b'{"agvs": ' * 10_000,
        json.dumps(PAPER7).encode()[:700],  # truncated
        b"\xff\xfe\x00{}",  # not UTF-8
        json.dumps(PAPER7).encode("utf-16"),
        b'{"format": NaN}',
        b'{"d_max": ' + b"9" * 5000 + b"}",  # past Python's digit limit for int()
        b"",
    ],
)
def test_bodies_that_are_not_json_are_422_never_500(client, body):
    answer = client.post("/schedule", content=body, headers={"content-type": "application/json"})
    assert answer.status_code == 422 and answer.json()["field"] == "body", answer.text
    assert "Traceback" not in answer.text and "\n" not in answer.json()["detail"]


def test_oversized_bodies_get_413(client):
    padding = {**PAPER7, "description": "x" * 200_000}
    assert client.post("/schedule", json=padding).status_code == 413

    def chunks():  # no Content-Length: the server must count while it reads
        yield json.dumps(PAPER7)[:-1].encode()
        for _ in range(30):
            yield b" " * 10_000
        yield b"}"

    answer = client.post("/schedule", content=chunks(), headers={"content-type": "application/json"})
    assert answer.status_code == 413 and answer.json()["field"] == "body"


def test_caps_on_agvs_and_time_limit_get_422(client):
    big = load_instance("paper-21agv").to_dict()
    big["agvs"] = big["agvs"] + [{**agv, "id": 100 + agv["id"]} for agv in big["agvs"]]
    answer = client.post("/schedule", json=big)
    assert answer.status_code == 422 and answer.json()["field"] == "agvs"
    slow = client.post("/schedule", params={"time_limit": 60}, json=PAPER7)
    assert slow.status_code == 422 and slow.json()["field"] == "time_limit"
    greedy = client.post("/schedule", params={"workers": 64}, json=PAPER7)
    assert greedy.status_code == 422 and greedy.json()["field"] == "workers"
    unknown = client.post("/schedule", params={"solver": "no-such"}, json=PAPER7)
    assert unknown.status_code == 422 and unknown.json()["field"] == "solver"


@needs_rl
def test_twenty_concurrent_warm_started_requests_all_succeed(base_url):
    async def one(session: httpx.AsyncClient, index: int) -> httpx.Response:
        return await session.post("/schedule", params={"time_limit": 1, "seed": index}, json=PAPER7)

    async def all_of_them() -> list[httpx.Response]:
        async with httpx.AsyncClient(base_url=base_url, timeout=60) as session:
            return await asyncio.gather(*(one(session, i) for i in range(20)))

    answers = asyncio.run(all_of_them())
    assert [a.status_code for a in answers] == [200] * 20
    for answer in answers:
        assert answer.json()["objective"] == pytest.approx(4.25)
        assert answer.json()["info"]["warm_start"]["source"] == "ppo"
        validated(answer.json(), PAPER7)


def test_health_answers_while_solves_run(base_url, client):
    paper21 = load_instance("paper-21agv").to_dict()
    results: list[int] = []

    def busy() -> None:
        with httpx.Client(base_url=base_url, timeout=30) as session:
            results.append(session.post("/schedule", params={"time_limit": 2}, json=paper21).status_code)

    workers = [threading.Thread(target=busy) for _ in range(3)]  # more than the pool's 2 slots
    for worker in workers:
        worker.start()
    time.sleep(0.5)
    began = time.perf_counter()
    health = client.get("/health")
    latency = time.perf_counter() - began
    for worker in workers:
        worker.join()
    assert health.status_code == 200 and health.json()["running"] >= 1
    assert latency < 0.5, f"/health took {latency:.3f} s during solves"
    assert results == [200, 200, 200]


def test_a_failing_solve_is_a_500_and_the_server_goes_on(client, monkeypatch):
    monkeypatch.setitem(SOLVERS, "explode", f"{__name__}:exploding_solver")
    answer = client.post("/schedule", params={"solver": "explode"}, json=PAPER7)
    assert answer.status_code == 500
    assert "the backend fell over" in answer.json()["detail"] and "Traceback" not in answer.text
    assert client.get("/health").status_code == 200
    assert client.post("/schedule", params={"time_limit": 1}, json=PAPER7).status_code == 200


def test_diagrams_come_back_as_images(client):
    png = client.post("/schedule", params={"time_limit": 1, "plot": "png"}, json=PAPER7)
    assert png.status_code == 200 and png.headers["content-type"] == "image/png"
    assert png.content.startswith(b"\x89PNG")
    plan = client.post("/schedule", params={"time_limit": 1}, json=PAPER7).json()
    svg = client.post(
        "/plot", params={"format": "svg"}, json={"instance": PAPER7, "schedule": plan, "now": 10}
    )
    assert svg.status_code == 200 and svg.headers["content-type"].startswith("image/svg+xml")
    assert b"<svg" in svg.content[:500]
    bad = client.post("/plot", json={"instance": PAPER7, "schedule": {"format": "agv-schedule/1", "agvs": 3}})
    assert bad.status_code == 422 and bad.json()["field"] == "schedule.agvs"


# ----- pieces without a server ---------------------------------------------------------------
def test_the_pool_refuses_past_its_pending_cap():
    async def scenario() -> None:
        pool = SolvePool(size=1, max_pending=1)
        release = threading.Event()
        first = asyncio.ensure_future(pool.run(release.wait))
        await asyncio.sleep(0.05)
        with pytest.raises(HttpError) as refused:
            await pool.run(lambda: None)
        assert refused.value.status == 503
        release.set()
        await first
        pool.shutdown()

    asyncio.run(scenario())


def test_settings_from_environment_and_flags():
    settings = Settings.from_env({"AGV_RL_MAX_AGVS": "12", "AGV_RL_MAX_TIME_LIMIT": "2.5"}, pool_size=3)
    assert (settings.max_agvs, settings.max_time_limit, settings.pool_size) == (12, 2.5, 3)
    assert settings.default_time_limit == 2.5  # clamped to the lowered cap
    with pytest.raises(InputError, match="AGV_RL_MAX_AGVS"):
        Settings.from_env({"AGV_RL_MAX_AGVS": "many"})
    with pytest.raises(InputError, match="max_pending"):
        Settings(max_pending=0)


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@needs_rl
@pytest.mark.slow
def test_agv_rl_serve_command(tmp_path: Path):
    port = _free_port()
    env = {**os.environ, "AGV_RL_MAX_AGVS": "21"}
    command = [
        sys.executable,
        "-m",
        "agv_rl",
        "serve",
        "--port",
        str(port),
        "--workers",
        "1",
        "--log-level",
        "warning",
    ]
    process = subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        url = f"http://127.0.0.1:{port}"
        deadline = time.monotonic() + 30
        while True:
            try:
                health = httpx.get(f"{url}/health", timeout=1)
                break
            except httpx.TransportError:
                if time.monotonic() > deadline or process.poll() is not None:
                    pytest.fail(f"agv-rl serve did not start: {process.stderr.read().decode()[-500:]}")
                time.sleep(0.2)
        assert health.json()["pool_size"] == 1 and health.json()["limits"]["max_agvs"] == 21
        assert health.json()["policy"]["name"] == SHIPPED  # the default: bundled
        paper21 = load_instance("paper-21agv").to_dict()
        answer = httpx.post(f"{url}/schedule", params={"time_limit": 2}, json=paper21, timeout=30)
        assert answer.status_code == 200, answer.text
        warm = answer.json()["info"]["warm_start"]
        assert warm["source"] == "ppo" and warm["policy"] == SHIPPED
        assert warm["first_objective"] is not None and answer.json()["objective"] <= warm["first_objective"]
        validated(answer.json(), paper21)
        too_many = {**paper21, "agvs": paper21["agvs"] + [{**paper21["agvs"][0], "id": 99}]}
        refused = httpx.post(f"{url}/schedule", json=too_many, timeout=10)
        assert refused.status_code == 422 and refused.json()["field"] == "agvs"
    finally:
        process.terminate()
        process.wait(timeout=15)


@needs_rl
def test_the_policy_guards_warm_start_with_the_loaded_policy(client):
    document = client.post(
        "/schedule", params={"time_limit": 2, "warm_start": "ppo@bestguard"}, json=PAPER7
    ).json()
    warm = document["info"]["warm_start"]
    assert warm["source"] == "ppo@bestguard" and warm["policy"] == SHIPPED
    validated(document, PAPER7)


@needs_rl
@pytest.mark.parametrize(
    "solver", ["ppo", "ppo@lookguard", "ppo-alone@rankguard", "ppo@raw", "ppo-race@rankguard"]
)
def test_the_loaded_policy_answers_as_a_solver_of_its_own_as_the_cli_rolls_it_out(client, solver):
    from agv_rl.proposers import rollout_result

    data = load_instance("paper-12agv").to_dict()
    document = client.post("/schedule", params={"solver": solver, "time_limit": 5}, json=data).json()
    expected = rollout_result(Instance.from_dict(data), solver, time_budget=5)
    assert document["objective"] == pytest.approx(expected.objective)
    assert document["info"]["policy"] == SHIPPED
    validated(document, data)


@needs_rl
def test_samples_take_the_best_of_several_rollouts_of_the_policy_and_of_random_choices(client):
    from agv_rl.proposers import rollout_result

    instance = load_instance("paper-15agv")
    for solver in ("ppo@lookguard", "rule:random@lookguard", "ppo-race@lookguard"):
        answers = {
            k: client.post(
                "/schedule", params={"solver": solver, "samples": k, "seed": 3}, json=instance.to_dict()
            ).json()
            for k in (1, 6)
        }
        assert answers[6]["objective"] <= answers[1]["objective"] + 1e-9
        expected = rollout_result(
            instance, solver, seed=3, samples=6, time_budget=SETTINGS.default_time_limit
        )
        assert answers[6]["objective"] == pytest.approx(expected.objective)
        validated(answers[6], instance.to_dict())


@pytest.mark.parametrize(
    ("params", "field", "says"),
    [
        ({"solver": "ppo:/etc/passwd"}, "solver", "not taken over HTTP"),
        ({"solver": "ppo@nowhere"}, "solver", "ppo, ppo-alone, ppo-race, rule:NAME"),
        ({"solver": "ppo-race:/etc/passwd"}, "solver", "not taken over HTTP"),
        ({"solver": "ppo", "workers": 2}, "workers", "not an option of solver ppo"),
        ({"solver": "ppo", "mode": "fix"}, "mode", "not an option of solver ppo"),
        ({"solver": "ppo", "warm_start": "rule:fcfs"}, "warm_start", "not an option of solver ppo"),
        ({"solver": "ppo", "samples": 0}, "samples", "between 1 and 64"),
        ({"solver": "ppo", "samples": 65}, "samples", "between 1 and 64"),
        ({"solver": "cpsat", "samples": 2}, "samples", "applies to solver ppo"),
        ({"solver": "rule:fcfs", "samples": 2}, "samples", "rule:random"),
    ],
)
def test_a_policy_solvers_options_are_refused_by_name(client, params, field, says):
    answer = client.post("/schedule", params=params, json=load_instance("paper-2agv").to_dict())
    assert answer.status_code == 422, answer.text
    assert answer.json()["field"] == field and says in answer.json()["detail"]


def test_without_a_loaded_policy_the_policy_solver_is_refused_by_name():
    with running(create_app(SETTINGS, policy=None)) as url, httpx.Client(base_url=url, timeout=30) as plain:
        answer = plain.post("/schedule", params={"solver": "ppo"}, json=PAPER7)
        assert answer.status_code == 422 and answer.json()["field"] == "solver"
        assert "no policy is loaded" in answer.json()["detail"]
        drawn = plain.post("/schedule", params={"solver": "rule:random@guard", "samples": 3}, json=PAPER7)
        assert drawn.status_code == 200, drawn.text  # random draws need no policy
        validated(drawn.json(), PAPER7)
        params = {"solver": "rule:weighted_shortest_sampled@lookguard", "samples": 3}
        smith = plain.post("/schedule", params=params, json=PAPER7)
        assert smith.status_code == 200, smith.text  # nor do Smith's rule's
        validated(smith.json(), PAPER7)


def test_a_re_plan_refuses_the_policy_as_its_solver_and_samples(client, replan_body):
    for params, field in (({"solver": "ppo"}, "solver"), ({"samples": 2}, "samples")):
        answer = client.post("/reschedule", params=params, json=replan_body)
        assert answer.status_code == 422, answer.text
        assert answer.json()["field"] == field


def test_a_served_policy_knows_the_proposers_that_read_it_whether_bundled_or_loaded_from_a_path():
    from agv_rl.served import ServedPolicy

    fields = {"name": "n", "path": "/b/p.safetensors", "format": "f", "training_steps": 0, "max_agvs": 64}
    bundled = ServedPolicy(spec="ppo", sha256="0", **fields)
    for spec in ("ppo", "ppo@raw", "ppo-alone@rankguard", "ppo-race", "ppo-race@lookguard"):
        assert bundled.reads(spec), spec
    from_path = ServedPolicy(spec="ppo:/b/p.safetensors", sha256="0", **fields)
    for spec in ("ppo:/b/p.safetensors", "ppo-alone:/b/p.safetensors@raw", "ppo-race:/b/p.safetensors"):
        assert from_path.reads(spec), spec
    for spec in ("ppo", "ppo-race", "ppo:/other.safetensors", "rule:random@guard", "rule:fcfs"):
        assert not from_path.reads(spec), spec
    assert not bundled.reads("rule:weighted_shortest_sampled@autoguard")
