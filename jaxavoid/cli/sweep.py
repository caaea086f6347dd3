"""``jaxavoid sweep SPEC.toml``: a parameter sweep from a TOML spec, its summary, sensitivity indices and figures;
and :func:`run_example`, the command line of the example studies in ``sweeps/``."""

from __future__ import annotations

import argparse
import tomllib
from pathlib import Path

import jax
import numpy as np
import pandas as pd

from jaxavoid.cli.options import integer_option, refuse
from jaxavoid.core.validation import ValidationError
from jaxavoid.experiments.aggregates import output_column
from jaxavoid.experiments.sensitivity import analyse_sweep
from jaxavoid.experiments.storage import atomic_csv, cannot_write
from jaxavoid.experiments.sweep import run_sweep
from jaxavoid.experiments.sweep_spec import load_spec
from jaxavoid.experiments.sweep_storage import SweepResults


def shard_option(text: str) -> tuple[int, int]:
    """An argparse ``type`` for ``--shard I/N``: integers with 0 <= I < N."""
    index, slash, count = text.partition("/")
    try:
        shard = (int(index), int(count)) if slash else None
    except ValueError:
        shard = None
    if shard is None or not 0 <= shard[0] < shard[1]:
        raise argparse.ArgumentTypeError(f"must be I/N with integers 0 <= I < N, got {text!r}")
    return shard


def add_sweep_command(commands) -> None:
    """Register ``jaxavoid sweep SPEC.toml [--out DIR] [--resume] [--quiet] [--shard I/N] [--ray]
    [--ray-address ADDRESS] [--ray-retries R]`` on the CLI's subparsers."""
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
    parser.add_argument("--shard", metavar="I/N", type=shard_option, default=(0, 1),
                        help="run only the chunks k with k mod N = I (0 <= I < N), so that N processes or machines "
                             "share the sweep and DIR; the last one to finish writes the tables and figures")
    parser.add_argument("--ray", action="store_true",
                        help="one Ray task per chunk, retried when its worker dies (needs the ray extra; DIR must be "
                             "on a file system that every node sees)")
    parser.add_argument("--ray-address", metavar="ADDRESS", default=None,
                        help="the Ray cluster to join, e.g. ray://head:10001 or auto (implies --ray; default: a "
                             "local cluster)")
    parser.add_argument("--ray-retries", metavar="R", type=integer_option(0), default=3,
                        help="times a chunk's task is rerun after its worker dies, >= 0 (default: 3)")
    parser.set_defaults(handler=sweep_command, command_parser=parser)


def sweep_command(args, parser) -> int:
    """``jaxavoid sweep``: errors in the spec, the directory or its files are one line on stderr and exit status 2.
    """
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
        results = run_sweep(spec, out, resume=args.resume, progress=not args.quiet, shard=args.shard,
                            ray=args.ray or args.ray_address is not None, ray_address=args.ray_address,
                            ray_retries=args.ray_retries)
        for line in fault_lines(results):
            print(line)
        print(computed_line(results))
        if not results.complete:
            print(f"{len(results.missing_chunks)} of {results.manifest['sweep']['chunks']} chunks are still missing "
                  f"(other shards, or a run to --resume); the tables and figures come when all are done")
            return 0
        written = _write_reports(results, spec, design, out)
    except ValidationError as error:  # a StorageError too: a full disk, a denied write
        return refuse(parser, error)
    print()
    print("wrote " + ", ".join(str(path) for path in written))
    return 0


def _write_reports(results: SweepResults, spec, design, out: Path) -> list[Path]:
    """Print the summary (and the indices of Sobol and Morris designs); write the indices and figures."""
    from jaxavoid.viz.sweep_plots import write_sweep_figures  # matplotlib only when figures are drawn

    aggregate = results.aggregate
    print("\n".join(summary_lines(aggregate, spec.outputs, design.names)))
    written = [out / "aggregate.parquet", out / "aggregate.csv"]
    indices = None
    if design.sampler in ("sobol", "morris"):
        indices = analyse_sweep(results, spec.outputs)
        print()
        print("\n".join(indices_lines(indices)))
        written.append(atomic_csv(indices, out / f"{design.sampler}_indices.csv"))
    try:
        written += write_sweep_figures(design, aggregate, spec.outputs, out, indices)
    except OSError as error:
        raise cannot_write(out, error) from error
    return written


def fault_lines(results: SweepResults) -> list[str]:
    """What the run found and repaired: stale locks removed, damaged parts recomputed."""
    lines = [f"removed the stale lock {lock}" for lock in results.recovered_locks]
    lines += [f"chunk {k}: damaged part ({reason}), recomputed" for k, reason in results.repaired_chunks]
    return lines


def computed_line(results: SweepResults) -> str:
    """How many chunks this run computed, in how long, at how many vehicle-steps per second."""
    manifest = results.manifest["sweep"]
    computed = results.computed_chunks
    steps = min(computed * manifest["chunk_size"], manifest["total_sets"]) * manifest["scenarios"]["count"]
    steps *= manifest["config"]["horizon"]
    rate = (f", {steps / results.wall_seconds:.3g} vehicle-steps/s (compilation included)"
            if computed and results.wall_seconds > 0 else "")
    found = manifest["chunks"] - computed - len(results.missing_chunks)
    return (f"{computed} of {manifest['chunks']} chunks computed in {results.wall_seconds:.1f} s "
            f"({found} found finished){rate}")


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
                argv=None, tables: dict[str, dict] | None = None) -> tuple[SweepResults, Path]:
    """The command line shared by the example studies in ``sweeps/``: ``[--out DIR] [--quick] [--resume]``.

    Loads the TOML spec at ``spec_path``; with ``--quick`` sets each ``(table, key)`` of ``quick`` to its value
    (smaller sizes), after replacing each table of ``tables`` whole (``{"scenarios": {...}}``); runs the sweep
    into DIR (default ``sweeps-out/<spec name>[-quick]``), prints its size and wall time, and returns the
    results and the folder. A malformed spec or folder exits with status 2 and a one-line message.
    """
    spec_path = Path(spec_path)
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--out", metavar="DIR", default=None,
                        help=f"output folder (default: sweeps-out/{spec_path.stem})")
    parser.add_argument("--quick", action="store_true", help=quick_help)
    parser.add_argument("--resume", action="store_true", help="finish an interrupted run in DIR")
    args = parser.parse_args(argv)
    spec = tomllib.loads(spec_path.read_text()) | dict(tables or {})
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
