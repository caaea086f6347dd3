"""Recorded trajectories resampled to the simulation step (host side, NumPy).

A recording gives an obstacle's state at the file's time steps k·Δt_f, k = k_0 … k_1. The simulation needs it at
n·Δt, n = 0 … T − 1. Positions and speeds are interpolated linearly in time; headings through their unit vectors,
θ(t) = atan2(interp sin θ_k, interp cos θ_k), so that a heading crossing ±π does not sweep the long way round.
The obstacle is valid at n·Δt only while k_0·Δt_f ≤ n·Δt ≤ k_1·Δt_f: it appears and disappears with its record.
"""

from __future__ import annotations

import math

import numpy as np

_TIME_TOLERANCE = 1e-9  # s: n·Δt and k·Δt_f are products of floats; equal instants must compare equal


def simulation_steps(last_time: float, dt: float) -> int:
    """T, the simulation steps n·Δt, n = 0 … T − 1, up to ``last_time`` (s) included."""
    return int(math.floor(last_time / dt + _TIME_TOLERANCE)) + 1


def resample_track(times, position, heading, speed, dt: float, steps: int):
    """One obstacle's record at the simulation steps.

    Args:
        times: (K,) increasing recorded times, s. position: (K, 2) m. heading: (K,) rad. speed: (K,) m/s.
        dt: the simulation step Δt, s. steps: T.

    Returns:
        position (T, 2), heading (T,), speed (T,), valid (T,) bool; rows outside the record hold its nearest end
        and are invalid.
    """
    times = np.asarray(times, float)
    sim_times = np.arange(steps) * dt
    valid = (sim_times >= times[0] - _TIME_TOLERANCE) & (sim_times <= times[-1] + _TIME_TOLERANCE)
    clipped = np.clip(sim_times, times[0], times[-1])
    x = np.interp(clipped, times, position[:, 0])
    y = np.interp(clipped, times, position[:, 1])
    cos = np.interp(clipped, times, np.cos(heading))
    sin = np.interp(clipped, times, np.sin(heading))
    return np.stack([x, y], axis=-1), np.arctan2(sin, cos), np.interp(clipped, times, speed), valid
