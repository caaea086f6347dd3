"""The learning scenario bank (issue 15, item 1): its sources parse and are refused naming the field, a mixed bank
of random roads, the paper's road and suites is drawn row by row from every source, and padding a scene to a
bank's sizes changes no step of the environment."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("gymnax")

from jaxavoid import SimConfig, paper_road, random_road, suite  # noqa: E402
from jaxavoid.cli import main  # noqa: E402
from jaxavoid.core.validation import ValidationError  # noqa: E402
from jaxavoid.model.padding import pad_scenarios, scene_sizes  # noqa: E402
from jaxavoid.model.scenarios import concatenate_scenarios  # noqa: E402
from jaxavoid.planners.policy import PolicyLayout  # noqa: E402
from jaxavoid.rl.bank import build_bank, parse_bank  # noqa: E402
from jaxavoid.rl.env import AvoidEnv, EnvState  # noqa: E402
from jaxavoid.rl.ppo import PPOConfig, build_env  # noqa: E402
from jaxavoid.rl.training import spec_from_toml  # noqa: E402
from jaxavoid.sim.carry import initial_carry  # noqa: E402

MIXED = ("random:4", "paper", "suite:narrow-v1:3:3")  # the same 3 suite scenes as the padding test: one compile
LAYOUT = PolicyLayout(obstacles=3, hidden=(8,))
STEPS = 120


def test_the_bank_parses_from_the_config_and_toml(tmp_path):
    config = PPOConfig(bank=list(MIXED), layout=LAYOUT)
    assert config.bank == MIXED and hash(config)  # a list becomes a tuple: the config stays hashable
    assert [s.kind for s in parse_bank(MIXED)] == ["random", "paper", "suite"]
    assert PPOConfig().bank == ("random",)
    path = tmp_path / "bank.toml"
    path.write_text('[ppo]\nbank = ["random:8", "paper:static", "suite:cutin-v1:5"]\n')
    spec = spec_from_toml(path)
    assert spec.ppo.bank == ("random:8", "paper:static", "suite:cutin-v1:5")
    assert spec.describe()["ppo"]["bank"] == list(spec.ppo.bank)  # a checkpoint of another bank is refused


@pytest.mark.parametrize("bank, message", [
    (["random:0"], "'random:0' has a count '0'"),
    (["suite:nope-v1:3"], "unknown suite 'nope-v1'"),
    (["suite:narrow-v1:6"], "the level '6'"),
    (["suite:narrow-v1:3:2000"], "a count '2000'"),
    (["paper:car"], "obstacle kind 'car'"),
    (["file:scenes.npz"], "is not a source"),
    (["random", "random:16"], "repeats a source"),
    ([], "non-empty list"),
    ("random", "non-empty list"),
    ([3], "is not a string"),
])
def test_bad_banks_are_refused_naming_the_field(bank, message):
    with pytest.raises(ValidationError, match="ppo.bank") as error:
        PPOConfig(bank=bank)
    assert message in str(error.value)
    if isinstance(bank, list) and bank and isinstance(bank[0], str) and not bank[0].startswith("random"):
        assert "suite:NAME:LEVEL" in str(error.value) and "narrow-v1" in str(error.value)  # the allowed forms


def test_the_cli_refuses_a_bad_bank_in_one_line(tmp_path, capsys):
    assert main(["train", "--out", str(tmp_path / "out"), "--bank", "random:8,suite:narrow-v1:9",
                 "--no-progress"]) == 2
    error = capsys.readouterr().err.strip()
    assert len(error.splitlines()) == 1 and error.startswith("jaxavoid train: error: ppo.bank:")
    assert "level '9'" in error


def test_a_mixed_bank_holds_every_source_padded_and_draws_each():
    bank, rows = build_bank(MIXED, bank_seed=3)
    assert rows == ((0, 4), (4, 7), (7, 10))
    sources = [random_road(jax.random.key(3), 4, road=True), paper_road(road=True), suite("narrow-v1", 3, 3)]
    assert scene_sizes(bank) == (16, 8, 15)  # the random roads' M and K, every source's N
    for source, (start, stop) in zip(sources, rows, strict=True):
        m, _, k = scene_sizes(source)
        part = bank[start:stop]
        np.testing.assert_array_equal(np.asarray(part.path.points[:, :m]), np.asarray(source.path.points))
        np.testing.assert_array_equal(np.asarray(part.path.points[:, m:]),  # repeats of the goal
                                      np.repeat(np.asarray(source.path.points[:, -1:]), 16 - m, axis=1))
        np.testing.assert_array_equal(np.asarray(part.edges.start[:, :, :k]), np.asarray(source.edges.start))
        assert not np.any(np.asarray(part.edges.valid[:, :, k:]))
        np.testing.assert_array_equal(np.asarray(part.obstacles.position), np.asarray(source.obstacles.position))
    env = build_env(PPOConfig(bank=MIXED, bank_seed=3, layout=LAYOUT))
    _, states = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(jax.random.split(jax.random.PRNGKey(0), 256),
                                                                env.default_params)
    # which bank row each reset drew: its path and obstacles identify it
    signature = lambda s: np.concatenate([np.asarray(s.path.points).reshape(s.count, -1),  # noqa: E731
                                          np.asarray(s.obstacles.position).reshape(s.count, -1)], axis=1)
    drawn = signature(jax.vmap(env.scenario_of, in_axes=(0, None))(states, env.default_params))
    table = signature(bank)
    index = np.array([np.flatnonzero(np.all(table == row, axis=1))[0] for row in drawn])
    np.testing.assert_array_equal(index, np.asarray(states.index))  # the state's row is the scenario it drives
    assert set(index) == set(range(bank.count))  # 256 draws over 10 rows: every row, so every source
    counts = np.bincount(index, minlength=bank.count)
    assert counts.min() >= 10  # uniform over rows (expected 25.6 each; P(any row < 10) < 1e-3)
    chosen = jax.tree_util.tree_map(lambda leaf: leaf[int(np.argmax(index == 5))], states)
    for x, y in zip(jax.tree_util.tree_leaves(chosen.loop), jax.tree_util.tree_leaves(initial_carry(bank[5]).state),
                    strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def _rollouts(env: AvoidEnv, batch, actions):
    """Every row of ``batch`` stepped with each action sequence of ``actions`` (C, T, A) through ``step_env`` (no
    auto-reset), in one compiled call: the observations, rewards, ends, reward terms and loop states
    (C, rows, T, ...)."""
    params = env.default_params

    def one(index, actions):
        scenario = jax.tree_util.tree_map(lambda leaf: leaf[index], params.bank)
        state = EnvState(time=jnp.zeros((), jnp.int32), loop=initial_carry(scenario).state, index=index)

        def body(state, action):
            obs, state, reward, terminated, info = env.step_env(None, state, action, params)
            return state, (obs, reward, terminated, info, state.loop)

        return jax.lax.scan(body, state, actions)[1]

    return jax.jit(jax.vmap(jax.vmap(one, in_axes=(0, None)), in_axes=(None, 0)))(jnp.arange(batch.count), actions)


def _padded_pair(name: str, lanes: bool):
    if name == "paper":
        batch = concatenate_scenarios([paper_road(kind=kind, road=True) for kind in ("static", "vehicle",
                                                                                      "pedestrian")])
    elif name == "narrow":
        batch = suite("narrow-v1", 3, 3)
    else:
        batch = random_road(jax.random.key(5), 3, road=True)
        assert batch.lanes is not None and np.asarray(batch.lanes.follows).any()
    m, n, k = scene_sizes(batch)
    padded = pad_scenarios(batch, points=m + 7, capacity=n + 4, edge_segments=k + 7, lanes=lanes)
    assert scene_sizes(padded) == (m + 7, n + 4, k + 7)
    plain = AvoidEnv(batch, SimConfig(), LAYOUT)
    wide = AvoidEnv(padded, SimConfig(obstacle_capacity=n + 4), LAYOUT)
    actions = jnp.stack([jnp.zeros((STEPS, 1)), 0.6 * jax.random.normal(jax.random.key(4), (STEPS, 1))])
    return _rollouts(plain, batch, actions), _rollouts(wide, padded, actions)


def _assert_same_steps(expected, got, compare):
    done = np.asarray(expected[2])
    assert np.array_equal(done, np.asarray(got[2]))
    alive = np.cumsum(np.cumsum(done, axis=2), axis=2) <= 1  # every step up to and including the first end
    assert np.all(alive.sum(axis=2) > 10)  # every episode runs a while
    expected_leaves = dict(jax.tree_util.tree_flatten_with_path(expected)[0])
    got_leaves = dict(jax.tree_util.tree_flatten_with_path(got)[0])
    extra = set(got_leaves) - set(expected_leaves)
    # lane traffic on one side only: its loop states also carry the obstacles' velocity, which must be what moved them
    assert {jax.tree_util.keystr(path) for path in extra} <= {"[4].obstacle_velocity"}
    for path in extra:
        position = np.asarray(got_leaves[path[:1] + (jax.tree_util.GetAttrKey("obstacle_position"),)])
        velocity = np.asarray(got_leaves[path])
        both = alive[..., 1:] & ~done[..., :-1]  # steps t and t + 1 of a running episode
        np.testing.assert_allclose(np.diff(position, axis=2)[both], SimConfig().dt * velocity[:, :, :-1][both],
                                   rtol=0, atol=1e-5)
    assert set(expected_leaves) <= set(got_leaves)
    for key, x in expected_leaves.items():
        x, y = np.asarray(x), np.asarray(got_leaves[key])
        if x.shape != y.shape:  # a leaf with obstacle rows: the padded rows are extra
            axis = next(i for i, (a, b) in enumerate(zip(x.shape, y.shape, strict=True)) if a != b)
            y = np.take(y, np.arange(x.shape[axis]), axis=axis)
        compare(x[alive], y[alive])


@pytest.mark.parametrize("name", ["paper", "narrow"])
def test_padding_a_scene_changes_no_step(name):
    """The paper's roads (M = 2, K = 1) and suite scenes (M = 9, K = 8), padded beyond a bank's sizes (M + 7
    vertices, 12 obstacle rows, K + 7 edge segments): the same observations, rewards, ends, reward terms and loop
    states bit for bit until each episode ends, with a = 0 (the direct decision) and with random actions."""
    _assert_same_steps(*_padded_pair(name, lanes=False), np.testing.assert_array_equal)


@pytest.mark.parametrize("name", ["paper", "random"])
def test_lane_traffic_pads_and_joins_without_changing_a_step(name):
    """Random roads' lane traffic padded with the rest (lanes M + 7 vertices, 12 rows), and the paper's roads given
    lane traffic that no row follows (what a bank mixing them with random roads does): the same ends bit for bit,
    and the same values to float32 rounding. Not bit for bit: the lane arithmetic is a different XLA program,
    whose fused float32 code may round the last place differently (measured: 1e-10 m in 4 of 34,441 values)."""
    def close(x, y):
        if x.dtype == np.bool_ or np.issubdtype(x.dtype, np.integer):
            np.testing.assert_array_equal(x, y)
        else:
            np.testing.assert_allclose(y, x, rtol=1e-6, atol=1e-6)

    expected, got = _padded_pair(name, lanes=name == "paper")
    _assert_same_steps(expected, got, close)


def test_recorded_scenes_are_not_padded_into_a_bank():
    batch = paper_road(road=True)
    recorded = dataclasses.replace(batch, obstacle_ids=jnp.zeros((batch.count, 8), jnp.int32))
    with pytest.raises(ValidationError, match="synthetic scenes only"):
        pad_scenarios(recorded, points=4, capacity=8, edge_segments=2)
    with pytest.raises(ValidationError, match="cannot shrink"):
        pad_scenarios(batch, points=1, capacity=8, edge_segments=2)


def test_a_recorded_file_is_a_bank_of_its_own_replayed_by_the_env(tmp_path):
    """``recorded:FILE:COUNT`` holds the file's first COUNT scenes leaf for leaf, and the environment replays
    their recording: the obstacles after step t are the recording's row t + 1."""
    from jaxavoid import save_scenarios
    from tests.test_scene_file import assert_same_batch, recorded_batch

    scenes = recorded_batch(count=3, steps=30)
    path = save_scenarios(tmp_path / "recorded.npz", scenes, dt=SimConfig().dt)
    config = PPOConfig(bank=[f"recorded:{path}:2"], layout=LAYOUT, horizon=20)
    bank, rows = build_bank(config.bank)
    assert rows == ((0, 2),)
    assert_same_batch(bank, scenes[:2])
    env = build_env(config)
    out = _rollouts(env, bank, jnp.zeros((1, 20, 1)))
    position = np.asarray(out[4].obstacle_position)[0]  # (rows, T, N, 2)
    valid = np.asarray(scenes.obstacles.valid[:2])
    recorded = np.asarray(scenes.recording.position[:2, 1:21])
    for row in range(2):
        assert valid[row].any()
        np.testing.assert_array_equal(position[row][:, valid[row]], recorded[row][:, valid[row]])
    assert np.all(np.isfinite(np.asarray(out[1])))  # the rewards

    synthetic = save_scenarios(tmp_path / "synthetic.npz", random_road(jax.random.key(0), 2, road=True), dt=0.05)
    coarse = save_scenarios(tmp_path / "coarse.npz", scenes, dt=0.1)
    for bank, message in [([f"recorded:{path}", "random:4"], "a recorded source is a bank of its own"),
                          ([f"recorded:{coarse}"], "resampled at dt = 0.1 s"),
                          ([f"recorded:{tmp_path / 'absent.npz'}"], "no such file")]:
        with pytest.raises(ValidationError, match="ppo.bank") as error:
            PPOConfig(bank=bank)
        assert message in str(error.value)
    with pytest.raises(ValidationError, match="holds synthetic scenes"):
        build_bank([f"recorded:{synthetic}"])
    with pytest.raises(ValidationError, match="fewer than the 9 asked for"):
        build_bank([f"recorded:{path}:9"])
