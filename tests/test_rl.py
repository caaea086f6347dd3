"""The learning environment against the closed loop it is built on (issue 15): the same step, the same metrics,
gymnax's reset and auto-reset, 4,096 environments under one compilation; the policy planner; PPO's pieces."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("gymnax")

from jaxavoid import Params, SimConfig, evaluate, from_arrays, random_road, stack_scenarios  # noqa: E402
from jaxavoid.model.scenarios import paper_road  # noqa: E402
from jaxavoid.model.scene_rules import SceneLimits, scene_params  # noqa: E402
from jaxavoid.planners import decide as planner_decide  # noqa: E402
from jaxavoid.planners import free_sectors, get_planner  # noqa: E402
from jaxavoid.planners.policy import (  # noqa: E402
    PolicyLayout,
    PolicyWeights,
    act,
    nearest_free_direction,
    observe,
    policy_action,
)
from jaxavoid.rl.env import AvoidEnv, EnvState  # noqa: E402
from jaxavoid.sim.carry import initial_carry  # noqa: E402
from jaxavoid.sim.loop import context_of, sense, step  # noqa: E402

HORIZON = 400


@pytest.fixture(scope="module")
def roads():
    return random_road(jax.random.key(7), 12, road=True)


def _carry_after(scenario, steps, config):
    carry = initial_carry(scenario, config)
    one = jax.jit(lambda c: step(c, scenario, Params(), config))
    for _ in range(steps):
        carry, _ = one(carry)
    return carry


def test_env_step_equals_the_loop_step(roads):
    """Direction mode, a = 0, is φ_s = φ_T: the direct planner's decision. Thirty loop steps in, one env step gives
    the loop's next state bit for bit and the same reward terms."""
    config = SimConfig(method="direct", record=True)
    env = AvoidEnv(roads, SimConfig())
    scenario = roads[2]
    carry = _carry_after(scenario, 30, config)
    expected, record = jax.jit(lambda c: step(c, scenario, Params(), config))(carry)
    state = EnvState(time=jnp.asarray(30, jnp.int32), loop=carry.state, index=jnp.asarray(2, jnp.int32))
    _, new, reward, terminated, info = jax.jit(env.step_env)(jax.random.PRNGKey(0), state, jnp.zeros(1),
                                                             env.default_params)
    for got, want in zip(jax.tree_util.tree_leaves(new.loop), jax.tree_util.tree_leaves(expected.state), strict=True):
        np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
    assert float(reward) == float(record.reward)
    assert bool(terminated) == bool(expected.state.done)
    for term in ("goal", "collision", "time", "distance", "angle"):
        step_value = float(getattr(expected.stats, f"reward_{term}")) - float(getattr(carry.stats, f"reward_{term}"))
        assert float(info[f"reward_{term}"]) == pytest.approx(step_value, abs=1e-5)
    assert float(info["reward_distance"]) != 0.0  # the term is live here, not trivially equal


def test_a_scene_speed_limit_rules_the_env_step_as_it_rules_the_loop(roads):
    """A recorded scene's speed limit sets v_max, v_n and the sensing range in the env as in ``evaluate``
    (scene_params from the start speed): one env step equals the loop's step under those parameters, and differs
    from a step under plain Params (a 4 m/s limit against a 8-12 m/s start)."""
    limited = dataclasses.replace(roads, limits=SceneLimits(speed_limit=jnp.full((roads.vehicle.speed.shape[0],),
                                                                                  4.0, jnp.float32)))
    config = SimConfig(method="direct", record=True)
    env = AvoidEnv(limited, SimConfig())
    scenario = limited[2]
    params = scene_params(Params(), scenario.limits, scenario.vehicle.speed)
    carry = initial_carry(scenario)
    expected, _ = jax.jit(lambda c, p: step(c, scenario, p, config))(carry, params)
    unlimited, _ = jax.jit(lambda c, p: step(c, scenario, p, config))(carry, Params())
    state = EnvState(time=jnp.asarray(0, jnp.int32), loop=carry.state, index=jnp.asarray(2, jnp.int32))
    _, new, _, _, _ = jax.jit(env.step_env)(jax.random.PRNGKey(0), state, jnp.zeros(1), env.default_params)
    for got, want in zip(jax.tree_util.tree_leaves(new.loop), jax.tree_util.tree_leaves(expected.state), strict=True):
        np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
    assert float(new.loop.vehicle.speed) != float(unlimited.state.vehicle.speed)


