"""The ``jaxavoid demo`` command: its table, metrics.csv, trajectories.png and its refusals of bad options."""

import csv
import subprocess
import sys

import pytest

from jaxavoid.cli import main
from jaxavoid.model.metrics import METRIC_NAMES

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def test_demo_prints_the_table_and_writes_csv_and_png(tmp_path, capsys):
    status = main(["demo", "--out", str(tmp_path), "--scenarios", "16", "--horizon", "120"])
    assert status == 0
    out = capsys.readouterr().out

    for name in METRIC_NAMES:
        assert name in out, name
    assert "Random roads: 16 scenarios (seed 0)" in out
    assert "95% CI" in out and "vehicle-steps/s" in out
    for kind in ("static", "vehicle", "pedestrian"):  # one line per paper-road scenario (30, 20, 10 m)
        assert sum(line.split()[:1] == [kind] for line in out.splitlines()) == 3, kind
    assert str(tmp_path / "metrics.csv") in out and str(tmp_path / "trajectories.png") in out

    with (tmp_path / "metrics.csv").open(newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == 16
    assert set(METRIC_NAMES) <= set(rows[0])
    assert [int(row["scenario"]) for row in rows] == list(range(16))
    for row in rows:
        assert sorted(int(row[name]) for name in ("success", "collision", "timeout")) == [0, 0, 1]
        assert 1 <= int(row["steps"]) <= 120
        for name in METRIC_NAMES:
            float(row[name])  # NaN and inf are written as "nan" and "inf", which parse

    data = (tmp_path / "trajectories.png").read_bytes()
    assert data[:8] == PNG_SIGNATURE
    assert len(data) > 10_000


def test_unknown_option_is_refused(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["demo", "--no-such-option", "3"])
    assert exit_info.value.code == 2
    assert "--no-such-option" in capsys.readouterr().err


@pytest.mark.parametrize("option, value", [("--scenarios", "0"), ("--scenarios", "ten"), ("--horizon", "0"),
                                           ("--seed", "-1")])
def test_invalid_values_are_refused(capsys, option, value, tmp_path):
    with pytest.raises(SystemExit) as exit_info:
        main(["demo", "--out", str(tmp_path / "never"), option, value])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert option in err and "must be an integer" in err
    assert "Traceback" not in err
    assert not (tmp_path / "never").exists()


def test_out_that_is_a_file_is_refused(capsys, tmp_path):
    target = tmp_path / "a-file"
    target.write_text("")
    with pytest.raises(SystemExit) as exit_info:
        main(["demo", "--out", str(target)])
    assert exit_info.value.code == 2
    assert "--out" in capsys.readouterr().err


def test_module_help_runs():
    result = subprocess.run([sys.executable, "-m", "jaxavoid", "demo", "--help"], capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 0, result.stderr
    for option in ("--out", "--scenarios", "--horizon", "--seed"):
        assert option in result.stdout
