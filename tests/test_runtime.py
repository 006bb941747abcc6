"""The NumPy runtime: no JAX import, the same numbers as the JAX controller (random inputs
and along recorded MJX trials), and exports it must refuse."""

import subprocess
import sys
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pushrec_jax import config as config_lib
from pushrec_jax.control import policy, recovery
from pushrec_jax.deploy import export, runtime
from pushrec_jax.learn import train
from pushrec_jax.sim import sensors
from pushrec_jax.task import env as env_lib
from pushrec_jax.task import trial

LARGE = train.preset_config("gpu").table


def _random_table(spec, rng):
    shp = policy.shape(spec)
    return policy.TableParams(
        rng.uniform(0.0, 0.3, shp).astype(np.float32),
        rng.normal(0.0, 0.3, shp).astype(np.float32),
        rng.uniform(0.0, 0.05, shp).astype(np.float32),
        rng.uniform(0.0, 0.2, shp).astype(np.float32))


def _controller(robot, tmp_path, cfg, table):
    return runtime.Controller.load(export.save(tmp_path / "p.npz", cfg, robot, table), robot)


def test_runtime_never_imports_jax(robot, tmp_path):
    cfg = config_lib.Config()
    path = export.save(tmp_path / "p.npz", cfg, robot, policy.default_table(cfg.table))
    code = (
        "import sys, numpy as np\n"
        "from pushrec_jax.deploy.runtime import Controller, WalkPhase\n"
        f"c = Controller.load({str(path)!r})\n"
        "o = c.step(np.zeros(3), np.array([0, 0, 9.81]), np.zeros(20), WalkPhase(0, 0, False))\n"
        "assert o.p_aux.shape == (2,)\n"
        "assert not [m for m in sys.modules if m == 'jax' or m.startswith('jax.')], 'jax'\n"
        "print('ok')\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr


def test_filter_matches_sensors_update_on_random_readings(robot, tmp_path):
    cfg = config_lib.Config()
    ctl = _controller(robot, tmp_path, cfg, policy.default_table(cfg.table))
    rng = np.random.default_rng(0)
    leg = jax.tree.map(jnp.asarray, robot.spec.leg)
    update = jax.jit(lambda s, r, sup, dt: sensors.update(cfg.sensors, leg, s, r, sup, dt))
    def reading():
        return sensors.Readings(rng.normal(0, 1.0, 3).astype(np.float32),
                                (np.array([0, 0, 9.81]) + rng.normal(0, 2.0, 3)).astype(np.float32),
                                rng.uniform(-0.6, 0.6, 20).astype(np.float32))
    r0 = reading()
    state = sensors.init(cfg.sensors, jax.tree.map(jnp.asarray, r0))
    ctl.reset(accel=r0.accel)
    for dt in [0.02] * 40 + [1 / 60] * 20:
        r = reading()
        support = int(rng.integers(2))
        state, obs = update(state, jax.tree.map(jnp.asarray, r), support, dt)
        imu, gyro, foot = ctl.observe(r.gyro, r.accel, r.encoders, support, dt)
        np.testing.assert_allclose(imu, obs.theta_imu, atol=1e-5)
        np.testing.assert_allclose(gyro, obs.theta_gyro, atol=1e-6)
        np.testing.assert_allclose(foot, obs.theta_foot, atol=1e-5)


def test_table_lookup_matches_policy_act_on_random_states(robot, tmp_path):
    cfg = config_lib.Config(table=LARGE)
    rng = np.random.default_rng(1)
    table = _random_table(LARGE, rng)
    ctl = _controller(robot, tmp_path, cfg, table)
    jtable = jax.tree.map(jnp.asarray, table)
    rec = config_lib.resolved(cfg, robot.spec.scale).recovery
    act = jax.jit(lambda o, ws, ph, pst: policy.act(LARGE, rec, jtable, o, ws, ph, pst))
    for _ in range(200):
        th = rng.normal(0, 0.15, (3, 2)) * rng.choice([0.3, 1.0, 8.0], size=(3, 1))
        ws, ps_hip, ps_step = int(rng.integers(4)), rng.integers(0, 2, 2), int(rng.integers(2))
        want = act(sensors.Observation(*(jnp.asarray(t, jnp.float32) for t in th)), ws,
                   jnp.asarray(ps_hip), ps_step)
        got = ctl.act(*th.astype(np.float32), ws, ps_hip, ps_step)
        for g, w in zip(got, want):
            np.testing.assert_allclose(g, w, atol=1e-5)


class _Walk(NamedTuple):      # the three fields of the walk state recovery.step reads
    support: jnp.ndarray
    overridden: jnp.ndarray
    active: jnp.ndarray


def test_strategies_match_recovery_step_on_random_sequences(robot, tmp_path):
    cfg = config_lib.Config()
    ctl = _controller(robot, tmp_path, cfg, policy.default_table(cfg.table))
    rng = np.random.default_rng(2)
    rec = config_lib.resolved(cfg, robot.spec.scale).recovery
    step = jax.jit(lambda s, a, q, w, ws, fy: recovery.step(rec, s, a, q, w, ws, 0.02, fy))
    state = recovery.initial_state()
    hip_q = np.zeros(2)
    for _ in range(300):
        sparse = lambda: rng.normal(0, 0.05, 2) * (rng.random(2) < 0.15)  # noqa: E731
        a = policy.Action(*(jnp.asarray(sparse(), jnp.float32) for _ in range(3)))
        hip_q = hip_q + rng.normal(0, 0.02, 2)
        phase = runtime.WalkPhase(int(rng.integers(4)), int(rng.integers(2)),
                                  bool(rng.random() < 0.4))
        walk = _Walk(jnp.asarray(phase.support), jnp.asarray(phase.on_capture_step),
                     jnp.asarray(True))
        fall_y = np.float32(rng.normal())      # the measured lateral fall (falling_y)
        state, inputs = step(state, a, jnp.asarray(hip_q, jnp.float32), walk, phase.ws, fall_y)
        pending, update, hip_offset, level, _, _, _ = ctl.strategies(
            np.asarray(a.theta_target), np.asarray(a.x_capture), hip_q.astype(np.float32),
            phase, 0.02, fall_y)
        assert pending == bool(inputs.step_override) and update == bool(inputs.step_update)
        assert ctl.ps_step == bool(state.ps_step) and ctl.swing_leg == int(state.swing_leg)
        np.testing.assert_array_equal(ctl.hip_phase, np.asarray(state.hip_phase))
        np.testing.assert_allclose(hip_offset, inputs.hip_offset, atol=1e-5)
        np.testing.assert_allclose(ctl.step_target, inputs.step_target, atol=1e-6)
        np.testing.assert_allclose(level, inputs.swing_level)


@pytest.fixture(scope="module")
def recorded(robot):
    """Two MJX trials with the default table walking in place: pushed from behind and from
    the side, so every strategy and phase change is on record."""
    cfg = config_lib.apply_overrides(config_lib.Config(), ["env.walk=inplace"])
    env = env_lib.PushRecoveryEnv(cfg, robot)
    table = policy.default_table(cfg.table)
    run = jax.jit(jax.vmap(lambda j: trial.run(env, table, j, env.push_step())))
    res, tr = run(jnp.asarray([[1.4, 0.0], [0.0, 1.2]], jnp.float32))
    start = jax.tree.map(lambda x: np.asarray(x)[0], env.start_states()[1])
    return cfg, env, table, jax.tree.map(np.asarray, (res, tr)), start


@pytest.mark.slow
def test_runtime_replays_recorded_trials(recorded, robot, tmp_path):
    cfg, env, table, (res, tr), start = recorded
    assert res.fired[:, 2].all() and res.fired[:, 0].all()   # the step and ankle both acted
    ctl = _controller(robot, tmp_path, cfg, table)
    for k in range(2):
        ctl.reset()
        ctl.rpy = np.asarray(start.loop.sensors.rpy, np.float64)   # the trial's filter state
        for t in range(env.n_ticks - 1):
            if tr.fallen[k, t]:
                break
            phase = runtime.WalkPhase(int(tr.ws[k, t]), int(tr.support[k, t]),
                                      bool(tr.on_capture_step[k, t]))
            out = ctl.step(tr.gyro[k, t], tr.accel[k, t], tr.encoders[k, t], phase, env.dt)
            assert out.readings_ok, (k, t)               # the bounds drop no tick of a trial
            np.testing.assert_allclose(out.theta_imu, tr.theta_imu[k, t], atol=1e-5)
            # The controller's answer to tick t is what the trial applied at tick t + 1.
            np.testing.assert_allclose(out.p_aux, tr.p_aux[k, t + 1], atol=1e-5)
            np.testing.assert_allclose(out.theta_target, tr.theta_target[k, t + 1], atol=1e-5)
            np.testing.assert_allclose(out.x_capture, tr.x_capture[k, t + 1], atol=1e-5)
            np.testing.assert_array_equal(out.ps_hip, tr.ps_hip[k, t + 1])
            assert out.ps_step == bool(tr.ps_step[k, t + 1])


def test_runtime_refuses_corrupt_and_foreign_exports(robot, tmp_path):
    cfg = config_lib.Config()
    good = export.save(tmp_path / "good.npz", cfg, robot, policy.default_table(cfg.table))
    cut = tmp_path / "cut.npz"
    cut.write_bytes(good.read_bytes()[:300])
    with pytest.raises(export.ExportError, match="cut.npz: not a readable"):
        runtime.Controller.load(cut)
    with np.load(good) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["robot_mjcf_sha256"] = np.asarray("f" * 64)
    other = tmp_path / "other.npz"
    np.savez(other, **arrays)
    with pytest.raises(export.ExportError, match="robot_mjcf_sha256"):
        runtime.Controller.load(other, robot)


# --- readings the robot's bus can hand over: non-finite or implausible, and the caller's bugs --

ROBOT_TABLE = export.robot_table()
GRAVITY = np.array([0.0, 0.0, 9.81])
STAND = runtime.WalkPhase(runtime.STOP, runtime.LEFT, False)


def _pushed(robot):
    """The robot's table after a pitch-rate push: the hip bend and the capture step under way."""
    ctl = runtime.Controller.load(ROBOT_TABLE, robot)
    for k in range(8):
        ctl.step(np.array([0.0, 2.0 if k >= 4 else 0.0, 0.0]), GRAVITY, np.zeros(20), STAND)
    assert ctl.hip_phase[0] == runtime.GOING and ctl.ps_step      # both strategies fired
    return ctl


# Past the robot table's bounds (export.reading_bounds): the gyro's ±2000 deg/s, the
# accelerometer's ±16 g, the leg joints' MJCF range ± 0.25 rad (q[1], l_hip_roll: -0.5..0.9).
GARBAGE = {"gyro": [np.nan, np.inf, -np.inf, 1e6, 1e308, -35.0],
           "accel": [np.nan, np.inf, 160.0, -1e308],
           "leg joint": [np.nan, -np.inf, -0.76, 1.16, 1e308]}
CASES = [(which, bad) for which, values in GARBAGE.items() for bad in values]


@pytest.mark.parametrize("which, bad", CASES)
def test_a_non_finite_or_out_of_bounds_reading_drops_the_tick(robot, which, bad):
    ctl = _pushed(robot)
    gyro, accel, q = np.array([0.0, 2.0, 0.0]), GRAVITY.copy(), np.zeros(20)
    {"gyro": gyro, "accel": accel, "leg joint": q}[which][1] = bad
    rpy, clock, target = ctl.rpy.copy(), ctl.hip_time.copy(), ctl.step_target.copy()
    out = ctl.step(gyro, accel, q, STAND)
    assert not out.readings_ok and ctl.bad_ticks == 1
    for name, v in out._asdict().items():                      # nothing non-finite comes out
        assert np.isfinite(np.asarray(v, np.float64)).all(), name
    np.testing.assert_array_equal(ctl.rpy, rpy)                 # the filter held its estimate
    np.testing.assert_array_equal(out.theta_imu, rpy)
    for a in (out.p_aux, out.theta_target, out.x_capture):      # the table was not asked
        np.testing.assert_array_equal(a, 0.0)
    # The strategies under way go on by their clocks: the hip bend and the step's target.
    np.testing.assert_allclose(ctl.hip_time, clock + np.float32(0.02), atol=1e-6)
    assert out.ps_hip[0] == 1 and out.ps_step and out.hip_offset[0] < 0
    np.testing.assert_array_equal(out.step_target, target)
    # The next good reading is filtered from the held estimate.
    again = ctl.step(np.array([0.0, 2.0, 0.0]), GRAVITY, np.zeros(20), STAND)
    assert again.readings_ok and ctl.bad_ticks == 1 and not np.allclose(again.theta_imu, rpy)


def test_the_bounds_are_the_exports_and_readings_at_them_pass(robot, tmp_path):
    ctl = runtime.Controller.load(ROBOT_TABLE, robot)
    b = export.reading_bounds(robot)
    cfg = config_lib.Config()
    saved = export.load(export.save(tmp_path / "p.npz", cfg, robot, policy.default_table(cfg.table)))
    for k in b:                                                 # save writes them; the
        np.testing.assert_array_equal(saved.bounds[k], b[k])    # robot's table has them
        np.testing.assert_array_equal(export.load(ROBOT_TABLE).bounds[k], b[k])
    np.testing.assert_array_equal(ctl.gyro_max, b["gyro"])
    np.testing.assert_array_equal(np.stack([ctl.encoder_lo, ctl.encoder_hi], -1), b["encoder"])
    assert ctl.gyro_max[0] == pytest.approx(np.radians(2000.0))
    assert ctl.accel_max[0] == pytest.approx(16 * 9.80665)
    np.testing.assert_allclose(b["encoder"], robot.spec.joint_range[:12] + [-0.25, 0.25])
    for q in (ctl.encoder_lo, ctl.encoder_hi):                  # at the bounds: believed
        out = ctl.step(ctl.gyro_max * [1, -1, 1], -ctl.accel_max, np.r_[q, np.zeros(8)], STAND)
        assert out.readings_ok
    assert ctl.bad_ticks == 0


TRUTH = np.array([0.0, 9.81 * np.sin(0.02), 9.81 * np.cos(0.02)])   # standing, rolled 0.02 rad


def _still(robot):
    """The robot's table on a still robot rolled 0.02 rad, its filter at the truth."""
    ctl = runtime.Controller.load(ROBOT_TABLE, robot)
    ctl.reset(accel=TRUTH)
    return ctl, runtime.accel_tilt(TRUTH)


@pytest.mark.parametrize("which, bad", CASES)
def test_after_a_garbage_tick_or_a_burst_the_estimates_are_the_truth(robot, which, bad):
    """One gyro tick of 1e6 rad/s, believed, would set θ_IMU to 16,393 rad and drive p_aux
    and a capture step for 16 s. Dropped, it changes nothing the next good ticks see: they
    give what they give a controller that never saw it."""
    for n_bad in (1, 25):
        ctl, truth = _still(robot)
        clean, _ = _still(robot)
        good = (np.zeros(3), TRUTH, np.zeros(20))
        for _ in range(n_bad):
            r = [np.array(x, np.float64) for x in good]
            r[{"gyro": 0, "accel": 1, "leg joint": 2}[which]][1] = bad
            assert not ctl.step(*r, STAND).readings_ok
        assert ctl.bad_ticks == n_bad
        for _ in range(3):
            out = ctl.step(*good, STAND)
            assert out.readings_ok
            np.testing.assert_allclose(out.theta_imu, truth, atol=1e-12)
            np.testing.assert_array_equal(out.theta_gyro, 0.0)
            np.testing.assert_allclose(out.theta_foot, truth, atol=1e-12)
            for name, want in clean.step(*good, STAND)._asdict().items():
                np.testing.assert_array_equal(getattr(out, name), want, err_msg=name)


def test_no_run_of_readings_within_the_bounds_leaves_the_filter_unrecoverable(robot):
    """10 s of the gyro at its full scale (believed: within the bounds) spins θ_IMU only up
    to the angles a tilt can be; the accelerometer then brings it back at the filter's rate
    (τ 1 s): within 0.01 rad in 6 s. Unclamped it would stand at 29 rad, 0.08 rad off then."""
    ctl, truth = _still(robot)
    for _ in range(500):
        out = ctl.step(ctl.gyro_max, TRUTH, np.zeros(20), STAND)
        assert out.readings_ok and np.all(np.abs(out.theta_imu) <= [np.pi, np.pi / 2])
    for _ in range(300):
        out = ctl.step(np.zeros(3), TRUTH, np.zeros(20), STAND)
    np.testing.assert_allclose(out.theta_imu, truth, atol=0.01)


def test_reset_refuses_an_implausible_accel(robot):
    ctl = runtime.Controller.load(ROBOT_TABLE, robot)
    for bad in ([np.nan, 0.0, 9.81], [0.0, 0.0, 1e6]):
        with pytest.raises(ValueError, match=r"reset: accel must be finite and within"):
            ctl.reset(accel=bad)
    with pytest.raises(ValueError, match=r"reset: accel must be 3"):
        ctl.reset(accel="up")


def test_only_the_leg_encoders_are_checked(robot):
    ctl = runtime.Controller.load(ROBOT_TABLE, robot)
    q = np.zeros(20)
    q[12:] = np.nan                                             # arms and head: not read
    assert ctl.step(np.zeros(3), GRAVITY, q, STAND).readings_ok and ctl.bad_ticks == 0


def test_a_bad_first_reading_leaves_the_filter_unstarted(robot):
    ctl = runtime.Controller.load(ROBOT_TABLE, robot)
    out = ctl.step(np.full(3, np.nan), GRAVITY, np.zeros(20), STAND)
    assert not out.readings_ok and ctl.rpy is None
    np.testing.assert_array_equal(out.theta_imu, 0.0)
    tilted = np.array([0.0, 9.81 * np.sin(0.1), 9.81 * np.cos(0.1)])   # rolled 0.1 rad
    fresh = runtime.Controller.load(ROBOT_TABLE, robot)
    np.testing.assert_array_equal(ctl.step(np.zeros(3), tilted, np.zeros(20), STAND).theta_imu,
                                  fresh.step(np.zeros(3), tilted, np.zeros(20), STAND).theta_imu)


@pytest.mark.parametrize("args, match", [
    ((np.zeros(2), GRAVITY, np.zeros(20), STAND, None), r"gyro must be 3 .* got shape \(2,\)"),
    ((np.zeros(3), np.zeros((1, 3)), np.zeros(20), STAND, None), r"accel must be 3 .* \(1, 3\)"),
    ((np.zeros(3), GRAVITY, np.zeros(10), STAND, None), r"joint_angles .* 12 leg joints"),
    ((np.zeros(3), GRAVITY, np.zeros(20), runtime.WalkPhase(4, 0, False), None), r"ws must be"),
    ((np.zeros(3), GRAVITY, np.zeros(20), runtime.WalkPhase(0, 2, False), None),
     r"support must be 0 \(left\) or 1"),
    ((np.zeros(3), GRAVITY, np.zeros(20), STAND, 0.0), r"dt_s must be a positive"),
    ((np.zeros(3), GRAVITY, np.zeros(20), STAND, float("nan")), r"dt_s must be a positive"),
    ((np.zeros(3), GRAVITY, np.zeros(20), STAND, "0.02"), r"dt_s must be a positive .* '0.02'"),
    ((np.zeros(3), GRAVITY, np.zeros(20), STAND, [0.02]), r"dt_s must be a positive"),
    ((np.zeros(3), GRAVITY, np.zeros(20), runtime.WalkPhase(2.7, 0, False), None),
     r"walk_phase.ws must be one of the integers 0-3 .* got 2.7"),
    ((np.zeros(3), GRAVITY, np.zeros(20), runtime.WalkPhase(float("nan"), 0, False), None),
     r"walk_phase.ws must be .* got nan"),
    ((np.zeros(3), GRAVITY, np.zeros(20), runtime.WalkPhase("2", 0, False), None),
     r"walk_phase.ws must be .* got '2'"),
    ((np.zeros(3), GRAVITY, np.zeros(20), runtime.WalkPhase(True, 0, False), None),
     r"walk_phase.ws must be .* got True"),
    ((np.zeros(3), GRAVITY, np.zeros(20), runtime.WalkPhase(0, 0.5, False), None),
     r"walk_phase.support must be 0 \(left\) or 1 \(right\), got 0.5"),
    ((np.zeros(3), GRAVITY, np.zeros(20), runtime.WalkPhase(0, 0, 2), None),
     r"walk_phase.on_capture_step must be True or False, got 2"),
    ((np.zeros(3), GRAVITY, np.zeros(20), (0, 0), None), r"walk_phase must be a WalkPhase"),
    (("abc", GRAVITY, np.zeros(20), STAND, None), r"gyro must be 3 .* got str 'abc'"),
    ((np.zeros(3), GRAVITY, ["0"] * 19 + ["knee"], STAND, None), r"joint_angles must be"),
])
def test_step_refuses_the_callers_mistakes(robot, args, match):
    ctl = runtime.Controller.load(ROBOT_TABLE, robot)
    with pytest.raises(ValueError, match=match):
        ctl.step(*args)
    assert ctl.rpy is None and ctl.bad_ticks == 0               # and changes nothing


def test_a_walk_state_of_any_integer_type_is_taken(robot):
    ctl = runtime.Controller.load(ROBOT_TABLE, robot)
    for ws, support, dt in ((2.0, np.int64(1), np.float32(0.02)), (np.int32(3), np.int8(0), 0.02),
                            (np.asarray(1), 0, np.asarray(0.02))):
        assert ctl.step(np.zeros(3), GRAVITY, np.zeros(20),
                        runtime.WalkPhase(ws, support, np.bool_(False)), dt).readings_ok
