"""experiments/gpu_tables.sh, the one device call that takes the `gpu` tables on: which
runs it starts, in which order and with which flags, that it goes on from the repo's kept
run states, finishes a run its time cut short, and keeps the states for the next call.
Run here with stand-ins for python3 and nvidia-smi that record their arguments."""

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
  -m) exit 0;;
  -c) [ -n "${3:-}" ] && cat "$3/need" 2>/dev/null; exit 0;;
esac
out=$(echo "$@" | sed -n 's/.*--out \\([^ ]*\\).*/\\1/p')
mkdir -p "$out"; echo "$@" >> "$out/args"; echo "$out" >> "$CALLS"
touch "$out/checkpoint.npz"
if [ -f "$out/cut" ]; then rm "$out/cut"; echo 75 > "$out/need"
else echo '{}' > "$out/summary.json"; rm -f "$out/need"; fi
"""


def _run(tmp_path, t, **extra):
    bin_ = tmp_path / "bin"
    bin_.mkdir(exist_ok=True)
    for name, text in (("python3", FAKE_PYTHON), ("nvidia-smi", "#!/bin/bash\necho 0 %\n")):
        (bin_ / name).write_text(text)
        (bin_ / name).chmod(0o755)
    out = tmp_path / f"out_{t}"
    out.mkdir()
    env = dict(os.environ, PATH=f"{bin_}:{os.environ['PATH']}", OUT=str(out), T=str(t),
               CALLS=str(tmp_path / "calls"), **extra)
    res = subprocess.run(["bash", str(SCRIPT)], cwd=tmp_path, env=env, capture_output=True,
                         text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    return out, res.stdout


def _calls(tmp_path, run):
    """Each train_es.py call of a run folder, as its argument list."""
    return [line.split() for line in
            (tmp_path / "runs" / run / "args").read_text().splitlines()]


def test_a_full_call_takes_the_walking_run_on_then_the_standing_one(tmp_path):
    out, _ = _run(tmp_path, 570)
    assert sorted(p.name for p in out.iterdir()) == [
        "gpu_forward.log", "gpu_forward_s1.log", "gpu_stand_base.log", "progress.log",
        "runs.tgz"]
    assert (tmp_path / "calls").read_text().split() == [
        "runs/gpu_forward", "runs/gpu_stand_base", "runs/gpu_forward_s1"]
    [fwd], [base] = _calls(tmp_path, "gpu_forward"), _calls(tmp_path, "gpu_stand_base")
    [seed1] = _calls(tmp_path, "gpu_forward_s1")
    assert "env.walk=forward" in seed1 and seed1[seed1.index("--seed") + 1] == "1"
    assert "--seed" not in fwd + base
    assert fwd[:3] == ["experiments/train_es.py", "--preset", "gpu"]
    assert "env.walk=forward" in fwd and fwd[fwd.index("--episodes") + 1] == "300"
    assert "--set" not in base and base[base.index("--episodes") + 1] == "100"
    assert "--resume" not in fwd + base
    # The states for the next call, in the repo's layout and in the tarball.
    for run in ("gpu_forward", "gpu_stand_base"):
        kept = tmp_path / "experiments" / "gpu_runs" / run
        assert (kept / "checkpoint.npz").is_file() and (kept / "summary.json").is_file()
    with tarfile.open(out / "runs.tgz") as tar:
        names = tar.getnames()
    assert "experiments/gpu_runs/gpu_forward/checkpoint.npz" in names
    assert "runs/gpu_stand_base/summary.json" in names


def test_a_kept_state_is_resumed_and_a_run_cut_short_is_finished_where_it_stopped(tmp_path):
    kept = tmp_path / "experiments" / "gpu_runs" / "gpu_forward"
    kept.mkdir(parents=True)
    for name in ("checkpoint.npz", "config.json", "cut"):
        (kept / name).write_bytes(b"")
    _, stdout = _run(tmp_path, 570)
    first, finish = _calls(tmp_path, "gpu_forward")
    assert "--resume" in first and first[first.index("--episodes") + 1] == "300"
    assert "--resume" in finish and finish[finish.index("--episodes") + 1] == "75"
    assert "env.walk=forward" in finish          # the same run's flags
    assert "gpu_forward: finished at episode 75" in stdout
    assert (kept / "summary.json").is_file()     # the finished state is kept
    [base] = _calls(tmp_path, "gpu_stand_base")  # no kept state: a fresh run
    assert "--resume" not in base


def test_a_call_too_short_for_a_run_starts_none(tmp_path):
    out, stdout = _run(tmp_path, 150)
    assert "gpu_forward: " in stdout and "not started" in stdout
    assert not (tmp_path / "calls").exists()
    assert (out / "runs.tgz").is_file()


def test_a_run_finished_at_its_episodes_is_not_started_again(tmp_path):
    kept = tmp_path / "experiments" / "gpu_runs" / "gpu_forward"
    kept.mkdir(parents=True)
    (kept / "checkpoint.npz").write_bytes(b"")
    (kept / "summary.json").write_text('{\n  "episodes": 300,\n  "trials_per_episode": 4096\n}')
    _, stdout = _run(tmp_path, 570)
    assert "gpu_forward: finished at episode 300 before this call, not started" in stdout
    assert (tmp_path / "calls").read_text().split() == ["runs/gpu_stand_base",
                                                        "runs/gpu_forward_s1"]
    # Finished short of its episodes (the folder the first call copied), it is taken on.
    (tmp_path / "runs" / "gpu_forward" / "summary.json").write_text(
        '{\n  "episodes": 250,\n  "trials_per_episode": 4096\n}')
    _run(tmp_path, 571)
    assert "runs/gpu_forward" in (tmp_path / "calls").read_text().split()


def test_a_finished_walking_run_goes_on_to_forward_episodes(tmp_path):
    kept = tmp_path / "experiments" / "gpu_runs" / "gpu_forward"
    kept.mkdir(parents=True)
    for name in ("checkpoint.npz", "config.json"):
        (kept / name).write_bytes(b"")
    (kept / "summary.json").write_text('{\n  "episodes": 300,\n  "trials_per_episode": 4096\n}')
    _run(tmp_path, 570, FORWARD_EPISODES="500")
    [fwd] = _calls(tmp_path, "gpu_forward")
    assert "--resume" in fwd and fwd[fwd.index("--episodes") + 1] == "500"
    # Finished past the target (cut at 360 on the way to 500): not started at 300.
    (tmp_path / "runs" / "gpu_forward" / "summary.json").write_text('{"episodes": 360}')
    _, stdout = _run(tmp_path, 571)
    assert "gpu_forward: finished at episode 360 before this call, not started" in stdout
    assert len(_calls(tmp_path, "gpu_forward")) == 1


def test_the_fine_tune_runs_only_when_asked_and_starts_from_the_merged_table(tmp_path):
    _, stdout = _run(tmp_path, 570)
    assert "gpu_forward_tune: not asked for (0 episodes)" in stdout
    assert not (tmp_path / "runs" / "gpu_forward_tune").exists()
    _, stdout = _run(tmp_path, 571, TUNE_EPISODES="100", STAND_EPISODES="0",
                     SEED1_EPISODES="0")
    [tune] = _calls(tmp_path, "gpu_forward_tune")
    assert tune[tune.index("--episodes") + 1] == "100" and "--resume" not in tune
    for flag in ("env.walk=forward", "train.init=assets/tables/merged.npz", "es.sigma=0.1",
                 "es.learning_rate=0.02"):
        assert flag in tune
    assert "gpu_stand_base: not asked for" in stdout and "gpu_forward_s1: not asked for" in stdout
    assert (tmp_path / "experiments" / "gpu_runs" / "gpu_forward_tune" / "summary.json").is_file()


@pytest.mark.parametrize("run, episodes, start", [
    ("gpu_stand_tune", "STAND_TUNE_EPISODES", "merged_tune.npz"),
    ("gpu_stand_long", "STAND_LONG_EPISODES", "merged_tune_long.npz")])
def test_a_standing_tune_runs_only_when_asked_and_learns_only_the_stop_cells(
        tmp_path, run, episodes, start):
    _, stdout = _run(tmp_path, 570)
    assert f"{run}: not asked for (0 episodes)" in stdout
    assert not (tmp_path / "runs" / run).exists()
    _, stdout = _run(tmp_path, 571, STAND_EPISODES="0", SEED1_EPISODES="0",
                     **{episodes: "150"})
    [tune] = _calls(tmp_path, run)
    assert tune[tune.index("--episodes") + 1] == "150" and "--resume" not in tune
    for flag in (f"train.init=assets/tables/{start}", 'es.learn_ws=["STOP"]',
                 "es.sigma=0.1", "es.learning_rate=0.02"):
        assert flag in tune
    assert "env.walk=forward" not in tune               # standing pushes
    assert (tmp_path / "calls").read_text().split()[-1] == f"runs/{run}"   # after walking
    assert (tmp_path / "experiments" / "gpu_runs" / run / "summary.json").is_file()
