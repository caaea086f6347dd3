"""JAX's process-wide configuration for jaxavoid on the CPU: the one place that changes it.

Importing ``jaxavoid`` calls :func:`configure_cpu` once with its defaults, unless the environment variable
``JAXAVOID_NO_CONFIGURE=1`` is set; nothing else in the package touches ``jax.config``. The command line calls
:func:`configure_cpu` itself. Both settings only matter on the CPU and are skipped, silently, once JAX has started
its backends (jaxavoid imported after a first JAX computation): the user's own choice always wins.
"""

from __future__ import annotations

import os

import jax

NO_CONFIGURE_VARIABLE = "JAXAVOID_NO_CONFIGURE"


def configure_cpu(devices: int | None = None, *, inline_dispatch: bool = True) -> dict[str, object]:
    """Split the CPU into ``devices`` JAX devices and run single-device calls on the calling thread.

    Args:
        devices: CPU devices to create, so that ``evaluate`` shards scenarios over every core. Default:
            ``JAXAVOID_CPU_DEVICES`` when set, else ``os.cpu_count()``. 1 leaves JAX's single device. Nothing is
            changed when the user already chose (``jax_num_cpu_devices``, or
            ``--xla_force_host_platform_device_count`` in ``XLA_FLAGS``).
        inline_dispatch: ``jax_cpu_enable_async_dispatch=False``. Every jaxavoid call waits for its result, so
            dispatching to a worker thread buys no overlap, and the hand-over costs more than one single-vehicle
            decision: 54–96 µs per decision with it, 24 µs without (``compare.decision_latency``). Sharded
            computations are not affected. Left alone when ``JAX_CPU_ENABLE_ASYNC_DISPATCH`` is set.

    Returns the settings that were applied, ``{"jax_num_cpu_devices": N, ...}`` (empty when none was).
    """
    applied: dict[str, object] = {}
    if devices is None:
        wanted = os.environ.get("JAXAVOID_CPU_DEVICES", "")
        devices = int(wanted) if wanted.strip().isdigit() else (os.cpu_count() or 1)
    chosen = jax.config.jax_num_cpu_devices != -1 or "xla_force_host_platform_device_count" in os.environ.get(
        "XLA_FLAGS", "")
    if devices > 1 and not chosen and _update("jax_num_cpu_devices", devices):
        applied["jax_num_cpu_devices"] = devices
    if inline_dispatch and "JAX_CPU_ENABLE_ASYNC_DISPATCH" not in os.environ and _update(
            "jax_cpu_enable_async_dispatch", False):
        applied["jax_cpu_enable_async_dispatch"] = False
    return applied


def configure_at_import() -> dict[str, object]:
    """What ``import jaxavoid`` runs: :func:`configure_cpu` with its defaults, unless ``JAXAVOID_NO_CONFIGURE=1``."""
    if os.environ.get(NO_CONFIGURE_VARIABLE, "").strip() not in ("", "0"):
        return {}
    return configure_cpu()


def _update(name: str, value) -> bool:
    try:
        jax.config.update(name, value)
    except RuntimeError:  # backends already initialised: keep what the user has
        return False
    return True
