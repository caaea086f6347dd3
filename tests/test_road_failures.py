"""sweeps/road_failures.py: its obstacle kinds and its margin-closed parked cars, on hand-made straight roads."""

import jax
import numpy as np
import pytest

import jaxavoid
from tests.sweep_scripts import load_sweep

PATH = [[0.0, 0.0], [150.0, 0.0]]
LEFT, RIGHT = [[0.0, 5.25], [150.0, 5.25]], [[0.0, -1.75], [150.0, -1.75]]  # random_road's carriageway


@pytest.fixture(scope="module")
def failures():
    return load_sweep("road_failures")


def batch(position, velocity, radius):
    scenario = jaxavoid.from_arrays(PATH, position, velocity, radius, left_edge=LEFT, right_edge=RIGHT)
    return jax.tree_util.tree_map(lambda leaf: leaf[None], scenario)


def test_kinds_follow_the_generator_rows(failures):
    roads = batch([[40.0, 0.0], [50.0, -3.0], [60.0, 3.5], [70.0, 0.0]],
                  [[0.0, 0.0], [0.0, 1.5], [-8.0, 0.0], [4.0, 0.0]], [1.0, 0.4, 1.0, 1.0])
    kinds = failures.obstacle_kinds(roads)
    assert kinds[0, :4].tolist() == ["parked", "crossing", "oncoming", "same"]


def test_margin_closed_is_between_the_vehicles_corridor_and_the_rules(failures):
    # A parked disc of radius r at lateral offset o leaves 5.25 − o − r to the left edge and o + 1.75 − r to the
    # right one. The corridor is 2·r_v + edge_margin = 2.25 m; the rule needs 2.25 + safety_margin 1.0 +
    # passage_slack 0.5 = 3.75 m. Larger rooms: 4.25, 3.75, 2.75, 2.74 m (r = 1), then 1.0 m (r = 2.5 at the
    # carriageway's middle: the disc does not fit, the road is truly closed).
    offsets, radii = [0.0, 0.5, 1.5, 1.99, 1.75], [1.0, 1.0, 1.0, 1.0, 2.5]
    roads = batch([[40.0 + 20.0 * k, o] for k, o in enumerate(offsets)], np.zeros((5, 2)), radii)
    closed = failures.margin_closed(roads, jaxavoid.Params())
    assert closed[0, :5].tolist() == [False, False, True, True, False]
    moving = batch([[40.0, 1.5]], [[2.0, 0.0]], 1.0)  # the same room, but not at rest: not counted
    assert not failures.margin_closed(moving, jaxavoid.Params()).any()
