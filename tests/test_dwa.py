"""The dynamic-window reference planner (jaxavoid/dwa.py).

The safety property (never choose a colliding sample while a free one exists) is checked against predictions
recomputed here in NumPy with an independent Euler loop, in float64 so that samples right at the margin cannot flip
on float32 rounding.
"""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxavoid
from jaxavoid.planners.dwa import dwa_control, dwa_scores

CONFIG = jaxavoid.SimConfig(method="dwa")


def _obstacles(position, velocity=None, radius=1.0, capacity=None):
    position = np.asarray(position, float).reshape(-1, 2)
    count = len(position)
    capacity = count if capacity is None else capacity
    velocity = np.zeros((count, 2)) if velocity is None else np.asarray(velocity, float).reshape(-1, 2)
    radius = np.broadcast_to(np.asarray(radius, float), (count,))
    pad = capacity - count
    return jaxavoid.Obstacles(
        position=jnp.asarray(np.concatenate([position, np.zeros((pad, 2))])),
        velocity=jnp.asarray(np.concatenate([velocity, np.zeros((pad, 2))])),
        radius=jnp.asarray(np.concatenate([radius, np.ones(pad)])),
        valid=jnp.asarray(np.arange(capacity) < count),
    )


def _state(x=0.0, y=0.0, heading=0.0, speed=10.0, steer=0.0):
    return jaxavoid.VehicleState(*(jnp.asarray(v, float) for v in (x, y, heading, speed, steer)))


def _numpy_samples(params, config):
    count_accel, count_steer = config.dwa_samples
    accel = np.linspace(-1, 1, count_accel) if count_accel > 1 else np.zeros(1)
    steer = np.linspace(1, -1, count_steer) if count_steer > 1 else np.zeros(1)
    accel, steer = np.meshgrid(accel * float(params.vehicle.max_accel), steer * float(params.vehicle.max_steer_rate),
                               indexing="ij")
    return accel.ravel(), steer.ravel()


def _numpy_evaluate(state, obstacles, target, params, config):
    """Per sample: (accel, steer_rate, swept clearance, clearance at the predicted steps, score), an independent
    re-derivation of the documented model with a plain Euler loop."""
    veh, dwa = params.vehicle, params.dwa
    steps = config.dwa_prediction_steps
    h = float(dwa.prediction_time) / steps
    x0, y0, phi0, v0, d0 = (float(getattr(state, n)) for n in ("x", "y", "heading", "speed", "steer"))
    q = np.asarray(obstacles.position, float)
    u = np.asarray(obstacles.velocity, float)
    r = np.asarray(obstacles.radius, float)
    valid = np.asarray(obstacles.valid)
    sensed = valid & (np.hypot(q[:, 0] - x0, q[:, 1] - y0) - r <= float(params.planner.sensing_range))
    target = np.asarray(target, float)
    rho = math.hypot(target[0] - x0, target[1] - y0)
    phi_t = math.atan2(target[1] - y0, target[0] - x0)
    v_ref = np.clip(float(params.tracking.speed_gain) * rho * math.cos(phi_t - phi0), 0.0, float(veh.max_speed))
    rows = []
    for a, w in zip(*_numpy_samples(params, config), strict=True):
        x, y, phi, v = x0, y0, phi0, v0
        delta = min(max(d0 + config.dt * w, -float(veh.max_steer)), float(veh.max_steer))
        offsets = []
        for k in range(1, steps + 1):
            x, y, phi, v = (x + h * v * math.cos(phi), y + h * v * math.sin(phi),
                            phi + h * v * math.tan(delta) / float(veh.wheelbase),
                            min(max(v + h * a, 0.0), float(veh.max_speed)))
            offsets.append(q + k * h * u - np.array([x, y]))
        offsets = np.stack(offsets)  # (K, N, 2)
        at_steps = np.linalg.norm(offsets, axis=-1).min(axis=0)
        swept = at_steps.copy()
        for k in range(steps - 1):
            e0, d = offsets[k], offsets[k + 1] - offsets[k]
            length = (d * d).sum(-1)
            s = np.where(length > 1e-12, np.clip(-(e0 * d).sum(-1) / np.where(length > 1e-12, length, 1), 0, 1), 0)
            swept = np.minimum(swept, np.linalg.norm(e0 + s[:, None] * d, axis=-1))
        surface = float(veh.radius) + r
        clear_swept = np.where(sensed, swept - surface, np.inf).min(initial=np.inf)
        clear_steps = np.where(sensed, at_steps - surface, np.inf).min(initial=np.inf)
        heading_error = abs((phi - phi_t + math.pi) % (2 * math.pi) - math.pi)
        score = (-float(dwa.heading_weight) * heading_error
                 + float(dwa.clearance_weight) * min(clear_swept, float(dwa.clearance_cap))
                 - float(dwa.speed_weight) * abs(v - v_ref)
                 - float(dwa.steer_effort_weight) * abs(delta))
        rows.append((a, w, clear_swept, clear_steps, score))
    return np.array(rows)


