"""A sweep's directory: its manifest, design, parts and aggregate files, written atomically and read back.

In ``out_dir``:

- ``manifest.json``: what the sweep is (design and its fingerprint, scenarios and their fingerprint, method,
  configuration, fixed parameters, chunk size, package versions) under ``"sweep"``; informational ``"run"`` and
  ``"analysis"`` entries. Written atomically before the first chunk. A directory with a different ``"sweep"`` is
  refused, and so is any non-empty directory without a manifest.
- ``design.parquet``: the design (``set`` and one float64 column per parameter).
- ``parts/chunk-00000.parquet``…: one file per finished chunk, written to a temporary file in ``parts/`` then
  renamed with ``os.replace`` (atomic on POSIX), so a part exists only when complete; its SHA-256 is in
  ``checksums/chunk-00000.parquet.sha256``, written just before it (``cd parts && sha256sum -c
  ../checksums/*.sha256`` checks them; ``parts/`` holds parts alone, so it reads as one Parquet data set). With
  ``resume=True`` the finished parts are checked (the checksum, and their ``set`` column must be exactly their
  chunk's sets) and skipped: a sweep killed at any moment, even by SIGKILL, and resumed has exactly the rows of an
  uninterrupted one. A part that fails the check (truncated, corrupted, no longer readable) is recomputed and
  reported (:attr:`SweepResults.repaired_chunks`); a part without a checksum (written before checksums were kept)
  is checked by its ``set`` column alone.
- ``locks/shard-I-of-N.lock``: who is running which chunks now (host, pid, start time, shard). A run refuses to
  start while a live process holds a lock on any of its chunks; the lock of a process that is gone (same host)
  is removed. Shards with no chunk in common run at once; the whole sweep is shard 0/1 and overlaps every shard.
- ``aggregate.parquet`` and ``aggregate.csv``: the per-set table, written when the last chunk is done (by
  whichever run finds the parts complete).

Shards. ``shard=(I, N)`` runs the chunks k with k mod N = I. The manifest does not record the shard, so N runs
(a Slurm array, a Kubernetes job, Ray tasks) can share one folder on a shared file system; a shard may start
before or after the manifest exists, and the one that finds all parts present writes the aggregate files.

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
from jaxavoid.experiments.storage import (
    FolderLock,
    acquire_lock,
    atomic_csv,
    atomic_parquet,
    atomic_write,
    cannot_write,
    parquet_bytes,
    verify_checksum,
    write_with_checksum,
)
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
        missing_chunks: chunk indices without a valid part (empty when the sweep is complete).
        computed_chunks: chunks computed by the call that returned this (0 from :func:`load_results`).
        wall_seconds: wall time of that call (NaN from :func:`load_results`).
        repaired_chunks: (chunk, reason) of each part found truncated or corrupted and recomputed by that call;
            from :func:`load_results`, the parts that fail the check now (counted as missing).
        recovered_locks: the stale locks (of processes gone) that call removed.
    """

    out_dir: Path
    manifest: dict
    design: Design
    aggregate: pd.DataFrame
    scenario_rows: pd.DataFrame | None
    missing_chunks: tuple[int, ...]
    computed_chunks: int = 0
    wall_seconds: float = math.nan
    repaired_chunks: tuple[tuple[int, str], ...] = ()
    recovered_locks: tuple[str, ...] = ()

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
    name = PART_PATTERN.format(k)
    write_with_checksum(out / "parts" / name, parquet_bytes(part), out / "checksums" / f"{name}.sha256")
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
    finished, damaged = scan_parts(out, design.count, chunk_size, range(chunks))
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
    return SweepResults(out, manifest, design, aggregate, rows, missing, repaired_chunks=tuple(damaged.items()))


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


def scan_parts(out: Path, set_count: int, chunk_size: int, chunks) -> tuple[list[int], dict[int, str]]:
    """Which of ``chunks`` have a valid part, and why each of the others that has a file is not valid.

    A part is valid when it matches its checksum sidecar (when it has one), reads as Parquet and holds exactly its
    chunk's sets. Returns (valid chunk indices, {chunk: reason} for the damaged parts)."""
    finished, damaged = [], {}
    for k in chunks:
        path = out / "parts" / PART_PATTERN.format(k)
        if not path.exists():
            continue
        reason = verify_checksum(path, out / "checksums" / f"{PART_PATTERN.format(k)}.sha256")
        if reason == "no checksum":
            reason = None
        if reason is None:
            reason = _check_sets(path, np.arange(k * chunk_size, min((k + 1) * chunk_size, set_count)))
        if reason is None:
            finished.append(k)
        else:
            damaged[k] = reason
    return finished, damaged


