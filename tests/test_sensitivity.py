"""Sensitivity analysis through jaxavoid's own path (design → per-set outputs → analyse_sweep / morris_indices),
against functions whose indices are known in closed form."""

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy.stats import norm

from jaxavoid.core.validation import ValidationError
from jaxavoid.experiments import samplers, sensitivity
from jaxavoid.experiments.sweep_storage import SweepResults
from jaxavoid.viz import sweep_plots

# Stand-ins for the Ishigami inputs x1, x2, x3 ∈ [−π, π]: real parameter names whose allowed range is unbounded,
# so the design goes through the same validation as a sweep's.
ISHIGAMI_NAMES = ("reward.eta", "reward.beta", "reward.r_time")
A, B = 7.0, 0.1


def ishigami(x):
    return np.sin(x[:, 0]) + A * np.sin(x[:, 1]) ** 2 + B * x[:, 2] ** 4 * np.sin(x[:, 0])


def ishigami_indices():
    """Analytic S1 and ST of the Ishigami function (Sobol' & Levitan 1999) for x_i ~ U[−π, π]."""
    pi4, pi8 = math.pi**4, math.pi**8
    v1 = 0.5 * (1 + B * pi4 / 5) ** 2
    v2 = A**2 / 8
    v13 = B**2 * pi8 * (1 / 18 - 1 / 50)
    total = v1 + v2 + v13
    return np.array([v1, v2, 0.0]) / total, np.array([v1 + v13, v2, v13]) / total


def fake_sweep(design, column, values):
    """The SweepResults a finished sweep would return, its aggregate holding ``values`` in ``column``."""
    aggregate = pd.DataFrame({"set": np.arange(design.count), **design.table(), column: values})
    return SweepResults(Path("."), {"analysis": {"outputs": ["mean_return"]}}, design, aggregate, None, ())


def test_analytic_ishigami_indices_are_the_published_values():
    s1, st = ishigami_indices()
    np.testing.assert_allclose(s1, [0.3139, 0.4424, 0.0], atol=5e-4)
    np.testing.assert_allclose(st, [0.5576, 0.4424, 0.2437], atol=5e-4)


def test_sobol_indices_of_ishigami_through_the_sweep_path_match_within_their_intervals():
    design = samplers.sobol({name: (-math.pi, math.pi) for name in ISHIGAMI_NAMES}, 4096, seed=0)
    results = fake_sweep(design, "episode_return_mean", ishigami(design.values))
    indices = sensitivity.analyse_sweep(results)  # the manifest's output, "mean_return" → episode_return_mean
    assert list(indices.columns) == list(sensitivity.SOBOL_COLUMNS)
    assert indices["parameter"].tolist() == list(ISHIGAMI_NAMES)
    assert set(indices["output"]) == {"mean_return"}
    s1, st = ishigami_indices()
    # SALib's *_conf are 95 % half-widths. Six estimates are checked at once: widen each to the Bonferroni level
    # that keeps the family-wise false-failure chance at 1 % (z = 3.14 instead of 1.96).
    widen = norm.ppf(1 - 0.01 / (2 * 6)) / norm.ppf(0.975)
    for kind, expected in (("S1", s1), ("ST", st)):
        estimate, half_width = indices[kind].to_numpy(), indices[f"{kind}_conf"].to_numpy()
        assert np.all(half_width < 0.06), f"{kind} intervals too wide to test anything: {half_width}"
        assert np.all(np.abs(estimate - expected) <= widen * half_width), (kind, estimate, expected, half_width)


def test_morris_elementary_effects_of_a_known_function():
    bounds = {"reward.eta": (-2.0, 2.0), "reward.beta": (0.0, 5.0), "reward.r_time": (-1.0, 1.0)}
    design = samplers.morris(bounds, 20, levels=4, seed=1)
    x = design.values
    values = 3.0 * x[:, 0] - 2.0 * x[:, 1] + x[:, 2] ** 2  # linear in x1, x2 (EE = slope × range), not in x3
    indices = sensitivity.morris_indices(design, {"y": values}).set_index("parameter")
    assert indices.loc["reward.eta", "mu"] == pytest.approx(3.0 * 4.0)
    assert indices.loc["reward.eta", "mu_star"] == pytest.approx(12.0)
    assert indices.loc["reward.beta", "mu"] == pytest.approx(-2.0 * 5.0)
    assert indices.loc["reward.beta", "mu_star"] == pytest.approx(10.0)
    assert indices.loc["reward.eta", "sigma"] == pytest.approx(0.0, abs=1e-9)
    assert indices.loc["reward.beta", "sigma"] == pytest.approx(0.0, abs=1e-9)
    # x3 on the levels {−1, −1/3, 1/3, 1} moves by Δ = 2/3 of its range (4/3): from −1 to 1/3 the EE of x² is
    # (1/9 − 1)/(2/3) = −4/3, from −1/3 to 1 it is +4/3. So |EE| = 4/3 always, and its sign varies: σ > 0.
    assert indices.loc["reward.r_time", "mu_star"] == pytest.approx(4.0 / 3.0)
    assert indices.loc["reward.r_time", "sigma"] > 0.1
    assert np.all(indices["mu_star_conf"] >= 0)
    figure = sweep_plots.morris_bars(indices.reset_index())
    heights = [round(bar.get_height(), 9) for bar in figure.axes[0].patches]
    assert heights == [round(v, 9) for v in [*indices["mu_star"], *indices["sigma"]]]


