"""The vehicle: kinematic bicycle model (eq 8), its bounds (eq 9), one Euler step (eq 11), and the low-level
mapping from the tracking law's (V_ref, ω_ref) to the model's controls (acceleration, steering rate).

State z = (X, Y, φ, v, δ), controls u = (a, ω)::

    Ẋ = v cos φ,   Ẏ = v sin φ,   φ̇ = v tan δ / L_w,   v̇ = a,   δ̇ = ω                      (eq 8)
    |δ| ≤ δ_max,   |a| ≤ a_max,   0 ≤ v ≤ v_max,   |ω| ≤ Ω_max                                 (eq 9)
    z(k+1) = z(k) + Δt·f(z(k), u(k))                                                          (eq 11)

The printed eq 8 has two typos (φ̇ = v tan δ and v̇ = L_w / a); the system above is the standard kinematic
single-track model (CommonRoad's "KS"). Controls are clipped before integrating, δ and v after. The vehicle drives
forward only (v ≥ 0, an *addition*: the paper bounds |v| ≤ v_max).
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp

from jaxavoid.core.pytree import pytree_dataclass
from jaxavoid.model.params import TrackingParams, VehicleParams


@pytree_dataclass
class VehicleState:
    """x, y (m), heading φ (rad, not wrapped: it accumulates), speed v (m/s), steering angle δ (rad)."""

    x: Any
    y: Any
    heading: Any
    speed: Any
    steer: Any

    @property
    def position(self):
        return jnp.stack([self.x, self.y], axis=-1)


@pytree_dataclass
class Control:
    """accel a (m/s²) and steer_rate ω (rad/s), the inputs of eq 8."""

    accel: Any
    steer_rate: Any


def clip_control(control: Control, vehicle: VehicleParams) -> Control:
    """Eq 9 on the controls: |a| ≤ a_max, |ω| ≤ Ω_max."""
    return Control(
        accel=jnp.clip(control.accel, -vehicle.max_accel, vehicle.max_accel),
        steer_rate=jnp.clip(control.steer_rate, -vehicle.max_steer_rate, vehicle.max_steer_rate),
    )


def bicycle_step(state: VehicleState, control: Control, vehicle: VehicleParams, dt) -> VehicleState:
    """One forward-Euler step (eq 11) of the bicycle model (eq 8) under its bounds (eq 9).

    Every right-hand side is evaluated at the old state. Works on scalars or any common batch shape.
    """
    control = clip_control(control, vehicle)
    return VehicleState(
        x=state.x + dt * state.speed * jnp.cos(state.heading),
        y=state.y + dt * state.speed * jnp.sin(state.heading),
        heading=state.heading + dt * state.speed * jnp.tan(state.steer) / vehicle.wheelbase,
        speed=jnp.clip(state.speed + dt * control.accel, 0.0, vehicle.max_speed),
        steer=jnp.clip(state.steer + dt * control.steer_rate, -vehicle.max_steer, vehicle.max_steer),
    )


def low_level_control(state: VehicleState, v_ref, omega_ref, vehicle: VehicleParams,
                      tracking: TrackingParams) -> Control:
    """From (V_ref, ω_ref) to (a, ω), an *addition* (the paper is silent):

        a = k_a·(V_ref − v)
        δ_ref = clip(atan(ω_ref·L_w / max(v, v_min)), −δ_max, δ_max)
        ω = k_δ·(δ_ref − δ)

    δ_ref inverts φ̇ = v tan δ / L_w; the speed floor v_min keeps it finite at standstill. Unclipped: eq 9 is
    applied in :func:`bicycle_step`.
    """
    steer_ref = jnp.arctan(omega_ref * vehicle.wheelbase / jnp.maximum(state.speed, tracking.min_steer_speed))
    steer_ref = jnp.clip(steer_ref, -vehicle.max_steer, vehicle.max_steer)
    return Control(
        accel=tracking.accel_gain * (v_ref - state.speed),
        steer_rate=tracking.steer_gain * (steer_ref - state.steer),
    )


def lateral_acceleration(state: VehicleState, vehicle: VehicleParams):
    """v·φ̇ = v² tan δ / L_w (m/s²)."""
    return state.speed**2 * jnp.tan(state.steer) / vehicle.wheelbase
