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
- ``signed_edge_distance(...)``: the signed edge distance e(p) of the spec's "Road edges" section.
- ``edge_intervals(...)``: each road side's blocked interval of the spec's "Road edges", free sectors 1-3.
- ``dwa_samples(...)``: every DWA sample's prediction, clearances and score, and the decision, with or without
  road edges (the spec's "Road edges", DWA).
- ``apf_planner(...)``: the APF planner of the spec's "APF planner" section (A1-A5), with the road's additions
  of "Road edges", APF (edge repulsion, A2', A6-A8) when edges are given.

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

Readings of the "Road edges" section:
- ``edge_start = edge_end = edge_valid = None`` (no road) gives exactly the output of the reference
  without edges (the same trajectory and the same metric keys).  When edge arrays are given, the metrics
  gain off_road, min_edge_clearance and time_off_road; when none of their segments is valid, the road is
  skipped as the spec says (no edge rows in the planner, e = +inf, so off_road False, min_edge_clearance
  +inf, time_off_road 0) and everything else is as without edges.
- The look-ahead's a_max is vehicle.max_accel; v is the pre-step speed the planner sees (spec 2).
- A valid segment is "active" after the clipping of free sectors 1 iff the quadratic has real roots
  (discriminant >= 0, so t1 <= t2) and max(t1, 0) <= min(t2, 1) (a touching, one-point clip is kept); a
  zero-length segment (u.u < 1e-12) is active iff |a - p| <= Lh, with a' = b' = a.
- "nearest point" of a clipped segment is the spec's segment geometry (t = clip(...), t = 0 when
  u'.u' < 1e-12) applied to a' -> b'; "the side's active segment nearest to p" is the first on ties.
  Bearings of the end points use the same 1e-9 guard as beta_n (it cannot trigger: d_e >= |q - p| > R).
- The side's row enters spec 2.a-2.c with beta = centre = (low_s + high_s)/2 (not wrapped: wrapping it
  would only swap which of the two copies of 2.b is the "original"), lo = centre - half, hi = centre +
  half, sensed = the side has an active segment.  Rows are ordered obstacles, left side, right side,
  then the 2.b copies in the same order.  A side without an active segment returns (0.0, 0.0, False)
  from ``edge_intervals``; its row is then inactive (lo' = hi' = -W) and changes no gap.
