"""Parameters (traced pytrees) and the static simulation configuration.

Everything numeric one might sweep or tune is a traced leaf of :class:`Params`, so ``vmap`` over a leading
parameter axis evaluates many parameter sets at once and ``grad`` differentiates through them. Sizes, step
length and mode flags live in the hashable :class:`SimConfig`, a static argument of ``jit``.

Angles are in radians, lengths in metres, times in seconds (SI throughout).
Defaults marked *addition* are not in the paper; each docstring says why it is there.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path as FilePath
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxavoid.core.pytree import pytree_dataclass
from jaxavoid.core.registry import method_names
from jaxavoid.core.validation import (
    ANY,
    NON_NEGATIVE,
    POSITIVE,
    Interval,
    ValidationError,
    check_choice,
    check_float,
    check_int,
    check_less,
    check_values,
)


def _param(default: float, allowed: Interval, unit: str, doc: str):
    return dataclasses.field(default=default, metadata={"allowed": allowed, "unit": unit, "doc": doc})


@pytree_dataclass
class VehicleParams:
    """Kinematic bicycle model, eq 8–9. ``max_steer = 0.5`` is the paper's Table 1 "rotation angle";
    ``max_steer_rate = 1`` is the paper's Ω_max = 1."""

    wheelbase: Any = _param(2.7, POSITIVE, "m", "L_w, front-to-rear axle distance")
    radius: Any = _param(1.0, NON_NEGATIVE, "m", "radius of the disc that bounds the vehicle")
    max_steer: Any = _param(0.5, Interval(0.0, math.pi / 2, True, True), "rad", "δ_max")
    max_speed: Any = _param(15.0, POSITIVE, "m/s", "v_max (the paper's road: 15 m/s)")
    max_accel: Any = _param(4.0, POSITIVE, "m/s²", "a_max")
    max_steer_rate: Any = _param(1.0, POSITIVE, "rad/s", "Ω_max (the paper sets 1)")


@pytree_dataclass
class TrackingParams:
    """Sub-target motion (eq 3–5), tracking law (eq 6–7), low-level mapping and the eq 1–2 thresholds.

    ``speed_gain`` (k_v in V_ref = k_v·ρ·cos Δφ), ``accel_gain``, ``steer_gain`` and ``min_steer_speed`` are
    *additions*. With ṡ = v_n·e^(−αρ) the cruise gap ρ* solves k_v·ρ* = v_n·e^(−αρ*): about 7.0 m and 10.4 m/s here.
    """

    k: Any = _param(4.0, NON_NEGATIVE, "1/s", "k of eq 6, gain on the heading error Δφ")
    alpha: Any = _param(0.02, NON_NEGATIVE, "1/m", "α of eq 3, guiding coefficient: the sub-target slows as ρ grows")
    nominal_speed: Any = _param(12.0, POSITIVE, "m/s", "v_n of eq 3, nominal cruise speed of the sub-target")
    speed_gain: Any = _param(1.5, POSITIVE, "1/s", "k_v: V_ref = k_v·ρ·cos Δφ (eq 7 with a gain)")
    accel_gain: Any = _param(2.0, POSITIVE, "1/s", "k_a: a = k_a·(V_ref − v)")
    steer_gain: Any = _param(10.0, POSITIVE, "1/s", "k_δ: ω = k_δ·(δ_ref − δ)")
    min_steer_speed: Any = _param(1.0, POSITIVE, "m/s", "speed floor in δ_ref = atan(ω_ref·L_w / max(v, ·))")
    d_rho: Any = _param(10.0, POSITIVE, "m", "d_ρ of eq 1, the gap threshold monitored")
    d_theta: Any = _param(0.5, POSITIVE, "rad", "d_θ of eq 2, the heading threshold monitored")


