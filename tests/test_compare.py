"""The comparison (``jaxavoid compare``): its tests' construction, statistics, files, and the avoiding definition.

Every registered planner is compared (:data:`jaxavoid.planners.METHODS`), the direct baseline included; it drives
at the sub-target and never avoids, so the tests of avoiding behaviour run on the other planners."""

import math

import jax
import numpy as np
import pandas as pd
import pytest

import jaxavoid
from jaxavoid.cli import main
from jaxavoid.experiments import compare
from jaxavoid.experiments.compare_report import report
from jaxavoid.model.metrics import METRIC_NAMES
from jaxavoid.planners import METHODS
from jaxavoid.viz.comparison_figures import write_comparison_figures

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
AVOIDING = tuple(method for method in METHODS if method != "direct")
FILES = ("summary.csv", "per_scenario.parquet", "differences.csv", "response.csv", "path_tests.csv", "response.png",
         "paths.png")
REQUIRED_METRICS = {"success_rate", "collision_rate", "timeout_rate", "time_to_goal", "path_length", "min_clearance",
                    "min_ttc", "steering_reversals", "reaction_time", "decision_latency_ms", "mean_return",
                    "off_road_rate", "min_edge_clearance", "success_rate_eq13"}
# Six random roads: the same batch shape as the six response scenarios, so one compilation serves both.
SMALL = {"scenarios": 6, "seed": 3, "horizon": 60, "latency_calls": 3, "latency_batch": 6, "latency_repeats": 2,
         "progress": False}


@pytest.fixture(scope="module")
def small_comparison():
    return compare.compare(**SMALL)


def test_summary_has_every_method_and_metric_with_intervals_around_the_mean(small_comparison):
    summary = small_comparison.summary
    assert list(summary.columns) == ["method", "metric", "mean", "ci_low", "ci_high", "n"]
    assert set(summary["method"]) == set(METHODS) == {"paper", "apf", "dwa", "direct"}
    for method in METHODS:
        assert REQUIRED_METRICS <= set(summary.loc[summary["method"] == method, "metric"])
    defined = summary.dropna(subset=["ci_low", "ci_high"])
    assert len(defined) > 0
    assert (defined["ci_low"] <= defined["mean"] + 1e-12).all()
    assert (defined["mean"] <= defined["ci_high"] + 1e-12).all()
    rates = summary[summary["metric"].str.endswith("_rate")]
    assert (rates["n"] == SMALL["scenarios"]).all()
    for method in METHODS:  # the four outcome rates of one method add up to one
        mine = rates[rates["method"] == method]
        assert mine["mean"].sum() == pytest.approx(1.0)


def test_summary_matches_an_independent_evaluation_of_the_same_roads(small_comparison):
    roads = jaxavoid.random_road(jax.random.key(SMALL["seed"]), SMALL["scenarios"])
    config = jaxavoid.SimConfig(horizon=SMALL["horizon"], method="dwa")
    metrics = jaxavoid.evaluate(roads, jaxavoid.Params(), config).metrics
    summary = small_comparison.summary.set_index(["method", "metric"])
    success = np.asarray(metrics.success)
    assert summary.loc[("dwa", "success_rate"), "mean"] == pytest.approx(success.mean())
    returns = np.asarray(metrics.episode_return, dtype=float)
    half = 1.96 * returns.std(ddof=1) / math.sqrt(returns.size)
    assert summary.loc[("dwa", "mean_return"), "mean"] == pytest.approx(returns.mean(), rel=1e-6)
    assert summary.loc[("dwa", "mean_return"), "ci_high"] == pytest.approx(returns.mean() + half, rel=1e-6)
    lengths = np.asarray(metrics.path_length, dtype=float)[success]  # path length: successful episodes only
    assert summary.loc[("dwa", "path_length"), "n"] == success.sum()
    if success.any():
        assert summary.loc[("dwa", "path_length"), "mean"] == pytest.approx(lengths.mean(), rel=1e-6)


def test_success_by_eq13_alone_is_a_second_evaluation_without_the_finish_line(small_comparison):
    roads = jaxavoid.random_road(jax.random.key(SMALL["seed"]), SMALL["scenarios"])
    params = jaxavoid.Params().replace(**{"reward.finish_half_width": 0.0})
    config = jaxavoid.SimConfig(horizon=SMALL["horizon"], method="direct")
    success = np.asarray(jaxavoid.evaluate(roads, params, config).metrics.success)
    summary = small_comparison.summary.set_index(["method", "metric"])
    assert summary.loc[("direct", "success_rate_eq13"), "mean"] == pytest.approx(success.mean())
    assert summary.loc[("direct", "success_rate_eq13"), "mean"] <= summary.loc[("direct", "success_rate"), "mean"]
    # no road edges on these roads: nothing leaves a road, and no edge clearance is defined
    assert (summary.xs("off_road_rate", level="metric")["mean"] == 0.0).all()
    assert (summary.xs("min_edge_clearance", level="metric")["n"] == 0).all()