- The r_off_road term is paid at every active step with off_now, in both road_departure modes (in record
  mode too), and is summed into reward_collision (it is part of eq 14's term).  It is added even at a
  step that also reaches the goal; the goal term is unchanged by off_now.
- terminate: off_road = the ending step has off_now and not collided (a step both collided and off the
  road counts as a collision only: "exactly one of" the four outcomes); timeout = none of success,
  collision, off_road.  record: off_road = any off_now; timeout = not success and not collision (the
  base definition; an off-road episode that neither reached nor collided is also a timeout).
- time_off_road is dt times the integer count of off-road active steps.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "DEFAULT_PARAMS",
    "DWA_PARAMS",
    "apf_planner",
    "dwa_samples",
    "edge_intervals",
    "free_sectors",
    "signed_edge_distance",
    "simulate",
    "step_reward",
    "wrap",
]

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
        "edge_margin": 0.25,  # m, R = r_v + edge_margin for the road edges' blocked intervals
        "edge_preview": 1.0,  # s, Lh = min(v * edge_preview + edge_lookahead, sensing_range)
        "edge_lookahead": 2.0,  # m
        "stop_buffer": 2.0,  # m, closed road ahead: v_ref <= sqrt(2 a_max max(D - r_v - stop_buffer, 0))
        "lane_width": 3.5,  # m, spec "Lanes and gaps": the ego lane, measured from the right edge
        "gap_range": 100.0,  # m, oncoming cars within this surface distance count for gap acceptance
        "gap_margin": 10.0,  # s, time to spare before an oncoming car arrives
        "pass_accel": 2.0,  # m/s^2, acceleration assumed while passing
        "pass_return": 8.0,  # m, back in the lane this far past the blocking obstacle
        "follow_buffer": 3.0,  # m, car following: gap kept behind a car ahead in the lane
        "wait_buffer": 8.0,  # m, kept to its lane: the closed-road cap's buffer
        "follow_decel": 2.0,  # m/s^2, car following and the kept lane's closed-road cap brake at this
        "passage_slack": 0.5,  # m, closed road ahead: passages narrower than the corridor plus this close it
        "squeeze_range": 20.0,  # m, spec "Squeezing past": a squeezable parked obstacle this near ahead
        "squeeze_clearance": 0.15,  # m, its passage leaves at least this on each side of the vehicle
        "squeeze_preview": 4.0,  # m, the pass line is aimed at at least this far ahead
        "squeeze_aim": 1.0,  # m, approaching, the pass line is aimed at this far before the obstacle
        "squeeze_speed": 9.0,  # m/s, the speed cap while squeezing
    },
    "apf": {
        "attraction_gain": 1.0,
        "repulsion_gain": 300.0,  # m
        "influence_distance": 20.0,  # m
        "vortex_gain": 2.0,
        "smoothing": 0.5,
        "edge_gain": 0.5,  # m
        "edge_influence": 1.0,  # m
        "edge_preview": 1.0,  # s, reaction time of the turning envelope (road only)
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
        "r_off_road": -15.0,  # added to eq 14's term at a step that ends off the road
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
    """|v| over the last axis (length 2): sqrt(v_x^2 + v_y^2), written out (np.sum on two numbers is the same sum,
    only slower)."""
    v = np.asarray(v, dtype=np.float64)
    x, y = v[..., 0], v[..., 1]
    return np.sqrt(x * x + y * y)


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


class _Lanes:
    """Lane traffic (spec "Lane traffic"): row i with follows_i drives along its lane polyline at a signed speed."""

    def __init__(self, points, start, speed, follows):
        points = np.asarray(points, dtype=np.float64)
        self.follows = np.asarray(follows, dtype=bool).reshape(-1)
        self.lanes = [_Path(points[i]) for i in range(points.shape[0])]
        self.start = np.asarray(start, dtype=np.float64).reshape(-1)
        self.speed = np.asarray(speed, dtype=np.float64).reshape(-1)

    def apply(self, q, u, t):
        """(q, u) with the following rows replaced by their lane position and velocity at time t."""
        q, u = q.copy(), u.copy()
        for i in np.flatnonzero(self.follows):
            lane = self.lanes[i]
            sigma = self.start[i] + self.speed[i] * t
            # no clip of sigma: straight on along the first / last tangent beyond either end
            j = int(np.clip(np.searchsorted(lane.cum, sigma, side="right") - 1, 0, lane.points.shape[0] - 2))
            tangent = lane.tangents[j]
            q[i] = lane.points[j] + (sigma - lane.cum[j]) * tangent
            u[i] = self.speed[i] * tangent
        return q, u


def _obstacles(position, velocity, radius, valid):
    q = np.asarray(position, dtype=np.float64).reshape(-1, 2)
    u = np.asarray(velocity, dtype=np.float64).reshape(-1, 2)
    r = np.asarray(radius, dtype=np.float64).reshape(-1)
    ok = np.asarray(valid, dtype=bool).reshape(-1)
    if not (q.shape[0] == u.shape[0] == r.shape[0] == ok.shape[0]):
        raise ValueError("obstacle arrays disagree on N")
    return q, u, r, ok


# ----------------------------------------------------------------------------------------------
# spec "Road edges": geometry, signed distance, blocked intervals
# ----------------------------------------------------------------------------------------------
_SIGMA = (-1.0, 1.0)  # orientation sign: side 0 is the LEFT edge (road on its right), side 1 the RIGHT edge


def _edges(edge_start, edge_end, edge_valid):
    """(a, b, ok): (2, K, 2), (2, K, 2), (2, K) bool, or None when no edge arrays are given."""
    given = [value is not None for value in (edge_start, edge_end, edge_valid)]
    if not any(given):
        return None
    if not all(given):
        raise ValueError("edge_start, edge_end and edge_valid must be given together")
    a = np.asarray(edge_start, dtype=np.float64)
    b = np.asarray(edge_end, dtype=np.float64)
    ok = np.asarray(edge_valid, dtype=bool)
    if a.ndim != 3 or a.shape[0] != 2 or a.shape[2] != 2 or b.shape != a.shape or ok.shape != a.shape[:2]:
        raise ValueError(f"edges must be (2, K, 2), (2, K, 2), (2, K); got {a.shape}, {b.shape}, {ok.shape}")
    return a, b, ok


def _segment_geometry(p, a, b):
    """Spec "Segment geometry for a point p", vectorised over segments: (t, q, dist_k, cross_k).

    u = b - a, t = clip(((p - a).u)/(u.u), 0, 1) (t = 0 when u.u < 1e-12), q = a + t u, dist_k = |p - q|,
    cross_k = u_x (p - a)_y - u_y (p - a)_x.
    """
    with np.errstate(all="ignore"):  # padding segments may hold anything; callers mask them
        u = b - a
        pa = p - a
        ux, uy, px, py = u[..., 0], u[..., 1], pa[..., 0], pa[..., 1]
        uu = ux * ux + uy * uy
        small = uu < 1e-12
        t = np.where(small, 0.0, np.clip((px * ux + py * uy) / np.where(small, 1.0, uu), 0.0, 1.0))
        q = a + t[..., None] * u
        dist = _norm(p - q)
        cross = ux * py - uy * px
    return t, q, dist, cross


def _signed_edge_distances(points, a, b, ok):
    """e(p) (spec "Road edges", signed edge distance) of each of the (M, 2) ``points``: (M,), the smaller of the
    two sides' signed distances (``_nearest_many``); +inf when no side has a valid segment."""
    e = _nearest_many(points, a, b, ok)[1]
    return np.minimum(e[:, 0], e[:, 1])


def _signed_edge_distance(p, a, b, ok):
    """e(p) of one (2,) point p (float)."""
    return float(_signed_edge_distances(np.reshape(p, (1, 2)), a, b, ok)[0])


def signed_edge_distance(p, edge_start, edge_end, edge_valid):
    """Signed edge distance e(p) of the spec's "Road edges" section.

    For each side s with a valid segment: the nearest valid segment k* (first on ties) gives e_s = +dist_k* when
    sigma_s * cross_k* >= 0 (p on the road's side of that edge), else -dist_k*; sigma_0 = -1 (left), sigma_1 = +1
    (right). e(p) = min over sides, +inf when no side has a valid segment. The edge clearance is e(p) - r_v.

    Args:
      p: (2,) point.  edge_start, edge_end: (2, K, 2) segment ends a_k -> b_k (driving direction);
      edge_valid: (2, K) bool (invalid segments are padding).
    """
    a, b, ok = _edges(edge_start, edge_end, edge_valid)
    return _signed_edge_distance(np.asarray(p, dtype=np.float64).reshape(2), a, b, ok)


def _bearing(offset, cos_h, sin_h):
    """Vehicle-frame bearing: atan2 of the offset rotated by -heading; 0 when |offset| < 1e-9."""
    x = cos_h * offset[..., 0] + sin_h * offset[..., 1]
    y = -sin_h * offset[..., 0] + cos_h * offset[..., 1]
    return np.where(_norm(offset) < 1e-9, 0.0, np.arctan2(y, x))


def _clip_to_disc(p, a, b, lh):
    """Spec "Road edges", free sectors 1: clip segments a -> b to the disc |x - p| <= Lh.

    With d = a - p, |d + t u|^2 = Lh^2 gives t1 <= t2; the clipped part is [max(t1, 0), min(t2, 1)] when it is not
    empty. A zero-length segment (u.u < 1e-12) stays (as a point) iff |d| <= Lh. Returns (a', b', active).
    """
    with np.errstate(all="ignore"):
        u = b - a
        d = a - p
        uu = np.sum(u * u, axis=-1)
        du = np.sum(d * u, axis=-1)
        dd = np.sum(d * d, axis=-1)
        small = uu < 1e-12
        disc = du * du - uu * (dd - lh * lh)
        root = np.sqrt(np.maximum(disc, 0.0))
        safe = np.where(small, 1.0, uu)
        t_lo = np.maximum((-du - root) / safe, 0.0)
        t_hi = np.minimum((-du + root) / safe, 1.0)
        active = np.where(small, np.sqrt(dd) <= lh, (disc >= 0.0) & (t_lo <= t_hi))
        t_lo = np.where(small, 0.0, t_lo)
        t_hi = np.where(small, 0.0, t_hi)
        return a + t_lo[..., None] * u, a + t_hi[..., None] * u, active


def _side_intervals(p, cos_h, sin_h, a, b, ok, lh, big_r):
    """Both sides' blocked intervals (spec "Road edges", free sectors 1-3), the (2, K) segments of both sides
    evaluated together: [(low_0, high_0, active_0), (low_1, high_1, active_1)], (0.0, 0.0, False) for a side with
    no active segment."""
    a1, b1, clipped = _clip_to_disc(p, a, b, lh)
    active = ok & clipped  # (2, K)
    any_active = np.any(active, axis=-1)
    if not np.any(any_active):
        return [(0.0, 0.0, False), (0.0, 0.0, False)]
    with np.errstate(all="ignore"):  # inactive rows may hold anything; they are masked below
        # 2. nearest point of the clipped segment, its bearing; a segment within R blocks a half plane
        _, q, dq, _ = _segment_geometry(p, a1, b1)
        beta_n = _bearing(q - p, cos_h, sin_h)
        ends = []
        for e in (a1, b1):
            offset = e - p
            d_e = _norm(offset)
            beta_e = wrap(_bearing(offset, cos_h, sin_h) - beta_n)
            gamma_e = np.where(
                d_e > big_r, np.arctan2(big_r, np.sqrt(np.maximum(d_e * d_e - big_r * big_r, 0.0))), math.pi / 2
            )
            ends.append((beta_e, gamma_e))
        inside = dq <= big_r
        lo = np.where(
            inside, beta_n - math.pi / 2, beta_n + np.minimum(ends[0][0] - ends[0][1], ends[1][0] - ends[1][1])
        )
        hi = np.where(
            inside, beta_n + math.pi / 2, beta_n + np.maximum(ends[0][0] + ends[0][1], ends[1][0] + ends[1][1])
        )
        # 3. each side's interval around the bearing of its nearest active segment (first on ties)
        k = np.argmin(np.where(active, dq, np.inf), axis=-1)  # (2,)
        beta_s = np.take_along_axis(beta_n, k[:, None], axis=-1)  # (2, 1)
        centre, half = (lo + hi) / 2.0, (hi - lo) / 2.0
        rel = wrap(centre - beta_s)
        low = beta_s[:, 0] + np.min(np.where(active, rel - half, np.inf), axis=-1)
        high = beta_s[:, 0] + np.max(np.where(active, rel + half, -np.inf), axis=-1)
    return [(float(low[s]), float(high[s]), True) if any_active[s] else (0.0, 0.0, False) for s in (0, 1)]


def _edge_intervals(p, theta, v, a, b, ok, prm):
    """Spec "Road edges", free sectors: both sides' (low, high, active), params already merged."""
    lh = min(
        v * prm["planner"]["edge_preview"] + prm["planner"]["edge_lookahead"], prm["planner"]["sensing_range"]
    )
    big_r = prm["vehicle"]["radius"] + prm["planner"]["edge_margin"]
    cos_h, sin_h = math.cos(theta), math.sin(theta)
    return _side_intervals(p, cos_h, sin_h, a, b, ok, lh, big_r)


def _nearest_many(points, a, b, ok):
    """Every side's nearest valid segment for each of the (M, 2) ``points`` at once: (k, e), both (M, 2) (point,
    side). k is the index of the side's nearest valid segment (first on ties; -1 for a side without one) and e
    = +dist_k when sigma_s * cross_k >= 0 (the point on the road's side of that edge), else -dist_k; +inf for a
    side without a valid segment. The geometry is evaluated on the (M, 2, K) grid of points x sides x segments."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if a.shape[1] == 0:  # no segment at all (argmin needs one): both sides without a valid segment
        return np.full((points.shape[0], 2), -1), np.full((points.shape[0], 2), np.inf)
    _, _, dist, cross = _segment_geometry(points[:, None, None, :], a, b)  # (M, 2, K) each
    k = np.argmin(np.where(ok, dist, np.inf), axis=-1)  # (M, 2), the first on ties
    d_k = np.take_along_axis(dist, k[..., None], axis=-1)[..., 0]
    c_k = np.take_along_axis(cross, k[..., None], axis=-1)[..., 0]
    e = np.where(np.array(_SIGMA) * c_k >= 0.0, d_k, -d_k)
    has = np.any(ok, axis=-1)  # (2,)
    return np.where(has, k, -1), np.where(has, e, np.inf)


def _nearest_per_side(p, a, b, ok):
    """For each side: index of its nearest valid segment (first on ties) and its signed distance, or (None, inf)."""
    k, e = _nearest_many(np.reshape(p, (1, 2)), a, b, ok)
    return [(None, math.inf) if k[0, side] < 0 else (int(k[0, side]), float(e[0, side])) for side in range(2)]


def _target_reachable(t, p, theta, v, obstacle_rows, road, prm):
    """Spec "Road edges", free sectors 7: the sub-target direction t (vehicle frame) is free when it lies in the
    view and in no sensed obstacle row (after step 6, with its +-2 pi copies; a row whose enlarged disc begins beyond
    rho by more than the braking distance to its speed, before step 6) nor in a side's row computed with the
    look-ahead min(Lh, rho)."""
    pl = prm["planner"]
    if abs(t) > pl["fov"] / 2.0:
        return False
    a, b, ok, rho = road
    lh = min(v * pl["edge_preview"] + pl["edge_lookahead"], pl["sensing_range"], rho)
    big_r = prm["vehicle"]["radius"] + pl["edge_margin"]
    cos_h, sin_h = math.cos(theta), math.sin(theta)
    widened_low, widened_high, on_rows, disc_low, disc_high, reach, braking = obstacle_rows
    beyond = reach - rho > braking
    lows = list(np.where(beyond, disc_low, widened_low))
    highs = list(np.where(beyond, disc_high, widened_high))
    sensed = list(on_rows)
    for low, high, active in _side_intervals(p, cos_h, sin_h, a, b, ok, lh, big_r):
        lows.append(low)
        highs.append(high)
        sensed.append(active)
    for low, high, on in zip(lows, highs, sensed, strict=True):
        if on and any(low <= angle <= high for angle in (t, t + _TWO_PI, t - _TWO_PI)):
            return False
    return True


def _road_direction(p, a, b, ok, fallback):
    """Spec "Road edges": the no-candidate direction, the atan2 of the sum over sides of the mean unit direction
    (b - a)/|b - a| of the side's valid segments within 1e-6 m of its smallest distance; ``fallback`` (phi_prev)
    when that sum is (numerically) zero."""
    _, _, dist, _ = _segment_geometry(p, a, b)
    total = np.zeros(2)
    for side in range(2):
        if not np.any(ok[side]):
            continue
        d = np.where(ok[side], dist[side], np.inf)
        near = ok[side] & (d <= d.min() + 1e-6)
        seg = b[side, near] - a[side, near]
        total += np.mean(seg / np.maximum(np.hypot(seg[:, 0], seg[:, 1]), 1e-9)[:, None], axis=0)
    if total @ total <= 1e-12:
        return float(fallback)
    return float(math.atan2(total[1], total[0]))

def _sensed_prediction(p, v, q_i, u_i, r_i, valid_i, prm):
    """Step 2.a for one row: its position predicted at the time to reach it (eq 10), or None when it is not sensed
    (invalid, or its surface beyond the sensing range)."""
    pl = prm["planner"]
    if not valid_i:
        return None
    d_now = float(np.hypot(*(q_i - p)))
    if d_now - r_i > pl["sensing_range"]:
        return None
    tau = min(max(d_now - r_i - prm["vehicle"]["radius"], 0.0) / max(v, prm["tracking"]["min_steer_speed"]),
              pl["prediction_horizon"])
    return q_i + tau * u_i


def _closed_road_speed(p, theta, v, q, u, r, valid, a, b, ok, prm, decel=None, buffer=None):
    """Spec "Road edges": the speed cap before a closed road (+inf when open); spec "Lanes and gaps": with the lane
    kept, braking at ``decel`` to ``buffer`` instead of a_max to stop_buffer."""
    veh, pl = prm["vehicle"], prm["planner"]
    r_v = veh["radius"]
    nearest = math.inf
    ahead = []  # (row, predicted position, offset) of the sensed rows predicted ahead of the car
    for i in range(len(r)):
        predicted = _sensed_prediction(p, v, q[i], u[i], r[i], valid[i], prm)
        if predicted is None:
            continue
        offset = predicted - p
        if offset[0] * math.cos(theta) + offset[1] * math.sin(theta) <= 0.0:
            continue  # not ahead
        ahead.append((i, predicted, offset))
    if ahead:  # both sides' signed distances of every predicted position, in one evaluation
        sides = _nearest_many(np.array([predicted for _, predicted, _ in ahead]), a, b, ok)[1]
        corridor = 2.0 * r_v + pl["edge_margin"] + pl["passage_slack"]
        margin = np.broadcast_to(pl["safety_margin"], np.shape(r))  # spec "Squeezing past": one per row
        for (i, _, offset), (e_left, e_right) in zip(ahead, sides, strict=True):
            grown = r[i] + margin[i]
            if e_left - grown < corridor and e_right - grown < corridor:
                nearest = min(nearest, float(np.hypot(*offset)) - grown)
    if not math.isfinite(nearest):
        return math.inf
    decel = veh["max_accel"] if decel is None else decel
    buffer = pl["stop_buffer"] if buffer is None else buffer
    return math.sqrt(2.0 * decel * max(nearest - r_v - buffer, 0.0))


# ----------------------------------------------------------------------------------------------
# spec "Lanes and gaps" (method "paper" on a road): gap acceptance and car following
# ----------------------------------------------------------------------------------------------
def _lane_edges(a, b, ok, width):
    """The road with its left edge replaced by the lane line: every right segment shifted ``width`` along its own
    left normal (the right edge unchanged)."""
    seg = b[1] - a[1]
    length = np.maximum(np.hypot(seg[:, 0], seg[:, 1]), 1e-9)
    shift = np.stack([-seg[:, 1], seg[:, 0]], axis=-1) / length[:, None] * width
    return np.stack([a[1] + shift, a[1]]), np.stack([b[1] + shift, b[1]]), np.stack([ok[1], ok[1]])


def _lane_rules(p, theta, v, q, u, r, valid, a, b, ok, prm, margin=None, closure=True, parts=False,
                closing_margin=None):
    """Spec "Lanes and gaps": (keep_lane, follow_limit, returning) for the vehicle at p, obstacles at their current
    q, u; returning (N,) bool marks the oncoming rows the planner leaves out (out of the lane, slack < 0).
    ``margin``: the safety margin of the rules (default planner.safety_margin); ``closure=False``: keep_lane
    ignores closed (DWA's step 7 gives both); ``parts=True``: (in_lane, allowed, closed) instead;
    ``closing_margin``: the margin (N,) of the "closed" test alone (default ``margin``)."""
    veh, pl = prm["vehicle"], prm["planner"]
    margin = np.broadcast_to(pl["safety_margin"] if margin is None else margin, np.shape(r))  # one per row
    closing_margin = margin if closing_margin is None else np.broadcast_to(closing_margin, np.shape(r))
    r_v, width = veh["radius"], pl["lane_width"]
    corridor = 2.0 * r_v + pl["edge_margin"]
    road = _road_direction(p, a, b, ok, theta)
    along_unit = np.array([math.cos(road), math.sin(road)])
    # signed side distances of the car (row 0) and of every obstacle (rows 1..N), in one evaluation
    sides = _nearest_many(np.concatenate([np.reshape(p, (1, 2)), np.reshape(q, (-1, 2))]), a, b, ok)[1]
    in_lane = float(sides[0, 1]) < width
    candidates = []  # (along, index) of the rows that block the lane
    closed = False
    rows = []
    for i in range(len(r)):
        e = q[i] - p
        along, forward = float(e @ along_unit), float(u[i] @ along_unit)
        left, right = float(sides[i + 1, 0]), float(sides[i + 1, 1])
        surface = float(np.hypot(*e)) - r[i]
        sensed = bool(valid[i]) and surface <= pl["sensing_range"]
        grown = r[i] + margin[i]
        if sensed and along > 0.0 and max(left, right) - r[i] - closing_margin[i] < corridor + pl["passage_slack"]:
            closed = True  # spec "Lanes and gaps" 3: what closes the road ahead keeps the car in its lane
        rows.append((along, forward, right, surface, sensed))
        if sensed and along > 0.0 and right - grown < corridor and width - right - grown < corridor:
            candidates.append((along, i))
    gain = lead = 0.0
    if candidates:
        nearest = min(along for along, _ in candidates)
        first = [i for along, i in candidates if along == nearest]
        gain = max(rows[i][0] + r[i] + margin[i] for i in first) + r_v + pl["pass_return"]
        lead = max(0.0, max(rows[i][1] for i in first))
    w = v - lead
    root = w * w + 2.0 * pl["pass_accel"] * gain
    root = math.sqrt(root) if root > 1e-18 else 0.0
    time = max((root - w) / pl["pass_accel"], gain / max(veh["max_speed"] - lead, 0.1))
    travel = gain + lead * time
    allowed = True
    follow = math.inf
    returning = np.zeros(len(r), dtype=bool)
    for i, (along, forward, right, surface, sensed) in enumerate(rows):
        closing = -forward
        if (valid[i] and surface <= pl["gap_range"] and right > width and closing > 0.5
                and along + r[i] + r_v > 0.0):
            slack = along - closing * (time + pl["gap_margin"]) - (r[i] + r_v + margin[i]) - travel
            allowed = allowed and slack >= 0.0
            returning[i] = (not in_lane) and slack < 0.0
        if sensed and right - r[i] < width and forward > 0.5 and along > 0.0 and in_lane:
            room = min(surface - r_v - pl["follow_buffer"], 1e6)
            follow = min(follow, forward + (math.sqrt(2.0 * pl["follow_decel"] * room) if room > 1e-9 else 0.0))
    if parts:
        return in_lane, allowed, closed
    return in_lane and not (allowed and not (closed and closure)), follow, returning


def linked_components(linked: np.ndarray) -> np.ndarray:
    """[i, j]: j reached from i through the pairs of the symmetric relation ``linked`` (N, N), i itself included,
    by breadth-first search: the chains of parked discs, written independently of ``model.road.chains``."""
    count = len(linked)
    reached = np.eye(count, dtype=bool)
    for start in range(count):
        frontier = [start]
        while frontier:
            node = frontier.pop()
            for other in np.flatnonzero(linked[node] & ~reached[start]):
                reached[start, other] = True
                frontier.append(other)
    return reached


def _pass_line(p, theta, q, u, r, valid, a, b, ok, prm, open_passages=False):
    """Spec "Squeezing past": (squeezable (N,), fitted (N,), along (N,), phi_q or None, y* or None) for the vehicle
    at p, obstacles at their current q, u: the rows at rest whose passage fits the vehicle (and, unless
    ``open_passages``, closes the road with the safety margin), their fitted margins, the distances along the road,
    and the pass line's direction and distance from the right edge for the nearest one near ahead (None without
    one)."""
    veh, pl = prm["vehicle"], prm["planner"]
    r_v, d_safe = veh["radius"], pl["safety_margin"]
    corridor = 2.0 * r_v + pl["edge_margin"]
    road = _road_direction(p, a, b, ok, theta)
    unit = np.array([math.cos(road), math.sin(road)])
    sides = _nearest_many(np.concatenate([np.reshape(p, (1, 2)), np.reshape(q, (-1, 2))]), a, b, ok)[1]
    fitted = np.full(len(r), d_safe)
    squeezable = np.zeros(len(r), dtype=bool)
    along = np.zeros(len(r))
    near = []  # (along, pass line, front) of the squeezable rows near ahead
    width = 2.0 * (r_v + pl["squeeze_clearance"])
    parked = [bool(valid[j]) and float(np.hypot(*(q[j] - p))) - r[j] <= pl["sensing_range"]
              and u[j][0] == 0.0 and u[j][1] == 0.0 for j in range(len(r))]

    # spec "Squeezing past" 1: row i and the parked rows linked to it, directly or through others
    chains = linked_components(np.array([[parked[i] and parked[j] and float(np.hypot(*(q[i] - q[j]))) - r[i] - r[j]
                                          < width for j in range(len(r))] for i in range(len(r))], dtype=bool))

    def chain(i):
        return list(np.flatnonzero(chains[i]))

    for i in range(len(r)):
        e = q[i] - p
        along[i] = float(e @ unit)
        members = chain(i)
        room_left = min(float(sides[j + 1, 0]) - r[j] for j in members)
        room_right = min(float(sides[j + 1, 1]) - r[j] for j in members)
        passage = max(room_left, room_right)
        fit = passage - corridor - pl["passage_slack"]
        sensed = bool(valid[i]) and float(np.hypot(*e)) - r[i] <= pl["sensing_range"]
        if not (sensed and u[i][0] == 0.0 and u[i][1] == 0.0 and passage >= width
                and (open_passages or fit < d_safe)):
            continue
        squeezable[i] = True
        fitted[i] = fit - 0.05  # the passage left 5 cm open
        if -(r[i] + r_v) < along[i] < pl["squeeze_range"]:
            width_here = float(sides[i + 1, 0]) + float(sides[i + 1, 1])
            line = width_here - room_left / 2.0 if room_left >= room_right else room_right / 2.0
            near.append((along[i], line, along[i] - r[i]))
    if not near:
        return squeezable, fitted, along, None, None
    nearest = min(row[0] for row in near)
    line = max(row[1] for row in near if row[0] == nearest)
    front = max(row[2] for row in near if row[0] == nearest)
    reach = max(front - pl["squeeze_aim"], pl["squeeze_preview"])
    return squeezable, fitted, along, road + math.atan2(line - float(sides[0, 1]), reach), line


def _pass_line_held(p, theta, v, q, u, r, valid, skip, phi_q, prm):
    """Whether a sensed row other than ``skip`` (N,) holds phi_q in its step 2.a interval (predicted, the full
    margin, no widening)."""
    r_v, d_safe = prm["vehicle"]["radius"], prm["planner"]["safety_margin"]
    t = float(wrap(phi_q - theta))
    for i in range(len(r)):
        predicted = None if skip[i] else _sensed_prediction(p, v, q[i], u[i], r[i], valid[i], prm)
        if predicted is None:
            continue
        eh = predicted - p
        d = float(np.hypot(*eh))
        big_r = r[i] + r_v + d_safe
        beta = float(wrap(math.atan2(eh[1], eh[0]) - theta)) if d > 1e-9 else 0.0
        gamma = math.asin(big_r / d) if big_r < d else math.pi / 2
        if any(beta - gamma <= angle <= beta + gamma for angle in (t, t + _TWO_PI, t - _TWO_PI)):
            return True
    return False


def _squeeze(p, theta, v, q, u, r, valid, a, b, ok, prm):
    """Spec "Squeezing past": (squeezing, phi_q, margin) for the vehicle at p, obstacles at their current q, u;
    margin (N,) is the safety margin of each row for this step's planner."""
    veh, pl = prm["vehicle"], prm["planner"]
    d_safe = pl["safety_margin"]
    squeezable, fitted, along, phi_q, line = _pass_line(p, theta, q, u, r, valid, a, b, ok, prm)
    keep_plain = np.where(squeezable & (along <= 0.0), np.maximum(fitted, 0.0), d_safe)
    if phi_q is None or _pass_line_held(p, theta, v, q, u, r, valid, squeezable, phi_q, prm):
        return False, None, keep_plain
    # leaving the lane: gap acceptance with the full margin at a top speed of squeeze_speed (not asked when the
    # pass line keeps the disc in the lane), and nothing closed ahead with the fitted margins
    slow_prm = {**prm, "vehicle": {**veh, "max_speed": min(veh["max_speed"], pl["squeeze_speed"])}}
    in_lane, allowed, _ = _lane_rules(p, theta, v, q, u, r, valid, a, b, ok, slow_prm, parts=True)
    fitted_prm = {**prm, "planner": {**pl, "safety_margin": fitted}}
    _, _, closed = _lane_rules(p, theta, v, q, u, r, valid, a, b, ok, fitted_prm, parts=True)
    own_lane = line + veh["radius"] <= pl["lane_width"]
    if in_lane and (closed or not (allowed or own_lane)):
        return False, None, keep_plain
    return True, phi_q, np.where(squeezable, fitted, d_safe)


def _stuck_pass(p, theta, v, q, u, r, valid, seen, a, b, ok, prm):
    """Spec "Squeezing past", 8: the pass line's direction for a car without a free sector beside a parked row
    whose passage fits it, open with the safety margin or not (None when there is none or another row seen this
    step holds it); ``valid`` the rows' validity, ``seen`` what the planner sees after the lane rules."""
    squeezable, _, _, phi_q, _ = _pass_line(p, theta, q, u, r, valid, a, b, ok, prm, open_passages=True)
    if phi_q is None or _pass_line_held(p, theta, v, q, u, r, seen, squeezable, phi_q, prm):
        return None
    return phi_q


def edge_intervals(p, theta, v, edge_start, edge_end, edge_valid, prm=None):
    """Each road side's blocked interval for the free-sector planner (spec "Road edges", free sectors 1-3).

    With R = r_v + edge_margin and Lh = min(v * edge_preview + edge_lookahead, sensing_range): every valid
    segment is clipped to the disc |x - p| <= Lh (1); a clipped segment within R of p blocks
    [beta_n - pi/2, beta_n + pi/2], otherwise the angles its end points subtend, widened by their gamma_e (2); a
    side's interval spans its active segments' intervals around the bearing of its nearest one (3).

    Args:
      p: (2,) vehicle position.  theta: heading (unwrapped is fine).  v: speed.
      edge_start, edge_end: (2, K, 2); edge_valid: (2, K) bool.  prm: nested params like DEFAULT_PARAMS
        (missing entries -> defaults).

    Returns [(low_0, high_0, active_0), (low_1, high_1, active_1)] for the left (0) and right (1) side, in the
    vehicle frame (radians, counter-clockwise positive, not wrapped); (0.0, 0.0, False) for a side with no active
    segment.
    """
    a, b, ok = _edges(edge_start, edge_end, edge_valid)
    return _edge_intervals(
        np.asarray(p, dtype=np.float64).reshape(2), float(theta), float(v), a, b, ok, _merge_params(prm)
    )


# ----------------------------------------------------------------------------------------------
# spec step 2: the planner
# ----------------------------------------------------------------------------------------------
def _planner(p, theta, v, q, u, r, valid, phi_t, phi_prev, prm, candidates, edge_rows=None, road=None):
    """Spec step 2; ``edge_rows`` (the road sides' (low, high, active), spec "Road edges") are extra rows; ``road``
    = (a, b, ok, rho) gives the obstacle rows' closing to the edges and the sub-target reach test of that section."""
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
        # spec "Road edges", free sectors 7: the rows' own intervals, how far their enlarged discs begin, and the
        # braking distance to each one's speed along the heading
        closing = np.maximum(v - (u[:, 0] * math.cos(theta) + u[:, 1] * math.sin(theta)), 0.0)
        disc = (lo.copy(), hi.copy(), d - big_r, closing * closing / (2.0 * pl["follow_decel"]))
        w_half = pl["fov"] / 2.0
        if road is not None:  # spec "Road edges", free sectors 6: no corridor beside an obstacle closes that side
            corridor = 2.0 * r_v + pl["edge_margin"]
            if len(r):
                sides = _nearest_many(p + eh, *road[:3])[1]  # (N, 2): left, right
                grown = r + pl["safety_margin"]
                hi = np.where(sides[:, 0] - grown < corridor, np.maximum(hi, w_half), hi)
                lo = np.where(sides[:, 1] - grown < corridor, np.minimum(lo, -w_half), lo)
        obstacle_rows = (lo.copy(), hi.copy(), sensed.copy(), *disc)
        if edge_rows is not None:
            # Road edges: each side is one more row, centre (low + high)/2, half width (high - low)/2,
            # sensed when the side has an active segment; it then goes through 2.b-2.c like an obstacle.
            low_e = np.array([row[0] for row in edge_rows], dtype=np.float64)
            high_e = np.array([row[1] for row in edge_rows], dtype=np.float64)
            centre_e, half_e = (low_e + high_e) / 2.0, (high_e - low_e) / 2.0
            beta = np.concatenate([beta, centre_e])
            lo = np.concatenate([lo, centre_e - half_e])
            hi = np.concatenate([hi, centre_e + half_e])
            sensed = np.concatenate([sensed, np.array([bool(row[2]) for row in edge_rows])])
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
    if road is not None and road[3] is not None and not target_free:
        target_free = _target_reachable(t, p, theta, v, obstacle_rows, road, prm)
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
    *,
    edge_start=None,
    edge_end=None,
    edge_valid=None,
):
    """The planner of spec step 2 (paper eq 18-20) on its own.

    Args:
      position: (2,) vehicle position p.  heading: theta (unwrapped is fine).  speed: v.
      obstacle_*: (N, 2), (N, 2), (N,), (N,) bool, positions at which the obstacles are seen now.
      target_direction: phi_T (world frame, the sub-target direction phi_d of spec step 1).
      previous_direction: phi_prev.
      params: nested dict like DEFAULT_PARAMS.  candidates: "nearest" (spec 2.g) or "all".
      edge_start, edge_end, edge_valid: optional road edges (2, K, 2), (2, K, 2), (2, K) (spec "Road edges"):
        each side adds one blocked row (``edge_intervals``) after the N obstacle rows, so N becomes N + 2 below;
        None, or no valid segment: no edge rows.

    Returns dict with
      direction: phi_s (spec 2.i), has_candidate: bool,
      gaps: (a, b), the (2N+1,) right / left boundaries of every gap (vehicle frame, spec 2.d),
      candidates: (3(2N+1)+1,) candidate angles (vehicle frame, spec 2.h), candidate_valid: bool mask,
      costs: (3(2N+1)+1,) costs, +inf for invalid candidates (spec 2.i).
    """
    q, u, r, ok = _obstacles(obstacle_position, obstacle_velocity, obstacle_radius, obstacle_valid)
    p = np.asarray(position, dtype=np.float64).reshape(2)
    prm = _merge_params(params)
    edges = _edges(edge_start, edge_end, edge_valid)
    edge_rows = road = None
    if edges is not None and np.any(edges[2]):
        edge_rows = _edge_intervals(p, float(heading), float(speed), *edges, prm)
        road = (*edges, None)  # no sub-target distance here: no reach test (spec "Road edges", free sectors 7)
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
        prm,
        candidates,
        edge_rows,
        road,
    )