def _target(state, distance=7.0):
    return jnp.asarray([float(state.x) + distance * math.cos(float(state.heading)),
                        float(state.y) + distance * math.sin(float(state.heading))])


def _wall(x, gap_centre, gap_width=5.0, spacing=1.2, radius=0.7, half_length=12.0):
    ys = np.arange(-half_length, half_length + 1e-9, spacing)
    ys = ys[np.abs(ys - gap_centre) > gap_width / 2]
    return np.stack([np.full_like(ys, x), ys], axis=1), radius


def _scenes():
    wall, wall_radius = _wall(16.0, gap_centre=4.0)
    rng = np.random.default_rng(3)
    scenes = {
        "obstacle-ahead": (_state(), _obstacles([[22.0, 0.0]])),
        "obstacle-ahead-too-close": (_state(), _obstacles([[14.0, 0.0]])),  # every sample collides: brake
        "obstacle-ahead-slightly-left": (_state(speed=12.0), _obstacles([[12.0, 0.8]], radius=0.5)),
        "wall-with-gap": (_state(), _obstacles(wall, radius=wall_radius)),
        "crossing-pedestrian": (_state(), _obstacles([[12.0, -4.0]], [[0.0, 2.0]], radius=0.4)),
        "oncoming-car": (_state(speed=12.0, steer=0.1), _obstacles([[30.0, 0.5]], [[-8.0, 0.0]])),
    }
    for i in range(12):
        count = int(rng.integers(1, 7))
        position = np.stack([rng.uniform(4, 30, count), rng.uniform(-6, 6, count)], axis=1)
        velocity = rng.normal(0.0, 3.0, (count, 2))
        scenes[f"random-{i}"] = (_state(speed=rng.uniform(2, 15), steer=rng.uniform(-0.3, 0.3)),
                                 _obstacles(position, velocity, rng.uniform(0.3, 1.5, count)))
    return scenes


SCENES = _scenes()
# every scene's obstacles padded to the most rows of any (the wall): one compiled dwa_control serves them all.
# Padding rows change nothing (test_padding_and_row_order_change_nothing); the NumPy side sees the unpadded rows.
SCENE_ROWS = max(int(obstacles.valid.shape[0]) for _, obstacles in SCENES.values())
_CONTROL = jax.jit(dwa_control, static_argnames="config")


def _padded(obstacles, capacity):
    valid = np.asarray(obstacles.valid)
    return _obstacles(np.asarray(obstacles.position)[valid], np.asarray(obstacles.velocity)[valid],
                      np.asarray(obstacles.radius)[valid], capacity=capacity)


@pytest.mark.parametrize("name", sorted(SCENES))
def test_never_chooses_a_colliding_sample_when_a_free_one_exists(name):
    with jax.enable_x64(True):
        state, obstacles = SCENES[name]
        params = jaxavoid.Params()
        target = _target(state)
        target_direction = float(state.heading)
        padded = _padded(obstacles, SCENE_ROWS)
        assert int(np.asarray(padded.valid).sum()) == int(np.asarray(obstacles.valid).sum())
        control, direction, has_candidate, _ = _CONTROL(state, padded, target, jnp.asarray(target_direction), params,
                                                        config=CONFIG)
        rows = _numpy_evaluate(state, obstacles, target, params, CONFIG)
        margin = float(params.dwa.safety_margin)
        free = rows[:, 2] >= margin
        assert bool(has_candidate) == bool(free.any())
        if free.any():
            chosen = np.flatnonzero(np.isclose(rows[:, 0], float(control.accel))
                                    & np.isclose(rows[:, 1], float(control.steer_rate)))
            assert len(chosen) == 1
            chosen = chosen[0]
            assert rows[chosen, 2] >= margin  # the swept check ...
            assert rows[chosen, 3] >= margin  # ... contains the check at every predicted step
            assert rows[chosen, 4] == pytest.approx(rows[free, 4].max(), abs=1e-9)  # and it is the best free one
            assert np.isfinite(float(direction))
        else:
            assert float(control.accel) == -float(params.vehicle.max_accel)
            assert float(control.steer_rate) == 0.0


