"""experiments/gpu_tables.sh, the recipe of the `gpu` runs behind assets/tables/: the runs it
starts, in the order named and with their flags, that it finishes a run its time cut short
inside the call, goes on only from a run folder the call carries (never from the
repository), and refuses an unknown run before it installs anything. Run here with
stand-ins for python3 and nvidia-smi that record their arguments."""

import os
import subprocess
import tarfile
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parent.parent / "experiments" / "gpu_tables.sh"

# train_es.py: records its arguments, writes a checkpoint, then a summary unless the run
# folder holds `cut` (a run stopped by its timeout: the checkpoint reached episode 75).
# `python3 -c CODE DIR` is finish_due: the episode a finish is due at, from DIR/need.
FAKE_PYTHON = """#!/bin/bash
case "$1" in
  -m) echo pip >> "$CALLS.pip"; exit 0;;
  -c) [ -n "${3:-}" ] && cat "$3/need" 2>/dev/null; exit 0;;
esac
out=$(echo "$@" | sed -n 's/.*--out \\([^ ]*\\).*/\\1/p')
mkdir -p "$out"; printf '%s\\n' "$@" | paste -sd'\\t' >> "$out/args"; echo "$out" >> "$CALLS"
touch "$out/checkpoint.npz"
if [ -f "$out/cut" ]; then rm "$out/cut"; echo 75 > "$out/need"
else echo '{}' > "$out/summary.json"; rm -f "$out/need"; fi
"""


def _run(tmp_path, t, *runs, rc=0):
    bin_ = tmp_path / "bin"
    bin_.mkdir(exist_ok=True)
    for name, text in (("python3", FAKE_PYTHON), ("nvidia-smi", "#!/bin/bash\necho 0 %\n")):
        (bin_ / name).write_text(text)
        (bin_ / name).chmod(0o755)
    out = tmp_path / f"out_{t}"
    out.mkdir()
    env = dict(os.environ, PATH=f"{bin_}:{os.environ['PATH']}", OUT=str(out), T=str(t),
               CALLS=str(tmp_path / "calls"))
    res = subprocess.run(["bash", str(SCRIPT), *runs], cwd=tmp_path, env=env,
                         capture_output=True, text=True, timeout=60, check=False)
    assert res.returncode == rc, res.stderr
    return out, res.stdout, res.stderr


def _calls(tmp_path, run):
    """Each train_es.py call of a run folder, as its argument list."""
    return [line.split("\t") for line in
            (tmp_path / "runs" / f"gpu_{run}" / "args").read_text().splitlines()]


def _arg(call, flag):
    return call[call.index(flag) + 1]


def test_the_named_runs_go_in_order_with_their_flags(tmp_path):
    out, _, _ = _run(tmp_path, 570, "standing", "walking_tune", "stop_tune")
    assert sorted(p.name for p in out.iterdir()) == [
        "progress.log", "runs.tgz", "standing.log", "stop_tune.log", "walking_tune.log"]
    assert (tmp_path / "calls").read_text().split() == [
        "runs/gpu_standing", "runs/gpu_walking_tune", "runs/gpu_stop_tune"]
    [stand], [tune], [stop] = (_calls(tmp_path, r) for r in
                               ("standing", "walking_tune", "stop_tune"))
    for call, episodes in ((stand, "80"), (tune, "200"), (stop, "75")):
        assert call[:3] == ["experiments/train_es.py", "--preset", "gpu"]
        assert _arg(call, "--episodes") == episodes and "--resume" not in call
    # Validated at its checkpoints: the preset's every 10 standing, every 5 the others.
    assert "--set" not in stand
    assert "train.checkpoint_every=5" in tune and "train.checkpoint_every=5" in stop
    assert "env.walk=forward" not in stand + stop and "env.walk=forward" in tune
    for flag in ("train.init=assets/tables/walking_and_standing.npz", "es.sigma=0.1",
                 "es.learning_rate=0.02"):
        assert flag in tune
    for flag in ("train.init=assets/tables/robot_previous.npz", 'es.learn_ws=["STOP"]',
                 "es.sigma=0.1", "es.learning_rate=0.02"):
        assert flag in stop
    with tarfile.open(out / "runs.tgz") as tar:
        names = tar.getnames()
    assert "runs/gpu_stop_tune/summary.json" in names
    assert not (tmp_path / "experiments").exists()     # nothing kept in the repository


def test_the_long_runs_take_the_walking_tunes_flags_to_their_episodes(tmp_path):
    _run(tmp_path, 570, "walking", "walking_long")
    [walk], [long] = _calls(tmp_path, "walking"), _calls(tmp_path, "walking_long")
    assert _arg(walk, "--episodes") == "300" and "env.walk=forward" in walk
    assert not any(a.startswith("train.init") for a in walk)
    assert _arg(long, "--episodes") == "600"
    assert "train.init=assets/tables/walking_and_standing.npz" in long


def test_a_run_cut_short_is_finished_inside_the_call_where_it_stopped(tmp_path):
    run = tmp_path / "runs" / "gpu_walking"
    run.mkdir(parents=True)
    (run / "cut").write_bytes(b"")
    _, stdout, _ = _run(tmp_path, 570, "walking")
    first, finish = _calls(tmp_path, "walking")
    assert "--resume" not in first and _arg(first, "--episodes") == "300"
    assert "--resume" in finish and _arg(finish, "--episodes") == "75"
    assert "env.walk=forward" in finish          # the same run's flags
    assert "walking: finished at episode 75 of 300" in stdout


def test_a_carried_run_folder_goes_on_and_a_finished_one_is_not_started(tmp_path):
    run = tmp_path / "runs" / "gpu_walking_long"
    run.mkdir(parents=True)
    (run / "checkpoint.npz").write_bytes(b"")
    (run / "summary.json").write_text('{\n  "episodes": 320,\n  "trials_per_episode": 4096\n}')
    _run(tmp_path, 570, "walking_long")
    [call] = _calls(tmp_path, "walking_long")
    assert "--resume" in call and _arg(call, "--episodes") == "600"
    (run / "summary.json").write_text('{"episodes": 600}')
    _, stdout, _ = _run(tmp_path, 571, "walking_long")
    assert "walking_long: finished at episode 600 before this call, not started" in stdout
    assert len(_calls(tmp_path, "walking_long")) == 1


def test_a_call_too_short_for_a_run_starts_none(tmp_path):
    out, stdout, _ = _run(tmp_path, 150, "standing")
    assert "standing: " in stdout and "not started" in stdout
    assert not (tmp_path / "calls").exists()
    assert (out / "runs.tgz").is_file()


@pytest.mark.parametrize("runs, says", [((), "name the runs"),
                                        (("standing", "gpu_forward"), "no run gpu_forward")])
def test_no_run_or_an_unknown_one_exits_2_before_installing(tmp_path, runs, says):
    _, _, stderr = _run(tmp_path, 570, *runs, rc=2)
    assert says in stderr and len(stderr.strip().splitlines()) == 1
    assert not (tmp_path / "calls.pip").exists() and not (tmp_path / "calls").exists()
