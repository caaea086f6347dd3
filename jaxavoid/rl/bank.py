"""The training scenario bank: a list of sources, each a string, joined into one batched Scenario.

Sources (``PPOConfig.bank``, the ``bank`` key of a training TOML's ``[ppo]`` table, ``jaxavoid train --bank``)::

    "random"                   random_road(key(bank_seed), bank_size, road=True)   (the default bank)
    "random:N"                 random_road(key(bank_seed), N, road=True)
    "paper"                    paper_road(road=True): the paper's §2 road, a pedestrian 30, 20, 10 m ahead
    "paper:KIND"               paper_road(kind=KIND, road=True), KIND static, vehicle or pedestrian
    "suite:NAME:LEVEL"         jaxavoid.suite(NAME, LEVEL, 512): keys 0–511 of the suite's level
    "suite:NAME:LEVEL:COUNT"   jaxavoid.suite(NAME, LEVEL, COUNT): keys 0 … COUNT − 1

for example ``bank = ["random:2048", "paper", "suite:narrow-v2:3", "suite:dense-v1:1"]``. ``AvoidEnv.reset``
draws a row of the joined bank uniformly, so each source is drawn in proportion to its scene count. Sources differ
in path vertices M and edge segments K (random roads 16 and 15, the paper's road 2 and 1, suites 9 and 8) and may
differ in obstacle rows N: every source is padded to the largest of each
(:func:`jaxavoid.model.padding.pad_scenarios`), which changes no step. Random roads' cars follow their lanes
(:mod:`jaxavoid.model.traffic`); in a bank that mixes them with other sources, the other sources' rows follow no
lane (eq 10, as before). A suite's scenes keep their road edges; the
bank's episodes are truncated at one horizon (``PPOConfig.horizon``), not at each suite's
(:func:`jaxavoid.suites.registry.suite_config`, 300 steps). The suite keys from COUNT on are not trained on: a
held-out set (``sweeps/learning_study.py --suite``).

**Recorded traffic**: ``"recorded:FILE"`` (every scene) or ``"recorded:FILE:COUNT"`` (the first COUNT) reads a
scenario file (:func:`jaxavoid.save_scenarios`; in the environment that has commonroad-io,
``jaxavoid.save_scenarios(FILE, jaxavoid.commonroad.load_many(paths, dt=0.05), dt=0.05)``), which must have been
resampled at the training step ``SimConfig().dt``. A recorded Scenario carries a Recording, obstacle ids, a speed
limit, a goal region and footprints, so its pytree differs from a synthetic one: a bank with a recorded source holds
that one source only. Each episode is then a recorded scene under its own speed limit and goal
(:class:`~jaxavoid.rl.env.AvoidEnv`, as ``evaluate`` runs it).
"""

from __future__ import annotations

import dataclasses

import jax

from jaxavoid.core.validation import ValidationError
from jaxavoid.model.padding import pad_scenarios, scene_sizes
from jaxavoid.model.params import SimConfig
from jaxavoid.model.scenarios import OBSTACLE_KINDS, Scenario, concatenate_scenarios, paper_road, random_road
from jaxavoid.recorded.scene_file import load_scenarios, read_layout
from jaxavoid.suites.families import LEVEL_COUNT
from jaxavoid.suites.registry import KEYS_PER_LEVEL, SUITES, suite

DEFAULT_BANK = ("random",)
SUITE_BANK_COUNT = 512  # suite scenes per source by default: keys 512–1023 stay held out
FORMS = ("random", "random:N", "paper", "paper:KIND", "suite:NAME:LEVEL", "suite:NAME:LEVEL:COUNT", "recorded:FILE",
         "recorded:FILE:COUNT")


@dataclasses.dataclass(frozen=True)
class Source:
    """One parsed source: ``kind`` (random, paper, suite, recorded), ``count`` (None: the default, every scene of
    a file), ``name`` (the paper road's obstacle kind, the suite's name or the file) and ``level`` (suites)."""

    kind: str
    count: int | None = None
    name: str | None = None
    level: int | None = None


def _refuse(field: str, entry, why: str):
    raise ValidationError(f"{field}: {entry!r} {why}; a source is one of {', '.join(FORMS)} (suites: "
                          f"{', '.join(SUITES)}; levels 1-{LEVEL_COUNT}; paper kinds: {', '.join(OBSTACLE_KINDS)})")


def _integer(field: str, entry, text: str, what: str, low: int, high: int) -> int:
    if not text.isdigit() or not low <= int(text) <= high:
        _refuse(field, entry, f"has {what} {text!r}, not an integer in [{low}, {high}]")
    return int(text)


