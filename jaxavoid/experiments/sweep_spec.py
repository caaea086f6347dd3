"""Sweep specifications: a TOML file (``jaxavoid sweep SPEC.toml``) or the same structure as a dict.

Example (every key but ``parameters`` and ``sampler.samples`` — for the samplers that draw — has a default)::

    method = "paper"                  # "paper", "apf", "dwa" or "direct"
    chunk_size = 64                   # parameter sets per evaluate call (static: the last chunk is padded)
    keep_scenarios = false            # store one row per (set, scenario) instead of per-set aggregates
    outputs = ["success_rate", "collision_rate", "mean_return", "path_length", "min_clearance", "time_to_goal"]

    [sampler]
    name = "sobol"                    # "grid", "uniform", "latin_hypercube", "sobol" or "morris"
    samples = 256                     # uniform/LHS: sets; sobol: base sample N (a power of 2); morris: trajectories
    seed = 0
    second_order = false              # sobol only
    # levels = 4                      # morris only (even)

    [parameters]                      # dotted Params names; "values" for a grid, "bounds" for the others
    "planner.k1" = { bounds = [2.0, 8.0] }
    "planner.theta_min" = { bounds = [0.02, 0.3] }
    "planner.theta_mid" = { bounds = [0.35, 1.2] }

    [fixed]                           # optional: other fields changed from their defaults in every set
    "tracking.speed_gain" = 1.5

    [scenarios]
    generator = "random_road"         # or "paper_road" (distances = [30, 20, 10], kinds = ["static", ...]), or
                                      # "suite" (name = "narrow-v2", level = 3, count: its first scenes)
    count = 256
    seed = 0
    num_obstacles = [4, 8]            # any other random_road option: road_length, curvature_amplitude, ...

    [config]                          # SimConfig fields (not method or record): horizon, dt, obstacle_capacity, ...
    horizon = 400

The scenarios' obstacle capacity is ``config.obstacle_capacity``. Every malformed spec is refused with a
:class:`~jaxavoid.validation.ValidationError` naming the key: unknown keys, unknown parameters (the known ones are
listed), an empty value list, lower ≥ upper, bounds outside the field's allowed range, θ_min and θ_mid ranges that
can cross, unknown samplers, metrics or methods, values of the wrong type.
"""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

import jax

from jaxavoid.core.validation import MAX_SEED, ValidationError, is_finite_number
from jaxavoid.experiments import samplers
from jaxavoid.experiments.aggregates import DEFAULT_OUTPUTS, OUTPUTS
from jaxavoid.model.params import Params, SimConfig, split_name, validate_params
from jaxavoid.model.scenarios import OBSTACLE_KINDS, Scenario, concatenate_scenarios, paper_road, random_road
from jaxavoid.planners import METHODS
from jaxavoid.suites import KEYS_PER_LEVEL, SUITES, suite

TOP_LEVEL_KEYS = ("method", "chunk_size", "keep_scenarios", "outputs", "sampler", "parameters", "fixed", "scenarios",
                  "config")
SAMPLER_KEYS = {"grid": ("name",), "uniform": ("name", "samples", "seed"),
                "latin_hypercube": ("name", "samples", "seed"), "sobol": ("name", "samples", "seed", "second_order"),
                "morris": ("name", "samples", "seed", "levels")}
RANDOM_ROAD_OPTIONS = ("num_obstacles", "road_length", "curvature_amplitude", "path_points", "start_speed",
                       "kind_weights", "crossing_speed", "oncoming_speed", "same_direction_speed")
PAPER_ROAD_OPTIONS = ("distances", "kinds", "obstacle_speed", "obstacle_radius", "lateral_offset", "start_speed",
                      "road_length")
CONFIG_KEYS = tuple(f.name for f in dataclasses.fields(SimConfig) if f.name not in ("method", "record"))


