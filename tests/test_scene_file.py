"""Scenario files (jaxavoid.save_scenarios / load_scenarios): every kind of batch round-trips leaf for leaf, the
shared CommonRoad scenes included, and a file that cannot be rebuilt is refused naming it."""

import dataclasses
import io
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxavoid as ja
from jaxavoid.core.validation import ValidationError
from jaxavoid.model.obstacles import Recording
from jaxavoid.model.scene_rules import SceneLimits

SHARED = Path(__file__).resolve().parent.parent.parent / "shared" / "scenarios" / "commonroad"


def recorded_batch(count: int = 3, steps: int = 30, dt: float = 0.05):
    """Random roads whose obstacles are replayed from a recording of ``steps`` + 1 rows (their constant-velocity
    motion written out), with a 12 m/s speed limit: a recorded batch without commonroad-io."""
    scenes = ja.random_road(jax.random.key(5), count, road=True, lane_traffic=False)
    obstacles = scenes.obstacles
    times = dt * jnp.arange(steps + 1, dtype=obstacles.position.dtype)
    n = obstacles.valid.shape[-1]
    recording = Recording(
        position=obstacles.position[:, None] + times[None, :, None, None] * obstacles.velocity[:, None],
        velocity=jnp.broadcast_to(obstacles.velocity[:, None], (count, steps + 1, n, 2)),
        valid=jnp.broadcast_to(obstacles.valid[:, None], (count, steps + 1, n)),
        persistent=jnp.zeros((count, n), bool))
    ids = jnp.where(obstacles.valid, jnp.arange(n), -1).astype(jnp.int32)
    return dataclasses.replace(scenes, recording=recording, obstacle_ids=ids,
                               limits=SceneLimits(speed_limit=jnp.full((count,), 12.0)))


def assert_same_batch(got, expected):
    assert jax.tree_util.tree_structure(got) == jax.tree_util.tree_structure(expected)
    for a, b in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(expected), strict=True):
        assert a.dtype == b.dtype and a.shape == b.shape
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.parametrize("kind", ["open area", "road with lane traffic", "recorded"])
def test_every_kind_of_batch_round_trips_leaf_for_leaf(kind, tmp_path):
    batch = {"open area": lambda: ja.random_road(jax.random.key(1), 3),
             "road with lane traffic": lambda: ja.random_road(jax.random.key(1), 3, road=True),
             "recorded": recorded_batch}[kind]()
    dt = 0.05 if kind == "recorded" else None
    path = ja.save_scenarios(tmp_path / "scenes.npz", batch, dt=dt)
    assert not [p for p in tmp_path.iterdir() if p.name != "scenes.npz"]  # atomic: no temporary left behind
    loaded, loaded_dt = ja.load_scenarios(path)
    assert loaded_dt == dt
    assert_same_batch(loaded, batch)


def _archive(path, layout, **arrays):
    buffer = io.BytesIO()
    np.savez(buffer, layout=np.array(json.dumps(layout)), **arrays)
    path.write_bytes(buffer.getvalue())
    return path


def test_files_that_cannot_be_rebuilt_are_refused_naming_them(tmp_path):
    good = ja.save_scenarios(tmp_path / "good.npz", ja.random_road(jax.random.key(1), 2))
    with np.load(good) as archive:
        arrays = {name: archive[name] for name in archive.files}
    layout = json.loads(str(arrays.pop("layout")))
    text = tmp_path / "text.npz"
    text.write_text("not an archive")
    cases = {
        tmp_path / "absent.npz": "no such file",
        text: "not a readable .npz archive",
        _archive(tmp_path / "format.npz", {**layout, "format": "other/9"}, **arrays): "has the format 'other/9'",
        _archive(tmp_path / "class.npz", {**layout, "nodes": {**layout["nodes"], "path": "Pickle"}}, **arrays):
            "unknown class 'Pickle' at 'path'",
        _archive(tmp_path / "missing.npz", layout, **{k: v for k, v in arrays.items() if k != "path.points"}):
            "lacks the array 'path.points'",
        _archive(tmp_path / "extra.npz", layout, **arrays, junk=np.zeros(2)): "holds arrays no field reads: junk",
        _archive(tmp_path / "count.npz", layout, **{**arrays, "subtarget_s": np.zeros(5)}): "disagree on the",
    }
    for path, message in cases.items():
        with pytest.raises(ValidationError) as error:
            ja.load_scenarios(path)
        assert str(error.value).startswith(str(path)) and message in str(error.value), (path, error.value)
        assert path.name == "absent.npz" or "written by jaxavoid.save_scenarios" in str(error.value)
    with pytest.raises(ValidationError, match="batched jaxavoid.Scenario"):
        ja.save_scenarios(tmp_path / "one.npz", ja.random_road(jax.random.key(1), 2)[0])
    with pytest.raises(ValidationError, match="dt must be a finite number > 0"):
        ja.save_scenarios(tmp_path / "dt.npz", ja.random_road(jax.random.key(1), 2), dt=float("nan"))


@pytest.mark.skipif(len(list(SHARED.glob("*.xml"))) != 5, reason=f"the shared CommonRoad scenarios are not in {SHARED}")
@pytest.mark.filterwarnings("ignore:.*uncertain states:UserWarning")  # A9's, checked in test_commonroad_shared
def test_the_shared_commonroad_scenes_round_trip(tmp_path):
    pytest.importorskip("commonroad", reason="needs the commonroad extra: pip install -e '.[commonroad]'")
    dt = ja.SimConfig().dt
    scenes = ja.commonroad.load_many(sorted(SHARED.glob("*.xml")), dt=dt)
    loaded, loaded_dt = ja.load_scenarios(ja.save_scenarios(tmp_path / "recorded.npz", scenes, dt=dt))
    assert loaded_dt == dt and loaded.count == 5 and loaded.goal is not None and loaded.footprints is not None
    assert_same_batch(loaded, scenes)
