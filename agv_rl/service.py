"""The HTTP service: ``POST /schedule``, ``POST /reschedule``, ``POST /plot``, ``GET /health``.

FastAPI on uvicorn (``agv-rl serve``). Design choices, and why:

* **Bodies are read by hand, not by pydantic models.** An instance is validated by
  :meth:`Instance.from_dict`, whose errors already name the field and value; answering 422 with
  that one line keeps the service and the CLI saying the same thing. The OpenAPI schema still
  documents each body (``openapi_extra``).
* **Caps before work.** The body is streamed and cut off past ``max_body_bytes`` (413); the AGV
  count and the time limit are checked before any solve (422). All caps come from
  :class:`Settings` (CLI flags or ``AGV_RL_*`` environment variables).
* **Solves run in a bounded thread pool.** OR-Tools releases the GIL while it searches, so a
  thread pool keeps the event loop free (``/health`` answers during solves) without the start-up
  and pickling costs of processes. At most ``pool_size`` solves run at once; at most
  ``max_pending`` requests wait or run, beyond that the answer is 503 rather than an ever longer
  queue.
* **Errors are one JSON line.** ``{"detail": message, "field": field}``: 422 for bad input
  (malformed JSON included: :mod:`agv_rl.jsonio` bounds its size, depth and encoding), 500
  when a solve fails (the server goes on), never a traceback.
* **The policy is loaded once.** ``create_app(policy="bundled" | PATH)`` loads the PPO bundle at
  start-up (a broken bundle stops the start, not the first request) and every request shares
  it: inference only reads the network. ``/schedule`` warm-starts CP-SAT with it by default
  (``warm_start=ppo``, ``mode=hint``); ``warm_start=rule:NAME`` or ``none`` choose otherwise.
  ``/reschedule`` takes the same ``warm_start`` and ``mode``: the policy orders the future
  behind the frozen past, and the better of its plan and the repaired previous plan
  (:mod:`agv_rl.replan`) is CP-SAT's hint; ``warm_start=none`` re-plans cold.
* **The policy is a solver too.** ``/schedule?solver=ppo`` answers with the loaded policy's own
  rollout (the auto guard; ``ppo@lookguard``, ``ppo@raw``, ``ppo-alone`` and the other suffixes
  as on the command line), ``samples=K`` with the best of K (``solver=ppo-race``: the K shared
  with Smith's rule's search, :mod:`agv_rl.race`), all within ``time_limit``, and its
  timetable validated like any solver's; ``solver=rule:random@GUARD&samples=K`` is its control,
  the best of K random draws, and ``solver=rule:weighted_shortest_sampled@GUARD&samples=K`` the
  stronger one, Smith's rule and K - 1 draws near it. A re-plan is always a solver's
  (``warm_start=ppo`` there).
* **Every registered solver.** A request's options go to a solver only if it takes them; an
  option it does not take is refused by name when the request gave it, and dropped when it is
  a service default (``time_limit``, ``workers``, the default warm start).
"""

# No `from __future__ import annotations` here: FastAPI reads the endpoint annotations at
# runtime, and fastapi itself is imported lazily inside create_app.
import asyncio
import math
import os
import sys
import threading
import time
from collections.abc import Callable, Mapping
from concurrent.futures import ThreadPoolExecutor
from contextlib import asynccontextmanager
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

from agv_rl.changes import Change, change_from_dict
from agv_rl.errors import AgvRlError, InputError, MissingDependency
from agv_rl.instance import MAX_HORIZON, Instance
from agv_rl.jsonio import decode
from agv_rl.result import Result
from agv_rl.schedule import Schedule
from agv_rl.served import (
    HttpError,
    ServedPolicy,
    SolveOptions,
    load_policy,
    plan,
    replanned,
    warm_start_of,
)

__all__ = [
    "HttpError",
    "ServedPolicy",
    "Settings",
    "SolveOptions",
    "SolvePool",
    "create_app",
    "load_policy",
    "warm_start_of",
]

VERSION = "1"
ENV_PREFIX = "AGV_RL_"


