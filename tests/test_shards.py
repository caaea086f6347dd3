"""Sharded sweeps: ``--shard 0/2`` and ``--shard 1/2`` run at once into one folder equal the single-process sweep;
a shard runs exactly the chunks k with k mod N = I; the manifest does not record the shard; bad shards are refused.

Every sweep here (and in test_storage_faults.py and test_ray.py, which import this spec) has one static
configuration and chunk shape (3 parameter sets × 3 scenarios × 40 steps), so the closed loop compiles once per
process. The two shard processes start JAX and compile once each, at the same time: the slowest test here, 90 s
on two cores shared with other work (no way around two fresh processes: the test is that two run at once).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pandas as pd
import pytest

import jaxavoid as ja
from jaxavoid.cli import main
from jaxavoid.experiments.sweep import run_sweep
from jaxavoid.experiments.sweep_storage import SweepDirectoryError, load_results

SPEC = {
    "method": "paper",
    "chunk_size": 3,
    "keep_scenarios": True,
    "sampler": {"name": "grid"},
    # 4 × 2 = 8 sets: chunks of 3, 3 and 2 (+1 padding); shard 0/2 runs chunks 0 and 2, shard 1/2 chunk 1
    "parameters": {"planner.k1": {"values": [2.0, 4.0, 6.0, 8.0]},
                   "planner.safety_margin": {"values": [0.3, 1.2]}},
    "scenarios": {"generator": "random_road", "count": 3, "seed": 1, "road_length": 30.0, "num_obstacles": [1, 3]},
    "config": {"horizon": 40, "obstacle_capacity": 4},
}
SPEC_TOML = """
method = "paper"
chunk_size = 3
keep_scenarios = true
[sampler]
name = "grid"
[parameters]
"planner.k1" = { values = [2.0, 4.0, 6.0, 8.0] }
"planner.safety_margin" = { values = [0.3, 1.2] }
[scenarios]
generator = "random_road"
count = 3
seed = 1
road_length = 30.0
num_obstacles = [1, 3]
[config]
horizon = 40
obstacle_capacity = 4
"""
CHUNKS = 3


def child_env() -> dict:
    """A child Python that imports this checkout's jaxavoid, on as many CPU devices as this process (the default
    split of :func:`jaxavoid.core.config.configure_cpu`): its rows are then bit for bit this process's."""
    env = dict(os.environ)
    env["JAX_PLATFORMS"] = "cpu"
    package_root = os.path.dirname(os.path.dirname(os.path.abspath(ja.__file__)))
    env["PYTHONPATH"] = os.pathsep.join([package_root] + [p for p in [env.get("PYTHONPATH")] if p])
    return env


