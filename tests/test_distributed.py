"""Several processes, one run (learn/distributed.py, `train_es.py --distributed`,
`experiments/launch_local.py`): two processes on this CPU, joined by JAX's distributed
runtime with gloo collectives, train the table one process trains; only process 0 writes;
a resume goes on with another process count; a process that fails stops the others.

Every run is its own processes (JAX's runtime is joined once per process), on the tiny
trials of tests/test_train.py so the trial programs come from the persistent cache."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import load_script

from pushrec_jax.learn import train

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("test_distributed")]

ROOT = Path(__file__).resolve().parent.parent
TRAIN_ES = ROOT / "experiments" / "train_es.py"
LAUNCH = ROOT / "experiments" / "launch_local.py"
# tests/test_train.py's TINY: the same trial programs.
TINY = ["env.walk=stop", 'es.learn=["ankle","hip","step"]',
        "es.candidates=2", "es.trials=4", "env.trial_s=0.5", "push.time_s=0.1",
        "train.episodes=4", "train.checkpoint_every=2", "train.region_magnitudes=1",
        "train.region_max_ns=0.6", "es.impulse_min_ns=0.5", "es.impulse_max_ns=3.0"]
ARGS = ["--preset", "quick", *(x for s in TINY for x in ("--set", s)), "--no-figure",
        "--json", "--seed", "3"]
TABLE = ("table_deadband", "table_gain", "table_punch", "table_saturation")
launch_local = load_script("launch_local")


def env(devices: int = 1) -> dict:
    e = dict(os.environ)
    e["XLA_FLAGS"] = (f"{e.get('XLA_FLAGS', '')} --xla_cpu_multi_thread_eigen=false "
                      f"--xla_force_host_platform_device_count={devices}").strip()
    e.pop("JAX_PLATFORMS", None)
    return e


def run(cmd, devices: int = 1, timeout: int = 400):
    return subprocess.run([sys.executable, *map(str, cmd)], cwd=ROOT, env=env(devices),
                          capture_output=True, text=True, timeout=timeout)


def table(path):
    with np.load(path) as z:
        return {k: z[k] for k in TABLE}


def max_diff(a, b) -> float:
    return max(float(np.max(np.abs(a[k] - b[k]))) for k in TABLE)


@pytest.fixture(scope="module")
def one_process(tmp_path_factory):
    """One process, one device, 4 episodes, in this process: snapshots at 2 and 4."""
    out = tmp_path_factory.mktemp("one")
    cfg = train.preset_config("quick", TINY)
    train.train(cfg, out, seed=3, progress=False)
    return out


@pytest.fixture(scope="module")
def two_processes(tmp_path_factory):
    """Two processes of one device each, 2 episodes, through the local launcher."""
    out = tmp_path_factory.mktemp("two") / "run"
    r = run([LAUNCH, 2, "--", *ARGS, "--episodes", "2", "--out", out,
             "--distributed-timeout", "120"])
    return out, r


def test_two_processes_write_one_run(two_processes):
    out, r = two_processes
    assert r.returncode == 0, r.stderr[-3000:]
    (line,) = r.stdout.splitlines()            # the --json line alone (gloo prints to fd 1)
    summary = json.loads(line)
    assert summary["processes"] == 2 and summary["devices"] == 2
    assert summary == json.loads((out / "summary.json").read_text())
    assert sorted(p.name for p in out.iterdir()) == [
        "checkpoint.npz", "config.json", "metrics.csv", "metrics.jsonl", "params.npz",
        "snapshots", "summary.json"]          # process 1 wrote nothing
    rows = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["episode"] for r in rows] == [0, 1]


def test_the_same_table_on_1x1_1x2_and_2x1(two_processes, one_process, tmp_path):
    """2 processes x 1 device, 1 process x 2 devices, 1 process x 1 device: one table.
    Measured: equal bit for bit after 2 episodes (the tolerance below is float rounding)."""
    out2, r = two_processes
    assert r.returncode == 0, r.stderr[-3000:]
    one = table(one_process / "snapshots" / "episode_0002.npz")
    r12 = run([TRAIN_ES, *ARGS, "--episodes", "2", "--out", tmp_path / "1x2"], devices=2)
    assert r12.returncode == 0, r12.stderr[-3000:]
    assert json.loads(r12.stdout)["devices"] == 2
    assert max_diff(table(tmp_path / "1x2" / "snapshots" / "episode_0002.npz"), one) <= 1e-6
    assert max_diff(table(out2 / "snapshots" / "episode_0002.npz"), one) <= 1e-6


def test_a_resume_goes_on_with_the_same_or_another_process_count(two_processes,
                                                                 one_process, tmp_path):
    """The 2-process run resumed by 2 processes to episode 3, then by 1 process to 4: the
    uninterrupted run's table."""
    out2, r = two_processes
    assert r.returncode == 0, r.stderr[-3000:]
    out = tmp_path / "run"
    subprocess.run(["cp", "-r", str(out2), str(out)], check=True)
    r = run([LAUNCH, 2, "--", *ARGS, "--episodes", "3", "--out", out, "--resume"])
    assert r.returncode == 0, r.stderr[-3000:]
    assert json.loads(r.stdout)["episodes"] == 3
    r = run([TRAIN_ES, *ARGS, "--episodes", "4", "--out", out, "--resume"])
    assert r.returncode == 0, r.stderr[-3000:]
    summary = json.loads(r.stdout)
    assert summary["episodes"] == 4 and summary["processes"] == 1
    assert max_diff(table(out / "snapshots" / "episode_0004.npz"),
                    table(one_process / "snapshots" / "episode_0004.npz")) <= 1e-6


