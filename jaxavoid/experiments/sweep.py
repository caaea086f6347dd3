"""Parameter sweeps: a design of P parameter sets × one scenario set × one method, chunked, sharded and resumable.

The P parameter sets are evaluated in chunks of C (``chunk_size``, static): chunk k holds sets
[k·C, min((k + 1)·C, P)), and the last chunk is padded with copies of its last set, so every call of
:func:`jaxavoid.evaluate` sees a :class:`Params` with leaves of shape (C,) and nothing recompiles after the first
chunk. Each call evaluates the C × S product on the *same* S scenarios (common random numbers: differences between
parameter sets are not blurred by different roads), the scenario axis sharded over the devices by ``evaluate``.

Storage, in ``out_dir``:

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
values; evaluation uses the default JAX float dtype). Then either

- per-set aggregates over the S scenarios (``keep_scenarios=False``, the default), computed on the host with
  :func:`jaxavoid.stats.mean_interval` over the finite values (NaN: "did not happen", inf: no obstacle):
  ``scenarios`` (S); for the outcomes success, collision, timeout ``{m}_rate``, ``{m}_std``, ``{m}_ci_low``,
  ``{m}_ci_high``; for every other metric ``{m}_n`` (finite values), ``{m}_mean``, ``{m}_std`` (ddof 1),
  ``{m}_ci_low``, ``{m}_ci_high`` (mean ± 1.96·std/√n); or
- per-scenario rows (``keep_scenarios=True``): ``scenario`` (int32, index in the scenario set) and one column per
  :class:`~jaxavoid.sim.loop.Metrics` field; :func:`aggregate_table` then computes the same aggregates from them.

The sweep's outputs for sensitivity analysis are columns of that table, named by :data:`OUTPUTS`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from jaxavoid.core.validation import ValidationError
from jaxavoid.experiments import samplers
from jaxavoid.experiments.samplers import Design
from jaxavoid.experiments.stats import mean_interval
from jaxavoid.experiments.storage import atomic_parquet, atomic_write
from jaxavoid.model.params import Params, SimConfig, param_batch_size, validate_params
from jaxavoid.model.scenarios import Scenario, validate_scenario
from jaxavoid.sim.loop import Metrics, evaluate

FORMAT = "jaxavoid-sweep/1"
METRIC_NAMES = tuple(field.name for field in dataclasses.fields(Metrics))
OUTCOMES = ("success", "collision", "timeout")
PART_PATTERN = "chunk-{:05d}.parquet"

# Output names accepted for analysis → the aggregate column they denote.
OUTPUTS = {"success_rate": "success_rate", "collision_rate": "collision_rate", "timeout_rate": "timeout_rate",
           "mean_return": "episode_return_mean",
           **{name: f"{name}_mean" for name in METRIC_NAMES if name not in OUTCOMES}}
DEFAULT_OUTPUTS = ("success_rate", "collision_rate", "mean_return", "path_length", "min_clearance", "time_to_goal")


class SweepDirectoryError(ValidationError):
    """The output directory holds something else (another sweep, other files) or unreadable parts."""


@dataclasses.dataclass(frozen=True, eq=False)
class SweepResults:
    """A sweep's stored results.

    Attributes:
        out_dir: the sweep's directory.
        manifest: the parsed ``manifest.json``.
        design: the :class:`~jaxavoid.samplers.Design` that was run (rows in set order).
        aggregate: one row per finished parameter set (see the module docstring), sorted by ``set``.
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


# ------------------------------------------------------------------------------------------------- the runner


def run_sweep(spec, out_dir, *, resume: bool = False, progress: bool = True, devices=None,
              on_chunk: Callable[[int, pd.DataFrame], None] | None = None) -> SweepResults:
    """Run a :class:`~jaxavoid.sweep_spec.SweepSpec` (or the path of a TOML spec, or a spec dict) into ``out_dir``.

    Builds the design, the scenarios and the configuration from the spec, then :func:`run_design`.
    """
    from jaxavoid.experiments.sweep_spec import SweepSpec, load_spec

    if not isinstance(spec, SweepSpec):
        spec = load_spec(spec)
    return run_design(spec.build_design(), spec.build_scenarios(), out_dir, config=spec.build_config(),
                      base=spec.base_params(), chunk_size=spec.chunk_size, keep_scenarios=spec.keep_scenarios,
                      scenario_spec=spec.scenarios, outputs=spec.outputs, resume=resume, progress=progress,
                      devices=devices, on_chunk=on_chunk)


