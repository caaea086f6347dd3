"""η × β grid of the reward: heatmaps of return and success, and whether the return ranks controllers like safety.

    python sweeps/eta_beta_grid.py [--out DIR] [--quick] [--resume]

Runs ``sweeps/eta_beta_grid.toml``: η (eq 16) × β (eq 17) × 12 controller variants (safety margin × tracking gain
k) on the same random roads. η and β weight reward terms only, so they cannot change a trajectory: success and
collision rates depend on the controller alone, and every (η, β) cell is a different *reward* ranking the same 12
controllers. For each cell the script measures how well the return's ranking agrees with the safety metrics:
Kendall's τ_b and Spearman's ρ between mean return and success rate, and between mean return and the negated
collision rate (+1: the return orders the controllers exactly as safety does).

Writes to DIR (default ``sweeps-out/eta_beta_grid``, ``-quick`` with ``--quick``): the sweep (manifest, parts,
``aggregate.csv``), ``rank_agreement.csv`` (one row per (η, β)), ``eta_beta_heatmaps.png`` (mean return and
success rate of the default controller, τ with success, τ with collision) and ``rank_agreement.png`` (return
against success rate of the 12 controllers for three reward settings). ``--quick``: 16 roads instead of 256.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.stats import kendalltau, spearmanr

from jaxavoid.cli.sweep import run_example
from jaxavoid.experiments.storage import atomic_csv
from jaxavoid.viz import sweep_plots
from jaxavoid.viz.canvas import new_figure

SPEC = Path(__file__).with_suffix(".toml")
REWARD = ("reward.eta", "reward.beta")
CONTROLLER = ("planner.safety_margin", "tracking.k")
DEFAULT_CONTROLLER = (1.0, 4.0)  # Params() defaults of CONTROLLER
SHOWN_REWARDS = ((-2.0, -0.2), (-0.5, -1.0), (-8.0, 0.0))  # the default (η, β) and two extremes


def rank_correlations(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """(Kendall τ_b, Spearman ρ) of two samples; NaN when either is constant (no ranking to compare)."""
    if np.unique(x).size < 2 or np.unique(y).size < 2:
        return float("nan"), float("nan")
    return float(kendalltau(x, y).statistic), float(spearmanr(x, y).statistic)


def agreement_table(aggregate: pd.DataFrame) -> pd.DataFrame:
    """Per (η, β): rank agreement of mean return with success rate and with −collision rate over the controllers,
    and whether the controller with the best return is the one with the best success rate."""
    rows = []
    for (eta, beta), cell in aggregate.groupby(list(REWARD)):
        returns = cell["episode_return_mean"].to_numpy()
        success, safety = cell["success_rate"].to_numpy(), -cell["collision_rate"].to_numpy()
        tau_success, rho_success = rank_correlations(returns, success)
        tau_collision, rho_collision = rank_correlations(returns, safety)
        best_return = cell.iloc[int(np.argmax(returns))]
        rows.append({"reward.eta": eta, "reward.beta": beta, "controllers": len(cell),
                     "kendall_return_success": tau_success, "spearman_return_success": rho_success,
                     "kendall_return_no_collision": tau_collision, "spearman_return_no_collision": rho_collision,
                     "best_return_margin": best_return[CONTROLLER[0]], "best_return_k": best_return[CONTROLLER[1]],
                     "best_return_success": best_return["success_rate"],
                     "best_success": float(success.max())})
    return pd.DataFrame(rows)


def main(argv=None) -> int:
    quick = {("scenarios", "count"): 16}
    results, out = run_example(SPEC, quick, "16 roads instead of 256", description=__doc__.splitlines()[0], argv=argv)
    aggregate = results.aggregate

    # η and β cannot move the car: the safety metrics must be identical across every (η, β) of a controller.
    spread = aggregate.groupby(list(CONTROLLER))[["success_rate", "collision_rate", "path_length_mean"]].nunique()
    print(f"safety metrics independent of (eta, beta) for every controller: {bool((spread == 1).all().all())}")

    agreement = agreement_table(aggregate)
    atomic_csv(agreement, out / "rank_agreement.csv")
    print("\nrank agreement of the mean return with safety, over the 12 controllers, per (eta, beta):")
    print(agreement[[*REWARD, "kendall_return_success", "kendall_return_no_collision", "spearman_return_success",
                     "best_return_margin", "best_return_k", "best_return_success", "best_success"]]
          .to_string(index=False, float_format=lambda v: f"{v:.3f}"))
    tau = agreement["kendall_return_success"]
    print(f"\nKendall tau(return, success) ranges over [{tau.min():.3f}, {tau.max():.3f}] "
          f"(default eta=-2, beta=-0.2: "
          f"{agreement.set_index(list(REWARD)).loc[(-2.0, -0.2), 'kendall_return_success']:.3f})")

    default = aggregate[(aggregate[CONTROLLER[0]] == DEFAULT_CONTROLLER[0])
                        & (aggregate[CONTROLLER[1]] == DEFAULT_CONTROLLER[1])]
    figure, axes = sweep_plots.panels(4, 2, scale=(1.0, 1.2))
    sweep_plots.heatmap(axes[0], default, *REWARD, "episode_return_mean",
                        title="mean return, default controller (margin 1 m, k 4)", fmt="{:.0f}")
    sweep_plots.heatmap(axes[1], default, *REWARD, "success_rate", title="success rate, default controller "
                        "(independent of eta, beta)", fmt="{:.3f}")
    sweep_plots.heatmap(axes[2], agreement, *REWARD, "kendall_return_success", fmt="{:.2f}", cmap="RdBu",
                        vmin=-1, vmax=1, title="Kendall tau: return vs success rate (12 controllers)")
    sweep_plots.heatmap(axes[3], agreement, *REWARD, "kendall_return_no_collision", fmt="{:.2f}", cmap="RdBu",
                        vmin=-1, vmax=1, title="Kendall tau: return vs -collision rate (12 controllers)")
    sweep_plots.save(figure, out / "eta_beta_heatmaps.png")

    figure = new_figure(7.0, 4.5)
    axis = figure.subplots()
    for eta, beta in SHOWN_REWARDS:
        cell = aggregate[(aggregate["reward.eta"] == eta) & (aggregate["reward.beta"] == beta)]
        tau_value = agreement.set_index(list(REWARD)).loc[(eta, beta), "kendall_return_success"]
        axis.scatter(cell["success_rate"], cell["episode_return_mean"], label=f"eta={eta:g}, beta={beta:g} "
                     f"(tau={tau_value:.2f})")
    axis.set_xlabel("success rate")
    axis.set_ylabel("mean return")
    axis.set_title("12 controllers (safety margin x k): does a higher return mean a safer controller?", fontsize=10)
    axis.legend(fontsize=8)
    sweep_plots.save(figure, out / "rank_agreement.png")
    print(f"wrote {out / 'aggregate.csv'}, {out / 'rank_agreement.csv'}, {out / 'eta_beta_heatmaps.png'}, "
          f"{out / 'rank_agreement.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
