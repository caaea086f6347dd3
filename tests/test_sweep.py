"""The sweep runner: rows equal direct evaluation, one compilation for all chunks, SIGKILL and resume, 1 vs 2
devices, host aggregates, directory refusals and the ``jaxavoid sweep`` command.

Every sweep here shares one static configuration and chunk shape (4 parameter sets × 7 scenarios × 80 steps), so
the closed loop compiles once per process.
"""

from __future__ import annotations

import copy
import json
import os
import select
import signal
import subprocess
import sys
import textwrap

import jax
import numpy as np
import pandas as pd
import pytest

import jaxavoid as ja
from jaxavoid.experiments.sweep import run_sweep
from jaxavoid.experiments.sweep_spec import load_spec
from jaxavoid.experiments.sweep_storage import SweepDirectoryError, load_results
from jaxavoid.model.metrics import METRIC_NAMES
from jaxavoid.sim import loop

SPEC = {
    "method": "paper",
    "chunk_size": 4,
    "keep_scenarios": True,
    "sampler": {"name": "grid"},
    # 5 × 2 = 10 sets: chunks of 4, 4 and 2 (+2 padding)
    "parameters": {"planner.k1": {"values": [2.0, 3.5, 5.0, 6.5, 8.0]},
                   "planner.safety_margin": {"values": [0.3, 1.2]}},
    "fixed": {"reward.beta": -0.3},
    # a short road, so that 80 steps (4 s) reach the obstacles and the goal: outcomes differ between the sets
    "scenarios": {"generator": "random_road", "count": 7, "seed": 0, "road_length": 40.0, "num_obstacles": [2, 4]},
    "config": {"horizon": 80, "obstacle_capacity": 4},
}
SETS, SCENES, CHUNK = 10, 7, 4


def single_device():
    return jax.devices()[:1]


def subprocess_env(device_count: int) -> dict:
    """The environment of a child Python that imports this jaxavoid on ``device_count`` CPU devices."""
    env = dict(os.environ)
    flags = [f for f in env.get("XLA_FLAGS", "").split() if not f.startswith("--xla_force_host_platform_device_count")]
    env["XLA_FLAGS"] = " ".join(flags + [f"--xla_force_host_platform_device_count={device_count}"])
    env["JAX_PLATFORMS"] = "cpu"
    package_root = os.path.dirname(os.path.dirname(os.path.abspath(ja.__file__)))
    env["PYTHONPATH"] = os.pathsep.join([package_root] + [p for p in [env.get("PYTHONPATH")] if p])
    return env


_CHILD = """
import json, sys, time
import jax
import jaxavoid
from jaxavoid.experiments.sweep import run_sweep

spec, out, hold_after = json.loads(sys.argv[1]), sys.argv[2], int(sys.argv[3])
assert len(jax.devices()) == int(sys.argv[4]), jax.devices()

def on_chunk(k, part):
    print("stored", k, flush=True)
    if k == hold_after:
        time.sleep(600)  # the parent kills us here, with the next chunk already dispatched

run_sweep(spec, out, progress=False, on_chunk=on_chunk)
print("done", jaxavoid.__file__, flush=True)
"""


