"""Collect the Sobol runs of ``sobol_sensitivity.py --suite NAME --level L`` into one table and the heatmap.

    python sweeps/suite_sensitivity.py DIR [DIR ...] [--out docs/suites]

Each DIR is a finished ``sobol_sensitivity.py --suite`` run (its manifest names the suite and level). Writes
``OUT/sobol_suites.csv`` (output, parameter, S1, S1_conf, ST, ST_conf, note, suite, level, sets, roads) and
``OUT/sobol_suites.png`` (ST ± its 95 % half-width, parameter × suite and level, for success and collisions), and
prints, for the mission's parameters (k1, k2, k3, θmin, θmid), every case where ST ≥ 0.1 with an interval above 0.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import pandas as pd

from jaxavoid.experiments.storage import atomic_csv
from jaxavoid.viz import suite_plots

MISSION = ("planner.k1", "planner.k2", "planner.k3", "planner.theta_min", "planner.theta_mid")
OUTCOMES = ("success_rate", "collision_rate")


def collect(folders) -> pd.DataFrame:
    """The runs' ``sobol_indices.csv`` with their suite, level, parameter sets and roads as columns."""
    tables = []
    for folder in map(Path, folders):
        sweep = json.loads((folder / "manifest.json").read_text())["sweep"]
        scenarios = sweep["scenarios"].get("spec") or {}
        if scenarios.get("generator") != "suite":
            raise SystemExit(f"suite_sensitivity.py: error: {folder} is not a --suite run")
        table = pd.read_csv(folder / "sobol_indices.csv", keep_default_na=False, na_values=["", "nan", "NaN"])
        tables.append(table.assign(suite=scenarios["name"], level=scenarios["level"], sets=sweep["total_sets"],
                                   roads=scenarios["count"]))
    return pd.concat(tables, ignore_index=True)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", help="folders of finished sobol_sensitivity.py --suite runs")
    parser.add_argument("--out", default="docs/suites", help="output folder (default: docs/suites)")
    args = parser.parse_args(argv)
    indices = collect(args.runs)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_csv(indices, out / "sobol_suites.csv")
    suite_plots.save(suite_plots.sensitivity_heatmap(indices, OUTCOMES), out / "sobol_suites.png")
    rows = indices[indices["output"].isin(OUTCOMES)]
    strong = rows[(rows["ST"] >= 0.1) & (rows["ST"] - rows["ST_conf"] > 0.0)]
    print(f"{len(indices.groupby(['suite', 'level']))} cases; ST >= 0.1 with its 95 % interval above 0, on success or "
          "collisions:")
    for row in strong.itertuples():
        marker = "  <- mission parameter" if row.parameter in MISSION else ""
        print(f"  {row.suite} L{row.level} {row.output:<15} {row.parameter:<22} ST = {row.ST:.3f} ± {row.ST_conf:.3f}"
              f"  (S1 = {row.S1:.3f} ± {row.S1_conf:.3f}){marker}")
    mission = strong[strong["parameter"].isin(MISSION)]
    print(f"mission parameters (k1, k2, k3, theta_min, theta_mid) meeting it: {len(mission)} of "
          f"{len(rows[rows['parameter'].isin(MISSION)])} (parameter, output, case) cells")
    print(f"wrote {out / 'sobol_suites.csv'}, {out / 'sobol_suites.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
