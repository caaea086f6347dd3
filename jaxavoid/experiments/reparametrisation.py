"""The reparametrisation of the tuned parameters: unconstrained raw values ↔ valid parameter sets.

Adam works on unconstrained raw values u, mapped into each field's allowed range (``allowed`` metadata of
:mod:`jaxavoid.model.params`) so that every iterate is valid by construction:

- bounded [a, b]: x = a + (b − a)·(ε + (1 − 2ε)·σ(u)), ε = 10⁻³ (strictly inside, also in float32);
- bounded below only: x = a + s·softplus(u) (+ 10⁻⁶·s if the bound is open), s = (x₀ − a)/log 2 so that u = 0
  is the starting value x₀ and a step in u is a relative step in x;
- θ_mid > θ_min by construction: θ_mid = θ_min + (2π − θ_min)·(ε + (1 − 2ε)·σ(u)); θ_min alone (θ_mid fixed)
  lies in [0, θ_mid) the same way.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import numpy as np

from jaxavoid.model.params import PARAM_GROUPS, Params, split_name

# ε of the bounded maps: values stay at least ε·(b − a) inside [a, b], which float32 resolves at road scales.
BOUND_MARGIN = 1e-3
# A start value on or beyond a bound is moved this far inside (relative) before inverting the map.
_INVERSE_CLIP = 1e-6


def _allowed(name: str):
    group, field = split_name(name)
    return next(f for f in dataclasses.fields(PARAM_GROUPS[group]) if f.name == field).metadata["allowed"]


def _softplus_inverse(y):
    return np.log(np.expm1(np.maximum(y, _INVERSE_CLIP)))


def _logit(u):
    u = np.clip(u, _INVERSE_CLIP, 1.0 - _INVERSE_CLIP)
    return np.log(u) - np.log1p(-u)


def _unit_interval(raw):
    """ε + (1 − 2ε)·σ(u), in [ε, 1 − ε] for every finite u (also in float32)."""
    return BOUND_MARGIN + (1.0 - 2.0 * BOUND_MARGIN) * jax.nn.sigmoid(raw)


def _from_unit(value, low, high):
    return _logit(((value - low) / (high - low) - BOUND_MARGIN) / (1.0 - 2.0 * BOUND_MARGIN))


@dataclasses.dataclass(frozen=True)
class Reparametrisation:
    """Raw ↔ parameter maps for the tuned ``names`` (module docstring); ``scales`` fix the softplus maps at the
    starting values. Hashable: a static part of the compiled tuning step."""

    names: tuple[str, ...]
    scales: tuple[float, ...]

    @classmethod
    def around(cls, names, params: Params) -> Reparametrisation:
        """Maps whose raw value 0 is ``params`` for the softplus-mapped names."""
        names = tuple(names)
        flat = params.flat()
        scales = []
        for name in names:
            allowed = _allowed(name)
            value = float(flat[name])
            if allowed.low is not None:
                scale = max(value - allowed.low, 1e-3) / math.log(2.0)
            elif allowed.high is not None:
                scale = max(allowed.high - value, 1e-3) / math.log(2.0)
            else:
                scale = max(abs(value), 1e-3)
            scales.append(float(scale))
        return cls(names, tuple(scales))

    def _kind(self, name):
        if name == "planner.theta_mid":
            return "above_theta_min"
        if name == "planner.theta_min" and "planner.theta_mid" not in self.names:
            return "below_theta_mid"
        allowed = _allowed(name)
        if allowed.low is not None and allowed.high is not None:
            return "bounded"
        if allowed.low is not None:
            return "lower"
        return "upper" if allowed.high is not None else "free"

    def to_params(self, raw, base: Params) -> Params:
        """Parameters for raw values ``raw`` (D,), the untuned fields from ``base``; traceable."""
        values = {}
        order = sorted(range(len(self.names)), key=lambda i: self.names[i] == "planner.theta_mid")
        for i in order:
            name, u, scale = self.names[i], raw[i], self.scales[i]
            allowed, kind = _allowed(name), self._kind(name)
            if kind == "above_theta_min":
                low = values.get("planner.theta_min", base.planner.theta_min)
                high = allowed.high
                value = low + (high - low) * _unit_interval(u)
            elif kind == "below_theta_mid":
                low = allowed.low
                value = low + (base.planner.theta_mid - low) * _unit_interval(u)
            elif kind == "bounded":
                value = allowed.low + (allowed.high - allowed.low) * _unit_interval(u)
            elif kind == "lower":
                value = allowed.low + scale * jax.nn.softplus(u) + (1e-6 * scale if allowed.low_open else 0.0)
            elif kind == "upper":
                value = allowed.high - scale * jax.nn.softplus(u) - (1e-6 * scale if allowed.high_open else 0.0)
            else:
                value = scale * u
            values[name] = value
        return base.replace(**values)

    def to_raw(self, params: Params) -> np.ndarray:
        """Raw values (D,) of one parameter set (host, float64): the inverse of :meth:`to_params`."""
        flat = {name: float(value) for name, value in params.flat().items()}
        raw = []
        for name, scale in zip(self.names, self.scales, strict=True):
            allowed, kind, value = _allowed(name), self._kind(name), flat[name]
            if kind == "above_theta_min":
                raw.append(_from_unit(value, flat["planner.theta_min"], allowed.high))
            elif kind == "below_theta_mid":
                raw.append(_from_unit(value, allowed.low, flat["planner.theta_mid"]))
            elif kind == "bounded":
                raw.append(_from_unit(value, allowed.low, allowed.high))
            elif kind == "lower":
                raw.append(_softplus_inverse((value - allowed.low) / scale))
            elif kind == "upper":
                raw.append(_softplus_inverse((allowed.high - value) / scale))
            else:
                raw.append(value / scale)
        return np.asarray(raw, dtype=np.float64)