def write_spec(folder) -> str:
    path = folder / "tiny.toml"
    path.write_text(SPEC_TOML)
    return str(path)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The uninterrupted single-process sweep (on the default devices, like the command line)."""
    return run_sweep(SPEC, tmp_path_factory.mktemp("reference"), progress=False)


def assert_same_rows(results, reference):
    assert results.complete
    assert not results.scenario_rows.duplicated(["set", "scenario"]).any()
    pd.testing.assert_frame_equal(results.scenario_rows, reference.scenario_rows, check_exact=True)
    pd.testing.assert_frame_equal(results.aggregate, reference.aggregate, check_exact=True)


def test_the_toml_and_the_dict_are_one_spec(tmp_path):
    from jaxavoid.experiments.sweep_spec import load_spec

    assert load_spec(write_spec(tmp_path)) == load_spec(SPEC)


def test_two_shard_processes_at_once_equal_the_single_process_sweep(reference, tmp_path):
    spec, out = write_spec(tmp_path), tmp_path / "shared"
    children = [subprocess.Popen([sys.executable, "-m", "jaxavoid", "sweep", spec, "--out", str(out), "--quiet",
                                  "--shard", f"{index}/2"], env=child_env(), stdout=subprocess.PIPE,
                                 stderr=subprocess.PIPE, text=True) for index in (0, 1)]
    outputs = [child.communicate(timeout=300) for child in children]
    for child, (stdout, stderr) in zip(children, outputs, strict=True):
        assert child.returncode == 0, f"a shard failed:\n{stdout}\n{stderr}"
    assert "2 of 3 chunks computed" in outputs[0][0] and "1 of 3 chunks computed" in outputs[1][0]
    results = load_results(out)
    assert_same_rows(results, reference)
    # the manifest is the single-process sweep's: nothing in it names a shard
    assert results.manifest["sweep"] == reference.manifest["sweep"]
    assert "shard" not in json.dumps(results.manifest)
    assert sorted(p.name for p in (out / "parts").iterdir()) == [f"chunk-{k:05d}.parquet" for k in range(CHUNKS)]
    assert list((out / "locks").glob("*.lock")) == [], "a shard left its lock behind"
    # whichever shard finished last found every part and wrote the aggregate table
    pd.testing.assert_frame_equal(pd.read_parquet(out / "aggregate.parquet"), reference.aggregate, check_exact=True)


def test_a_shard_runs_the_chunks_congruent_to_its_index(reference, tmp_path):
    out = tmp_path / "one"
    stored = []
    first = run_sweep(SPEC, out, progress=False, shard=(0, 2),
                      on_chunk=lambda k, part: stored.append(k))
    assert stored == [0, 2] and first.computed_chunks == 2
    assert first.missing_chunks == (1,) and not first.complete
    assert not (out / "aggregate.parquet").exists(), "an incomplete sweep wrote its aggregate table"
    with pytest.raises(SweepDirectoryError, match="already holds parts of shard 0/2; resume it"):
        run_sweep(SPEC, out, progress=False, shard=(0, 2))
    again = run_sweep(SPEC, out, progress=False, shard=(0, 2), resume=True)
    assert again.computed_chunks == 0
    # a shard of another split of the same sweep (k mod 3 = 1) fills the gap
    last = run_sweep(SPEC, out, progress=False, shard=(1, 3),
                     on_chunk=lambda k, part: stored.append(k))
    assert stored == [0, 2, 1] and last.computed_chunks == 1
    assert_same_rows(last, reference)
    assert (out / "aggregate.parquet").exists()


@pytest.mark.parametrize("shard", [(2, 2), (-1, 2), (0, 0), (1, 1), (0.0, 2), (True, 2), "0/2", (0, 2, 1)])
def test_bad_shards_are_refused_before_anything_is_written(tmp_path, shard):
    with pytest.raises(ja.ValidationError, match=r"shard must be a pair \(I, N\) of integers with 0 <= I < N"):
        run_sweep(SPEC, tmp_path / "never", progress=False, shard=shard)
    assert not (tmp_path / "never").exists()


@pytest.mark.parametrize("text", ["2/2", "-1/2", "1", "a/b", "0/0", "1/2/3", ""])
def test_the_cli_refuses_a_bad_shard_in_one_line(tmp_path, capsys, text):
    with pytest.raises(SystemExit) as exit_info:
        main(["sweep", write_spec(tmp_path), "--out", str(tmp_path / "never"), f"--shard={text}"])
    assert exit_info.value.code == 2
    error = capsys.readouterr().err
    assert "argument --shard: must be I/N with integers 0 <= I < N" in error and "Traceback" not in error
    assert not (tmp_path / "never").exists()


def test_ray_without_the_extra_is_one_line(tmp_path, capsys):
    try:
        import ray  # noqa: F401
    except ImportError:
        pass
    else:
        pytest.skip("ray is installed here; tests/test_ray.py runs the Ray sweeps")
    assert main(["sweep", write_spec(tmp_path), "--out", str(tmp_path / "out"), "--quiet", "--ray"]) == 2
    error = capsys.readouterr().err.strip()
    assert error.startswith("jaxavoid sweep: error: --ray needs the ray extra (pip install 'jaxavoid[ray]')")
    assert len(error.splitlines()) == 1 and not (tmp_path / "out").exists()
