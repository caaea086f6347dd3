"""Shared test settings: strict shape promotion, small sizes, one compilation cache per test run.

Most of the suite's time is XLA compiling. The pytest process that starts a run (the xdist controller, or the only
process without xdist) makes a fresh directory for JAX's persistent compilation cache and names it in the
environment before JAX starts, so the workers and every child process a test starts (command line, notebook
kernels, sweep scripts) inherit it: a function compiled in one of them is loaded, not compiled again, in the others.
The directory lives for this run only (removed at exit); a cached executable is the one XLA built, so results are the
same as without it. ``JAXAVOID_TEST_XLA_CACHE=DIR`` names the directory instead, kept after the run: ``.ci/run`` gives
its two pytest runs (two virtual environments, the same JAX) one directory, so the second loads what the first
compiled.
"""

import atexit
import os
import shutil
import tempfile

_OWN_CACHE = "PYTEST_XDIST_WORKER" not in os.environ  # workers share their controller's directory
if _OWN_CACHE:
    _CACHE_DIR = os.environ.get("JAXAVOID_TEST_XLA_CACHE", "")
    if not _CACHE_DIR:
        _CACHE_DIR = tempfile.mkdtemp(prefix="jaxavoid-test-xla-cache-")
        atexit.register(shutil.rmtree, _CACHE_DIR, ignore_errors=True)
    os.environ["JAX_COMPILATION_CACHE_DIR"] = _CACHE_DIR
    # every entry, however quick its compilation: the small ones add up over a few hundred tests
    os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
    os.environ["JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES"] = "-1"

# XLA's classic CPU emitters (jaxavoid.core.config.configure_cpu): the suite's time is mostly compiling, which they
# cut by a quarter; the workers and child processes inherit the setting. Results differ from XLA's default emitters
# in float32's last bits; test_devices.py checks that the two agree, outcome for outcome, on a batch of roads.
os.environ.setdefault("JAXAVOID_XLA_CLASSIC_EMITTERS", "1")

import jax  # noqa: E402  (after the cache settings: JAX reads them when it is imported)
import pytest  # noqa: E402

# Before any test module: importing gymnax starts JAX's CPU backend, after which jaxavoid leaves the device count as
# it is (one device), so a learning test file that imports gymnax first would run on one device, unlike
# `jaxavoid train`.
import jaxavoid  # noqa: E402

jax.config.update("jax_numpy_rank_promotion", "raise")
if _OWN_CACHE:  # in case a plugin imported JAX before this file: it is still unused here, so this takes effect
    jax.config.update("jax_compilation_cache_dir", _CACHE_DIR)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)


@pytest.fixture(scope="session")
def default_params():
    return jaxavoid.Params()


# The files that take longest, longest first (``pytest --durations=0``, summed per file). ``--dist loadfile`` hands
# each file to one worker in queue order; xdist's default queue puts the files with most tests first, which left
# the few-test, slow ones (notebooks, throughput) for last, one worker running them while the other sat idle.
# test_compare.py before the notebooks: the exploration notebook's comparison is its comparison, at its sizes, and
# loads it from the compilation cache when it comes second (measured: the notebook 98 s first, 35 s second, the
# compare fixture 19 s second and 54 s first).
SLOW_FILES = ("test_throughput.py", "test_compare.py", "test_notebooks.py", "test_tuning.py", "test_reference.py",
              "test_estimators.py", "test_commonroad.py", "test_road.py")


def pytest_configure(config):
    if hasattr(config.option, "loadscopereorder"):  # keep the order below instead of xdist's tests-per-file one
        config.option.loadscopereorder = False


def pytest_collection_modifyitems(config, items):
    rank = {name: place for place, name in enumerate(SLOW_FILES)}
    items.sort(key=lambda item: rank.get(item.path.name, len(SLOW_FILES)))  # stable: the rest keep their order
