"""Sweeps on a local Ray cluster (``ray.init(num_cpus=2)``, the ``ray`` extra): ``--ray`` equals the
single-process sweep row by row; a worker process killed during its task is retried, with no row lost or
duplicated; a chunk whose retries run out ends the command with one line, and ``--resume`` finishes the sweep.

Skipped where ray is not installed (it needs protobuf >= 3.20.3, which commonroad-io's pin excludes, so it lives in
the environment of the rl extra). One cluster serves the module: its start and the first compilation in each
worker (two) dominate, about 30 s on two cores. Workers are killed by a setup hook that wraps the chunk evaluation
in every worker: a task that finds its marker file removes it and ends its own process with ``os._exit``, so the
first attempt dies and the retry, finding no marker, runs.
"""

from __future__ import annotations

import os

import jax
import pandas as pd
import pytest

ray = pytest.importorskip("ray", reason="the ray extra is not installed (pip install 'jaxavoid[ray]')")

# ray.init starts its processes with subprocess and a preexec function, which runs the interpreter's fork hooks:
# JAX's hook warns of a fork in a multithreaded process, but the child execs at once, so nothing inherits JAX's
# threads. The warning fires only when JAX started before the cluster (another test file on the same worker).
pytestmark = pytest.mark.filterwarnings(r"ignore:os\.fork\(\) was called:RuntimeWarning")

from jaxavoid.cli import main  # noqa: E402
from jaxavoid.experiments.sweep import run_sweep  # noqa: E402
from jaxavoid.experiments.sweep_storage import load_results  # noqa: E402
from tests.test_shards import CHUNKS, SPEC, assert_same_rows, write_spec  # noqa: E402


def kill_hook(markers: str):
    """A worker setup hook: chunk k's evaluation logs its attempt, then dies if the marker ``kill-k`` exists."""

    def hook():
        from jaxavoid.experiments import sweep

        real = sweep.ChunkJob.evaluate

        def evaluate(self, k, devices=None):
            with open(os.path.join(markers, "attempts"), "a") as log:
                log.write(f"{k} {os.getpid()}\n")
            try:
                os.remove(os.path.join(markers, f"kill-{k}"))
            except FileNotFoundError:
                return real(self, k, devices)
            os._exit(1)  # the worker process dies mid-task, as a killed or crashed one does

        sweep.ChunkJob.evaluate = evaluate

    return hook


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    markers = tmp_path_factory.mktemp("markers")
    ray.init(num_cpus=2, include_dashboard=False, logging_level="ERROR", log_to_driver=False,
             runtime_env={"worker_process_setup_hook": kill_hook(str(markers))})
    yield markers
    ray.shutdown()


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    return run_sweep(SPEC, tmp_path_factory.mktemp("reference"), progress=False)


def attempts(markers) -> list[tuple[int, int]]:
    path = markers / "attempts"
    lines = path.read_text().split("\n") if path.exists() else []
    return [tuple(int(v) for v in line.split()) for line in lines if line]


def test_a_ray_sweep_equals_the_single_process_sweep(cluster, reference, tmp_path):
    stored = []
    results = run_sweep(SPEC, tmp_path / "ray", progress=False, ray=True, on_chunk=lambda k, part: stored.append(k))
    assert sorted(stored) == list(range(CHUNKS)) and results.computed_chunks == CHUNKS
    assert_same_rows(results, reference)
    assert results.manifest["sweep"] == reference.manifest["sweep"]
    driver = os.getpid()
    assert all(pid != driver for _, pid in attempts(cluster)), "a chunk ran in the driver, not in a task"


def test_the_tasks_shard_over_as_many_devices_as_the_driver(cluster, tmp_path):
    """The rows' last float32 digits depend on the per-device batch shape, so a task uses the driver's device
    count, not its worker's: a driver on one device gets the rows of a one-device sweep (the workers have two
    devices, as the driver does unless JAX started before jaxavoid configured it)."""
    one = jax.devices()[:1]
    results = run_sweep(SPEC, tmp_path / "ray", progress=False, ray=True, devices=one)
    assert_same_rows(results, run_sweep(SPEC, tmp_path / "here", progress=False, devices=one))


def test_a_killed_worker_is_retried_and_no_row_is_lost_or_duplicated(cluster, reference, tmp_path):
    (cluster / "attempts").unlink(missing_ok=True)
    (cluster / "kill-1").touch()
    results = run_sweep(SPEC, tmp_path / "killed", progress=False, ray=True, ray_retries=2)
    assert not (cluster / "kill-1").exists(), "chunk 1's task never ran"
    tries = [pid for k, pid in attempts(cluster) if k == 1]
    assert len(tries) == 2 and tries[0] != tries[1], f"chunk 1 should run twice, in two processes: {tries}"
    assert_same_rows(results, reference)
    assert sorted(p.name for p in (results.out_dir / "parts").iterdir()) == [f"chunk-{k:05d}.parquet"
                                                                             for k in range(CHUNKS)]


def test_retries_run_out_then_resume_finishes(cluster, reference, tmp_path, capsys):
    (cluster / "kill-2").touch()
    out = tmp_path / "lost"
    assert main(["sweep", write_spec(tmp_path), "--out", str(out), "--quiet", "--ray", "--ray-retries", "0"]) == 2
    error = capsys.readouterr().err.strip()
    assert error.startswith("jaxavoid sweep: error: chunk 2 failed on Ray after 0 retries: ")
    assert error.endswith("rerun with --resume") and len(error.splitlines()) == 1
    assert load_results(out).missing_chunks == (2,)
    assert list((out / "locks").glob("*.lock")) == [], "the failed driver kept its lock"
    assert main(["sweep", write_spec(tmp_path), "--out", str(out), "--quiet", "--ray", "--resume"]) == 0
    assert "1 of 3 chunks computed" in capsys.readouterr().out
    assert_same_rows(load_results(out), reference)
    pd.testing.assert_frame_equal(pd.read_parquet(out / "aggregate.parquet"), reference.aggregate, check_exact=True)