# ----------------------------------------------------------------------------------------------
# spec "APF planner" (and "Road edges", APF)
# ----------------------------------------------------------------------------------------------
def _apf_direction(force, theta, phi_prev, lam):
    """Spec A4: the low-pass filtered direction of ``force``, within theta +- 1.2."""
    fx, fy = float(force[0]), float(force[1])
    phi_f = math.atan2(fy, fx) if fx * fx + fy * fy > 1e-12 else float(phi_prev)
    step = (1.0 - lam) * float(wrap(phi_f - phi_prev))
    rel = min(max(float(wrap(phi_prev + step - theta)), -1.2), 1.2)
    return float(wrap(theta + rel))


def _apf_edge_force(p, v, a, b, ok, prm):
    """Spec "Road edges", APF: the sum over sides of the repulsion from the nearest point of the active segments
    clipped to the disc of radius Lh."""
    pl, ap = prm["planner"], prm["apf"]
    lh = min(v * pl["edge_preview"] + pl["edge_lookahead"], pl["sensing_range"])
    total = np.zeros(2)
    for side in range(2):
        a1, b1, clipped = _clip_to_disc(p, a[side], b[side], lh)
        active = ok[side] & clipped
        if not np.any(active):
            continue
        _, q, dist, _ = _segment_geometry(p, a1, b1)
        k = int(np.argmin(np.where(active, dist, np.inf)))
        offset = p - q[k]
        norm = float(_norm(offset))
        if norm * norm <= 1e-12:
            continue  # no direction: the spec's unit vector is undefined, the force is taken as 0
        rho = max(norm - prm["vehicle"]["radius"], 0.1)
        magnitude = ap["edge_gain"] * max(1.0 / rho - 1.0 / ap["edge_influence"], 0.0) / rho**2
        total += magnitude * offset / norm
    return total


