"""A sweep's directory: its manifest, design, parts and aggregate files, written atomically and read back.

In ``out_dir``:

- ``manifest.json``: what the sweep is (design and its fingerprint, scenarios and their fingerprint, method,
  configuration, fixed parameters, chunk size, package versions) under ``"sweep"``; informational ``"run"`` and
  ``"analysis"`` entries. Written atomically before the first chunk. A directory with a different ``"sweep"`` is
  refused, and so is any non-empty directory without a manifest.
- ``design.parquet``: the design (``set`` and one float64 column per parameter).
- ``parts/chunk-00000.parquet``…: one file per finished chunk, written to a temporary file in ``parts/`` then
  renamed with ``os.replace`` (atomic on POSIX), so a part exists only when complete. With ``resume=True`` the
  finished parts are checked (their ``set`` column must be exactly their chunk's sets) and skipped: a sweep killed
  at any moment, even by SIGKILL, and resumed has exactly the rows of an uninterrupted one.
- ``aggregate.parquet`` and ``aggregate.csv``: the per-set table, written when the last chunk is done.

Part schema. Always ``set`` (int64, the row of the design) and the parameter columns (float64, the design's
values; evaluation uses the default JAX float dtype). Then either the per-set aggregates over the S scenarios
(``keep_scenarios=False``, the default; columns in :mod:`jaxavoid.experiments.aggregates`), or per-scenario rows
(``keep_scenarios=True``): ``scenario`` (int32, index in the scenario set) and one column per
:class:`~jaxavoid.model.metrics.Metrics` field, from which :func:`load_results` computes the same aggregates.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from jaxavoid.core.validation import ValidationError
from jaxavoid.core.version import __version__
from jaxavoid.experiments.aggregates import aggregate_metrics
from jaxavoid.experiments.samplers import Design
from jaxavoid.experiments.stats import host_metrics
from jaxavoid.experiments.storage import atomic_csv, atomic_parquet, atomic_write
from jaxavoid.model.metrics import METRIC_NAMES, Metrics

FORMAT = "jaxavoid-sweep/1"
PART_PATTERN = "chunk-{:05d}.parquet"


class SweepDirectoryError(ValidationError):
    """The output directory holds something else (another sweep, other files) or unreadable parts."""


@dataclasses.dataclass(frozen=True, eq=False)
class SweepResults:
    """A sweep's stored results.

    Attributes:
        out_dir: the sweep's directory.
        manifest: the parsed ``manifest.json``.
        design: the :class:`~jaxavoid.samplers.Design` that was run (rows in set order).
        aggregate: one row per finished parameter set (:mod:`jaxavoid.experiments.aggregates`), sorted by ``set``.
        scenario_rows: per-scenario rows sorted by (set, scenario), or None unless ``keep_scenarios``.
        missing_chunks: chunk indices without a part (empty when the sweep is complete).
        computed_chunks: chunks computed by the call that returned this (0 from :func:`load_results`).
        wall_seconds: wall time of that call (NaN from :func:`load_results`).
    """

    out_dir: Path
    manifest: dict
    design: Design
    aggregate: pd.DataFrame
    scenario_rows: pd.DataFrame | None
    missing_chunks: tuple[int, ...]
    computed_chunks: int = 0
    wall_seconds: float = math.nan

    @property
    def complete(self) -> bool:
        return not self.missing_chunks


def store_part(out: Path, design: Design, k: int, low: int, high: int, metrics: Metrics, keep_scenarios: bool,
               on_chunk) -> int:
    """Write chunk k's part (rows low…high−1 of the design) atomically; returns the number of sets stored."""
    host = {name: values[: high - low] for name, values in host_metrics(metrics).items()}
    sets = np.arange(low, high, dtype=np.int64)
    parameters = {name: design.values[low:high, column] for column, name in enumerate(design.names)}
    if keep_scenarios:
        scenario_count = host["success"].shape[1]
        columns = {"set": np.repeat(sets, scenario_count),
                   "scenario": np.tile(np.arange(scenario_count, dtype=np.int32), high - low)}
        columns |= {name: np.repeat(values, scenario_count) for name, values in parameters.items()}
        columns |= {name: values.reshape(-1) for name, values in host.items()}
    else:
        columns = {"set": sets, **parameters, **aggregate_metrics(host)}
    part = pd.DataFrame(columns)
    atomic_parquet(part, out / "parts" / PART_PATTERN.format(k))
    if on_chunk is not None:
        on_chunk(k, part)
    return high - low