def run_child(tmp_path, spec, out, *, device_count, hold_after=-1):
    script = tmp_path / "child.py"
    script.write_text(_CHILD)
    return subprocess.Popen([sys.executable, str(script), json.dumps(spec), str(out), str(hold_after),
                             str(device_count)], env=subprocess_env(device_count), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The uninterrupted sweep on one device, and evaluate's cache size before and after it."""
    out = tmp_path_factory.mktemp("reference")
    before = loop._evaluate_jit._cache_size()
    results = run_sweep(SPEC, out, progress=False, devices=single_device())
    return results, loop._evaluate_jit._cache_size() - before


def direct_metrics():
    """Independent expectation: every set as its own Params, stacked and evaluated in one call."""
    spec = load_spec(SPEC)
    sets = [ja.Params().replace(**{"reward.beta": -0.3, "planner.k1": k1, "planner.safety_margin": margin})
            for k1 in (2.0, 3.5, 5.0, 6.5, 8.0) for margin in (0.3, 1.2)]
    episode = ja.evaluate(spec.build_scenarios(), ja.stack_params(sets), spec.build_config(), devices=single_device())
    return {name: np.asarray(getattr(episode.metrics, name)) for name in METRIC_NAMES}


def test_rows_are_the_direct_evaluation_of_every_set(reference):
    results, _ = reference
    rows = results.scenario_rows
    assert results.complete and len(rows) == SETS * SCENES
    assert not rows.duplicated(["set", "scenario"]).any()
    np.testing.assert_array_equal(rows["set"], np.repeat(np.arange(SETS), SCENES))
    np.testing.assert_array_equal(rows["scenario"], np.tile(np.arange(SCENES), SETS))
    np.testing.assert_array_equal(rows["planner.k1"], np.repeat(np.repeat([2.0, 3.5, 5.0, 6.5, 8.0], 2), SCENES))
    expected = direct_metrics()
    for name in METRIC_NAMES:
        got = rows[name].to_numpy().reshape(SETS, SCENES)
        np.testing.assert_allclose(got, expected[name], rtol=1e-6, atol=1e-6, equal_nan=True, err_msg=name)
    outcomes = rows.groupby("set")[["success", "collision", "timeout"]].mean()
    assert outcomes["success"].nunique() > 1 or outcomes["collision"].nunique() > 1, "sets should differ"
    assert sorted(os.listdir(results.out_dir / "parts")) == [f"chunk-{k:05d}.parquet" for k in range(3)]


def test_all_chunks_including_the_padded_last_compile_evaluate_once(reference):
    _, compiled = reference
    assert compiled == 1, f"the sweep's three chunks (the last one padded) compiled evaluate {compiled} times"


def test_aggregates_are_the_per_set_statistics_of_the_rows(reference, tmp_path):
    results, _ = reference
    rows, aggregate = results.scenario_rows, results.aggregate
    grouped = rows.groupby("set")
    np.testing.assert_allclose(aggregate["success_rate"], grouped["success"].mean())
    np.testing.assert_allclose(aggregate["collision_rate"], grouped["collision"].mean())
    finite = rows.assign(ttg=rows["time_to_goal"].where(np.isfinite(rows["time_to_goal"]))).groupby("set")["ttg"]
    np.testing.assert_array_equal(aggregate["time_to_goal_n"], finite.count())
    np.testing.assert_allclose(aggregate["time_to_goal_mean"], finite.mean(), equal_nan=True)
    path = grouped["path_length"]
    half = 1.96 * path.std(ddof=1) / np.sqrt(SCENES)
    np.testing.assert_allclose(aggregate["path_length_std"], path.std(ddof=1), rtol=1e-6)
    np.testing.assert_allclose(aggregate["path_length_ci_low"], path.mean() - half, rtol=1e-6)
    np.testing.assert_allclose(aggregate["path_length_ci_high"], path.mean() + half, rtol=1e-6)
    # the same sweep storing only per-set aggregates (computed on the host per chunk) gives the same table
    spec = copy.deepcopy(SPEC) | {"keep_scenarios": False}
    compact = run_sweep(spec, tmp_path / "compact", progress=False, devices=single_device())
    assert compact.scenario_rows is None
    pd.testing.assert_frame_equal(compact.aggregate, aggregate, check_exact=False, rtol=1e-12)
    on_disk = pd.read_parquet(tmp_path / "compact" / "aggregate.parquet")
    pd.testing.assert_frame_equal(on_disk, aggregate, check_exact=False, rtol=1e-12)
    assert (tmp_path / "compact" / "aggregate.csv").read_text().startswith("set,planner.k1,planner.safety_margin,")


def test_sigkill_then_resume_gives_the_uninterrupted_rows(reference, tmp_path):
    out = tmp_path / "killed"
    child = run_child(tmp_path, SPEC, out, device_count=1, hold_after=0)
    try:
        ready, _, _ = select.select([child.stdout], [], [], 180)
        assert ready, "the child stored no chunk within 180 s"
        line = child.stdout.readline()
        assert line.strip() == "stored 0", f"child said {line!r}; stderr: {child.stderr.read()}"
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=30)
    finally:
        if child.poll() is None:
            child.kill()
        child.stdout.close()
        child.stderr.close()
    assert child.returncode == -signal.SIGKILL
    parts = out / "parts"
    assert sorted(p.name for p in parts.iterdir()) == ["chunk-00000.parquet"]
    first = (parts / "chunk-00000.parquet").stat()
    (parts / ".chunk-00001.parquet.x1y2.tmp").write_bytes(b"PAR1 half a part")  # as if killed mid-write
    with pytest.raises(SweepDirectoryError, match="already holds this sweep; resume it"):
        run_sweep(SPEC, out, progress=False, devices=single_device())

    resumed = run_sweep(SPEC, out, resume=True, progress=False, devices=single_device())
    assert resumed.computed_chunks == 2 and resumed.complete
    assert (parts / "chunk-00000.parquet").stat().st_mtime_ns == first.st_mtime_ns, "chunk 0 was recomputed"
    assert sorted(p.name for p in parts.iterdir()) == [f"chunk-{k:05d}.parquet" for k in range(3)]
    expected = reference[0].scenario_rows
    assert not resumed.scenario_rows.duplicated(["set", "scenario"]).any()
    pd.testing.assert_frame_equal(resumed.scenario_rows, expected, check_exact=True)
    pd.testing.assert_frame_equal(load_results(out).aggregate, reference[0].aggregate, check_exact=True)
    again = run_sweep(SPEC, out, resume=True, progress=False, devices=single_device())
    assert again.computed_chunks == 0
    pd.testing.assert_frame_equal(again.scenario_rows, expected, check_exact=True)


