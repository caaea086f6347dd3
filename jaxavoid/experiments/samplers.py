"""Designs of parameter sets for sweeps: grid, uniform random, Latin hypercube, Sobol (Saltelli) and Morris.

A design is a table of P parameter sets over D named :class:`~jaxavoid.model.params.Params` fields (dotted names such as
``"planner.k1"``): a :class:`Design` whose ``values`` has shape (P, D), float64. Every sampler is seeded and
deterministic for a given seed and library version.

- ``grid(values)``: the Cartesian product of listed values, P = ∏ n_d, the last parameter varying fastest.
- ``uniform(bounds, count, seed)``: x_pd ~ U[low_d, high_d) independently, P = count.
- ``latin_hypercube(bounds, count, seed)``: scipy's ``qmc.LatinHypercube``; each of the ``count`` equal strata of
  every parameter's range holds exactly one point, P = count.
- ``sobol(bounds, base_samples, seed)``: SALib's Saltelli scheme on a scrambled Sobol' sequence, as needed by
  :func:`jaxavoid.sensitivity.sobol_indices`: P = N·(D + 2) rows (N·(2D + 2) with second-order terms), N a power
  of two. The row order is SALib's and must be kept.
- ``morris(bounds, trajectories, levels, seed)``: SALib's Morris one-at-a-time trajectories on a ``levels``-level
  grid, P = r·(D + 1) for r trajectories. The row order must be kept.

Bounds are checked against each field's allowed range (``field.metadata["allowed"]``), closed intervals
[low, high] with low < high. The planner's ordering θ_min < θ_mid is a constraint *between* parameters; decision:
designs are never clipped or filtered (that would bias the sampled distribution and break the Sobol and Morris
estimators, which need every row). Bounded samplers refuse boxes in which θ_min ≥ θ_mid is possible at all
(``upper(θ_min) < lower(θ_mid)`` is required, the fixed value standing in for a parameter that is not sampled),
and ``grid`` refuses value lists whose product contains crossing rows, listing them.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Mapping, Sequence

import numpy as np
import pandas as pd

from jaxavoid.core.validation import ValidationError
from jaxavoid.model.params import PARAM_GROUPS, Params, split_name

SAMPLERS = ("grid", "uniform", "latin_hypercube", "sobol", "morris")
ORDERED_PAIRS = (("planner.theta_min", "planner.theta_mid"),)  # (low, high): low < high in every parameter set


@dataclasses.dataclass(frozen=True, eq=False)
class Design:
    """P parameter sets over D named fields.

    Attributes:
        sampler: one of :data:`SAMPLERS`, or ``"table"`` for a user-given table.
        names: the D dotted parameter names, in column order.
        values: (P, D) float64; row p is parameter set p.
        bounds: name → (low, high) for bounded samplers (what SALib calls the problem), else None.
        options: the sampler's settings (seed, counts, levels, ...), JSON-serialisable; kept in the manifest.
    """

    sampler: str
    names: tuple[str, ...]
    values: np.ndarray
    bounds: dict[str, tuple[float, float]] | None = None
    options: dict = dataclasses.field(default_factory=dict)

    @property
    def count(self) -> int:
        return int(self.values.shape[0])

    def table(self) -> pd.DataFrame:
        """The design as a DataFrame: one row per parameter set (index 0…P−1), one column per parameter."""
        return pd.DataFrame(self.values, columns=list(self.names))

    def problem(self) -> dict:
        """The SALib problem dict (``num_vars``, ``names``, ``bounds``) of a bounded design."""
        if self.bounds is None:
            raise ValidationError(f"a {self.sampler!r} design has no bounds (SALib problem)")
        return _problem(self.names, self.bounds)

    def describe(self) -> dict:
        """JSON-ready description for the manifest (the values themselves are fingerprinted separately)."""
        bounds = None if self.bounds is None else {name: list(self.bounds[name]) for name in self.names}
        return {"name": self.sampler, "parameters": list(self.names), "bounds": bounds, "options": self.options,
                "count": self.count}


def from_table(table, *, base: Params | None = None) -> Design:
    """A :class:`Design` from a user's table (DataFrame or mapping name → 1-D values), checked like ``grid``."""
    frame = pd.DataFrame(table) if not isinstance(table, pd.DataFrame) else table
    if frame.shape[1] == 0 or frame.shape[0] == 0:
        raise ValidationError(f"a parameter table needs at least one row and one column, got shape {frame.shape}")
    names = tuple(str(name) for name in frame.columns)
    values = _as_float_matrix(frame, names)
    for column, name in enumerate(names):
        _check_in_field_range(name, values[:, column], what="values")
    _check_rows(names, values, base)
    return Design("table", names, values)


# -------------------------------------------------------------------------------------------------- samplers