def _through_env(env, scenarios, choose, memory0):
    """Run every scenario (the env's bank) through env.step_env (no auto-reset), actions from ``choose(state,
    memory) -> (action, memory)``; frozen once terminated. Returns the metrics evaluate reports, from the env's
    side."""
    def one(index):
        scenario = env.default_params.bank[index]
        state = EnvState(time=jnp.zeros((), jnp.int32), loop=initial_carry(scenario).state, index=index)

        def body(carry, _):
            state, memory, total, done, outcome = carry
            action, new_memory = choose(state, memory)
            _, new, reward, terminated, info = env.step_env(jax.random.PRNGKey(0), state, action, env.default_params)
            keep = lambda a, b: jax.tree_util.tree_map(lambda x, y: jnp.where(done, y, x), a, b)  # noqa: E731
            success = info["reached"] & ~info["collided"] & ~info["off_road"]
            outcome = jnp.where(done, outcome, jnp.stack([success, info["collided"],
                                                          info["off_road"] & ~info["collided"]]))
            steps = jnp.where(done, 0, 1)
            return (keep(new, state), keep(new_memory, memory), total + jnp.where(done, 0.0, reward),
                    done | terminated, outcome), steps

        init = (state, memory0(scenario), jnp.zeros(()), jnp.zeros((), bool), jnp.zeros(3, bool))
        (_, _, total, _, outcome), steps = jax.lax.scan(body, init, None, length=HORIZON)
        return outcome, total, jnp.sum(steps)

    return jax.jit(jax.vmap(one))(jnp.arange(scenarios.count))


def _check_against_evaluate(metrics, outcome, total, steps):
    np.testing.assert_array_equal(np.asarray(outcome[:, 0]), np.asarray(metrics.success))
    np.testing.assert_array_equal(np.asarray(outcome[:, 1]), np.asarray(metrics.collision))
    np.testing.assert_array_equal(np.asarray(outcome[:, 2]), np.asarray(metrics.off_road))
    np.testing.assert_array_equal(np.asarray(steps), np.asarray(metrics.steps))
    np.testing.assert_allclose(np.asarray(total), np.asarray(metrics.episode_return), rtol=1e-5, atol=1e-4)


def test_the_free_sector_planner_as_a_policy_reproduces_evaluate(roads):
    """The paper's planner drives through the env in the control mode (a / a_max, ω / Ω_max; exact, both are powers
    of two) and keeps its own φ_{s−1}: success, collision, off-road, episode length and return equal evaluate's."""
    env = AvoidEnv(roads, SimConfig(), PolicyLayout(action="control"))
    params, config, planner = Params(), SimConfig(), get_planner("paper")
    assert params.vehicle.max_accel == 4.0 and params.vehicle.max_steer_rate == 1.0

    def choose(state, previous_direction):
        scenario = env.scenario_of(state, env.default_params)
        situation, _, _ = sense(dataclasses.replace(state.loop, previous_direction=previous_direction),
                                scenario, params, config)
        decision = planner_decide(planner, situation, params, context_of(scenario), config)
        action = jnp.stack([decision.control.accel / params.vehicle.max_accel,
                            decision.control.steer_rate / params.vehicle.max_steer_rate])
        return action, decision.direction

    outcome, total, steps = _through_env(env, roads, choose, lambda s: s.vehicle.heading)
    metrics = evaluate(roads, params, config).metrics
    _check_against_evaluate(metrics, outcome, total, steps)
    assert len(set(np.asarray(steps).tolist())) > 3 and int(np.sum(metrics.collision)) > 0  # episodes that differ


