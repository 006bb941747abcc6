"""The `robot` preset's parts on the CPU: pushes standing and walking in one env
(env.walk=mixed), the validation by the region at the scoring dt (train.validation=region),
and the preset itself shrunk to a few episodes."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pushrec_jax import config as config_lib
from pushrec_jax.config import Config, ConfigError
from pushrec_jax.learn import presets, train
from pushrec_jax.task import env as env_lib
from pushrec_jax.task import trial

# The preset shrunk to the CPU, as presets.py documents it.
SMALL = ["es.candidates=4", "es.trials=16", "train.episodes=2", "train.checkpoint_every=1",
         "train.region_magnitudes=4", "train.region_phases=1"]


def _cfg(walk: str, **env) -> Config:
    return dataclasses.replace(Config(), env=dataclasses.replace(Config().env, walk=walk,
                                                                 **env))


@pytest.mark.parametrize("sets, what", [
    (["env.walk=sideways"], "env.walk must be stop, inplace, forward or mixed"),
    (["env.walk=mixed", "env.stand_share=1.0"], "env.stand_share must be in (0, 1)"),
    (["env.stand_share=0"], "env.stand_share must be in (0, 1)"),
    (["train.validation=grid"], "train.validation must be pushes or region"),
    (["train.validation_dt_s=0.001"], "needs train.validation=region"),
    (["train.validation=region", "train.validation_dt_s=0.003"], "not a whole number"),
    (["train.validation=region", "train.validation_dt_s=-1"], "positive time step"),
    (["train.mujoco_dt_s=0"], "train.mujoco_dt_s must be a positive time step"),
    (["train.mujoco_dt_s=0.0003"], "train.mujoco_dt_s: control period"),
    (["train.time_budget_s=0"], "train.time_budget_s must be a positive number"),
    (["train.time_budget_s=nan"], "train.time_budget_s must be a positive number"),
    (['train.deterministic_gpu="on"'], "train.deterministic_gpu: expected true or false"),
])
def test_bad_settings_are_one_line(sets, what):
    with pytest.raises(ConfigError, match=None) as err:
        config_lib.apply_overrides(Config(), sets).validate()
    assert what in str(err.value) and "\n" not in str(err.value)


def test_robot_preset_is_the_gpu_table_standing_and_walking():
    cfg = presets.preset_config("robot")
    gpu = presets.preset_config("gpu")
    assert cfg.table == gpu.table and cfg.sim.dt_s == 0.004
    assert cfg.env.walk == "mixed" and cfg.train.validation == "region"
    assert cfg.train.validation_dt_s == 0.002 and cfg.train.init == "default"
    assert cfg.train.mujoco_dt_s == 0.0005 and cfg.train.deterministic_gpu
    assert cfg.train.time_budget_s == 450 and cfg.es.trials == 16384
    assert not presets.preset_config("gpu").train.deterministic_gpu
    presets.preset_config("robot", SMALL)       # the documented CPU size validates


@pytest.fixture(scope="module")
def envs():
    """The same robot standing, walking forward and mixed (start states cached)."""
    return {w: env_lib.PushRecoveryEnv(_cfg(w)) for w in ("stop", "forward", "mixed")}


def test_mixed_starts_are_the_standing_and_the_walking_ones(envs):
    stop, fwd, mixed = envs["stop"], envs["forward"], envs["mixed"]
    assert mixed.n_start_states == 1 + fwd.n_start_states
    assert list(mixed.walking_states) == list(range(1, mixed.n_start_states))
    assert list(stop.walking_states) == [] and list(fwd.walking_states) == list(
        range(fwd.n_start_states))
    for a, b, c in zip(*(jax.tree.leaves(e.start_states()) for e in (mixed, stop, fwd))):
        np.testing.assert_array_equal(a[:1], b)
        np.testing.assert_array_equal(a[1:], c)
    # Each start state's trial runs under its own command: 0 stands, the others walk.
    cmd = mixed.command_of(jnp.arange(3))
    assert cmd.walk.tolist() == [False, True, True]
    assert float(cmd.velocity[0, 0]) == 0.0 and float(cmd.velocity[1, 0]) > 0.0


def test_mixed_pushes_stand_at_the_share(envs):
    mixed = envs["mixed"]
    for share in (0.25, 0.5):
        e = mixed._with_cfg(dataclasses.replace(
            mixed.cfg, env=dataclasses.replace(mixed.cfg.env, stand_share=share)))
        ph = np.asarray(trial.draw_pushes(e, jax.random.PRNGKey(1), 4000, 1.0, 2.0)
                        .phase_index)
        assert abs(np.mean(ph == 0) - share) < 0.03
        walking = ph[ph != 0]
        assert walking.min() == 1 and walking.max() == mixed.n_start_states - 1
    ph = np.asarray(trial.draw_pushes(envs["forward"], jax.random.PRNGKey(1), 4000, 1.0,
                                      2.0).phase_index)
    assert ph.min() == 0 and ph.max() == envs["forward"].n_start_states - 1


def test_mixed_grid_holds_standing_then_the_walking_phases(envs):
    fwd, mixed = envs["forward"], envs["mixed"]
    g_fwd, g_mix = (trial.Grid.for_env(e, 16, 3.0, 4, 4) for e in (fwd, mixed))
    assert g_mix.phases == (0,) + tuple(p + 1 for p in g_fwd.phases)
    walks = g_mix.walks(mixed)
    assert list(walks) == ["stop", "forward"]
    assert walks["stop"].tolist() == [0] and walks["forward"].tolist() == [1, 2, 3, 4]
    assert list(g_fwd.walks(fwd)) == ["forward"]


@pytest.mark.slow
@pytest.mark.xdist_group("test_train_robot")
def test_mixed_trials_stand_and_walk_as_their_own_envs(envs):
    """A push from mixed start state 0 is the standing env's trial, from state 1 + k the
    walking env's from state k: the same fall and, to float rounding, the same fitness."""
    from pushrec_jax.control import policy

    stop, fwd, mixed = envs["stop"], envs["forward"], envs["mixed"]
    table = policy.default_table(mixed.cfg.table)
    imp = jnp.asarray([0.8, 0.3], jnp.float32)
    runs = {id(e): jax.jit(lambda p, e=e: trial.run(e, table, imp, e.push_step(), p)[0])
            for e in (stop, fwd, mixed)}             # one program per env, the phase traced

    for e, phase, ref in ((stop, 0, 0), (fwd, 3, 4)):
        a, b = runs[id(mixed)](ref), runs[id(e)](phase)
        assert bool(a.fell) == bool(b.fell)
        np.testing.assert_allclose(float(a.fitness), float(b.fitness), rtol=1e-4, atol=1e-5)


