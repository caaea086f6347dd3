"""Graded scenario families and named, versioned benchmark suites. Above ``model``, beside ``recorded``.

- :mod:`jaxavoid.suites.families`: six families (dense traffic, narrow passages, crossing pedestrians, cut-ins,
  oncoming traffic, mixed urban), each a batched, keyed generator with a five-level difficulty knob;
- :mod:`jaxavoid.suites.registry`: the named suites (``narrow-v2``, ...), their pinned keys and fingerprints,
  and which are current.
"""

from jaxavoid.suites.families import FAMILIES, KNOBS, LEVEL_COUNT, LEVELS, generate, level_knobs
from jaxavoid.suites.registry import (
    CURRENT,
    KEYS_PER_LEVEL,
    SUITES,
    Suite,
    fingerprint,
    get_suite,
    suite,
    suite_config,
)

__all__ = ["CURRENT", "FAMILIES", "KEYS_PER_LEVEL", "KNOBS", "LEVELS", "LEVEL_COUNT", "SUITES", "Suite", "fingerprint",
           "generate", "get_suite", "level_knobs", "suite", "suite_config"]
