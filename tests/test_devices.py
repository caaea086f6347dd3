"""What ``import jaxavoid`` sets up on the CPU: one device per core, and single-device calls run inline; both
overridable from the environment. Each case is a fresh interpreter, since the settings only apply before JAX starts."""

import json
import os
import subprocess
import sys

import pytest

PROBE = ("import json, jax, jaxavoid; "
         "print(json.dumps([len(jax.devices()), bool(jax.config.values['jax_cpu_enable_async_dispatch'])]))")


def _probe(**environment):
    env = {k: v for k, v in os.environ.items()
           if k not in ("JAXAVOID_CPU_DEVICES", "JAX_CPU_ENABLE_ASYNC_DISPATCH", "XLA_FLAGS", "JAX_NUM_CPU_DEVICES")}
    env.update(environment)
    output = subprocess.run([sys.executable, "-c", PROBE], env=env, check=True, capture_output=True, text=True)
    return json.loads(output.stdout.strip().splitlines()[-1])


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