@pytree_dataclass
class PlannerParams:
    """Free sectors and the choice of direction, eq 18–20.

    k1–k3 default to VFH+'s (5, 2, 2), which satisfy k1 > k2 + k3 so that the sub-target direction wins whenever
    it is free. ``prediction_horizon`` caps the time-to-reach at which each obstacle is predicted (eq 10);
    ``side_bias`` is an *addition* that breaks exact left/right ties (perfectly symmetric scenes) toward the left.
    The edge and lane fields (from ``edge_margin`` on) are *additions* for roads
    (:mod:`jaxavoid.planners.road_rules`); without road edges they do nothing.
    """

    k1: Any = _param(5.0, NON_NEGATIVE, "", "weight of Δ(φ_c, φ_T), the sub-target direction")
    k2: Any = _param(2.0, NON_NEGATIVE, "", "weight of Δ(φ_c, φ_{s−1}), the previous choice")
    k3: Any = _param(2.0, NON_NEGATIVE, "", "weight of Δ(φ_c, φ_v), the current heading")
    theta_min: Any = _param(0.05, Interval(0.0, 2 * math.pi), "rad", "narrower free sectors give no candidate")
    theta_mid: Any = _param(0.6, Interval(0.0, 2 * math.pi, True), "rad", "wider free sectors give both boundaries")
    safety_margin: Any = _param(1.0, NON_NEGATIVE, "m", "enlargement of each obstacle beyond both radii")
    sensing_range: Any = _param(30.0, POSITIVE, "m", "obstacles farther (surface distance) are not seen")
    fov: Any = _param(math.pi, Interval(0.0, 2 * math.pi, True), "rad", "full width of the field of view")
    prediction_horizon: Any = _param(3.0, NON_NEGATIVE, "s", "cap of the time-to-reach used for prediction")
    side_bias: Any = _param(1e-3, ANY, "1/rad", "tie-break: cost −= side_bias·(candidate angle from heading)")
    edge_margin: Any = _param(0.25, NON_NEGATIVE, "m", "road edges are widened by the vehicle radius plus this")
    stop_buffer: Any = _param(2.0, NON_NEGATIVE, "m", "a closed road ahead: stop this far before the obstacle")
    edge_preview: Any = _param(1.0, NON_NEGATIVE, "s", "edges block directions within v·this + edge_lookahead")
    edge_lookahead: Any = _param(2.0, NON_NEGATIVE, "m",
                                 "edges block directions within v·edge_preview + this (capped by the sensing range)")
    lane_width: Any = _param(3.5, POSITIVE, "m", "the ego lane: this wide from the right edge (its lane line beyond)")
    gap_range: Any = _param(100.0, NON_NEGATIVE, "m", "oncoming cars this near (surface) count for gap acceptance")
    gap_margin: Any = _param(10.0, NON_NEGATIVE, "s", "gap acceptance: time to spare before an oncoming car arrives")
    pass_accel: Any = _param(2.0, POSITIVE, "m/s²", "gap acceptance: acceleration assumed while passing")
    pass_return: Any = _param(8.0, NON_NEGATIVE, "m", "gap acceptance: back in the lane this far past the obstacle")
    follow_buffer: Any = _param(3.0, NON_NEGATIVE, "m", "car following: gap kept behind a car ahead in the lane")
    wait_buffer: Any = _param(8.0, NON_NEGATIVE, "m", "kept to its lane: wait this far behind what closes it")
    follow_decel: Any = _param(2.0, POSITIVE, "m/s²", "car following and keeping to the lane: braking in the caps")
    passage_slack: Any = _param(0.5, NON_NEGATIVE, "m",
                                "closed road ahead: a passage narrower than the corridor plus this closes the road")
    squeeze_range: Any = _param(20.0, NON_NEGATIVE, "m",
                                "squeezing past a parked obstacle: it is this near ahead (0: never squeeze)")
    squeeze_clearance: Any = _param(0.15, NON_NEGATIVE, "m",
                                    "squeezing: the passage leaves at least this on each side of the vehicle")
    squeeze_preview: Any = _param(4.0, POSITIVE, "m", "squeezing: the pass line is aimed at at least this far ahead")
    squeeze_aim: Any = _param(1.0, NON_NEGATIVE, "m",
                              "squeezing: approaching, the pass line is aimed at this far before the obstacle")
    squeeze_speed: Any = _param(9.0, NON_NEGATIVE, "m/s", "squeezing: the speed cap while passing")


