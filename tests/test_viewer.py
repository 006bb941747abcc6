"""experiments/viewer.py: bad input is one line and exit 2 before anything is built; no
display means --record; a scripted recording is the same file on every run."""

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parent.parent / "experiments" / "viewer.py"


def _run(*args, env=None, timeout=300, cwd=None):
    e = {**os.environ, **(env or {})}
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True,
                          text=True, timeout=timeout, env=e, cwd=cwd)


@pytest.mark.parametrize("args, words", [
    (["--record", "x.avi"], "write a .gif or an .mp4"),
    (["--record", "no_such_folder/x.gif"], "no folder no_such_folder"),
    (["--record", "x.gif", "--script", "0.5:pus 1@0"], "unknown action 'pus'"),
    (["--record", "x.gif", "--script", "0.5:push 1.4"], "push takes J@DEG"),
    (["--record", "x.gif", "--fps", "0"], "--fps must be in 1..60"),
    (["--record", "x.gif", "--width", "4"], "--width must be in 16..1920"),
    (["--record", "x.gif", "--seconds", "-1"], "--seconds must be positive"),
    (["--compare", "none"], "--compare is for --record"),
    (["--params", "missing.npz"], "missing.npz"),
    (["--record", "x.gif", "--compare", "missing.npz"], "missing.npz"),
    (["--dt", "0"], "--dt must be positive"),
    (["--reset-after", "0"], "--reset-after must be positive"),
    (["--robot", "no_such_robot"], "no_such_robot"),
])
def test_bad_input_is_one_line_and_exit_2(args, words, tmp_path):
    out = _run(*args, cwd=tmp_path)
    assert out.returncode == 2, out.stderr
    lines = out.stderr.strip().splitlines()
    assert words in lines[-1] and lines[-1].startswith("viewer: "), out.stderr
    assert not list(tmp_path.iterdir())


def test_no_display_asks_for_record_or_xvfb():
    env = {k: v for k, v in os.environ.items() if k != "DISPLAY"}
    out = subprocess.run([sys.executable, str(SCRIPT), "--recovery", "none"],
                         capture_output=True, text=True, timeout=120, env=env)
    assert out.returncode == 2 and "no display" in out.stderr and "--record" in out.stderr


def test_keys_are_listed():
    out = _run("--keys")
    assert out.returncode == 0 and "Insert" in out.stdout and "Up" in out.stdout


@pytest.mark.slow
@pytest.mark.xdist_group("live")
def test_a_scripted_recording_is_the_same_every_run(tmp_path):
    """Two robots side by side (the hand-tuned table against the bare walk), a push; twice
    to a GIF: the same bytes. An earlier file at the path is replaced whole, and an MP4
    comes out too."""
    args = ["--recovery", "default", "--compare", "none", "--dt", "0.002", "--width", "64",
            "--height", "48", "--fps", "10", "--seconds", "1.6",
            "--script", "1.2:push 2.5@90", "--json"]
    env = {"MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    digests = []
    for k in range(2):
        path = tmp_path / "clip.gif"
        if k:
            path.write_bytes(b"an earlier file")
        out = _run(*args, "--record", str(path), env=env)
        assert out.returncode == 0, out.stderr[-2000:]
        stats = json.loads(out.stdout.strip().splitlines()[-1])
        assert stats["frames"] == 16 and stats["size"] == [128, 48]
        digests.append(hashlib.sha256(path.read_bytes()).hexdigest())
    assert digests[0] == digests[1]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["clip.gif"]
    out = _run(*args, "--record", str(tmp_path / "clip.mp4"), env=env)
    assert out.returncode == 0, out.stderr[-2000:]
    assert (tmp_path / "clip.mp4").read_bytes()[4:8] == b"ftyp"
