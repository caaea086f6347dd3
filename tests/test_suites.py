"""The scenario families and named suites: pinned arrays, the knob's effect, the geometry each family promises."""

from __future__ import annotations

import jax
import numpy as np
import pytest

import jaxavoid
from jaxavoid.model.road import side_edge_distances
from jaxavoid.model.scenarios import validate_scenario
from jaxavoid.suites import (
    CURRENT,
    KEYS_PER_LEVEL,
    LEVEL_COUNT,
    SUITES,
    fingerprint,
    generate,
    level_knobs,
    suite,
    suite_config,
)

FIRST = 256  # scenes per level in these tests: the first keys of the 1,024
CURVE = 0.1  # m: the edges are offset polylines, the obstacles offset along the tangent at their s

# sha256 of each suite's first 256 scenes at levels 1–5 (rounded to 1e-4, jaxavoid.suites.fingerprint), computed
# once when the suites were published: a change here means a suite changed and needs a new version name.
PINNED = {
    "dense-v1": ("d7a49da695b45d14", "b69708188bdfceb7", "c3da85af39572330", "b1822558ad6fdfee", "06adc3a6b63c85f7"),
    "narrow-v1": ("1c997a050c4d1365", "2392726582e99114", "c09dac0ff884f41a", "7e493cfa77e1b4b2", "67de940a3904ae81"),
    "narrow-v2": ("c988901afe273b98", "54a6c8251a4b68de", "8519197b5a90b970", "bdde214b99318739", "8dff0fa2baa0163f"),
    "crossing-v1": ("bf06d7c4ec92f73f", "297ea965c36e4517", "6534f40adb2100b6", "b8bab848cfff3a07", "0278f1fac22377b8"),
    "cutin-v1": ("525fe008575b81cf", "a16c2b7b589da7c3", "4d0f10449f28ad6f", "fcb9d31bfae46d13", "01087f84bc228bfc"),
    "oncoming-v1": ("d7492b49c936350b", "cb0b480e2de11012", "a2aa81c22b606691", "3c9ff1aec27b8db5", "7f282fa18885d357"),
    "urban-v1": ("1fbd47bdd3a9503d", "e141901228f204ab", "6cfe0ea305a9115a", "ebfe87d900869573", "b75cb005d124a961"),
}


@pytest.fixture(scope="module")
def scenes():
    return {(name, level): suite(name, level, FIRST) for name in SUITES for level in range(1, LEVEL_COUNT + 1)}


def test_every_suite_is_pinned(scenes):
    found = {name: tuple(fingerprint(scenes[name, level])[:16] for level in range(1, LEVEL_COUNT + 1))
             for name in SUITES}
    assert found == PINNED


def test_the_scenes_are_valid_and_on_a_road(scenes):
    config = suite_config()
    for scene in scenes.values():
        assert validate_scenario(scene, config, batched=True) == FIRST
        assert scene.edges is not None and bool(np.all(scene.edges.valid))
        start = np.stack([scene.vehicle.x, scene.vehicle.y], -1)
        inside = jax.vmap(side_edge_distances)(scene.edges, start)
        np.testing.assert_allclose(np.sort(np.asarray(inside), axis=1), np.tile([1.75, 5.25], (FIRST, 1)), atol=1e-3)


def test_obstacle_counts_follow_the_knob(scenes):
    for family_count, name in (("count", "dense-v1"), ("count", "crossing-v1"), ("count", "cutin-v1"),
                               ("count", "urban-v1")):
        for level in range(1, LEVEL_COUNT + 1):
            expected = level_knobs(SUITES[name].family, level)[family_count]
            assert np.all(np.asarray(scenes[name, level].obstacles.valid).sum(1) == expected), (name, level)
    for level in range(1, LEVEL_COUNT + 1):
        knobs = level_knobs("oncoming", level)
        valid = np.asarray(scenes["oncoming-v1", level].obstacles.valid).sum(1)
        assert np.all(valid == knobs["blockers"] + knobs["count"])


