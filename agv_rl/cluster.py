"""Independent pieces of work, run here one after another or as tasks on a Ray cluster.

The library never knows about clusters: evaluation, imitation labelling and sweeps hand a plain,
module-level function of picklable data to an executor, which maps it over the items and yields
``(index, result)`` pairs as the results finish. Callers put them back in item order, so the
output of a Ray run is laid out exactly like a local run's.

Ray is optional (``pip install 'agv-rl[cluster]'``) and imported only when an executor for it
is built. Addresses: ``local`` (or none) starts a Ray on this machine for the run; ``auto`` joins
the cluster this machine is part of (``ray start``); ``ray://HOST:PORT`` connects a Ray client
to a remote head node; ``HOST:PORT`` joins as a driver on a node of that cluster.
"""

from __future__ import annotations

import logging
import socket
import sys
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, Protocol, TypeVar

from agv_rl.errors import AgvRlError, InputError, MissingDependency

Item = TypeVar("Item")
Out = TypeVar("Out")

LOCAL = "local"
CONNECT_TIMEOUT_S = 5.0  # to reach a head node at all


# CPUs a task reserves: one number for all, or one per item
Cpus = int | Callable[[Any], int]


class Executor(Protocol):
    def map(
        self, fn: Callable[[Item], Out], items: Sequence[Item], *, cpus: Cpus = 1
    ) -> Iterator[tuple[int, Out]]:
        """``(index, fn(items[index]))`` for every item, in the order they finish."""
        ...


class InProcess:
    """One item after another in this process: the local run."""

    def map(
        self, fn: Callable[[Item], Out], items: Sequence[Item], *, cpus: Cpus = 1
    ) -> Iterator[tuple[int, Out]]:
        for index, item in enumerate(items):
            yield index, fn(item)


def require_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise MissingDependency("ray", "cluster") from None
    return ray


def connect(address: str | None = None, *, num_cpus: int | None = None, field: str = "--ray") -> bool:
    """Start or join Ray unless this process already has; True if this call did (so its caller
    shuts it down). ``num_cpus`` only applies to a local Ray (a cluster has its own)."""
    local = address in (None, "", LOCAL)
    if not local:
        _check_address(str(address), field)
    ray = require_ray()
    if ray.is_initialized():
        return False
    options: dict[str, Any] = {"include_dashboard": False, "logging_level": logging.WARNING}
    if local:
        options["num_cpus"] = num_cpus
    else:
        options["address"] = address
    try:
        ray.init(**options)
    except (ConnectionError, RuntimeError, ValueError, TimeoutError) as error:
        reason = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        raise InputError(field, address, f"cannot start or join Ray: {reason}") from None
    return True


def _check_address(address: str, field: str) -> None:
    """A well-formed address with something listening there: Ray itself would wait minutes
    for a head node that is not up."""
    if address == "auto":
        return
    host, colon, port = address.removeprefix("ray://").rpartition(":")
    if not (colon and host and port.isdigit()):
        raise InputError(field, address, "use local, auto, ray://HOST:PORT or HOST:PORT")
    try:
        socket.create_connection((host, int(port)), timeout=CONNECT_TIMEOUT_S).close()
    except OSError as error:
        raise InputError(
            field,
            address,
            f"no Ray head answers there ({error.strerror or error}); start one with `ray start --head`",
        ) from None


class RayExecutor:
    """Every item one Ray task reserving ``cpus`` CPUs; results come back as tasks finish."""

    def __init__(self, address: str | None = None, *, num_cpus: int | None = None) -> None:
        self.address = address or LOCAL
        self._owns = connect(address, num_cpus=num_cpus)

    def map(
        self, fn: Callable[[Item], Out], items: Sequence[Item], *, cpus: Cpus = 1
    ) -> Iterator[tuple[int, Out]]:
        ray = require_ray()
        needs = [cpus(item) if callable(cpus) else cpus for item in items]
        available = ray.cluster_resources().get("CPU", 0)
        if needs and max(needs) > available:  # such a task would wait forever for a node that fits
            raise InputError(
                "--workers", max(needs), f"each task reserves that many CPUs; Ray has {available:g}"
            )
        task = ray.remote(_guarded)
        pending = {
            task.options(num_cpus=need).remote(fn, item): index
            for index, (item, need) in enumerate(zip(items, needs, strict=True))
        }
        try:
            while pending:
                # a bounded wait gives signal handlers (Ctrl-C, test timeouts) their turn
                done, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)
                for ref in done:
                    yield pending.pop(ref), _unwrapped(ray.get(ref))
        finally:
            for ref in pending:  # stopped early (an error, Ctrl-C): do not leave work running
                ray.cancel(ref, force=True)

    def close(self) -> None:
        if self._owns:
            require_ray().shutdown()
            self._owns = False


@dataclass(frozen=True)
class _Refused:
    """Bad input found inside a task, carried back as data (our errors do not pickle)."""

    kind: type[AgvRlError]
    parts: tuple[Any, ...]


def _guarded(fn: Callable[[Item], Out], item: Item) -> Out | _Refused:
    try:
        return fn(item)
    except InputError as error:
        return _Refused(type(error), (error.field, error.value, error.problem))
    except AgvRlError as error:
        return _Refused(AgvRlError, (str(error),))


def _unwrapped(value: Any) -> Any:
    """The task's result, or its bad-input error raised here as it would be locally."""
    if isinstance(value, _Refused):
        raise value.kind(*value.parts)
    return value


@contextmanager
def executor_for(address: str | None, *, num_cpus: int | None = None) -> Iterator[Executor]:
    """``None``: the local in-process executor; otherwise Ray at ``address`` (see module doc),
    shut down on exit if this call started it."""
    if address is None:
        yield InProcess()
        return
    executor = RayExecutor(address, num_cpus=num_cpus)
    try:
        yield executor
    finally:
        executor.close()


def map_in_order(
    fn: Callable[[Item], Out], items: Sequence[Item], address: str, *, cpus: int = 1
) -> list[Out]:
    """``[fn(item) for item in items]`` computed as Ray tasks at ``address``."""
    results: list[Any] = [None] * len(items)
    with executor_for(address) as executor:
        for index, result in executor.map(fn, items, cpus=cpus):
            results[index] = result
    return results


@contextmanager
def progress_bar(total: int, description: str, *, enabled: bool = True) -> Iterator[Callable[[str], None]]:
    """A ``progress(message)`` callback: advances a bar on stderr (tqdm when installed, else one
    line per item) and writes the message above it."""
    if not enabled:
        yield lambda message: None
        return
    try:
        from tqdm import tqdm
    except ImportError:
        yield lambda message: print(message, file=sys.stderr, flush=True)
        return
    bar = tqdm(total=total, desc=description, unit="run", file=sys.stderr, dynamic_ncols=True)

    def advance(message: str) -> None:
        bar.write(message, file=sys.stderr)
        bar.update(1)

    try:
        yield advance
    finally:
        bar.close()
