"""Summary statistics shared by the commands, the comparison and the sweeps, and the timing of repeated calls.

Intervals are the normal approximation mean ± z·s/√n (z = 1.96 for 95 %), with s the sample standard deviation
(ddof = 1). For a rate (a mean of 0/1 values) this is the Wald interval; with n in the thousands and rates away
from 0 and 1 it agrees with the exact binomial interval to the digits reported.
"""

from __future__ import annotations

import math
import time

import jax
import numpy as np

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


def format_number(value: float, decimals: int) -> str:
    """``value`` with ``decimals`` decimals, or "n/a" when it is not finite."""
    return "n/a" if not math.isfinite(value) else f"{value:.{decimals}f}"


def format_interval(low: float, high: float, decimals: int, scale: float = 1.0, unit: str = "") -> str:
    """"[low, high]" scaled by ``scale`` with ``unit`` after each bound, or "n/a" when a bound is not finite."""
    if not (math.isfinite(low) and math.isfinite(high)):
        return "n/a"
    return f"[{low * scale:.{decimals}f}{unit}, {high * scale:.{decimals}f}{unit}]"


def timed_calls(function, args, calls: int) -> np.ndarray:
    """Wall seconds of ``calls`` calls of ``function(*args)`` (result ready), after one warm-up call that compiles."""
    jax.block_until_ready(function(*args))
    times = np.empty(calls)
    for i in range(calls):
        start = time.perf_counter()
        jax.block_until_ready(function(*args))
        times[i] = time.perf_counter() - start
    return times