def _random_weights(key, layout):
    sizes = (layout.observation_size, *layout.hidden, layout.action_size)
    keys = jax.random.split(key, len(sizes) - 1)
    kernels = tuple(jax.random.normal(k, (a, b)) / np.sqrt(a) for k, a, b in zip(keys, sizes[:-1], sizes[1:],
                                                                                    strict=True))
    return PolicyWeights(kernels=kernels, biases=tuple(jnp.zeros(b) for b in sizes[1:]), layout=layout)


def test_a_policy_drives_the_same_in_the_env_and_as_a_planner(roads):
    """A (random) policy acting on the env's observation and the same weights as SimConfig(method="policy") give
    the same episodes: one observation, one action map, one loop."""
    layout = PolicyLayout(hidden=(16,))
    weights = _random_weights(jax.random.key(3), layout)
    env = AvoidEnv(roads, SimConfig(), layout)

    def choose(state, memory):
        return policy_action(weights, env.get_obs(state, env.default_params)), memory

    outcome, total, steps = _through_env(env, roads, choose, lambda s: jnp.zeros(()))
    metrics = evaluate(roads, Params(policy=weights), SimConfig(method="policy")).metrics
    _check_against_evaluate(metrics, outcome, total, steps)


def test_a_zero_policy_is_the_direct_planner():
    """Output 0 in the direction mode is φ_s = φ_T: every metric of the direct planner, bit for bit."""
    layout = PolicyLayout(hidden=(8,))
    zero = dataclasses.replace(_random_weights(jax.random.key(0), layout),
                               kernels=(jnp.ones((layout.observation_size, 8)), jnp.zeros((8, 1))))
    for scenarios in (random_road(jax.random.key(11), 8, road=True), paper_road(road=True)):
        direct = evaluate(scenarios, Params(), SimConfig(method="direct")).metrics
        policy = evaluate(scenarios, Params(policy=zero), SimConfig(method="policy")).metrics
        for field in dataclasses.fields(direct):
            np.testing.assert_array_equal(np.asarray(getattr(policy, field.name)),
                                          np.asarray(getattr(direct, field.name)), err_msg=field.name)


def test_a_zero_residual_policy_is_the_paper_planner(roads):
    """The residual mode's output 0 is the free-sector planner's own command: every metric of the paper's method, bit
    for bit, through the loop and through the environment's step."""
    layout = PolicyLayout(action="residual", hidden=(8,))
    zero = dataclasses.replace(_random_weights(jax.random.key(0), layout),
                               kernels=(jnp.ones((layout.observation_size, 8)), jnp.zeros((8, 2))))
    paper = evaluate(roads, Params(), SimConfig()).metrics
    policy = evaluate(roads, Params(policy=zero), SimConfig(method="policy")).metrics
    for field in dataclasses.fields(paper):
        np.testing.assert_array_equal(np.asarray(getattr(policy, field.name)), np.asarray(getattr(paper, field.name)),
                                      err_msg=field.name)
    assert 0 < int(np.sum(paper.success)) < len(paper.success)  # episodes that differ
    config = SimConfig(record=True)
    scenario = roads[2]
    carry = _carry_after(scenario, 30, config)
    expected, _ = jax.jit(lambda c: step(c, scenario, Params(), config))(carry)
    env = AvoidEnv(roads, SimConfig(), layout)
    state = EnvState(time=jnp.asarray(30, jnp.int32), loop=carry.state, index=jnp.asarray(2, jnp.int32))
    _, new, _, _, _ = jax.jit(env.step_env)(jax.random.PRNGKey(0), state, jnp.zeros(2), env.default_params)
    for got, want in zip(jax.tree_util.tree_leaves(new.loop), jax.tree_util.tree_leaves(expected.state), strict=True):
        np.testing.assert_array_equal(np.asarray(got), np.asarray(want))