def parse_source(entry, field: str = "ppo.bank") -> Source:
    """One source string (module docstring) as a :class:`Source`; anything else is refused naming ``field``."""
    if not isinstance(entry, str):
        _refuse(field, entry, "is not a string")
    parts = entry.split(":")
    kind, rest = parts[0], parts[1:]
    if kind == "random" and len(rest) <= 1:
        count = _integer(field, entry, rest[0], "a count", 1, 1 << 20) if rest else None
        return Source("random", count=count)
    if kind == "paper" and len(rest) <= 1:
        if rest and rest[0] not in OBSTACLE_KINDS:
            _refuse(field, entry, f"names the obstacle kind {rest[0]!r}")
        return Source("paper", name=rest[0] if rest else "pedestrian")
    if kind == "suite" and len(rest) in (2, 3):
        if rest[0] not in SUITES:
            _refuse(field, entry, f"names the unknown suite {rest[0]!r}")
        level = _integer(field, entry, rest[1], "the level", 1, LEVEL_COUNT)
        count = _integer(field, entry, rest[2], "a count", 1, KEYS_PER_LEVEL) if len(rest) == 3 else None
        return Source("suite", count=count, name=rest[0], level=level)
    if kind == "recorded" and rest and rest[0]:
        count = None
        if len(rest) > 1 and rest[-1].isdigit():
            count = _integer(field, entry, rest[-1], "a count", 1, 1 << 20)
            rest = rest[:-1]
        name = ":".join(rest)
        try:
            dt = read_layout(name).get("dt")
        except ValidationError as error:
            raise ValidationError(f"{field}: {entry!r}: {error}") from None
        if dt is None or abs(dt - SimConfig().dt) > 1e-9:
            _refuse(field, entry, f"holds scenes resampled at dt = {dt} s, not the training step "
                                  f"{SimConfig().dt} s (read them with dt={SimConfig().dt})")
        return Source("recorded", count=count, name=name)
    _refuse(field, entry, "is not a source")


def parse_bank(entries, field: str = "ppo.bank") -> tuple[Source, ...]:
    """Every source of ``entries`` (a non-empty list of strings, no repeats), parsed on the host."""
    if isinstance(entries, str) or not isinstance(entries, (list, tuple)) or not entries:
        raise ValidationError(f"{field} must be a non-empty list of sources ({', '.join(FORMS)}), got {entries!r}")
    sources = tuple(parse_source(entry, field) for entry in entries)
    if len(sources) > 1 and any(source.kind == "recorded" for source in sources):
        raise ValidationError(f"{field}: a recorded source is a bank of its own (its scenes are another pytree than "
                              f"the synthetic ones; read several files into one with jaxavoid.commonroad.load_many), "
                              f"got {list(entries)!r}")
    seen = set()
    for entry, source in zip(entries, sources, strict=True):
        if dataclasses.replace(source, count=None) in seen:
            _refuse(field, entry, "repeats a source (the same scenes twice)")
        seen.add(dataclasses.replace(source, count=None))
    return sources


def _scenes(source: Source, bank_seed: int, bank_size: int) -> Scenario:
    if source.kind == "random":
        count = bank_size if source.count is None else source.count
        return random_road(jax.random.key(bank_seed), count, road=True)
    if source.kind == "paper":
        return paper_road(kind=source.name, road=True)
    if source.kind == "recorded":
        scenes, _ = load_scenarios(source.name)
        if scenes.recording is None:
            raise ValidationError(f"ppo.bank: {source.name} holds synthetic scenes, not recorded ones; use them "
                                  f"as a random or suite source")
        if source.count is not None and source.count > scenes.count:
            raise ValidationError(f"ppo.bank: {source.name} holds {scenes.count} scenes, fewer than the "
                                  f"{source.count} asked for")
        return scenes if source.count is None else scenes[:source.count]
    count = SUITE_BANK_COUNT if source.count is None else source.count
    return suite(source.name, source.level, count)


def build_bank(entries, bank_seed: int = 0, bank_size: int = 2048) -> tuple[Scenario, tuple[tuple[int, int], ...]]:
    """The joined bank of ``entries`` and each source's rows (start, stop) in it, in the order given; every source
    is padded to the largest M, N and K (module docstring)."""
    batches = [_scenes(source, bank_seed, bank_size) for source in parse_bank(entries)]
    if batches[0].recording is not None:  # parse_bank: then the only source
        return batches[0], ((0, batches[0].count),)
    sizes = [scene_sizes(batch) for batch in batches]
    points, capacity, edges = (max(size[i] for size in sizes) for i in range(3))
    lanes = any(batch.lanes is not None for batch in batches)  # the other sources: rows that follow no lane
    padded = [pad_scenarios(batch, points=points, capacity=capacity, edge_segments=edges, lanes=lanes)
              for batch in batches]
    rows, start = [], 0
    for batch in padded:
        rows.append((start, start + batch.count))
        start += batch.count
    return (padded[0] if len(padded) == 1 else concatenate_scenarios(padded)), tuple(rows)
