"""experiments/gpu_tables.sh, the one device call that re-creates the `gpu` tables: which
runs it starts, with which flags, and that it resumes a run folder that has a checkpoint.
Run here with stand-ins for python3 and nvidia-smi that record their arguments."""

import os
import subprocess
from pathlib import Path

SCRIPT = Path(__file__).resolve().parent.parent / "experiments" / "gpu_tables.sh"

FAKE_PYTHON = """#!/bin/bash
case "$1" in -m|-c) exit 0;; esac
out=$(echo "$@" | sed -n 's/.*--out \\([^ ]*\\).*/\\1/p')
mkdir -p "$out"; echo "$@" > "$out/args"
"""


def _run(tmp_path, t):
    bin_ = tmp_path / "bin"
    bin_.mkdir(exist_ok=True)
    for name, text in (("python3", FAKE_PYTHON), ("nvidia-smi", "#!/bin/bash\necho 0 %\n")):
        (bin_ / name).write_text(text)
        (bin_ / name).chmod(0o755)
    out = tmp_path / f"out_{t}"
    out.mkdir()
    env = dict(os.environ, PATH=f"{bin_}:{os.environ['PATH']}", OUT=str(out), T=str(t))
    res = subprocess.run(["bash", str(SCRIPT)], cwd=tmp_path, env=env, capture_output=True,
                         text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    return out


def _args(tmp_path, run):
    return (tmp_path / "runs" / run / "args").read_text().split()


def test_a_full_call_starts_the_standing_ab_and_the_walking_run(tmp_path):
    out = _run(tmp_path, 570)
    assert sorted(p.name for p in out.iterdir()) == ["base.log", "fwd.log", "progress.log",
                                                     "runs.tgz", "vis.log"]
    base, vis, fwd = (_args(tmp_path, r) for r in ("gpu_stand_base", "gpu_stand_vis",
                                                   "gpu_forward"))
    assert base[:3] == ["experiments/train_es.py", "--preset", "gpu"] and "--set" not in base
    assert "es.visited_only=true" in vis and "--resume" not in vis
    assert "env.walk=forward" in fwd and fwd[fwd.index("--episodes") + 1] == "300"


def test_a_short_call_keeps_the_card_for_standing_and_a_checkpoint_is_resumed(tmp_path):
    (tmp_path / "runs" / "gpu_stand_vis").mkdir(parents=True)
    (tmp_path / "runs" / "gpu_stand_vis" / "checkpoint.npz").write_bytes(b"")
    out = _run(tmp_path, 400)
    assert not (out / "fwd.log").exists() and not (tmp_path / "runs" / "gpu_forward").exists()
    assert "--resume" in _args(tmp_path, "gpu_stand_vis")
    assert "--resume" not in _args(tmp_path, "gpu_stand_base")


def test_a_call_under_330_s_runs_the_visited_only_arm_alone(tmp_path):
    out = _run(tmp_path, 300)
    assert sorted(p.name for p in (tmp_path / "runs").iterdir()) == ["gpu_stand_vis"]
    assert not (out / "base.log").exists()