def test_a_residual_action_adds_its_share_of_the_bounds_to_the_planner_command(roads):
    """(a, ω) = (a_p + r·a_1·a_max, ω_p + r·a_2·Ω_max), clipped by eq 9 (hand-computed from the planner's own
    decision), with the planner's φ_s."""
    config, params = SimConfig(), Params()
    layout = PolicyLayout(action="residual", residual_scale=0.25)
    scenario = roads[4]
    carry = _carry_after(scenario, 20, config)
    sim = scene_params(params, scenario.limits, scenario.vehicle.speed)
    situation, _, _ = sense(carry.state, scenario, sim, config)
    context = context_of(scenario)

    @jax.jit
    def both(action):
        return (act(action, situation, sim, layout, context, config),
                planner_decide(get_planner("paper"), situation, sim, context, config))

    vehicle = sim.vehicle
    for action in ([0.4, -0.6], [1.0, 1.0], [-3.0, 0.0]):
        got, rule = both(jnp.asarray(action, jnp.float32))
        a1, a2 = np.clip(action, -1.0, 1.0)
        accel = np.clip(float(rule.control.accel) + 0.25 * a1 * float(vehicle.max_accel),
                        -float(vehicle.max_accel), float(vehicle.max_accel))
        steer_rate = np.clip(float(rule.control.steer_rate) + 0.25 * a2 * float(vehicle.max_steer_rate),
                             -float(vehicle.max_steer_rate), float(vehicle.max_steer_rate))
        assert float(got.control.accel) == pytest.approx(accel, abs=1e-6)
        assert float(got.control.steer_rate) == pytest.approx(steer_rate, abs=1e-6)
        assert float(got.direction) == float(rule.direction)
        assert bool(got.has_candidate) == bool(rule.has_candidate)


def _constant_policy(layout, value):
    """Weights whose output is ``value`` (A,) everywhere: zero kernels, the value in the last bias."""
    weights = _random_weights(jax.random.key(0), layout)
    kernels = tuple(jnp.zeros_like(k) for k in weights.kernels)
    biases = (*weights.biases[:-1], jnp.asarray(value, jnp.float32))
    return dataclasses.replace(weights, kernels=kernels, biases=biases)


def test_a_chosen_direction_given_the_planners_own_choice_is_the_planners_decision(roads):
    """``hard_decision(..., choose=...)`` replaces only eq 19–20's choice: given the free-sector planner's own φ_s
    it is that planner's decision bit for bit, along whole episodes (every 50th step of 200, four roads)."""
    config, params = SimConfig(record=True), Params()
    paper = get_planner("paper")

    @jax.jit
    def both(carry, scenario):
        sim = scene_params(params, scenario.limits, scenario.vehicle.speed)
        situation, _, _ = sense(carry.state, scenario, sim, config)
        context = context_of(scenario)
        own = paper.hard(situation, sim.planner, sim, context, config)
        again = paper.hard(situation, sim.planner, sim, context, config, choose=lambda sectors: sectors.direction)
        return own, again

    one = jax.jit(lambda carry, scenario: step(carry, scenario, params, config)[0])
    compared = 0
    for index in range(4):
        scenario = roads[index]
        carry = initial_carry(scenario, config)
        for n in range(200):
            if n % 50 == 0:
                own, again = both(carry, scenario)
                for got, want in zip(jax.tree_util.tree_leaves(again), jax.tree_util.tree_leaves(own), strict=True):
                    np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
                compared += 1
            carry = one(carry, scenario)
    assert compared == 16


