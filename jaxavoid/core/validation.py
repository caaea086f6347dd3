"""Host-side validation: bad input is refused before any tracing, with the field's name and its allowed range.

Values that are JAX tracers (a user differentiating or jitting through ``rollout``) cannot be inspected on the host;
their shapes are still checked, their values are not.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import jax
import numpy as np

# The largest PRNG seed that the command line and the sweep specs accept: seeds are unsigned 32-bit integers.
MAX_SEED = 2**32 - 1
# The largest finite float32: without jax_enable_x64 every traced value is float32, and a finite float64 beyond
# this (1e39) would become inf on the device, so it is refused on the host like inf itself.
FLOAT32_MAX = float(np.finfo(np.float32).max)


class ValidationError(ValueError):
    """Raised for input outside its allowed range; the message names the field and the range."""


@dataclass(frozen=True)
class Interval:
    """An allowed range ``low ⋯ high`` with open or closed ends (``None`` is unbounded)."""

    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False

    def describe(self) -> str:
        left = "(" if self.low_open or self.low is None else "["
        right = ")" if self.high_open or self.high is None else "]"
        low = "-inf" if self.low is None else f"{self.low:g}"
        high = "inf" if self.high is None else f"{self.high:g}"
        return f"{left}{low}, {high}{right}"

    def violated(self, values: np.ndarray) -> np.ndarray:
        bad = np.zeros(values.shape, dtype=bool)
        if self.low is not None:
            bad |= values <= self.low if self.low_open else values < self.low
        if self.high is not None:
            bad |= values >= self.high if self.high_open else values > self.high
        return bad


ANY = Interval()
POSITIVE = Interval(0.0, None, low_open=True)
NON_NEGATIVE = Interval(0.0, None)


def is_concrete(value) -> bool:
    """False for JAX tracers, whose values do not exist on the host."""
    return not isinstance(value, jax.core.Tracer)


def host_array(name: str, value, *, dtype=np.float64) -> np.ndarray | None:
    """``value`` as a NumPy array, or None for a tracer; refuses non-numeric input naming ``name``."""
    if not is_concrete(value):
        return None
    try:
        return np.asarray(value, dtype=dtype)
    except (TypeError, ValueError) as error:
        raise ValidationError(f"{name} must be numeric, got {type(value).__name__}: {error}") from None


def check_shape(name: str, value, expected: tuple) -> None:
    """``expected`` holds ints or None (any size); leading extra (batch) axes are not allowed here."""
    shape = np.shape(value)
    if len(shape) != len(expected) or any(e is not None and s != e for s, e in zip(shape, expected, strict=True)):
        sizes = ", ".join("any" if e is None else str(e) for e in expected)
        wanted = f"({sizes},)" if len(expected) == 1 else f"({sizes})"
        raise ValidationError(f"{name} must have shape {wanted}, got {tuple(shape)}")


def check_values(name: str, value, allowed: Interval = ANY, *, unit: str = "") -> None:
    """Every element finite and inside ``allowed``."""
    array = host_array(name, value)
    if array is None:
        return
    unit_text = f" {unit}" if unit else ""
    if not np.all(np.isfinite(array)):
        raise ValidationError(f"{name} must be finite (no NaN or inf) and lie in {allowed.describe()}{unit_text}, "
                              f"got {_sample(array[~np.isfinite(array)])}")
    if not jax.config.jax_enable_x64 and np.any(np.abs(array) > FLOAT32_MAX):
        raise ValidationError(f"{name} must be finite in float32 (|value| <= {FLOAT32_MAX:g}) and lie in "
                              f"{allowed.describe()}{unit_text}, got {_sample(array[np.abs(array) > FLOAT32_MAX])}")
    bad = allowed.violated(array)
    if not jax.config.jax_enable_x64:  # the range must hold for the float32 value the device sees too (1e-50 > 0 → 0)
        bad |= allowed.violated(array.astype(np.float32))
    if np.any(bad):
        raise ValidationError(f"{name} must lie in {allowed.describe()}{unit_text}, got {_sample(array[bad])}")


def check_less(name_low: str, low, name_high: str, high) -> None:
    """Elementwise ``low < high`` (for example theta_min < theta_mid)."""
    low_array, high_array = host_array(name_low, low), host_array(name_high, high)
    if low_array is None or high_array is None:
        return
    bad = ~(low_array < high_array)
    if np.any(bad):
        lows = np.broadcast_to(low_array, bad.shape)[bad]
        highs = np.broadcast_to(high_array, bad.shape)[bad]
        raise ValidationError(
            f"{name_low} must be < {name_high}, got {name_low}={_sample(lows)} and {name_high}={_sample(highs)}"
        )


def check_choice(name: str, value, choices) -> None:
    if value not in choices:
        raise ValidationError(f"{name} must be one of {sorted(choices)}, got {value!r}")


def check_int(name: str, value, minimum: int) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValidationError(f"{name} must be an integer >= {minimum}, got {value!r}")


def is_finite_number(value) -> bool:
    """A finite Python or NumPy real scalar; not a bool, a string or None (configuration values, not traced)."""
    numeric = isinstance(value, (int, float, np.floating, np.integer)) and not isinstance(value, bool)
    return numeric and math.isfinite(value)


def check_float(name: str, value, allowed: Interval, *, unit: str = "") -> None:
    """A static Python float (configuration, not traced)."""
    if not is_finite_number(value):
        raise ValidationError(f"{name} must be a finite number in {allowed.describe()}, got {value!r}")
    check_values(name, value, allowed, unit=unit)


def _sample(values: np.ndarray) -> str:
    flat = np.ravel(values)
    shown = ", ".join(f"{v:g}" for v in flat[:3])
    return shown if flat.size <= 3 else f"{shown}, ... ({flat.size} values)"