def _check_sets(path: Path, expected: np.ndarray) -> str | None:
    try:
        sets = pq.read_table(path, columns=["set"]).column("set").to_numpy()
    except (OSError, pa.ArrowException, KeyError) as error:
        return f"unreadable ({str(error).splitlines()[0] if str(error) else type(error).__name__})"
    if not np.array_equal(np.unique(sets), expected):
        return f"holds sets {sets.min()}…{sets.max()}, expected {expected[0]}…{expected[-1]}"
    return None


def finished_chunks(out: Path, set_count: int, chunk_size: int, chunks: int) -> list[int]:
    """Indices of the valid parts among the sweep's ``chunks`` (see :func:`scan_parts`)."""
    return scan_parts(out, set_count, chunk_size, range(chunks))[0]


# ------------------------------------------------------------------------------------------------------- shards


def shard_chunks(shard: tuple[int, int], chunks: int) -> range:
    """The chunks of shard (I, N): k = I, I + N, I + 2N, … < chunks."""
    index, count = shard
    return range(index, chunks, count)


def check_shard(shard) -> tuple[int, int]:
    """``shard`` as (I, N) with integers 0 ≤ I < N; anything else is refused naming the rule."""
    ok = (isinstance(shard, (tuple, list)) and len(shard) == 2
          and all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in shard)
          and 0 <= shard[0] < shard[1])
    if not ok:
        raise ValidationError(f"shard must be a pair (I, N) of integers with 0 <= I < N, got {shard!r}")
    return int(shard[0]), int(shard[1])


def lock_shard(out: Path, shard: tuple[int, int], chunks: int) -> tuple[FolderLock, list[str]]:
    """Lock shard (I, N) of the sweep in ``out`` (see :func:`jaxavoid.experiments.storage.acquire_lock`); refused
    while a live run holds a shard with a chunk in common (the whole sweep is shard 0/1)."""
    index, count = shard
    label = "the whole sweep" if count == 1 else f"shard {index}/{count}"
    claim = {"shard": [index, count], "chunks": chunks, "label": label}

    def conflicts(mine: dict, theirs: dict) -> bool:
        other = theirs.get("shard")
        if not (isinstance(other, list) and len(other) == 2):
            return True
        return bool(set(shard_chunks(shard, chunks)) & set(shard_chunks(tuple(other), chunks)))

    return acquire_lock(out / "locks", f"shard-{index}-of-{count}", claim, conflicts, f"{label} of {out}")


def remove_temporary_files(out: Path, shard: tuple[int, int], chunks: int) -> None:
    """Temporary files left by a killed run, which can never become complete: those of the shard's parts and
    checksums (the caller holds the shard's lock, so no live run writes them), and for the whole sweep (shard 0/1,
    whose lock excludes every other run) all of them."""
    if shard[1] == 1:
        stale = [*out.glob(".*.tmp"), *(out / "parts").glob(".*.tmp"), *(out / "checksums").glob(".*.tmp")]
    else:
        names = [PART_PATTERN.format(k) for k in shard_chunks(shard, chunks)]
        stale = [path for name in names for folder in ("parts", "checksums")
                 for path in (out / folder).glob(f".{name}.*.tmp")]
    for path in stale:
        path.unlink(missing_ok=True)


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


def prepare_directory(out: Path, manifest: dict, design: Design, resume: bool, *, shared: bool = False) -> None:
    """Create ``out`` with the manifest and the design, or check that it holds this sweep.

    ``shared``: a shard's run; another shard may have made the directory already, so finding this sweep there
    is not an error (the shard's own parts are checked under its lock)."""
    if out.exists() and not out.is_dir():
        raise SweepDirectoryError(f"{out} exists and is not a directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise cannot_write(out, error) from error
    existing = _read_manifest(out)
    if existing is None:
        if any(not entry.name.endswith(".tmp") and entry.name != "locks" for entry in out.iterdir()):
            existing = _read_manifest(out)  # another shard may have written it since the first look
            if existing is None:
                raise SweepDirectoryError(f"{out} is not empty and holds no sweep (no manifest.json); choose an "
                                          "empty or new directory")
        else:
            atomic_write(out / "manifest.json", (json.dumps(manifest, indent=2) + "\n").encode())
    if existing is not None:
        differences = _differences(existing.get("sweep", {}), manifest["sweep"])
        if differences:
            raise SweepDirectoryError(f"{out} holds a different sweep (its manifest differs in: "
                                      f"{', '.join(differences[:6])}); choose another directory")
        if not (resume or shared):
            raise SweepDirectoryError(f"{out} already holds this sweep; resume it (resume=True, --resume) or choose "
                                      "another directory")
    for folder in (out / "parts", out / "checksums"):
        try:
            folder.mkdir(exist_ok=True)
        except OSError as error:
            raise cannot_write(folder, error) from error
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