def test_the_nearest_free_direction_is_the_aim_clipped_into_the_nearest_free_gap():
    """Hand-computed, heading 0.3 rad (so that the vehicle frame matters): free gaps [−1, −0.5] and [0.2, 0.6]
    and a gap too narrow to be free, [0.7, 0.72] (vehicle frame)."""
    slots = 3
    empty = jnp.zeros(slots)
    sectors = free_sectors.SectorAnalysis(
        gap_right=jnp.array([-1.0, 0.2, 0.7]), gap_left=jnp.array([-0.5, 0.6, 0.72]),
        free=jnp.array([True, True, False]), narrow=empty > 0, wide=empty > 0, selected=empty > 0,
        candidate_angle=jnp.zeros(3 * slots + 1), candidate_valid=jnp.zeros(3 * slots + 1, bool),
        cost=jnp.zeros(3 * slots + 1), target_free=jnp.asarray(False), direction=jnp.asarray(2.5),
        has_candidate=jnp.asarray(True))
    heading = 0.3
    nearest = jax.jit(lambda s, aim: nearest_free_direction(s, aim, heading))
    for aim, expected in ((0.4, 0.4), (0.0, 0.2), (-0.2, -0.5), (0.71, 0.6), (-2.0, -1.0), (0.65, 0.6)):
        assert float(nearest(sectors, heading + aim)) == pytest.approx(heading + expected, abs=1e-6), aim
    closed = dataclasses.replace(sectors, free=jnp.zeros(slots, bool))
    assert float(nearest(closed, heading + 0.4)) == 2.5  # no free gap: the planner's own φ_s


def test_in_the_free_direction_mode_the_road_rules_hold_the_speed_and_the_aim_stays_free():
    """A car parked in the lane 40 m ahead, an oncoming car 80 m ahead at 8 m/s (the lane tests' gap-acceptance
    scene), and a learner that always aims at the sub-target (a = 0). With the tracking law alone
    (``"direction"``) the car drives into the parked car. In ``"free_direction"`` the road rules hold it: it stops
    in its lane behind the parked car while the oncoming car goes by, its aim is moved to the nearest free
    direction, and it passes and reaches the goal."""
    path = np.array([[0.0, 0.0], [150.0, 0.0]])
    scene = from_arrays(path, [[40.0, 0.0], [80.0, 3.5]], [[0.0, 0.0], [-8.0, 0.0]], [1.0, 1.0], capacity=3,
                        start_speed=10.0, left_edge=path + [0.0, 5.25], right_edge=path - [0.0, 1.75])
    scenarios = stack_scenarios([scene])
    config = SimConfig(method="policy", horizon=400, obstacle_capacity=3, record=True)
    outcomes = {}
    for mode in ("direction", "free_direction"):
        weights = _constant_policy(PolicyLayout(action=mode, hidden=(4,)), [0.0])
        outcomes[mode] = evaluate(scenarios, Params(policy=weights), config)
    blind = outcomes["direction"].metrics
    assert bool(blind.collision[0]) and int(blind.collision_obstacle[0]) == 0
    ruled, trajectory = outcomes["free_direction"].metrics, outcomes["free_direction"].trajectory
    assert bool(ruled.success[0]) and not bool(ruled.collision[0]) and not bool(ruled.off_road[0])
    x, y = np.asarray(trajectory.vehicle.x[0]), np.asarray(trajectory.vehicle.y[0])
    speed = np.asarray(trajectory.vehicle.speed[0])
    before = np.asarray(trajectory.obstacle_position[0, :, 1, 0]) > x - 3.0  # the oncoming car has not passed
    assert np.all(y[before] < 1.75) and float(np.min(speed[before])) < 0.5  # it waited in its lane


def test_the_policy_method_without_weights_is_refused():
    from jaxavoid.core.validation import ValidationError

    with pytest.raises(ValidationError, match="trained weights"):
        evaluate(random_road(jax.random.key(0), 2), Params(), SimConfig(method="policy"))