def test_per_scenario_rows_are_method_times_scenario_with_seed_index(small_comparison):
    table = small_comparison.per_scenario
    assert len(table) == len(METHODS) * SMALL["scenarios"]
    assert {"method", "scenario", "seed", "success", "min_clearance", "reaction_time"} <= set(table.columns)
    for method in METHODS:
        assert sorted(table.loc[table["method"] == method, "scenario"]) == list(range(SMALL["scenarios"]))
    assert (table["seed"] == SMALL["seed"]).all()
    assert not table.duplicated(["method", "scenario"]).any()


def test_response_pedestrians_are_timed_to_meet_the_vehicle():
    scenarios, labels = compare.response_scenarios(capacity=8)
    assert len(labels) == 6 and scenarios.count == 6
    for row, (kind, distance) in enumerate(labels):
        x, y = np.asarray(scenarios.obstacles.position[row, 0])
        assert x == pytest.approx(distance)
        if kind == "pedestrian":
            # at 1.5 m/s it reaches the lane centre after |y0| / 1.5 s, when a 10 m/s vehicle covers the distance
            assert y == pytest.approx(-1.5 * distance / 10.0)
            assert np.asarray(scenarios.obstacles.velocity[row, 0]) == pytest.approx([0.0, 1.5])
        else:
            assert y == pytest.approx(0.0)


def test_response_threats_and_reactions(small_comparison):
    response = small_comparison.response
    assert len(response) == len(METHODS) * 6
    pedestrians = response[response["kind"] == "pedestrian"]
    assert (pedestrians["first_threat_time"] == 0.0).all()  # on a collision course from the first step
    reacted = response.dropna(subset=["reaction_time"])
    assert (reacted["reaction_time"] >= 0.0).all()
    # a reaction time is a whole number of steps
    steps = reacted["reaction_time"] / 0.05
    assert np.allclose(steps, np.round(steps), atol=1e-4)
    assert (response["decision_latency_ms"] > 0.0).all() and (response["decision_latency_amortised_ms"] > 0.0).all()


def test_paired_difference_verdicts_by_hand():
    paper = {name: np.zeros(4) for name in METRIC_NAMES}
    other = {name: np.zeros(4) for name in METRIC_NAMES}
    paper["success"], other["success"] = np.ones(4, bool), np.zeros(4, bool)
    paper["collision"], other["collision"] = np.zeros(4, bool), np.array([1, 1, 0, 1], bool)
    paper["min_clearance"] = np.array([1.0, 2.0, 3.0, 4.0])
    other["min_clearance"] = np.array([2.0, 3.0, 4.0, 5.5])  # the reference keeps 1.125 m more, consistently
    paper["steering_reversals"] = np.array([1.0, 2.0, 1.0, 2.0])
    other["steering_reversals"] = np.array([2.0, 1.0, 2.0, 1.0])  # mean difference 0, spread: no verdict
    rows = {row["metric"]: row for row in compare.paired_differences({"paper": paper, "apf": other}, "apf")}
    assert rows["success_rate"]["difference"] == pytest.approx(1.0)
    assert rows["success_rate"]["ci_low"] == rows["success_rate"]["ci_high"] == pytest.approx(1.0)  # no spread
    assert rows["success_rate"]["verdict"] == "paper better"
    assert rows["collision_rate"]["difference"] == pytest.approx(-0.75)
    assert rows["collision_rate"]["verdict"] == "paper better"
    clearance = rows["min_clearance"]
    assert clearance["difference"] == pytest.approx(-1.125)
    half = 1.96 * np.std([-1.0, -1.0, -1.0, -1.5], ddof=1) / 2.0
    assert clearance["ci_high"] == pytest.approx(-1.125 + half)
    assert clearance["verdict"] == "apf better"
    assert rows["steering_reversals"]["verdict"] == "no significant difference"
    assert rows["time_to_goal"]["n"] == 0  # only the paper succeeds: no paired episode


