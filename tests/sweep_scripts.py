"""The scripts under sweeps/ as modules, for tests of their functions (they are scripts, not a package)."""

import importlib.util
import sys
from pathlib import Path

SWEEPS = Path(__file__).resolve().parent.parent / "sweeps"


def load_sweep(name: str):
    """sweeps/NAME.py, executed as a fresh module named NAME (its ``main`` is not run), with sweeps/ on
    ``sys.path`` as when the script runs (a script may import its siblings)."""
    if str(SWEEPS) not in sys.path:
        sys.path.append(str(SWEEPS))
    spec = importlib.util.spec_from_file_location(name, SWEEPS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