def test_observation_layout(roads):
    """The documented entries, checked by hand on a built state: an obstacle 10 m straight ahead of a car on the
    path's start heading along it, the right edge 1.75 m − r_v away."""
    layout = PolicyLayout(obstacles=2)
    scenario = roads[0]
    vehicle = scenario.vehicle
    heading = vehicle.heading
    ahead = jnp.stack([vehicle.x + 10.0 * jnp.cos(heading), vehicle.y + 10.0 * jnp.sin(heading)])
    obstacles = dataclasses.replace(scenario.obstacles,
                                    position=scenario.obstacles.position.at[0].set(ahead),
                                    velocity=jnp.zeros_like(scenario.obstacles.velocity),
                                    valid=jnp.zeros_like(scenario.obstacles.valid).at[0].set(True))
    scenario = dataclasses.replace(scenario, obstacles=obstacles, lanes=None)  # a standing obstacle, in no lane
    state = initial_carry(scenario).state
    situation, _, _ = sense(state, scenario, Params(), SimConfig())
    obs = np.asarray(observe(situation, context_of(scenario), Params(), layout))
    assert obs.shape == (layout.observation_size,) == (25,)
    speed = float(vehicle.speed)
    np.testing.assert_allclose(obs[11:17], [10.0 / 30, 0.0, -speed / 15, 0.0, float(obstacles.radius[0]), 1.0],
                               atol=1e-5)
    np.testing.assert_array_equal(obs[17:23], 0.0)  # the second row: nothing else in view
    right = obs[-1] * 5.0
    assert right == pytest.approx(1.75 - 1.0, abs=0.05)
    assert abs(obs[0]) < 0.05 and obs[2] == pytest.approx(1.0, abs=1e-3)  # on the path, along it


def test_the_reset_pool_changes_no_step(roads):
    """gymnax's step with auto-resets, from the reset pool and without it: the same states and rewards, bit for bit
    (a short truncation forces resets), and the same observations up to XLA's fusion: the pool computes a reset's
    observation in another program (the truncation test's tolerance)."""
    env = AvoidEnv(roads, SimConfig())
    plain = env.default_params.replace(max_steps_in_episode=5)
    pooled = env.with_reset_pool(plain)
    assert pooled.reset_pool is not None and plain.reset_pool is None

    def run(params):
        obs, state = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(jax.random.PRNGKey(0), 16), params)

        def body(state, key):
            actions = jax.random.uniform(key, (16, 1), minval=-1.0, maxval=1.0)
            obs, state, reward, terminated, truncated, _ = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
                jax.random.split(key, 16), state, actions, params)
            return state, (obs, reward, truncated)

        return jax.lax.scan(body, state, jax.random.split(jax.random.PRNGKey(1), 12))

    run = jax.jit(run)
    (state_a, out_a), (state_b, out_b) = run(plain), run(pooled)
    assert int(np.sum(np.asarray(out_a[2]))) >= 16  # every environment was reset at least once
    for a, b in zip(jax.tree_util.tree_leaves((state_a, out_a[1:])), jax.tree_util.tree_leaves((state_b, out_b[1:])),
                    strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    np.testing.assert_allclose(np.asarray(out_a[0]), np.asarray(out_b[0]), rtol=0, atol=1e-6)


def test_the_environment_profile_charges_the_step_to_its_stages():
    """``sweeps/rl_throughput.py --profile``: every kernel's time charged once in the own table, and to the stages
    that called it in the inclusive one (the environment's step holds the loop's advance and the observation)."""
    from tests.sweep_scripts import load_sweep

    own, inclusive = load_sweep("rl_throughput").profile_env(16, 3)
    assert sum(share for _, _, share in own) == pytest.approx(1.0)
    shares = {name: share for name, _, share in inclusive}
    assert shares["env.AvoidEnv.step_env"] >= max(shares["loop.advance"], shares["policy.observe"]) > 0
    for name, _, share in own:
        if not name.startswith("("):
            assert shares[name] >= share - 1e-12, name
