"""Every paper equation against a case computed by hand.

Each expectation below is a literal number or simple closed-form math (``math.*``) written next to a comment that
shows the arithmetic; none is computed by the function under test. Float32 is the default dtype, hence rtol=1e-5.
Equation numbers refer to the paper (/work/shared/paper) and the step numbers to tests/closed_loop_spec.md.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxavoid
from jaxavoid.core import geometry
from jaxavoid.model import dynamics, obstacles, path, reward
from jaxavoid.model.dynamics import Control, VehicleState
from jaxavoid.model.params import Params, RewardParams, SimConfig, TrackingParams, VehicleParams
from jaxavoid.planners import free_sectors as sectors

RTOL = 1e-5
ATOL = 1e-6
PI = math.pi
HALF_PI = math.pi / 2


def close(actual, expected, rtol=RTOL, atol=ATOL):
    np.testing.assert_allclose(np.asarray(actual, dtype=np.float64), np.asarray(expected, dtype=np.float64),
                               rtol=rtol, atol=atol)


def make_obstacles(rows, valid=None):
    """rows of (x, y, vx, vy, radius)."""
    rows = np.asarray(rows, dtype=np.float32).reshape(-1, 5)
    valid = np.ones(len(rows), bool) if valid is None else np.asarray(valid, bool)
    return obstacles.Obstacles(position=jnp.asarray(rows[:, 0:2]), velocity=jnp.asarray(rows[:, 2:4]),
                               radius=jnp.asarray(rows[:, 4]), valid=jnp.asarray(valid))


def polar(distance, angle, radius=1.0):
    """A static obstacle row at ``distance`` and world ``angle`` from the origin."""
    return (distance * math.cos(angle), distance * math.sin(angle), 0.0, 0.0, radius)


def origin():
    return jnp.zeros(2, jnp.float32)


# ----------------------------------------------------------------------------------------------------------------
# geometry
# ----------------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("angle", "expected"),
    [
        (0.1, 0.1),
        (7.0, 7.0 - 2 * PI),  # 7 / 2π = 1.114 → round 1 → 0.716815
        (-7.0, -7.0 + 2 * PI),
        (4.0, 4.0 - 2 * PI),  # 4 / 2π = 0.637 → round 1 → −2.283185
        (1.5 * PI, -0.5 * PI),
        (-1.5 * PI, 0.5 * PI),
    ],
)
def test_wrap_angle(angle, expected):
    close(geometry.wrap_angle(jnp.float32(angle)), expected)


def test_wrap_angle_keeps_plus_and_minus_pi():
    # π / 2π = 0.5 exactly, round-half-to-even → 0, so ±π stay ±π (the spec's range is [−π, π]).
    pi32 = np.float32(PI)
    assert float(geometry.wrap_angle(jnp.float32(pi32))) == float(pi32)
    assert float(geometry.wrap_angle(jnp.float32(-pi32))) == -float(pi32)


@pytest.mark.parametrize("size", [1, 2, 7, 15])
def test_small_min_equals_numpy_min_over_the_last_axis(size):
    values = np.random.default_rng(size).normal(size=(3, 4, size)).astype(np.float32)
    values[0, 0, :] = np.inf
    values[1, 2, -1] = -np.inf
    np.testing.assert_array_equal(np.asarray(geometry.small_min(values)), values.min(axis=-1))
    batched = jax.jit(jax.vmap(geometry.small_min))(values.reshape(12, size))
    np.testing.assert_array_equal(np.asarray(batched), values.reshape(12, size).min(axis=-1))


def test_angle_difference():
    # Δ(3, −3) = |wrap(6)| = 2π − 6 = 0.283185 (the short way round through ±π)
    close(geometry.angle_difference(jnp.float32(3.0), jnp.float32(-3.0)), 2 * PI - 6.0)
    # Δ(0.1, 0.4) = 0.3, symmetric
    close(geometry.angle_difference(jnp.float32(0.1), jnp.float32(0.4)), 0.3)
    close(geometry.angle_difference(jnp.float32(0.4), jnp.float32(0.1)), 0.3)
    # Δ(0, π) = π
    close(geometry.angle_difference(jnp.float32(0.0), jnp.float32(PI)), PI)


def test_safe_norm_values_and_zero_gradient():
    close(geometry.safe_norm(jnp.array([3.0, 4.0])), 5.0)  # 3-4-5 triangle
    close(geometry.safe_norm(jnp.array([[1.0, 0.0], [0.0, -2.0]])), [1.0, 2.0])  # over the last axis
    assert float(geometry.safe_norm(jnp.zeros(2))) == 0.0
    gradient = jax.grad(geometry.safe_norm)(jnp.zeros(2))
    np.testing.assert_array_equal(np.asarray(gradient), [0.0, 0.0])  # not NaN
    close(jax.grad(geometry.safe_norm)(jnp.array([3.0, 4.0])), [0.6, 0.8])  # d|v|/dv = v/|v|


def test_safe_atan2():
    close(geometry.safe_atan2(jnp.float32(1.0), jnp.float32(-1.0)), 0.75 * PI)  # second quadrant
    close(geometry.safe_atan2(jnp.float32(-1.0), jnp.float32(0.0)), -HALF_PI)
    close(geometry.safe_atan2(jnp.float32(0.0), jnp.float32(0.0), fallback=0.7), 0.7)  # zero vector → fallback
    gradient = jax.grad(lambda y: geometry.safe_atan2(y, jnp.float32(0.0)))(jnp.float32(0.0))
    assert np.isfinite(float(gradient))


def test_float32_atan2_and_its_exact_derivative():
    # every octant, both sides of the range reduction at tan(π/8) and of |y| = |x|, the axes, a tiny vector
    y = jnp.asarray([0.3, 0.5, 1.0, 2.0, 0.0, -1.0, -0.4, 3.0, 1e-3, -2.0, 0.0], jnp.float32)
    x = jnp.asarray([1.0, 1.0, 1.0, 1.0, -1.0, -1.0, -1.0, 0.0, -2e-3, -0.5, 2.0], jnp.float32)
    yd, xd = np.asarray(y, np.float64), np.asarray(x, np.float64)
    np.testing.assert_allclose(np.asarray(geometry.arctan2(y, x)), np.arctan2(yd, xd), rtol=0, atol=3e-7)
    dy, dx = jax.vmap(jax.grad(geometry.arctan2, argnums=(0, 1)))(y, x)
    squared = xd * xd + yd * yd  # ∂/∂y = x / r², ∂/∂x = −y / r²
    np.testing.assert_allclose(np.asarray(dy), xd / squared, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(dx), -yd / squared, rtol=1e-6)
    at_origin = jax.grad(geometry.arctan2, argnums=(0, 1))(jnp.float32(0.0), jnp.float32(0.0))
    assert [float(g) for g in at_origin] == [0.0, 0.0]  # finite, not NaN


def test_pseudo_angle_values_order_and_exact_slope():
    # the unit diamond's corners and midpoints, counter-clockwise from (1, 0)
    x = jnp.asarray([1.0, 1.0, 0.0, -1.0, -1.0, -1.0, 0.0, 1.0, 0.0], jnp.float32)
    y = jnp.asarray([0.0, 1.0, 1.0, 1.0, 0.0, -1.0, -1.0, -1.0, 0.0], jnp.float32)
    close(geometry.pseudo_angle(x, y), [0.0, 0.5, 1.0, 1.5, 2.0, -1.5, -1.0, -0.5, 0.0])
    phi = jnp.linspace(-3.1, 3.1, 401, dtype=jnp.float32)
    values = np.asarray(geometry.pseudo_angle(2.0 * jnp.cos(phi), 2.0 * jnp.sin(phi)))
    assert np.all(np.diff(values) > 0.0)  # monotone in the angle
    close(geometry.from_pseudo_angle(jnp.asarray(values)), phi, atol=2e-6)  # and inverted by from_pseudo_angle
    # along the unit circle dp/dφ = 1 / (|cos φ| + |sin φ|)², on the axes too
    angles = jnp.asarray([0.0, 0.3, HALF_PI, 2.0, PI, -HALF_PI, -0.7], jnp.float32)
    slope = jax.vmap(jax.grad(lambda a: geometry.pseudo_angle(jnp.cos(a), jnp.sin(a))))(angles)
    a = np.asarray(angles, np.float64)
    close(slope, 1.0 / (np.abs(np.cos(a)) + np.abs(np.sin(a))) ** 2, rtol=1e-5)
    at_origin = jax.grad(geometry.pseudo_angle, argnums=(0, 1))(jnp.float32(0.0), jnp.float32(0.0))
    assert [float(g) for g in at_origin] == [0.0, 0.0]


@pytest.mark.parametrize(
    ("point", "start", "end", "expected"),
    [
        ((1.0, 1.0), (0.0, 0.0), (2.0, 0.0), 1.0),  # foot of the perpendicular inside the segment
        ((3.0, 1.0), (0.0, 0.0), (2.0, 0.0), math.sqrt(2.0)),  # beyond the end: distance to (2, 0)
        ((-1.0, 0.0), (0.0, 0.0), (2.0, 0.0), 1.0),  # before the start
        ((0.0, 0.0), (3.0, 0.0), (0.0, 4.0), 2.4),  # hypotenuse of the 3-4-5 triangle: 3·4/5
        ((4.0, 5.0), (1.0, 1.0), (1.0, 1.0), 5.0),  # zero-length segment = a point: |(3, 4)|
    ],
)
def test_point_segment_distance(point, start, end, expected):
    close(geometry.point_segment_distance(jnp.array(point), jnp.array(start), jnp.array(end)), expected)


# ----------------------------------------------------------------------------------------------------------------
# eq 1–2: control objectives
# ----------------------------------------------------------------------------------------------------------------


def test_control_objectives_eq1_eq2():
    tracking = TrackingParams()  # d_ρ = 10, d_θ = 0.5
    eq1, eq2 = path.control_objectives(jnp.float32(9.9), jnp.float32(0.25), jnp.float32(0.75), tracking)
    assert bool(eq1) and bool(eq2)  # 9.9 < 10; |0.25 − 0.75| = 0.5 ≤ 0.5 (boundary included)
    eq1, eq2 = path.control_objectives(jnp.float32(10.0), jnp.float32(0.25), jnp.float32(0.875), tracking)
    assert not bool(eq1) and not bool(eq2)  # ρ < d_ρ is strict; |0.25 − 0.875| = 0.625 > 0.5
    # the heading error is wrapped: |wrap(3 − (−3))| = 2π − 6 = 0.283 ≤ 0.5
    _, eq2 = path.control_objectives(jnp.float32(1.0), jnp.float32(3.0), jnp.float32(-3.0), tracking)
    assert bool(eq2)


# ----------------------------------------------------------------------------------------------------------------
# eq 3–5: sub-target speed, path parametrisation
# ----------------------------------------------------------------------------------------------------------------


def test_subtarget_speed_unit_tangent():
    # ṡ = v_n·e^(−αρ)/‖P′‖ = 12·e^(−0.02·10)/1 = 12·0.8187308 = 9.824769; s_v = ṡ·‖P′‖ = the same
    s_dot, s_v = path.subtarget_speed(jnp.float32(10.0), jnp.array([0.6, 0.8]), 12.0, 0.02)
    close(s_dot, 12.0 * math.exp(-0.2))
    close(s_v, 12.0 * math.exp(-0.2))
    # ρ = 0: the sub-target runs at v_n
    s_dot, _ = path.subtarget_speed(jnp.float32(0.0), jnp.array([1.0, 0.0]), 12.0, 0.02)
    close(s_dot, 12.0)


def test_subtarget_speed_non_unit_tangent_eq3_eq4():
    # ‖P′‖ = 2: eq 3 ṡ = 12·e^(−0.2)/2 = 4.912385; eq 4 s_v = ṡ·2 = 9.824769
    s_dot, s_v = path.subtarget_speed(jnp.float32(10.0), jnp.array([0.0, 2.0]), 12.0, 0.02)
    close(s_dot, 6.0 * math.exp(-0.2))
    close(s_v, 12.0 * math.exp(-0.2))


def test_make_path_with_a_bend():
    p = path.make_path(jnp.array([[0.0, 0.0], [3.0, 0.0], [3.0, 4.0]]))
    close(p.arc_length, [0.0, 3.0, 7.0])  # 3, then 3 + 4
    close(p.tangent, [[1.0, 0.0], [0.0, 1.0]])
    close(p.length, 7.0)
    close(p.goal, [3.0, 4.0])
    cases = [
        (1.5, (1.5, 0.0), (1.0, 0.0)),  # on the first segment
        (5.0, (3.0, 2.0), (0.0, 1.0)),  # 2 m up the second: (3, 0) + 2·(0, 1)
        (3.0, (3.0, 0.0), (0.0, 1.0)),  # the vertex belongs to the segment it starts (side="right")
        (10.0, (3.0, 7.0), (0.0, 1.0)),  # the run-out: 3 m past L = 7 along the last tangent, (3, 4) + 3·(0, 1)
        (-2.0, (0.0, 0.0), (1.0, 0.0)),  # s clipped to 0
    ]
    for s, point, tangent in cases:
        got_point, got_tangent = path.point_at(p, jnp.float32(s))
        close(got_point, point)
        close(got_tangent, tangent)


def test_make_path_diagonal_with_repeated_point():
    # (0,0)→(3,4) has length 5 and tangent (0.6, 0.8); the repeated (3,4) gives a zero-length segment, which
    # inherits the earlier tangent; (3,4)→(3,10) has length 6 and tangent (0, 1).
    p = path.make_path(jnp.array([[0.0, 0.0], [3.0, 4.0], [3.0, 4.0], [3.0, 10.0]]))
    close(p.arc_length, [0.0, 5.0, 5.0, 11.0])
    close(p.tangent, [[0.6, 0.8], [0.6, 0.8], [0.0, 1.0]])
    point, tangent = path.point_at(p, jnp.float32(2.5))
    close(point, [1.5, 2.0])  # 2.5·(0.6, 0.8)
    close(tangent, [0.6, 0.8])
    point, tangent = path.point_at(p, jnp.float32(5.0))
    close(point, [3.0, 4.0])  # searchsorted([0,5,5,11], 5, right) − 1 = 2: the last segment at its start
    close(tangent, [0.0, 1.0])
    point, tangent = path.point_at(p, jnp.float32(8.0))
    close(point, [3.0, 7.0])  # (3, 4) + (8 − 5)·(0, 1)
    close(tangent, [0.0, 1.0])


def test_make_path_leading_and_trailing_zero_length_segments():
    # a leading zero-length segment takes the first later non-zero tangent
    p = path.make_path(jnp.array([[0.0, 0.0], [0.0, 0.0], [2.0, 0.0]]))
    close(p.arc_length, [0.0, 0.0, 2.0])
    close(p.tangent, [[1.0, 0.0], [1.0, 0.0]])
    point, tangent = path.point_at(p, jnp.float32(1.0))
    close(point, [1.0, 0.0])
    close(tangent, [1.0, 0.0])
    # padding by repeating the last point changes nothing: L = 4, P(L) = (4, 0), P'(L) = (1, 0)
    p = path.make_path(jnp.array([[0.0, 0.0], [4.0, 0.0], [4.0, 0.0], [4.0, 0.0]]))
    close(p.length, 4.0)
    close(p.tangent, [[1.0, 0.0]] * 3)
    point, tangent = path.point_at(p, jnp.float32(4.0))
    close(point, [4.0, 0.0])
    close(tangent, [1.0, 0.0])
    close(path.distance_to_path(p, jnp.array([5.0, 3.0])), 3.0)  # to the run-out ray from (4, 0) along (1, 0)
    close(path.distance_to_path(p, jnp.array([-1.0, 3.0])), math.sqrt(1.0 + 9.0))  # before the start: to (0, 0)


# ----------------------------------------------------------------------------------------------------------------
# eq 6–7: bearing, bearing rate, tracking law
# ----------------------------------------------------------------------------------------------------------------


def test_bearing():
    rho, phi = path.bearing(jnp.array([1.0, 1.0]), jnp.float32(0.3), jnp.array([4.0, 5.0]))
    close(rho, 5.0)  # |(3, 4)|
    close(phi, math.atan2(4.0, 3.0))  # 0.927295
    rho, phi = path.bearing(jnp.array([1.0, 1.0]), jnp.float32(0.3), jnp.array([1.0, 1.0]))
    close(rho, 0.0)
    close(phi, 0.3)  # coincident: φ_d falls back to the heading


def test_bearing_rate_target_ahead_moving_sideways():
    target, sideways = jnp.array([10.0, 0.0]), jnp.array([0.0, 2.0])
    # r = (10, 0), ṙ = (0, 2) − 0: φ̇_d = (10·2 − 0·0)/10² = 0.2 rad/s (= v_⊥/ρ)
    close(path.bearing_rate(origin(), jnp.float32(0.0), jnp.float32(0.0), target, sideways), 0.2)
    # the vehicle driving at it (5 m/s along +x) only changes ρ: ṙ = (−5, 2), cross = 10·2 − 0·(−5) = 20 → 0.2
    close(path.bearing_rate(origin(), jnp.float32(0.0), jnp.float32(5.0), target, sideways), 0.2)
    # heading π/2 at 3 m/s: ṙ = (0, 2) − (0, 3) = (0, −1), cross = 10·(−1) = −10 → −0.1
    close(path.bearing_rate(origin(), jnp.float32(HALF_PI), jnp.float32(3.0), target, sideways), -0.1, atol=1e-6)


def test_bearing_rate_floor_on_rho_squared():
    # r = (0.3, 0), ρ² = 0.09 < 0.25 floor: φ̇_d = 0.3·1 / 0.25 = 1.2 (not 0.3/0.09 = 3.33)
    rate = path.bearing_rate(origin(), jnp.float32(0.0), jnp.float32(0.0), jnp.array([0.3, 0.0]),
                             jnp.array([0.0, 1.0]))
    close(rate, 1.2)


def test_tracking_law_eq6_eq7():
    tracking = TrackingParams()  # k = 4, k_v = 1.5
    v_ref, omega = path.tracking_law(jnp.float32(0.5), jnp.float32(0.2), jnp.float32(8.0), jnp.float32(0.1), True,
                                     tracking, 15.0)
    close(omega, 4.0 * 0.3 + 0.1)  # Δφ = 0.3: ω_ref = 4·0.3 + 0.1 = 1.3
    close(v_ref, 1.5 * 8.0 * math.cos(0.3))  # 12·0.955336 = 11.464036


def test_tracking_law_target_straight_ahead_moving_sideways():
    # chosen direction = heading (Δφ = 0), target 10 m ahead moving sideways at 2 m/s: φ̇_d = 0.2, so ω_ref = 0.2
    rate = path.bearing_rate(origin(), jnp.float32(0.0), jnp.float32(0.0), jnp.array([10.0, 0.0]),
                             jnp.array([0.0, 2.0]))
    v_ref, omega = path.tracking_law(jnp.float32(0.0), jnp.float32(0.0), jnp.float32(10.0), rate, True,
                                     TrackingParams(), 15.0)
    close(omega, 0.2)
    close(v_ref, 15.0)  # 1.5·10·cos 0 = 15 = v_max


def test_tracking_law_clipping_wrap_and_braking():
    tracking = TrackingParams()
    v_ref, _ = path.tracking_law(jnp.float32(0.5), jnp.float32(0.2), jnp.float32(20.0), jnp.float32(0.0), True,
                                 tracking, 15.0)
    close(v_ref, 15.0)  # 1.5·20·cos 0.3 = 28.66 → clipped to v_max = 15
    v_ref, omega = path.tracking_law(jnp.float32(2.2), jnp.float32(0.2), jnp.float32(8.0), jnp.float32(0.0), True,
                                     tracking, 15.0)
    close(v_ref, 0.0)  # cos 2 < 0 → clipped to 0
    close(omega, 8.0)  # 4·2
    v_ref, omega = path.tracking_law(jnp.float32(3.0), jnp.float32(-3.0), jnp.float32(8.0), jnp.float32(0.0), True,
                                     tracking, 15.0)
    close(omega, 4.0 * (6.0 - 2 * PI))  # Δφ = wrap(6) = −0.283185 → −1.132741
    close(v_ref, 12.0 * math.cos(6.0 - 2 * PI))
    v_ref, omega = path.tracking_law(jnp.float32(0.5), jnp.float32(0.2), jnp.float32(8.0), jnp.float32(0.1), False,
                                     tracking, 15.0)
    close(v_ref, 0.0)  # no candidate: brake
    close(omega, 1.3)  # ω_ref unchanged


# ----------------------------------------------------------------------------------------------------------------
# eq 8, 9, 11: bicycle model, bounds, Euler step; low-level mapping
# ----------------------------------------------------------------------------------------------------------------


def hand_state(x=1.0, y=2.0, heading=0.5, speed=4.0, steer=0.1):
    return VehicleState(*(jnp.float32(v) for v in (x, y, heading, speed, steer)))


def test_bicycle_step_one_euler_step():
    new = dynamics.bicycle_step(hand_state(), Control(jnp.float32(1.0), jnp.float32(0.5)), VehicleParams(), 0.1)
    close(new.x, 1.0 + 0.1 * 4.0 * math.cos(0.5))  # 1 + 0.4·0.877583 = 1.351033
    close(new.y, 2.0 + 0.1 * 4.0 * math.sin(0.5))  # 2 + 0.4·0.479426 = 2.191770
    close(new.heading, 0.5 + 0.1 * 4.0 * math.tan(0.1) / 2.7)  # 0.5 + 0.4·0.100335/2.7 = 0.514864
    close(new.speed, 4.1)  # 4 + 0.1·1
    close(new.steer, 0.15)  # 0.1 + 0.1·0.5


def test_bicycle_step_uses_old_state_on_every_right_hand_side():
    # a = 4 (already at the bound) changes v' but not x', which uses the old v = 4; δ' changes but not θ'
    new = dynamics.bicycle_step(hand_state(), Control(jnp.float32(4.0), jnp.float32(1.0)), VehicleParams(), 0.1)
    close(new.x, 1.0 + 0.4 * math.cos(0.5))
    close(new.heading, 0.5 + 0.4 * math.tan(0.1) / 2.7)
    close(new.speed, 4.4)
    close(new.steer, 0.2)


@pytest.mark.parametrize(
    ("speed", "steer", "accel", "steer_rate", "speed_after", "steer_after"),
    [
        (4.0, 0.1, 10.0, 0.0, 4.4, 0.1),  # a clipped to a_max = 4: 4 + 0.1·4
        (4.0, 0.1, -10.0, 0.0, 3.6, 0.1),  # a clipped to −4
        (0.2, 0.1, -100.0, 0.0, 0.0, 0.1),  # 0.2 − 0.4 = −0.2 → v clipped to 0 (forward only)
        (14.9, 0.1, 4.0, 0.0, 15.0, 0.1),  # 14.9 + 0.4 = 15.3 → v_max = 15
        (4.0, 0.1, 0.0, 5.0, 4.0, 0.2),  # ω clipped to Ω_max = 1: 0.1 + 0.1·1
        (4.0, 0.45, 0.0, 1.0, 4.0, 0.5),  # 0.45 + 0.1 = 0.55 → δ_max = 0.5
        (4.0, -0.45, 0.0, -3.0, 4.0, -0.5),  # ω → −1: −0.55 → −δ_max
    ],
)
def test_bicycle_step_eq9_clipping(speed, steer, accel, steer_rate, speed_after, steer_after):
    new = dynamics.bicycle_step(hand_state(speed=speed, steer=steer),
                                Control(jnp.float32(accel), jnp.float32(steer_rate)), VehicleParams(), 0.1)
    close(new.speed, speed_after)
    close(new.steer, steer_after)


def test_clip_control():
    clipped = dynamics.clip_control(Control(jnp.float32(-9.0), jnp.float32(0.3)), VehicleParams())
    close(clipped.accel, -4.0)
    close(clipped.steer_rate, 0.3)


def test_low_level_control():
    vehicle, tracking = VehicleParams(), TrackingParams()  # L_w 2.7, k_a 2, k_δ 10, v_min 1, δ_max 0.5
    control = dynamics.low_level_control(hand_state(speed=4.0, steer=0.1), jnp.float32(6.0), jnp.float32(0.5),
                                         vehicle, tracking)
    close(control.accel, 4.0)  # 2·(6 − 4), not yet clipped
    close(control.steer_rate, 10.0 * (math.atan(0.5 * 2.7 / 4.0) - 0.1))  # δ_ref = atan(0.3375) = 0.325328
    # below v_min: δ_ref = atan(0.5·2.7/max(0.2, 1)) = atan(1.35) = 0.93 → clipped to 0.5; ω = 10·(0.5 − 0.1) = 4
    control = dynamics.low_level_control(hand_state(speed=0.2, steer=0.1), jnp.float32(6.0), jnp.float32(0.5),
                                         vehicle, tracking)
    close(control.accel, 11.6)  # 2·(6 − 0.2), unclipped (eq 9 is applied in the bicycle step)
    close(control.steer_rate, 4.0)
    # the floor without saturation: δ_ref = atan(0.1·2.7/max(0.5, 1)) = atan(0.27) = 0.263697 (not atan(0.54))
    control = dynamics.low_level_control(hand_state(speed=0.5, steer=0.0), jnp.float32(0.5), jnp.float32(0.1),
                                         vehicle, tracking)
    close(control.steer_rate, 10.0 * math.atan(0.27))
    # negative ω_ref: δ_ref = atan(−2·2.7/10) = −0.495 (inside the bound); ω = 10·(−0.495 − 0) = −4.953
    control = dynamics.low_level_control(hand_state(speed=10.0, steer=0.0), jnp.float32(10.0), jnp.float32(-2.0),
                                         vehicle, tracking)
    close(control.accel, 0.0)
    close(control.steer_rate, 10.0 * math.atan(-0.54))


def test_lateral_acceleration():
    # v² tan δ / L_w = 16·tan(0.1)/2.7 = 0.594576
    close(dynamics.lateral_acceleration(hand_state(), VehicleParams()), 16.0 * math.tan(0.1) / 2.7)


# ----------------------------------------------------------------------------------------------------------------
# eq 10: obstacles
# ----------------------------------------------------------------------------------------------------------------


def test_step_obstacles():
    moved = obstacles.step_obstacles(make_obstacles([(1.0, 2.0, 3.0, -1.0, 0.5)]), 0.5)
    close(moved.position, [[2.5, 1.5]])  # (1 + 0.5·3, 2 − 0.5·1)
    close(moved.velocity, [[3.0, -1.0]])
    close(moved.radius, [0.5])
    assert bool(moved.valid[0])


def test_sensed_predicted_offsets():
    """Eq 10 as the planners see it: offsets of the obstacles at their positions predicted for the time to reach."""
    obs = make_obstacles([(20.0, 0.0, 0.0, 2.0, 1.0), (10.0, 0.0, -1.0, 0.0, 1.0), (1.0, 0.0, 5.0, 0.0, 1.0)])
    # row 0: gap 20 − 1 − 1 = 18, τ = 18/5 = 3.6 → capped at 3 s: (20, 0 + 3·2)
    # row 1: gap 10 − 2 = 8, τ = 8/5 = 1.6: (10 − 1.6, 0)
    # row 2: overlapping (gap max(1 − 2, 0) = 0): τ = 0, unmoved
    ex, ey, sensed = obstacles.sensed_predicted_offsets(origin(), jnp.float32(5.0), obs, 1.0, 30.0, 1.0, 3.0)
    close(jnp.stack([ex, ey], axis=-1), [[20.0, 6.0], [8.4, 0.0], [1.0, 0.0]])
    assert np.asarray(sensed).tolist() == [True, True, True]
    # at standstill the speed floor v_min = 1 gives row 1 τ = 8 → 3 s: (10 − 3, 0)
    ex, _, _ = obstacles.sensed_predicted_offsets(origin(), jnp.float32(0.0), obs, 1.0, 30.0, 1.0, 3.0)
    close(ex[1], 7.0)
    # a sensing range of 15 m (surface distance) leaves row 0 (19 m) out
    _, _, sensed = obstacles.sensed_predicted_offsets(origin(), jnp.float32(5.0), obs, 1.0, 15.0, 1.0, 3.0)
    assert np.asarray(sensed).tolist() == [False, True, True]


def test_time_to_collision():
    obs = make_obstacles([
        (30.0, 0.0, -5.0, 0.0, 1.0),  # head-on: the gap 30 − 2 = 28 closes at 10 + 5 = 15 m/s → 28/15 s
        (1.0, 0.0, 0.0, 0.0, 1.0),  # overlapping (1 < 2) → 0
        (30.0, 0.0, 20.0, 0.0, 1.0),  # receding (faster than the vehicle) → inf
        (30.0, 5.0, -5.0, 0.0, 1.0),  # passes 5 m beside, > R = 2 → never touches → inf
        (30.0, 1.0, -5.0, 0.0, 1.0),  # offset 1: touches when dx² + 1 = 4, dx = √3 → (30 − √3)/15
        (5.0, 0.0, 0.0, 0.0, 1.0),  # padding row → inf
    ], valid=[True, True, True, True, True, False])
    ttc = obstacles.time_to_collision(obs, origin(), jnp.array([10.0, 0.0]), 1.0)
    expected = [28.0 / 15.0, 0.0, np.inf, np.inf, (30.0 - math.sqrt(3.0)) / 15.0, np.inf]
    close(ttc, expected)
    # both at rest, apart: |w|² = 0 → inf
    rest = obstacles.time_to_collision(make_obstacles([(10.0, 0.0, 0.0, 0.0, 1.0)]), origin(), jnp.zeros(2), 1.0)
    assert np.isinf(float(rest[0]))


def test_clearances():
    obs = make_obstacles([(5.0, 0.0, 0.0, 0.0, 1.0), (0.0, -2.5, 0.0, 0.0, 0.5), (1.0, 0.0, 0.0, 0.0, 1.0),
                          (2.0, 0.0, 0.0, 0.0, 1.0)], valid=[True, True, True, False])
    # 5 − 1 − 1 = 3; 2.5 − 0.5 − 1 = 1; 1 − 1 − 1 = −1 (overlap); padding → inf
    close(obstacles.clearances(obs, origin(), 1.0), [3.0, 1.0, -1.0, np.inf])


# ----------------------------------------------------------------------------------------------------------------
# eq 12–17: reward
# ----------------------------------------------------------------------------------------------------------------

GOAL = (10.0, 0.0)


def terms(prev, now, prev_heading, heading, clearance=np.inf, goal=GOAL, reward_params=None):
    reward_params = RewardParams() if reward_params is None else reward_params
    return reward.step_reward(jnp.array(prev, jnp.float32), jnp.array(now, jnp.float32), jnp.float32(prev_heading),
                              jnp.float32(heading), jnp.array(goal, jnp.float32), jnp.float32(clearance),
                              reward_params)


def check_terms(result, goal=0.0, collision=0.0, time=0.0, distance=0.0, angle=0.0, reached=False):
    close(result.goal, goal)
    close(result.collision, collision)
    close(result.time, time)
    close(result.distance, distance)
    close(result.angle, angle)
    close(result.total, goal + collision + time + distance + angle)  # eq 12
    assert bool(result.reached) is reached


def test_reward_time_and_distance_terms():
    # 1 m toward g = (10, 0): r^t = −0.01; r^d = η·(9 − 10) = −2·(−1) = 2; total 1.99
    check_terms(terms((0.0, 0.0), (1.0, 0.0), 0.0, 0.0), time=-0.01, distance=2.0)


def test_reward_distance_term_moving_away():
    # sideways to (0, 1): ‖p − g‖ = √101 = 10.049876, r^d = −2·(√101 − 10) = −0.099751;
    # angle change atan2(−1, 10) = −0.0997 is below 0.9 → r^a = 0
    check_terms(terms((0.0, 0.0), (0.0, 1.0), 0.0, 0.0), time=-0.01, distance=-2.0 * (math.sqrt(101.0) - 10.0))


def test_reward_goal_term():
    # p_t = (9.8, 0) is 0.2 < 0.3 from g: r^g = 15, r^t = r^d = 0; heading and bearing both 0 → r^a = 0
    check_terms(terms((9.0, 0.0), (9.8, 0.0), 0.0, 0.0), goal=15.0, reached=True)


def test_reward_goal_on_the_swept_segment():
    # (9.5, 0.2) → (10.5, 0.2): both endpoints √(0.25 + 0.04) = 0.539 > 0.3 from g, but the segment passes 0.2 away.
    # The bearing to g swings from atan2(−0.2, 0.5) = −0.380506 to atan2(−0.2, −0.5) = −2.761086, a change of
    # 2.380580 > 0.9, but on the goal step r^a is off (like r^t and r^d).
    check_terms(terms((9.5, 0.2), (10.5, 0.2), 0.0, 0.0), goal=15.0, reached=True)
    # the same sweep 0.4 m beside g misses: r^t = −0.01, r^d = −2·(0 change) = 0; change π − 2·atan2(0.4, 0.5)
    change = PI - 2.0 * math.atan2(0.4, 0.5)
    check_terms(terms((9.5, 0.4), (10.5, 0.4), 0.0, 0.0), time=-0.01, angle=-0.2 * change)


def test_reward_collision_term():
    # standing still at the origin: r^t = −0.01, r^d = 0, r^a = 0
    check_terms(terms((0.0, 0.0), (0.0, 0.0), 0.0, 0.0, clearance=-0.1), collision=-15.0, time=-0.01)
    check_terms(terms((0.0, 0.0), (0.0, 0.0), 0.0, 0.0, clearance=0.0), time=-0.01)  # clearance < 0 is strict
    margin = RewardParams(collision_margin=0.5)  # "collision risk": clearance 0.3 < 0.5
    check_terms(terms((0.0, 0.0), (0.0, 0.0), 0.0, 0.0, clearance=0.3, reward_params=margin), collision=-15.0,
                time=-0.01)


def test_reward_angle_term_threshold():
    # in place, heading 0 → 1.0: ∠ goes 0 → −1.0, change 1.0 > 0.9: r^a = −0.2·1.0
    check_terms(terms((0.0, 0.0), (0.0, 0.0), 0.0, 1.0), time=-0.01, angle=-0.2)
    # heading 0 → 0.8: change 0.8 < 0.9 → 0
    check_terms(terms((0.0, 0.0), (0.0, 0.0), 0.0, 0.8), time=-0.01)


def test_reward_angle_term_is_wrapped():
    # g behind (−10, 0): ∠ = wrap(π − 0) = π; heading → −1.2: ∠ = wrap(π + 1.2) = −1.941593;
    # change |wrap(−1.941593 − π)| = 1.2 (not 5.08) > 0.9 → r^a = −0.24
    check_terms(terms((0.0, 0.0), (0.0, 0.0), 0.0, -1.2, goal=(-10.0, 0.0)), time=-0.01, angle=-0.24)
    # heading → 0.5: change 0.5 → 0
    check_terms(terms((0.0, 0.0), (0.0, 0.0), 0.0, 0.5, goal=(-10.0, 0.0)), time=-0.01)


def test_reward_uses_traced_constants():
    params = RewardParams(r_goal=7.0, r_time=-0.5, eta=-3.0, beta=-1.0, goal_radius=0.1, angle_threshold=0.5)
    # 1 m toward g: r^t = −0.5, r^d = −3·(−1) = 3; heading 0 → 0.8 > 0.5: r^a = −1·0.8
    check_terms(terms((0.0, 0.0), (1.0, 0.0), 0.0, 0.8, reward_params=params), time=-0.5, distance=3.0, angle=-0.8)
    # 0.2 from g is no longer "reached" with goal_radius 0.1: r^d = −3·(0.2 − 1.0) = 2.4
    check_terms(terms((9.0, 0.0), (9.8, 0.0), 0.0, 0.0, reward_params=params), time=-0.5, distance=2.4)


# ----------------------------------------------------------------------------------------------------------------
# eq 18–20: free sectors and the choice of direction
# ----------------------------------------------------------------------------------------------------------------


def analyse(rows, target, previous=0.0, heading=0.0, speed=5.0, params=None, candidates="nearest", valid=None):
    params = Params() if params is None else params
    return sectors.analyse_sectors(origin(), jnp.float32(heading), jnp.float32(speed), make_obstacles(rows, valid),
                                   jnp.float32(target), jnp.float32(previous), params, candidates=candidates)


def dedupe(rows):
    """Sort rows by their first column and drop exact-within-1e-6 repeats."""
    rows = rows[np.lexsort(rows.T[::-1])]
    keep = [0] + [i for i in range(1, len(rows)) if np.max(np.abs(rows[i] - rows[i - 1])) > 1e-6]
    return rows[keep] if len(rows) else rows


def free_table(analysis):
    """Rows (θ_r, θ_l, narrow, wide, selected) of the free gaps, in angle order. The slot order and any duplicate
    slots of the implementation do not matter: the spec's gaps are the sorted, merged ones."""
    free = np.asarray(analysis.free)
    columns = [np.asarray(analysis.gap_right, np.float64)[free], np.asarray(analysis.gap_left, np.float64)[free]]
    columns += [np.asarray(getattr(analysis, name))[free].astype(np.float64) for name in ("narrow", "wide", "selected")]
    return dedupe(np.stack(columns, axis=-1))