@pytree_dataclass
class RewardParams:
    """The gradient-guided reward, eq 12–17. The paper's printed constants are garbled; r^g = 15, r^c = −15 follow
    the terminal rewards of Long et al. (ICRA 2018), with r^t = −0.01, η = −2, β = −0.2.

    ``finish_half_width`` is an *addition*: eq 13 alone asks a car whose turning circle has a 4.9 m radius to pass
    within 0.3 m of a point, and after a late avoidance manoeuvre it circles the goal until the horizon. Crossing
    the finish line (through g, normal to the path's end) anywhere on the road (±3.5 m: the lane and the oncoming
    lane of the scenario builders) counts as reaching it too: the end of the road section is reached.
    Set it to 0 for the paper's test alone.
    """

    r_goal: Any = _param(15.0, ANY, "", "r^g of eq 13")
    r_collision: Any = _param(-15.0, ANY, "", "r^c of eq 14")
    r_time: Any = _param(-0.01, ANY, "", "r^t of eq 15, per step")
    eta: Any = _param(-2.0, ANY, "1/m", "η of eq 16 (negative: progress is rewarded)")
    beta: Any = _param(-0.2, ANY, "1/rad", "β of eq 17 (negative: large swings cost)")
    goal_radius: Any = _param(0.3, POSITIVE, "m", "goal reached within this distance (eq 13, 15, 16)")
    angle_threshold: Any = _param(0.9, Interval(0.0, math.pi), "rad", "eq 17 applies above this change")
    collision_margin: Any = _param(0.0, ANY, "m", "'collision risk' of eq 14: clearance below this")
    r_off_road: Any = _param(-15.0, ANY, "", "eq 14's failure penalty for leaving the road")
    finish_half_width: Any = _param(3.5, NON_NEGATIVE, "m",
                                    "goal also reached crossing the finish line this close to g (0: eq 13 alone)")


@pytree_dataclass
class APFParams:
    """The artificial-potential-field reference planner (``SimConfig(method="apf")``, module ``jaxavoid.planners.apf``).

    Attraction toward the sub-target and repulsion from each obstacle within the influence distance (Khatib, 1986),
    obstacles seen at their predicted positions like the paper's planner; the vehicle steers toward the resulting
    force through the same tracking law. A rotational (vortex) term and a low-pass filter guard against local
    minima and oscillation. Defaults (k_rep = 300 m, ρ_0 = 20 m, vortex 2) are ours, from a small closed-loop sweep
    on ``random_road(key(0), 64)`` and the paper's road tests; the earlier placeholders (10 m, 8 m, 0.5) reacted too
    late at 10 m/s and hit a car parked in the lane.
    """

    attraction_gain: Any = _param(1.0, POSITIVE, "", "k_att: attraction = k_att · unit vector to the sub-target")
    repulsion_gain: Any = _param(300.0, NON_NEGATIVE, "m", "k_rep of the repulsion k_rep·(1/ρ − 1/ρ_0)/ρ²")
    influence_distance: Any = _param(20.0, POSITIVE, "m", "ρ_0: farther obstacles (surface distance) do not repel")
    vortex_gain: Any = _param(2.0, NON_NEGATIVE, "", "share of repulsion turned 90° (travel sense; left head-on)")
    smoothing: Any = _param(0.5, Interval(0.0, 1.0, high_open=True), "", "low-pass factor on the direction (0: none)")
    edge_gain: Any = _param(0.5, NON_NEGATIVE, "m", "k_rep of each road edge's repulsion from its nearest point")
    edge_influence: Any = _param(1.0, POSITIVE, "m", "ρ_0 of the road edges: farther edges (surface) do not repel")
    edge_preview: Any = _param(1.0, NON_NEGATIVE, "s",
                               "on a road, reaction time T of the turning envelope: a direction needs v·T·sin a of "
                               "lateral room plus the turn back")


@pytree_dataclass
class DWAParams:
    """The dynamic-window reference planner (``SimConfig(method="dwa")``, module ``jaxavoid.planners.dwa``), adapted
    to the bicycle model: (acceleration, steering-rate) samples reachable in one step, each held over the prediction
    time and scored by heading to the sub-target, clearance and speed (Fox, Burgard and Thrun, 1997) and, an
    addition, steering effort; samples whose predicted path collides are refused. Sample counts are static
    (``SimConfig.dwa_samples``)."""

    heading_weight: Any = _param(0.5, NON_NEGATIVE, "1/rad", "weight of the final heading error to the sub-target")
    clearance_weight: Any = _param(0.5, NON_NEGATIVE, "1/m", "weight of the predicted clearance (capped)")
    speed_weight: Any = _param(0.1, NON_NEGATIVE, "s/m", "weight of the final speed")
    clearance_cap: Any = _param(1.0, POSITIVE, "m", "clearance beyond this earns nothing more")
    prediction_time: Any = _param(2.5, POSITIVE, "s", "how long each sample is held in the prediction")
    safety_margin: Any = _param(0.5, NON_NEGATIVE, "m", "predicted clearance below this counts as a collision")
    edge_weight: Any = _param(0.5, NON_NEGATIVE, "1/s", "weight of the predicted time off the road")
    edge_stop_margin: Any = _param(0.0, NON_NEGATIVE, "m",
                                   "a sample must stay on the road for its stopping distance plus this")
    curve_share: Any = _param(1.0, Interval(0.0, 1.0), "",
                              "on a road, share of the clearance scored along each sample's curve (obstacles at rest)")
    gap_acceptance: Any = _param(1.0, Interval(0.0, 1.0), "",
                                 "on a road, weight of gap acceptance: kept to its lane (lane line as left edge) when "
                                 "oncoming traffic leaves no time to pass; 0: never")
    steer_effort_weight: Any = _param(0.1, NON_NEGATIVE, "1/rad",
                                      "weight of the predicted end steering angle |δ'_m| (steering effort)")