@pytest.mark.parametrize("name", ["narrow-v1", "narrow-v2"])
def test_the_narrow_gap_is_the_free_width_beside_each_car(scenes, name):
    """Beside a parked car the free width to the opposite edge, measured with the road's own edge distance, is the
    level's gap (±0.1 m of jitter, and a little for the path's gentle curve)."""
    for level in (1, 3, 5):
        scene = scenes[name, level]
        distances = jax.vmap(jax.vmap(side_edge_distances, in_axes=(None, 0)))(scene.edges, scene.obstacles.position)
        distances = np.asarray(distances)[np.asarray(scene.obstacles.valid)]  # (cars, 2): left, right
        radius = np.asarray(scene.obstacles.radius)[np.asarray(scene.obstacles.valid)]
        gap = np.max(distances, axis=1) - radius
        target = level_knobs("narrow", level, SUITES[name].levels)["gap"]
        lowest = np.minimum(target - 0.1, 7.0 - 2 * radius)  # a wide gap is capped: the car stays on the road
        assert np.all((gap >= lowest - CURVE) & (gap <= target + 0.1 + CURVE)), (level, gap.min(), gap.max())
        assert np.all(np.min(distances, axis=1) >= radius - CURVE)  # each car stands on the carriageway


@pytest.mark.parametrize("name", ["narrow-v1", "narrow-v2"])
def test_narrow_cars_stand_the_levels_spacing_apart(scenes, name):
    """Car i stands at s = 22 + i·Δs ± 2 m and cars stop before 95 m, so consecutive cars are Δs ± 4 m apart along x
    (the path's slope is at most 2π·2/100: arc length and x differ by under 2 %) and a scene holds the cars of
    22 + i·Δs < 95 m, give or take the one whose jitter moves it across."""
    for level in range(1, LEVEL_COUNT + 1):
        scene = scenes[name, level]
        spacing = level_knobs("narrow", level, SUITES[name].levels)["spacing"]
        valid = np.asarray(scene.obstacles.valid)
        nominal = np.sum(22.0 + spacing * np.arange(8) < 95.0)
        assert set(np.unique(valid.sum(1))) <= {nominal - 1, nominal, nominal + 1}, (name, level)
        x = np.asarray(scene.obstacles.position[..., 0])
        step = np.diff(x, axis=1)[valid[:, 1:]]
        assert np.all(np.abs(step - spacing) <= 4.0 + 0.02 * 95.0), (name, level, step.min(), step.max())


def test_narrow_v2_supersedes_v1_and_its_spacing_shrinks():
    v1, v2 = SUITES["narrow-v1"], SUITES["narrow-v2"]
    assert v1.superseded_by == "narrow-v2" and v2.superseded_by is None
    assert "narrow-v1" not in CURRENT and "narrow-v2" in CURRENT
    assert sorted(SUITES[name].family for name in CURRENT) == sorted(jaxavoid.suites.FAMILIES)
    assert [row[1] for row in v1.level_table] == [25.0] * LEVEL_COUNT
    assert all(a[1] > b[1] for a, b in zip(v2.level_table[:-1], v2.level_table[1:], strict=True))


@pytest.mark.parametrize("levels", [((1.0, 2.0),) * 4, ((1.0,),) * 5, ((1.0, float("nan")),) * 5, "abc",
                                    (("a", 2.0),) * 5, (("1.5", 2.0),) * 5, ((None, 2.0),) * 5,
                                    ((True, 2.0),) * 5])
def test_a_bad_level_table_is_refused(levels):
    with pytest.raises(jaxavoid.ValidationError, match="levels for family 'narrow'"):
        generate("narrow", 1, jax.random.split(jax.random.key(0), 2), levels)


