"""experiments/bench.py refuses bad input with one line and exit code 2, before compiling.

(The benchmark itself is run by hand: `python experiments/bench.py --sizes 256` on a CPU;
its figures are in docs/PERFORMANCE.md. Speed is measured there, not in tests.)
"""

import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parent.parent / "experiments" / "bench.py"


@pytest.mark.parametrize("args, words", [
    (["--sizes", "100"], "multiple of 16"),
    (["--sizes", "4k"], "comma-separated integers"),
    (["--skip", "physics"], "unknown --skip"),
    (["--repeats", "0"], "--repeats"),
    (["--preset-episodes", "-1"], "--preset-episodes"),
])
def test_bad_input_exits_2_with_one_line(args, words):
    r = subprocess.run([sys.executable, str(BENCH), *args], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0], r.stderr
