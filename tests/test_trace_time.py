"""experiments/perf/trace_time.py refuses bad input with one line and exit code 2 (no JAX)."""

import pytest
from conftest import load_script


@pytest.mark.parametrize("args, words", [
    (["--tables", "0"], "--tables must be >= 1"),
    (["--pushes", "-1"], "--pushes must be >= 1"),
    (["--trial-s", "0.1"], "--trial-s must be > 0.2"),
])
def test_bad_input_exits_2_with_one_line(args, words, capsys):
    mod = load_script("perf/trace_time")
    with pytest.raises(SystemExit) as e:
        mod.parse(args)
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("trace_time:") and words in err[0], err


def test_good_input_parses():
    args = load_script("perf/trace_time").parse(["--plain-carry", "--compile"])
    assert args.plain_carry and args.compile and args.tables == 2 and args.pushes == 8
