"""Independent NumPy reference of the jaxavoid closed loop (the "plain Python simulator").

Written only from ``tests/closed_loop_spec.md`` (the normative spec) to cross-check the JAX
implementation; it imports nothing from ``jaxavoid`` and does not use JAX.  Pure NumPy, float64,
one scenario at a time, a plain Python loop over the time steps.  Step numbers in the docstrings
("spec 2.g") refer to the numbered items of the spec's "One step" section.

Public API
----------
- ``DEFAULT_PARAMS``: the spec's default parameters, grouped as vehicle / tracking / planner / reward.
- ``simulate(...)``: the whole closed loop (spec steps 1-11 and the metrics), returning
  ``(trajectory, metrics)``.
- ``free_sectors(...)``: the planner of spec step 2 on its own.
- ``step_reward(...)``: the reward of spec step 10 on its own.

Readings of the spec where it is silent or ambiguous (the most literal reading was chosen):
- Step 2.d: "sort by lo'" uses a *stable* sort (ties keep the order originals-then-copies).  Ties only
  ever produce gaps of width <= 0 (inactive intervals all sit at lo' = hi' = -W), so the free gaps and
  their order do not depend on this choice.
- Step 10: "ang_prev = wrap(atan2(g - p) - theta) (0 if |g - p|^2 <= 1e-12)" is read as: the whole
  angle ang_prev is 0 (not "the atan2 term is 0").  Likewise for ang.
- phi_prev starts as the unwrapped initial heading theta0 (spec "Loop state"); when the planner has no
  candidate phi_s = phi_prev is recorded as is (possibly unwrapped).
- Trajectory rows after ``done``: every field repeats the last active step's row (state, sub-target,
  direction, has_candidate and the applied controls accel / steer_rate), except ``reward`` which is 0 and
  ``done`` which stays True.
- ``max_lateral_deviation`` is 0.0 when there is no active step (horizon 0); ``min_clearance`` and
  ``min_ttc`` are +inf then (as when there is no valid obstacle).
- A path whose segments all have zero length has no tangent; this reference then uses t_j = (0, 0).
- Unknown parameter names raise ``KeyError`` (so that a typo cannot silently fall back to a default).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["DEFAULT_PARAMS", "free_sectors", "simulate", "step_reward", "wrap"]

DEFAULT_PARAMS = {
    "vehicle": {
        "wheelbase": 2.7,  # m
        "radius": 1.0,  # m
        "max_steer": 0.5,  # rad
        "max_speed": 15.0,  # m/s
        "max_accel": 4.0,  # m/s^2
        "max_steer_rate": 1.0,  # rad/s
    },
    "tracking": {
        "k": 4.0,  # 1/s, heading gain (eq 6)
        "alpha": 0.02,  # 1/m, sub-target slow-down (eq 3)
        "nominal_speed": 12.0,  # m/s, v_n
        "speed_gain": 1.5,  # 1/s, k_v (eq 7)
        "accel_gain": 2.0,  # 1/s, k_a
        "steer_gain": 10.0,  # 1/s, k_d
        "min_steer_speed": 1.0,  # m/s, v_min
        "d_rho": 10.0,  # m (eq 1)
        "d_theta": 0.5,  # rad (eq 2)
    },
    "planner": {
        "k1": 5.0,
        "k2": 2.0,
        "k3": 2.0,
        "theta_min": 0.05,  # rad
        "theta_mid": 0.6,  # rad
        "safety_margin": 1.0,  # m
        "sensing_range": 30.0,  # m
        "fov": math.pi,  # rad, full width centred on the heading
        "prediction_horizon": 3.0,  # s
        "side_bias": 1e-3,
    },
    "reward": {
        "r_goal": 15.0,
        "r_collision": -15.0,
        "r_time": -0.01,
        "eta": -2.0,
        "beta": -0.2,
        "goal_radius": 0.3,  # m
        "angle_threshold": 0.9,  # rad
        "collision_margin": 0.0,  # m
        "finish_half_width": 3.5,  # m
    },
}

_TWO_PI = 2.0 * math.pi


# ----------------------------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------------------------
def wrap(x):
    """wrap(x) = x - 2 pi round(x / 2 pi), round half to even (np.round); range [-pi, pi]."""
    return x - _TWO_PI * np.round(np.asarray(x, dtype=np.float64) / _TWO_PI)


def _delta(a, b):
    """Delta(a, b) = |wrap(a - b)|, the smallest absolute angle between two directions."""
    return np.abs(wrap(np.asarray(a, dtype=np.float64) - b))


def _norm(v):
    v = np.asarray(v, dtype=np.float64)
    return np.sqrt(np.sum(v * v, axis=-1))


def _merge_params(params):
    """Nested dict of floats: DEFAULT_PARAMS overridden by ``params`` (missing entries -> defaults)."""
    merged = {group: dict(values) for group, values in DEFAULT_PARAMS.items()}
    for group, values in (params or {}).items():
        if group not in merged:
            raise KeyError(f"unknown parameter group {group!r}")
        for name, value in values.items():
            if name not in merged[group]:
                raise KeyError(f"unknown parameter {group}.{name}")
            merged[group][name] = value
    return {g: {k: float(v) for k, v in vals.items()} for g, vals in merged.items()}


class _Path:
    """Arc-length parametrised polyline (spec "Inputs")."""

    def __init__(self, points):
        p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        if p.shape[0] < 2:
            raise ValueError("path_points needs at least 2 points")
        seg = p[1:] - p[:-1]
        lengths = _norm(seg)
        self.points = p
        self.cum = np.concatenate([[0.0], np.cumsum(lengths)])  # c_0 = 0, c_k = c_{k-1} + |p_k - p_{k-1}|
        self.length = float(self.cum[-1])
        nonzero = lengths > 0.0
        tangents = np.zeros_like(seg)
        tangents[nonzero] = seg[nonzero] / lengths[nonzero, None]
        for j in np.flatnonzero(~nonzero):
            earlier = np.flatnonzero(nonzero[:j])
            later = np.flatnonzero(nonzero[j + 1 :])
            if earlier.size:
                tangents[j] = tangents[earlier[-1]]
            elif later.size:
                tangents[j] = tangents[j + 1 + later[0]]
        self.tangents = tangents
        self.goal = p[-1].copy()
        self.goal_direction = tangents[-1].copy()

    def at(self, s):
        """(P(s), P'(s)): s >= 0 (no upper clip: the run-out); j = clip(searchsorted(c, s, "right") - 1, 0, M-2)."""
        s = max(float(s), 0.0)
        m = self.points.shape[0]
        j = int(np.clip(np.searchsorted(self.cum, s, side="right") - 1, 0, m - 2))
        t = self.tangents[j]
        return self.points[j] + (s - self.cum[j]) * t, t

    def distance(self, q):
        """Distance from q to the polyline: min over segments of the point-to-segment distance."""
        a, b = self.points[:-1], self.points[1:]
        ab = b - a
        ab2 = np.sum(ab * ab, axis=1)
        safe = np.where(ab2 > 0.0, ab2, 1.0)
        lam = np.where(ab2 > 0.0, np.clip(np.sum((q - a) * ab, axis=1) / safe, 0.0, 1.0), 0.0)
        to_goal = q - self.goal
        ray = to_goal - max(float(to_goal @ self.goal_direction), 0.0) * self.goal_direction
        return min(float(np.min(_norm(q - (a + lam[:, None] * ab)))), float(_norm(ray)))


def _obstacles(position, velocity, radius, valid):
    q = np.asarray(position, dtype=np.float64).reshape(-1, 2)
    u = np.asarray(velocity, dtype=np.float64).reshape(-1, 2)
    r = np.asarray(radius, dtype=np.float64).reshape(-1)
    ok = np.asarray(valid, dtype=bool).reshape(-1)
    if not (q.shape[0] == u.shape[0] == r.shape[0] == ok.shape[0]):
        raise ValueError("obstacle arrays disagree on N")
    return q, u, r, ok


# ----------------------------------------------------------------------------------------------
# spec step 2: the planner
# ----------------------------------------------------------------------------------------------
def _planner(p, theta, v, q, u, r, valid, phi_t, phi_prev, prm, candidates):
    veh, pl = prm["vehicle"], prm["planner"]
    if candidates not in ("nearest", "all"):
        raise ValueError(f"candidates must be 'nearest' or 'all', not {candidates!r}")
    r_v = veh["radius"]
    with np.errstate(all="ignore"):  # padding rows may hold anything; they are masked below
        # 2.a per-obstacle blocked interval, obstacle seen at its predicted position
        e = q - p
        d_now = _norm(e)
        sensed = valid & (d_now - r <= pl["sensing_range"])
        tau = np.minimum(
            np.maximum(d_now - r - r_v, 0.0) / max(v, prm["tracking"]["min_steer_speed"]),
            pl["prediction_horizon"],
        )
        eh = q + tau[:, None] * u - p
        d = _norm(eh)
        big_r = r + r_v + pl["safety_margin"]
        beta = np.where(d > 1e-9, wrap(np.arctan2(eh[:, 1], eh[:, 0]) - theta), 0.0)
        gamma = np.where(big_r < d, np.arcsin(np.where(big_r < d, big_r / d, 0.0)), math.pi / 2)
        lo, hi = beta - gamma, beta + gamma
        # 2.b originals first, then copies shifted by -2 pi sign(beta)
        shift = -_TWO_PI * np.sign(beta)
        lo2 = np.concatenate([lo, lo + shift])
        hi2 = np.concatenate([hi, hi + shift])
        sensed2 = np.concatenate([sensed, sensed])
        # 2.c clip to the field of view; inactive intervals collapse to -W
        w_half = pl["fov"] / 2.0
        lo_c = np.maximum(lo2, -w_half)
        hi_c = np.minimum(hi2, w_half)
        active = sensed2 & (lo_c < hi_c)
        lo_c = np.where(active, lo_c, -w_half)
        hi_c = np.where(active, hi_c, -w_half)
    # 2.d sort by lo', running max of hi', gaps between them
    order = np.argsort(lo_c, kind="stable")
    lo_s, hi_s = lo_c[order], hi_c[order]
    run_max = np.maximum.accumulate(np.maximum(hi_s, -w_half))  # M_k
    a = np.concatenate([[-w_half], run_max])  # right boundaries theta_r, a_k = M_{k-1}
    b = np.concatenate([lo_s, [w_half]])  # left boundaries theta_l
    width = b - a
    # 2.e classify
    free = width > pl["theta_min"]
    narrow = free & (width < pl["theta_mid"])
    wide = free & (width >= pl["theta_mid"])
    # 2.f sub-target direction in the vehicle frame
    t = float(wrap(phi_t - theta))
    target_free = bool(np.any(free & (a <= t) & (t <= b)))
    # 2.g selection
    if candidates == "all":
        selected = free.copy()
    else:
        dl = np.where(free & (b >= t), np.maximum(a - t, 0.0), np.inf)
        dr = np.where(free & (a <= t), np.maximum(t - b, 0.0), np.inf)
        # every gap at the minimum distance on each side (several only for duplicated gaps)
        selected = (np.isfinite(dl) & (dl == np.min(dl))) | (np.isfinite(dr) & (dr == np.min(dr)))
    # 2.h gap-major candidate list [midline, a_k, b_k] per gap, then the target direction
    cand = np.concatenate([np.stack([(a + b) / 2.0, a, b], axis=1).reshape(-1), [t]])
    cand_ok = np.concatenate(
        [np.stack([narrow & selected, wide & selected, wide & selected], axis=1).reshape(-1), [target_free]]
    )
    # 2.i cost (eq 20 plus the side-bias tie-break)
    c_w = theta + cand
    cost = (
        pl["k1"] * _delta(c_w, phi_t)
        + pl["k2"] * _delta(c_w, phi_prev)
        + pl["k3"] * _delta(c_w, theta)
        - pl["side_bias"] * cand
    )
    cost = np.where(cand_ok, cost, np.inf)
    has = bool(np.any(cand_ok))
    # the leftmost (largest) angle among exact ties of the minimum cost
    best = float(np.max(cand[cost == np.min(cost)])) if has else 0.0
    direction = float(wrap(theta + best)) if has else float(phi_prev)
    return {
        "direction": direction,
        "has_candidate": has,
        "gaps": (a, b),
        "candidates": cand,
        "candidate_valid": cand_ok,
        "costs": cost,
    }


def free_sectors(
    position,
    heading,
    speed,
    obstacle_position,
    obstacle_velocity,
    obstacle_radius,
    obstacle_valid,
    target_direction,
    previous_direction,
    params=None,
    candidates="nearest",
):
    """The planner of spec step 2 (paper eq 18-20) on its own.

    Args:
      position: (2,) vehicle position p.  heading: theta (unwrapped is fine).  speed: v.
      obstacle_*: (N, 2), (N, 2), (N,), (N,) bool, positions at which the obstacles are seen now.
      target_direction: phi_T (world frame, the sub-target direction phi_d of spec step 1).
      previous_direction: phi_prev.
      params: nested dict like DEFAULT_PARAMS.  candidates: "nearest" (spec 2.g) or "all".

    Returns dict with
      direction: phi_s (spec 2.i), has_candidate: bool,
      gaps: (a, b), the (2N+1,) right / left boundaries of every gap (vehicle frame, spec 2.d),
      candidates: (3(2N+1)+1,) candidate angles (vehicle frame, spec 2.h), candidate_valid: bool mask,
      costs: (3(2N+1)+1,) costs, +inf for invalid candidates (spec 2.i).
    """
    q, u, r, ok = _obstacles(obstacle_position, obstacle_velocity, obstacle_radius, obstacle_valid)
    p = np.asarray(position, dtype=np.float64).reshape(2)
    return _planner(
        p,
        float(heading),
        float(speed),
        q,
        u,
        r,
        ok,
        float(target_direction),
        float(previous_direction),
        _merge_params(params),
        candidates,
    )


# ----------------------------------------------------------------------------------------------
# spec step 10: reward
# ----------------------------------------------------------------------------------------------
def _goal_bearing(to_goal, heading):
    """wrap(atan2(g - p) - theta), or 0 when |g - p|^2 <= 1e-12."""
    if float(to_goal @ to_goal) <= 1e-12:
        return 0.0
    return float(wrap(math.atan2(to_goal[1], to_goal[0]) - heading))


def step_reward(prev_position, position, prev_heading, heading, goal, clearance, reward_params, goal_direction=None):
    """Reward of one step (spec step 10, paper eq 12-17).

    Args:
      prev_position p, position p' ((2,) each), prev_heading theta, heading theta', goal g (2,),
      clearance: min over valid obstacles of |q' - p'| - r_i - r_v (+inf if none),
      reward_params: dict like DEFAULT_PARAMS["reward"] (missing entries -> defaults).
      goal_direction: t_g (2,), the path's final tangent, for the finish-line test (None: no finish line).

    Returns dict of floats goal, collision, time, distance, angle, total and the bool reached.
    """
    rp = _merge_params({"reward": dict(reward_params or {})})["reward"]
    p = np.asarray(prev_position, dtype=np.float64).reshape(2)
    p1 = np.asarray(position, dtype=np.float64).reshape(2)
    g = np.asarray(goal, dtype=np.float64).reshape(2)
    theta, theta1, clearance = float(prev_heading), float(heading), float(clearance)
    dist_prev, dist = float(_norm(p - g)), float(_norm(p1 - g))
    seg = p1 - p
    seg2 = float(seg @ seg)
    lam = min(max(float((g - p) @ seg) / seg2, 0.0), 1.0) if seg2 > 1e-12 else 0.0
    reached = bool(float(_norm(g - (p + lam * seg))) < rp["goal_radius"])
    if goal_direction is not None and not reached:
        t_g = np.asarray(goal_direction, dtype=np.float64).reshape(2)
        a, a1 = float((p - g) @ t_g), float((p1 - g) @ t_g)
        if a < 0.0 <= a1:
            c = p + (a / (a - a1)) * seg - g
            reached = abs(float(c[0] * t_g[1] - c[1] * t_g[0])) < rp["finish_half_width"]
    r_goal = rp["r_goal"] if reached else 0.0
    r_coll = rp["r_collision"] if clearance < rp["collision_margin"] else 0.0
    r_time = rp["r_time"] if not reached else 0.0
    r_dist = rp["eta"] * (dist - dist_prev) if not reached else 0.0
    ang_prev = _goal_bearing(g - p, theta)
    ang = _goal_bearing(g - p1, theta1)
    change = abs(float(wrap(ang - ang_prev)))
    r_ang = rp["beta"] * change if (change > rp["angle_threshold"] and not reached) else 0.0
    total = r_goal + r_coll + r_time + r_dist + r_ang
    return {
        "goal": r_goal,
        "collision": r_coll,
        "time": r_time,
        "distance": r_dist,
        "angle": r_ang,
        "total": total,
        "reached": reached,
    }


# ----------------------------------------------------------------------------------------------
# the closed loop
# ----------------------------------------------------------------------------------------------
def _ttc(e, w, big_r):
    """Time to collision of discs (spec metric min_ttc), vectorised over obstacles."""
    cc = np.sum(e * e, axis=1) - big_r**2
    b = np.sum(e * w, axis=1)
    aa = np.sum(w * w, axis=1)
    disc = b * b - aa * cc
    never = (b >= 0.0) | (aa < 1e-12) | (disc < 0.0)
    with np.errstate(all="ignore"):
        hit = (-b - np.sqrt(np.maximum(disc, 0.0))) / np.where(never, 1.0, aa)
    return np.where(cc <= 0.0, 0.0, np.where(never, np.inf, hit))


def simulate(
    path_points,
    obstacle_position,
    obstacle_velocity,
    obstacle_radius,
    obstacle_valid,
    initial_state,
    s0,
    params=None,
    *,
    dt=0.05,
    horizon=400,
    candidates="nearest",
    avoid_tolerance=0.02,
    reversal_deadband=0.02,
):
    """Roll the closed loop of the spec out for ``horizon`` steps of ``dt`` (spec "One step", 1-11).

    Args:
      path_points: (M, 2), M >= 2, the global path; its last point is the goal.
      obstacle_position, obstacle_velocity: (N, 2); obstacle_radius: (N,); obstacle_valid: (N,) bool
        (invalid rows are padding and influence nothing).
      initial_state: dict with x, y, heading, speed, steer.  s0: initial sub-target arc length.
      params: nested dict like DEFAULT_PARAMS (missing entries -> defaults).
      dt, horizon, candidates ("nearest" | "all"), avoid_tolerance, reversal_deadband: configuration.

    Returns (trajectory, metrics).  trajectory holds the POST-step values, one row per step (rows
    repeat the frozen state once done): x, y, heading, speed, steer, subtarget_s, direction (phi_s),
    has_candidate, accel, steer_rate (clipped controls), reward (0 after done), obstacle_position
    (H, N, 2), done.  metrics is a dict of python scalars (see the spec's "Metrics").
    """
    prm = _merge_params(params)
    veh, trk, pl = prm["vehicle"], prm["tracking"], prm["planner"]
    path = _Path(path_points)
    goal = path.goal
    q, u, r, ok = _obstacles(obstacle_position, obstacle_velocity, obstacle_radius, obstacle_valid)
    n_obs = r.shape[0]
    r_v, l_w = veh["radius"], veh["wheelbase"]
    dt, horizon = float(dt), int(horizon)

    # loop state
    x, y = float(initial_state["x"]), float(initial_state["y"])
    theta, v = float(initial_state["heading"]), float(initial_state["speed"])
    delta, s = float(initial_state["steer"]), float(s0)
    phi_prev = theta
    done = False

    # metric accumulators
    steps = 0
    success = collision = False
    time_to_goal = math.nan
    path_length = 0.0
    min_clearance = min_ttc = math.inf
    first_threat_time = reaction_time = math.nan
    maneuvers = reversals = last_side = 0
    avoiding_prev = False
    jerk_sum, jerk_count, a_prev = 0.0, 0, None
    max_lat = 0.0
    sums = {"total": 0.0, "goal": 0.0, "collision": 0.0, "time": 0.0, "distance": 0.0, "angle": 0.0}
    n_eq1 = n_eq2 = 0

    rows = {
        key: []
        for key in (
            "x",
            "y",
            "heading",
            "speed",
            "steer",
            "subtarget_s",
            "direction",
            "has_candidate",
            "accel",
            "steer_rate",
            "reward",
            "obstacle_position",
            "done",
        )
    }
    last = None
    for n in range(horizon):
        if done:  # frozen: nothing changes, no reward, no metric update
            for key, value in last.items():
                rows[key].append(value)
            rows["reward"][-1] = 0.0
            continue
        t_n = n * dt
        p = np.array([x, y])

        # 1. sub-target
        sub, tangent = path.at(s)
        rel = sub - p
        rho2 = float(rel @ rel)
        rho = math.sqrt(rho2)
        phi_d = math.atan2(rel[1], rel[0]) if rho2 > 1e-12 else theta
        s_dot = trk["nominal_speed"] * math.exp(-trk["alpha"] * rho)
        rel_dot = s_dot * tangent - v * np.array([math.cos(theta), math.sin(theta)])
        phi_d_dot = (rel[0] * rel_dot[1] - rel[1] * rel_dot[0]) / max(rho2, 0.25)

        # 2. planner at the obstacles' current positions
        plan = _planner(p, theta, v, q, u, r, ok, phi_d, phi_prev, prm, candidates)
        phi_s, has = plan["direction"], plan["has_candidate"]

        # 3. tracking law (eq 6-7)
        dphi = float(wrap(phi_s - theta))
        omega_ref = trk["k"] * dphi + phi_d_dot
        v_ref = min(max(trk["speed_gain"] * rho * math.cos(dphi), 0.0), veh["max_speed"]) if has else 0.0

        # 4. low-level mapping
        a_cmd = trk["accel_gain"] * (v_ref - v)
        delta_ref = math.atan(omega_ref * l_w / max(v, trk["min_steer_speed"]))
        delta_ref = min(max(delta_ref, -veh["max_steer"]), veh["max_steer"])
        omega_cmd = trk["steer_gain"] * (delta_ref - delta)

        # 5. bicycle, forward Euler from the old state
        acc = min(max(a_cmd, -veh["max_accel"]), veh["max_accel"])
        rate = min(max(omega_cmd, -veh["max_steer_rate"]), veh["max_steer_rate"])
        x1 = x + dt * v * math.cos(theta)
        y1 = y + dt * v * math.sin(theta)
        theta1 = theta + dt * v * math.tan(delta) / l_w
        v1 = min(max(v + dt * acc, 0.0), veh["max_speed"])
        delta1 = min(max(delta + dt * rate, -veh["max_steer"]), veh["max_steer"])
        p1 = np.array([x1, y1])

        # 6. obstacles; 7. sub-target; 8. previous direction
        q1 = q + dt * u
        s1 = s + dt * s_dot

        # 9. clearance after the step
        with np.errstate(all="ignore"):
            gaps_now = np.where(ok, _norm(q1 - p1) - r - r_v, np.inf)
        clearance = float(np.min(gaps_now)) if n_obs else math.inf

        # 10. reward; 11. termination
        rew = step_reward(p, p1, theta, theta1, goal, clearance, prm["reward"], goal_direction=path.goal_direction)
        reached = rew["reached"]
        collided = clearance < 0.0

        # metrics (this is an active step)
        steps += 1
        if reached and not collided:
            success, time_to_goal = True, (n + 1) * dt
        collision = collision or collided
        path_length += float(_norm(p1 - p))
        min_clearance = min(min_clearance, clearance)
        if n_obs:
            w_v = v1 * np.array([math.cos(theta1), math.sin(theta1)])
            with np.errstate(all="ignore"):
                ttc = np.where(ok, _ttc(q1 - p1, u - w_v, r + r_v), np.inf)
            min_ttc = min(min_ttc, float(np.min(ttc)))
        # threat: a collision course with a vehicle driving straight at the sub-target (pre-step state)
        v_c = max(v, trk["min_steer_speed"])
        w_c = v_c * np.array([math.cos(phi_d), math.sin(phi_d)])
        with np.errstate(all="ignore"):
            e = q - p
            course = _ttc(e, u - w_c, r + r_v) <= pl["sensing_range"] / v_c
            threat = bool(np.any(ok & (_norm(e) - r <= pl["sensing_range"]) & course))
        avoiding = (not has) or float(_delta(phi_s, phi_d)) > avoid_tolerance
        if threat and math.isnan(first_threat_time):
            first_threat_time = t_n
        if not math.isnan(first_threat_time) and math.isnan(reaction_time) and avoiding:
            reaction_time = t_n - first_threat_time
        if avoiding and not avoiding_prev and not threat:
            maneuvers += 1
        avoiding_prev = avoiding
        side = 1 if delta1 > reversal_deadband else (-1 if delta1 < -reversal_deadband else 0)
        if side != 0:
            if last_side != 0 and side != last_side:
                reversals += 1
            last_side = side
        a_lat = v1 * v1 * math.tan(delta1) / l_w
        if a_prev is not None:
            jerk_sum += ((acc - a_prev[0]) / dt) ** 2 + ((a_lat - a_prev[1]) / dt) ** 2
            jerk_count += 1
        a_prev = (acc, a_lat)
        max_lat = max(max_lat, path.distance(p1))
        for key in sums:
            sums[key] += rew[key]
        n_eq1 += rho < trk["d_rho"]
        n_eq2 += abs(float(wrap(theta - phi_d))) <= trk["d_theta"]

        # commit the new state
        x, y, theta, v, delta, s, q, phi_prev = x1, y1, theta1, v1, delta1, s1, q1, phi_s
        done = reached or collided
        last = {
            "x": x,
            "y": y,
            "heading": theta,
            "speed": v,
            "steer": delta,
            "subtarget_s": s,
            "direction": phi_s,
            "has_candidate": has,
            "accel": acc,
            "steer_rate": rate,
            "reward": rew["total"],
            "obstacle_position": q.copy(),
            "done": done,
        }
        for key, value in last.items():
            rows[key].append(value)

    bool_keys = ("has_candidate", "done")
    trajectory = {
        key: (np.array(vals, dtype=bool) if key in bool_keys else np.array(vals, dtype=np.float64))
        for key, vals in rows.items()
        if key != "obstacle_position"
    }
    trajectory["obstacle_position"] = np.array(rows["obstacle_position"], dtype=np.float64).reshape(
        horizon, n_obs, 2
    )
    metrics = {
        "steps": int(steps),
        "success": bool(success),
        "collision": bool(collision),
        "timeout": bool(not success and not collision),
        "time_to_goal": float(time_to_goal),
        "path_length": float(path_length),
        "min_clearance": float(min_clearance),
        "min_ttc": float(min_ttc),
        "steering_reversals": int(reversals),
        "maneuvers_without_threat": int(maneuvers),
        "first_threat_time": float(first_threat_time),
        "reaction_time": float(reaction_time),
        "rms_jerk": float(math.sqrt(jerk_sum / max(jerk_count, 1))),
        "max_lateral_deviation": float(max_lat),
        "return": float(sums["total"]),
        "reward_goal": float(sums["goal"]),
        "reward_collision": float(sums["collision"]),
        "reward_time": float(sums["time"]),
        "reward_distance": float(sums["distance"]),
        "reward_angle": float(sums["angle"]),
        "share_eq1": float(n_eq1 / max(steps, 1)),
        "share_eq2": float(n_eq2 / max(steps, 1)),
    }
    return trajectory, metrics