@pytree_dataclass
class RelaxationParams:
    """Temperatures of the relaxed (differentiable) rollout, ``SimConfig(planner_mode="relaxed")`` or
    ``"straight_through"`` (:mod:`jaxavoid.sim.soft` and each planner's relaxed decision), used only to get gradients
    for tuning; the hard planner
    ignores them. Each is the width of one smooth step in place of a hard decision; as all of them go to 0 the
    relaxed rollout tends to the hard one.
    """

    cost_temperature: Any = _param(0.05, POSITIVE, "", "τ of the softmin over the eq 20 candidate costs")
    threshold_width: Any = _param(0.02, POSITIVE, "rad",
                                  "sigmoid width at θ_min, θ_mid, the free-target test and the eq 17 threshold")
    clearance_softness: Any = _param(0.1, POSITIVE, "m",
                                     "sigmoid width of the collision indicator (eq 14, termination) and of the "
                                     "clearance penalty")
    goal_softness: Any = _param(0.1, POSITIVE, "m", "sigmoid width of the goal indicator (eq 13 and finish line)")
    dwa_temperature: Any = _param(0.05, POSITIVE, "", "τ of the softmax over the DWA samples' scores")
    gap_softness: Any = _param(1.0, POSITIVE, "m", "relaxed gap acceptance: sigmoid width of the slack")


@pytree_dataclass
class Params:
    """All traced parameters: the paper's method in four groups, one group per reference planner, and the
    temperatures of the relaxed rollout (``relaxation``, used only for gradients). ``Params()`` gives the defaults.

    Leaves are scalars for one parameter set, or arrays with a common leading axis P for P sets
    (see :func:`stack_params`); ``policy`` holds a learned planner's weights (arrays of any shape) or None.
    """

    vehicle: VehicleParams = dataclasses.field(default_factory=VehicleParams)
    tracking: TrackingParams = dataclasses.field(default_factory=TrackingParams)
    planner: PlannerParams = dataclasses.field(default_factory=PlannerParams)
    reward: RewardParams = dataclasses.field(default_factory=RewardParams)
    apf: APFParams = dataclasses.field(default_factory=APFParams)
    dwa: DWAParams = dataclasses.field(default_factory=DWAParams)
    relaxation: RelaxationParams = dataclasses.field(default_factory=RelaxationParams)
    # The learned policy planner's weights (``jaxavoid.planners.policy.PolicyWeights``, for
    # ``SimConfig(method="policy")``), None otherwise: a pytree of arrays, not a group of named scalars, so it is
    # outside ``flat``, ``to_json`` and ``validate_params`` (a policy is saved with ``jaxavoid.rl.save_policy``).
    policy: Any = None

    def replace(self, **changes) -> Params:
        """A copy with dotted fields changed: ``params.replace(**{"planner.k1": 3.0, "reward.eta": -1.0})``."""
        groups = {name: getattr(self, name) for name in PARAM_GROUPS}
        for dotted, value in changes.items():
            group, field = split_name(dotted)
            groups[group] = dataclasses.replace(groups[group], **{field: value})
        return Params(**groups, policy=self.policy)

    def flat(self) -> dict[str, Any]:
        """``{"vehicle.wheelbase": value, ...}`` for every field."""
        return {
            f"{group}.{field.name}": getattr(getattr(self, group), field.name)
            for group in PARAM_GROUPS
            for field in dataclasses.fields(PARAM_GROUPS[group])
        }

    @classmethod
    def from_flat(cls, values: dict[str, Any]) -> Params:
        """Defaults updated with dotted names (unknown names are refused)."""
        return cls().replace(**values)

    def to_json(self, path=None) -> str:
        """One parameter set as JSON: ``{"planner.k1": 5.0, ...}``, every dotted field. Written to ``path`` too
        when given. Stacked sets (leaves of shape (P,)) are refused: save each set on its own."""
        if param_batch_size(self) is not None:
            raise ValidationError("Params.to_json saves one parameter set (scalar leaves); index a stacked set first")
        validate_params(self)
        text = json.dumps({name: float(value) for name, value in self.flat().items()}, indent=2) + "\n"
        if path is not None:
            FilePath(path).write_text(text)
        return text

    @classmethod
    def from_json(cls, source) -> Params:
        """A parameter set from JSON text or a file path (a :class:`pathlib.Path`, or a string that does not start
        with ``{`` or ``[``): an object of dotted names and finite numbers; names left out keep their defaults. Unknown
        names, non-numbers and values outside a field's range are refused, naming the field."""
        if isinstance(source, FilePath) or (isinstance(source, str) and not source.lstrip().startswith(("{", "["))):
            try:
                source = FilePath(source).read_text()
            except (OSError, UnicodeDecodeError) as error:
                raise ValidationError(f"cannot read parameters from {str(source)!r}: {error}") from None
        try:
            values = json.loads(source)
        except (TypeError, ValueError) as error:
            raise ValidationError(f"parameters must be a JSON object of dotted names and numbers: {error}") from None
        if not isinstance(values, dict):
            raise ValidationError(f"parameters must be a JSON object of dotted names and numbers, got "
                                  f"{type(values).__name__}")
        known = set(parameter_names())
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValidationError(f"unknown parameter {unknown[0]!r} in JSON; known parameters: "
                                  f"{', '.join(parameter_names())}")
        for name, value in values.items():
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValidationError(f"{name} must be a number in JSON, got {value!r}")
        params = cls.from_flat({name: float(value) for name, value in values.items()})
        validate_params(params)
        return params