def test_two_devices_give_the_same_rows(reference, tmp_path):
    out = tmp_path / "two"
    child = run_child(tmp_path, SPEC, out, device_count=2)
    stdout, stderr = child.communicate(timeout=180)
    assert child.returncode == 0, f"child failed:\n{stdout}\n{stderr}"
    assert f"done {os.path.abspath(ja.__file__)}" in stdout, "the child imported another jaxavoid"
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["run"]["devices"] == 2
    two, one = load_results(out).scenario_rows, reference[0].scenario_rows
    for name in one.columns:
        if one[name].dtype.kind in "biu":
            np.testing.assert_array_equal(two[name], one[name], err_msg=name)
        else:
            np.testing.assert_allclose(two[name], one[name], rtol=1e-5, atol=1e-5, equal_nan=True, err_msg=name)


def test_eta_changes_the_return_linearly_and_nothing_else(tmp_path):
    """η weights eq 16's progress term only: trajectories and safety metrics cannot depend on it, and the return is
    affine in η (r^d = η·Σ Δdistance)."""
    spec = copy.deepcopy(SPEC) | {"keep_scenarios": False,
                                  "parameters": {"reward.eta": {"values": [-0.5, -2.0, -4.0]}}}
    aggregate = run_sweep(spec, tmp_path / "eta", progress=False, devices=single_device()).aggregate
    for column in ("success_rate", "collision_rate", "path_length_mean", "min_clearance_mean", "steps_mean"):
        assert aggregate[column].nunique() == 1, column
    eta, returns = aggregate["reward.eta"].to_numpy(), aggregate["episode_return_mean"].to_numpy()
    slope = (returns[1] - returns[0]) / (eta[1] - eta[0])
    assert returns[2] == pytest.approx(returns[0] + slope * (eta[2] - eta[0]), rel=1e-4)
    assert abs(slope) > 1.0, "η should matter for the return"


def test_morris_sweep_and_a_plain_table_through_the_runner(tmp_path):
    spec = copy.deepcopy(SPEC) | {"keep_scenarios": False, "sampler": {"name": "morris", "samples": 2, "levels": 4},
                                  "parameters": {"planner.safety_margin": {"bounds": [0.3, 1.2]},
                                                 "reward.eta": {"bounds": [-4.0, -0.5]}},
                                  "outputs": ["path_length", "mean_return"]}
    results = run_sweep(spec, tmp_path / "morris", progress=False, devices=single_device())
    assert len(results.aggregate) == 2 * (2 + 1)
    indices = ja.sensitivity.analyse_sweep(results).set_index(["output", "parameter"])
    assert indices.loc[("path_length", "reward.eta"), "mu_star"] == 0.0, "η cannot change the path"
    assert indices.loc[("mean_return", "reward.eta"), "mu_star"] > 0.0
    # the objects API: a plain table of parameter sets, scenarios and config given directly
    loaded = load_spec(SPEC)
    table = pd.DataFrame({"planner.k1": [2.0, 8.0], "planner.safety_margin": [0.3, 1.2]})
    direct = ja.sweep.run_design(table, loaded.build_scenarios(), tmp_path / "table", config=loaded.build_config(),
                                 base=loaded.base_params(), chunk_size=CHUNK, progress=False,
                                 devices=single_device())
    assert direct.design.sampler == "table" and direct.manifest["sweep"]["scenarios"]["spec"] is None
    reference_rows = run_sweep(SPEC, tmp_path / "again", progress=False, devices=single_device()).aggregate
    expected = reference_rows[reference_rows["set"].isin([0, 9])].reset_index(drop=True)  # (2, 0.3) and (8, 1.2)
    pd.testing.assert_frame_equal(direct.aggregate.drop(columns="set"), expected.drop(columns="set"))


