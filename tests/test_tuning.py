"""jaxavoid.tune: the reparametrisation keeps every iterate valid, a NaN batch leaves the optimiser untouched,
multi-start runs equal separate runs, the step compiles once, the best held-out parameters come back, and the
``jaxavoid tune`` command refuses bad options and writes loadable results."""

from __future__ import annotations

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxavoid as ja
from jaxavoid import cli
from jaxavoid.experiments.estimators import EstimatorSettings
from jaxavoid.experiments.objectives import Objective
from jaxavoid.experiments.reparametrisation import Reparametrisation
from jaxavoid.experiments.tuning import (
    DEFAULT_NAMES,
    OptimiserSettings,
    check_names,
    make_train_step,
    place_replicated,
    shard_batch,
    tune,
)

HORIZON = 40
KEY = jax.random.key(0)
CONFIG = ja.SimConfig(horizon=HORIZON)
NAMES = ("planner.k1", "planner.k2", "planner.theta_min", "planner.theta_mid", "planner.safety_margin",
         "tracking.k", "tracking.alpha")
TUNABLE = (NAMES + ("planner.k3",) + DEFAULT_NAMES["apf"][:5] + DEFAULT_NAMES["dwa"]
           + ("vehicle.max_steer", "tracking.nominal_speed", "planner.side_bias", "planner.fov"))


@pytest.fixture(scope="module")
def roads():
    return ja.random_road(jax.random.key(21), 16), ja.random_road(jax.random.key(22), 8)


@pytest.mark.parametrize("subset", ["all", "theta_min_alone", "theta_mid_alone"])
def test_reparametrised_values_valid_for_any_raw(subset):
    names = {"all": TUNABLE, "theta_min_alone": ("planner.theta_min", "planner.k1"),
             "theta_mid_alone": ("planner.theta_mid",)}[subset]
    base = ja.Params()
    reparam = Reparametrisation.around(names, base)
    rng = np.random.default_rng(0)
    special = np.array([0.0, 1e30, -1e30, 1e4, -1e4, 88.0, -88.0, 30.0, -30.0])
    raws = np.concatenate([rng.standard_normal((300, len(names))) * 10.0 ** rng.uniform(-2, 3, (300, 1)),
                           np.repeat(special[:, None], len(names), axis=1),
                           rng.choice(special, (200, len(names)))]).astype(np.float32)
    params = jax.jit(jax.vmap(reparam.to_params, in_axes=(0, None)))(jnp.asarray(raws), base)
    ja.params.validate_params(params)  # every field finite and in range, θ_min < θ_mid, for all 509 raws
    # and the map inverts on moderate raws; raw 0 is the starting point for the softplus-mapped names
    moderate = raws[:50].clip(-4, 4)
    for row in moderate[:10]:
        one = reparam.to_params(jnp.asarray(row), base)
        host = ja.Params.from_flat({name: float(value) for name, value in one.flat().items()})
        np.testing.assert_allclose(reparam.to_raw(host), row, rtol=2e-3, atol=2e-3)
    start = reparam.to_params(jnp.asarray(reparam.to_raw(base), jnp.float32), base).flat()
    for name in names:
        np.testing.assert_allclose(float(start[name]), float(base.flat()[name]), rtol=1e-5)


def test_theta_mid_above_theta_min_by_construction():
    reparam = Reparametrisation.around(("planner.theta_min", "planner.theta_mid"), ja.Params())
    for raw in ([30.0, -30.0], [1e30, -1e30], [-1e30, -1e30], [1e30, 1e30]):
        planner = reparam.to_params(jnp.asarray(raw, jnp.float32), ja.Params()).planner
        assert float(planner.theta_min) < float(planner.theta_mid) <= 2 * np.pi


def test_multi_start_equals_separate_runs_and_compiles_once(roads):
    train, heldout = roads
    other = ja.Params().replace(**{"planner.k1": 4.0, "planner.safety_margin": 1.4, "tracking.k": 3.0})
    common = dict(names=NAMES, config=CONFIG, steps=3, batch_size=8, eval_every=2, seed=3, progress=False)
    settings = OptimiserSettings(learning_rate=0.05, steps=3)
    reparam = Reparametrisation.around(NAMES, ja.Params())
    step, _ = make_train_step(reparam, CONFIG.replace(planner_mode="relaxed"), Objective("safety"), 0, settings,
                              EstimatorSettings())
    compiled = step._cache_size()
    both = tune(train, heldout, init=[ja.Params(), other], **common)
    first = tune(train, heldout, init=[ja.Params()], **common)
    after_first = step._cache_size()
    second = tune(train, heldout, init=[other], **common)
    # tune's step is the cached one, compiled once per number of starts, never again per step or per run
    assert after_first - compiled <= 2 and step._cache_size() == after_first
    frame = both.frame()
    for start, alone in ((0, first), (1, second)):
        rows = frame[frame.start == start].reset_index(drop=True)
        separate = alone.frame()
        for column in ("loss", "grad_norm", "heldout") + NAMES:
            np.testing.assert_allclose(rows[column], separate[column], rtol=2e-5, atol=1e-6, err_msg=column)
    # each start's final parameters are its separate run's
    for start, alone in ((0, first), (1, second)):
        mine, theirs = both.final_params[start].flat(), alone.final_params[0].flat()
        for name in NAMES:
            np.testing.assert_allclose(mine[name], theirs[name], rtol=2e-5)
    # the best is the lowest held-out score seen, with the parameters of that row
    judged = frame[np.isfinite(frame.heldout)]
    best = judged.loc[judged.heldout.idxmin()]
    assert both.score == pytest.approx(best.heldout)
    assert (both.step, both.start) == (int(best.step), int(best.start))
    for name in NAMES:
        assert float(both.params.flat()[name]) == pytest.approx(best[name], rel=1e-6)
    assert both.history[0]["step"] == 0 and np.isnan(both.history[0]["loss"])