def free_list(analysis):
    """(θ_r, θ_l) of the free gaps, in angle order."""
    return free_table(analysis)[:, :2]


def valid_candidates(analysis):
    """The distinct valid candidate angles (vehicle frame), ascending."""
    angles = np.asarray(analysis.candidate_angle, np.float64)[np.asarray(analysis.candidate_valid)]
    return dedupe(angles[:, None])[:, 0]


# Default planner: R = r + r_v + d_safe = 1 + 1 + 1 = 3; an obstacle at d = 10 blocks ±asin(0.3) around its bearing.
GAMMA_10 = math.asin(0.3)  # 0.304693


def test_one_obstacle_ahead_two_gaps_left_boundary_by_side_bias():
    a = analyse([polar(10.0, 0.0)], target=0.0)
    # blocked [−0.304693, 0.304693]; field of view [−π/2, π/2]: two wide gaps (widths 1.266 ≥ θ_mid = 0.6)
    close(free_list(a), [[-HALF_PI, -GAMMA_10], [GAMMA_10, HALF_PI]])
    np.testing.assert_array_equal(free_table(a)[:, 3], [1.0, 1.0])  # both wide
    assert not bool(a.target_free)
    close(valid_candidates(a), [-HALF_PI, -GAMMA_10, GAMMA_10, HALF_PI])
    # C(±γ) = (5 + 2 + 2)·γ ∓ 1e-3·γ: the left boundary costs 2.741932 < 2.742541
    chosen = int(np.argmin(np.asarray(a.cost)))
    close(a.cost[chosen], 9.0 * GAMMA_10 - 1e-3 * GAMMA_10)
    close(a.direction, GAMMA_10)
    assert bool(a.has_candidate)
    direction, has = sectors.choose_direction(origin(), jnp.float32(0.0), jnp.float32(5.0),
                                              make_obstacles([polar(10.0, 0.0)]), jnp.float32(0.0),
                                              jnp.float32(0.0), Params())
    close(direction, GAMMA_10)
    assert bool(has)