def test_keys_are_pinned_threefry_and_sliced_consistently(scenes):
    keys = SUITES["narrow-v1"].keys(2)
    assert keys.shape == (KEYS_PER_LEVEL,) and "threefry" in str(jax.random.key_impl(keys))
    part = suite("cutin-v1", 2, FIRST, start=FIRST // 2)  # keys 128 … 383: its first half is the fixture's second
    whole = scenes["cutin-v1", 2]
    for a, b in zip(jax.tree_util.tree_leaves(whole[FIRST // 2:]), jax.tree_util.tree_leaves(part[:FIRST // 2]),
                    strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert jaxavoid.suite is suite


@pytest.mark.parametrize("call, field", [
    (lambda: suite("narrow-v9", 1), "suite"), (lambda: suite("narrow-v1", 0), "level"),
    (lambda: suite("narrow-v1", 6), "level"), (lambda: suite("narrow-v1", 1, 0), "count"),
    (lambda: suite("narrow-v1", 1, 1025), "count"), (lambda: suite("narrow-v1", 1, 8, start=1020), "start")])
def test_bad_requests_are_refused(call, field):
    with pytest.raises(jaxavoid.ValidationError, match=field):
        call()


def test_the_knob_lowers_the_papers_success():
    """At 256 scenes per level (one evaluate call of 3,072 episodes, about a minute on 2 busy cores): the paper's
    method's success at level 5 lies below level 1 with a one-sided 95 % interval, on every current suite."""
    from jaxavoid.experiments.suite_compare import evaluate_suites, knob_check, summarise

    episodes = evaluate_suites(list(CURRENT), (1, 5), ("paper",), count=FIRST)
    check = knob_check(summarise(episodes))
    assert list(check["suite"]) == list(CURRENT)
    assert check["holds"].all(), check.to_string()
    assert (check["n_low"] == FIRST).all()


def test_the_knob_check_by_hand():
    """p̂ = 0.5 → 0.3 on 100 scenes each: d = 0.2, SE = √(0.25/100 + 0.21/100) = 0.067823, bound d − 1.6449·SE."""
    import pandas as pd

    from jaxavoid.experiments.suite_compare import knob_check

    summary = pd.DataFrame([
        {"method": "paper", "suite": "s", "level": 5, "metric": "success_rate", "mean": 0.3, "n": 100},
        {"method": "paper", "suite": "s", "level": 1, "metric": "success_rate", "mean": 0.5, "n": 100},
        {"method": "paper", "suite": "t", "level": 1, "metric": "success_rate", "mean": 0.5, "n": 100},
        {"method": "paper", "suite": "t", "level": 5, "metric": "success_rate", "mean": 0.45, "n": 100},
        {"method": "dwa", "suite": "s", "level": 1, "metric": "success_rate", "mean": 0.0, "n": 100}])
    check = knob_check(summary).set_index("suite")
    assert check.loc["s", "difference"] == pytest.approx(0.2)
    assert check.loc["s", "lower_bound_95"] == pytest.approx(0.2 - 1.6449 * 0.0678233, abs=1e-6)
    assert bool(check.loc["s", "holds"]) and not bool(check.loc["t", "holds"])


def test_levels_are_parsed_and_refused():
    from jaxavoid.experiments.suite_compare import parse_levels

    assert parse_levels("1,3,5") == (1, 3, 5)
    for text in ("0,1", "1,6", "1,1", "a", ""):
        with pytest.raises(jaxavoid.ValidationError, match="levels"):
            parse_levels(text)


@pytest.mark.parametrize("argv, field", [(["--suite", "nope-v1"], "suite"),
                                         (["--suite", "narrow-v1", "--levels", "0,2"], "levels")])
def test_the_command_refuses_bad_suites_in_one_line(argv, field, capsys, tmp_path):
    from jaxavoid.cli import main

    assert main(["compare", "--out", str(tmp_path), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert field in err and "\n" not in err and "Traceback" not in err
