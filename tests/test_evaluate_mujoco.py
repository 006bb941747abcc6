"""evaluate_mujoco.py on a tiny grid: MJX and MuJoCo C (the runtime driving the high level)
agree that small pushes are survived and huge ones are not; bad input exits 2."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import load_script

from pushrec_jax import config as config_lib
from pushrec_jax.control import policy
from pushrec_jax.deploy import export

pytestmark = pytest.mark.slow

SCRIPT = Path(__file__).resolve().parent.parent / "experiments" / "evaluate_mujoco.py"


def _run(*args):
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True,
                          timeout=900)


def test_tiny_grid_in_both_engines(robot, tmp_path):
    """An export of the hand-tuned table under the default config, and the name `default`,
    which scores the same table there: one set of programs for both runs."""
    cfg = config_lib.Config()
    path = export.save(tmp_path / "params.npz", cfg, robot, policy.default_table(cfg.table))
    # 4 directions x (0.4, 4.0 N s): the first is survived everywhere, the second nowhere.
    out = _run("default", "--directions", "4", "--magnitudes", "1", "--max-ns", "0.4", "--json")
    assert out.returncode == 0, out.stderr[-2000:]
    small = json.loads(out.stdout)
    assert small["params"] == "default" and small["walk"] == "stop"
    assert small["max_impulse_ns_mjx"] == [0.4] * 4 == small["max_impulse_ns_mujoco"]
    assert small["retained"] == 1.0 and small["dt_mujoco_s"] == 0.0005
    assert small["unstable_trials_mujoco"] == 0   # normal trials trip no instability
    out = _run(str(path), "--directions", "4", "--magnitudes", "1", "--max-ns", "4.0", "--json")
    big = json.loads(out.stdout)
    assert big["area_ns2_mujoco"] == 0.0 == big["area_ns2_mjx"] and big["retained"] is None


def test_mlp_export_in_both_engines(robot, tmp_path):
    """An MLP export (train_ppo.py's) runs too, with the trigger deadband it was trained
    with: a net whose outputs sit inside the deadband is the bare walk in both engines."""
    import jax
    import jax.numpy as jnp

    from pushrec_jax.control import mlp
    from pushrec_jax.task.env import ACTION_SIZE, OBS_SIZE

    cfg = config_lib.apply_overrides(config_lib.Config(), ["recovery.mlp_deadband=0.25"])
    key = jax.random.PRNGKey(0)
    # Hip and step outputs at tanh(0.2) < 0.25 (inside the deadband), p_aux at 0.
    w = (jax.random.normal(key, (OBS_SIZE, 8)) * 0.1, jnp.zeros((8, 2 * ACTION_SIZE)))
    b = (jnp.zeros(8), jnp.zeros(2 * ACTION_SIZE).at[2:6].set(0.2))
    net = mlp.MLPPolicy(jnp.zeros(OBS_SIZE), jnp.ones(OBS_SIZE), w, b)
    path = export.save(tmp_path / "mlp.npz", cfg, robot, net)
    out = _run(str(path), "--directions", "4", "--magnitudes", "1", "--max-ns", "0.4", "--json")
    assert out.returncode == 0, out.stderr[-2000:]
    r = json.loads(out.stdout)
    assert r["max_impulse_ns_mjx"] == [0.4] * 4 == r["max_impulse_ns_mujoco"]
    assert r["retained"] == 1.0


def test_bad_input_exits_2(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not an npz")
    out = _run(str(bad))
    assert out.returncode == 2 and "bad.npz" in out.stderr
    assert out.stderr.strip().count("\n") == 0
    good = (Path(__file__).resolve().parent.parent / "assets" / "tables"
            / "walking_and_standing.npz")
    for value, message in (("0.1", "push.time_s=0.5 s must fall inside the trial"),
                           ("nan", "trial_s must be a positive number")):
        out = _run(str(good), "--trial-s", value)
        assert out.returncode == 2 and message in out.stderr \
            and out.stderr.strip().count("\n") == 0, out.stderr
    out = _run("default", "--walk", "forward", "--phases", "0")
    assert out.returncode == 2 and "--phases must be at least 1" in out.stderr \
        and out.stderr.strip().count("\n") == 0, out.stderr
    out = _run(str(good), "--latency-ticks", "4")
    assert out.returncode == 2 and "sensors.latency_ticks must be 0..3" in out.stderr \
        and out.stderr.strip().count("\n") == 0, out.stderr


def test_references_reach_the_runtime_as_their_tables(robot):
    """`none` and `default` in place of a path: the runtime the MuJoCo C half drives holds
    the zero table and the hand-tuned one, under the default config (no MJX)."""
    import numpy as np

    mod = load_script("evaluate_mujoco")
    args, ex, cfg, fine = mod.parse(["none", "--walk", "forward"])
    assert ex is None and cfg.env.walk == "forward" and fine.sim.dt_s == 0.0005
    assert cfg.sensors.latency_ticks == 0
    lagged = mod.parse(["none", "--latency-ticks", "2"])
    assert lagged[2].sensors.latency_ticks == lagged[3].sensors.latency_ticks == 2
    assert config_lib.to_dict(cfg.table) == config_lib.to_dict(config_lib.Config().table)
    for name, table in (("none", policy.zeros(cfg.table)),
                        ("default", policy.default_table(cfg.table))):
        ctl = mod.reference_controller(cfg, robot, table)
        for field, want in ctl.table.items():
            np.testing.assert_array_equal(want, np.asarray(getattr(table, field)), err_msg=name)
    # ... and the two differ, so the loop above tells them apart.
    assert np.any(np.asarray(policy.default_table(cfg.table).punch))


def test_a_table_trained_over_a_range_of_lags_is_checked_at_one(robot, tmp_path):
    """Both engines run one lag: an export trained with sensors.latency_max_ticks is checked
    at its latency_ticks, or at --latency-ticks (the MJX half would otherwise draw a lag per
    push where MuJoCo C runs one)."""
    cfg = config_lib.apply_overrides(config_lib.Config(), [
        "sensors.latency_ticks=1", "sensors.latency_max_ticks=3"]).validate()
    path = export.save(tmp_path / "ranged.npz", cfg, robot, policy.default_table(cfg.table))
    mod = load_script("evaluate_mujoco")
    for argv, lag in (([], 1), (["--latency-ticks", "3"], 3), (["--latency-ticks", "0"], 0)):
        _, _, mjx_cfg, fine = mod.parse([str(path)] + argv)
        assert (mjx_cfg.sensors.latency_ticks, mjx_cfg.sensors.latency_max_ticks) == (lag, None)
        assert fine.sensors == mjx_cfg.sensors


def test_runtime_gets_its_readings_latency_ticks_late(robot):
    """With `sensors.latency_ticks` = 2, MuJoCo C's runtime reads each tick what the sensors
    read two ticks before, as the walk's feedback and the MJX trials' high level do; its first
    two readings are the start state's, from before the trial."""
    import numpy as np

    from pushrec_jax.eval import evaluate

    lag = 2
    cfg = config_lib.apply_overrides(config_lib.Config(), [
        f"sensors.latency_ticks={lag}", "env.trial_s=0.2", "push.time_s=0.1"]).validate()
    ctl = evaluate.table_controller(cfg, robot, policy.default_table(cfg.table))
    seen, ends, steps = [], [], []
    step = ctl.step
    ctl.step = lambda gyro, *a: (seen.append(np.array(gyro)), step(gyro, *a))[1]
    spec = robot.spec

    def observe(a, b, d, pushed):      # the gyro after each tick's last physics step
        steps.append(0)
        if len(steps) % cfg.sim.substeps == 0:
            ends.append(d.sensordata[spec.gyro_adr:spec.gyro_adr + 3].copy())

    fell = evaluate.mujoco_trials(cfg, ctl, [[0.5, 0.0]], robot=robot, warmup_s=0.1,
                                  observe=observe)
    assert not fell.any() and len(seen) == len(ends) == 10
    np.testing.assert_array_equal(np.array(seen[lag:]), np.array(ends[:-lag]))
    assert not np.allclose(seen[0], ends[0])      # a reading from before the push


def test_an_unstable_trial_is_a_fall_flagged_and_counted(robot):
    """A push that trips MuJoCo's instability guard (which would reset the robot to its
    keyframe and go on, a false survival) ends its trial as a fall, flagged `unstable`; the
    sweep's record counts it; the trials beside it run as they would without the check."""
    import numpy as np

    from pushrec_jax.eval import evaluate
    from pushrec_jax.task import trial

    cfg = config_lib.apply_overrides(config_lib.Config(), [
        "env.trial_s=0.2", "push.time_s=0.1"]).validate()
    rec = evaluate.mujoco_trial_records(cfg, None, [[1e6, 0.0], [0.3, 0.0], [0.0, 1e3]],
                                        robot=robot, warmup_s=0.1)
    np.testing.assert_array_equal(rec.fell, [[True, False, True]])
    np.testing.assert_array_equal(rec.unstable, [[True, False, True]])
    np.testing.assert_array_equal(
        evaluate.mujoco_trials(cfg, None, [[1e6, 0.0]], robot=robot, warmup_s=0.1), [[True]])
    grid = trial.Grid((0.0, 120.0, 240.0), (0.3, 1e6))
    region, unstable = evaluate.mujoco_sweep(cfg, None, grid, robot)
    assert unstable.shape == region.survived.shape == (1, 3, 2)
    assert unstable[..., 1].all() and not unstable[..., 0].any()
    np.testing.assert_allclose(region.max_impulse_ns, [[0.3] * 3])


def test_the_state_step_mode_in_both_engines(robot, tmp_path):
    """An export in the state step mode (the hand-tuned table's triggers and offsets, the
    landing from the estimate): the JAX controller in MJX and the runtime in MuJoCo C hold
    and lose the same pushes, and in MuJoCo C the capture step is the state mode's."""
    from pushrec_jax.deploy import runtime
    from pushrec_jax.eval import evaluate

    cfg = config_lib.apply_overrides(config_lib.Config(), ["recovery.step_mode=state"])
    path = export.save(tmp_path / "state.npz", cfg, robot, policy.default_table(cfg.table))
    out = _run(str(path), "--directions", "4", "--magnitudes", "2", "--max-ns", "1.6",
               "--json")
    assert out.returncode == 0, out.stderr[-2000:]
    r = json.loads(out.stdout)
    # 0.8 N s everywhere; 1.6 sideways but not from ahead or behind, in both engines.
    assert r["max_impulse_ns_mjx"] == [0.8, 1.6, 0.8, 1.6] == r["max_impulse_ns_mujoco"]
    seen = []

    class Recording(runtime.Controller):
        def step(self, *args, **kwargs):
            o = super().step(*args, **kwargs)
            seen.append(o)
            return o

    mj = config_lib.apply_overrides(cfg, ["sim.dt_s=0.0005"])
    ctl = Recording(export.load(path, robot))
    fell = evaluate.mujoco_trials(mj, ctl, [[0.8, 0.0]])
    stepped = [o for o in seen if o.ps_step]
    assert not fell[0, 0] and stepped and all(o.step_from_sole for o in stepped)
    assert max(o.step_target[0] for o in stepped) > 0.05   # ahead of the pivot sole
