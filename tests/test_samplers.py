"""Designs: shapes, bounds, the structure each sampler promises, determinism, and the refusals of bad ranges."""

import itertools

import numpy as np
import pytest

from jaxavoid.core.validation import ValidationError
from jaxavoid.experiments import samplers
from jaxavoid.model.params import Params

BOUNDS = {"planner.k1": (2.0, 8.0), "planner.safety_margin": (0.25, 1.5), "reward.eta": (-4.0, -0.5)}


def assert_inside(design, bounds):
    for column, name in enumerate(design.names):
        low, high = bounds[name]
        assert np.all(design.values[:, column] >= low) and np.all(design.values[:, column] <= high), name


def test_grid_is_the_cartesian_product_last_name_fastest():
    values = {"reward.eta": [-1.0, -2.0, -4.0], "reward.beta": [0.0, -0.2]}
    design = samplers.grid(values)
    assert design.names == ("reward.eta", "reward.beta")
    expected = np.array(list(itertools.product(values["reward.eta"], values["reward.beta"])))
    np.testing.assert_array_equal(design.values, expected)
    assert design.values.shape == (6, 2) and design.bounds is None
    assert list(design.table().columns) == ["reward.eta", "reward.beta"]


@pytest.mark.parametrize("sampler", [samplers.uniform, samplers.latin_hypercube])
def test_random_designs_have_count_rows_inside_bounds_and_depend_on_the_seed(sampler):
    design = sampler(BOUNDS, 50, seed=3)
    assert design.values.shape == (50, 3)
    assert_inside(design, BOUNDS)
    np.testing.assert_array_equal(design.values, sampler(BOUNDS, 50, seed=3).values)
    assert not np.allclose(design.values, sampler(BOUNDS, 50, seed=4).values)


def test_latin_hypercube_puts_one_point_in_every_stratum_of_every_parameter():
    count = 40
    design = samplers.latin_hypercube(BOUNDS, count, seed=0)
    for column, name in enumerate(design.names):
        low, high = BOUNDS[name]
        strata = np.floor((design.values[:, column] - low) / (high - low) * count).astype(int)
        assert sorted(strata.tolist()) == list(range(count)), name


@pytest.mark.parametrize("second_order, rows_per_base", [(False, 3 + 2), (True, 2 * 3 + 2)])
def test_sobol_design_has_saltelli_shape_and_structure(second_order, rows_per_base):
    base = 16
    design = samplers.sobol(BOUNDS, base, seed=1, second_order=second_order)
    dimensions = len(BOUNDS)
    assert design.values.shape == (base * rows_per_base, dimensions)
    assert_inside(design, BOUNDS)
    # Saltelli blocks per base row: A, AB_1..AB_D, (BA_1..BA_D), B; AB_i is A with column i taken from B.
    blocks = design.values.reshape(base, rows_per_base, dimensions)
    a, b = blocks[:, 0], blocks[:, -1]
    for i in range(dimensions):
        ab = blocks[:, 1 + i]
        expected = a.copy()
        expected[:, i] = b[:, i]
        np.testing.assert_array_equal(ab, expected)
    assert design.problem()["bounds"] == [list(BOUNDS[name]) for name in design.names]


def test_sobol_base_sample_must_be_a_power_of_two():
    with pytest.raises(ValidationError, match="power of two, got 12"):
        samplers.sobol(BOUNDS, 12, seed=0)


def test_morris_trajectories_move_one_parameter_at_a_time_on_the_level_grid():
    trajectories, levels = 6, 4
    design = samplers.morris(BOUNDS, trajectories, levels=levels, seed=2)
    dimensions = len(BOUNDS)
    assert design.values.shape == (trajectories * (dimensions + 1), dimensions)
    assert_inside(design, BOUNDS)
    lows = np.array([BOUNDS[n][0] for n in design.names])
    highs = np.array([BOUNDS[n][1] for n in design.names])
    unit = (design.values - lows) / (highs - lows)
    np.testing.assert_allclose(unit * (levels - 1), np.round(unit * (levels - 1)), atol=1e-9)  # on the grid
    steps = np.diff(unit.reshape(trajectories, dimensions + 1, dimensions), axis=1)
    moved = np.abs(steps) > 1e-12
    assert np.all(moved.sum(axis=2) == 1), "each step of a trajectory moves exactly one parameter"
    assert np.all(moved.sum(axis=1) == 1), "each parameter moves exactly once per trajectory"
    np.testing.assert_allclose(np.abs(steps[moved]), levels / (2 * (levels - 1)))


def test_morris_levels_must_be_even():
    with pytest.raises(ValidationError, match="even integer"):
        samplers.morris(BOUNDS, 4, levels=3, seed=0)


@pytest.mark.parametrize("bounds, message", [
    ({"planner.k1": (3.0, 3.0)}, "lower must be < upper"),
    ({"planner.k1": (-1.0, 3.0)}, r"allowed range \[0, inf\)"),
    ({"planner.theta_mid": (0.0, 0.5)}, r"allowed range \(0, 6.28319\]"),
    ({"planner.no_such": (0.0, 1.0)}, "unknown parameter 'planner.no_such'; known parameters: vehicle.wheelbase"),
    ({"planner.k1": (1.0,)}, r"must be \[lower, upper\]"),
    ({"planner.theta_min": (0.02, 0.5), "planner.theta_mid": (0.4, 1.2)}, "reach 0.5 .* go down to 0.4"),
    ({"planner.theta_min": (0.02, 0.7)}, "fixed value of planner.theta_mid go down to 0.6"),
])
def test_bad_bounds_are_refused_naming_the_problem(bounds, message):
    with pytest.raises(ValidationError, match=message):
        samplers.latin_hypercube(bounds, 8, seed=0)


def test_theta_bounds_that_cannot_cross_never_give_crossing_rows():
    bounds = {"planner.theta_min": (0.02, 0.3), "planner.theta_mid": (0.35, 1.2)}
    design = samplers.sobol(bounds, 32, seed=0)
    assert np.all(design.values[:, 0] < design.values[:, 1])


def test_grid_rows_with_theta_min_at_or_above_theta_mid_are_listed():
    with pytest.raises(ValidationError, match=r"2 of 4 parameter sets violate it: row 2 \(planner.theta_min=0.6, "
                                              r"planner.theta_mid=0.6\), row 3"):
        samplers.grid({"planner.theta_min": [0.05, 0.6], "planner.theta_mid": [0.6, 0.3]},
                      base=Params())


@pytest.mark.parametrize("values, message", [([], "non-empty list"), ([1.0, 1.0], "duplicates"),
                                             ([float("nan")], "finite"), ([-2.0], r"allowed range")])
def test_bad_grid_values_are_refused(values, message):
    with pytest.raises(ValidationError, match=message):
        samplers.grid({"planner.k2": values})


def test_a_users_table_becomes_a_checked_design():
    design = samplers.from_table({"planner.k1": [3.0, 5.0], "tracking.k": [2.0, 6.0]})
    assert design.sampler == "table" and design.names == ("planner.k1", "tracking.k")
    np.testing.assert_array_equal(design.values, [[3.0, 2.0], [5.0, 6.0]])
    with pytest.raises(ValidationError, match=r"1 of 2 parameter sets violate it: row 1 \(planner.theta_min=0.7"):
        samplers.from_table({"planner.theta_min": [0.1, 0.7]})
    with pytest.raises(ValidationError, match="unknown parameter 'k1'"):
        samplers.from_table({"k1": [1.0]})
