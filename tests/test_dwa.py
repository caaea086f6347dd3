"""The dynamic-window reference planner (jaxavoid/dwa.py).

The safety property (never choose a colliding sample while a free one exists) is checked against predictions
recomputed here in NumPy with an independent Euler loop, in float64 so that samples right at the margin cannot flip
on float32 rounding.
"""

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
                 - float(dwa.speed_weight) * abs(v - v_ref))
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


@pytest.mark.parametrize("name", sorted(SCENES))
def test_never_chooses_a_colliding_sample_when_a_free_one_exists(name):
    with jax.enable_x64(True):
        state, obstacles = SCENES[name]
        params = jaxavoid.Params()
        target = _target(state)
        target_direction = float(state.heading)
        control, direction, has_candidate, _ = jax.jit(dwa_control, static_argnames="config")(
            state, obstacles, target, jnp.asarray(target_direction), params, config=CONFIG)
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


@pytest.mark.parametrize("case", ["zero-speed", "obstacle-on-top", "obstacle-at-the-centre"])
def test_finite_values_and_gradients(case):
    speed = 0.0 if case == "zero-speed" else 5.0
    obstacle = {"zero-speed": [6.0, 0.0], "obstacle-on-top": [0.5, 0.2], "obstacle-at-the-centre": [0.0, 0.0]}[case]

    def loss(x, speed, obstacle_position, params):
        state = jaxavoid.VehicleState(x, jnp.asarray(0.0), jnp.asarray(0.0), speed, jnp.asarray(0.0))
        obstacles = jaxavoid.Obstacles(obstacle_position[None], jnp.zeros((1, 2)), jnp.ones(1), jnp.ones(1, bool))
        target = jnp.stack([x + 7.0, jnp.asarray(0.0)])
        control, direction, _, _ = dwa_control(state, obstacles, target, jnp.asarray(0.0), params, CONFIG)
        _, score, clearance, _, _, _, _, _ = dwa_scores(state, obstacles, target, jnp.asarray(0.0), params, CONFIG)
        finite_score = jnp.where(jnp.isfinite(score), score, 0.0)
        return (control.accel + control.steer_rate + direction + jnp.sum(finite_score)
                + jnp.sum(jnp.minimum(clearance, 3.0)))

    args = (jnp.asarray(0.0), jnp.asarray(speed), jnp.asarray(obstacle), jaxavoid.Params())
    value = loss(*args)
    grads = jax.grad(loss, argnums=(0, 1, 2, 3))(*args)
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