def test_narrow_gap_gives_its_midline_eq18():
    # obstacles at bearings 0.5 and −0.4 (d = 10) block [0.195307, 0.804693] and [−0.704693, −0.095307];
    # the gap between them [−0.095307, 0.195307] has width 0.290614: narrow (0.05 < 0.29 < 0.6), midline 0.05.
    # φ_T = 0.5 points at the left obstacle (blocked).
    a = analyse([polar(10.0, 0.5), polar(10.0, -0.4)], target=0.5)
    close(free_list(a), [[-HALF_PI, -0.4 - GAMMA_10], [-0.4 + GAMMA_10, 0.5 - GAMMA_10], [0.5 + GAMMA_10, HALF_PI]])
    np.testing.assert_array_equal(free_table(a)[:, 2], [0.0, 1.0, 0.0])  # widths 0.866, 0.291, 0.766
    # nearest on the right of φ_T = the narrow gap (0.304693 away), nearest on the left = the outer left gap
    close(valid_candidates(a), [0.05, 0.5 + GAMMA_10, HALF_PI])
    # C(0.05) = 5·0.45 + 2·0.05 + 2·0.05 − 1e-3·0.05 = 2.44995
    # C(0.804693) = 5·0.304693 + 4·0.804693 − 1e-3·0.804693 = 4.741432
    close(np.sort(np.asarray(a.cost)[np.asarray(a.candidate_valid)])[:2], [2.44995, 4.741432])
    close(a.direction, 0.05)


