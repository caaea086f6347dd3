"""Scenario batches in one file (``.npz``): read recorded traffic with one environment, use it in another.

commonroad-io and the learning extra cannot share a virtual environment (their protobuf pins differ), so a batch
read from CommonRoad files (:func:`jaxavoid.commonroad.load_many`) is written with :func:`save_scenarios` where
commonroad-io is installed, and read back with :func:`load_scenarios` anywhere, for instance into a training bank
(``"recorded:FILE"``, :mod:`jaxavoid.rl.bank`). Synthetic batches (edges, lane traffic) round-trip too.

The file is a NumPy ``.npz`` archive, written atomically (:func:`jaxavoid.core.files.atomic_write`):

- one array per leaf of the Scenario pytree, named by its field path (``path.points``, ``recording.position``,
  ``lanes.lane.arc_length``, …), with its dtype and shape, leading axis S;
- ``layout``: JSON text with ``format`` (:data:`FORMAT`), ``nodes`` (each present dataclass field's class name by
  field path, ``""`` the Scenario itself; absent optional parts, such as ``recording`` of a synthetic scene, have no
  entry) and ``dt``, the time step the recording was resampled at (null for a synthetic batch).

:func:`load_scenarios` refuses, as one :class:`~jaxavoid.core.validation.ValidationError` naming the file, what
it cannot rebuild: a missing file, a file that is not an ``.npz`` archive, another format, an unknown class, a
missing or unexpected array, a batch whose leaves disagree on S. It reads no pickled objects.
"""

from __future__ import annotations

import dataclasses
import io
import json
import zipfile
from pathlib import Path as FilePath

import jax.numpy as jnp
import numpy as np

from jaxavoid.core.files import atomic_write
from jaxavoid.core.validation import ValidationError
from jaxavoid.model.dynamics import VehicleState
from jaxavoid.model.footprints import Footprints
from jaxavoid.model.obstacles import Obstacles, Recording
from jaxavoid.model.path import Path
from jaxavoid.model.road import RoadEdges
from jaxavoid.model.scenarios import Scenario
from jaxavoid.model.scene_rules import GoalRegion, SceneLimits
from jaxavoid.model.traffic import LaneTraffic

FORMAT = "jaxavoid-scenarios/1"
CLASSES = {cls.__name__: cls for cls in (Scenario, Path, Obstacles, VehicleState, RoadEdges, Recording,
                                         SceneLimits, GoalRegion, Footprints, LaneTraffic)}
LAYOUT = "layout"


def _flatten(node, prefix: str, arrays: dict, nodes: dict) -> None:
    nodes[prefix] = type(node).__name__
    for field in dataclasses.fields(node):
        value = getattr(node, field.name)
        name = f"{prefix}.{field.name}" if prefix else field.name
        if value is None:
            continue
        if dataclasses.is_dataclass(value):
            _flatten(value, name, arrays, nodes)
        else:
            arrays[name] = np.asarray(value)


def save_scenarios(path, scenarios: Scenario, *, dt: float | None = None) -> FilePath:
    """Write the batched ``scenarios`` (leading axis S) to ``path`` (module docstring); ``dt`` (s) is the step a
    recording was resampled at, checked again by whoever replays it. Returns the path."""
    if not isinstance(scenarios, Scenario) or np.ndim(scenarios.subtarget_s) != 1:
        raise ValidationError("save_scenarios takes a batched jaxavoid.Scenario (subtarget_s of shape (S,))")
    if dt is not None and not (np.isfinite(dt) and dt > 0):
        raise ValidationError(f"save_scenarios: dt must be a finite number > 0 (s), got {dt!r}")
    arrays, nodes = {}, {}
    _flatten(scenarios, "", arrays, nodes)
    if LAYOUT in arrays:
        raise ValidationError(f"save_scenarios: a field is named {LAYOUT!r}, the layout's own name")
    arrays[LAYOUT] = np.array(json.dumps({"format": FORMAT, "nodes": nodes, "dt": dt}))
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    path = FilePath(path)
    atomic_write(path, buffer.getvalue())
    return path


def _refuse(path, why: str):
    raise ValidationError(f"{path}: {why} (a scenario file written by jaxavoid.save_scenarios, format {FORMAT})")


def _build(path, cls, prefix: str, nodes: dict, arrays: dict, used: set):
    values = {}
    for field in dataclasses.fields(cls):
        name = f"{prefix}.{field.name}" if prefix else field.name
        if name in nodes:
            child = CLASSES.get(nodes[name])
            if child is None:
                _refuse(path, f"names the unknown class {nodes[name]!r} at {name!r}")
            values[field.name] = _build(path, child, name, nodes, arrays, used)
        elif name in arrays:
            values[field.name] = jnp.asarray(arrays[name])
            used.add(name)
        elif field.default is dataclasses.MISSING:
            _refuse(path, f"lacks the array {name!r}")
    return cls(**values)


def read_layout(path) -> dict:
    """The ``layout`` of the scenario file at ``path`` (format, nodes, dt), refused as the module docstring says."""
    path = FilePath(path)
    if not path.is_file():
        raise ValidationError(f"{path}: no such file" if not path.exists() else f"{path}: not a file")
    try:
        with np.load(path, allow_pickle=False) as archive:
            text = str(archive[LAYOUT]) if LAYOUT in archive.files else None
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as error:
        _refuse(path, f"is not a readable .npz archive ({error})")
    if text is None:
        _refuse(path, f"has no {LAYOUT!r} entry")
    try:
        layout = json.loads(text)
    except json.JSONDecodeError:
        _refuse(path, f"has a {LAYOUT!r} entry that is not JSON")
    if not isinstance(layout, dict) or layout.get("format") != FORMAT or not isinstance(layout.get("nodes"), dict):
        _refuse(path, f"has the format {layout.get('format') if isinstance(layout, dict) else layout!r}")
    return layout


def load_scenarios(path) -> tuple[Scenario, float | None]:
    """The batched Scenario saved at ``path`` and the ``dt`` it was saved with (None: synthetic)."""
    layout = read_layout(path)
    nodes = layout["nodes"]
    if nodes.get("") != "Scenario":
        _refuse(path, "does not hold a Scenario at its root")
    try:
        with np.load(path, allow_pickle=False) as archive:
            arrays = {name: archive[name] for name in archive.files if name != LAYOUT}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as error:
        _refuse(path, f"is not a readable .npz archive ({error})")
    used: set = set()
    scenarios = _build(path, Scenario, "", nodes, arrays, used)
    unexpected = sorted(set(arrays) - used)
    if unexpected:
        _refuse(path, f"holds arrays no field reads: {', '.join(unexpected[:4])}")
    counts = {int(np.shape(array)[0]) if np.ndim(array) else None for array in arrays.values()}
    if len(counts) != 1 or None in counts:
        _refuse(path, "has leaves that disagree on the scenario count S (each leaf's leading axis)")
    return scenarios, layout.get("dt")