def _side_distances(x, a, b, ok):
    """e_s(x) for both sides (+inf for a side without a valid segment)."""
    return [float(e) for e in _nearest_many(np.reshape(x, (1, 2)), a, b, ok)[1][0]]


def apf_planner(
    position,
    heading,
    speed,
    obstacle_position,
    obstacle_velocity,
    obstacle_radius,
    obstacle_valid,
    target,
    previous_direction,
    params=None,
    *,
    edge_start=None,
    edge_end=None,
    edge_valid=None,
):
    """The APF planner of the spec's "APF planner" section (A1-A5); with edge arrays (a valid segment on some side)
    also the road's additions of "Road edges", APF.

    Args:
      position: (2,) p.  heading: theta.  speed: v.  obstacle_*: (N, 2), (N, 2), (N,), (N,) bool, current.
      target: (2,) the sub-target P(s).  previous_direction: phi_prev.  params: nested dict like DEFAULT_PARAMS.
      edge_start, edge_end, edge_valid: optional road edges (2, K, 2), (2, K, 2), (2, K).

    Returns dict with direction (phi_s), has_candidate, force (2,) (the net force F of A3), free_direction (the
    obstacle-free reference of "avoiding"), speed_factor f (A7; 1.0 without a road) and speed_limit (A8; +inf
    without a road).
    """
    prm = _merge_params(params)
    veh, pl, ap = prm["vehicle"], prm["planner"], prm["apf"]
    q, u, r, ok = _obstacles(obstacle_position, obstacle_velocity, obstacle_radius, obstacle_valid)
    p = np.asarray(position, dtype=np.float64).reshape(2)
    theta, v, phi_prev = float(heading), float(speed), float(previous_direction)
    edges = _edges(edge_start, edge_end, edge_valid)
    road = edges is not None and bool(np.any(edges[2]))
    r_v = veh["radius"]
    cos_h, sin_h = math.cos(theta), math.sin(theta)
    corridor = 2.0 * r_v + pl["edge_margin"]
    # A1-A2 (and A2' on a road)
    obstacle_force = np.zeros(2)
    inside = False
    offsets = []
    for i in range(len(r)):
        if not ok[i]:
            offsets.append(None)
            continue
        d_now = float(_norm(q[i] - p))
        if d_now - r[i] > pl["sensing_range"]:
            offsets.append(None)
            continue
        tau = min(max(d_now - r[i] - r_v, 0.0) / max(v, prm["tracking"]["min_steer_speed"]), pl["prediction_horizon"])
        e = q[i] + tau * u[i] - p
        offsets.append(e)
        dist = float(_norm(e))
        if dist * dist > 1e-12:
            n = -e / dist
        else:
            n, dist = np.array([-cos_h, -sin_h]), 0.0
        rho = dist - r[i] - r_v
        inside = inside or rho <= 0.0
        rho_f = max(rho, 0.1)
        rep = ap["repulsion_gain"] * max(1.0 / rho_f - 1.0 / ap["influence_distance"], 0.0) / rho_f**2 * n
        tangent = np.array([rep[1], -rep[0]])
        sigma = 1.0 if tangent[0] * cos_h + tangent[1] * sin_h >= 0.0 else -1.0
        if road:
            room_l, room_r = (d - r[i] for d in _side_distances(p + e, *edges))
            if sigma > 0.0 and room_l < corridor and room_r > room_l:
                sigma = -1.0
            elif sigma < 0.0 and room_r < corridor and room_l > room_r:
                sigma = 1.0
        obstacle_force += rep + ap["vortex_gain"] * sigma * tangent
    # A3
    to_target = np.asarray(target, dtype=np.float64).reshape(2) - p
    attraction = to_target / float(_norm(to_target)) if float(to_target @ to_target) > 1e-12 else np.zeros(2)
    edge_force = _apf_edge_force(p, v, *edges, prm) if road else np.zeros(2)
    force = ap["attraction_gain"] * attraction + obstacle_force + edge_force
    free_force = ap["attraction_gain"] * attraction + edge_force
    # A4-A5
    phi = _apf_direction(force, theta, phi_prev, ap["smoothing"])
    phi_free = _apf_direction(free_force if road else attraction, theta, phi_prev, ap["smoothing"])
    has = not inside
    if not road:
        return {"direction": phi, "has_candidate": has, "force": force, "free_direction": phi_free,
                "speed_factor": 1.0, "speed_limit": math.inf}

    # A6: the turning envelope
    def envelope(direction):
        rr = veh["wheelbase"] / math.tan(veh["max_steer"])
        lag = v * ap["edge_preview"]
        reach = []
        for e_s in _side_distances(p, *edges):
            if math.isinf(e_s):
                reach.append(math.pi / 2.0)
                continue
            d_s = e_s - r_v - pl["edge_margin"]
            ratio = min(max((d_s - rr) / math.hypot(rr, lag), -1.0), 1.0)
            reach.append(math.atan2(rr, lag) + math.asin(ratio))
        beta = float(wrap(_road_direction(p, *edges, theta) - theta))
        low, high = max(beta - reach[1], -1.2), min(beta + reach[0], 1.2)
        exists = low <= 0.0 <= high
        world = theta + min(max(float(wrap(direction - theta)), low), high)
        return (float(wrap(world)) if exists else _road_direction(p, *edges, phi_prev)), world, exists

    phi_s, phi_w, exists = envelope(phi)
    phi_free = envelope(phi_free)[0]
    has = has and exists
    # A7
    factor = min(max((force[0] * math.cos(phi_w) + force[1] * math.sin(phi_w)) / ap["attraction_gain"], 0.0), 1.0)
    # A8
    cos_s, sin_s = math.cos(phi_s), math.sin(phi_s)
    distance = 1e6
    for i, e in enumerate(offsets):
        if e is None:
            continue
        along = e[0] * cos_s + e[1] * sin_s
        across = cos_s * e[1] - sin_s * e[0]
        reach_i = r[i] + r_v + pl["safety_margin"]
        if along > 0.0 and abs(across) < reach_i:
            distance = min(distance, along - math.sqrt(reach_i**2 - across**2))
    room = distance - pl["stop_buffer"]
    limit = math.sqrt(2.0 * veh["max_accel"] * room) if room > 1e-9 else 0.0
    return {"direction": phi_s, "has_candidate": has, "force": force, "free_direction": phi_free,
            "speed_factor": factor, "speed_limit": limit}