def test_wide_gap_gives_its_boundaries_eq19_and_the_cost_eq20():
    # obstacles at ±0.9 (d = 10) block [0.595307, 1.204693] and [−1.204693, −0.595307]; the middle gap
    # [−0.595307, 0.595307] (width 1.19 ≥ 0.6) is wide; the outer gaps (width 0.366) are narrow.
    lo, hi = 0.9 - GAMMA_10, 0.9 + GAMMA_10
    a = analyse([polar(10.0, 0.9), polar(10.0, -0.9)], target=1.0, previous=-0.5)
    close(free_list(a), [[-HALF_PI, -hi], [-lo, lo], [hi, HALF_PI]])
    # φ_T = 1.0 is blocked; nearest right: the middle gap (wide → θ_r, θ_l); nearest left: the outer left gap
    # (narrow → midline (1.204693 + π/2)/2 = 1.387745); the outer right gap is not selected
    close(valid_candidates(a), [-lo, lo, 0.5 * (hi + HALF_PI)])
    # eq 20 with θ = 0, φ_T = 1.0, φ_{s−1} = −0.5:
    # C(θ_l = 0.595307) = 5·0.404693 + 2·1.095307 + 2·0.595307 − 1e-3·0.595307 = 5.404098
    # C(θ_r = −0.595307) = 5·1.595307 + 2·0.095307 + 2·0.595307 + 1e-3·0.595307 = 9.358358
    # C(1.387745) = 5·0.387745 + 2·1.887745 + 2·1.387745 − 1e-3·1.387745 = 8.48636
    angle, cost = np.asarray(a.candidate_angle), np.asarray(a.cost)
    by_angle = {round(float(c), 4): float(v) for c, v in zip(angle, cost, strict=True) if np.isfinite(v)}
    close(by_angle[round(lo, 4)], 5 * (1.0 - lo) + 2 * (lo + 0.5) + 2 * lo - 1e-3 * lo)
    close(by_angle[round(-lo, 4)], 5 * (1.0 + lo) + 2 * (lo - 0.5) + 2 * lo + 1e-3 * lo)
    mid = 0.5 * (hi + HALF_PI)
    close(by_angle[round(mid, 4)], 5 * (mid - 1.0) + 2 * (mid + 0.5) + 2 * mid - 1e-3 * mid)
    close(a.direction, lo)


