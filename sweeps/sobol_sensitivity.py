"""Sobol sensitivity of the paper's method: S1 and ST of 10 parameters for six outputs, with 95 % intervals.

    python sweeps/sobol_sensitivity.py [--out DIR] [--quick] [--resume]
        [--suite NAME --level L [--roads R] [--samples N]]

Runs ``sweeps/sobol_sensitivity.toml``: k1, k2, k3 (eq 20), θmin, θmid (eq 18–19), the safety margin, η and β
(eq 16–17), the tracking gain k (eq 6) and α (eq 3), on Saltelli's design with N = 256 base samples
(N·(D + 2) = 3,072 parameter sets), each on the same 256 random roads over the full horizon. η and β only weight
reward terms, so their indices must be zero for every output but the return: that is a check, not a finding about
the planner.

Writes to DIR (default ``sweeps-out/sobol_sensitivity``, ``-quick`` with ``--quick``): the sweep (manifest, parts,
``aggregate.csv``), ``sobol_indices.csv``, ``sobol_indices.png`` (S1 and ST with their intervals, one panel per
output) and ``timing.json`` (the sweep's wall time and vehicle-steps per second). ``--quick``: N = 8 and 16 roads.

``--suite NAME --level L``: the same design on the first R (default 256) scenes of a named suite's level
(``jaxavoid.suite(NAME, L)``, road edges on) over the suite's horizon, N base samples (default 256; a power of 2),
into ``sweeps-out/sobol_sensitivity-NAME-L<L>`` unless ``--out`` says otherwise.
"""

from __future__ import annotations

import argparse
import json
import sys
import tomllib
from pathlib import Path

import jax

from jaxavoid.cli.sweep import indices_lines, run_example
from jaxavoid.experiments.sensitivity import analyse_sweep
from jaxavoid.experiments.storage import atomic_csv, atomic_write
from jaxavoid.suites.registry import SUITE_HORIZON
from jaxavoid.viz import sweep_plots

SPEC = Path(__file__).with_suffix(".toml")
REWARD_ONLY = ("reward.eta", "reward.beta")


def suite_tables(argv) -> tuple[dict, list[str]]:
    """The spec tables ``--suite NAME --level L [--roads R] [--samples N]`` replace, and the other arguments."""
    parser = argparse.ArgumentParser(add_help=False)
    parser.add_argument("--suite", default=None)
    parser.add_argument("--level", type=int, default=None)
    parser.add_argument("--roads", type=int, default=256)
    parser.add_argument("--samples", type=int, default=None)
    known, rest = parser.parse_known_args(sys.argv[1:] if argv is None else argv)
    if known.suite is None:
        return {}, rest
    if known.level is None:
        parser.exit(2, "sobol_sensitivity.py: error: --suite needs --level L (1-5)\n")
    spec = tomllib.loads(SPEC.read_text())
    tables = {"scenarios": {"generator": "suite", "name": known.suite, "level": known.level, "count": known.roads},
              "config": {**spec["config"], "horizon": SUITE_HORIZON}}
    if known.samples is not None:
        tables["sampler"] = {**spec["sampler"], "samples": known.samples}
    if "--out" not in rest:
        rest += ["--out", f"sweeps-out/sobol_sensitivity-{known.suite}-L{known.level}"]
    return tables, rest


def main(argv=None) -> int:
    quick = {("sampler", "samples"): 8, ("scenarios", "count"): 16}
    tables, argv = suite_tables(argv)
    results, out = run_example(SPEC, quick, "N = 8 base samples and 16 roads", description=__doc__.splitlines()[0],
                               argv=argv, tables=tables)
    sweep = results.manifest["sweep"]
    sets, scenarios, horizon = sweep["total_sets"], sweep["scenarios"]["count"], sweep["config"]["horizon"]
    computed_sets = min(results.computed_chunks * sweep["chunk_size"], sets)
    vehicle_steps = computed_sets * scenarios * horizon
    timing = {"parameter_sets": sets, "scenarios": scenarios, "horizon": horizon, "chunk_size": sweep["chunk_size"],
              "computed_chunks": results.computed_chunks, "wall_seconds": results.wall_seconds,
              "vehicle_steps": vehicle_steps,
              "vehicle_steps_per_second": vehicle_steps / results.wall_seconds if vehicle_steps else None,
              "devices": len(jax.devices()), "platform": jax.devices()[0].platform}
    atomic_write(out / "timing.json", json.dumps(timing, indent=2) + "\n")
    print(f"{sets} parameter sets x {scenarios} roads x {horizon} steps: {results.computed_chunks} chunks computed "
          f"in {results.wall_seconds:.1f} s" + (f" ({timing['vehicle_steps_per_second']:.3g} vehicle-steps/s, "
                                                f"compilation included)" if vehicle_steps else ""))

    indices = analyse_sweep(results)
    atomic_csv(indices, out / "sobol_indices.csv")
    print("\n".join(indices_lines(indices)))
    trajectory_outputs = indices[(indices["output"] != "mean_return") & indices["parameter"].isin(REWARD_ONLY)]
    largest = trajectory_outputs[["S1", "ST"]].abs().max().max()
    print(f"\neta and beta on the outputs other than the return: largest |S1|, |ST| = {largest:.2g} "
          "(they weight reward terms only; 0 is expected)")
    sweep_plots.save(sweep_plots.sobol_bars(indices, columns=3), out / "sobol_indices.png")
    print(f"wrote {out / 'aggregate.csv'}, {out / 'sobol_indices.csv'}, {out / 'sobol_indices.png'}, "
          f"{out / 'timing.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