PARAM_GROUPS = {"vehicle": VehicleParams, "tracking": TrackingParams, "planner": PlannerParams, "reward": RewardParams,
                "apf": APFParams, "dwa": DWAParams, "relaxation": RelaxationParams}


def parameter_names() -> list[str]:
    """Every dotted parameter name, e.g. ``"planner.k1"``."""
    return list(Params().flat())


def split_name(dotted: str) -> tuple[str, str]:
    group, _, field = dotted.partition(".")
    if group not in PARAM_GROUPS or field not in {f.name for f in dataclasses.fields(PARAM_GROUPS[group])}:
        raise ValidationError(f"unknown parameter {dotted!r}; known parameters: {', '.join(parameter_names())}")
    return group, field


def stack_params(parameter_sets) -> Params:
    """Stack P parameter sets into one :class:`Params` whose leaves have a leading axis P."""
    parameter_sets = list(parameter_sets)
    if not parameter_sets:
        raise ValidationError("stack_params needs at least one parameter set")
    return jax.tree_util.tree_map(lambda *leaves: jnp.stack([jnp.asarray(x) for x in leaves]), *parameter_sets)


def param_batch_size(params: Params) -> int | None:
    """P if ``params`` holds a leading parameter axis, None for a single set; mixed shapes are refused."""
    shapes = {name: np.shape(value) for name, value in params.flat().items()}
    ranks = {len(shape) for shape in shapes.values()}
    if ranks == {0}:
        return None
    sizes = {shape[0] for shape in shapes.values() if len(shape) == 1}
    if ranks - {0, 1} or len(sizes) != 1:
        detail = ", ".join(f"{n}{s}" for n, s in shapes.items() if s != ())
        raise ValidationError(
            "params leaves must all be scalars (one set) or all have shape (P,) for P sets; got " + detail
        )
    if 0 in ranks:
        scalars = [n for n, s in shapes.items() if s == ()]
        raise ValidationError(
            f"params leaves must all be scalars or all have shape (P,); scalar: {', '.join(scalars[:5])}"
        )
    return sizes.pop()


def validate_params(params: Params) -> None:
    """Refuse NaN/inf, values outside each field's range, and θ_min ≥ θ_mid, naming the field."""
    if not isinstance(params, Params):
        raise ValidationError(f"params must be a jaxavoid.Params, got {type(params).__name__}")
    param_batch_size(params)
    for group_name, group_type in PARAM_GROUPS.items():
        group = getattr(params, group_name)
        for field in dataclasses.fields(group_type):
            check_values(f"{group_name}.{field.name}", getattr(group, field.name), field.metadata["allowed"],
                         unit=field.metadata["unit"])
    check_less("planner.theta_min", params.planner.theta_min, "planner.theta_mid", params.planner.theta_mid)


