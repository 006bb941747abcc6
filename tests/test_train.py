"""Training on MJX: train_step compiles once, resume is exact, export round trip, the CLI's
bad input, the final evaluation and summary. One tiny config, one compile for the module."""

import json
import zipfile
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import load_script
from jax.flatten_util import ravel_pytree

from pushrec_jax import config as config_lib
from pushrec_jax.config import ConfigError
from pushrec_jax.control import policy
from pushrec_jax.deploy import export
from pushrec_jax.learn import checkpoint, es, train
from pushrec_jax.task import trial

# One worker takes the whole module (pytest-xdist --dist loadgroup), so its module-scoped
# run is computed once, not once per worker.
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group('test_train')]

# Standing, every controller learned (the `quick` preset itself walks and learns the ankle).
TINY = ["env.walk=stop", 'es.learn=["ankle","hip","step"]',
        "es.candidates=2", "es.trials=4", "env.trial_s=0.5", "push.time_s=0.1",
        "train.episodes=4", "train.checkpoint_every=2", "train.region_magnitudes=1",
        "train.region_max_ns=0.6", "es.impulse_min_ns=0.5", "es.impulse_max_ns=3.0"]


# A `gpu`-table export (the large table): its cells do not fit the quick preset's.
LARGE = Path(__file__).resolve().parent.parent / "assets" / "tables" / "walking_and_standing.npz"


@pytest.fixture(scope="module")
def tiny_cfg():
    return train.preset_config("quick", TINY)


@pytest.fixture(scope="module")
def trainer(tiny_cfg, robot):
    return train.Trainer(tiny_cfg, robot)


@pytest.fixture(scope="module")
def full_run(trainer, tiny_cfg, tmp_path_factory):
    out = tmp_path_factory.mktemp("full")
    return out, train.train(tiny_cfg, out, seed=3, progress=False, trainer=trainer)


def test_train_step_compiles_once_and_moves_the_table(full_run, trainer):
    out, run = full_run
    assert trainer.compilations() == 3   # 4 episodes; ask, trials, tell once each
    assert len(run.rows) == 4
    x = np.asarray(run.state.mean)
    assert np.all(np.isfinite(x)) and not np.allclose(x, np.asarray(trainer.x0))
    lines = (out / "metrics.jsonl").read_text().splitlines()
    assert [json.loads(s)["episode"] for s in lines] == [0, 1, 2, 3]
    assert (out / "metrics.csv").read_text().count("\n") == 5   # header + 4 rows
    table = trainer.table(run.state)
    assert float(np.min(table.deadband)) >= 0 and float(np.min(table.saturation)) >= 0


def test_resume_matches_an_uninterrupted_run(full_run, trainer, tiny_cfg, tmp_path):
    _, run = full_run
    part = train.train(tiny_cfg, tmp_path, seed=3, stop_after=2, progress=False,
                       trainer=trainer)
    assert len(part.rows) == 2
    _, ep = checkpoint.load(tmp_path / "checkpoint.npz", trainer.checkpoint_template(),
                            config_lib.to_json(tiny_cfg))
    assert ep == 2
    rest = train.train(tiny_cfg, tmp_path, seed=3, resume=True, progress=False,
                       trainer=trainer)
    np.testing.assert_array_equal(np.asarray(rest.state.mean), np.asarray(run.state.mean))
    for a, b in zip(rest.best, run.best):    # the best validated table survives the resume
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert [r["episode"] for r in rest.rows] == [0, 1, 2, 3]
    assert trainer.compilations() == 3
    other = train.preset_config("quick", TINY + ["es.sigma=0.5"])
    with pytest.raises(checkpoint.CheckpointError, match="another config"):
        train.train(other, tmp_path, seed=3, resume=True, progress=False)


