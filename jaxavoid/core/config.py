"""JAX's process-wide configuration for jaxavoid on the CPU: the one place that changes it.

Importing ``jaxavoid`` calls :func:`configure_cpu` once with its defaults, unless the environment variable
``JAXAVOID_NO_CONFIGURE=1`` is set; nothing else in the package touches ``jax.config`` or ``XLA_FLAGS``. The
command line calls :func:`configure_cpu` itself. The settings only matter on the CPU and are skipped once JAX has
started its backends (jaxavoid imported after a first JAX computation, or after a library that starts them): the
user's own choice always wins. When that leaves fewer CPU devices than it would make, a ``RuntimeWarning`` says so.
"""

from __future__ import annotations

import os
import warnings

import jax

NO_CONFIGURE_VARIABLE = "JAXAVOID_NO_CONFIGURE"
CLASSIC_EMITTERS_VARIABLE = "JAXAVOID_XLA_CLASSIC_EMITTERS"
CLASSIC_EMITTERS_FLAG = "--xla_cpu_use_fusion_emitters=false"
# The jaxlib releases whose XLA has the flag and on which its effect was measured: XLA aborts the process on a flag
# it does not know, so an untested release is left with XLA's default rather than risked.
CLASSIC_EMITTERS_JAXLIB = ((0, 10), (0, 11))


def configure_cpu(devices: int | None = None, *, inline_dispatch: bool = True,
                  classic_emitters: bool | None = None) -> dict[str, object]:
    """Split the CPU into ``devices`` JAX devices, run single-device calls on the calling thread, and, on request,
    compile with XLA's classic CPU emitters.

    Args:
        devices: CPU devices to create, so that ``evaluate`` shards scenarios over every core. Default:
            ``JAXAVOID_CPU_DEVICES`` when set, else ``os.cpu_count()``. 1 leaves JAX's single device. Nothing is
            changed when the user already chose (``jax_num_cpu_devices``, or
            ``--xla_force_host_platform_device_count`` in ``XLA_FLAGS``).
        inline_dispatch: ``jax_cpu_enable_async_dispatch=False``. Every jaxavoid call waits for its result, so
            dispatching to a worker thread buys no overlap, and the hand-over costs more than one single-vehicle
            decision: 54–96 µs per decision with it, 24 µs without (``compare.decision_latency``). Sharded
            computations are not affected. Left alone when ``JAX_CPU_ENABLE_ASYNC_DISPATCH`` is set.
        classic_emitters: add ``--xla_cpu_use_fusion_emitters=false`` to ``XLA_FLAGS``, which XLA reads when its
            CPU backend starts. Default: ``JAXAVOID_XLA_CLASSIC_EMITTERS=1`` in the environment, else off. With
            XLA's classic element-wise emitters the closed loop compiles 25–35 % faster and DWA's 45 predicted
            samples per decision run 1.5–3× faster, but the paper's method with road edges runs 10–20 % slower
            (measured on jaxlib 0.10.2, a 2-core AVX-512 CPU; docs/devices-and-scale.md): worth it for short,
            compile-bound runs such as the test suite, not for large batches of the paper's method. Results
            differ in float32's last bits. Only on jaxlib 0.10.x, where it was measured (XLA stops the process on
            a flag it does not know), and left alone when ``XLA_FLAGS`` already names
            ``xla_cpu_use_fusion_emitters``.

    Returns the settings that were applied, ``{"jax_num_cpu_devices": N, ...}`` (empty when none was).
    """
    applied: dict[str, object] = {}
    if devices is None:
        wanted = os.environ.get("JAXAVOID_CPU_DEVICES", "")
        devices = int(wanted) if wanted.strip().isdigit() else (os.cpu_count() or 1)
    chosen = jax.config.jax_num_cpu_devices != -1 or "xla_force_host_platform_device_count" in os.environ.get(
        "XLA_FLAGS", "")
    if devices > 1 and not chosen:
        if _update("jax_num_cpu_devices", devices):
            applied["jax_num_cpu_devices"] = devices
        else:
            _warn_if_fewer_devices(devices)
    if inline_dispatch and "JAX_CPU_ENABLE_ASYNC_DISPATCH" not in os.environ and _update(
            "jax_cpu_enable_async_dispatch", False):
        applied["jax_cpu_enable_async_dispatch"] = False
    if classic_emitters is None:
        classic_emitters = os.environ.get(CLASSIC_EMITTERS_VARIABLE, "").strip() not in ("", "0")
    if classic_emitters and _add_classic_emitters_flag():
        applied["XLA_FLAGS"] = CLASSIC_EMITTERS_FLAG
    return applied


def configure_at_import() -> dict[str, object]:
    """What ``import jaxavoid`` runs: :func:`configure_cpu` with its defaults, unless ``JAXAVOID_NO_CONFIGURE=1``."""
    if os.environ.get(NO_CONFIGURE_VARIABLE, "").strip() not in ("", "0"):
        return {}
    return configure_cpu()


def _warn_if_fewer_devices(devices: int) -> None:
    """Warn when JAX's CPU backend started before jaxavoid could split it and holds fewer than ``devices``
    devices: ``evaluate`` then shards over fewer cores, silently slower (another library's import, such as
    gymnax's, or a first JAX computation, came first)."""
    started = len(jax.devices("cpu"))
    if started < devices:
        warnings.warn(
            f"jaxavoid: JAX's CPU backend was started before jaxavoid was imported, with {started} CPU device(s) "
            f"instead of {devices}, so evaluate shards over {started}; import jaxavoid before any other JAX library "
            f"or computation, or set JAXAVOID_CPU_DEVICES={started} to keep this and silence the warning",
            RuntimeWarning, stacklevel=3)


def _update(name: str, value) -> bool:
    try:
        jax.config.update(name, value)
    except RuntimeError:  # backends already initialised: keep what the user has
        return False
    return True


def classic_emitters_tested() -> bool:
    """Whether the installed jaxlib is one of the releases where the classic emitters' flag was measured."""
    import jaxlib

    low, high = CLASSIC_EMITTERS_JAXLIB
    return low <= tuple(int(part) for part in jaxlib.__version__.split(".")[:2]) < high


def _add_classic_emitters_flag() -> bool:
    """Append the classic emitters' flag to ``XLA_FLAGS`` while XLA has not read it yet, on the tested jaxlib
    releases only."""
    from jax._src import xla_bridge

    current = os.environ.get("XLA_FLAGS", "")
    if not classic_emitters_tested() or CLASSIC_EMITTERS_FLAG.split("=")[0] in current:
        return False
    if getattr(xla_bridge, "backends_are_initialized", lambda: True)():
        return False  # XLA has read its flags: the running backend would not see the change
    os.environ["XLA_FLAGS"] = f"{current} {CLASSIC_EMITTERS_FLAG}".strip()
    return True
