"""Fuzzing: the property-based tests of tests/test_properties.py under the ``fuzz`` profile, at least 10,000 cases.

Each test runs with many more examples than in CI (random, not derandomised): generated scenes with road edges
rolled out and checked for finite metrics, one outcome and the rigid-motion, permutation and padding invariances;
random roads checked for determinism by key; invalid values of every Params, SimConfig, from_arrays, random_road
and Scenario field checked for a ValidationError naming the field; bad options and files of every command checked
for exit status 2 and one error line. Prints the cases run, by kind, and the wall time.

    python sweeps/fuzz.py [--rollouts N] [--host N] [--commands N]

(examples per test: 150 rollout cases, 1,700 host-side refusals and 150 commands by default). A failure prints
hypothesis's falsifying example and exits with status 1.
"""

from __future__ import annotations

import argparse
import inspect
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


class _Temporary:
    """The one method of pytest's ``tmp_path_factory`` the command tests use."""

    def __init__(self, folder: str):
        self.folder = Path(folder)

    def getbasetemp(self) -> Path:
        return self.folder


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rollouts", type=int, default=150, help="examples per rollout test (default 150)")
    parser.add_argument("--host", type=int, default=1700, help="examples per refusal test (default 1700)")
    parser.add_argument("--commands", type=int, default=150, help="examples per command test (default 150)")
    args = parser.parse_args(argv)
    os.environ.update({"JAXAVOID_HYPOTHESIS_PROFILE": "fuzz", "JAXAVOID_FUZZ_ROLLOUT": str(args.rollouts),
                       "JAXAVOID_FUZZ_HOST": str(args.host), "JAXAVOID_FUZZ_CLI": str(args.commands)})
    sys.path.insert(0, str(ROOT))
    import jax

    jax.config.update("jax_numpy_rank_promotion", "raise")  # as in the test suite (tests/conftest.py)
    from tests import test_properties as properties

    tests = [getattr(properties, name) for name in dir(properties)
             if name.startswith("test_") and hasattr(getattr(properties, name), "hypothesis")]
    start = time.perf_counter()
    with tempfile.TemporaryDirectory() as folder:
        for test in tests:
            began, before = time.perf_counter(), sum(properties.CASES.values())
            wanted = inspect.signature(test).parameters
            arguments = {"tmp_path_factory": _Temporary(folder)} if "tmp_path_factory" in wanted else {}
            test(**arguments)
            print(f"{test.__name__}: {sum(properties.CASES.values()) - before} cases in "
                  f"{time.perf_counter() - began:.1f} s", flush=True)
    total = sum(properties.CASES.values())
    kinds = ", ".join(f"{count} {kind}" for kind, count in sorted(properties.CASES.items()))
    print(f"fuzz: {total} cases ({kinds}) in {time.perf_counter() - start:.0f} s, all passed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