def test_cost_eq20_is_evaluated_in_the_world_frame():
    # the previous scene rotated by 0.3: candidates (vehicle frame) and costs are the same, the direction is
    # θ + θ_l = 0.3 + 0.595307
    h = 0.3
    rows = [(10 * math.cos(h + 0.9), 10 * math.sin(h + 0.9), 0.0, 0.0, 1.0),
            (10 * math.cos(h - 0.9), 10 * math.sin(h - 0.9), 0.0, 0.0, 1.0)]
    lo = 0.9 - GAMMA_10
    a = analyse(rows, target=h + 1.0, previous=h - 0.5, heading=h)
    close(np.min(np.asarray(a.cost)), 5 * (1.0 - lo) + 2 * (lo + 0.5) + 2 * lo - 1e-3 * lo)  # 5.404098
    close(a.direction, h + lo, atol=2e-6)


def test_target_direction_chosen_when_free():
    # one obstacle at bearing −1.0 blocks [−1.304693, −0.695307]; φ_T = 0.2 lies in the gap [−0.695307, π/2]
    a = analyse([polar(10.0, -1.0)], target=0.2)
    assert bool(a.target_free)
    # C(target) = 5·0 + 2·0.2 + 2·0.2 − 1e-3·0.2 = 0.7998, the cheapest
    close(a.cost[-1], 0.7998)
    close(np.min(np.asarray(a.cost)), 0.7998)
    close(a.direction, 0.2)
    # the narrow gap [−π/2, −1.304693] is on the right of φ_T but not the nearest one (the wide gap holds φ_T)
    close(valid_candidates(a), [-1.0 + GAMMA_10, 0.2, HALF_PI])


