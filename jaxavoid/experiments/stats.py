"""Summary statistics shared by the commands, the comparison and the sweeps, and the one timing helper
(:func:`timed_calls`) of every benchmark: the demo's batch, the decision latency, the gradient cost, the throughput.

Intervals are the normal approximation mean ± z·s/√n (z = 1.96 for 95 %), with s the sample standard deviation
(ddof = 1). For a rate (a mean of 0/1 values) this is the Wald interval; with n in the thousands and rates away
from 0 and 1 it agrees with the exact binomial interval to the digits reported.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Any

import jax
import numpy as np

from jaxavoid.model.metrics import METRIC_NAMES

Z_95 = 1.96  # two-sided 95 % quantile of the standard normal


def mean_interval(values, z: float = Z_95) -> tuple[int, float, float, float]:
    """(n, mean, low, high) of the finite values: mean ± z·std/√n (95 % for the default z).

    NaN ("did not happen") and ±inf ("no obstacle") are left out, so n counts the episodes where the metric is
    defined. The interval is NaN for n < 2, and everything but n is NaN for n = 0.
    """
    values = np.asarray(values, dtype=float).ravel()
    values = values[np.isfinite(values)]
    n = int(values.size)
    if n == 0:
        return 0, math.nan, math.nan, math.nan
    mean = float(values.mean())
    if n < 2:
        return n, mean, math.nan, math.nan
    half = z * float(values.std(ddof=1)) / math.sqrt(n)
    return n, mean, mean - half, mean + half


def host_metrics(metrics) -> dict[str, np.ndarray]:
    """Every field of a :class:`~jaxavoid.model.metrics.Metrics` as a NumPy array on the host, by name."""
    return {name: np.asarray(getattr(metrics, name)) for name in METRIC_NAMES}


def format_number(value: float, decimals: int) -> str:
    """``value`` with ``decimals`` decimals, or "n/a" when it is not finite."""
    return "n/a" if not math.isfinite(value) else f"{value:.{decimals}f}"


def format_interval(low: float, high: float, decimals: int, scale: float = 1.0, unit: str = "") -> str:
    """"[low, high]" scaled by ``scale`` with ``unit`` after each bound, or "n/a" when a bound is not finite."""
    if not (math.isfinite(low) and math.isfinite(high)):
        return "n/a"
    return f"[{low * scale:.{decimals}f}{unit}, {high * scale:.{decimals}f}{unit}]"


# Seconds JAX spends tracing, lowering and compiling (its monitoring events), to tell compilation apart from the
# run time of a first call. Counted only while _compile_clock["on"]; a JAX without these events just reports 0.
_COMPILE_EVENTS = frozenset({
    "/jax/core/compile/jaxpr_trace_duration",
    "/jax/core/compile/jaxpr_to_mlir_module_duration",
    "/jax/core/compile/backend_compile_duration",
})
_compile_clock = {"on": False, "seconds": 0.0, "registered": False}


def _on_duration_event(event: str, duration: float, **_) -> None:
    if _compile_clock["on"] and event in _COMPILE_EVENTS:
        _compile_clock["seconds"] += float(duration)


@dataclasses.dataclass(frozen=True)
class Timing:
    """What :func:`timed_calls` measured.

    Attributes:
        result: the first call's result, ready on the device.
        first: wall seconds of the first call, compilation included.
        compile: of which JAX tracing, lowering and compiling (0 where JAX reports no compile events).
        runs: wall seconds of each later call, (calls,).
    """

    result: Any
    first: float
    compile: float
    runs: np.ndarray


def timed_calls(function, args=(), calls: int = 0) -> Timing:
    """Time ``function(*args)``: one first call (which compiles), then ``calls`` more, each until its result is
    ready. Timing the later calls only measures the compiled function; the first call's own time, and the
    compile time inside it, are kept apart."""
    if not _compile_clock["registered"]:
        try:
            jax.monitoring.register_event_duration_secs_listener(_on_duration_event)
        except AttributeError:  # no monitoring hooks in this JAX: compile time is reported as 0
            pass
        _compile_clock["registered"] = True
    _compile_clock.update(on=True, seconds=0.0)
    start = time.perf_counter()
    try:
        result = jax.block_until_ready(function(*args))
    finally:
        _compile_clock["on"] = False
    first = time.perf_counter() - start
    runs = np.empty(calls)
    for i in range(calls):
        start = time.perf_counter()
        jax.block_until_ready(function(*args))
        runs[i] = time.perf_counter() - start
    return Timing(result, first, _compile_clock["seconds"], runs)