def test_a_finished_run_resumed_with_more_episodes_goes_on(full_run, trainer, tiny_cfg,
                                                          tmp_path):
    _, run = full_run
    short = train.preset_config("quick", TINY + ["train.episodes=2"])
    train.train(short, tmp_path, seed=3, progress=False, trainer=trainer)
    with pytest.raises(ConfigError, match="fewer than the 2 episodes"):
        train.train(train.preset_config("quick", TINY + ["train.episodes=1"]), tmp_path,
                    seed=3, resume=True, progress=False, trainer=trainer)
    more = train.train(tiny_cfg, tmp_path, seed=3, resume=True, progress=False,
                       trainer=trainer)
    np.testing.assert_array_equal(np.asarray(more.state.mean), np.asarray(run.state.mean))
    assert [r["episode"] for r in more.rows] == [0, 1, 2, 3]
    walls = [r["wall_s"] for r in more.rows]
    assert walls == sorted(walls)            # the clock counts on over the two calls
    assert more.cfg.train.episodes == 4
    assert json.loads((tmp_path / "config.json").read_text())["train"]["episodes"] == 4
    assert trainer.compilations() == 3


def test_a_time_budget_ends_the_run_and_a_resume_goes_on(full_run, trainer, tmp_path):
    """train.time_budget_s: the episode that ends past the budget is the last, validated and
    checkpointed; the table is the uninterrupted run's at that episode, and a resume with a
    larger budget (the same run) goes on to the same table."""
    _, run = full_run
    spent = train.preset_config("quick", TINY + ["train.time_budget_s=1e-6"])
    part = train.train(spent, tmp_path, seed=3, progress=False, trainer=trainer)
    assert [r["episode"] for r in part.rows] == [0]
    assert part.rows[0]["validation_fitness"] is not None
    assert (tmp_path / "snapshots").is_dir() and checkpoint.check_config(
        tmp_path / "checkpoint.npz", config_lib.to_json(spent), 3) == 1
    # Resumed under the same, spent budget: no episode more; once finished, it is finished.
    again = train.train(spent, tmp_path, seed=3, resume=True, progress=False, trainer=trainer)
    assert [r["episode"] for r in again.rows] == [0]
    assert train.finished_summary(spent, tmp_path, 3) is None
    train.finish(again, tmp_path, seed=3, figure=False)
    assert train.finished_summary(spent, tmp_path, 3)["episodes"] == 1
    more = train.preset_config("quick", TINY + ["train.time_budget_s=1e6"])
    rest = train.train(more, tmp_path, seed=3, resume=True, progress=False, trainer=trainer)
    np.testing.assert_array_equal(np.asarray(rest.state.mean), np.asarray(run.state.mean))
    assert [r["episode"] for r in rest.rows] == [0, 1, 2, 3]
    summary = train.finish(rest, tmp_path, seed=3, figure=False)
    assert summary["time_budget_s"] == 1e6 and summary["episodes"] == 4


def test_export_round_trip_is_exact(full_run, trainer, robot, tmp_path):
    _, run = full_run
    table = trainer.table(run.state)
    path = export.save(tmp_path / "params.npz", trainer.cfg, robot, table)
    ex = export.load(path, robot)
    for name in export.TABLE_FIELDS:
        np.testing.assert_array_equal(ex.table[name], np.asarray(getattr(table, name)))
    assert export.table_spec(ex) == trainer.cfg.table
    assert config_lib.from_dict(config_lib.Config, ex.config) == trainer.cfg
    assert ex.control_hz == trainer.cfg.sim.control_hz


def _rewrite(path, tmp_path, **changes):
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    for k, v in changes.items():
        if v is None:
            arrays.pop(k)
        else:
            arrays[k] = v
    bad = tmp_path / "bad.npz"
    np.savez(bad, **arrays)
    return bad


@pytest.fixture
def good_export(robot, tmp_path):
    cfg = config_lib.Config()
    return export.save(tmp_path / "good.npz", cfg, robot, policy.default_table(cfg.table))