def test_scenes_exercise_both_free_and_colliding_samples():
    """The scenes above are not trivial: in the blocked ones some samples collide and some do not (with the
    one-step window and 10 m/s, the 16 m wall leaves only braking samples free)."""
    with jax.enable_x64(True):
        for name in ("obstacle-ahead", "wall-with-gap", "crossing-pedestrian"):
            state, obstacles = SCENES[name]
            rows = _numpy_evaluate(state, obstacles, _target(state), jaxavoid.Params(), CONFIG)
            free = rows[:, 2] >= float(jaxavoid.Params().dwa.safety_margin)
            assert free.any() and not free.all(), name


@pytest.mark.parametrize("case", ["fast-into-a-wall", "obstacle-on-top"])
def test_brakes_when_every_sample_collides(case):
    params = jaxavoid.Params()
    if case == "fast-into-a-wall":
        state = _state(speed=15.0)
        wall = np.stack([np.full(21, 6.0), np.linspace(-15, 15, 21)], axis=1)
        obstacles = _obstacles(wall, radius=1.0)
    else:
        state = _state(speed=0.0)
        obstacles = _obstacles([[0.0, 0.0]], radius=1.0)
    target_direction = jnp.asarray(0.3)
    with jax.enable_x64(True):
        rows = _numpy_evaluate(state, obstacles, _target(state), params, CONFIG)
        assert not (rows[:, 2] >= float(params.dwa.safety_margin)).any()
    control, direction, has_candidate, _ = dwa_control(state, obstacles, _target(state), target_direction, params,
                                                    CONFIG)
    assert not bool(has_candidate)
    assert float(control.accel) == -float(params.vehicle.max_accel)
    assert float(control.steer_rate) == 0.0
    assert float(direction) == pytest.approx(0.3)


def _outputs(state, obstacles, target_direction=0.0):
    control, direction, has_candidate, _ = dwa_control(state, obstacles, _target(state), jnp.asarray(target_direction),
                                                    jaxavoid.Params(), CONFIG)
    _, score, clearance, _, _, _, _, _ = dwa_scores(state, obstacles, _target(state), jnp.asarray(target_direction),
                                              jaxavoid.Params(), CONFIG)
    return (float(control.accel), float(control.steer_rate), float(direction), bool(has_candidate),
            np.asarray(score), np.asarray(clearance))