def test_input_evaluate_would_refuse_is_refused_before_anything_is_written(tmp_path):
    loaded = load_spec(SPEC)
    scenarios = loaded.build_scenarios()  # obstacle capacity 4
    table = {"planner.k1": [2.0, 3.0]}
    with pytest.raises(ja.ValidationError, match="obstacle"):
        ja.sweep.run_design(table, scenarios, tmp_path / "capacity", config=ja.SimConfig(horizon=80),
                            progress=False)
    unchecked = ja.samplers.Design("table", ("planner.theta_min",), np.array([[0.1], [0.7]]))  # built by hand
    with pytest.raises(ja.ValidationError, match="planner.theta_min must be < planner.theta_mid"):
        ja.sweep.run_design(unchecked, scenarios, tmp_path / "theta", config=loaded.build_config(), progress=False)
    assert not (tmp_path / "capacity").exists() and not (tmp_path / "theta").exists()


def test_directories_holding_something_else_are_refused(reference, tmp_path):
    other = copy.deepcopy(SPEC)
    other["parameters"]["planner.k1"]["values"] = [2.0, 3.0]
    with pytest.raises(SweepDirectoryError, match="holds a different sweep .*design"):
        run_sweep(other, reference[0].out_dir, resume=True, progress=False)
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    with pytest.raises(SweepDirectoryError, match="is not empty and holds no sweep"):
        run_sweep(SPEC, foreign, progress=False)
    assert sorted(os.listdir(foreign)) == ["notes.txt"]


SOBOL_TOML = """
chunk_size = 4
outputs = ["success_rate", "mean_return", "path_length"]
[sampler]
name = "sobol"
samples = 2
seed = 5
[parameters]
"planner.k1" = { bounds = [2.0, 8.0] }
"reward.eta" = { bounds = [-4.0, -0.5] }
[fixed]
"reward.beta" = -0.3
[scenarios]
count = 7
seed = 0
road_length = 40.0
num_obstacles = [2, 4]
[config]
horizon = 80
obstacle_capacity = 4
"""


def test_cli_sweep_writes_its_files_and_prints_the_indices(tmp_path, capsys):
    from jaxavoid.cli import main

    spec = tmp_path / "tiny.toml"
    spec.write_text(textwrap.dedent(SOBOL_TOML))
    out = tmp_path / "out"
    assert main(["sweep", str(spec), "--out", str(out), "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "8 parameter sets (sobol, 2 parameters)" in printed
    assert "Sobol indices" in printed and "planner.k1" in printed
    for name in ("manifest.json", "design.parquet", "aggregate.parquet", "aggregate.csv", "sobol_indices.csv",
                 "sobol_indices.png"):
        assert (out / name).is_file(), name
        assert str(out / name) in printed or name in ("manifest.json", "design.parquet")
    assert sorted(os.listdir(out / "parts")) == ["chunk-00000.parquet", "chunk-00001.parquet"]
    indices = pd.read_csv(out / "sobol_indices.csv")
    assert len(indices) == 3 * 2 and set(indices["parameter"]) == {"planner.k1", "reward.eta"}
    path_rows = indices[indices["output"] == "path_length"].set_index("parameter")
    assert path_rows.loc["reward.eta", "ST"] == pytest.approx(0.0, abs=1e-12), "η cannot change the path"

    assert main(["sweep", str(spec), "--out", str(out), "--quiet"]) == 2
    error = capsys.readouterr().err
    assert "already holds this sweep" in error and len(error.strip().splitlines()) == 1
    assert main(["sweep", str(spec), "--out", str(out), "--quiet", "--resume"]) == 0
    assert "0 of 2 chunks computed" in capsys.readouterr().out


def test_cli_refuses_a_malformed_spec_in_one_line(tmp_path, capsys):
    from jaxavoid.cli import main

    spec = tmp_path / "bad.toml"
    spec.write_text('[sampler]\nname = "grid"\n[parameters]\n"planner.k1" = { values = [] }\n')
    assert main(["sweep", str(spec), "--out", str(tmp_path / "never")]) == 2
    error = capsys.readouterr().err
    assert error.strip() == "jaxavoid sweep: error: parameters.planner.k1.values is empty; list at least one value"
    assert not (tmp_path / "never").exists()
