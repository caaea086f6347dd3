"""Sweep specs: a valid spec parses to the design, scenarios and configuration it describes; every malformed spec
is refused with its own error naming the key."""

import copy
import textwrap

import numpy as np
import pytest

from jaxavoid.core.validation import ValidationError
from jaxavoid.experiments import sweep_spec
from jaxavoid.experiments.sweep_spec import load_spec
from jaxavoid.model.params import Params

VALID = {
    "method": "paper",
    "chunk_size": 4,
    "outputs": ["success_rate", "mean_return"],
    "sampler": {"name": "sobol", "samples": 8, "seed": 3},
    "parameters": {"planner.k1": {"bounds": [2.0, 8.0]}, "reward.eta": {"bounds": [-4.0, -0.5]}},
    "fixed": {"tracking.k": 3.0},
    "scenarios": {"generator": "random_road", "count": 5, "seed": 1, "num_obstacles": [2, 4]},
    "config": {"horizon": 30, "obstacle_capacity": 4},
}


def changed(path, value):
    """VALID with one key set (``value`` of ``...`` deletes it); path is a tuple of keys."""
    spec = copy.deepcopy(VALID)
    table = spec
    for key in path[:-1]:
        table = table[key]
    if value is ...:
        del table[path[-1]]
    else:
        table[path[-1]] = value
    return spec


def test_valid_spec_builds_what_it_describes():
    spec = load_spec(VALID)
    design = spec.build_design()
    assert design.sampler == "sobol" and design.names == ("planner.k1", "reward.eta")
    assert design.values.shape == (8 * (2 + 2), 2)
    assert spec.base_params() == Params().replace(**{"tracking.k": 3.0})
    config = spec.build_config()
    assert (config.method, config.horizon, config.obstacle_capacity) == ("paper", 30, 4)
    scenarios = spec.build_scenarios()
    assert scenarios.count == 5 and scenarios.obstacles.valid.shape == (5, 4)
    counts = np.asarray(scenarios.obstacles.valid).sum(axis=1)
    assert counts.min() >= 2 and counts.max() <= 4
    assert spec.keep_scenarios is False and spec.outputs == ("success_rate", "mean_return")


def test_defaults_fill_in_a_minimal_grid_spec():
    spec = load_spec({"parameters": {"planner.k1": {"values": [3, 5]}}})
    assert spec.sampler == {"name": "grid"} and spec.method == "paper" and spec.chunk_size == 64
    assert spec.scenarios == {"generator": "random_road", "count": 256, "seed": 0}
    np.testing.assert_array_equal(spec.build_design().values, [[3.0], [5.0]])


def test_the_docstring_example_parses(tmp_path):
    doc = sweep_spec.__doc__
    example = textwrap.dedent(doc[doc.index("::") + 2: doc.index("The scenarios' obstacle capacity")])
    path = tmp_path / "example.toml"
    path.write_text(example)
    spec = load_spec(path)
    assert spec.sampler["name"] == "sobol" and len(spec.parameters) == 3
    assert spec.build_design().count == 256 * 5


def test_paper_road_scenarios():
    spec = load_spec(changed(("scenarios",), {"generator": "paper_road", "distances": [25, 12],
                                              "kinds": ["static", "pedestrian"]}))
    scenarios = spec.build_scenarios()
    assert scenarios.count == 4
    np.testing.assert_allclose(np.asarray(scenarios.obstacles.position)[:, 0, 0], [25, 12, 25, 12])


