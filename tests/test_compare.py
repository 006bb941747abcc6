"""experiments/compare.py refuses bad input with one line and exit code 2, before JAX."""

import subprocess
import sys
from pathlib import Path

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