def test_constant_and_undefined_outputs_get_nan_indices_and_a_note():
    design = samplers.sobol({"planner.k1": (1.0, 2.0), "planner.k2": (1.0, 2.0)}, 8, seed=0)
    varying = design.values[:, 0] + 0.1 * design.values[:, 1]
    undefined = varying.copy()
    undefined[3] = np.nan
    indices = sensitivity.sobol_indices(design, {"varying": varying, "constant": np.ones(design.count),
                                                 "undefined": undefined})
    by_output = {name: rows for name, rows in indices.groupby("output")}
    assert by_output["varying"]["note"].eq("").all() and by_output["varying"]["S1"].notna().all()
    assert by_output["constant"]["S1"].isna().all()
    assert by_output["constant"]["note"].str.contains("constant").all()
    assert by_output["undefined"]["ST"].isna().all()
    assert by_output["undefined"]["note"].str.contains("1 of 32").all()


def test_outputs_must_match_the_design_and_the_sampler():
    design = samplers.sobol({"planner.k1": (1.0, 2.0)}, 8, seed=0)
    with pytest.raises(ValidationError, match="outputs have 5 rows but the design has 24"):
        sensitivity.sobol_indices(design, {"y": np.zeros(5)})
    with pytest.raises(ValidationError, match="need a 'sobol' or 'morris' design, got 'grid'"):
        sensitivity.analyse(samplers.grid({"planner.k1": [1.0, 2.0]}), {"y": [0.0, 1.0]})
    with pytest.raises(ValidationError, match="morris indices need a 'morris' design"):
        sensitivity.morris_indices(design, {"y": np.zeros(design.count)})


def test_sobol_bar_chart_is_drawn_with_intervals(tmp_path):
    design = samplers.sobol({name: (-math.pi, math.pi) for name in ISHIGAMI_NAMES}, 64, seed=0)
    indices = sensitivity.sobol_indices(design, {"ishigami": ishigami(design.values),
                                                 "constant": np.zeros(design.count)}, num_resamples=100)
    figure = sweep_plots.sobol_bars(indices)
    axes = [axis for axis in figure.axes if axis.get_visible() and axis.get_title()]
    assert [axis.get_title() for axis in axes] == ["ishigami", "constant"]
    bars = [patch for patch in axes[0].patches]
    assert len(bars) == 2 * len(ISHIGAMI_NAMES)  # S1 and ST per parameter
    heights = sorted(round(bar.get_height(), 6) for bar in bars)
    expected = sorted(round(v, 6) for v in [*indices["S1"][:3], *indices["ST"][:3]])
    assert heights == expected
    assert len(axes[0].collections) == 2, "one error-bar collection each for S1 and ST"
    path = sweep_plots.save(figure, tmp_path / "sobol.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_grid_heatmap_puts_each_set_in_its_cell():
    aggregate = pd.DataFrame({"reward.eta": [-1.0, -1.0, -2.0, -2.0, -4.0, -4.0],
                              "reward.beta": [0.0, -0.5, 0.0, -0.5, 0.0, -0.5],
                              "value": [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]})
    figure = sweep_plots.grid_heatmaps(aggregate, "reward.eta", "reward.beta", ["value"])
    axis = figure.axes[0]
    cells = axis.images[0].get_array()
    # x = η ascending (−4, −2, −1) across, y = β ascending (−0.5, 0) up
    np.testing.assert_array_equal(cells, [[6.0, 4.0, 2.0], [5.0, 3.0, 1.0]])
    assert [t.get_text() for t in axis.get_xticklabels()] == ["-4", "-2", "-1"]
    assert sorted(t.get_text() for t in axis.texts) == ["1", "2", "3", "4", "5", "6"]