def _assert_same(a, b):
    assert a[:4] == b[:4]
    np.testing.assert_allclose(a[4], b[4], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(a[5], b[5], rtol=1e-6, atol=1e-6)


def test_padding_and_row_order_change_nothing():
    state = _state(speed=11.0, steer=0.05)
    position = np.array([[14.0, 0.5], [20.0, -3.0], [9.0, 4.0], [25.0, 1.0]])
    velocity = np.array([[0.0, 0.0], [0.0, 1.5], [-2.0, -1.0], [-6.0, 0.0]])
    radius = np.array([1.0, 0.4, 0.8, 1.0])
    base = _outputs(state, _obstacles(position, velocity, radius))
    padded = _obstacles(position, velocity, radius, capacity=9)
    # padding rows right on top of the vehicle, moving at it: they must still be ignored
    padded = jaxavoid.Obstacles(padded.position.at[4:].set(0.0), padded.velocity.at[4:].set(3.0),
                                padded.radius.at[4:].set(5.0), padded.valid)
    _assert_same(base, _outputs(state, padded))
    order = np.array([2, 0, 3, 1])
    _assert_same(base, _outputs(state, _obstacles(position[order], velocity[order], radius[order])))


def _finite_loss(x, speed, obstacle_position, params):
    state = jaxavoid.VehicleState(x, jnp.asarray(0.0), jnp.asarray(0.0), speed, jnp.asarray(0.0))
    obstacles = jaxavoid.Obstacles(obstacle_position[None], jnp.zeros((1, 2)), jnp.ones(1), jnp.ones(1, bool))
    target = jnp.stack([x + 7.0, jnp.asarray(0.0)])
    control, direction, _, _ = dwa_control(state, obstacles, target, jnp.asarray(0.0), params, CONFIG)
    _, score, clearance, _, _, _, _, _ = dwa_scores(state, obstacles, target, jnp.asarray(0.0), params, CONFIG)
    finite_score = jnp.where(jnp.isfinite(score), score, 0.0)
    return (control.accel + control.steer_rate + direction + jnp.sum(finite_score)
            + jnp.sum(jnp.minimum(clearance, 3.0)))


# under jit, as the package runs the planner: op-by-op (eager) differentiation compiles every primitive on its own,
# a few hundred small programs per case; jitted, the three cases below share one program
_FINITE_VALUE_AND_GRAD = jax.jit(jax.value_and_grad(_finite_loss, argnums=(0, 1, 2, 3)))


@pytest.mark.parametrize("case", ["zero-speed", "obstacle-on-top", "obstacle-at-the-centre"])
def test_finite_values_and_gradients(case):
    speed = 0.0 if case == "zero-speed" else 5.0
    obstacle = {"zero-speed": [6.0, 0.0], "obstacle-on-top": [0.5, 0.2], "obstacle-at-the-centre": [0.0, 0.0]}[case]
    args = (jnp.asarray(0.0), jnp.asarray(speed), jnp.asarray(obstacle), jaxavoid.Params())
    value, grads = _FINITE_VALUE_AND_GRAD(*args)
    assert np.isfinite(float(value))
    for leaf in jax.tree_util.tree_leaves(grads):
        assert np.all(np.isfinite(np.asarray(leaf)))


def test_closed_loop_empty_road_reaches_the_goal():
    scenario = jaxavoid.from_arrays([[0, 0], [60, 0]], capacity=4, start_speed=10.0)
    metrics = jaxavoid.rollout(scenario, jaxavoid.Params(),
                               jaxavoid.SimConfig(method="dwa", obstacle_capacity=4, horizon=200)).metrics
    assert bool(metrics.success) and not bool(metrics.collision)
    assert float(metrics.max_lateral_deviation) < 0.5


def test_closed_loop_parked_car_swerves_or_stops_without_collision():
    scenario = jaxavoid.paper_road((25.0,), kind="static")[0]
    metrics = jaxavoid.rollout(scenario, jaxavoid.Params(), jaxavoid.SimConfig(method="dwa", horizon=400)).metrics
    assert not bool(metrics.collision)
    assert float(metrics.min_clearance) > 0.0
    # with the defaults it swerves round the car and reaches the goal (measured); a stop would also be safe
    assert bool(metrics.success)


def test_batch_of_random_roads_runs():
    episode = jaxavoid.evaluate(jaxavoid.random_road(jax.random.key(0), 64), jaxavoid.Params(),
                                jaxavoid.SimConfig(method="dwa"))
    m = episode.metrics
    success, collision, timeout = (np.asarray(x) for x in (m.success, m.collision, m.timeout))
    assert success.shape == (64,)
    assert np.all(success.astype(int) + collision + timeout == 1)
    assert success.mean() > 0.6 and collision.mean() < 0.1  # measured: 0.89 and 0.0


# --- road edges (spec "Road edges", DWA): checked against tests/numpy_reference.py's dwa_samples ---------------

ROAD_CAPACITY = (9, 48)  # obstacle rows and edge segments of every road scene: one compilation serves them all


def _straight_edges(dtype, left=5.25, right=1.75, length=200.0):
    from jaxavoid.model.road import edges_from_polylines
    xs = [-20.0, length]
    return edges_from_polylines([[x, left] for x in xs], [[x, -right] for x in xs], ROAD_CAPACITY[1], dtype)


def _curved_edges(dtype, amplitude=4.0, wavelength=120.0, left=5.25, right=1.75):
    from jaxavoid.model.road import edges_from_polylines
    xs = np.linspace(-20.0, 200.0, 45)
    path = np.stack([xs, amplitude * np.sin(2 * np.pi * xs / wavelength)], axis=1)
    tangent = np.gradient(path, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
    return edges_from_polylines(path + left * normal, path - right * normal, ROAD_CAPACITY[1], dtype), path


def _road_scenes(dtype):
    straight = _straight_edges(dtype)
    curved, path = _curved_edges(dtype)
    slope = math.atan2(path[21, 1] - path[19, 1], path[21, 0] - path[19, 0])
    wall = np.stack([np.full(9, 14.0), np.linspace(-1.5, 5.0, 9)], axis=1)

    def rows(position, **options):
        return _obstacles(position, capacity=ROAD_CAPACITY[0], **options)

    return {
        "parked-car-in-the-lane": (_state(), rows([[25.0, 0.2]]), straight),
        "heading-at-the-right-edge": (_state(y=-0.3, heading=-0.1, speed=10.0), rows([[40.0, 3.0]]), straight),
        "curved-road-parked-car": (_state(x=path[20, 0], y=path[20, 1], heading=slope, speed=11.0, steer=0.02),
                                   rows([path[27] + [0.0, 0.3]]), curved),
        "no-sample-stops-on-the-road": (_state(y=-0.2, heading=-0.7, speed=15.0), rows([[60.0, 3.0]]), straight),
        "carriageway-blocked": (_state(speed=11.0), rows(wall, radius=0.6), straight),
        "at-rest-nose-at-the-edge": (_state(y=3.9, heading=0.5, speed=0.0, steer=0.1), rows([[40.0, 0.0]]),
                                     straight),
        "oncoming-car-closes-the-gap": (_state(), rows([[25.0, 0.2], [55.0, 3.5]], velocity=[[0.0, 0.0], [-10.0, 0.0]]),
                                        straight),
    }


_ROAD_CONTROL = jax.jit(dwa_control, static_argnames="config")
_ROAD_SCORES = jax.jit(dwa_scores, static_argnames="config")


def _reference_rows(state, obstacles, edges, params, config):
    from tests import numpy_reference as ref
    dwa = {name: float(getattr(params.dwa, name)) for name in ref.DWA_PARAMS}
    return ref.dwa_samples(*(float(getattr(state, n)) for n in ("x", "y", "heading", "speed", "steer")),
                           np.asarray(obstacles.position), np.asarray(obstacles.velocity),
                           np.asarray(obstacles.radius), np.asarray(obstacles.valid), np.asarray(_target(state)),
                           np.asarray(edges.start), np.asarray(edges.end), np.asarray(edges.valid), dwa=dwa,
                           samples=config.dwa_samples, steps=config.dwa_prediction_steps, dt=config.dt)


@pytest.mark.parametrize("share", [0.0, 1.0])
@pytest.mark.parametrize("name", ["parked-car-in-the-lane", "heading-at-the-right-edge", "curved-road-parked-car",
                                  "no-sample-stops-on-the-road", "carriageway-blocked", "at-rest-nose-at-the-edge",
                                  "oncoming-car-closes-the-gap"])
def test_road_decision_matches_the_reference(name, share):
    """On a road the chosen sample is the best one that can still stop on the road and misses every obstacle,
    with the edge term (and ``curve_share`` of the curve clearance) in its score; without one the planner follows
    the reference's least bad sample."""
    with jax.enable_x64(True):
        state, obstacles, edges = _road_scenes(jnp.float64)[name]
        params = jaxavoid.Params()
        params = dataclasses.replace(params, dwa=dataclasses.replace(params.dwa, curve_share=share))
        control, _, has_candidate, _ = _ROAD_CONTROL(state, obstacles, _target(state), state.heading, params,
                                                     config=CONFIG, edges=edges)
        _, score, clearance, _, _, _, _, window = _ROAD_SCORES(state, obstacles, _target(state), state.heading,
                                                               params, config=CONFIG, edges=edges)
        rows, choice, reference_has = _reference_rows(state, obstacles, edges, params, CONFIG)
        np.testing.assert_allclose(np.minimum(np.asarray(clearance), 1e3), np.minimum(rows["clearance"], 1e3),
                                   atol=1e-9)
        np.testing.assert_allclose(np.minimum(np.asarray(window), 1e3), np.minimum(rows["window"], 1e3), atol=1e-9)
        admissible = np.isfinite(np.asarray(score))
        np.testing.assert_array_equal(admissible, rows["admissible"])
        np.testing.assert_allclose(np.asarray(score)[admissible], rows["score"][admissible], atol=1e-9)
        assert bool(has_candidate) == reference_has
        assert float(control.accel) == pytest.approx(rows["accel"][choice], abs=1e-12)
        assert float(control.steer_rate) == pytest.approx(rows["steer_rate"][choice], abs=1e-12)


def test_road_scenes_exercise_every_case():
    """The road scenes above are not trivial: some samples are refused for the road alone, one scene leaves no
    sample that can stop on the road, one is blocked by obstacles while samples can stop on the road."""
    params = jaxavoid.Params()
    with jax.enable_x64(True):
        scenes = _road_scenes(jnp.float64)
        outcome = {}
        for name, (state, obstacles, edges) in scenes.items():
            rows, _, has = _reference_rows(state, obstacles, edges, params, CONFIG)
            road_only = (rows["clearance"] >= float(params.dwa.safety_margin)) & (rows["window"] < 0.0)
            outcome[name] = (has, bool(road_only.any()), bool((rows["window"] >= 0.0).any()),
                             bool((rows["off_time"] > 0.0).any()))
    assert outcome["heading-at-the-right-edge"][:2] == (True, True)
    assert outcome["curved-road-parked-car"][0] and outcome["curved-road-parked-car"][3]
    assert outcome["no-sample-stops-on-the-road"][:3] == (False, True, False)
    assert outcome["carriageway-blocked"][0] is False and outcome["carriageway-blocked"][2]


def test_gap_acceptance_keeps_the_lane_only_when_the_oncoming_car_leaves_no_time():
    """Parked car in the lane, an oncoming car 55 m ahead at 10 m/s: gap acceptance (spec "Road edges", DWA 7) refuses
    every sample that crosses the lane line within its stopping distance, and only those: the admissible samples
    with it are those without it whose stopping window stays right of the lane line. Without the oncoming car the
    lane is not kept and nothing changes."""
    from tests import numpy_reference as ref
    params = jaxavoid.Params()
    with jax.enable_x64(True):
        state, obstacles, edges = _road_scenes(jnp.float64)["oncoming-car-closes-the-gap"]
        free = dataclasses.replace(params, dwa=dataclasses.replace(params.dwa, gap_acceptance=0.0))
        kept, _, _ = _reference_rows(state, obstacles, edges, params, CONFIG)
        road, _, _ = _reference_rows(state, obstacles, edges, free, CONFIG)
        lane = ref._lane_edges(np.asarray(edges.start), np.asarray(edges.end), np.asarray(edges.valid), 3.5)
        lane_rows, _, _ = ref.dwa_samples(0.0, 0.0, 0.0, 10.0, 0.0, np.asarray(obstacles.position),
                                          np.asarray(obstacles.velocity), np.asarray(obstacles.radius),
                                          np.asarray(obstacles.valid), np.asarray(_target(state)), *lane,
                                          dwa={"gap_acceptance": 0.0})
        assert kept["admissible"].sum() < road["admissible"].sum()
        np.testing.assert_array_equal(kept["admissible"], lane_rows["admissible"])
        alone = dataclasses.replace(obstacles, valid=obstacles.valid.at[1].set(False))
        alone_kept, _, _ = _reference_rows(state, alone, edges, params, CONFIG)
        alone_road, _, _ = _reference_rows(state, alone, edges, free, CONFIG)
        np.testing.assert_array_equal(alone_kept["admissible"], alone_road["admissible"])


def test_road_off_decisions_ignore_the_edge_parameters():
    """Without edges the new parameters change nothing (the road-off planner is the one before the road)."""
    state, obstacles = SCENES["wall-with-gap"]
    params = jaxavoid.Params()
    other = dataclasses.replace(params, dwa=dataclasses.replace(params.dwa, edge_weight=7.0, edge_stop_margin=9.0,
                                                                 curve_share=0.7, gap_acceptance=0.3))
    first = dwa_control(state, obstacles, _target(state), jnp.asarray(0.0), params, CONFIG)
    second = dwa_control(state, obstacles, _target(state), jnp.asarray(0.0), other, CONFIG)
    for a, b in zip(jax.tree_util.tree_leaves(first), jax.tree_util.tree_leaves(second), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_steering_effort_term_of_the_score():
    """``dwa.steer_effort_weight`` w_s takes w_s·|δ'_m| off each sample's score, δ'_m = clip(δ + Δt·ω_m, ±δ_max) the
    steering angle held over the prediction (the end state's), in the scores, the unobstructed scores, and on a road
    as in the NumPy reference. Near full lock (δ = 0.48, δ_max = 0.5, Δt·Ω_max = 0.05) the left samples clip."""
    weight = 0.3
    with jax.enable_x64(True):
        state = _state(speed=9.0, steer=0.48)
        obstacles = _obstacles([[3.0, 9.0]], radius=0.8)  # on the left-turning arcs: 11 of the 45 samples free
        params = jaxavoid.Params()
        effort = dataclasses.replace(params, dwa=dataclasses.replace(params.dwa, steer_effort_weight=weight))
        params = dataclasses.replace(params, dwa=dataclasses.replace(params.dwa, steer_effort_weight=0.0))
        args = (state, obstacles, _target(state), state.heading)
        _, base, _, _, _, _, base_free, _ = dwa_scores(*args, params, CONFIG)
        controls, score, _, collides, _, _, free, _ = dwa_scores(*args, effort, CONFIG)
        admissible = ~np.asarray(collides)
        assert admissible.any() and not admissible.all()
        # hand-computed: the leftmost rate +Ω_max = 1 clips at δ_max, the rightmost −1 reaches 0.48 − 0.05 = 0.43
        rate = np.asarray(controls.steer_rate)
        np.testing.assert_allclose(np.asarray(free - base_free)[rate == 1.0], -weight * 0.5, atol=1e-12)
        np.testing.assert_allclose(np.asarray(free - base_free)[rate == -1.0], -weight * 0.43, atol=1e-12)
        held = np.clip(0.48 + CONFIG.dt * rate, -0.5, 0.5)
        np.testing.assert_allclose(np.asarray(free - base_free), -weight * np.abs(held), atol=1e-12)
        np.testing.assert_allclose(np.asarray(score - base)[admissible], -weight * np.abs(held)[admissible], atol=1e-12)
        rows = _numpy_evaluate(state, obstacles, _target(state), effort, CONFIG)  # the full score, re-derived
        np.testing.assert_allclose(np.asarray(score)[admissible], rows[admissible, 4], atol=1e-9)
        # on a road, against the NumPy reference (spec "Road edges", DWA, step 5)
        state, obstacles, edges = _road_scenes(jnp.float64)["curved-road-parked-car"]
        _, score, _, _, _, _, _, _ = _ROAD_SCORES(state, obstacles, _target(state), state.heading, effort,
                                                  config=CONFIG, edges=edges)
        rows, _, _ = _reference_rows(state, obstacles, edges, effort, CONFIG)
        admissible = np.isfinite(np.asarray(score))
        assert admissible.any()
        np.testing.assert_array_equal(admissible, rows["admissible"])
        np.testing.assert_allclose(np.asarray(score)[admissible], rows["score"][admissible], atol=1e-9)


def _edge_loss(y, speed, heading, params, edges, mode):
    from jaxavoid.planners.dwa import soft_dwa
    state = jaxavoid.VehicleState(jnp.asarray(0.0), y, heading, speed, jnp.asarray(0.0))
    obstacles = jaxavoid.Obstacles(jnp.asarray([[20.0, 0.0]]), jnp.zeros((1, 2)), jnp.ones(1), jnp.ones(1, bool))
    target = jnp.stack([jnp.asarray(7.0), y])
    if mode == "hard":
        control, direction, _, _ = dwa_control(state, obstacles, target, heading, params, CONFIG, edges)
        _, score, _, _, _, _, _, window = dwa_scores(state, obstacles, target, heading, params, CONFIG, edges)
        extra = jnp.sum(jnp.where(jnp.isfinite(score), score, 0.0)) + jnp.sum(jnp.minimum(window, 3.0))
    else:
        control, direction, feasible = soft_dwa(state, obstacles, target, heading, params, CONFIG, edges)
        extra = feasible
    return control.accel + control.steer_rate + direction + extra


# jitted, as the package runs the planner (see _FINITE_VALUE_AND_GRAD): one program per mode for the three cases
_EDGE_VALUE_AND_GRAD = jax.jit(jax.value_and_grad(_edge_loss, argnums=(0, 1, 2, 3)), static_argnames="mode")


@pytest.mark.parametrize("mode", ["hard", "relaxed"])
@pytest.mark.parametrize("case", ["centre-on-the-edge", "disc-touching-the-edge", "at-rest-on-the-edge"])
def test_finite_values_and_gradients_on_an_edge(case, mode):
    y, speed = {"centre-on-the-edge": (-1.75, 8.0), "disc-touching-the-edge": (-0.75, 8.0),
                "at-rest-on-the-edge": (-1.75, 0.0)}[case]
    edges = _straight_edges(jnp.float32)
    args = (jnp.asarray(y), jnp.asarray(speed), jnp.asarray(-0.1), jaxavoid.Params())
    value, grads = _EDGE_VALUE_AND_GRAD(*args, edges, mode=mode)
    assert np.isfinite(float(value))
    for leaf in jax.tree_util.tree_leaves(grads):
        assert np.all(np.isfinite(np.asarray(leaf)))


def test_closed_loop_empty_curved_roads_reach_the_goal_on_the_road():
    """On empty curved roads with edges DWA reaches the goal and never leaves the road."""
    roads = jaxavoid.random_road(jax.random.key(5), 4, num_obstacles=0, road=True)
    metrics = jaxavoid.evaluate(roads, jaxavoid.Params(), jaxavoid.SimConfig(method="dwa")).metrics
    assert np.all(np.asarray(metrics.success))
    assert not np.any(np.asarray(metrics.off_road))
    assert np.all(np.asarray(metrics.min_edge_clearance) >= 0.0)


@pytest.mark.parametrize("amplitude", [0.0, 3.0])
def test_closed_loop_parked_car_in_the_lane_is_passed_on_the_road(amplitude):
    """A parked car in the lane, the oncoming lane free: scored along its curve (``curve_share`` = 1) DWA passes it
    on the road and reaches the goal. Scored by its own clearance it stops behind the car and times out (measured),
    the timeouts of the roads with edges."""
    xs = np.linspace(0.0, 150.0, 16)
    path = np.stack([xs, amplitude * np.sin(2 * np.pi * xs / 150.0)], axis=1)
    tangent = np.gradient(path, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
    scenario = jaxavoid.from_arrays(path, [path[5] + [0.0, 0.2]], [[0.0, 0.0]], [1.0], capacity=2,
                                    left_edge=path + 5.25 * normal, right_edge=path - 1.75 * normal)
    params = jaxavoid.Params()
    params = dataclasses.replace(params, dwa=dataclasses.replace(params.dwa, curve_share=1.0))
    metrics = jaxavoid.rollout(scenario, params, jaxavoid.SimConfig(method="dwa", obstacle_capacity=2)).metrics
    assert bool(metrics.success) and not bool(metrics.collision) and not bool(metrics.off_road)
    assert float(metrics.min_edge_clearance) >= 0.0 and float(metrics.min_clearance) > 0.0


def test_closed_loop_blocked_carriageway_makes_the_car_stop_on_the_road():
    """Parked cars across both lanes 40 m ahead: no sample passes, and the least bad sample the planner follows
    then still stops on the road, short of the cars."""
    wall = np.stack([np.full(4, 40.0), np.arange(-1.0, 5.0, 1.5)], axis=1)
    scenario = jaxavoid.from_arrays([[0.0, 0.0], [150.0, 0.0]], wall, np.zeros((4, 2)), 0.9, capacity=4,
                                    left_edge=[[-10.0, 5.25], [160.0, 5.25]], right_edge=[[-10.0, -1.75],
                                                                                           [160.0, -1.75]])
    episode = jaxavoid.rollout(scenario, jaxavoid.Params(),
                               jaxavoid.SimConfig(method="dwa", horizon=300, obstacle_capacity=4, record=True))
    metrics = episode.metrics
    assert bool(metrics.timeout) and not bool(metrics.off_road | metrics.collision)
    assert float(episode.trajectory.vehicle.speed[-1]) < 0.1 and float(metrics.min_clearance) > 0.0