@dataclass(frozen=True)
class Settings:
    """Caps and pool sizes; each field can be set by ``AGV_RL_<FIELD>`` (e.g. AGV_RL_MAX_AGVS)."""

    max_agvs: int = 500  # as agv_rl.encoding.MAX_FLEET_AGVS; README, Large fleets: time and memory
    max_body_bytes: int = 1_000_000
    max_time_limit: float = 30.0
    default_time_limit: float = 5.0
    pool_size: int = 2  # solves running at once
    solver_workers: int = 1  # CP-SAT workers per solve unless the request asks for more
    max_solver_workers: int = 4
    max_pending: int = 64  # requests running or waiting for the pool
    max_samples: int = 64  # rollouts a policy solver (solver=ppo&samples=K) may take the best of

    def __post_init__(self) -> None:
        for item in fields(self):
            value = getattr(self, item.name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not value > 0:
                raise InputError(item.name, value, "must be a positive number")
        if self.default_time_limit > self.max_time_limit:
            # lowering the cap alone must not leave requests without time_limit above it
            object.__setattr__(self, "default_time_limit", self.max_time_limit)

    @classmethod
    def from_env(cls, environ: Mapping[str, str] | None = None, **overrides: Any) -> "Settings":
        """Defaults, then ``AGV_RL_*`` variables, then the given overrides (None is ignored)."""
        environ = os.environ if environ is None else environ
        values: dict[str, Any] = {}
        for item in fields(cls):
            text = environ.get(ENV_PREFIX + item.name.upper())
            if text is not None:
                values[item.name] = _number(text, ENV_PREFIX + item.name.upper(), item.type in (int, "int"))
        values.update({key: value for key, value in overrides.items() if value is not None})
        return cls(**values)


def _number(text: str, where: str, integral: bool) -> float | int:
    try:
        return int(text) if integral else float(text)
    except ValueError:
        raise InputError(where, text, "must be a number") from None


# ----- request parsing ---------------------------------------------------------------------
async def read_json(request: Any, limit: int) -> Any:
    """The body as JSON, streamed so that an oversized body is refused before it is all read;
    decoded within agv_rl.jsonio's depth limit (422 naming ``body`` when it is not JSON)."""
    declared = request.headers.get("content-length")
    if declared is not None and declared.isdigit() and int(declared) > limit:
        raise HttpError(413, f"body of {declared} bytes exceeds the limit of {limit} bytes", "body")
    chunks, size = [], 0
    async for chunk in request.stream():
        size += len(chunk)
        if size > limit:
            raise HttpError(413, f"body exceeds the limit of {limit} bytes", "body")
        chunks.append(chunk)
    try:
        return decode(b"".join(chunks), "body", max_bytes=limit)
    except InputError as error:
        raise HttpError(422, str(error), "body") from None


def _prefixed(error: InputError, prefix: str) -> HttpError:
    field_name = f"{prefix}.{error.field}" if prefix else error.field
    text = str(error)
    return HttpError(422, f"{prefix}.{text}" if prefix else text, field_name)


def parse_instance(data: Any, settings: Settings, prefix: str = "") -> Instance:
    """An instance within the AGV cap; 422 naming the field otherwise."""
    agvs = data.get("agvs") if isinstance(data, Mapping) else None
    if isinstance(agvs, list) and len(agvs) > settings.max_agvs:
        where = f"{prefix}.agvs" if prefix else "agvs"
        raise HttpError(422, f"{where}: {len(agvs)} AGVs exceed the limit of {settings.max_agvs}", where)
    try:
        return Instance.from_dict(data)
    except InputError as error:
        raise _prefixed(error, prefix) from None


def parse_replan_body(data: Any, settings: Settings) -> tuple[Schedule, int, list[Change]]:
    """The previous plan (its schedule carries its instance), ``now`` and the changes."""
    if not isinstance(data, Mapping):
        raise HttpError(422, "body: must be a JSON object with instance, schedule, now, changes", "body")
    for key in ("instance", "schedule", "now"):
        if key not in data:
            raise HttpError(422, f"{key}: is missing", key)
    instance = parse_instance(data["instance"], settings, "instance")
    try:
        schedule = Schedule.from_dict(data["schedule"], instance)
    except InputError as error:
        raise _prefixed(error, "schedule") from None
    _check_times_fit(schedule)
    now = data["now"]
    if isinstance(now, bool) or not isinstance(now, int) or not 0 <= now <= MAX_HORIZON:
        raise HttpError(422, f"now: must be an integer time from 0 to {MAX_HORIZON} (got {now!r})", "now")
    changes = data.get("changes", [])
    if not isinstance(changes, list):
        raise HttpError(422, "changes: must be a list", "changes")
    try:
        parsed = [change_from_dict(item, f"changes[{i}]") for i, item in enumerate(changes)]
    except InputError as error:
        raise _prefixed(error, "") from None
    return schedule, now, parsed


def _check_times_fit(schedule: Schedule) -> None:
    """A previous plan's times become fixed values in CP-SAT: they must fit its arithmetic too."""
    for (agv_id, zone), value in [*schedule.enter.items(), *schedule.leave.items()]:
        if value > MAX_HORIZON:
            where = "schedule.agvs"
            raise HttpError(
                422, f"{where}: AGV {agv_id}'s time {value} at {zone} exceeds {MAX_HORIZON}", where
            )


# ----- the pool ----------------------------------------------------------------------------
class SolvePool:
    """A bounded thread pool for solves, with a cap on requests running or waiting."""

    def __init__(self, size: int, max_pending: int) -> None:
        self.size = size
        self.max_pending = max_pending
        self.executor = ThreadPoolExecutor(max_workers=size, thread_name_prefix="agv-rl-solve")
        self.pending = 0
        self.running = 0
        self._lock = threading.Lock()

    async def run(self, work: Callable[[], Any]) -> tuple[Any, float]:
        """``work()`` in the pool; returns its value and the seconds it waited for a slot."""
        if self.pending >= self.max_pending:
            raise HttpError(503, f"{self.pending} requests already running or waiting; try again later")
        self.pending += 1  # only touched on the event loop, so no lock is needed
        queued = time.perf_counter()
        try:
            return await asyncio.get_running_loop().run_in_executor(self.executor, self._timed, work, queued)
        finally:
            self.pending -= 1

    def _timed(self, work: Callable[[], Any], queued: float) -> tuple[Any, float]:
        waited = time.perf_counter() - queued
        with self._lock:
            self.running += 1
        try:
            return work(), waited
        finally:
            with self._lock:
                self.running -= 1

    def shutdown(self) -> None:
        self.executor.shutdown(wait=False, cancel_futures=True)


def _guarded(work: Callable[[], Result]) -> Callable[[], Result]:
    """Turn failures inside a solve into HTTP answers: bad input 422, a backend this server
    lacks 501, an upstream service (D-Wave Leap) out of reach 503, anything else 500."""

    def run() -> Result:
        try:
            return work()
        except HttpError:
            raise
        except InputError as error:
            raise HttpError(422, str(error), error.field) from None
        except MissingDependency as error:
            raise HttpError(501, f"solver: {error}", "solver") from None
        except AgvRlError as error:
            leap = sys.modules.get("agv_rl.quantum.leap")  # loaded if it raised
            if leap is not None and isinstance(error, leap.LeapUnavailable):
                raise HttpError(503, f"solver: {error}", "solver") from None
            raise HttpError(500, f"solve failed: {error}") from None
        except Exception as error:  # a bug in a backend: report it, keep serving
            raise HttpError(500, f"solve failed: {type(error).__name__}: {error}") from None

    return run


# ----- responses ---------------------------------------------------------------------------
def _finite(value: Any) -> Any:
    """JSON has no inf/NaN: they become null."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Mapping):
        return {str(k) if not isinstance(k, str | int) else k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value


def result_document(result: Result, waited: float, began: float) -> dict[str, Any]:
    """``agv-schedule/1`` with status, figures and the request's timings."""
    data = result.to_dict()
    data["timings"] = {
        "queue_s": round(waited, 4),
        "solve_s": round(result.runtime, 4),
        "total_s": round(time.perf_counter() - began, 4),
    }
    return _finite(data)


# ----- the app -----------------------------------------------------------------------------
def _fastapi() -> Any:
    try:
        import fastapi
    except ImportError:
        raise MissingDependency("fastapi", "serve") from None
    return fastapi


INSTANCE_BODY = {
    "required": True,
    "content": {
        "application/json": {
            "schema": {
                "type": "object",
                "description": "An agv-instance/1 document (see MODEL.md)",
                "required": ["format", "name", "d_max", "zone_time", "lanes", "agvs"],
                "properties": {
                    "format": {"const": "agv-instance/1"},
                    "name": {"type": "string"},
                    "d_max": {"type": "integer", "minimum": 1},
                    "zone_time": {"type": "integer", "minimum": 1},
                    "big_m": {"type": "integer"},
                    "lanes": {"type": "array", "items": {"type": "object"}},
                    "agvs": {"type": "array", "items": {"type": "object"}},
                },
            }
        }
    },
}
REPLAN_BODY = {
    "required": True,
    "content": {
        "application/json": {
            "schema": {
                "type": "object",
                "required": ["instance", "schedule", "now"],
                "properties": {
                    "instance": {"type": "object", "description": "agv-instance/1 of the previous plan"},
                    "schedule": {"type": "object", "description": "agv-schedule/1, the previous plan"},
                    "now": {"type": "integer", "minimum": 0, "description": "times before now are frozen"},
                    "changes": {
                        "type": "array",
                        "description": 'e.g. {"kind": "delay", "agv": 3, "zone": "s2", '
                        '"earliest_enter": 30}; '
                        "kinds: delay, add_agv (agv), remove_agv (agv), change_route (agv, route)",
                        "items": {"type": "object"},
                    },
                },
            }
        }
    },
}
PLOT_BODY = {
    "required": True,
    "content": {
        "application/json": {
            "schema": {
                "type": "object",
                "required": ["instance", "schedule"],
                "properties": {
                    "instance": {"type": "object"},
                    "schedule": {"type": "object"},
                    "now": {"type": "integer"},
                },
            }
        }
    },
}
IMAGE_TYPES = {"png": "image/png", "svg": "image/svg+xml"}


def create_app(settings: Settings | None = None, policy: "str | Path | ServedPolicy | None" = None) -> Any:
    """The FastAPI application; ``settings`` defaults to :meth:`Settings.from_env`.

    ``policy``: ``"bundled"``, a bundle path, or a :class:`ServedPolicy`, loaded here, once; the
    default None serves without a policy (``agv-rl serve`` loads the bundled one by default).
    """
    fastapi = _fastapi()
    from fastapi.exceptions import RequestValidationError
    from fastapi.responses import JSONResponse, Response

    settings = settings or Settings.from_env()
    served = policy if isinstance(policy, ServedPolicy) else load_policy(policy)

    @asynccontextmanager
    async def lifespan(app: Any) -> Any:
        import agv_rl.scheduler  # noqa: F401  (imports OR-Tools now, not during the first request)

        app.state.pool = SolvePool(settings.pool_size, settings.max_pending)
        try:
            yield
        finally:
            app.state.pool.shutdown()

    app = fastapi.FastAPI(
        title="agv-rl",
        version=VERSION,
        description="Timetables for automated guided vehicles: plan, re-plan after disturbances, draw.",
        lifespan=lifespan,
    )
    app.state.settings = settings
    app.state.policy = served

    def error_response(error: HttpError) -> Any:
        return JSONResponse({"detail": error.message, "field": error.field}, status_code=error.status)

    @app.exception_handler(HttpError)
    async def _http_error(request: Any, error: HttpError) -> Any:
        return error_response(error)

    @app.exception_handler(RequestValidationError)
    async def _query_error(request: Any, error: Any) -> Any:
        first = error.errors()[0] if error.errors() else {}
        where = ".".join(str(part) for part in first.get("loc", ()) if part != "query") or "request"
        return error_response(HttpError(422, f"{where}: {first.get('msg', 'invalid')}", where))

    @app.exception_handler(Exception)
    async def _unexpected(request: Any, error: Exception) -> Any:  # no traceback reaches a client
        return error_response(HttpError(500, f"internal error: {type(error).__name__}: {error}"))

    def solve_options(
        solver: str = "cpsat",
        time_limit: float | None = None,
        workers: int | None = None,
        formulation: str | None = None,
        seed: int | None = None,
        elastic_windows: bool = False,
        warm_start: str | None = fastapi.Query(
            None, description="ppo (the loaded policy; default), rule:NAME, or none; @guard/@raw"
        ),
        mode: str | None = fastapi.Query(
            None, description="how CP-SAT uses the warm start: hint, fix or lns"
        ),
        samples: int | None = fastapi.Query(
            None,
            description="solver=ppo (the loaded policy's own rollout, any guard suffix) or "
            "rule:random@GUARD or rule:weighted_shortest_sampled@GUARD: the best of this many "
            "rollouts within time_limit (default 1)",
        ),
    ) -> SolveOptions:
        named = {
            "time_limit": time_limit,
            "workers": workers,
            "formulation": formulation,
            "seed": seed,
            "warm_start": warm_start,
            "mode": mode,
            "samples": samples,
        }
        given = frozenset(key for key, value in named.items() if value is not None)
        return SolveOptions(
            solver, time_limit, workers, formulation, seed, elastic_windows, warm_start, mode, samples, given
        ).checked(settings)

    Options = fastapi.Depends(solve_options)
    ImageFormat = fastapi.Query(None, pattern="^(png|svg)$", description="answer with the diagram instead")

    async def solved(request: Any, work: Callable[[], Result]) -> tuple[Result, float]:
        return await request.app.state.pool.run(_guarded(work))

    def image(schedule: Schedule | None, image_format: str, now: int | None = None) -> Any:
        if schedule is None:
            raise HttpError(422, "no timetable to draw: the solve found none", "plot")
        from agv_rl.plot import render

        return Response(render(schedule, image_format, now=now), media_type=IMAGE_TYPES[image_format])

    @app.get("/health", summary="Liveness, pool load and limits")
    async def health(request: fastapi.Request) -> dict[str, Any]:
        pool: SolvePool = request.app.state.pool
        return {
            "status": "ok",
            "running": pool.running,
            "pending": pool.pending,
            "pool_size": pool.size,
            "limits": asdict(settings),
            "policy": None if served is None else served.describe(),
        }

    @app.post(
        "/schedule", summary="Solve an agv-instance/1 document", openapi_extra={"requestBody": INSTANCE_BODY}
    )
    async def schedule(
        request: fastapi.Request, options: SolveOptions = Options, plot: str | None = ImageFormat
    ):
        began = time.perf_counter()
        instance = parse_instance(await read_json(request, settings.max_body_bytes), settings)
        work = plan(instance, options, served)
        result, waited = await solved(request, work)
        if plot:
            return await asyncio.get_running_loop().run_in_executor(None, image, result.schedule, plot)
        return result_document(result, waited, began)

    @app.post("/reschedule", summary="Re-plan after disturbances", openapi_extra={"requestBody": REPLAN_BODY})
    async def reschedule(
        request: fastapi.Request, options: SolveOptions = Options, plot: str | None = ImageFormat
    ):
        began = time.perf_counter()
        previous, now, changes = parse_replan_body(
            await read_json(request, settings.max_body_bytes), settings
        )
        scheduler = _guarded(lambda: options.scheduler(served))()
        result, waited = await solved(
            request, lambda: replanned(scheduler.reschedule(previous, now, changes), served)
        )
        if plot:
            return await asyncio.get_running_loop().run_in_executor(None, image, result.schedule, plot, now)
        document = result_document(result, waited, began)
        if result.schedule is not None:  # what the next /reschedule of this plan needs
            document["replan_instance"] = result.schedule.instance.to_dict()
        return document

    @app.post(
        "/plot",
        summary="Draw a timetable's space-time diagram",
        openapi_extra={"requestBody": PLOT_BODY},
        response_class=Response,
    )
    async def plot_endpoint(
        request: fastapi.Request,
        image_format: str = fastapi.Query("png", alias="format", pattern="^(png|svg)$"),
    ):
        data = await read_json(request, settings.max_body_bytes)
        if not isinstance(data, Mapping) or "instance" not in data or "schedule" not in data:
            raise HttpError(422, "body: must be a JSON object with instance and schedule", "body")
        instance = parse_instance(data["instance"], settings, "instance")
        try:
            drawn = Schedule.from_dict(data["schedule"], instance)
        except InputError as error:
            raise _prefixed(error, "schedule") from None
        now = data.get("now")
        return await asyncio.get_running_loop().run_in_executor(None, image, drawn, image_format, now)

    return app
