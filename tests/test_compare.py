"""experiments/compare.py refuses bad input with one line and exit code 2, before JAX; it
batches only the policies that stack."""

import subprocess
import sys
from pathlib import Path

import numpy as np
from conftest import load_script

SCRIPT = Path(__file__).resolve().parent.parent / "experiments" / "compare.py"


def _run(*args):
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True,
                          text=True, timeout=120)


def test_bad_input_exits_2_naming_the_problem(tmp_path):
    r = _run("--run", f"es={tmp_path}")
    assert r.returncode == 2 and "no params.npz" in r.stderr
    for f in ("params.npz", "summary.json", "config.json"):
        (tmp_path / f).write_text("{}")
    r = _run("--run", f"es={tmp_path}", "--run", f"es={tmp_path}")
    assert r.returncode == 2 and "used twice" in r.stderr
    r = _run("--run", f"es={tmp_path}", "--mujoco", "ppo")
    assert r.returncode == 2 and "not a run label" in r.stderr
    r = _run("--run", "nolabel")
    assert r.returncode == 2 and "LABEL=DIR" in r.stderr
    r = _run("--run", f"es={tmp_path}", "--figure", str(tmp_path / "no" / "f.png"))
    assert r.returncode == 2 and "no such folder" in r.stderr


def test_policies_batch_only_with_their_own_shapes():
    compare = load_script("compare")
    from pushrec_jax import config
    from pushrec_jax.control import mlp, policy

    def net(width):
        w = (np.zeros((13, width)), np.zeros((width, 6)))
        return mlp.MLPPolicy(np.zeros(13), np.ones(13), w, (np.zeros(width), np.zeros(6)))

    small, large = config.TABLE_PRESETS["small"], config.TABLE_PRESETS["large"]
    items = [("a", policy.zeros(small), small), ("b", policy.default_table(small), small),
             ("c", policy.zeros(large), large), ("ppo64", net(64), 0.25),
             ("ppo32", net(32), 0.25), ("ppo64b", net(64), 0.25), ("ppo64d0", net(64), 0.0)]
    groups = {tuple(k for k, _ in members) for members in compare.batches(items).values()}
    assert groups == {("a", "b"), ("c",), ("ppo64", "ppo64b"), ("ppo32",), ("ppo64d0",)}