def grid(values: Mapping[str, Sequence[float]], *, base: Params | None = None) -> Design:
    """The Cartesian product of the listed values, P = ∏ len(values[name]); the last name varies fastest.

    Each list must be non-empty, finite, without duplicates and inside the field's allowed range; rows with
    θ_min ≥ θ_mid (``base`` or the defaults filling in an unlisted one) are refused, listed in the error.
    """
    if not values:
        raise ValidationError("grid needs at least one parameter with values")
    names, levels = [], []
    for name, listed in values.items():
        split_name(name)
        array = np.asarray(listed, dtype=float).ravel() if _is_sequence(listed) else None
        if array is None or array.size == 0:
            raise ValidationError(f"parameters.{name}.values must be a non-empty list of numbers, got {listed!r}")
        if not np.all(np.isfinite(array)):
            raise ValidationError(f"parameters.{name}.values must be finite, got {listed!r}")
        if np.unique(array).size != array.size:
            raise ValidationError(f"parameters.{name}.values has duplicates: {listed!r}")
        _check_in_field_range(name, array, what="values")
        names.append(name)
        levels.append(array)
    matrix = np.array(list(itertools.product(*levels)), dtype=float).reshape(-1, len(names))
    _check_rows(tuple(names), matrix, base)
    return Design("grid", tuple(names), matrix, None, {"values": {n: lv.tolist() for n, lv in zip(names, levels,
                                                                                                   strict=True)}})


def uniform(bounds: Mapping[str, Sequence[float]], count: int, *, seed: int, base: Params | None = None) -> Design:
    """``count`` sets, each parameter independently uniform on [low, high) (NumPy PCG64 from ``seed``)."""
    names, lows, highs = check_bounds(bounds, base=base)
    _check_count("sampler.samples", count)
    unit = np.random.default_rng(_seed(seed)).random((count, len(names)))
    return Design("uniform", names, lows + unit * (highs - lows), _bounds_dict(names, lows, highs),
                  {"seed": seed, "samples": count})


def latin_hypercube(bounds: Mapping[str, Sequence[float]], count: int, *, seed: int,
                    base: Params | None = None) -> Design:
    """``count`` sets on a Latin hypercube (``scipy.stats.qmc.LatinHypercube``, random placement in each stratum)."""
    from scipy.stats import qmc

    names, lows, highs = check_bounds(bounds, base=base)
    _check_count("sampler.samples", count)
    unit = qmc.LatinHypercube(d=len(names), seed=np.random.default_rng(_seed(seed))).random(count)
    return Design("latin_hypercube", names, qmc.scale(unit, lows, highs), _bounds_dict(names, lows, highs),
                  {"seed": seed, "samples": count})


def sobol(bounds: Mapping[str, Sequence[float]], base_samples: int, *, seed: int, second_order: bool = False,
          base: Params | None = None) -> Design:
    """SALib's Saltelli design for Sobol indices: N·(D + 2) rows (N·(2D + 2) with ``second_order``).

    N = ``base_samples`` must be a power of two (the balance properties of the Sobol' sequence hold only then;
    SALib merely warns). The sequence is scrambled with ``seed``.
    """
    from SALib.sample import sobol as salib_sobol

    names, lows, highs = check_bounds(bounds, base=base)
    _check_count("sampler.samples", base_samples)
    if base_samples & (base_samples - 1):
        raise ValidationError(f"sampler.samples (the Sobol base sample N) must be a power of two, got {base_samples}")
    design_bounds = _bounds_dict(names, lows, highs)
    problem = _problem(names, design_bounds)
    values = salib_sobol.sample(problem, base_samples, calc_second_order=second_order, scramble=True,
                                seed=_seed(seed))
    return Design("sobol", names, np.asarray(values, dtype=float), design_bounds,
                  {"seed": seed, "samples": base_samples, "second_order": bool(second_order)})


def morris(bounds: Mapping[str, Sequence[float]], trajectories: int, *, levels: int = 4, seed: int,
           base: Params | None = None) -> Design:
    """SALib's Morris design: ``trajectories`` one-at-a-time paths of D + 1 points on a ``levels``-level grid.

    ``levels`` must be even and >= 2 (SALib's step Δ = levels / (2·(levels − 1)) then maps grid points onto grid
    points).
    """
    from SALib.sample import morris as salib_morris

    names, lows, highs = check_bounds(bounds, base=base)
    _check_count("sampler.samples", trajectories, minimum=2)
    if isinstance(levels, bool) or not isinstance(levels, (int, np.integer)) or levels < 2 or levels % 2:
        raise ValidationError(f"sampler.levels must be an even integer >= 2, got {levels!r}")
    design_bounds = _bounds_dict(names, lows, highs)
    values = salib_morris.sample(_problem(names, design_bounds), trajectories, num_levels=int(levels),
                                 seed=_seed(seed))
    return Design("morris", names, np.asarray(values, dtype=float), design_bounds,
                  {"seed": seed, "samples": trajectories, "levels": int(levels)})


# ------------------------------------------------------------------------------------------------ validation