@dataclasses.dataclass(frozen=True)
class SweepSpec:
    """A checked sweep specification (see the module docstring for the format).

    Attributes:
        method: the planner (``SimConfig.method``).
        parameters: dotted name → ``{"values": [...]}`` or ``{"bounds": [low, high]}``.
        sampler: ``{"name": ..., "samples": ..., "seed": ..., ...}``.
        fixed: dotted name → value, applied to ``Params()`` for every set.
        scenarios: ``{"generator": "random_road" | "paper_road", ...}``.
        config: SimConfig keyword arguments (without method and record).
        outputs: output names for the analysis (keys of :data:`jaxavoid.experiments.aggregates.OUTPUTS`).
        chunk_size: parameter sets per evaluation.
        keep_scenarios: store per-scenario rows.
    """

    method: str
    parameters: dict
    sampler: dict
    fixed: dict
    scenarios: dict
    config: dict
    outputs: tuple[str, ...]
    chunk_size: int
    keep_scenarios: bool

    def base_params(self) -> Params:
        return Params().replace(**self.fixed)

    def build_config(self) -> SimConfig:
        return SimConfig(method=self.method, **self.config)

    def build_design(self) -> samplers.Design:
        name, base = self.sampler["name"], self.base_params()
        if name == "grid":
            return samplers.grid({n: entry["values"] for n, entry in self.parameters.items()}, base=base)
        bounds = {n: entry["bounds"] for n, entry in self.parameters.items()}
        seed, samples = self.sampler["seed"], self.sampler["samples"]
        if name == "uniform":
            return samplers.uniform(bounds, samples, seed=seed, base=base)
        if name == "latin_hypercube":
            return samplers.latin_hypercube(bounds, samples, seed=seed, base=base)
        if name == "sobol":
            return samplers.sobol(bounds, samples, seed=seed, second_order=self.sampler["second_order"], base=base)
        return samplers.morris(bounds, samples, levels=self.sampler["levels"], seed=seed, base=base)

    def build_scenarios(self) -> Scenario:
        options = dict(self.scenarios)
        generator = options.pop("generator")
        capacity = self.build_config().obstacle_capacity
        try:
            if generator == "suite":
                return suite(options["name"], options["level"], options["count"])
            if generator == "random_road":
                count, seed = options.pop("count"), options.pop("seed")
                options = {key: tuple(value) if isinstance(value, list) else value for key, value in options.items()}
                return random_road(jax.random.key(seed), count, capacity=capacity, **options)
            distances = tuple(options.pop("distances", (30.0, 20.0, 10.0)))
            kinds = options.pop("kinds", list(OBSTACLE_KINDS))
            return concatenate_scenarios([paper_road(distances, kind=kind, capacity=capacity, **options)
                                          for kind in kinds])
        except (TypeError, ValueError) as error:  # ValidationError included; a string where a pair belongs, ...
            raise ValidationError(f"scenarios: {error}") from None


def load_spec(source) -> SweepSpec:
    """A :class:`SweepSpec` from a TOML file path, TOML text (``str`` containing a newline) or a dict."""
    if isinstance(source, dict):
        return parse_spec(source)
    if isinstance(source, str) and "\n" in source:
        text, where = source, "spec"
    else:
        path = Path(source)
        try:
            text = path.read_text()
        except OSError as error:
            raise ValidationError(f"cannot read the spec {str(path)!r}: {error.strerror or error}") from None
        except UnicodeDecodeError as error:
            raise ValidationError(f"the spec {str(path)!r} is not UTF-8 text: {error}") from None
        where = str(path)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise ValidationError(f"{where} is not valid TOML: {error}") from None
    return parse_spec(data)


def parse_spec(data: dict) -> SweepSpec:
    """Check a spec dict (as ``tomllib`` returns it) and fill in the defaults."""
    if not isinstance(data, dict):
        raise ValidationError(f"a spec must be a table (dict), got {type(data).__name__}")
    _known_keys("the spec", data, TOP_LEVEL_KEYS)
    method = data.get("method", "paper")
    if method not in METHODS:
        raise ValidationError(f"method must be one of {list(METHODS)}, got {method!r}")
    chunk_size = _integer("chunk_size", data.get("chunk_size", 64), 1)
    keep_scenarios = data.get("keep_scenarios", False)
    if not isinstance(keep_scenarios, bool):
        raise ValidationError(f"keep_scenarios must be true or false, got {keep_scenarios!r}")
    outputs = _outputs(data.get("outputs", list(DEFAULT_OUTPUTS)))
    sampler = _sampler(_table("sampler", data.get("sampler", {"name": "grid"})))
    parameters = _parameters(_table("parameters", data.get("parameters")), sampler["name"])
    fixed = _fixed(_table("fixed", data.get("fixed", {})), parameters)
    scenarios = _scenarios(_table("scenarios", data.get("scenarios", {})))
    config = _table("config", data.get("config", {}))
    _known_keys("config", config, CONFIG_KEYS)
    spec = SweepSpec(method, parameters, sampler, fixed, scenarios, config, outputs, chunk_size, keep_scenarios)
    spec.build_config()  # SimConfig checks its own values ("config.horizon must be an integer >= 1, ...")
    spec.build_design()  # bounds, ranges and θ_min < θ_mid, before anything runs
    return spec


# ----------------------------------------------------------------------------------------------------- parts


def _sampler(table: dict) -> dict:
    name = table.get("name")
    if name not in samplers.SAMPLERS:
        raise ValidationError(f"sampler.name must be one of {list(samplers.SAMPLERS)}, got {name!r}")
    _known_keys(f"sampler (name = {name!r})", table, SAMPLER_KEYS[name])
    sampler = {"name": name}
    if name != "grid":
        if "samples" not in table:
            raise ValidationError(f"sampler.samples is required for the {name!r} sampler")
        sampler["samples"] = _integer("sampler.samples", table["samples"], 2 if name == "morris" else 1)
        sampler["seed"] = _integer("sampler.seed", table.get("seed", 0), 0, MAX_SEED)
    if name == "sobol":
        second_order = table.get("second_order", False)
        if not isinstance(second_order, bool):
            raise ValidationError(f"sampler.second_order must be true or false, got {second_order!r}")
        sampler["second_order"] = second_order
    if name == "morris":
        sampler["levels"] = _integer("sampler.levels", table.get("levels", 4), 2)
    return sampler


