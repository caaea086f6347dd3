"""Every method's metrics on fixed roads, saved or compared bit for bit: the check a refactor must pass.

    python sweeps/metrics_fingerprint.py --save before.npz      # on the commit before the change
    python sweeps/metrics_fingerprint.py --against before.npz   # on the commit after it
    python sweeps/metrics_fingerprint.py --road --save before-road.npz   # the same with road edges on


It evaluates ``random_road(key(0), 1024)`` and the paper's road (pedestrians and vehicles at 30, 20 and 10 m) with
every method in the hard mode (``--road``: 256 random roads and the paper's road, generated with
``road=True``), and the paper's method and DWA in the relaxed and straight-through modes, with the
default parameters and the full horizon. ``--against`` prints, per method and mode, the largest absolute
difference over every metric (NaN equal to NaN, +inf equal to +inf) and exits 1 when any differs.
Only public names are used, so the script runs unchanged on both sides of a refactor.
"""

from __future__ import annotations

import argparse
import sys

import jax
import numpy as np

import jaxavoid

RUNS = (("paper", "hard"), ("apf", "hard"), ("dwa", "hard"), ("paper", "relaxed"), ("paper", "straight_through"),
        ("dwa", "relaxed"), ("dwa", "straight_through"))
METHODS_OF_THIS_VERSION = ("direct",)  # newer methods: saved when present, skipped when the other side lacks them


def scenario_sets(road: bool = False):
    paper = jaxavoid.concatenate_scenarios([jaxavoid.paper_road(kind=kind, road=road)
                                            for kind in ("pedestrian", "vehicle")])
    return {"random": jaxavoid.random_road(jax.random.key(0), 256 if road else 1024, road=road), "paper_road": paper}


def fingerprint(road: bool = False) -> dict[str, np.ndarray]:
    runs = list(RUNS)
    for method in METHODS_OF_THIS_VERSION:
        try:
            jaxavoid.SimConfig(method=method)
            runs.append((method, "hard"))
        except jaxavoid.ValidationError:
            pass
    arrays = {}
    for kind, scenarios in scenario_sets(road).items():
        for method, mode in runs:
            metrics = jaxavoid.evaluate(scenarios, jaxavoid.Params(),
                                        jaxavoid.SimConfig(method=method, planner_mode=mode)).metrics
            for name in type(metrics).__dataclass_fields__:
                arrays[f"{kind}/{method}/{mode}/{name}"] = np.asarray(getattr(metrics, name))
    return arrays


def largest_differences(before: dict, after: dict) -> dict[str, float]:
    largest: dict[str, float] = {}
    for key, old in before.items():
        run = key.rsplit("/", 1)[0]
        new = after[key]
        equal = (old == new) | (np.isnan(old.astype(float)) & np.isnan(new.astype(float)))
        finite = np.isfinite(old.astype(float)) & np.isfinite(new.astype(float))
        with np.errstate(invalid="ignore"):  # inf − inf where both are +inf: already counted as equal
            gap = np.where(equal, 0.0, np.where(finite, np.abs(old.astype(float) - new.astype(float)), np.inf))
        largest[run] = max(largest.get(run, 0.0), float(gap.max(initial=0.0)))
    return largest


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    group = parser.add_mutually_exclusive_group(required=True)
    group.add_argument("--save", metavar="FILE")
    group.add_argument("--against", metavar="FILE")
    parser.add_argument("--road", action="store_true", help="road edges on (256 random roads and the paper's road)")
    args = parser.parse_args()
    arrays = fingerprint(args.road)
    if args.save:
        with open(args.save, "wb") as file:  # a file object: NumPy would append ".npz" to a name without it
            np.savez_compressed(file, **arrays)
        print(f"saved {len(arrays)} metric arrays to {args.save}")
        return 0
    before = dict(np.load(args.against))
    missing = sorted(set(before) - set(arrays))
    if missing:
        print(f"missing in this version: {missing[:5]}")
        return 1
    largest = largest_differences(before, arrays)
    for run, gap in largest.items():
        print(f"{run:32s} largest difference {gap:.3g}")
    worst = max(largest.values())
    print(f"largest difference over {len(before)} metric arrays: {worst:.3g}")
    return 0 if worst == 0.0 else 1


if __name__ == "__main__":
    sys.exit(main())
