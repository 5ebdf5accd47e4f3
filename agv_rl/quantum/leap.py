"""``dwave-cqm``: D-Wave's hybrid CQM solver in Leap (dwave-system's LeapHybridCQMSampler).

The token comes from D-Wave's usual configuration (``DWAVE_API_TOKEN`` or the file written by
``dwave config create``) and is checked before any connection: without one the sampler's
constructor raises ``ValueError('API token not defined')``, and with one but no network it
retries for about 10 s before ``RequestTimeout``. Every such failure becomes one line
(:class:`LeapUnavailable`); the token is never printed or logged.

Every returned sample is decoded and judged by our validator; the sampler's ``is_feasible`` is
reported beside it, never trusted. Leap's ``info`` times are microseconds and are reported in
seconds.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

from agv_rl.errors import AgvRlError, MissingDependency
from agv_rl.formulations.paper import build_paper_model
from agv_rl.instance import Instance
from agv_rl.quantum.cqm import build_cqm, cqm_stats
from agv_rl.quantum.decode import decode_cqm_sampleset, summarise
from agv_rl.quantum.transform import ModelView
from agv_rl.quantum.warm import WarmSource, prepare_warm_start
from agv_rl.result import Result

TOKEN_HELP = "set DWAVE_API_TOKEN or run `dwave config create`"


class LeapUnavailable(AgvRlError):
    """No usable D-Wave Leap access: no token, a rejected token, no network, no CQM solver."""


def configured_token() -> str | None:
    """The API token of D-Wave's configuration (environment or config file), or None."""
    try:
        from dwave.cloud.config import load_config
        from dwave.cloud.config.exceptions import ConfigFileError
    except ImportError:
        raise MissingDependency("dwave-cloud-client", "quantum") from None
    try:
        config = load_config()
    except (ConfigFileError, ValueError) as error:
        raise LeapUnavailable(f"cannot read the D-Wave configuration ({error}); {TOKEN_HELP}") from None
    return config.get("token") or None


def connect_leap() -> Any:
    """A LeapHybridCQMSampler, after checking that a token is configured."""
    token = configured_token()
    if not token:
        raise LeapUnavailable(f"no D-Wave Leap API token is configured: {TOKEN_HELP}")
    try:
        from dwave.system import LeapHybridCQMSampler
    except ImportError:
        raise MissingDependency("dwave-system", "quantum") from None
    try:
        return LeapHybridCQMSampler()
    except Exception as error:  # dwave-cloud raises many kinds; each becomes one line
        raise leap_error(error, token) from None


def leap_error(error: Exception, token: str | None) -> LeapUnavailable:
    """One line for a failure of the Leap client, with the token (if any) blanked out."""
    name = type(error).__name__
    if isinstance(error, ValueError) and "token" in str(error).lower():
        return LeapUnavailable(f"no D-Wave Leap API token is configured: {TOKEN_HELP}")
    if name == "SolverAuthenticationError":
        return LeapUnavailable(f"D-Wave Leap rejected the API token: {TOKEN_HELP}")
    if name in {"RequestTimeout", "Timeout", "PollingTimeout", "ConnectionError", "ConnectTimeout"}:
        return LeapUnavailable(
            f"cannot reach D-Wave Leap ({name}): check the network connection or proxy settings"
        )
    if name == "SolverNotFoundError":
        return LeapUnavailable("D-Wave Leap offers no hybrid CQM solver to this account")
    message = str(error).splitlines()[0] if str(error) else ""
    if token:
        message = message.replace(token, "***")
    return LeapUnavailable(f"D-Wave Leap request failed ({name}): {message}")


def timing_info(info: Mapping[str, Any]) -> dict[str, Any]:
    """Leap's timing fields (``run_time``, ``charge_time``, ``qpu_access_time``: microseconds)
    in seconds, plus the problem id; everything else in ``info`` is left out."""
    timing: dict[str, Any] = {}
    for key, value in info.items():
        if key.endswith("_time") and isinstance(value, int | float):
            timing[f"{key}_s"] = value / 1e6
    if "problem_id" in info:
        timing["problem_id"] = info["problem_id"]
    return timing


def solve_dwave_cqm(
    instance: Instance,
    *,
    time_limit: float | None = None,
    warm_start: WarmSource | None = None,
    fix_share: float = 1.0,
    seed: int | None = None,
    label: str | None = None,
    sampler: Any = None,
) -> Result:
    """Submit the paper CQM to Leap's hybrid CQM solver and decode every sample it returns.

    ``time_limit`` (seconds) is raised to the sampler's ``min_time_limit`` for this CQM when
    lower (default: that minimum). ``warm_start`` fixes the orders of ``fix_share`` of the AGV
    pairs, shrinking the CQM. ``sampler``: any object with LeapHybridCQMSampler's
    ``min_time_limit`` and ``sample_cqm`` (default: connect to Leap).
    """
    started = time.perf_counter()
    view = ModelView.of(build_paper_model(instance))
    info: dict[str, Any] = {"formulation": "paper", "warm_start": None}
    if warm_start is not None:
        warm = prepare_warm_start(instance, warm_start, fix_share, seed)
        view = view.fixed_at(warm.fixed, switch_off_big_m=instance.big_m)
        info["warm_start"] = warm.describe()
    cqm = build_cqm(view.model, view.objective_offset)
    token = None
    if sampler is None:
        sampler = connect_leap()
        token = configured_token()
    minimum = float(sampler.min_time_limit(cqm))
    limit = minimum if time_limit is None else max(float(time_limit), minimum)
    try:
        sampleset = sampler.sample_cqm(cqm, time_limit=limit, label=label or f"agv-rl {instance.name}")
        sampleset.resolve()  # Leap's sampleset is a future: failures surface here
    except AgvRlError:
        raise
    except Exception as error:
        raise leap_error(error, token) from None
    decoded = decode_cqm_sampleset(instance, sampleset, view)
    info.update(
        cqm=cqm_stats(cqm),
        time_limit_s=limit,
        min_time_limit_s=minimum,
        time_limit_raised=time_limit is not None and time_limit < minimum,
        timing=timing_info(sampleset.info),
    )
    return summarise("dwave-cqm", decoded, time.perf_counter() - started, info)
