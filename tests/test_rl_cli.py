"""``jaxavoid train`` end to end at a tiny size, its refusals, ``compare --policy`` refusing a bad file, and
``SimConfig(method="policy")`` from a written policy file."""

import jax
import numpy as np
import pytest

pytest.importorskip("gymnax")

from jaxavoid import Params, SimConfig, evaluate, load_policy, random_road  # noqa: E402
from jaxavoid.cli import main  # noqa: E402

TINY_TOML = """
seeds = 2
chunk = 1
[ppo]
num_envs = 8
num_steps = 8
total_timesteps = 128
update_epochs = 1
num_minibatches = 2
bank_size = 8
horizon = 40
[ppo.layout]
obstacles = 2
hidden = [8]
[[reward]]
name = "guided"
[[reward]]
name = "sparse"
eta = 0.0
beta = 0.0
"""


def test_train_writes_the_policy_curves_and_tables(tmp_path, capsys):
    config = tmp_path / "tiny.toml"
    config.write_text(TINY_TOML)
    out = tmp_path / "out"
    status = main(["train", "--out", str(out), "--config", str(config), "--heldout", "8", "--no-progress"])
    assert status == 0
    for name in ("policy.npz", "learning_curves.png", "metrics.csv", "heldout.csv", "checkpoint.npz"):
        assert (out / name).stat().st_size > 0, name
    lines = (out / "metrics.csv").read_text().splitlines()
    assert len(lines) == 1 + 2 * 2 * 2  # header + settings x seeds x updates
    assert lines[0].startswith("setting,seed,update,env_steps,")
    printed = capsys.readouterr().out
    assert "held-out roads" in printed and "success" in printed
    weights = load_policy(out / "policy.npz")
    assert weights.layout.obstacles == 2 and weights.layout.hidden == (8,)
    metrics = evaluate(random_road(jax.random.key(1), 8, road=True), Params(policy=weights),
                       SimConfig(method="policy", horizon=40)).metrics
    heldout = np.genfromtxt(out / "heldout.csv", delimiter=",", names=True)
    np.testing.assert_array_equal(heldout["success"].astype(bool), np.asarray(metrics.success))
    # run again: the checkpoint is complete, so nothing is trained and the same policy is written
    assert main(["train", "--out", str(out), "--config", str(config), "--heldout", "8", "--no-progress"]) == 0
    again = load_policy(out / "policy.npz")
    np.testing.assert_array_equal(np.asarray(again.kernels[0]), np.asarray(weights.kernels[0]))


@pytest.mark.parametrize("text, message", [
    ("seeds = 0\n", "seeds must be"),
    ("[ppo]\nno_such = 1\n", "no_such"),
    ("[[reward]]\nname = 'x'\ngamma = 1.0\n", "unknown field 'gamma'"),
    ("[[reward]]\nname = 'x'\neta = nan\n", "eta must be a finite number"),
    ("[[reward]]\nname = 'x'\neta = '2'\n", "eta must be a finite number"),
    ("[[reward]]\nname = 'x'\neta = true\n", "eta must be a finite number"),
    ("[ppo.layout]\naction = 'fly'\n", "policy.action"),
    ("not toml at all [", "cannot read the training config"),
])
def test_bad_training_configs_are_refused(tmp_path, capsys, text, message):
    config = tmp_path / "bad.toml"
    config.write_text(text)
    assert main(["train", "--out", str(tmp_path / "out"), "--config", str(config), "--no-progress"]) == 2
    error = capsys.readouterr().err.strip()
    assert len(error.splitlines()) == 1 and message in error and error.startswith("jaxavoid train: error:")


def test_compare_refuses_a_bad_policy_file(tmp_path, capsys):
    junk = tmp_path / "junk.npz"
    junk.write_text("no")
    assert main(["compare", "--out", str(tmp_path / "out"), "--policy", str(junk), "--scenarios", "4",
                 "--no-progress"]) == 2
    error = capsys.readouterr().err.strip()
    assert len(error.splitlines()) == 1 and "cannot read a policy" in error