def test_truncated_or_mismatched_exports_are_refused(good_export, robot, tmp_path):
    data = good_export.read_bytes()
    cut = tmp_path / "cut.npz"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(export.ExportError, match="truncated"):
        export.load(cut)
    cases = {
        "table_gain": dict(table_gain=None),
        "table_punch": dict(table_punch=np.zeros((2, 3), np.float32)),
        "schema_version": dict(schema_version=np.asarray(99)),
        "robot_mjcf_sha256": dict(robot_mjcf_sha256=np.asarray("0" * 64)),
        "robot_name": dict(robot_name=np.asarray("nao")),
        "table_deadband": dict(table_deadband=np.full(
            policy.shape(config_lib.Config().table), -1.0, np.float32)),
        "table_gyro_edges": dict(table_gyro_edges=np.asarray([0.5, 0.2])),
        "config_json": dict(config_json=np.asarray("{not json")),
    }
    for field, change in cases.items():
        with pytest.raises(export.ExportError, match=field):
            export.load(_rewrite(good_export, tmp_path, **change), robot)
    nan = np.asarray(np.load(good_export)["table_gain"]).copy()
    nan[..., 0] = np.nan
    with pytest.raises(export.ExportError, match="non-finite"):
        export.load(_rewrite(good_export, tmp_path, table_gain=nan))
    assert zipfile.is_zipfile(good_export)      # the good file was never touched


def test_export_refuses_nan_and_keeps_the_old_file(good_export, robot):
    before = good_export.read_bytes()
    cfg = config_lib.Config()
    bad = policy.default_table(cfg.table)
    bad = bad._replace(gain=bad.gain.at[0].set(np.nan))
    with pytest.raises(export.ExportError, match="non-finite"):
        export.save(good_export, cfg, robot, bad)
    assert good_export.read_bytes() == before


def test_region_area_and_first_fall():
    dirs = np.arange(16) * 22.5
    assert trial.region_area(dirs, np.full(16, 2.0)) == pytest.approx(
        0.5 * 16 * 4.0 * np.sin(np.radians(22.5)))
    mags = np.array([0.5, 1.0, 1.5, 2.0])
    survived = np.array([[True, True, False, True],     # first fall at 1.5: 1.0
                         [False, True, True, True],     # the smallest fell: 0
                         [True, True, True, True]])
    np.testing.assert_array_equal(trial.largest_survived(mags, survived), [1.0, 0.0, 2.0])


def test_finish_writes_params_figure_and_summary(full_run, tmp_path_factory):
    out, run = full_run
    summary = train.finish(run, out, seed=3)
    assert run.trainer.compilations() == 3   # the region ran through the episodes' program
    for key in ("episodes", "fitness_first", "fitness_last", "wall_s", "devices", "backend"):
        assert key in summary
    assert set(summary["area_ns2"]) == {"none", "default", "learned"}
    assert summary["devices"] == jax.device_count() and summary["episodes"] == 4
    assert len(summary["directions_deg"]) == 16
    # 0.6 N s is survived by every table in every direction: the area of that polygon.
    ring = trial.region_area(np.arange(16) * 22.5, np.full(16, 0.6))
    assert summary["area_ns2"]["none"] == pytest.approx(ring, rel=1e-3)
    on_disk = json.loads((out / "summary.json").read_text())
    assert on_disk == json.loads(json.dumps(summary))
    assert (out / "stability_region.png").stat().st_size > 1000
    # The table handed over is the best on the validation set, scored at the start and at
    # each checkpoint (episodes 2 and 4), and the metrics hold those scores.
    val = summary["validation"]
    assert val["pushes"] == 3 * 2                       # (C + 1) P
    scored = {0: val["fitness_start"]}
    scored.update({r["episode"] + 1: r["validation_fitness"] for r in run.rows
                   if r["validation_fitness"] is not None})
    assert sorted(scored) == [0, 2, 4]
    assert val["fitness_best"] == pytest.approx(max(scored.values()), abs=1e-4)
    assert scored[val["best_episode"]] == pytest.approx(val["fitness_best"], abs=1e-4)
    ex = export.load(out / "params.npz")
    best = run.trainer.table(run.state._replace(mean=run.best.mean))
    for name in export.TABLE_FIELDS:
        np.testing.assert_array_equal(ex.table[name], np.asarray(getattr(best, name)))