def check_bounds(bounds: Mapping[str, Sequence[float]], *, base: Params | None = None
                 ) -> tuple[tuple[str, ...], np.ndarray, np.ndarray]:
    """(names, lows, highs) of valid bounds: known names, finite low < high, inside each field's allowed range,
    and θ_min < θ_mid guaranteed over the whole box (see the module docstring)."""
    if not bounds:
        raise ValidationError("a bounded sampler needs at least one parameter with bounds")
    names, lows, highs = [], [], []
    for name, pair in bounds.items():
        split_name(name)
        array = np.asarray(pair, dtype=float).ravel() if _is_sequence(pair) else None
        if array is None or array.size != 2:
            raise ValidationError(f"parameters.{name}.bounds must be [lower, upper], got {pair!r}")
        low, high = (float(v) for v in array)
        if not (math.isfinite(low) and math.isfinite(high)):
            raise ValidationError(f"parameters.{name}.bounds must be finite, got {pair!r}")
        if not low < high:
            raise ValidationError(f"parameters.{name}.bounds: lower must be < upper, got [{low:g}, {high:g}]")
        _check_in_field_range(name, array, what="bounds")
        names.append(name)
        lows.append(low)
        highs.append(high)
    names = tuple(names)
    lows_array, highs_array = np.array(lows), np.array(highs)
    fixed = (base or Params()).flat()
    for low_name, high_name in ORDERED_PAIRS:
        if low_name not in names and high_name not in names:
            continue
        top_of_low = highs_array[names.index(low_name)] if low_name in names else float(fixed[low_name])
        bottom_of_high = lows_array[names.index(high_name)] if high_name in names else float(fixed[high_name])
        if not top_of_low < bottom_of_high:
            where = lambda name: "bounds" if name in names else "fixed value"  # noqa: E731
            raise ValidationError(
                f"{low_name} must be < {high_name} in every parameter set, but the {where(low_name)} of {low_name} "
                f"reach {top_of_low:g} and the {where(high_name)} of {high_name} go down to {bottom_of_high:g}; "
                f"choose ranges that do not overlap (e.g. {low_name} in [0.02, 0.3], {high_name} in [0.35, 1.2])")
    return names, lows_array, highs_array


def _check_rows(names: tuple[str, ...], values: np.ndarray, base: Params | None) -> None:
    """Refuse rows with θ_min ≥ θ_mid, listing the first few offending rows."""
    fixed = (base or Params()).flat()
    for low_name, high_name in ORDERED_PAIRS:
        if low_name not in names and high_name not in names:
            continue
        low = values[:, names.index(low_name)] if low_name in names else np.full(len(values), float(fixed[low_name]))
        high = (values[:, names.index(high_name)] if high_name in names
                else np.full(len(values), float(fixed[high_name])))
        bad = np.flatnonzero(~(low < high))
        if bad.size:
            shown = ", ".join(f"row {r} ({low_name}={low[r]:g}, {high_name}={high[r]:g})" for r in bad[:5])
            more = f" and {bad.size - 5} more" if bad.size > 5 else ""
            raise ValidationError(f"{low_name} must be < {high_name}; {bad.size} of {len(values)} parameter sets "
                                  f"violate it: {shown}{more}")


def _check_in_field_range(name: str, array: np.ndarray, *, what: str) -> None:
    group, field_name = split_name(name)
    field = next(f for f in dataclasses.fields(PARAM_GROUPS[group]) if f.name == field_name)
    allowed = field.metadata["allowed"]
    bad = allowed.violated(np.asarray(array, dtype=float))
    if np.any(bad):
        unit = f" {field.metadata['unit']}" if field.metadata["unit"] else ""
        shown = ", ".join(f"{v:g}" for v in np.asarray(array)[bad][:3])
        raise ValidationError(f"parameters.{name}.{what} must lie in {name}'s allowed range "
                              f"{allowed.describe()}{unit}, got {shown}")


def _check_count(name: str, count, minimum: int = 1) -> None:
    if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or count < minimum:
        raise ValidationError(f"{name} must be an integer >= {minimum}, got {count!r}")


def _seed(seed) -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValidationError(f"sampler.seed must be an integer >= 0, got {seed!r}")
    return int(seed)


def _is_sequence(value) -> bool:
    return isinstance(value, (list, tuple, np.ndarray)) and all(
        isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool) for v in np.ravel(value))


def _as_float_matrix(frame: pd.DataFrame, names: tuple[str, ...]) -> np.ndarray:
    for name in names:
        split_name(name)
    try:
        values = frame.to_numpy(dtype=float)
    except (TypeError, ValueError) as error:
        raise ValidationError(f"parameter table values must be numeric: {error}") from None
    if not np.all(np.isfinite(values)):
        raise ValidationError("parameter table values must be finite (no NaN or inf)")
    return values


def _bounds_dict(names, lows, highs) -> dict[str, tuple[float, float]]:
    return {name: (float(low), float(high)) for name, low, high in zip(names, lows, highs, strict=True)}


def _problem(names, bounds) -> dict:
    return {"num_vars": len(names), "names": list(names), "bounds": [list(bounds[name]) for name in names]}