def test_nan_batch_leaves_the_optimiser_untouched(roads):
    train, _ = roads
    reparam = Reparametrisation.around(NAMES, ja.Params())
    settings = OptimiserSettings(learning_rate=0.05, steps=3)
    step, optimizer = make_train_step(reparam, CONFIG.replace(planner_mode="relaxed"), Objective("safety"), 0,
                                      settings, EstimatorSettings())
    base = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float32), ja.Params())
    raw = jnp.asarray(reparam.to_raw(ja.Params()), jnp.float32)[None, :]
    devices = jax.devices()  # placed as tune() places them, so the step compiled by the test above is reused
    raw, state, base = place_replicated((raw, jax.vmap(optimizer.init)(raw), base), devices)
    batch = train[jnp.arange(8)]
    raw, state, _, _, finite, _ = step(raw, state, base, shard_batch(batch, devices), KEY)  # Adam's moments nonzero now
    assert bool(finite[0])
    vehicle = dataclasses.replace(batch.vehicle, speed=batch.vehicle.speed.at[2].set(jnp.nan))
    poisoned = dataclasses.replace(batch, vehicle=vehicle)  # one scenario of eight with a NaN start speed
    new_raw, new_state, loss, _, finite, _ = step(raw, state, base, shard_batch(poisoned, devices), KEY)
    assert not bool(finite[0]) and not np.isfinite(float(loss[0]))
    np.testing.assert_array_equal(np.asarray(new_raw), np.asarray(raw))
    inner, new_inner = state.inner_state, new_state.inner_state
    for a, b in zip(jax.tree_util.tree_leaves(inner), jax.tree_util.tree_leaves(new_inner), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        assert np.all(np.isfinite(np.asarray(b)))
    assert int(new_state.notfinite_count[0]) == 1
    recovered, _, _, _, finite, _ = step(new_raw, new_state, base, shard_batch(batch, devices), KEY)  # it goes on
    assert bool(finite[0]) and not np.array_equal(np.asarray(recovered), np.asarray(raw))


def test_tune_refuses_bad_input(roads):
    train, heldout = roads
    with pytest.raises(ja.ValidationError, match="relaxation.cost_temperature cannot be tuned"):
        tune(train, heldout, names=("relaxation.cost_temperature",), config=CONFIG, progress=False)
    with pytest.raises(ja.ValidationError, match="needs method='apf'"):
        tune(train, heldout, names=("apf.vortex_gain",), config=CONFIG, progress=False)
    with pytest.raises(ja.ValidationError, match="batch_size must be <= the number of training scenarios"):
        tune(train, heldout, names=NAMES, config=CONFIG, batch_size=17, progress=False)
    with pytest.raises(ja.ValidationError, match="mode must be one of"):
        tune(train, heldout, names=NAMES, config=CONFIG, mode="hard", progress=False)
    with pytest.raises(ja.ValidationError, match="twice"):
        check_names(("planner.k1", "planner.k1"))
    with pytest.raises(ja.ValidationError, match="only read by the paper's planner"):
        check_names(("planner.k1",), "dwa")


@pytest.mark.parametrize(("argv", "message"), [
    (["--steps", "0"], "argument --steps"),
    (["--objective", "speed"], "argument --objective"),
    (["--params", "planner.k1,planner.k9"], "argument --params"),
    (["--params", "reward.eta"], "argument --params"),
    (["--params", "apf.vortex_gain"], "argument --params"),
    (["--batch", "64", "--train", "32"], "argument --batch"),
    (["--learning-rate", "-1"], "argument --learning-rate"),
    (["--mode", "hard"], "argument --mode"),
])
def test_cli_refuses_bad_options(argv, message, capsys, tmp_path):
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["tune", "--out", str(tmp_path / "out")] + argv)
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err


def test_cli_end_to_end(tmp_path, capsys):
    out = tmp_path / "tuned"
    # the settings of the multi-start test, so that the compiled step is reused (and its compile count checked):
    # its roads too, without edges (--no-road). The command's default roads, edges on, are built by
    # test_estimators.test_cli_diagnose_end_to_end.
    status = cli.main(["tune", "--out", str(out), "--train", "16", "--validation", "8", "--heldout", "8",
                       "--steps", "3", "--batch", "8", "--horizon", str(HORIZON), "--eval-every", "2", "--quiet",
                       "--params", ",".join(NAMES), "--no-road"])
    assert status == 0
    printed = capsys.readouterr().out
    assert "after - before (paired)" in printed and "objective change after − before" in printed
    tuned = ja.Params.from_json(out / "tuned_params.json")
    assert set(json.loads((out / "tuned_params.json").read_text())) == set(ja.parameter_names())
    assert np.isfinite(float(tuned.planner.k1))
    header = (out / "before_after.csv").read_text().splitlines()[0]
    assert header.startswith("metric,before_n,before_mean")
    assert (out / "learning_curves.png").stat().st_size > 1000
    assert len((out / "history.csv").read_text().splitlines()) == 1 + 4  # steps 0 to 3