# ----------------------------------------------------------------------------------------------
# spec step 10: reward
# ----------------------------------------------------------------------------------------------
def _goal_bearing(to_goal, heading):
    """wrap(atan2(g - p) - theta), or 0 when |g - p|^2 <= 1e-12."""
    if float(to_goal @ to_goal) <= 1e-12:
        return 0.0
    return float(wrap(math.atan2(to_goal[1], to_goal[0]) - heading))


def step_reward(
    prev_position, position, prev_heading, heading, goal, clearance, reward_params, goal_direction=None, off_road=False
):
    """Reward of one step (spec step 10, paper eq 12-17; with road edges eq 14 also gets r_off_road).

    Args:
      prev_position p, position p' ((2,) each), prev_heading theta, heading theta', goal g (2,),
      clearance: min over valid obstacles of |q' - p'| - r_i - r_v (+inf if none),
      reward_params: dict like DEFAULT_PARAMS["reward"] (missing entries -> defaults).
      goal_direction: t_g (2,), the path's final tangent, for the finish-line test (None: no finish line).
      off_road: off_now of spec "Road edges" (edge clearance of p' < 0): eq 14's term gets r_off_road.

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
    if off_road:  # spec "Road edges": r^c_t = [clearance < margin] r_c + [off_now] r_off_road
        r_coll += rp["r_off_road"]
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
    edge_start=None,
    edge_end=None,
    edge_valid=None,
    road_departure="terminate",
    lane_points=None,
    lane_start=None,
    lane_speed=None,
    lane_follows=None,
):
    """Roll the closed loop of the spec out for ``horizon`` steps of ``dt`` (spec "One step", 1-11).

    Args:
      path_points: (M, 2), M >= 2, the global path; its last point is the goal.
      obstacle_position, obstacle_velocity: (N, 2); obstacle_radius: (N,); obstacle_valid: (N,) bool
        (invalid rows are padding and influence nothing).
      initial_state: dict with x, y, heading, speed, steer.  s0: initial sub-target arc length.
      params: nested dict like DEFAULT_PARAMS (missing entries -> defaults).
      dt, horizon, candidates ("nearest" | "all"), avoid_tolerance, reversal_deadband: configuration.
      edge_start, edge_end: (2, K, 2), edge_valid: (2, K) bool: the road edges (spec "Road edges"; side 0 left,
        side 1 right, segments in the driving direction); None: no road, exactly the loop without edges.
      road_departure: "terminate" (leaving the road ends the episode) or "record" (spec "Leaving the road").
      lane_points (N, M, 2), lane_start (N,), lane_speed (N,), lane_follows (N,) bool: lane traffic (spec "Lane
        traffic"); None: every obstacle moves at constant velocity.

    Returns (trajectory, metrics).  trajectory holds the POST-step values, one row per step (rows
    repeat the frozen state once done): x, y, heading, speed, steer, subtarget_s, direction (phi_s),
    has_candidate, squeezing (spec "Squeezing past"), accel, steer_rate (clipped controls), reward (0 after done),
    obstacle_position (H, N, 2), done.  metrics is a dict of python scalars (see the spec's "Metrics"); with edge
    arrays given it also holds off_road, min_edge_clearance and time_off_road (spec "Road edges", Metrics).
    """
    prm = _merge_params(params)
    veh, trk, pl = prm["vehicle"], prm["tracking"], prm["planner"]
    path = _Path(path_points)
    goal = path.goal
    q, u, r, ok = _obstacles(obstacle_position, obstacle_velocity, obstacle_radius, obstacle_valid)
    n_obs = r.shape[0]
    r_v, l_w = veh["radius"], veh["wheelbase"]
    dt, horizon = float(dt), int(horizon)
    if road_departure not in ("terminate", "record"):
        raise ValueError(f"road_departure must be 'terminate' or 'record', not {road_departure!r}")
    terminate = road_departure == "terminate"
    edges = _edges(edge_start, edge_end, edge_valid)
    has_road = edges is not None and bool(np.any(edges[2]))  # all segments invalid: the road is skipped
    lane_edges = _lane_edges(*edges, pl["lane_width"]) if has_road else None  # per road, not per step
    lanes = None if lane_points is None else _Lanes(lane_points, lane_start, lane_speed, lane_follows)
    if lanes is not None:
        q, u = lanes.apply(q, u, 0.0)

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
    hit_row = -1
    first_threat_time = reaction_time = math.nan
    maneuvers = reversals = last_side = 0
    avoiding_prev = False
    jerk_sum, jerk_count, a_prev = 0.0, 0, None
    max_lat = 0.0
    sums = {"total": 0.0, "goal": 0.0, "collision": 0.0, "time": 0.0, "distance": 0.0, "angle": 0.0}
    n_eq1 = n_eq2 = 0
    off_road = False
    min_edge_clearance = math.inf
    n_off_road = 0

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
            "squeezing",
            "stuck_pass",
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
        keep_lane, follow, squeezing, step_prm = False, math.inf, False, prm
        step_edges, seen = edges, ok
        if has_road:  # spec "Squeezing past", then "Lanes and gaps": gap acceptance keeps the car to its lane
            squeezing, phi_q, margin = _squeeze(p, theta, v, q, u, r, ok, *edges, prm)
            step_prm = {**prm, "planner": {**pl, "safety_margin": margin}}
            # while squeezing is on, a row the car could squeeze past closes nothing, squeezing now or not
            squeezable, fitted, along, _, _ = _pass_line(p, theta, q, u, r, ok, *edges, prm)
            squeeze_on = pl["squeeze_range"] > 0.0
            keep_lane, follow, returning = _lane_rules(p, theta, v, q, u, r, ok, *edges, step_prm,
                                                       closing_margin=np.where(squeezable & squeeze_on, fitted, margin))
            for i in range(len(r)):  # spec "Lanes and gaps" 5: slowing to squeeze_speed before a squeezable row
                if squeeze_on and squeezable[i] and along[i] > -(r[i] + veh["radius"]):
                    room = max(along[i] - r[i] - veh["radius"] - pl["squeeze_range"], 0.0)
                    follow = min(follow, math.sqrt(pl["squeeze_speed"] ** 2 + 2.0 * pl["follow_decel"] * room))
            seen = ok & ~returning  # returning has priority: these rows leave the planner's view
            if keep_lane:
                step_edges = lane_edges
        edge_rows = _edge_intervals(p, theta, v, *step_edges, prm) if has_road else None  # spec "Road edges"
        road = (*step_edges, rho) if has_road else None
        plan = _planner(p, theta, v, q, u, r, seen, phi_d, phi_prev, step_prm, candidates, edge_rows, road)
        phi_s, has = plan["direction"], plan["has_candidate"]
        if edge_rows is not None and not has:  # spec "Road edges": brake along the road
            phi_s = _road_direction(p, *step_edges, phi_prev)
        if squeezing:  # spec "Squeezing past": the pass line replaces the free-sector choice
            phi_s, has = phi_q, True
        stuck = False
        if has_road and not has and not keep_lane:  # spec "Squeezing past", 8: no free sector beside a parked row
            phi_o = _stuck_pass(p, theta, v, q, u, r, ok, seen, *edges, prm)
            if phi_o is not None:
                phi_s, has, stuck = phi_o, True, True

        # 3. tracking law (eq 6-7); with the lane kept the car drives on without a candidate (spec "Lanes and gaps")
        dphi = float(wrap(phi_s - theta))
        omega_ref = trk["k"] * dphi + phi_d_dot
        moves = has or keep_lane
        v_ref = min(max(trk["speed_gain"] * rho * math.cos(dphi), 0.0), veh["max_speed"]) if moves else 0.0
        if edge_rows is not None:
            decel, buffer = (pl["follow_decel"], pl["wait_buffer"]) if keep_lane else (None, None)
            v_ref = min(v_ref, _closed_road_speed(p, theta, v, q, u, r, seen, *step_edges, step_prm, decel, buffer),
                        follow)
            if squeezing or stuck:
                v_ref = min(v_ref, pl["squeeze_speed"])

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
        q1, u1 = q + dt * u, u
        if lanes is not None:
            q1, u1 = lanes.apply(q1, u1, (n + 1) * dt)
        s1 = s + dt * s_dot

        # 9. clearance after the step
        with np.errstate(all="ignore"):
            gaps_now = np.where(ok, _norm(q1 - p1) - r - r_v, np.inf)
        clearance = float(np.min(gaps_now)) if n_obs else math.inf
        # road edges: edge clearance after the step, leaving the road
        edge_clearance = _signed_edge_distance(p1, *edges) - r_v if has_road else math.inf
        off_now = edge_clearance < 0.0

        # 10. reward; 11. termination
        rew = step_reward(
            p, p1, theta, theta1, goal, clearance, prm["reward"], goal_direction=path.goal_direction, off_road=off_now
        )
        reached = rew["reached"]
        collided = clearance < 0.0

        # metrics (this is an active step)
        steps += 1
        if reached and not collided and not (terminate and off_now):
            success, time_to_goal = True, (n + 1) * dt
        collision = collision or collided
        if collided:  # spec metric collision_obstacle: the row nearest after the colliding step
            hit_row = int(np.argmin(gaps_now))
        if terminate:
            off_road = off_road or (off_now and not collided)  # the ending step's outcome; collision first
        else:
            off_road = off_road or off_now
        min_edge_clearance = min(min_edge_clearance, edge_clearance)
        n_off_road += off_now
        path_length += float(_norm(p1 - p))
        min_clearance = min(min_clearance, clearance)
        if n_obs:
            w_v = v1 * np.array([math.cos(theta1), math.sin(theta1)])
            with np.errstate(all="ignore"):
                ttc = np.where(ok, _ttc(q1 - p1, u1 - w_v, r + r_v), np.inf)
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
        x, y, theta, v, delta, s, q, u, phi_prev = x1, y1, theta1, v1, delta1, s1, q1, u1, phi_s
        done = reached or collided or (terminate and off_now)
        last = {
            "x": x,
            "y": y,
            "heading": theta,
            "speed": v,
            "steer": delta,
            "subtarget_s": s,
            "direction": phi_s,
            "has_candidate": has,
            "squeezing": squeezing,  # spec "Squeezing past" (the JAX trajectory does not record it)
            "stuck_pass": stuck,  # spec "Squeezing past", 8 (nor this)
            "accel": acc,
            "steer_rate": rate,
            "reward": rew["total"],
            "obstacle_position": q.copy(),
            "done": done,
        }
        for key, value in last.items():
            rows[key].append(value)

    bool_keys = ("has_candidate", "squeezing", "stuck_pass", "done")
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
        "timeout": bool(not success and not collision and not (terminate and off_road)),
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
        "collision_obstacle": int(hit_row),
    }
    if edges is not None:  # spec "Road edges", Metrics
        metrics["off_road"] = bool(off_road)
        metrics["min_edge_clearance"] = float(min_edge_clearance)
        metrics["time_off_road"] = float(dt * n_off_road)
    return trajectory, metrics


# ----------------------------------------------------------------------------------------------
# spec "Road edges", DWA: the dynamic-window planner's samples, with and without edges
# ----------------------------------------------------------------------------------------------
DWA_PARAMS = {
    "heading_weight": 0.5,  # 1/rad, w_h
    "clearance_weight": 0.5,  # 1/m, w_c
    "speed_weight": 0.1,  # s/m, w_v
    "clearance_cap": 1.0,  # m
    "prediction_time": 2.5,  # s, T
    "safety_margin": 0.5,  # m, d_safe
    "edge_weight": 0.5,  # 1/s, w_e
    "edge_stop_margin": 0.0,  # m
    "curve_share": 1.0,  # lambda, on a road: share of the curve clearance of the obstacles at rest
    "gap_acceptance": 1.0,  # g, on a road: gap acceptance keeps the lane (lane line as left edge) when g > 0
    "steer_effort_weight": 0.1,  # 1/rad, w_s: weight of |delta'_m|, the steering angle held over the prediction
}


def _dwa_gaps(p, heading, q, r, ok, parked, still, phi_t, edges, prm, margin):
    """DWA on a road (spec "Road edges", DWA, step 5): the rows its curve clearance counts (positions, radii, whether
    each counts) -- the sensed rows at rest, then for each valid row at rest and each side where it leaves a gap g in
    (0, 2 r_v + d_safe) to that edge a wall, a disc of radius g about the edge point q +- e_side(q) n (n the left
    normal of the road's direction at q), sensed like any row -- and the bearing the heading term aims at: the middle
    of the gap (g >= 2 r_v + d_safe, the smaller shift first) beside the nearest sensed row at rest ahead whose centre
    is within r + r_v + d_safe of the line along the road through p, phi_t when there is none."""
    veh, rng = prm["vehicle"], prm["planner"]["sensing_range"]
    rooms = np.array([_side_distances(q_i, *edges) for q_i in q]).reshape(-1, 2)  # (N, 2): left, right
    gap = rooms - r[:, None]
    theta = np.array([_road_direction(q_i, *edges, 0.0) for q_i in q])
    normal = np.stack([-np.sin(theta), np.cos(theta)], axis=-1)
    with np.errstate(invalid="ignore"):  # a side without segments: an infinite room, and no wall
        centres = [q + rooms[:, :1] * normal, q - rooms[:, 1:] * normal]
    walls = [ok & still & (gap[:, side] > 0.0) & (gap[:, side] < 2.0 * veh["radius"] + margin) for side in range(2)]
    wall_q = np.concatenate([np.where(w[:, None], c, 0.0) for w, c in zip(walls, centres, strict=True)])
    wall_r = np.concatenate([np.where(w, gap[:, side], 0.0) for side, w in enumerate(walls)])
    wall_ok = np.concatenate(walls) & (_norm(wall_q - p) - wall_r <= rng)
    direction = _road_direction(p, *edges, heading)
    axis, left = np.array([math.cos(direction), math.sin(direction)]), np.array([-math.sin(direction),
                                                                                 math.cos(direction)])
    along, side = (q - p) @ axis, (q - p) @ left
    in_way = parked & (along > 0.0) & (np.abs(side) < r + veh["radius"] + margin)
    if np.any(in_way):
        i = int(np.argmin(np.where(in_way, along, np.inf)))
        fits = gap[i] >= 2.0 * veh["radius"] + margin
        shift = side[i] + np.array([1.0, -1.0]) * (r[i] + 0.5 * gap[i])
        if np.any(fits):
            lateral = shift[0] if fits[0] and (not fits[1] or abs(shift[0]) <= abs(shift[1])) else shift[1]
            aim = along[i] * axis + lateral * left
            phi_t = math.atan2(aim[1], aim[0])
    return (np.concatenate([q, wall_q]), np.concatenate([r, wall_r]), np.concatenate([parked, wall_ok]), phi_t)


def _swept_distance(e0, e1):
    """(N,) least distance of the offsets e0 → e1 (N, 2) swept linearly between two prediction steps."""
    de = e1 - e0
    length = np.sum(de * de, axis=-1)
    s = np.where(length > 1e-12, np.clip(-np.sum(e0 * de, axis=-1) / np.where(length > 1e-12, length, 1.0), 0.0,
                                         1.0), 0.0)
    return _norm(e0 + s[:, None] * de)


def dwa_samples(x, y, heading, speed, steer, position, velocity, radius, valid, target, edge_start=None,
                edge_end=None, edge_valid=None, prm=None, dwa=None, samples=(5, 9), steps=10, dt=0.05):
    """Every DWA sample of the spec's "Road edges", DWA, and the decision.

    Args:
      x, y, heading, speed, steer: the vehicle state.  position, velocity (N, 2), radius, valid (N,): obstacles.
      target: (2,) the sub-target point.  edge_*: the road (None: no road).  prm: nested params like
      DEFAULT_PARAMS (vehicle, tracking, planner.sensing_range); dwa: overrides of DWA_PARAMS.
      samples: (A, B); steps: K; dt: the control period.

    Returns:
      (rows, choice, has_candidate): rows a dict of (M,) arrays accel, steer_rate, clearance (swept obstacle
      clearance c_m), window (the smallest edge clearance within the stopping distance, +inf without a road),
      off_time (t^e_m, 0 without a road), score (G_m before any refusal), admissible; choice the index of the
      sample whose (a, omega) is applied; has_candidate whether any sample is admissible.
    """
    prm = _merge_params(prm)
    d = dict(DWA_PARAMS, **(dwa or {}))
    veh, trk = prm["vehicle"], prm["tracking"]
    count_a, count_b = samples
    grid_a = np.linspace(-1.0, 1.0, count_a) if count_a > 1 else np.zeros(1)
    grid_b = np.linspace(1.0, -1.0, count_b) if count_b > 1 else np.zeros(1)
    accel = np.repeat(grid_a * veh["max_accel"], count_b)
    rate = np.tile(grid_b * veh["max_steer_rate"], count_a)
    h = d["prediction_time"] / steps
    q = np.asarray(position, dtype=np.float64).reshape(-1, 2)
    u = np.asarray(velocity, dtype=np.float64).reshape(-1, 2)
    r = np.asarray(radius, dtype=np.float64).reshape(-1)
    ok = np.asarray(valid, dtype=bool).reshape(-1)
    p0 = np.array([x, y], dtype=np.float64)
    sensed = ok & (_norm(q - p0) - r <= prm["planner"]["sensing_range"])
    target = np.asarray(target, dtype=np.float64)
    rho = float(_norm(target - p0))
    phi_t = math.atan2(target[1] - y, target[0] - x) if rho * rho > 1e-12 else heading
    v_ref = min(max(trk["speed_gain"] * rho * math.cos(_delta(heading, phi_t)), 0.0), veh["max_speed"])
    edges = _edges(edge_start, edge_end, edge_valid)
    road = edges is not None and bool(np.any(edges[2]))
    still = np.all(u == 0.0, axis=-1)
    q_at_rest, r_at_rest, at_rest_ok = q, r, sensed & still
    if road:  # the gap walls (the curve clearance's rows) and the pass aim, judged with the road's own edges
        q_at_rest, r_at_rest, at_rest_ok, phi_t = _dwa_gaps(p0, heading, q, r, ok, sensed & still, still, phi_t, edges,
                                                          prm, d["safety_margin"])
    if road and d["gap_acceptance"] > 0.0:  # step 7: kept to its lane, the lane line is the left edge
        keep_lane, _, _ = _lane_rules(p0, heading, speed, q, u, r, ok, *edges, prm, margin=d["safety_margin"],
                                      closure=False)
        if keep_lane:
            edges = _lane_edges(*edges, prm["planner"]["lane_width"])
    rows = {name: [] for name in ("accel", "steer_rate", "clearance", "window", "off_time", "score", "at_rest")}
    for a_m, w_m in zip(accel, rate, strict=True):
        delta = min(max(steer + dt * w_m, -veh["max_steer"]), veh["max_steer"])
        px, py, phi, v = float(x), float(y), float(heading), float(speed)
        points, travelled, covered = [], [], 0.0
        for _ in range(steps):
            travelled.append(covered)  # s_{m,k-1}: the distance before point k
            covered += h * v
            px, py, phi, v = (px + h * v * math.cos(phi), py + h * v * math.sin(phi),
                              phi + h * v * math.tan(delta) / veh["wheelbase"],
                              min(max(v + h * a_m, 0.0), veh["max_speed"]))
            points.append((px, py))
        points = np.array(points)
        clearance = at_rest = math.inf
        for k in range(1, steps + 1):  # obstacle offsets at t_k = k h, swept between consecutive steps
            if steps == 1:
                dist, dist_at_rest = _norm(q + h * u - points[0]), _norm(q_at_rest - points[0])
            elif k == 1:
                continue
            else:
                dist = _swept_distance(q + (k - 1) * h * u - points[k - 2], q + k * h * u - points[k - 1])
                dist_at_rest = _swept_distance(q_at_rest - points[k - 2], q_at_rest - points[k - 1])
            surface = dist - r - veh["radius"]
            clearance = min(clearance, float(np.min(np.where(sensed, surface, np.inf), initial=np.inf)))
            surface = dist_at_rest - r_at_rest - veh["radius"]
            at_rest = min(at_rest, float(np.min(np.where(at_rest_ok, surface, np.inf), initial=np.inf)))
        window, off_time = math.inf, 0.0
        if road:
            v_next = min(max(speed + dt * a_m, 0.0), veh["max_speed"])
            reach = dt * speed + v_next * v_next / (2.0 * veh["max_accel"]) + d["edge_stop_margin"]
            edge = [float(c) for c in _signed_edge_distances(points, *edges) - veh["radius"]]
            window = min([c for c, before in zip(edge, travelled, strict=True) if before <= reach], default=math.inf)
            first_off = next((k for k, c in enumerate(edge) if c < 0.0), steps)
            off_time = h * (steps - first_off)
        score = (-d["heading_weight"] * _delta(phi, phi_t) - d["speed_weight"] * abs(v - v_ref)
                 - d["steer_effort_weight"] * abs(delta)
                 - d["edge_weight"] * off_time)  # the clearance term follows, once every curve is known
        for name, value in zip(rows, (a_m, w_m, clearance, window, off_time, score, at_rest), strict=True):
            rows[name].append(value)
    rows = {name: np.array(values, dtype=np.float64) for name, values in rows.items()}
    cap = d["clearance_cap"]
    own = np.minimum(rows["clearance"], cap)
    if road:
        curve = np.repeat(rows["at_rest"].reshape(count_a, count_b).min(axis=0)[None], count_a, axis=0).ravel()
        curve = np.where(curve < d["safety_margin"], -veh["radius"], curve)  # a blocked curve, whatever its depth
        own = (1.0 - d["curve_share"]) * own + d["curve_share"] * np.minimum(own, np.minimum(curve, cap))
    rows["score"] = rows["score"] + d["clearance_weight"] * own
    rows["admissible"] = (rows["clearance"] >= d["safety_margin"]) & (rows["window"] >= 0.0)
    has_candidate = bool(np.any(rows["admissible"]))
    if has_candidate:
        choice = int(np.argmax(np.where(rows["admissible"], rows["score"], -np.inf)))
    elif not road:
        choice = -1  # brake straight: a = -a_max, omega = 0
    elif np.any(rows["window"] >= 0.0):
        choice = int(np.argmax(np.where(rows["window"] >= 0.0, rows["clearance"], -np.inf)))
    else:
        choice = int(np.argmax(rows["window"]))
    return rows, choice, has_candidate