@pytest.mark.slow
@pytest.mark.xdist_group("test_train_robot")
def test_robot_preset_shrunk_trains_and_scores_both_walks(tmp_path):
    """The preset at the CPU size of presets.py: standing and walking pushes in each episode,
    validated by the region at dt 0.002 (standing + walking), the final region at that dt,
    per walk, in summary.json."""
    cfg = presets.preset_config("robot", SMALL)
    run = train.train(cfg, tmp_path, seed=0, progress=False)
    summary = train.finish(run, tmp_path, seed=0, figure=False)
    assert summary["walk"] == "mixed" and summary["region_dt_s"] == 0.002
    for name in ("none", "default", "learned"):
        assert set(summary["area_ns2"][name]) == {"stop", "forward"}
        by_phase = summary["area_ns2_by_phase"][name]
        assert summary["area_ns2"][name]["stop"] == pytest.approx(by_phase[0], abs=1e-4)
    v = summary["validation"]
    assert v["measure"] == "region" and v["dt_s"] == 0.002
    assert v["pushes"] == 2 * 16 * 4 and v["grid"]["phases"] == summary["region_phases"]
    # The start's validation is the hand-tuned table's final region: one grid, one dt.
    default = summary["area_ns2"]["default"]
    assert v["area_ns2_start"] == pytest.approx(default["stop"] + default["forward"],
                                                abs=1e-3)
    best = summary["area_ns2"]["learned"]
    assert v["area_ns2_best"] == pytest.approx(best["stop"] + best["forward"], abs=1e-3)
    rows = [json.loads(x) for x in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert len(rows) == 2
    for r in rows:
        assert r["validation_fitness"] is None
        assert r["validation_area_ns2"] == pytest.approx(
            r["validation_stand_ns2"] + r["validation_walk_ns2"])
    assert np.isfinite(summary["fitness_last"])
    # The handed-over export in MuJoCo C, both walks, on the grid's phases as each walk's
    # own env numbers them; and the same table in the MuJoCo C sweep run directly.
    mj = summary["mujoco"]
    assert mj["dt_s"] == 0.0005 and set(mj["area_ns2"]) == {"stop", "forward"}
    grids = train.mujoco_grids(trial.Grid.for_env(run.trainer.val_env, 16, 3.0, 4, 1),
                               run.trainer.val_env)
    assert grids["stop"].phases == (0,) and grids["forward"].phases == (0,)
    from pushrec_jax.deploy import export, runtime
    from pushrec_jax.eval import evaluate
    from pushrec_jax.sim import robot as robot_lib

    fine = robot_lib.load(cfg.robot, dt_s=0.0005)
    ex_cfg = dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, walk="stop"),
                                 sim=dataclasses.replace(cfg.sim, dt_s=0.0005))
    direct = evaluate.mujoco_sweep(ex_cfg, runtime.Controller.load(
        tmp_path / "params.npz", fine), grids["stop"], fine).region
    assert mj["area_ns2"]["stop"] == pytest.approx(float(direct.area_ns2.mean()), abs=1e-4)
