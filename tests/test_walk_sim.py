"""The walk on the real model, closed loop: MJX (all scenarios in one vmapped call) and C."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import WALK_TICKS

from pushrec_jax.control import rollout, walk

DT = 0.02
SCENARIOS = {  # name: (vx, vy, vyaw)
    "in_place": (0.0, 0.0, 0.0),
    "forward": (0.12, 0.0, 0.0),
    "turning": (0.0, 0.0, 0.2),
}
STOP_WALK_STOP = (50, 250)  # ticks: stand until 1 s, walk until 5 s, then stop


def _schedules():
    cmds, inputs = [], []
    for vx, vy, vyaw in SCENARIOS.values():
        c, i = rollout.constant_schedule(WALK_TICKS, walk.WalkCommand.make(vx, vy, vyaw))
        cmds.append(c)
        inputs.append(i)
    c, i = rollout.constant_schedule(WALK_TICKS, walk.WalkCommand.make(0.06))
    t = np.arange(WALK_TICKS)
    on = (t >= STOP_WALK_STOP[0]) & (t < STOP_WALK_STOP[1])
    cmds.append(c._replace(walk=jnp.asarray(on)))
    inputs.append(i)
    stack = lambda xs: jax.tree.map(lambda *a: jnp.stack(a), *xs)  # noqa: E731
    return stack(cmds), stack(inputs)


# One worker takes the module (pytest-xdist --dist loadgroup): its module-scoped
# compile runs once, not once per worker.
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group('test_walk_sim')]


@pytest.fixture(scope="module")
def mjx_runs(walk_batch, walk_params):
    cmds, inputs = _schedules()
    traces = jax.tree.map(np.asarray, walk_batch(walk_params, cmds, inputs))
    names = list(SCENARIOS) + ["stop_walk_stop"]
    pick = lambda k: jax.tree.map(lambda x: x[k], traces)  # noqa: E731
    cmd = lambda k: jax.tree.map(lambda x: np.asarray(x[k]), cmds)  # noqa: E731
    return {n: (pick(k), cmd(k)) for k, n in enumerate(names)}


def _summary(run, spec):
    trace, cmd = run
    return rollout.summarize(trace, cmd, DT, spec.torso_height_m)


def _check_walk(name, s):
    assert not s["fell"], f"{name}: fell"
    vx, vy, vyaw = SCENARIOS[name]
    if vx:
        assert abs(s["mean_vx"] - vx) <= 0.25 * vx, f"{name}: mean_vx {s['mean_vx']:.3f}"
    else:
        assert abs(s["mean_vx"]) < 0.03, f"{name}: drifted {s['mean_vx']:.3f} m/s"
    if vyaw:
        assert abs(s["mean_vyaw"] - vyaw) <= 0.25 * vyaw, f"{name}: vyaw {s['mean_vyaw']:.3f}"
    else:
        assert s["lateral_drift_m"] < 0.05, f"{name}: lateral drift {s['lateral_drift_m']:.3f} m"
        assert abs(s["mean_vyaw"]) < 0.02, f"{name}: turned at {s['mean_vyaw']:.3f} rad/s"


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_walks_in_mjx(mjx_runs, spec, name):
    _check_walk(name, _summary(mjx_runs[name], spec))


def test_stop_walk_stop_leaves_robot_standing_still(mjx_runs, spec):
    trace, _ = mjx_runs["stop_walk_stop"]
    assert not _summary(mjx_runs["stop_walk_stop"], spec)["fell"]
    ws = trace.ws
    assert np.all(ws[:STOP_WALK_STOP[0]] == walk.STOP)
    assert np.any(ws[STOP_WALK_STOP[0]:STOP_WALK_STOP[1]] == walk.SS)
    assert np.all(ws[-100:] == walk.STOP)
    last = slice(-50, None)  # the final second
    com_speed = np.linalg.norm(np.diff(trace.com[last, :2], axis=0), axis=1) / DT
    assert com_speed.max() < 0.01
    soles = trace.soles[last]
    assert np.abs(soles - soles[:1]).max() < 1e-3                 # feet planted
    assert abs(soles[-1, 0, 0] - soles[-1, 1, 0]) < 0.01            # side by side
    tilt = np.degrees(np.arccos(np.clip(trace.torso_rot[last, 2, 2], -1, 1)))
    assert tilt.max() < 3.0
    assert trace.com[-1, 0] - trace.com[0, 0] > 0.1                 # it did walk


def test_changing_commands_and_p_aux_does_not_recompile(walk_batch, walk_params, mjx_runs):
    cmds, inputs = _schedules()
    cmds = cmds._replace(velocity=cmds.velocity * 0.5)
    inputs = inputs._replace(p_aux=inputs.p_aux + jnp.asarray([0.005, -0.003]))
    trace = walk_batch(walk_params._replace(step_height=jnp.float32(0.02)), cmds, inputs)
    assert np.all(np.asarray(trace.finite))
    assert walk_batch._cache_size() == 1


def test_imu_estimate_tracks_true_tilt_while_walking(mjx_runs):
    """θ_IMU (complementary filter, gyro + accelerometer) against MuJoCo's true orientation."""
    from pushrec_jax.sim import kinematics as kin

    for name in SCENARIOS:
        trace, _ = mjx_runs[name]
        true = np.asarray(kin.matrix_to_rpy(jnp.asarray(trace.torso_rot)))[:, :2]
        err = np.degrees(np.abs(true[:250] - trace.theta_imu[:250]))   # the first 5 s
        assert err.max() < 2.0, (name, err.max(axis=0))


def test_foot_tilt_estimate_tracks_true_support_foot_tilt(mjx_runs):
    """θ_foot (encoders + FK + θ_IMU) against the support foot's true roll and pitch."""
    from pushrec_jax.sim import kinematics as kin

    for name in SCENARIOS:
        trace, _ = mjx_runs[name]
        sup = trace.support
        rot = trace.foot_rot[np.arange(len(sup)), sup]
        true = np.asarray(kin.matrix_to_rpy(jnp.asarray(rot)))[:, :2]
        err = np.degrees(np.abs(true[:250] - trace.theta_foot[:250]))
        assert err.max() < 2.0, (name, err.max(axis=0))


@pytest.mark.parametrize("name", ["forward", "turning", "in_place"])
def test_same_controller_walks_mujoco_c(robot, walk_cfg, walk_params, name):
    cmd, inputs = rollout.constant_schedule(WALK_TICKS, walk.WalkCommand.make(*SCENARIOS[name]))
    trace = rollout.mujoco_rollout(robot, walk_cfg, walk_params, cmd, inputs)
    _check_walk(name, rollout.summarize(trace, jax.tree.map(np.asarray, cmd), DT,
                                        robot.spec.torso_height_m))
