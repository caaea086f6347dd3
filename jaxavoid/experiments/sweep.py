"""Parameter sweeps: a design of P parameter sets × one scenario set × one method, chunked, sharded and resumable.

The P parameter sets are evaluated in chunks of C (``chunk_size``, static): chunk k holds sets
[k·C, min((k + 1)·C, P)), and the last chunk is padded with copies of its last set, so every call of
:func:`jaxavoid.evaluate` sees a :class:`Params` with leaves of shape (C,) and nothing recompiles after the first
chunk. Each call evaluates the C × S product on the *same* S scenarios (common random numbers: differences between
parameter sets are not blurred by different roads), the scenario axis sharded over the devices by ``evaluate``.

What a sweep stores in its directory (manifest, design, one part per chunk, the aggregate table), and how it is
resumed, is :mod:`jaxavoid.experiments.sweep_storage`; the aggregate columns and the output names for sensitivity
analysis (:data:`OUTPUTS`) are :mod:`jaxavoid.experiments.aggregates`. Their public names are importable from here
too.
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
    finished_chunks,
    load_results,
    make_manifest,
    prepare_directory,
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
              on_chunk: Callable[[int, pd.DataFrame], None] | None = None) -> SweepResults:
    """Run a :class:`~jaxavoid.sweep_spec.SweepSpec` (or the path of a TOML spec, or a spec dict) into ``out_dir``.

    Builds the design, the scenarios and the configuration from the spec, then :func:`run_design`.
    """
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
    manifest = make_manifest(design, scenarios, config, base, chunk_size, chunks, keep_scenarios, scenario_spec,
                             outputs, devices)
    prepare_directory(out, manifest, design, resume)

    done = set(finished_chunks(out, design.count, chunk_size, chunks))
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
                rate.stored(store_part(out, design, *pending, keep_scenarios, on_chunk), bar)
            pending = (k, low, high, metrics)
        if pending is not None:
            rate.stored(store_part(out, design, *pending, keep_scenarios, on_chunk), bar)
    finally:
        bar.close()
    wall = time.perf_counter() - start
    results = load_results(out)
    if results.complete:  # also when a run was killed after its last part, before these files
        write_aggregate_files(out, results.aggregate)
    return dataclasses.replace(results, computed_chunks=len(todo), wall_seconds=wall)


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