def run_design(design: Design, scenarios: Scenario, out_dir, *, config: SimConfig | None = None,
               base: Params | None = None, chunk_size: int = 64, keep_scenarios: bool = False,
               scenario_spec: dict | None = None, outputs=DEFAULT_OUTPUTS, resume: bool = False,
               progress: bool = True, devices=None,
               on_chunk: Callable[[int, pd.DataFrame], None] | None = None) -> SweepResults:
    """Evaluate every parameter set of ``design`` on ``scenarios`` and store the results in ``out_dir``.

    Args:
        design: P parameter sets over D dotted names: a :class:`~jaxavoid.samplers.Design`, or a table (DataFrame
            or dict name → values, see :func:`jaxavoid.samplers.from_table`); the other fields keep ``base``'s
            values (default ``Params()``).
        scenarios: a batched Scenario (leading axis S), the same for every parameter set.
        config: the static configuration (``config.method`` picks the planner).
        chunk_size: C, parameter sets per ``evaluate`` call; memory grows as C·S.
        keep_scenarios: store per-scenario rows (P·S rows) instead of per-set aggregates.
        scenario_spec: how the scenarios were made (for the manifest; their values are fingerprinted anyway).
        outputs: output names for later analysis (kept in the manifest, informational).
        resume: continue a sweep found in ``out_dir`` with the same manifest; without it an existing sweep is
            refused. The device count is not part of the manifest: a sweep may be resumed on other devices, whose
            results agree to float32 rounding (sharding changes no value beyond that; tested for 1 and 2 devices).
        progress: a tqdm progress bar (on stderr) with the chunk count, ETA and vehicle-steps per second.
        devices: passed to :func:`jaxavoid.evaluate` (default: all of ``jax.devices()``).
        on_chunk: called as ``on_chunk(k, part)`` after chunk k's part is safely stored.

    Returns the :class:`SweepResults` of the whole sweep.
    """
    config = SimConfig() if config is None else config
    base = Params() if base is None else base
    if isinstance(design, (pd.DataFrame, dict)):
        design = samplers.from_table(design, base=base)
    if not isinstance(design, Design):
        raise ValidationError(f"design must be a jaxavoid.samplers.Design or a table of parameter sets, got "
                              f"{type(design).__name__}")
    if isinstance(chunk_size, bool) or not isinstance(chunk_size, (int, np.integer)) or chunk_size < 1:
        raise ValidationError(f"chunk_size must be an integer >= 1, got {chunk_size!r}")
    if config.record:
        raise ValidationError("config.record must be False for a sweep (trajectories are not stored)")
    unknown = [name for name in outputs if name not in OUTPUTS]
    if unknown:
        raise ValidationError(f"unknown output {unknown[0]!r}; known outputs: {', '.join(OUTPUTS)}")
    if param_batch_size(base) is not None:
        raise ValidationError("base must be one parameter set (scalar leaves), not a stacked Params")
    # Everything evaluate would refuse is refused here, before anything is written: every parameter set (field
    # ranges, θ_min < θ_mid) and the scenarios against the configuration (shapes, obstacle capacity).
    validate_params(_chunk_params(design.values, design.names, base))
    scenario_count = validate_scenario(scenarios, config, batched=True)
    chunk_size = int(chunk_size)
    chunks = -(-design.count // chunk_size)
    out = Path(out_dir)
    manifest = _manifest(design, scenarios, config, base, chunk_size, chunks, keep_scenarios, scenario_spec,
                         outputs, devices)
    _prepare_directory(out, manifest, design, resume)

    done = set(_finished_chunks(out, design.count, chunk_size, chunks))
    todo = [k for k in range(chunks) if k not in done]
    steps_per_set = scenario_count * config.horizon
    start = time.perf_counter()
    bar = _progress_bar(chunks, len(done), progress, design.count, scenario_count, config.horizon)
    rate = _Rate(steps_per_set)
    try:
        pending = None  # dispatch chunk k + 1 before storing chunk k, so the host work overlaps the device's
        for k in todo:
            low, high = k * chunk_size, min((k + 1) * chunk_size, design.count)
            rows = np.arange(low, low + chunk_size).clip(max=high - 1)  # padding repeats the chunk's last set
            params = _chunk_params(design.values[rows], design.names, base)
            metrics = evaluate(scenarios, params, config, devices=devices).metrics
            if pending is not None:
                rate.stored(_store(out, design, *pending, keep_scenarios, on_chunk), bar)
            pending = (k, low, high, metrics)
        if pending is not None:
            rate.stored(_store(out, design, *pending, keep_scenarios, on_chunk), bar)
    finally:
        bar.close()
    wall = time.perf_counter() - start
    results = load_results(out)
    if results.complete:  # also when a run was killed after its last part, before these files
        _write_aggregate_files(out, results.aggregate)
    return dataclasses.replace(results, computed_chunks=len(todo), wall_seconds=wall)


def _chunk_params(values: np.ndarray, names, base: Params) -> Params:
    """Params whose leaves have shape (rows,): the design's columns, and ``base``'s value for every other field."""
    rows = values.shape[0]
    flat = {name: np.full(rows, value) for name, value in base.flat().items()}
    for column, name in enumerate(names):
        flat[name] = values[:, column]
    return Params.from_flat({name: jnp.asarray(value) for name, value in flat.items()})


def _store(out: Path, design: Design, k: int, low: int, high: int, metrics: Metrics, keep_scenarios: bool,
           on_chunk) -> int:
    """Write chunk k's part (rows low…high−1 of the design) atomically; returns the number of sets stored."""
    host = {name: np.asarray(getattr(metrics, name))[: high - low] for name in METRIC_NAMES}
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


# ------------------------------------------------------------------------------------------------ aggregates


def aggregate_metrics(metrics: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Per-set aggregates of metrics of shape (P, S): the columns of the module docstring, each of shape (P,)."""
    first = np.asarray(metrics["success"])
    sets, scenario_count = first.shape
    columns: dict[str, np.ndarray] = {"scenarios": np.full(sets, scenario_count, dtype=np.int64)}
    for name in METRIC_NAMES:
        values = np.asarray(metrics[name], dtype=float)
        stats = np.empty((sets, 5))
        for row in range(sets):
            n, mean, low, high = mean_interval(values[row])
            finite = values[row][np.isfinite(values[row])]
            stats[row] = (n, mean, float(finite.std(ddof=1)) if n > 1 else math.nan, low, high)
        if name in OUTCOMES:
            columns |= {f"{name}_rate": stats[:, 1], f"{name}_std": stats[:, 2], f"{name}_ci_low": stats[:, 3],
                        f"{name}_ci_high": stats[:, 4]}
        else:
            columns |= {f"{name}_n": stats[:, 0].astype(np.int64), f"{name}_mean": stats[:, 1],
                        f"{name}_std": stats[:, 2], f"{name}_ci_low": stats[:, 3], f"{name}_ci_high": stats[:, 4]}
    return columns


def aggregate_table(out_dir) -> pd.DataFrame:
    """The per-set aggregate table of the sweep in ``out_dir``, built from its parts (finished sets only)."""
    return load_results(out_dir).aggregate


def output_column(name: str) -> str:
    """The aggregate column of an output name (``"mean_return"`` → ``"episode_return_mean"``)."""
    if name not in OUTPUTS:
        raise ValidationError(f"unknown output {name!r}; known outputs: {', '.join(OUTPUTS)}")
    return OUTPUTS[name]


# ----------------------------------------------------------------------------------------------------- loading


def load_results(out_dir) -> SweepResults:
    """Read a sweep's manifest, design and finished parts (complete or not) from ``out_dir``."""
    out = Path(out_dir)
    manifest = _read_manifest(out)
    if manifest is None:
        raise SweepDirectoryError(f"{out} holds no sweep (no manifest.json)")
    sweep = manifest["sweep"]
    design = _read_design(out, sweep)
    chunk_size, chunks = sweep["chunk_size"], sweep["chunks"]
    finished = _finished_chunks(out, design.count, chunk_size, chunks)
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


def _finished_chunks(out: Path, set_count: int, chunk_size: int, chunks: int) -> list[int]:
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


# ---------------------------------------------------------------------------------------- manifest and files


def _manifest(design, scenarios, config, base, chunk_size, chunks, keep_scenarios, scenario_spec, outputs,
              devices) -> dict:
    from jaxavoid import __version__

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


def _prepare_directory(out: Path, manifest: dict, design: Design, resume: bool) -> None:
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


def _write_aggregate_files(out: Path, aggregate: pd.DataFrame) -> None:
    atomic_parquet(aggregate, out / "aggregate.parquet")
    atomic_write(out / "aggregate.csv", aggregate.to_csv(index=False).encode())


# ---------------------------------------------------------------------------------------------------- progress


def _progress_bar(chunks: int, done: int, enabled: bool, sets: int, scenarios: int, horizon: int):
    from tqdm import tqdm

    return tqdm(total=chunks, initial=done, unit="chunk", disable=not enabled, dynamic_ncols=True,
                desc=f"sweep {sets} sets x {scenarios} scenarios x {horizon} steps", file=sys.stderr)


class _Rate:
    """Vehicle-steps per second for the progress bar, timed from the first stored chunk on (so that the first
    chunk's JIT compilation does not drag the figure down); the first chunk alone is shown with compilation."""

    def __init__(self, steps_per_set: int):
        self.steps_per_set = steps_per_set
        self.start = time.perf_counter()
        self.first: tuple[float, int] | None = None
        self.sets = 0

    def stored(self, sets: int, bar) -> None:
        self.sets += sets
        now = time.perf_counter()
        if self.first is None:
            self.first = (now, self.sets)
            seconds, counted = now - self.start, self.sets
        else:
            seconds, counted = now - self.first[0], self.sets - self.first[1]
        if seconds > 0:
            bar.set_postfix_str(f"{counted * self.steps_per_set / seconds:.3g} vehicle-steps/s", refresh=False)
        bar.update(1)


# --------------------------------------------------------------------------------------------- the command


def add_sweep_command(commands) -> None:
    """Register ``jaxavoid sweep SPEC.toml [--out DIR] [--resume] [--quiet]`` on the CLI's subparsers."""
    parser = commands.add_parser(
        "sweep", help="run a parameter sweep from a TOML spec; aggregate table, sensitivity indices, figures",
        description="Run the parameter sweep described by SPEC.toml (see jaxavoid.sweep_spec), chunk by chunk, "
                    "into DIR; print a summary (and the Sobol or Morris indices for those samplers); write "
                    "DIR/aggregate.parquet, DIR/aggregate.csv and the figures.")
    parser.add_argument("spec", metavar="SPEC.toml", help="the sweep specification")
    parser.add_argument("--out", metavar="DIR", default=None,
                        help="folder for the manifest, parts, tables and figures (default: SPEC's name + '-out')")
    parser.add_argument("--resume", action="store_true",
                        help="continue the sweep already in DIR (same manifest), skipping its finished chunks")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.set_defaults(handler=sweep_command, command_parser=parser)


def sweep_command(args, parser) -> int:
    """``jaxavoid sweep``: errors in the spec or the directory are one line on stderr and exit status 2."""
    from jaxavoid.experiments.sensitivity import analyse_sweep
    from jaxavoid.experiments.sweep_spec import load_spec
    from jaxavoid.viz import sweep_plots

    try:
        spec = load_spec(args.spec)
        out = Path(args.out if args.out is not None else f"{Path(args.spec).stem}-out")
        design = spec.build_design()
        config = spec.build_config()
        roads = spec.scenarios.get("count", "paper-road")
        print(f"{parser.prog}: {args.spec}: method {spec.method}, {design.count} parameter sets ({design.sampler}, "
              f"{len(design.names)} parameter{'s' if len(design.names) != 1 else ''}) x {roads} scenarios x "
              f"{config.horizon} steps, chunks of {spec.chunk_size}; JAX on {len(jax.devices())} "
              f"{jax.devices()[0].platform} device(s)")
        results = run_sweep(spec, out, resume=args.resume, progress=not args.quiet)
    except ValidationError as error:
        print(f"{parser.prog}: error: {error}", file=sys.stderr)
        return 2
    manifest = results.manifest["sweep"]
    computed = results.computed_chunks
    steps = min(computed * manifest["chunk_size"], manifest["total_sets"]) * manifest["scenarios"]["count"]
    steps *= manifest["config"]["horizon"]
    rate = (f", {steps / results.wall_seconds:.3g} vehicle-steps/s (compilation included)"
            if computed and results.wall_seconds > 0 else "")
    print(f"{computed} of {manifest['chunks']} chunks computed in {results.wall_seconds:.1f} s "
          f"({manifest['chunks'] - computed} found finished){rate}")
    aggregate = results.aggregate
    print("\n".join(summary_lines(aggregate, spec.outputs, design.names)))
    written = [out / "aggregate.parquet", out / "aggregate.csv"]
    if design.sampler in ("sobol", "morris"):
        indices = analyse_sweep(results, spec.outputs)
        print()
        print("\n".join(indices_lines(indices)))
        table = out / f"{design.sampler}_indices.csv"
        atomic_write(table, indices.to_csv(index=False).encode())
        figure = (sweep_plots.sobol_bars if design.sampler == "sobol" else sweep_plots.morris_bars)(indices)
        written += [table, sweep_plots.save(figure, out / f"{design.sampler}_indices.png")]
    elif design.sampler == "grid" and len(design.names) == 2:
        columns = [output_column(name) for name in spec.outputs]
        figure = sweep_plots.grid_heatmaps(aggregate, design.names[0], design.names[1], columns,
                                           titles=list(spec.outputs))
        written.append(sweep_plots.save(figure, out / "heatmaps.png"))
    print()
    print("wrote " + ", ".join(str(path) for path in written))
    return 0


def summary_lines(aggregate: pd.DataFrame, outputs, names) -> list[str]:
    """The spread of each output over the parameter sets, and the set with the highest success rate."""
    lines = [f"outputs over {len(aggregate)} parameter sets:",
             f"  {'output':<26}{'min':>11}{'median':>11}{'max':>11}"]
    for name in outputs:
        values = aggregate[output_column(name)].to_numpy(dtype=float)
        finite = values[np.isfinite(values)]
        cells = ("n/a",) * 3 if finite.size == 0 else tuple(
            f"{v:.4g}" for v in (finite.min(), np.median(finite), finite.max()))
        undefined = f"  ({values.size - finite.size} sets undefined)" if finite.size < values.size else ""
        lines.append(f"  {name:<26}{cells[0]:>11}{cells[1]:>11}{cells[2]:>11}{undefined}")
    if len(aggregate):
        best = aggregate.sort_values(["success_rate", "collision_rate"], ascending=[False, True]).iloc[0]
        settings = ", ".join(f"{name}={best[name]:.4g}" for name in names)
        lines.append(f"highest success rate: set {int(best['set'])} ({settings}): success {best['success_rate']:.1%} "
                     f"[{best['success_ci_low']:.1%}, {best['success_ci_high']:.1%}], collision "
                     f"{best['collision_rate']:.1%}, mean return {best['episode_return_mean']:.4g}")
    return lines


def indices_lines(indices: pd.DataFrame) -> list[str]:
    """A text table of Sobol (S1, ST) or Morris (μ*, σ) indices with their confidence half-widths."""
    sobol = "S1" in indices.columns
    header = f"  {'output':<18}{'parameter':<26}" + (f"{'S1':>16}{'ST':>16}" if sobol else
                                                      f"{'mu*':>20}{'sigma':>12}")
    lines = [("Sobol indices (estimate ± 95% half-width)" if sobol else "Morris screening (mu* ± 95% half-width)"),
             header]
    for _, row in indices.iterrows():
        if row["note"]:
            lines.append(f"  {row['output']:<18}{row['parameter']:<26}  {row['note']}")
            continue
        if sobol:
            cells = f"{row['S1']:>8.3f} ± {row['S1_conf']:<5.3f}{row['ST']:>8.3f} ± {row['ST_conf']:<5.3f}"
        else:
            cells = f"{row['mu_star']:>11.4g} ± {row['mu_star_conf']:<7.3g}{row['sigma']:>11.4g}"
        lines.append(f"  {row['output']:<18}{row['parameter']:<26}{cells}")
    return lines


def run_example(spec_path, quick: dict[tuple[str, str], object], quick_help: str, *, description: str,
                argv=None) -> tuple[SweepResults, Path]:
    """The command line shared by the example studies in ``sweeps/``: ``[--out DIR] [--quick] [--resume]``.

    Loads the TOML spec at ``spec_path``; with ``--quick`` sets each ``(table, key)`` of ``quick`` to its value
    (smaller sizes); runs the sweep into DIR (default ``sweeps-out/<spec name>[-quick]``), prints its size and wall
    time, and returns the results and the folder. A malformed spec or folder exits with status 2 and a one-line message.
    """
    import argparse
    import tomllib

    spec_path = Path(spec_path)
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--out", metavar="DIR", default=None,
                        help=f"output folder (default: sweeps-out/{spec_path.stem})")
    parser.add_argument("--quick", action="store_true", help=quick_help)
    parser.add_argument("--resume", action="store_true", help="finish an interrupted run in DIR")
    args = parser.parse_args(argv)
    spec = tomllib.loads(spec_path.read_text())
    if args.quick:
        for (table, key), value in quick.items():
            spec[table][key] = value
    out = Path(args.out or f"sweeps-out/{spec_path.stem}{'-quick' if args.quick else ''}")
    try:
        results = run_sweep(spec, out, resume=args.resume)
    except ValidationError as error:
        parser.exit(2, f"{parser.prog}: error: {error}\n")
    scenarios = results.manifest["sweep"]["scenarios"]["count"]
    print(f"{len(results.aggregate)} parameter sets x {scenarios} roads in {results.wall_seconds:.1f} s")
    return results, out