def spawn(i: int, n: int, port: int, extra=(), timeout_s: int = 20):
    cmd = [sys.executable, str(TRAIN_ES), *ARGS, *extra, "--distributed", "--coordinator",
           f"127.0.0.1:{port}", "--num-processes", str(n), "--process-id", str(i),
           "--distributed-timeout", str(timeout_s)]
    return subprocess.Popen(cmd, cwd=ROOT, env=env(), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def test_a_process_that_fails_its_check_stops_the_others(tmp_path):
    """Process 1 is given an export that does not exist: both stop at once (exit 2), and
    process 0 says which process and why, in one line, before anything compiles."""
    port = launch_local.free_port()
    t0 = time.monotonic()
    p0 = spawn(0, 2, port, ["--out", str(tmp_path / "a")])
    p1 = spawn(1, 2, port, ["--out", str(tmp_path / "a"),
                            "--set", f"train.init={tmp_path / 'missing.npz'}"])
    out0, err0 = p0.communicate(timeout=120)
    _, err1 = p1.communicate(timeout=120)
    assert p0.returncode == 2 and p1.returncode == 2
    assert time.monotonic() - t0 < 60
    (line,) = [x for x in err0.splitlines() if x.startswith("train_es:")]
    assert "process 1:" in line and "missing.npz" in line
    assert "missing.npz" in err1 and out0 == ""
    assert not (tmp_path / "a" / "checkpoint.npz").exists()


def test_a_peer_that_never_comes_is_one_line_in_bounded_time(tmp_path):
    t0 = time.monotonic()
    p0 = spawn(0, 2, launch_local.free_port(), ["--out", str(tmp_path / "a")], timeout_s=5)
    _, err = p0.communicate(timeout=120)
    assert p0.returncode == 2 and time.monotonic() - t0 < 60
    (line,) = [x for x in err.splitlines() if x.startswith("train_es:")]
    assert "could not join the run within 5 s" in line


def test_a_peer_killed_after_joining_ends_the_others(tmp_path):
    """Process 1 dies after the two have joined: process 0 stops (a barrier or the
    heartbeat times out) within the timeout and a compile, not never."""
    port = launch_local.free_port()
    p0 = spawn(0, 2, port, ["--out", str(tmp_path / "a")], timeout_s=10)
    p1 = spawn(1, 2, port, ["--out", str(tmp_path / "a")], timeout_s=10)
    t0 = time.monotonic()
    line = p0.stderr.readline()                # process 0's first stage: after the join
    while line and "importing JAX" not in line:
        line = p0.stderr.readline()
    p1.send_signal(signal.SIGKILL)
    p1.wait(timeout=30)
    p0.communicate(timeout=180)
    assert p0.returncode != 0 and time.monotonic() - t0 < 150
