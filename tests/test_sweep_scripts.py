"""The example studies in sweeps/ run end to end at their --quick sizes and write their tables and figures."""

import runpy
import sys
from pathlib import Path

import pandas as pd
import pytest

SWEEPS = Path(__file__).resolve().parent.parent / "sweeps"
EXPECTED = {
    "eta_beta_grid": ("aggregate.csv", "rank_agreement.csv", "eta_beta_heatmaps.png", "rank_agreement.png"),
    "threshold_study": ("aggregate.csv", "threshold_summary.csv", "thresholds.png"),
    "sobol_sensitivity": ("aggregate.csv", "sobol_indices.csv", "sobol_indices.png"),
}


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_example_study_runs_quick(name, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", [f"{name}.py", "--quick", "--out", str(tmp_path)])
    with pytest.raises(SystemExit) as exit_info:
        runpy.run_path(str(SWEEPS / f"{name}.py"), run_name="__main__")
    assert exit_info.value.code in (0, None)
    for file in EXPECTED[name]:
        assert (tmp_path / file).stat().st_size > 0, file
    aggregate = pd.read_csv(tmp_path / "aggregate.csv")
    assert aggregate["set"].tolist() == list(range(len(aggregate)))  # every set once, in order
    assert ((aggregate["success_rate"] >= 0) & (aggregate["success_rate"] <= 1)).all()