def test_training_can_start_from_an_exported_table(full_run, trainer, tiny_cfg, robot,
                                                   tmp_path):
    """train.init=PATH.npz starts from that export's table (the robot's, to train on), and
    `finish` scores it as `start`: fitness_first is its fitness on the region grid."""
    _, run = full_run
    last = trainer.table(run.state)                 # moved from the default (test above)
    path = export.save(tmp_path / "robot.npz", tiny_cfg, robot, last)
    cfg = train.preset_config("quick", TINY + [f"train.init={path}"])
    tr = train.Trainer(cfg, robot)
    flat = np.asarray(ravel_pytree(last)[0])
    np.testing.assert_array_equal(np.asarray(tr.x0), flat)
    np.testing.assert_array_equal(np.asarray(tr.init().mean), flat)   # inside its bounds
    assert not np.array_equal(flat, np.asarray(trainer.x0))           # not the default
    out = tmp_path / "finish"
    out.mkdir()
    summary = train.finish(run._replace(cfg=cfg), out, seed=3, figure=False)
    assert set(summary["area_ns2"]) == {"none", "default", "start", "learned"}
    grid = summary["fitness_grid"]
    assert summary["fitness_first"] == grid["start"] != grid["default"]
    # Its export names the start, and still loads (with its config) once that file is gone.
    path.unlink()
    ex = export.load(out / "params.npz", robot)
    assert config_lib.from_dict(config_lib.Config, ex.config).validate().train.init == str(path)
    with pytest.raises(ConfigError, match="no such file"):
        train.check_init(cfg)
    assert run.trainer.compilations() == 3