@pytest.mark.parametrize("method", METHODS)
def test_no_avoiding_command_on_an_empty_road(method):
    road = jaxavoid.from_arrays([[0.0, 0.0], [60.0, 0.0], [120.0, 8.0]], np.zeros((0, 2)), np.zeros((0, 2)),
                                np.zeros(0), capacity=4)
    config = jaxavoid.SimConfig(horizon=150, obstacle_capacity=4, method=method, record=True)
    episode = jaxavoid.rollout(road, config=config)
    assert not np.asarray(episode.trajectory.avoiding).any()
    assert int(episode.metrics.maneuvers_without_threat) == 0
    assert math.isnan(float(episode.metrics.reaction_time))


@pytest.mark.parametrize("method", AVOIDING)
def test_a_parked_car_ahead_makes_every_method_avoid(method):
    road = jaxavoid.paper_road((15.0,), kind="static")
    episode = jaxavoid.evaluate(road, config=jaxavoid.SimConfig(horizon=120, method=method, record=True))
    assert np.asarray(episode.trajectory.avoiding).any()
    assert float(episode.metrics.first_threat_time[0]) == 0.0
    assert math.isfinite(float(episode.metrics.reaction_time[0]))


def test_the_direct_baseline_never_avoids_the_parked_car():
    road = jaxavoid.paper_road((15.0,), kind="static")
    episode = jaxavoid.evaluate(road, config=jaxavoid.SimConfig(horizon=120, method="direct", record=True))
    assert not np.asarray(episode.trajectory.avoiding).any()
    assert float(episode.metrics.first_threat_time[0]) == 0.0  # the threat is there, the reaction is not
    assert math.isnan(float(episode.metrics.reaction_time[0]))
    assert bool(episode.metrics.collision[0])


def test_write_comparison_writes_every_file(small_comparison, tmp_path):
    tables = compare.write_comparison(small_comparison, tmp_path / "out")
    figures = write_comparison_figures(small_comparison, tmp_path / "out")
    assert list(tables) == list(FILES[:5]) and list(figures) == list(FILES[5:])
    written = tables | figures
    for name in FILES:
        assert written[name].exists(), name
    summary = pd.read_csv(written["summary.csv"])
    assert list(summary.columns) == ["method", "metric", "mean", "ci_low", "ci_high", "n"]
    per_scenario = pd.read_parquet(written["per_scenario.parquet"])
    pd.testing.assert_frame_equal(per_scenario, small_comparison.per_scenario, check_dtype=False)
    for name in ("response.png", "paths.png"):
        data = written[name].read_bytes()
        assert data[:8] == PNG_SIGNATURE and len(data) > 20_000
    assert not list((tmp_path / "out").glob(".*.tmp"))  # atomic writes leave no temporary behind


def test_report_has_a_column_and_differences_for_every_method(small_comparison):
    text = report(small_comparison)
    header = next(line for line in text.splitlines() if line.startswith("metric"))
    assert header.split()[1:] == list(METHODS)
    assert set(small_comparison.differences["reference"]) == set(METHODS) - {"paper"}
    assert set(small_comparison.path_tests["method"]) == set(METHODS)


def test_compare_command_prints_the_tables_and_writes_the_files(tmp_path, capsys):
    status = main(["compare", "--out", str(tmp_path), "--scenarios", "6", "--seed", "3", "--horizon", "60",
                   "--latency-calls", "3", "--latency-batch", "6", "--no-progress"])
    assert status == 0
    out = capsys.readouterr().out
    for text in ("Random roads: 6 scenarios", "Paired differences", "Response tests", "Path tests", "success_rate",
                 "decision_latency_ms"):
        assert text in out, text
    for name in FILES:
        assert (tmp_path / name).exists(), name
        assert f"wrote {tmp_path / name}" in out, name
    summary = pd.read_csv(tmp_path / "summary.csv")
    assert set(summary["method"]) == set(METHODS)
    assert set(pd.read_csv(tmp_path / "response.csv")["method"]) == set(METHODS)


@pytest.mark.parametrize("argv, option", [(["--scenarios", "0"], "--scenarios"), (["--seed", "x"], "--seed"),
                                          (["--latency-calls", "0"], "--latency-calls")])
def test_compare_refuses_bad_options(argv, option, capsys, tmp_path):
    with pytest.raises(SystemExit) as exit_info:
        main(["compare", "--out", str(tmp_path / "never"), *argv])
    assert exit_info.value.code == 2
    assert option in capsys.readouterr().err
    assert not (tmp_path / "never").exists()


def test_compare_refuses_unknown_methods():
    with pytest.raises(jaxavoid.ValidationError, match="methods"):
        compare.compare(4, methods=("paper", "vfh"))
