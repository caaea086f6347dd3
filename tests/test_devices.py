"""What ``import jaxavoid`` sets up on the CPU: one device per core, and single-device calls run inline; both
overridable from the environment. Each case is a fresh interpreter, since the settings only apply before JAX starts."""

import json
import os
import subprocess
import sys

import pytest

PROBE = ("import json, jax, jaxavoid; "
         "print(json.dumps([len(jax.devices()), bool(jax.config.values['jax_cpu_enable_async_dispatch'])]))")
FLAGS_PROBE = "import os, jax, jaxavoid; jax.devices(); print(repr(os.environ.get('XLA_FLAGS')))"


def _run(probe, *options, **environment):
    """``probe`` in a fresh interpreter (``options`` before ``-c``), without this process's device, dispatch and
    flag settings, plus ``environment``."""
    env = {k: v for k, v in os.environ.items()
           if k not in ("JAXAVOID_CPU_DEVICES", "JAX_CPU_ENABLE_ASYNC_DISPATCH", "XLA_FLAGS", "JAX_NUM_CPU_DEVICES",
                         "JAXAVOID_XLA_CLASSIC_EMITTERS")}
    env.update(environment)
    return subprocess.run([sys.executable, *options, "-c", probe], env=env, check=True, capture_output=True, text=True)


def _probe(probe=PROBE, **environment):
    last = _run(probe, **environment).stdout.strip().splitlines()[-1]
    return json.loads(last) if probe == PROBE else last


def test_defaults_use_every_core_and_inline_dispatch():
    assert _probe() == [os.cpu_count() or 1, False]


@pytest.mark.parametrize("environment, expected", [
    ({"JAXAVOID_CPU_DEVICES": "1"}, [1, False]),
    ({"JAXAVOID_CPU_DEVICES": "3"}, [3, False]),
    ({"XLA_FLAGS": "--xla_force_host_platform_device_count=1"}, [1, False]),
    ({"JAX_CPU_ENABLE_ASYNC_DISPATCH": "1"}, [None, True]),
])
def test_environment_overrides(environment, expected):
    devices, asynchronous = _probe(**environment)
    assert asynchronous == expected[1]
    assert devices == (expected[0] if expected[0] is not None else (os.cpu_count() or 1))


def test_classic_emitters_are_added_on_request_unless_the_user_chose():
    """XLA_FLAGS as the process holds it once jaxavoid is imported and the backend has started: the flag is added
    on request (JAXAVOID_XLA_CLASSIC_EMITTERS=1, as this suite runs) on the measured jaxlib release, not by default,
    kept out when the user named the setting or turned configuration off, appended to the user's other flags, and not
    added once the backend has started."""
    from jaxavoid.core.config import CLASSIC_EMITTERS_FLAG, classic_emitters_tested

    tested = classic_emitters_tested()
    asked = {"JAXAVOID_XLA_CLASSIC_EMITTERS": "1"}
    assert _probe(FLAGS_PROBE) == "None" == _probe(FLAGS_PROBE, JAXAVOID_XLA_CLASSIC_EMITTERS="0")
    assert _probe(FLAGS_PROBE, **asked) == (repr(CLASSIC_EMITTERS_FLAG) if tested else "None")
    assert _probe(FLAGS_PROBE, XLA_FLAGS="--xla_cpu_use_fusion_emitters=true", **asked) == repr(
        "--xla_cpu_use_fusion_emitters=true")
    assert _probe(FLAGS_PROBE, JAXAVOID_NO_CONFIGURE="1", **asked) == "None"
    own = "--xla_force_host_platform_device_count=1"
    assert _probe(FLAGS_PROBE, XLA_FLAGS=own, **asked) == repr(f"{own} {CLASSIC_EMITTERS_FLAG}" if tested else own)
    started_first = "import os, jax; jax.devices(); import jaxavoid; print(repr(os.environ.get('XLA_FLAGS')))"
    assert _probe(started_first, **asked) == "None"  # XLA has read its flags already: nothing changed


def test_a_backend_started_first_with_fewer_devices_is_warned_of():
    """JAX's CPU backend started before ``import jaxavoid`` (a first computation here; gymnax's import does the
    same) keeps its one device: a RuntimeWarning names the count, and none is given when jaxavoid came first, when
    one device was asked for, or when the user chose the count."""
    warning = "RuntimeWarning: jaxavoid: JAX's CPU backend was started before jaxavoid was imported"

    def run(code, devices):
        done = _run(f"{code}; print(len(jax.devices()))", "-W", "always", JAXAVOID_CPU_DEVICES=devices)
        return int(done.stdout.strip().splitlines()[-1]), done.stderr

    started_first = "import jax; jax.devices(); import jaxavoid"
    count, stderr = run(started_first, "2")
    assert count == 1
    assert f"{warning}, with 1 CPU device(s) instead of 2" in stderr and "JAXAVOID_CPU_DEVICES=1" in stderr
    chosen = "import jax; jax.config.update('jax_num_cpu_devices', 1); jax.devices(); import jaxavoid"
    for code, devices, expected in (("import jaxavoid, jax", "2", 2), (started_first, "1", 1), (chosen, "2", 1)):
        count, stderr = run(code, devices)
        assert count == expected and warning not in stderr, code


AGREEMENT_METHODS = ("paper", "dwa")  # the mission's planner, and the one the emitters change most (45 samples)
OUTCOMES_PROBE = ("import json, jax, numpy as np, jaxavoid as ja; "
                  "roads = ja.random_road(jax.random.key(0), 64, road=True); "
                  "out = {m: [np.asarray(getattr(ja.evaluate(roads, ja.Params(), ja.SimConfig(method=m))"
                  f".metrics, k)).astype(int).tolist() for k in ('success', 'collision', 'off_road')] "
                  f"for m in {AGREEMENT_METHODS!r}}}; print(json.dumps(out))")


def test_classic_and_default_emitters_give_the_same_outcomes():
    """The suite runs on XLA's classic CPU emitters (tests/conftest.py); users run XLA's default ones. On 64 roads
    with edges, the default 400 steps, the paper's method and DWA end every episode the same way here and in a
    process on XLA's default emitters."""
    import jax
    import numpy as np

    import jaxavoid as ja
    from jaxavoid.core.config import CLASSIC_EMITTERS_FLAG

    if CLASSIC_EMITTERS_FLAG not in os.environ.get("XLA_FLAGS", ""):
        pytest.skip("this process is not on the classic emitters (an untested jaxlib release): nothing to compare")
    roads = ja.random_road(jax.random.key(0), 64, road=True)
    classic = {m: [np.asarray(getattr(ja.evaluate(roads, ja.Params(), ja.SimConfig(method=m)).metrics,
                                      k)).astype(int).tolist() for k in ("success", "collision", "off_road")]
               for m in AGREEMENT_METHODS}
    default = json.loads(_probe(OUTCOMES_PROBE, JAXAVOID_XLA_CLASSIC_EMITTERS="0"))
    assert default == classic
    assert 0 < sum(classic["paper"][0]) < 64  # both kinds of ending are there to compare