def test_trainer_evaluate_runs_tables_by_pushes_in_the_episode_program(full_run, trainer):
    _, run = full_run
    spec = trainer.cfg.table
    tables = [policy.zeros(spec), policy.default_table(spec), trainer.table(run.state),
              policy.default_table(spec), policy.zeros(spec)]     # 5 tables, 3 slots
    stack = jax.tree.map(lambda *x: jnp.stack(x), *tables)
    pushes = trainer.validation_pushes(0)                          # (C + 1) P = 6 pushes
    full = trainer.evaluate(stack, pushes)                         # 30 pairs, 5 blocks
    first = trainer.evaluate(stack, jax.tree.map(lambda x: x[:1], pushes))  # blocks of 3
    assert full.fitness.shape == full.fell.shape == (5, 6) and first.fitness.shape == (5, 1)
    assert full.visited.shape[:2] == (5, 6)
    # A trial's result does not depend on its block or its place in it.
    np.testing.assert_allclose(first.fitness, full.fitness[:, :1], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(full.fitness[4], full.fitness[0], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(full.fitness[3], full.fitness[1], rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(full.fell[4], full.fell[0])
    assert np.all(np.isfinite(full.fitness)) and np.any(full.fitness[0] != full.fitness[1])
    # The validation score is the mean table's mean over the validation pushes.
    assert trainer.validate(run.state, pushes) == pytest.approx(
        float(np.mean(full.fitness[2])), abs=1e-5)
    assert trainer.compilations() == 3
    big = policy.zeros(config_lib.TABLE_PRESETS["large"])          # another table's shape
    with pytest.raises(ConfigError, match="numbers"):
        trainer.evaluate(jax.tree.map(lambda x: x[None], big), pushes)
    with pytest.raises(ConfigError, match="nothing to run"):
        trainer.evaluate(stack, jax.tree.map(lambda x: x[:0], pushes))


@pytest.mark.parametrize("argv, message", [
    (["--preset", "fast"], "unknown preset 'fast'"),
    (["--set", "es.sigmaa=0.1"], "unknown config key 'es.sigmaa'"),
    (["--set", "es.candidates=many"], "expected an integer"),
    (["--set", "es.trials=30"], "es.trials=30 is not a whole multiple of es.candidates=16"),
    (["--set", "es.algorithm=openes", "--set", "es.candidates=15", "--set", "es.trials=30"],
     "even for openes"),
    (["--out", "/proc/forbidden/run"], "--out /proc/forbidden/run: cannot write"),
    (["--set", "env.trial_s=0.3"], "push.time_s=0.5 s must fall inside the trial "
                                   "(env.trial_s=0.3 s)"),
    (["--set", "train.init=start"], "train.init must be default, zeros or a table export"),
    (["--set", "train.init=/nowhere/robot.npz"], "train.init=/nowhere/robot.npz: "
                                                 "/nowhere/robot.npz: no such file"),
    (["--set", f"train.init={LARGE}"], "its table has cells (3, 3, 2, 4, 2, 2), this "
                                        "config's (1, 1, 1, 1, 1, 1)"),
])
def test_cli_bad_input_exits_2_with_one_line(argv, message, capsys):
    mod = load_script("train_es")
    with pytest.raises(SystemExit) as exc:
        mod.main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1, err


def test_unknown_preset_is_a_config_error():
    with pytest.raises(ConfigError, match="unknown preset"):
        train.preset_config("nope")


def test_controllers_left_out_of_es_learn_stay_put():
    """es.learn=[ankle, step]: the hip's entries are held at their start in every candidate."""
    cfg = train.preset_config("quick", TINY + ['es.learn=["ankle","step"]'])
    tr = train.Trainer(cfg)
    state = tr.init()
    cand = np.asarray(jax.jit(lambda s, k: es.ask(tr.strategy, s, k, tr.hyper))(
        state, jax.random.PRNGKey(0)))
    hip = np.zeros(policy.shape(cfg.table), bool)
    hip[..., 1, :, :] = True
    held = np.asarray(ravel_pytree(policy.TableParams(*(hip,) * 4))[0])
    x0 = np.asarray(tr.x0)
    np.testing.assert_array_equal(cand[:, held], np.broadcast_to(x0[held], cand[:, held].shape))
    assert np.any(cand[:, ~held] != x0[~held])      # the others are perturbed


def test_hold_off_keeps_the_inputs_the_start_leaves_off():
    """es.hold_off: every (cell, controller, channel, input) the start table leaves off
    (saturation 0) is held in every candidate; the ones it uses are perturbed."""
    cfg = train.preset_config("quick", TINY + ["es.hold_off=true"])
    tr = train.Trainer(cfg)
    off = np.asarray(policy.default_table(cfg.table).saturation) == 0
    held = np.asarray(ravel_pytree(policy.TableParams(*(off,) * 4))[0])
    assert held.sum() == 48          # of 72: ankle θ_IMU, θ_gyro and step θ_gyro stay free
    cand = np.asarray(jax.jit(lambda s, k: es.ask(tr.strategy, s, k, tr.hyper))(
        tr.init(), jax.random.PRNGKey(0)))
    x0 = np.asarray(tr.x0)
    np.testing.assert_array_equal(cand[:, held], np.broadcast_to(x0[held], cand[:, held].shape))
    np.testing.assert_array_equal(np.asarray(tr.lower) == np.asarray(tr.upper), held)
    assert np.any(cand[:, ~held] != x0[~held])
    with pytest.raises(ConfigError, match="hold_off=true with train.init=zeros"):
        train.preset_config("quick", ["es.hold_off=true", "train.init=zeros"])
    with pytest.raises(ConfigError, match="leaves no table entry to learn"):
        train.Trainer(train.preset_config("quick", TINY + ["es.hold_off=true",
                                                           'es.learn=["hip"]']))


def test_es_learn_ws_holds_the_cells_of_the_other_walk_states():
    """es.learn_ws=[STOP] (large table): every entry of the DS1, SS and DS2 cells is held,
    none of the STOP cells; with es.hold_off the STOP cells' unused inputs are held too."""
    cfg = train.preset_config("gpu", ['es.learn_ws=["STOP"]'])
    start = policy.default_table(cfg.table)
    held = train.held_entries(cfg, start)
    assert held.shape == policy.shape(cfg.table) and held.shape[3] == 4   # WS is axis 3
    assert held[:, :, :, 1:].all() and not held[:, :, :, 0].any()
    both = train.held_entries(config_lib.apply_overrides(cfg, ["es.hold_off=true"]), start)
    off = np.asarray(start.saturation) == 0
    np.testing.assert_array_equal(both[:, :, :, 0], off[:, :, :, 0])
    assert both[:, :, :, 1:].all()
    every = train.held_entries(train.preset_config("gpu"), start)
    assert not every.any()
    with pytest.raises(ConfigError, match="es.learn_ws"):
        train.preset_config("gpu", ['es.learn_ws=["STOP","WALK"]'])
    with pytest.raises(ConfigError, match="walk-state axis"):
        train.preset_config("quick", ['es.learn_ws=["STOP"]'])


def test_a_checkpoint_from_before_a_new_config_field_still_resumes():
    """`checkpoint.same_run` reads both configs as this code does: a field or section the
    checkpoint's config lacks (here es.visited_only, es.hold_off, es.learn_ws and the ppo
    section) counts at its default."""
    cfg = train.preset_config("quick", TINY)
    old = json.loads(config_lib.to_json(cfg))
    del old["es"]["visited_only"], old["es"]["hold_off"], old["es"]["learn_ws"], old["ppo"]
    assert checkpoint.same_run(json.dumps(old), config_lib.to_json(cfg))
    changed = train.preset_config("quick", TINY + ["es.visited_only=true"])
    assert not checkpoint.same_run(json.dumps(old), config_lib.to_json(changed))


def test_run_folder_metrics_reopen_with_the_rows_kept(tmp_path):
    """`runs.MetricsLog` rewrites metrics.jsonl / .csv to the rows it is given, then appends;
    `runs.read_metrics` leaves out a line cut by a kill."""
    from pushrec_jax.learn import runs

    fields = ("episode", "fitness", "validation_fitness")
    with runs.MetricsLog(tmp_path, fields) as log:
        for ep in range(3):
            log.write(dict(episode=ep, fitness=-0.5 * ep, validation_fitness=None))
    with open(tmp_path / "metrics.jsonl", "a") as f:
        f.write('{"episode": 3, "fitn')
    rows = runs.read_metrics(tmp_path)
    assert [r["episode"] for r in rows] == [0, 1, 2]
    with runs.MetricsLog(tmp_path, fields, rows[:2]) as log:
        log.write(dict(episode=2, fitness=1.0, validation_fitness=0.25))
    assert runs.read_metrics(tmp_path)[-1] == dict(episode=2, fitness=1.0, validation_fitness=0.25)
    csv_lines = (tmp_path / "metrics.csv").read_text().splitlines()
    assert csv_lines == ["episode,fitness,validation_fitness", "0,-0.0,", "1,-0.5,", "2,1.0,0.25"]
    assert runs.first_last(rows, {"episode_fitness": "fitness"}) == {
        "episode_fitness_first": -0.0, "episode_fitness_last": -1.0}
    assert runs.first_last([], {"x": "fitness"}) == {"x_first": None, "x_last": None}
    assert not list(tmp_path.glob(".*.tmp"))


class Killed(Exception):
    """A kill, simulated in-process at one stage of a run."""


def _kill_at(monkeypatch, target, name):
    def die(*a, **k):
        raise Killed(name)
    monkeypatch.setattr(target, name, die)


def test_a_run_killed_at_each_stage_resumes_to_the_same_result(full_run, trainer, tiny_cfg,
                                                              tmp_path, capsys, monkeypatch):
    """Killed during the episodes, the export and the final region, a run folder is refused
    without --resume (one line) and resumes to what an uninterrupted run gives; never a
    summary beside params it does not describe. Then a finished run's `--resume --json` is
    its summary on stdout, one strict JSON line, with nothing trained or computed."""
    from pushrec_jax.learn import folder, runs

    _, run = full_run
    ref = train.finish(run, tmp_path / "ref", seed=3, figure=False)
    out = tmp_path / "run"

    def stop_at_3(row):
        if row["episode"] == 2:
            raise Killed("episodes")
    with pytest.raises(Killed):                       # killed during the episodes
        train.train(tiny_cfg, out, seed=3, progress=False, trainer=trainer,
                    on_episode=stop_at_3)
    assert checkpoint.check_config(out / "checkpoint.npz", config_lib.to_json(tiny_cfg)) == 2
    with pytest.raises(ConfigError, match="already holds a run"):
        train.train(tiny_cfg, out, seed=3, progress=False, trainer=trainer)
    with pytest.raises(checkpoint.CheckpointError, match="--seed 3"):
        train.train(tiny_cfg, out, seed=4, resume=True, progress=False, trainer=trainer)
    for stage, target, name in (("export", train.export, "save"),
                                ("region", runs, "final_regions")):
        rest = train.train(tiny_cfg, out, seed=3, resume=True, progress=False,
                           trainer=trainer)
        with monkeypatch.context() as m:
            _kill_at(m, target, name)
            with pytest.raises(Killed):
                train.finish(rest, out, seed=3)
        assert not (out / "summary.json").exists(), stage
        assert (out / "params.npz").exists() == (stage == "region")
        assert train.finished_summary(tiny_cfg, out, 3) is None
    rest = train.train(tiny_cfg, out, seed=3, resume=True, progress=False, trainer=trainer)
    np.testing.assert_array_equal(np.asarray(rest.state.mean), np.asarray(run.state.mean))
    assert [r["episode"] for r in rest.rows] == [0, 1, 2, 3]
    summary = train.finish(rest, out, seed=3)
    assert summary["area_ns2"] == ref["area_ns2"]
    for name in export.TABLE_FIELDS:
        np.testing.assert_array_equal(export.load(out / "params.npz").table[name],
                                      export.load(tmp_path / "ref" / "params.npz").table[name])
    assert not list(out.glob(".*tmp*"))
    # The finished run, resumed from the CLI: its summary again, nothing recomputed.
    sets = [a for s in TINY for a in ("--set", s)]
    capsys.readouterr()
    with monkeypatch.context() as m:
        _kill_at(m, train, "Trainer")
        assert load_script("train_es").main([*sets, "--seed", "3", "--out", str(out),
                                             "--resume", "--json"]) == 0
    got = capsys.readouterr()
    assert len(got.out.splitlines()) == 1 and json.loads(got.out) == json.loads(
        (out / "summary.json").read_text())
    assert "train_es [" in got.err and "finished" in got.err
    # Started afresh over it (--overwrite) and killed in its region: none of the old run's
    # summary or figure survives beside the new run's files.
    with monkeypatch.context() as m:
        _kill_at(m, runs, "final_regions")
        with pytest.raises(Killed):
            train.finish(train.train(tiny_cfg, out, seed=3, overwrite=True, progress=False,
                                     trainer=trainer, stop_after=2), out, seed=3)
    assert set(folder.run_files(out)) == {"config.json", "checkpoint.npz", "metrics.jsonl",
                                          "metrics.csv", "snapshots", "params.npz"}
    assert [r["episode"] for r in runs.read_metrics(out)] == [0, 1]
    assert sorted(p.name for p in (out / "snapshots").iterdir()) == ["episode_0002.npz"]
