"""The run folder holds one run: a CLI refuses an --out that holds one unless --resume or
--overwrite (one line, exit 2, nothing touched), --resume needs a checkpoint, files are
replaced atomically, stage lines go to stderr. No MJX: the trainers' kills are in
test_train.py."""

import numpy as np
import pytest
from conftest import load_script

from pushrec_jax.config import ConfigError
from pushrec_jax.learn import checkpoint, folder


def _old_run(d):
    """A folder as a finished run leaves it (contents: markers)."""
    d.mkdir(parents=True, exist_ok=True)
    for name in ("config.json", "metrics.jsonl", "params.npz", "summary.json",
                 "stability_region.png", "checkpoint.npz"):
        (d / name).write_text(f"old {name}")
    (d / "snapshots").mkdir()
    (d / "snapshots" / "episode_0005.npz").write_text("old")
    return d


def _files(d):
    return {p.relative_to(d).as_posix(): p.read_text() for p in sorted(d.rglob("*"))
            if p.is_file()}


def _exit_2_one_line(capsys, script, argv):
    with pytest.raises(SystemExit) as exc:
        load_script(script).main(argv)
    assert exc.value.code == 2
    out = capsys.readouterr()
    err = out.err.strip()
    assert out.out == "" and len(err.splitlines()) == 1, err
    return err


@pytest.mark.parametrize("script", ["train_es", "train_ppo"])
def test_a_cli_refuses_an_out_that_holds_a_run_and_touches_nothing(script, tmp_path, capsys):
    d = _old_run(tmp_path / "run")
    before = _files(d)
    err = _exit_2_one_line(capsys, script, ["--out", str(d)])
    assert "already holds a run" in err and "--resume" in err and "--overwrite" in err
    err = _exit_2_one_line(capsys, script, ["--out", str(d), "--resume", "--overwrite"])
    assert "choose one" in err
    assert _files(d) == before


@pytest.mark.parametrize("script, state", [("train_es", "checkpoint.npz"),
                                           ("train_ppo", "brax_params.pkl")])
def test_resume_without_a_checkpoint_is_one_line(script, state, tmp_path, capsys):
    err = _exit_2_one_line(capsys, script, ["--out", str(tmp_path / "none"), "--resume"])
    assert f"no {state} to go on from" in err and "no --resume starts afresh" in err
    assert not (tmp_path / "none").exists()
    d = tmp_path / "killed"                   # a run killed before its first checkpoint
    d.mkdir()
    (d / "config.json").write_text("{}")
    (d / "metrics.jsonl").write_text('{"episode": 0}\n')
    err = _exit_2_one_line(capsys, script, ["--out", str(d), "--resume"])
    assert "holds a run but no" in err and "--overwrite starts afresh" in err


def test_check_mode_and_clear_keep_a_folder_to_one_run(tmp_path):
    d = _old_run(tmp_path / "run")
    (d / "notes.txt").write_text("mine")                 # not a run file: kept
    (d / ".summary.json.tmp").write_text("cut")          # a kill's leftovers: removed
    (d / ".stability_region.tmpab12.png").write_text("cut")
    (d / ".notes.tmp").write_text("mine")                # not a run file's: kept
    assert folder.run_files(d) == ["config.json", "checkpoint.npz", "metrics.jsonl",
                                   "snapshots", "params.npz", "stability_region.png",
                                   "summary.json"]
    with pytest.raises(ConfigError, match="already holds a run"):
        folder.check_mode(d, resume=False, overwrite=False)
    folder.check_mode(d, resume=True, overwrite=False)
    folder.check_mode(d, resume=False, overwrite=True)
    folder.check_mode(tmp_path / "missing", resume=False, overwrite=False)
    folder.clear(d, folder.FINAL)                         # a resume: the finish's files go
    assert set(_files(d)) == {"config.json", "checkpoint.npz", "metrics.jsonl", "notes.txt",
                              ".notes.tmp", "snapshots/episode_0005.npz"}
    folder.clear(d)                                        # a fresh start: all of the run
    assert _files(d) == {"notes.txt": "mine", ".notes.tmp": "mine"}
    folder.check_mode(d, resume=False, overwrite=False)


def test_an_atomic_write_killed_midway_leaves_the_old_file(tmp_path):
    p = tmp_path / "stability_region.png"
    folder.write_text_atomic(p, "old")

    def killed(tmp):
        assert tmp.suffix == ".png" and tmp.parent == tmp_path   # a writer may go by it
        tmp.write_text("half")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        folder.replace_atomic(p, killed)
    assert p.read_text() == "old" and [q.name for q in tmp_path.iterdir()] == [p.name]
    folder.write_text_atomic(p, "new")
    assert p.read_text() == "new" and len(list(tmp_path.iterdir())) == 1


def test_a_checkpoint_of_another_seed_is_refused(tmp_path):
    state = {"mean": np.zeros(3, np.float32)}
    p = checkpoint.save(tmp_path / "checkpoint.npz", state, 5, '{"a": 1}', seed=3)
    assert checkpoint.check_config(p, '{"a": 1}', 3) == 5
    assert checkpoint.check_config(p, '{"a": 1}') == 5
    with pytest.raises(checkpoint.CheckpointError, match="--seed 3"):
        checkpoint.check_config(p, '{"a": 1}', 4)
    old = checkpoint.save(tmp_path / "old.npz", state, 5, '{"a": 1}')   # before seeds
    assert checkpoint.check_config(old, '{"a": 1}', 4) == 5
    with pytest.raises(checkpoint.CheckpointError, match="no checkpoint to resume from"):
        checkpoint.check_config(tmp_path / "none.npz", '{"a": 1}', 3)


def test_stage_lines_go_to_stderr_with_their_times(capsys):
    say = folder.Stages("train_es", t0=0.0)
    say("loading the model")
    say("building the env (compiled, or loaded from the cache)")
    folder.Stages("train_es", enabled=False)("nothing")
    out = capsys.readouterr()
    assert out.out == ""
    lines = out.err.splitlines()
    assert len(lines) == 2 and lines[0].startswith("train_es [")
    assert lines[0].endswith(" s] loading the model")
    assert "building the env" in lines[1] and "(loading the model: " in lines[1]
    say.note = lambda: "programs: 2 compiled"
    say("episodes 1-4 of 4 (the first compiles)")
    say("final region: 3 tables")
    lines = capsys.readouterr().err.splitlines()
    assert lines[0].endswith("(building the env: 0.0 s; programs: 2 compiled)"), lines
    assert lines[1].endswith("(episodes 1-4 of 4: 0.0 s; programs: 2 compiled)"), lines


def test_ppo_resume_is_restore_of_out_itself(tmp_path, capsys):
    """train_ppo's --resume continues --out; with a --restore of another folder it is one
    line; a --restore of another run into an --out that holds one needs --overwrite."""
    d = _old_run(tmp_path / "run")
    err = _exit_2_one_line(capsys, "train_ppo", ["--out", str(d), "--resume", "--restore",
                                                 str(tmp_path / "other")])
    assert "give one" in err
    err = _exit_2_one_line(capsys, "train_ppo", ["--out", str(d), "--restore",
                                                 str(tmp_path / "other")])
    assert "already holds a run" in err
    err = _exit_2_one_line(capsys, "train_ppo", ["--out", str(d), "--restore", str(d),
                                                 "--overwrite"])
    assert "choose one" in err