def _parameters(table: dict, sampler: str) -> dict:
    if not table:
        raise ValidationError("parameters must name at least one parameter to sweep")
    wanted = "values" if sampler == "grid" else "bounds"
    parameters = {}
    for name, entry in table.items():
        split_name(name)  # "unknown parameter 'x'; known parameters: ..."
        if not isinstance(entry, dict):
            raise ValidationError(f"parameters.{name} must be a table like {{ {wanted} = [...] }}, got {entry!r}")
        _known_keys(f"parameters.{name}", entry, ("values", "bounds"))
        if wanted not in entry:
            other = "bounds" if wanted == "values" else "values"
            given = f" (it has {other})" if other in entry else ""
            raise ValidationError(f"parameters.{name} needs {wanted} for the {sampler!r} sampler{given}")
        if len(entry) != 1:
            raise ValidationError(f"parameters.{name} must give only {wanted} for the {sampler!r} sampler")
        value = entry[wanted]
        if not isinstance(value, list) or not all(is_finite_number(v) for v in value):
            raise ValidationError(f"parameters.{name}.{wanted} must be a list of numbers, got {value!r}")
        if wanted == "values" and not value:
            raise ValidationError(f"parameters.{name}.values is empty; list at least one value")
        parameters[name] = {wanted: [float(v) for v in value]}
    return parameters


def _fixed(table: dict, parameters: dict) -> dict:
    fixed = {}
    for name, value in table.items():
        split_name(name)
        if name in parameters:
            raise ValidationError(f"fixed.{name} is also a swept parameter; give it in one place")
        if not is_finite_number(value):
            raise ValidationError(f"fixed.{name} must be a number, got {value!r}")
        fixed[name] = float(value)
    try:
        validate_params(Params().replace(**fixed))
    except ValidationError as error:
        raise ValidationError(f"fixed: {error}") from None
    return fixed


def _scenarios(table: dict) -> dict:
    generator = table.get("generator", "random_road")
    if generator == "random_road":
        _known_keys("scenarios (random_road)", table, ("generator", "count", "seed", *RANDOM_ROAD_OPTIONS))
        options = {"generator": generator, "count": _integer("scenarios.count", table.get("count", 256), 1),
                   "seed": _integer("scenarios.seed", table.get("seed", 0), 0, MAX_SEED)}
        options |= {key: table[key] for key in RANDOM_ROAD_OPTIONS if key in table}
        return options
    if generator == "paper_road":
        _known_keys("scenarios (paper_road)", table, ("generator", *PAPER_ROAD_OPTIONS))
        kinds = table.get("kinds", list(OBSTACLE_KINDS))
        if not isinstance(kinds, list) or not kinds or any(kind not in OBSTACLE_KINDS for kind in kinds):
            raise ValidationError(f"scenarios.kinds must be a non-empty list of {list(OBSTACLE_KINDS)}, got {kinds!r}")
        return {"generator": generator, **{key: table[key] for key in PAPER_ROAD_OPTIONS if key in table}}
    if generator == "suite":  # a named suite's level: its first `count` scenes (jaxavoid.suite)
        _known_keys("scenarios (suite)", table, ("generator", "name", "level", "count"))
        name = table.get("name")
        if name not in SUITES:
            raise ValidationError(f"scenarios.name must be one of {list(SUITES)}, got {name!r}")
        return {"generator": generator, "name": name, "level": _integer("scenarios.level", table.get("level"), 1, 5),
                "count": _integer("scenarios.count", table.get("count", 256), 1, KEYS_PER_LEVEL)}
    raise ValidationError(f"scenarios.generator must be one of ['paper_road', 'random_road', 'suite'], "
                          f"got {generator!r}")


def _outputs(value) -> tuple[str, ...]:
    if not isinstance(value, list) or not value:
        raise ValidationError(f"outputs must be a non-empty list of output names, got {value!r}")
    for name in value:
        if name not in OUTPUTS:
            raise ValidationError(f"outputs: unknown metric {name!r}; known outputs: {', '.join(OUTPUTS)}")
    if len(set(value)) != len(value):
        raise ValidationError(f"outputs has duplicates: {value!r}")
    return tuple(value)


# --------------------------------------------------------------------------------------------------- helpers


def _known_keys(where: str, table: dict, allowed) -> None:
    for key in table:
        if key not in allowed:
            raise ValidationError(f"unknown key {key!r} in {where}; allowed keys: {', '.join(allowed)}")


def _table(name: str, value) -> dict:
    if value is None:
        raise ValidationError(f"the spec needs a [{name}] table")
    if not isinstance(value, dict):
        raise ValidationError(f"{name} must be a table, got {value!r}")
    return value


def _integer(name: str, value, low: int, high: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < low or (high is not None and value > high):
        allowed = f">= {low}" if high is None else f"in [{low}, {high}]"
        raise ValidationError(f"{name} must be an integer {allowed}, got {value!r}")
    return value