def test_unsensed_and_padding_obstacles_are_ignored():
    # (40, 0) is 40 − 1 = 39 > 30 m (sensing range) away; the padding row at (5, 0) is invalid
    a = analyse([(40.0, 0.0, 0.0, 0.0, 1.0), (5.0, 0.0, 0.0, 0.0, 1.0)], target=0.0, valid=[True, False])
    close(free_list(a), [[-HALF_PI, HALF_PI]])
    assert bool(a.target_free)
    close(a.direction, 0.0)


def test_obstacles_are_seen_at_their_predicted_position():
    # (20, −6) moving (0, 2): d = √436 = 20.880613, τ = (20.880613 − 2)/5 = 3.78 → 3 s: predicted (20, 0), dead
    # ahead at 20 m: blocks ±asin(3/20) = ±0.150568, so φ_T = 0 is not free (at its current place it would be).
    a = analyse([(20.0, -6.0, 0.0, 2.0, 1.0)], target=0.0)
    gamma = math.asin(3.0 / 20.0)
    close(free_list(a), [[-HALF_PI, -gamma], [gamma, HALF_PI]])
    assert not bool(a.target_free)
    close(a.direction, gamma)


def test_nearest_versus_all_candidates_with_a_far_gap():
    # obstacles at bearings 0 and −0.8 (d = 10): gaps [−π/2, −1.104693] (far right, narrow, midline −1.337745),
    # [−0.495307, −0.304693] (near right, narrow, midline −0.4), [0.304693, π/2] (left, wide)
    far_mid = 0.5 * (-HALF_PI - 0.8 - GAMMA_10)
    params = Params().replace(**{"planner.k2": 20.0})  # a strong pull toward φ_{s−1} = the far gap's midline
    rows = [polar(10.0, 0.0), polar(10.0, -0.8)]
    nearest = analyse(rows, target=0.0, previous=far_mid, params=params, candidates="nearest")
    everything = analyse(rows, target=0.0, previous=far_mid, params=params, candidates="all")
    close(free_list(nearest), [[-HALF_PI, -0.8 - GAMMA_10], [-0.8 + GAMMA_10, -GAMMA_10], [GAMMA_10, HALF_PI]])
    np.testing.assert_array_equal(free_table(nearest)[:, 4], [0.0, 1.0, 1.0])
    np.testing.assert_array_equal(free_table(everything)[:, 4], [1.0, 1.0, 1.0])
    close(valid_candidates(nearest), [-0.4, GAMMA_10, HALF_PI])
    close(valid_candidates(everything), [far_mid, -0.4, GAMMA_10, HALF_PI])
    # nearest: C(−0.4) = 5·0.4 + 20·0.937745 + 2·0.4 + 1e-3·0.4 = 21.5553 beats C(0.304693) = 34.98
    close(nearest.direction, -0.4)
    # all: C(−1.337745) = 5·1.337745 + 0 + 2·1.337745 + 1e-3·1.337745 = 9.365553 wins
    close(np.min(np.asarray(everything.cost)), 7 * -far_mid - 1e-3 * far_mid)
    close(everything.direction, far_mid)


def test_exact_tie_without_side_bias_takes_the_leftmost():
    # spec 2.i: among candidates of exactly the minimum cost the leftmost (largest) angle wins. One obstacle dead
    # ahead with side_bias = 0: C(−γ) = C(+γ) = 9γ exactly (a symmetric scene), so φ_s = +γ = 0.304693
    # (tests/numpy_reference.py agrees).
    params = Params().replace(**{"planner.side_bias": 0.0})
    a = analyse([polar(10.0, 0.0)], target=0.0, params=params)
    valid_costs = np.asarray(a.cost)[np.asarray(a.candidate_valid)]
    close(np.sort(valid_costs)[:2], [9.0 * GAMMA_10, 9.0 * GAMMA_10])
    close(a.direction, GAMMA_10)