CANDIDATE_RULES = ("nearest", "all")
PLANNER_MODES = ("hard", "relaxed", "straight_through")
ROAD_DEPARTURES = ("terminate", "record")


@dataclasses.dataclass(frozen=True)
class SimConfig:
    """Static configuration (hashable; a change recompiles).

    Attributes:
        dt: Euler step Δt of eq 11, s.
        horizon: number of steps of one episode.
        obstacle_capacity: N, the padded number of obstacle rows.
        record: also return whole trajectories (memory O(horizon)); metrics alone are O(1) in the horizon.
        candidates: ``"nearest"`` (the paper: the free sector nearest the sub-target direction on each side) or
            ``"all"`` (every free sector gives candidates).
        avoid_tolerance: rad; a command counts as *avoiding* when the chosen direction differs by more than this from
            the direction the same method would choose with no obstacle in view (for the paper's method, the
            sub-target direction), or the planner brakes. Used by reaction time and manoeuvre counts.
        reversal_deadband: rad; steering angles inside ±deadband count as straight for steering reversals.
        method: the planner, a name registered in :data:`jaxavoid.planners.PLANNERS`: ``"paper"`` (free sectors,
            eq 18–20), ``"apf"`` or ``"dwa"`` (reference methods), ``"direct"`` (the lower baseline).
        dwa_samples: (acceleration samples, steering-rate samples) of the dynamic window (static shapes).
        dwa_prediction_steps: Euler steps of each sample's prediction.
        planner_mode: ``"hard"`` (the paper's argmin and hard termination: every evaluation), ``"relaxed"``
            (softmin planner, soft termination, smooth surrogates; gradients for tuning) or ``"straight_through"``
            (forward pass exactly the hard rollout, backward pass through the relaxed planner); see
            :mod:`jaxavoid.sim.soft`. APF and direct are smooth already and plan the same in every mode.
        road_departure: ``"terminate"`` (the vehicle's disc crossing a road edge ends the episode: ``off_road`` is a
            fourth outcome beside success, collision and timeout) or ``"record"`` (the car drives on; ``off_road`` is
            a flag beside the three outcomes).
        planner_obstacles: K, the most obstacle rows a planner looks at: in a scene with N > K rows (recorded
            traffic) it sees the K valid rows nearest to the vehicle (:func:`jaxavoid.model.obstacles.
            nearest_obstacles`), so that its cost grows with K, not N; scenes with N ≤ K are planned on every row,
            as before. Collisions, clearances and the threat event always use every row.
    """

    dt: float = 0.05
    horizon: int = 400
    obstacle_capacity: int = 8
    record: bool = False
    candidates: str = "nearest"
    avoid_tolerance: float = 0.02
    reversal_deadband: float = 0.02
    method: str = "paper"
    dwa_samples: tuple[int, int] = (5, 9)
    dwa_prediction_steps: int = 10
    planner_mode: str = "hard"
    road_departure: str = "terminate"
    planner_obstacles: int = 16

    def __post_init__(self):
        check_float("config.dt", self.dt, POSITIVE, unit="s")
        check_int("config.horizon", self.horizon, 1)
        check_int("config.obstacle_capacity", self.obstacle_capacity, 1)
        if not isinstance(self.record, bool):
            raise ValidationError(f"config.record must be True or False, got {self.record!r}")
        check_choice("config.candidates", self.candidates, CANDIDATE_RULES)
        check_float("config.avoid_tolerance", self.avoid_tolerance, NON_NEGATIVE, unit="rad")
        check_float("config.reversal_deadband", self.reversal_deadband, NON_NEGATIVE, unit="rad")
        check_choice("config.method", self.method, method_names())
        if not (isinstance(self.dwa_samples, (tuple, list)) and len(self.dwa_samples) == 2):
            raise ValidationError(f"config.dwa_samples must be a pair of integers, got {self.dwa_samples!r}")
        object.__setattr__(self, "dwa_samples", tuple(self.dwa_samples))  # hashable, whatever sequence was given
        check_int("config.dwa_samples[0]", self.dwa_samples[0], 1)
        check_int("config.dwa_samples[1]", self.dwa_samples[1], 1)
        check_int("config.dwa_prediction_steps", self.dwa_prediction_steps, 1)
        check_choice("config.planner_mode", self.planner_mode, PLANNER_MODES)
        check_choice("config.road_departure", self.road_departure, ROAD_DEPARTURES)
        check_int("config.planner_obstacles", self.planner_obstacles, 1)

    def replace(self, **changes) -> SimConfig:
        return dataclasses.replace(self, **changes)
