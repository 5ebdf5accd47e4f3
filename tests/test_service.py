"""The HTTP service, run for real: uvicorn on a loopback port, httpx as the client."""

from __future__ import annotations

import asyncio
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
from agv_rl.errors import InputError
from agv_rl.instance import Instance
from agv_rl.schedule import Schedule
from agv_rl.service import HttpError, Settings, SolvePool, create_app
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


def exploding_solver(instance: Instance, **options: object) -> None:
    """A backend with a bug, registered for one test."""
    raise RuntimeError("the backend fell over")


@pytest.fixture(scope="module")
def base_url():
    server = uvicorn.Server(
        uvicorn.Config(create_app(SETTINGS), host="127.0.0.1", port=0, log_level="warning")
    )
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 20
    while not server.started:
        if time.monotonic() > deadline or not thread.is_alive():
            pytest.fail("the test server did not start")
        time.sleep(0.05)
    port = server.servers[0].sockets[0].getsockname()[1]
    yield f"http://127.0.0.1:{port}"
    server.should_exit = True
    thread.join(timeout=15)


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


def test_schedule_returns_a_validated_timetable_with_timings(client):
    answer = client.post("/schedule", params={"time_limit": 2}, json=PAPER7)
    assert answer.status_code == 200
    document = answer.json()
    assert document["format"] == "agv-schedule/1" and document["status"] == "optimal"
    assert document["objective"] == pytest.approx(4.25)
    assert set(document["timings"]) == {"queue_s", "solve_s", "total_s"}
    validated(document, PAPER7)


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


def test_twenty_concurrent_requests_all_succeed(base_url):
    async def one(session: httpx.AsyncClient, index: int) -> httpx.Response:
        return await session.post("/schedule", params={"time_limit": 1, "seed": index}, json=PAPER7)

    async def all_of_them() -> list[httpx.Response]:
        async with httpx.AsyncClient(base_url=base_url, timeout=60) as session:
            return await asyncio.gather(*(one(session, i) for i in range(20)))

    answers = asyncio.run(all_of_them())
    assert [a.status_code for a in answers] == [200] * 20
    for answer in answers:
        assert answer.json()["objective"] == pytest.approx(4.25)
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


@pytest.mark.slow
def test_agv_rl_serve_command(tmp_path: Path):
    port = _free_port()
    env = {**os.environ, "AGV_RL_MAX_AGVS": "8"}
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
        assert health.json()["pool_size"] == 1 and health.json()["limits"]["max_agvs"] == 8
        too_many = httpx.post(f"{url}/schedule", json=load_instance("paper-12agv").to_dict(), timeout=10)
        assert too_many.status_code == 422 and too_many.json()["field"] == "agvs"
    finally:
        process.terminate()
        process.wait(timeout=15)
