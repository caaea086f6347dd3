"""Parameter sweeps: a design of P parameter sets × one scenario set × one method, chunked, sharded and resumable.

The P parameter sets are evaluated in chunks of C (``chunk_size``, static): chunk k holds sets
[k·C, min((k + 1)·C, P)), and the last chunk is padded with copies of its last set, so every call of
:func:`jaxavoid.evaluate` sees a :class:`Params` with leaves of shape (C,) and nothing recompiles after the first
chunk. Each call evaluates the C × S product on the *same* S scenarios (common random numbers: differences between
parameter sets are not blurred by different roads), the scenario axis sharded over the devices by ``evaluate``.

Many machines. ``shard=(I, N)`` runs only the chunks k with k mod N = I, so that N runs started by any scheduler
(a Slurm array, a Kubernetes job) fill one shared folder; ``ray=True`` runs one Ray task per chunk
(:mod:`jaxavoid.experiments.ray_runner`, the ``ray`` extra), retried when its worker dies. Either way the files
hold the state: a run killed anywhere, its scheduler included, is finished by ``resume=True``.

What a sweep stores in its directory (manifest, design, one checksummed part per chunk, locks, the aggregate
table), and how it is resumed, is :mod:`jaxavoid.experiments.sweep_storage`; the aggregate columns and the output
names for sensitivity analysis (:data:`OUTPUTS`) are :mod:`jaxavoid.experiments.aggregates`. Their public names
are importable from here too.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from collections.abc import Callable
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pandas as pd

from jaxavoid.core.devices import device_list
from jaxavoid.core.validation import ValidationError
from jaxavoid.experiments import samplers
from jaxavoid.experiments.aggregates import DEFAULT_OUTPUTS, OUTPUTS, aggregate_metrics, output_column
from jaxavoid.experiments.samplers import Design
from jaxavoid.experiments.sweep_spec import SweepSpec, load_spec
from jaxavoid.experiments.sweep_storage import (
    FORMAT,
    PART_PATTERN,
    SweepDirectoryError,
    SweepResults,
    check_shard,
    load_results,
    lock_shard,
    make_manifest,
    prepare_directory,
    remove_temporary_files,
    scan_parts,
    shard_chunks,
    store_part,
    write_aggregate_files,
)
from jaxavoid.model.params import Params, SimConfig, param_batch_size, validate_params
from jaxavoid.model.scenarios import Scenario, validate_scenario
from jaxavoid.sim.loop import evaluate

__all__ = ["DEFAULT_OUTPUTS", "FORMAT", "OUTPUTS", "PART_PATTERN", "SweepDirectoryError", "SweepResults",
           "aggregate_metrics", "load_results", "output_column", "run_design", "run_sweep"]


# ------------------------------------------------------------------------------------------------- the runner


def run_sweep(spec, out_dir, *, resume: bool = False, progress: bool = True, devices=None,
              on_chunk: Callable[[int, pd.DataFrame], None] | None = None, shard: tuple[int, int] = (0, 1),
              ray: bool = False, ray_address: str | None = None, ray_retries: int = 3) -> SweepResults:
    """Run a :class:`~jaxavoid.sweep_spec.SweepSpec` (or the path of a TOML spec, or a spec dict) into ``out_dir``.

    Builds the design, the scenarios and the configuration from the spec, then :func:`run_design`.
    """
    if not isinstance(spec, SweepSpec):
        spec = load_spec(spec)
    return run_design(spec.build_design(), spec.build_scenarios(), out_dir, config=spec.build_config(),
                      base=spec.base_params(), chunk_size=spec.chunk_size, keep_scenarios=spec.keep_scenarios,
                      scenario_spec=spec.scenarios, outputs=spec.outputs, resume=resume, progress=progress,
                      devices=devices, on_chunk=on_chunk, shard=shard, ray=ray, ray_address=ray_address,
                      ray_retries=ray_retries)


def run_design(design: Design, scenarios: Scenario, out_dir, *, config: SimConfig | None = None,
               base: Params | None = None, chunk_size: int = 64, keep_scenarios: bool = False,
               scenario_spec: dict | None = None, outputs=DEFAULT_OUTPUTS, resume: bool = False,
               progress: bool = True, devices=None,
               on_chunk: Callable[[int, pd.DataFrame], None] | None = None, shard: tuple[int, int] = (0, 1),
               ray: bool = False, ray_address: str | None = None, ray_retries: int = 3) -> SweepResults:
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
            refused (for a shard: one whose own chunks are started). The device count is not part of the
            manifest: a sweep may be resumed on other devices, whose results agree to float32 rounding (sharding
            changes no value beyond that; tested for 1 and 2 devices).
        progress: a tqdm progress bar (on stderr) with the chunk count, ETA and vehicle-steps per second.
        devices: passed to :func:`jaxavoid.evaluate` (default: all of ``jax.devices()``). A Ray task shards over
            as many of its own devices as this process would (fewer where it has fewer), so that its rows are
            this process's bit for bit on like machines.
        on_chunk: called as ``on_chunk(k, part)`` after chunk k's part is safely stored.
        shard: (I, N), 0 ≤ I < N: run only the chunks k with k mod N = I (default (0, 1): all). Not in the
            manifest, so the N shards share one folder; each holds a lock on its chunks while it runs.
        ray: run one Ray task per chunk (needs the ``ray`` extra); ``ray_address`` names an existing cluster
            (default: the one this process is connected to, or a local one), and a task whose worker dies is
            retried up to ``ray_retries`` times. The tasks write their parts; this process the rest.

    Returns the :class:`SweepResults` of the whole sweep (of every shard's parts found; ``complete`` once all
    shards are done).
    """
    config = SimConfig() if config is None else config
    base = Params() if base is None else base
    design = _checked_design(design, base)
    _check_options(chunk_size, config, outputs, base, ray, ray_retries)
    shard = check_shard(shard)
    # Everything evaluate would refuse is refused here, before anything is written: every parameter set (field
    # ranges, θ_min < θ_mid) and the scenarios against the configuration (shapes, obstacle capacity).
    validate_params(_chunk_params(design.values, design.names, base))
    scenario_count = validate_scenario(scenarios, config, batched=True)
    chunk_size = int(chunk_size)
    chunks = -(-design.count // chunk_size)
    out = Path(out_dir)
    job = ChunkJob(out, design, scenarios, config, base, chunk_size, bool(keep_scenarios))
    manifest = make_manifest(design, scenarios, config, base, chunk_size, chunks, keep_scenarios, scenario_spec,
                             outputs, devices)
    prepare_directory(out, manifest, design, resume, shared=shard[1] > 1)
    lock, recovered = lock_shard(out, shard, chunks)
    try:
        remove_temporary_files(out, shard, chunks)
        mine = shard_chunks(shard, chunks)
        done, damaged = scan_parts(out, design.count, chunk_size, mine)
        if shard[1] > 1 and done and not resume:
            raise SweepDirectoryError(f"{out} already holds parts of shard {shard[0]}/{shard[1]}; resume it "
                                      "(resume=True, --resume) or choose another directory")
        todo = [k for k in mine if k not in set(done)]
        start = time.perf_counter()
        bar = _progress_bar(len(mine), len(done), progress, design.count, scenario_count, config.horizon)
        rate = _Rate(scenario_count * config.horizon)
        try:
            if ray:
                _run_on_ray(job, todo, on_chunk, lambda sets: rate.stored(sets, bar), ray_address, ray_retries,
                            len(device_list(devices)))
            else:
                _run_here(job, todo, devices, on_chunk, lambda sets: rate.stored(sets, bar))
        finally:
            bar.close()
        wall = time.perf_counter() - start
    finally:
        lock.release()
    results = load_results(out)
    if results.complete:  # also when a run was killed after its last part, before these files
        write_aggregate_files(out, results.aggregate)
    return dataclasses.replace(results, computed_chunks=len(todo), wall_seconds=wall,
                               repaired_chunks=tuple(damaged.items()), recovered_locks=tuple(recovered))


@dataclasses.dataclass(frozen=True, eq=False)
class ChunkJob:
    """What evaluating and storing one chunk needs: the same object for every chunk, in this process or a Ray
    task (it pickles; the scenarios as NumPy arrays)."""

    out: Path
    design: Design
    scenarios: Scenario
    config: SimConfig
    base: Params
    chunk_size: int
    keep_scenarios: bool

    def bounds(self, k: int) -> tuple[int, int]:
        """Rows [low, high) of the design in chunk k."""
        return k * self.chunk_size, min((k + 1) * self.chunk_size, self.design.count)

    def evaluate(self, k: int, devices=None):
        """Chunk k's metrics (dispatched, not waited for): C parameter sets, the last chunk padded with copies
        of its last set, so every chunk has the same shapes and compiles once."""
        low, high = self.bounds(k)
        rows = np.arange(low, low + self.chunk_size).clip(max=high - 1)
        params = _chunk_params(self.design.values[rows], self.design.names, self.base)
        return evaluate(self.scenarios, params, self.config, devices=devices).metrics

    def store(self, k: int, metrics, on_chunk=None) -> int:
        """Write chunk k's part (and its checksum); returns the number of sets stored."""
        low, high = self.bounds(k)
        return store_part(self.out, self.design, k, low, high, metrics, self.keep_scenarios, on_chunk)


def _run_here(job: ChunkJob, todo, devices, on_chunk, stored) -> None:
    """The chunks in this process; chunk k + 1 is dispatched before chunk k is stored, so that the host work
    overlaps the device's."""
    pending = None
    for k in todo:
        metrics = job.evaluate(k, devices)
        if pending is not None:
            stored(job.store(*pending, on_chunk))
        pending = (k, metrics)
    if pending is not None:
        stored(job.store(*pending, on_chunk))


def _run_on_ray(job: ChunkJob, todo, on_chunk, stored, address, retries, device_count: int) -> None:
    """The chunks as Ray tasks, each on ``device_count`` of its worker's devices; ``on_chunk`` gets each part as
    read back from its file."""
    from jaxavoid.experiments import ray_runner  # ray only when asked for

    def done(k: int, sets: int) -> None:
        if on_chunk is not None:
            on_chunk(k, pd.read_parquet(job.out / "parts" / PART_PATTERN.format(k)))
        stored(sets)

    ray_runner.run_chunks(job, todo, address=address, retries=retries, stored=done, device_count=device_count)


def _checked_design(design, base: Params) -> Design:
    if isinstance(design, (pd.DataFrame, dict)):
        design = samplers.from_table(design, base=base)
    if not isinstance(design, Design):
        raise ValidationError(f"design must be a jaxavoid.samplers.Design or a table of parameter sets, got "
                              f"{type(design).__name__}")
    return design


def _check_options(chunk_size, config: SimConfig, outputs, base: Params, ray: bool, ray_retries) -> None:
    if isinstance(chunk_size, bool) or not isinstance(chunk_size, (int, np.integer)) or chunk_size < 1:
        raise ValidationError(f"chunk_size must be an integer >= 1, got {chunk_size!r}")
    if config.record:
        raise ValidationError("config.record must be False for a sweep (trajectories are not stored)")
    unknown = [name for name in outputs if name not in OUTPUTS]
    if unknown:
        raise ValidationError(f"unknown output {unknown[0]!r}; known outputs: {', '.join(OUTPUTS)}")
    if param_batch_size(base) is not None:
        raise ValidationError("base must be one parameter set (scalar leaves), not a stacked Params")
    if isinstance(ray_retries, bool) or not isinstance(ray_retries, (int, np.integer)) or ray_retries < 0:
        raise ValidationError(f"ray_retries must be an integer >= 0, got {ray_retries!r}")
    if ray:
        from jaxavoid.experiments.ray_runner import import_ray

        import_ray()  # a missing extra is refused before anything is written


def _chunk_params(values: np.ndarray, names, base: Params) -> Params:
    """Params whose leaves have shape (rows,): the design's columns, and ``base``'s value for every other field."""
    rows = values.shape[0]
    flat = {name: np.full(rows, value) for name, value in base.flat().items()}
    for column, name in enumerate(names):
        flat[name] = values[:, column]
    return Params.from_flat({name: jnp.asarray(value) for name, value in flat.items()})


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