# ------------------------------------------------------------------------------------------------------- loading


def load_results(out_dir) -> SweepResults:
    """Read a sweep's manifest, design and finished parts (complete or not) from ``out_dir``."""
    out = Path(out_dir)
    manifest = _read_manifest(out)
    if manifest is None:
        raise SweepDirectoryError(f"{out} holds no sweep (no manifest.json)")
    sweep = manifest["sweep"]
    design = _read_design(out, sweep)
    chunk_size, chunks = sweep["chunk_size"], sweep["chunks"]
    finished = finished_chunks(out, design.count, chunk_size, chunks)
    frames = [pd.read_parquet(out / "parts" / PART_PATTERN.format(k)) for k in finished]
    missing = tuple(k for k in range(chunks) if k not in set(finished))
    parameter_columns = ["set", *design.names]
    if sweep["keep_scenarios"]:
        rows = (pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(columns=parameter_columns))
        rows = rows.sort_values(["set", "scenario"], kind="stable").reset_index(drop=True)
        aggregate = _aggregate_rows(rows, design.names, sweep["scenarios"]["count"])
    else:
        rows = None
        aggregate = (pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(columns=parameter_columns))
        aggregate = aggregate.sort_values("set", kind="stable").reset_index(drop=True)
    return SweepResults(out, manifest, design, aggregate, rows, missing)


def _aggregate_rows(rows: pd.DataFrame, names, scenario_count: int) -> pd.DataFrame:
    """Aggregates from per-scenario rows sorted by (set, scenario): every set has the same S scenarios."""
    sets = rows["set"].to_numpy()[::scenario_count] if len(rows) else np.zeros(0, dtype=np.int64)
    if len(sets) == 0:
        return pd.DataFrame(columns=["set", *names])
    metrics = {name: rows[name].to_numpy().reshape(len(sets), scenario_count) for name in METRIC_NAMES}
    parameters = {name: rows[name].to_numpy()[::scenario_count] for name in names}
    return pd.DataFrame({"set": sets, **parameters, **aggregate_metrics(metrics)})


def _read_design(out: Path, sweep: dict) -> Design:
    described = sweep["design"]
    path = out / "design.parquet"
    if not path.exists():
        raise SweepDirectoryError(f"{path} is missing; the sweep directory is incomplete (rerun with resume)")
    table = pd.read_parquet(path)
    names = tuple(described["parameters"])
    values = table[list(names)].to_numpy(dtype=float)
    if _fingerprint_design(names, values) != described["fingerprint"]:
        raise SweepDirectoryError(f"{path} does not match the manifest's design fingerprint")
    bounds = None if described["bounds"] is None else {n: tuple(b) for n, b in described["bounds"].items()}
    return Design(described["name"], names, values, bounds, described["options"])


def finished_chunks(out: Path, set_count: int, chunk_size: int, chunks: int) -> list[int]:
    """Indices of the parts present; each is checked to hold exactly its chunk's sets."""
    finished = []
    for k in range(chunks):
        path = out / "parts" / PART_PATTERN.format(k)
        if not path.exists():
            continue
        try:
            sets = pq.read_table(path, columns=["set"]).column("set").to_numpy()
        except (OSError, pa.ArrowException, KeyError) as error:
            raise SweepDirectoryError(f"{path} is unreadable ({error}); delete it and resume to recompute it") from None
        expected = np.arange(k * chunk_size, min((k + 1) * chunk_size, set_count))
        if not np.array_equal(np.unique(sets), expected):
            raise SweepDirectoryError(f"{path} holds sets {sets.min()}…{sets.max()}, expected {expected[0]}…"
                                      f"{expected[-1]}; delete it and resume to recompute it")
        finished.append(k)
    return finished


# -------------------------------------------------------------------------------------------- manifest and files


