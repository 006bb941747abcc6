"""experiments/perf/runtime_bench.py: the robot runtime's cost per tick, in a process without JAX,
for a table and an MLP export; bad input is refused with one line and exit code 2.

(The figures themselves are in docs/PERFORMANCE.md; no timing is asserted here.)"""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pushrec_jax import config as config_lib
from pushrec_jax.control import mlp
from pushrec_jax.deploy import export
from pushrec_jax.task.env import OBS_SIZE

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = ROOT / "experiments" / "perf" / "runtime_bench.py"


def bench(*args, timeout=120):
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True,
                          timeout=timeout)


def mlp_export(path, robot):
    rng = np.random.default_rng(0)
    widths = (OBS_SIZE, 32, 32, 12)
    w = tuple(rng.normal(0, 0.5, (a, b)).astype(np.float32)
              for a, b in zip(widths[:-1], widths[1:]))
    b = tuple(np.zeros(n, np.float32) for n in widths[1:])
    net = mlp.MLPPolicy(np.zeros(OBS_SIZE, np.float32), np.ones(OBS_SIZE, np.float32), w, b)
    return export.save(path, config_lib.Config(), robot, net)


@pytest.mark.parametrize("kind, walk", [("table", "stop"), ("mlp", "walking")])
def test_times_every_tick_without_jax(kind, walk, robot, tmp_path):
    params = (export.robot_table() if kind == "table"
              else mlp_export(tmp_path / "mlp.npz", robot))
    r = bench("--params", str(params), "--walk", walk, "--ticks", "300", "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["policy_kind"] == kind and out["walk"] == walk and out["ticks"] == 300
    assert out["jax_imported"] is False
    assert out["control_hz"] == 50.0 and out["budget_us"] == 20000.0
    assert 0 < out["p50_us"] <= out["p99_us"] <= out["max_us"]
    assert out["mean_us"] <= out["max_us"]
    assert out["p99_share"] == pytest.approx(out["p99_us"] / out["budget_us"], abs=1e-4)
    if kind == "table":
        # The robot's table answers the 1.5 rad/s pushes with capture steps and hip bends,
        # so those branches of Controller.step were timed too.
        assert out["capture_steps"] > 0 and out["hip_bends"] > 0


def test_no_push_no_strategy(tmp_path):
    """With the pushes at 0 rad/s the robot's table (the default) stands still: no capture
    step, and the hips move less than 0.01 rad. (Its STOP cells bend the hips in proportion
    to θ_IMU's pitch from zero, so the readings' noise moves them a little: 0.0076 rad at
    most; the table before it, robot_previous.npz, not at all.)"""
    r = bench("--push-rad-s", "0", "--ticks", "200", "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert Path(out["params"]) == export.robot_table()      # tables.json's robot entry
    assert out["capture_steps"] == 0 and out["hip_offset_max_rad"] < 0.01
    pushed = json.loads(bench("--ticks", "200", "--json").stdout)
    assert pushed["capture_steps"] > 0 and pushed["hip_offset_max_rad"] > 0.03


@pytest.mark.parametrize("args, words", [
    (["--ticks", "0"], "--ticks must be >= 1"),
    (["--push-every-s", "0"], "--push-every-s must be a positive number"),
    (["--push-rad-s", "nan"], "--push-rad-s must be >= 0"),
    (["--params", "nowhere.npz"], "nowhere.npz: no such file"),
])
def test_bad_input_exits_2_with_one_line(args, words):
    r = bench(*args)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0], r.stderr


def test_a_truncated_export_is_refused_naming_it(tmp_path):
    cut = tmp_path / "cut.npz"
    cut.write_bytes(export.robot_table().read_bytes()[:300])
    r = bench("--params", str(cut))
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "cut.npz" in lines[0], r.stderr