@pytest.mark.parametrize("where", [(0.5, 0.0), (0.0, 0.0)])
def test_no_free_sector_keeps_the_previous_direction(where):
    # an obstacle on top of the vehicle (d < R = 3): γ = π/2 around β = 0 covers the whole view [−π/2, π/2]
    a = analyse([(where[0], where[1], 0.0, 0.0, 1.0)], target=0.0, previous=0.7)
    assert not bool(a.has_candidate)
    assert not np.asarray(a.free).any()
    assert not np.asarray(a.candidate_valid).any()
    assert np.isinf(np.asarray(a.cost)).all()
    close(a.direction, 0.7)
    direction, has = sectors.choose_direction(origin(), jnp.float32(0.0), jnp.float32(5.0),
                                              make_obstacles([(where[0], where[1], 0.0, 0.0, 1.0)]),
                                              jnp.float32(0.0), jnp.float32(0.7), Params())
    close(direction, 0.7)
    assert not bool(has)


def test_full_field_of_view_wraps_an_obstacle_behind():
    # fov = 2π (W = π); an obstacle behind-left at bearing π − 0.1 = 3.041593 blocks [2.736900, 3.346286]. Its
    # original is clipped to [2.736900, π]; the copy shifted by −2π blocks [−3.546286, −2.936900] → [−π, −2.936900].
    params = Params().replace(**{"planner.fov": 2 * PI})
    beta = PI - 0.1
    a = analyse([polar(10.0, beta)], target=-3.0, params=params)
    # one free gap [−2.936900, 2.736900]; without the wrapped copy it would start at −π
    close(free_list(a), [[beta + GAMMA_10 - 2 * PI, beta - GAMMA_10]])
    # φ_T = −3.0 lies in the copy's blocked part → not free; candidates are the two boundaries
    assert not bool(a.target_free)
    close(valid_candidates(a), [beta + GAMMA_10 - 2 * PI, beta - GAMMA_10])
    # C(−2.936900) = 5·0.0631 + 2·2.9369 + 2·2.9369 + 1e-3·2.9369 = 12.066
    right = beta + GAMMA_10 - 2 * PI
    close(np.min(np.asarray(a.cost)), 5 * (right + 3.0) + 4 * -right - 1e-3 * right, rtol=2e-5)
    close(a.direction, right, rtol=2e-5)


def test_full_field_of_view_wraps_an_obstacle_behind_right():
    # the mirror image: bearing −(π − 0.1) blocks [−3.346286, −2.736900]; its part past −π re-enters at the left,
    # blocking [2.936900, π]. One free gap [−2.736900, 2.936900]; φ_T = 3.0 is blocked, so the left boundary
    # 2.936900 (0.0631 from φ_T) wins: C = 5·0.0631 + 4·2.9369 − 1e-3·2.9369.
    params = Params().replace(**{"planner.fov": 2 * PI})
    beta = -(PI - 0.1)
    a = analyse([polar(10.0, beta)], target=3.0, params=params)
    left = beta - GAMMA_10 + 2 * PI
    close(free_list(a), [[beta + GAMMA_10, left]])
    assert not bool(a.target_free)
    close(np.min(np.asarray(a.cost)), 5 * (3.0 - left) + 4 * left - 1e-3 * left, rtol=2e-5)
    close(a.direction, left, rtol=2e-5)


# ----------------------------------------------------------------------------------------------------------------
# the closed loop by hand
# ----------------------------------------------------------------------------------------------------------------

ROAD = [[0.0, 0.0], [40.0, 0.0]]
ONE_STEP = SimConfig(horizon=1, record=True, obstacle_capacity=1)


def test_rollout_first_step_by_hand():
    scenario = jaxavoid.from_arrays(ROAD, capacity=1, start_speed=10.0, subtarget_s=7.0)
    episode = jaxavoid.rollout(scenario, config=ONE_STEP)
    traj, metrics = episode.trajectory, episode.metrics
    # P(7) = (7, 0), ρ = 7, φ_d = 0 (free: no obstacles), ṡ = 12·e^(−0.14) = 10.432299
    close(traj.subtarget_s[0], 7.0 + 0.05 * 12.0 * math.exp(-0.14))  # 7.521615
    close(traj.subtarget[0], [7.0 + 0.05 * 12.0 * math.exp(-0.14), 0.0])
    # V_ref = 1.5·7·cos 0 = 10.5, a = 2·(10.5 − 10) = 1 → v' = 10 + 0.05·1 = 10.05; x' = 0 + 0.05·10 = 0.5
    close(traj.vehicle.x[0], 0.5)
    close(traj.vehicle.y[0], 0.0)
    close(traj.vehicle.heading[0], 0.0)
    close(traj.vehicle.speed[0], 10.05)
    close(traj.vehicle.steer[0], 0.0)
    close(traj.control.accel[0], 1.0)
    close(traj.direction[0], 0.0)
    # reward: r^t = −0.01, r^d = −2·(39.5 − 40) = 1 → 0.99
    close(traj.reward[0], 0.99)
    close(metrics.episode_return, 0.99)
    close(metrics.path_length, 0.5)
    assert int(metrics.steps) == 1
    assert bool(metrics.timeout) and not bool(metrics.success)


def test_rollout_first_step_off_the_path_by_hand():
    # start 3 m right of the road: r = (7, 3), ρ = √58, φ_d = atan2(3, 7) = 0.404892
    scenario = jaxavoid.from_arrays(ROAD, capacity=1, start_speed=10.0, subtarget_s=7.0, start_position=[0.0, -3.0],
                                    start_heading=0.0)
    episode = jaxavoid.rollout(scenario, config=ONE_STEP)
    traj = episode.trajectory
    # the sub-target is free: φ_s = φ_d. V_ref = 1.5·ρ·cos φ_d = 1.5·7 = 10.5 → a = 1 → v' = 10.05
    close(traj.direction[0], math.atan2(3.0, 7.0))
    close(traj.vehicle.speed[0], 10.05)
    # ω_ref = 4·0.404892 + φ̇_d ≈ 1.6 → δ_ref = atan(1.6·2.7/10) = 0.41 → ω = 10·0.41 = 4.1 → Ω_max = 1: δ' = 0.05
    close(traj.control.steer_rate[0], 1.0)
    close(traj.vehicle.steer[0], 0.05)
    close(traj.vehicle.heading[0], 0.0)  # tan(δ = 0) = 0
    close(traj.vehicle.x[0], 0.5)
    close(traj.vehicle.y[0], -3.0)
    # ṡ = 12·e^(−0.02·√58) along x
    close(traj.subtarget_s[0], 7.0 + 0.05 * 12.0 * math.exp(-0.02 * math.sqrt(58.0)))


def test_rollout_subtarget_runs_on_past_the_path_end():
    # s0 = L = 40, ρ = 40: ṡ = 12·e^(−0.02·40) = 12·0.449329 = 5.391947, s' = 40 + 0.05·5.391947 = 40.269597 (the
    # run-out: no clip at L); V_ref = 1.5·40 = 60 → v_max 15; a = 2·(15 − 10) = 10 → a_max 4: v' = 10.2
    scenario = jaxavoid.from_arrays(ROAD, capacity=1, start_speed=10.0, subtarget_s=40.0)
    traj = jaxavoid.rollout(scenario, config=ONE_STEP).trajectory
    close(traj.subtarget_s[0], 40.269597)
    point, _ = path.point_at(scenario.path, jnp.float32(43.0))
    close(point, (43.0, 0.0))  # beyond L along the last tangent
    close(traj.control.accel[0], 4.0)
    close(traj.vehicle.speed[0], 10.2)


