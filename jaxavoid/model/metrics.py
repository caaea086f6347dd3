"""Episode metrics: the record of one episode, their names, units and outcomes, in one place.

Every table, sweep and comparison reads metric names, units and outcomes from here.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from jaxavoid.core.pytree import pytree_dataclass


@pytree_dataclass
class Metrics:
    """Episode metrics. Scalars for one episode; (S,) or (P, S) from :func:`evaluate`.

    Times are simulated seconds; NaN marks "did not happen" (time_to_goal without success, reaction_time without
    a threat and a reaction); min_clearance and min_ttc are +inf without obstacles.

    Attributes:
        success, collision, timeout: bool outcomes; with ``road_departure="terminate"`` (the default) exactly one
            of success, collision, off_road and timeout holds, with ``"record"`` exactly one of the first three.
        steps: active steps (until the goal, a collision, or the horizon).
        time_to_goal: s.  path_length: m, travelled.  min_clearance: m, smallest surface distance.
        min_ttc: s, smallest time-to-collision at constant velocities.
        steering_reversals: sign changes of δ outside ±``reversal_deadband`` (unnecessary manoeuvres).
        maneuvers_without_threat: avoiding commands started while no obstacle was a threat (see ``first_threat_time``);
            a command is avoiding when it differs from the method's own choice with no obstacle in view (see
            :func:`plan`), the same definition for every method.
        first_threat_time: s, first time an obstacle was on a collision course with a vehicle driving straight at
            the sub-target (within the time to cross the sensing range): the method-independent threat event.
        reaction_time: s, from that moment to the first avoiding command.
        rms_jerk: m/s³, RMS of the change of (longitudinal, lateral) acceleration.
        max_lateral_deviation: m, largest distance from the global path.
        episode_return: Σ r_t (eq 12); reward_goal … reward_angle: Σ of each term.
        share_eq1, share_eq2: share of steps meeting the control objectives eq 1 (ρ < d_ρ) and eq 2 (|θ − φ_d| ≤ d_θ).
        off_road: bool, the vehicle's disc crossed a road edge (the episode's end with ``"terminate"``).
        min_edge_clearance: m, smallest signed edge distance minus r_v (negative: over the edge; +inf without edges).
        time_off_road: s, active time with the disc over an edge.
        collision_obstacle: int, the obstacle row (disc) of the collision, the one overlapping most at the first
            colliding step; −1 without a collision. ``Scenario.obstacle_ids`` maps it to the source file's id.
        start_overlap: bool, the vehicle overlaps an obstacle at t = 0 (its footprint, or its disc without
            footprints): such an episode is reported apart and left out of the outcome rates.
    """

    success: Any
    collision: Any
    timeout: Any
    steps: Any
    time_to_goal: Any
    path_length: Any
    min_clearance: Any
    min_ttc: Any
    steering_reversals: Any
    maneuvers_without_threat: Any
    first_threat_time: Any
    reaction_time: Any
    rms_jerk: Any
    max_lateral_deviation: Any
    episode_return: Any
    reward_goal: Any
    reward_collision: Any
    reward_time: Any
    reward_distance: Any
    reward_angle: Any
    share_eq1: Any
    share_eq2: Any
    off_road: Any
    min_edge_clearance: Any
    time_off_road: Any
    collision_obstacle: Any
    start_overlap: Any


METRIC_NAMES = tuple(field.name for field in dataclasses.fields(Metrics))
OUTCOMES = ("success", "collision", "off_road", "timeout")

# Units of the metrics (fields without one are booleans, returns and rewards), and of the metrics that the comparison
# derives from the decision timings. Dimensionless units ("steps", "count", "fraction") are listed too; a table that
# labels physical units only leaves them out (see DIMENSIONLESS_UNITS).
METRIC_UNITS = {
    "steps": "steps", "time_to_goal": "s", "path_length": "m", "min_clearance": "m", "min_ttc": "s",
    "steering_reversals": "count", "maneuvers_without_threat": "count", "first_threat_time": "s",
    "reaction_time": "s", "rms_jerk": "m/s^3", "max_lateral_deviation": "m", "share_eq1": "fraction",
    "share_eq2": "fraction", "decision_latency_ms": "ms", "decision_latency_amortised_ms": "ms",
    "min_edge_clearance": "m", "time_off_road": "s",
}
DIMENSIONLESS_UNITS = frozenset({"steps", "count", "fraction"})