BAD_SPECS = [
    ("unknown top-level key", changed(("colour",), "red"), "unknown key 'colour' in the spec; allowed keys: method"),
    ("unknown parameter", changed(("parameters", "planner.k9"), {"bounds": [0, 1]}),
     "unknown parameter 'planner.k9'; known parameters: vehicle.wheelbase, .*planner.k1"),
    ("unknown group", changed(("parameters",), {"k1": {"bounds": [0, 1]}}), "unknown parameter 'k1'"),
    ("empty values", changed(("sampler",), {"name": "grid"}) | {"parameters": {"planner.k1": {"values": []}}},
     "parameters.planner.k1.values is empty"),
    ("lower >= upper", changed(("parameters", "planner.k1"), {"bounds": [5.0, 5.0]}),
     r"parameters.planner.k1.bounds: lower must be < upper, got \[5, 5\]"),
    ("bounds outside the field's range", changed(("parameters", "planner.k1"), {"bounds": [-1.0, 5.0]}),
     r"parameters.planner.k1.bounds must lie in planner.k1's allowed range \[0, inf\)"),
    ("bounds not a pair", changed(("parameters", "planner.k1"), {"bounds": [1.0, 2.0, 3.0]}),
     r"must be \[lower, upper\]"),
    ("values for a bounded sampler", changed(("parameters", "planner.k1"), {"values": [1.0, 2.0]}),
     "parameters.planner.k1 needs bounds for the 'sobol' sampler \\(it has values\\)"),
    ("unknown key in a parameter", changed(("parameters", "planner.k1"), {"bounds": [1, 2], "step": 1}),
     "unknown key 'step' in parameters.planner.k1"),
    ("theta ranges that cross", changed(("parameters",), {"planner.theta_min": {"bounds": [0.02, 0.5]},
                                                          "planner.theta_mid": {"bounds": [0.4, 1.2]}}),
     "planner.theta_min must be < planner.theta_mid in every parameter set"),
    ("no parameters", changed(("parameters",), {}), "parameters must name at least one parameter"),
    ("missing parameters", changed(("parameters",), ...), r"the spec needs a \[parameters\] table"),
    ("unknown sampler", changed(("sampler", "name"), "halton"), r"sampler.name must be one of \['grid', 'uniform'"),
    ("unknown sampler key", changed(("sampler", "levels"), 4), "unknown key 'levels' in sampler \\(name = 'sobol'\\)"),
    ("missing sample count", changed(("sampler", "samples"), ...), "sampler.samples is required for the 'sobol'"),
    ("sobol count not a power of two", changed(("sampler", "samples"), 12), "must be a power of two, got 12"),
    ("negative seed", changed(("sampler", "seed"), -1), r"sampler.seed must be an integer in \[0, 4294967295\]"),
    ("odd morris levels", changed(("sampler",), {"name": "morris", "samples": 4, "levels": 3}),
     "sampler.levels must be an even integer >= 2, got 3"),
    ("unknown metric", changed(("outputs",), ["success_rate", "happiness"]),
     "outputs: unknown metric 'happiness'; known outputs: success_rate, collision_rate"),
    ("empty outputs", changed(("outputs",), []), "outputs must be a non-empty list"),
    ("unknown method", changed(("method",), "rrt"),
     r"method must be one of \['paper', 'apf', 'dwa', 'direct'\], got 'rrt'"),
    ("bad chunk size", changed(("chunk_size",), 0), "chunk_size must be an integer >= 1, got 0"),
    ("non-boolean keep_scenarios", changed(("keep_scenarios",), "yes"), "keep_scenarios must be true or false"),
    ("unknown generator", changed(("scenarios", "generator"), "city"), "scenarios.generator must be one of"),
    ("unknown scenario option", changed(("scenarios", "lanes"), 2),
     "unknown key 'lanes' in scenarios \\(random_road\\); allowed keys: generator, count, seed, num_obstacles"),
    ("bad scenario count", changed(("scenarios", "count"), 0), "scenarios.count must be an integer >= 1, got 0"),
    ("bad paper-road kind", changed(("scenarios",), {"generator": "paper_road", "kinds": ["tram"]}),
     "scenarios.kinds must be a non-empty list of"),
    ("unknown config key", changed(("config", "method"), "apf"), "unknown key 'method' in config"),
    ("bad config value", changed(("config", "horizon"), 0), "config.horizon must be an integer >= 1, got 0"),
    ("fixed and swept", changed(("fixed", "planner.k1"), 3.0), "fixed.planner.k1 is also a swept parameter"),
    ("fixed unknown", changed(("fixed", "planner.zz"), 3.0), "unknown parameter 'planner.zz'"),
    ("fixed out of range", changed(("fixed", "tracking.k"), -3.0), r"fixed: tracking.k must lie in \[0, inf\)"),
    ("fixed non-number", changed(("fixed", "tracking.k"), "fast"), "fixed.tracking.k must be a number"),
]


@pytest.mark.parametrize("spec, message", [case[1:] for case in BAD_SPECS], ids=[case[0] for case in BAD_SPECS])
def test_malformed_spec_is_refused_with_its_error(spec, message):
    with pytest.raises(ValidationError, match=message):
        load_spec(spec)


@pytest.mark.parametrize("key, value, message", [("road_length", -5.0, "scenarios: road_length must lie in"),
                                                 ("num_obstacles", "many", "scenarios: ")])
def test_scenario_option_values_are_checked_by_the_builder_with_the_key_named(key, value, message):
    spec = load_spec(changed(("scenarios", key), value))
    with pytest.raises(ValidationError, match=message):
        spec.build_scenarios()


def test_toml_errors(tmp_path):
    broken = tmp_path / "broken.toml"
    broken.write_text("method = \n")
    with pytest.raises(ValidationError, match="broken.toml is not valid TOML"):
        load_spec(broken)
    with pytest.raises(ValidationError, match="cannot read the spec"):
        load_spec(tmp_path / "missing.toml")