def test_rollout_bearing_rate_at_the_path_end_includes_the_subtarget_speed():
    # start at (0, −3), s0 = L = 40: r = (40, 3), ρ² = 1609, ρ = 40.112342, φ_d = atan2(3, 40) = 0.0748598.
    # ṡ = 12·e^(−0.02·40.112342) = 5.379838 (the sub-target runs on), ṙ = (5.379838 − 10, 0) = (−4.620162, 0),
    # φ̇_d = (40·0 − 3·(−4.620162))/1609 = 13.860486/1609 = 0.0086143.
    # ω_ref = 4·0.0748598 + 0.0086143; δ_ref = atan(ω_ref·2.7/10); ω = 10·δ_ref < Ω_max, δ' = 0.05·ω
    scenario = jaxavoid.from_arrays(ROAD, capacity=1, start_speed=10.0, subtarget_s=40.0, start_position=[0.0, -3.0],
                                    start_heading=0.0)
    traj = jaxavoid.rollout(scenario, config=ONE_STEP).trajectory
    s_dot = 12.0 * math.exp(-0.02 * math.sqrt(1609.0))
    omega_ref = 4.0 * math.atan2(3.0, 40.0) + 3.0 * (10.0 - s_dot) / 1609.0
    steer_ref = math.atan(omega_ref * 2.7 / 10.0)
    close(traj.subtarget_s[0], 40.0 + 0.05 * s_dot)
    close(traj.direction[0], math.atan2(3.0, 40.0))
    close(traj.control.steer_rate[0], 10.0 * steer_ref)
    close(traj.vehicle.steer[0], 0.05 * 10.0 * steer_ref)


def test_rollout_one_step_past_the_goal_fires_the_angle_term():
    # from (39.6, 0.4) at v = v_max = 15, heading 0, δ = 0: p' = (39.6 + 0.05·15, 0.4) = (40.35, 0.4), θ' = 0.
    # g = (40, 0) is 0.4 > 0.3 from the swept segment, and with finish_half_width = 0 (eq 13 alone): not reached.
    # r^t = −0.01; r^d = −2·(|(−0.35, −0.4)| − |(0.4, −0.4)|) = −2·(0.531507 − 0.565685) = 0.068356;
    # ∠ goes from atan2(−0.4, 0.4) = −π/4 to atan2(−0.4, −0.35) = −(π − atan(0.4/0.35)) = −2.289626:
    # change 1.504228 > 0.9, r^a = −0.2·1.504228 = −0.300846; total −0.242490
    scenario = jaxavoid.from_arrays(ROAD, capacity=1, start_speed=15.0, start_position=[39.6, 0.4],
                                    start_heading=0.0)
    episode = jaxavoid.rollout(scenario, Params().replace(**{"reward.finish_half_width": 0.0}), config=ONE_STEP)
    m = episode.metrics
    close(episode.trajectory.vehicle.x[0], 40.35)
    distance = -2.0 * (math.hypot(0.35, 0.4) - math.hypot(0.4, 0.4))
    angle = -0.2 * (PI - math.atan(0.4 / 0.35) - PI / 4)
    close(m.reward_time, -0.01)
    close(m.reward_distance, distance, rtol=1e-4)
    close(m.reward_angle, angle)
    close(m.reward_goal, 0.0)
    close(m.episode_return, -0.01 + distance + angle, rtol=1e-4)
    assert not bool(m.success)


def test_rollout_crossing_the_finish_line_off_centre_reaches_the_goal():
    # the same step (39.6, 0.4) → (40.35, 0.4) crosses the finish line x = 40 at lateral 0.4 < 3.5 (default
    # finish_half_width): reached, so r^g = 15 and r^t = r^d = r^a = 0 (the 1.504228 swing of ∠p g past the goal
    # is not a manoeuvre: eq 17 is off on the goal step like eq 15–16).
    scenario = jaxavoid.from_arrays(ROAD, capacity=1, start_speed=15.0, start_position=[39.6, 0.4],
                                    start_heading=0.0)
    m = jaxavoid.rollout(scenario, config=ONE_STEP).metrics
    assert bool(m.success)
    close(m.time_to_goal, 0.05)
    close(m.reward_goal, 15.0)
    close(m.reward_time, 0.0)
    close(m.reward_angle, 0.0)
    close(m.episode_return, 15.0)
    # 3.6 m off the centre line it does not count (3.6 > 3.5), and 0.4 m off it does not with the line disabled
    wide = jaxavoid.from_arrays(ROAD, capacity=1, start_speed=15.0, start_position=[39.6, 3.6], start_heading=0.0)
    assert not bool(jaxavoid.rollout(wide, config=ONE_STEP).metrics.success)


def test_rollout_one_step_into_an_obstacle():
    # a disc of radius 1 at (1.5, 0): after x' = 0.5 the clearance is |1.5 − 0.5| − 1 − 1 = −1 → collision, done.
    # r^c = −15, r^t = −0.01, r^d = −2·(39.5 − 40) = 1: return −14.01; ttc = 0 (overlap)
    scenario = jaxavoid.from_arrays(ROAD, [[1.5, 0.0]], [[0.0, 0.0]], [1.0], capacity=1, start_speed=10.0)
    m = jaxavoid.rollout(scenario, config=ONE_STEP).metrics
    assert bool(m.collision) and not bool(m.success) and not bool(m.timeout)
    close(m.min_clearance, -1.0)
    close(m.min_ttc, 0.0)
    close(m.reward_collision, -15.0)
    close(m.episode_return, -14.01)
    assert np.isnan(float(m.time_to_goal))


def test_rollout_empty_straight_road():
    scenario = jaxavoid.from_arrays(ROAD, capacity=1, start_speed=10.0, subtarget_s=7.0)
    episode = jaxavoid.rollout(scenario, config=SimConfig(horizon=100, record=True, obstacle_capacity=1))
    m, traj = episode.metrics, episode.trajectory
    assert bool(m.success) and not bool(m.collision) and not bool(m.timeout)
    steps = int(m.steps)
    assert 40 <= steps <= 100  # 40 m at 10–15 m/s, 0.05 s steps: 54–80 steps
    assert int(m.steering_reversals) == 0
    assert int(m.maneuvers_without_threat) == 0
    close(m.max_lateral_deviation, 0.0, atol=1e-5)
    np.testing.assert_allclose(np.asarray(traj.vehicle.y), 0.0, atol=1e-5)
    np.testing.assert_allclose(np.asarray(traj.vehicle.heading), 0.0, atol=1e-6)
    # the return is the sum of the five term sums (eq 12)
    parts = (float(m.reward_goal) + float(m.reward_collision) + float(m.reward_time) + float(m.reward_distance)
             + float(m.reward_angle))
    close(m.episode_return, parts, rtol=1e-5)
    close(m.episode_return, float(np.sum(np.asarray(traj.reward, np.float64))), rtol=1e-5)
    close(m.reward_goal, 15.0)
    close(m.reward_collision, 0.0)
    close(m.reward_angle, 0.0)
    close(m.reward_time, -0.01 * (steps - 1), rtol=1e-4)  # every step but the one that reaches g
    # r^d telescopes: −2·(d_last − 40) with the last pre-goal distance d_last in (0.3, 0.3 + 0.75]
    assert 2 * (40.0 - 1.05) <= float(m.reward_distance) <= 2 * (40.0 - 0.3)
    close(m.time_to_goal, steps * 0.05, rtol=1e-5)
    # the goal step ends up to 0.75 m past g (the sub-target runs on): 39.7 m ≤ path ≤ 40.75 m
    assert 39.7 <= float(m.path_length) <= 40.75
    assert np.isinf(float(m.min_clearance)) and np.isinf(float(m.min_ttc))
    assert np.isnan(float(m.first_threat_time)) and np.isnan(float(m.reaction_time))
    close(m.share_eq1, 1.0)  # ρ stays below 10 m (7 m at the start, the cruise gap about 7 m)
    close(m.share_eq2, 1.0)
    # frozen after the goal: the rows after done repeat the final state, with no reward
    done = np.asarray(traj.done)
    assert done[steps - 1] and not done[: steps - 1].any() and done[steps - 1:].all()
    np.testing.assert_array_equal(np.asarray(traj.reward)[steps:], 0.0)
    np.testing.assert_array_equal(np.asarray(traj.vehicle.x)[steps:], np.asarray(traj.vehicle.x)[steps - 1])