def make_manifest(design, scenarios, config, base, chunk_size, chunks, keep_scenarios, scenario_spec, outputs,
              devices) -> dict:
    devices = list(jax.devices() if devices is None else devices)
    sweep = {
        "format": FORMAT,
        "jaxavoid_version": __version__,
        "jax_version": jax.__version__,
        "method": config.method,
        "config": dataclasses.asdict(config),
        "base_params": {name: float(value) for name, value in base.flat().items()},
        "design": {**design.describe(), "fingerprint": _fingerprint_design(design.names, design.values)},
        "scenarios": {"spec": scenario_spec, "count": scenarios.count, "fingerprint": _fingerprint_tree(scenarios)},
        "chunk_size": chunk_size,
        "chunks": chunks,
        "total_sets": design.count,
        "keep_scenarios": bool(keep_scenarios),
    }
    run = {"created": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "devices": len(devices),
           "platform": devices[0].platform, "python": sys.version.split()[0]}
    return _json_normal({"sweep": sweep, "run": run, "analysis": {"outputs": list(outputs)}})


def prepare_directory(out: Path, manifest: dict, design: Design, resume: bool) -> None:
    if out.exists() and not out.is_dir():
        raise SweepDirectoryError(f"{out} exists and is not a directory")
    out.mkdir(parents=True, exist_ok=True)
    existing = _read_manifest(out)
    if existing is None:
        if any(not entry.name.endswith(".tmp") for entry in out.iterdir()):
            raise SweepDirectoryError(f"{out} is not empty and holds no sweep (no manifest.json); choose an empty or "
                                      "new directory")
        atomic_write(out / "manifest.json", (json.dumps(manifest, indent=2) + "\n").encode())
    else:
        differences = _differences(existing.get("sweep", {}), manifest["sweep"])
        if differences:
            raise SweepDirectoryError(f"{out} holds a different sweep (its manifest differs in: "
                                      f"{', '.join(differences[:6])}); choose another directory")
        if not resume:
            raise SweepDirectoryError(f"{out} already holds this sweep; resume it (resume=True, --resume) or choose "
                                      "another directory")
    (out / "parts").mkdir(exist_ok=True)
    for stale in [*out.glob(".*.tmp"), *(out / "parts").glob(".*.tmp")]:  # left by a killed run: never complete
        stale.unlink()
    design_path = out / "design.parquet"
    if not design_path.exists():
        atomic_parquet(pd.DataFrame({"set": np.arange(design.count, dtype=np.int64)}).join(design.table()),
                        design_path)


def _read_manifest(out: Path) -> dict | None:
    path = out / "manifest.json"
    if not path.exists():
        return None
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as error:
        raise SweepDirectoryError(f"{path} is unreadable: {error}") from None


def _differences(old, new, prefix: str = "") -> list[str]:
    """Dotted keys whose values differ between two JSON trees."""
    if isinstance(old, dict) and isinstance(new, dict):
        keys = list(dict.fromkeys([*old, *new]))
        return [d for key in keys for d in _differences(old.get(key), new.get(key), f"{prefix}{key}.")]
    return [] if old == new else [prefix.rstrip(".")]


def _json_normal(tree):
    """Tuples as lists, NumPy scalars as Python numbers: what comes back from json.loads."""
    return json.loads(json.dumps(tree, default=lambda value: value.item() if hasattr(value, "item") else str(value)))


def _fingerprint_design(names, values: np.ndarray) -> str:
    digest = hashlib.sha256(json.dumps(list(names)).encode())
    digest.update(np.ascontiguousarray(values, dtype="<f8").tobytes())
    return digest.hexdigest()


def _fingerprint_tree(tree) -> str:
    digest = hashlib.sha256()
    for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]:
        array = np.asarray(leaf)
        digest.update(f"{jax.tree_util.keystr(path)}:{array.dtype.str}:{array.shape}".encode())
        digest.update(np.ascontiguousarray(array).tobytes())
    return digest.hexdigest()


def write_aggregate_files(out: Path, aggregate: pd.DataFrame) -> None:
    atomic_parquet(aggregate, out / "aggregate.parquet")
    atomic_csv(aggregate, out / "aggregate.csv")
