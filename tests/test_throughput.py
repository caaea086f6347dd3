"""sweeps/throughput.py: the benchmark runs at its --quick sizes with every headline figure, and its profile
attributes XLA's kernels to the right functions."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tests.sweep_scripts import load_sweep

SCRIPT = Path(__file__).resolve().parent.parent / "sweeps" / "throughput.py"


@pytest.fixture(scope="module")
def throughput():
    return load_sweep("throughput")


def test_quick_run_reports_every_headline_figure_and_agrees_with_numpy():
    run = subprocess.run([sys.executable, str(SCRIPT), "--quick", "--json", "--repeats", "1"], check=True,
                         capture_output=True, text=True)
    summary = json.loads(run.stdout.strip().splitlines()[-1])
    for key in ("vehicle_steps_per_s", "numpy_reference_vehicle_steps_per_s", "ratio", "compile_s",
                "single_decision_us", "peak_rss_mb", "devices", "value_and_grad_over_forward"):
        assert summary[key] > 0, key
    assert summary["reference_agreement"] == "4/4"
    for key in ("edges_vehicle_steps_per_s", "no_edges_vehicle_steps_per_s", "crowded_vehicle_steps_per_s"):
        assert summary[key] > 0, key
    assert summary["ratio"] == pytest.approx(summary["no_edges_vehicle_steps_per_s"]
                                             / summary["numpy_reference_vehicle_steps_per_s"])
    assert {row["method"] for row in summary["rows"]} == {"paper", "apf", "dwa"}
    (road,) = summary["road"]  # --quick: the paper's method with and without road edges
    assert road["method"] == "paper" and road["with_edges"] > 0 and road["without_edges"] > 0
    assert road["with_over_without"] == pytest.approx(road["with_edges"] / road["without_edges"])
    assert summary["vehicle_steps_per_s"] == summary["edges_vehicle_steps_per_s"] == road["with_edges"]
    assert summary["crowded_over_edges"] == pytest.approx(summary["crowded_vehicle_steps_per_s"]
                                                          / summary["edges_vehicle_steps_per_s"])
    recorded = {(row["scenes"], row["obstacles"]) for row in summary["recorded_rows"]}
    assert recorded == {("synthetic (CV)", 8), ("replay + edges", 64), ("replay + edges", 192)}
    assert all(row["vehicle_steps_per_s"] > 0 and row["planner_obstacles"] == 16 for row in summary["recorded_rows"])


# A hand-made module, its frames written as XLA's text dump writes them (parent_frame_id one above the parent's
# number, 1 for none): %a comes from free_gaps (frame 2) called by analyse_sectors (frame 1); %b from a frame outside
# the package (4) called by blocked_intervals (3), itself called by analyse_sectors; %c from outside the package only,
# %d from no frame.
HLO = """HloModule test

FileNames
1 "/x/jaxavoid/sectors.py"
2 "/x/site-packages/jax/numpy.py"

FunctionNames
1 "analyse_sectors"
2 "free_gaps"
3 "where"
4 "blocked_intervals"

FileLocations
1 {file_name_id=1 function_name_id=1 line=10 end_line=10 column=1 end_column=2}
2 {file_name_id=1 function_name_id=2 line=20 end_line=20 column=1 end_column=2}
3 {file_name_id=2 function_name_id=3 line=30 end_line=30 column=1 end_column=2}
4 {file_name_id=1 function_name_id=4 line=40 end_line=40 column=1 end_column=2}

StackFrames
1 {file_location_id=1 parent_frame_id=1}
2 {file_location_id=2 parent_frame_id=2}
3 {file_location_id=4 parent_frame_id=2}
4 {file_location_id=3 parent_frame_id=4}
5 {file_location_id=3 parent_frame_id=1}

ENTRY %main {
  %a = f32[4]{0} fusion(%p), kind=kLoop, calls=%f, metadata={op_name="x" stack_frame_id=2}
  %b = f32[4]{0} fusion(%p), kind=kLoop, calls=%g, metadata={op_name="y" stack_frame_id=4}
  %c = f32[4]{0} add(%a, %b), metadata={op_name="z" stack_frame_id=5}
  ROOT %d = f32[4]{0} add(%c, %c), metadata={op_name="w" stack_frame_id=9}
}
"""


def test_kernel_stacks_walk_every_package_frame_innermost_first(throughput):
    assert throughput.kernel_stacks(HLO) == {"a": ["sectors.free_gaps", "sectors.analyse_sectors"],
                                             "b": ["sectors.blocked_intervals", "sectors.analyse_sectors"],
                                             "c": ["(numpy.where)"], "d": ["(other)"]}


def test_profile_shares_cover_the_step_and_name_the_planner(throughput):
    own, inclusive = throughput.profile_step(batch=16, horizon=5)
    assert sum(share for _, _, share in own) == pytest.approx(1.0)
    assert all(microseconds > 0 for _, microseconds, _ in own + inclusive)
    assert {"free_sectors.free_gaps", "free_sectors.blocked_intervals"} <= {name for name, _, _ in own}
    # A real dump's stacks: every kernel built in the package runs inside the jitted evaluation, so its inclusive
    # share is all but what no package frame owns; a function's inclusive share is at least its own.
    outside = sum(share for name, _, share in own if name.startswith("("))
    shares = {name: share for name, _, share in inclusive}
    assert shares["loop._evaluate_unchecked"] == pytest.approx(1.0 - outside)
    for name, _, share in own:
        if not name.startswith("("):
            assert shares[name] >= share - 1e-12, name
    assert shares["free_sectors.hard_decision"] >= shares["free_sectors.analyse_sectors"] > 0
