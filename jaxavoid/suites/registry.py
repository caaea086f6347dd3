"""Named, versioned benchmark suites: a family, five difficulty levels and 1,024 fixed keys per level.

A suite's scenes at a level are :func:`jaxavoid.suites.families.generate` over the keys

    split(fold_in(key(seed, impl="threefry2x32"), level), 1024)

— the PRNG implementation is pinned (threefry 2×32), whatever ``jax_default_prng_impl`` says, so that a suite's
arrays depend on its name alone. A suite is frozen once published: any change to its family, levels or seed needs
a new name; ``tests/test_suites.py`` pins a fingerprint (:func:`fingerprint`) of each one. A suite that the
planners outgrow (its hardest level no longer harder than its easiest, the knob check of
:mod:`jaxavoid.experiments.suite_compare`) is *superseded*: it still loads, unchanged, and names its successor;
:data:`CURRENT` (the leaderboard, the knob check) lists the others. ``narrow-v1`` is superseded by ``narrow-v2``:
with one parked car per row on a 7 m carriageway, its 2.6 m gap leaves 2.4–2.6 m on both sides of each car, which
a 9 m/s squeeze passes every time; ``narrow-v2`` shortens the spacing between the alternating cars (25 → 14 m).

Suites are evaluated with their road edges on (every scene carries :class:`~jaxavoid.model.road.RoadEdges`; leaving
the road ends the episode, ``SimConfig.road_departure = "terminate"``) and :func:`suite_config`'s horizon.
"""

from __future__ import annotations

import dataclasses
import hashlib

import jax
import numpy as np

from jaxavoid.core.validation import ValidationError
from jaxavoid.model.params import SimConfig
from jaxavoid.model.scenarios import Scenario
from jaxavoid.suites.families import CAPACITY, FAMILIES, LEVEL_COUNT, LEVELS, check_levels, check_range, generate

KEYS_PER_LEVEL = 1024
PRNG_IMPL = "threefry2x32"
SUITE_HORIZON = 300  # steps of 0.05 s: 15 s for 100 m started at 9–11 m/s
FINGERPRINT_RESOLUTION = 1e-4


@dataclasses.dataclass(frozen=True)
class Suite:
    """A registered suite: ``name`` (``<family>-v<version>``), its family, seed and a one-line description;
    ``levels``, its own level table for the family (None: ``LEVELS[family]``); ``superseded_by``, the suite that
    replaces it (None: current)."""

    name: str
    family: str
    seed: int
    description: str
    levels: tuple | None = None
    superseded_by: str | None = None

    def __post_init__(self):
        if self.levels is not None:
            check_levels(self.family, self.levels)

    @property
    def level_table(self) -> tuple:
        """The suite's five knob rows (level 1 first), in the order of ``KNOBS[family]``."""
        return LEVELS[self.family] if self.levels is None else self.levels

    def keys(self, level: int):
        """The suite's :data:`KEYS_PER_LEVEL` threefry keys of ``level`` (1–5), (1024,)."""
        check_range("level", level, 1, LEVEL_COUNT)
        root = jax.random.key(self.seed, impl=PRNG_IMPL)
        return jax.random.split(jax.random.fold_in(root, level), KEYS_PER_LEVEL)


SUITES = {suite.name: suite for suite in (
    Suite("dense-v1", "dense", 1701, "dense mixed traffic: 2 → 8 obstacles on 70 → 35 m of road"),
    Suite("narrow-v1", "narrow", 1702, "parked cars alternating sides 25 m apart, gap width 5.0 → 2.6 m",
          superseded_by="narrow-v2"),
    Suite("narrow-v2", "narrow", 1707, "parked cars alternating sides, gap 4.4 → 2.6 m, spacing 25 → 14 m",
          levels=((4.4, 25.0), (3.8, 21.0), (3.2, 18.0), (2.9, 16.0), (2.6, 14.0))),
    Suite("crossing-v1", "crossing", 1703, "2 → 6 pedestrians crossing, faster and timed closer to the vehicle"),
    Suite("cutin-v1", "cutin", 1704, "1 → 3 slower cars cutting in from the passing lane, gap 25 → 7 m"),
    Suite("oncoming-v1", "oncoming", 1705, "the ego lane blocked, 1 → 5 oncoming cars in the passing lane"),
    Suite("urban-v1", "urban", 1706, "4 → 8 obstacles, each parked, crossing, cutting in or oncoming"),
)}
"""Every published suite by name."""

CURRENT = tuple(name for name, entry in SUITES.items() if entry.superseded_by is None)
"""The suites not superseded, one per family: the leaderboard's and the knob check's."""

assert sorted(SUITES[name].family for name in CURRENT) == sorted(FAMILIES)
assert all(SUITES[s.superseded_by].superseded_by is None for s in SUITES.values() if s.superseded_by)


def get_suite(name: str) -> Suite:
    """The registered :class:`Suite` called ``name``; refused with the known names otherwise."""
    if name not in SUITES:
        raise ValidationError(f"suite must be one of {list(SUITES)}, got {name!r}")
    return SUITES[name]


def suite(name: str, level: int, count: int = KEYS_PER_LEVEL, *, start: int = 0) -> Scenario:
    """The scenes of suite ``name`` at ``level`` (1–5): keys ``start`` … ``start + count − 1`` of its 1,024, as a
    batched :class:`~jaxavoid.model.scenarios.Scenario` with road edges (``count`` scenes, 8 obstacle rows)."""
    entry = get_suite(name)
    check_range("count", count, 1, KEYS_PER_LEVEL)
    check_range("start", start, 0, KEYS_PER_LEVEL - count)
    return generate(entry.family, level, entry.keys(level)[start:start + count], entry.levels)


def suite_config(**changes) -> SimConfig:
    """The SimConfig suites are run under: :data:`SUITE_HORIZON` steps, 8 obstacle rows, road departure ends the
    episode; ``changes`` (``method=...``) are applied on top."""
    return SimConfig(horizon=SUITE_HORIZON, obstacle_capacity=CAPACITY, road_departure="terminate").replace(**changes)


def fingerprint(scenario: Scenario, resolution: float = FINGERPRINT_RESOLUTION) -> str:
    """SHA-256 (hex) of every array of ``scenario`` in pytree order: floats rounded to ``resolution``
    (round(x / resolution) as int64), booleans as bytes, each with its shape."""
    digest = hashlib.sha256()
    for leaf in jax.tree_util.tree_leaves(scenario):
        array = np.asarray(leaf)
        if np.issubdtype(array.dtype, np.floating):
            array = np.round(array.astype(np.float64) / resolution).astype(np.int64)
        digest.update(str(array.shape).encode())
        digest.update(np.ascontiguousarray(array).tobytes())
    return digest.hexdigest()
