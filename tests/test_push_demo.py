"""The push demo CLI: one JSON object on stdout, bad input exits 2 before any compilation."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

DEMO = Path(__file__).resolve().parent.parent / "experiments" / "push_demo.py"


def _run(*args):
    return subprocess.run([sys.executable, str(DEMO), *args], capture_output=True, text=True,
                          timeout=300)


@pytest.mark.slow
def test_mujoco_engine_reports_json():
    out = _run("--engine", "mujoco", "--seconds", "1", "--impulse-ns", "0.3", "--json")
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout)
    assert report["fell"] is False and report["unstable"] is False
    assert 0.5 < report["max_tilt_deg"] < 10
    assert 0.35 < report["final_height_m"] < 0.38


@pytest.mark.slow
def test_big_push_falls():
    out = _run("--engine", "mujoco", "--seconds", "2", "--impulse-ns", "3", "--json")
    assert json.loads(out.stdout)["fell"] is True


@pytest.mark.parametrize("args, words", [
    (("--seconds", "-1"), "--seconds must be a positive number"),
    (("--impulse-ns", "nan"), "--impulse-ns"),
    (("--set", "sim.dt_s=abc"), "sim.dt_s: expected a number"),
    (("--set", "walk.vx=1"), "unknown config key 'walk.vx'"),
    (("--impulse-ns", "1", "--push-time-s", "5", "--seconds", "2"), "--push-time-s"),
])
def test_bad_input_exits_2_with_one_line(args, words):
    out = _run(*args, "--engine", "mjx")
    assert out.returncode == 2
    assert words in out.stderr and out.stderr.strip().count("\n") == 0, out.stderr


def test_a_corrupt_export_is_refused_before_compiling(tmp_path):
    bad = tmp_path / "params.npz"
    bad.write_bytes(b"PK\x03\x04 not really a zip")
    out = _run("--recovery", str(bad), "--impulse-ns", "1")
    assert out.returncode == 2
    assert "params.npz" in out.stderr and "truncated or corrupt" in out.stderr
    assert out.stderr.strip().count("\n") == 0, out.stderr
