"""The free-sector thresholds θmin × θmid and the safety margin: success and collision rates per cell.

    python sweeps/threshold_study.py [--out DIR] [--quick] [--resume]

Runs ``sweeps/threshold_study.toml``: θmin (narrower free sectors give no candidate) × θmid (wider ones give both
boundaries, narrower the midline, eq 18–19) × the safety margin (eq 18's enlargement), on the same random roads.

Writes to DIR (default ``sweeps-out/threshold_study``, ``-quick`` with ``--quick``): the sweep (manifest, parts,
``aggregate.csv``), ``threshold_summary.csv`` (per safety margin: the mean over the θ grid and the best cell) and
``thresholds.png`` (success and collision rate over θmin × θmid, one column per safety margin).
``--quick``: 16 roads instead of 512.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pandas as pd

from jaxavoid.cli.sweep import run_example
from jaxavoid.experiments.storage import atomic_csv
from jaxavoid.viz import sweep_plots

SPEC = Path(__file__).with_suffix(".toml")
THETA = ("planner.theta_min", "planner.theta_mid")
MARGIN = "planner.safety_margin"


def summary_table(aggregate: pd.DataFrame) -> pd.DataFrame:
    rows = []
    for margin, cell in aggregate.groupby(MARGIN):
        best = cell.sort_values(["success_rate", "collision_rate"], ascending=[False, True]).iloc[0]
        rows.append({MARGIN: margin, "mean_success": cell["success_rate"].mean(),
                     "mean_collision": cell["collision_rate"].mean(), "mean_timeout": cell["timeout_rate"].mean(),
                     "min_success": cell["success_rate"].min(), "best_theta_min": best[THETA[0]],
                     "best_theta_mid": best[THETA[1]], "best_success": best["success_rate"],
                     "best_success_ci_low": best["success_ci_low"], "best_success_ci_high": best["success_ci_high"],
                     "best_collision": best["collision_rate"],
                     "mean_min_clearance": cell["min_clearance_mean"].mean(),
                     "mean_steering_reversals": cell["steering_reversals_mean"].mean()})
    return pd.DataFrame(rows)


def main(argv=None) -> int:
    quick = {("scenarios", "count"): 16}
    results, out = run_example(SPEC, quick, "16 roads instead of 512", description=__doc__.splitlines()[0], argv=argv)
    aggregate = results.aggregate
    summary = summary_table(aggregate)
    atomic_csv(summary, out / "threshold_summary.csv")
    print(summary.to_string(index=False, float_format=lambda v: f"{v:.3f}"))
    for name in THETA:
        marginal = aggregate.groupby(name)[["success_rate", "collision_rate", "timeout_rate"]].mean()
        print(f"\naveraged over the other threshold and the margins, by {name}:")
        print(marginal.to_string(float_format=lambda v: f"{v:.3f}"))

    margins = sorted(aggregate[MARGIN].unique())
    figure, axes = sweep_plots.panels(2 * len(margins), len(margins), scale=(0.8, 1.2))
    for column, margin in enumerate(margins):
        cell = aggregate[aggregate[MARGIN] == margin]
        sweep_plots.heatmap(axes[column], cell, *THETA, "success_rate", fmt="{:.2f}", vmin=0, vmax=1,
                            title=f"success rate, safety margin {margin:g} m")
        sweep_plots.heatmap(axes[len(margins) + column], cell, *THETA, "collision_rate", fmt="{:.3f}",
                            cmap="magma_r", vmin=0, vmax=float(aggregate["collision_rate"].max()) or 1.0,
                            title=f"collision rate, safety margin {margin:g} m")
    sweep_plots.save(figure, out / "thresholds.png")
    print(f"\nwrote {out / 'aggregate.csv'}, {out / 'threshold_summary.csv'}, {out / 'thresholds.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
