"""experiments/stability_region.py: bad input gets one line and exit code 2 before any
compile (the script imports JAX only after its arguments pass)."""

import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parent.parent / "experiments" / "stability_region.py"


@pytest.mark.parametrize("args, words", [
    (["--against", "hand"], "--against takes none and/or default once each, got 'hand'"),
    (["--against", "none,none"], "got 'none,none'"),
    (["--set", "env.trial_s=0.4"], "push.time_s=0.5 s must fall inside the trial"),
    (["--figure", "/nowhere/f.png"], "--figure /nowhere/f.png: no such folder"),
    (["--params", "/nowhere/t.npz"], "/nowhere/t.npz"),
])
def test_bad_input_exits_2_with_one_line(args, words):
    r = subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2, r.stderr
    err = r.stderr.strip()
    assert err.startswith("stability_region: ") and words in err and "\n" not in err, err


def test_help_states_the_grid_bounds_it_enforces():
    r = subprocess.run([sys.executable, str(SCRIPT), "--help"], capture_output=True, text=True,
                       timeout=120)
    text = " ".join(r.stdout.split())
    assert r.returncode == 0
    for words in ("push directions around the circle, at least 16", "largest push, N s, > 0",
                  "at least 1 (default 15)", "walk phases when walking, at least 1"):
        assert words in text, words


@pytest.mark.parametrize("args, words", [
    (["--directions", "4"], "train.region_directions must be >= 16, got 4"),
    (["--magnitudes", "0"], "train.region_magnitudes must be a positive integer, got 0"),
    (["--phases", "0"], "train.region_phases must be a positive integer, got 0"),
    (["--max-ns", "0"], "region_max_ns"),
])
def test_the_grid_bounds_the_help_states_are_enforced(args, words):
    r = subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2 and words in r.stderr and r.stderr.count("\n") == 1, r.stderr
