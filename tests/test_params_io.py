"""Params JSON: save and load round trip, the relaxation group, and refusal of bad JSON naming the problem."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import jaxavoid as ja
from jaxavoid.core.validation import ValidationError


def test_round_trip_text_and_file(tmp_path):
    params = ja.Params().replace(**{"planner.k1": 3.25, "tracking.alpha": 0.0125, "apf.smoothing": 0.75,
                                    "relaxation.cost_temperature": 0.5})
    text = params.to_json()
    values = json.loads(text)
    assert set(values) == set(ja.parameter_names())  # every field, flat dotted names
    assert values["planner.k1"] == 3.25
    loaded = ja.Params.from_json(text)
    assert loaded.flat() == pytest.approx(params.flat())
    path = tmp_path / "tuned.json"
    params.to_json(path)
    for source in (path, str(path)):  # a pathlib.Path or a string that is not JSON text
        assert ja.Params.from_json(source).flat() == pytest.approx(params.flat())


def test_partial_json_keeps_defaults():
    loaded = ja.Params.from_json('{"planner.k2": 1.5}')
    expected = ja.Params().flat()
    expected["planner.k2"] = 1.5
    assert loaded.flat() == pytest.approx(expected)


def test_relaxation_group_is_a_parameter_group():
    names = ja.parameter_names()
    for field in ("cost_temperature", "threshold_width", "clearance_softness", "goal_softness", "dwa_temperature"):
        assert f"relaxation.{field}" in names
    with pytest.raises(ValidationError, match=r"relaxation.cost_temperature must lie in \(0, inf\)"):
        ja.evaluate(ja.random_road(0, 2), ja.Params().replace(**{"relaxation.cost_temperature": 0.0}))


@pytest.mark.parametrize(("text", "message"), [
    ('{"planner.k9": 1.0}', "unknown parameter 'planner.k9'"),
    ('{"nogroup": 1.0}', "unknown parameter 'nogroup'"),
    ('{"planner.k1": "five"}', "planner.k1 must be a number"),
    ('{"planner.k1": true}', "planner.k1 must be a number"),
    ('{"planner.k1": [1, 2]}', "planner.k1 must be a number"),
    ('{"planner.k1": -1.0}', r"planner.k1 must lie in \[0, inf\)"),
    ('{"planner.k1": NaN}', "planner.k1 must be finite"),
    ('{"planner.theta_min": 0.7}', "planner.theta_min must be < planner.theta_mid"),
    ('[1, 2]', "must be a JSON object"),
    ('{"planner.k1": 1.0', "must be a JSON object"),
])
def test_bad_json_refused(text, message):
    with pytest.raises(ValidationError, match=message):
        ja.Params.from_json(text)


def test_missing_file_refused(tmp_path):
    with pytest.raises(ValidationError, match="cannot read parameters"):
        ja.Params.from_json(tmp_path / "missing.json")


def test_stacked_params_not_saved():
    stacked = ja.stack_params([ja.Params(), ja.Params()])
    with pytest.raises(ValidationError, match="one parameter set"):
        stacked.to_json()


def test_planner_mode_validated():
    with pytest.raises(ValidationError, match=r"config.planner_mode must be one of \['hard', 'relaxed', "
                                              r"'straight_through'\], got 'soft'"):
        ja.SimConfig(planner_mode="soft")
    assert ja.SimConfig().planner_mode == "hard"
    assert math.isfinite(float(np.asarray(ja.Params().relaxation.cost_temperature)))
