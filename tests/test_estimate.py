"""The state estimate (control/estimate.py): the CoM model is MuJoCo's, the NumPy runtime
computes it tick for tick as JAX does, and along a MuJoCo C walk with a push it follows the
true CoM and its velocity."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from pushrec_jax import config as config_lib
from pushrec_jax.control import estimate, policy
from pushrec_jax.deploy import export, runtime
from pushrec_jax.sim import kinematics as kin
from pushrec_jax.sim import robot as robot_lib


@pytest.mark.parametrize("name", ["darwin_hp", "op3"])
def test_the_mass_model_gives_mujocos_com(name):
    r = robot_lib.load(name)
    m, spec = r.model, r.spec
    assert spec.mass.upper_kg + spec.mass.leg_kg.sum() == pytest.approx(spec.total_mass_kg)
    d = mujoco.MjData(m)
    rng = np.random.default_rng(1)
    for _ in range(4):
        d.qpos[:] = spec.qpos_stand
        d.qpos[:7] = (0, 0, 0, 1, 0, 0, 0)          # the torso frame is the world's
        q = spec.q_stand.copy()
        q[:12] += rng.uniform(-0.4, 0.4, 12)
        d.qpos[spec.qpos_adr] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        legs = kin.leg_angles(jnp.asarray(q[:12]).reshape(2, 6), spec.leg)
        com = estimate.com_in_torso(legs, spec.leg, spec.mass)
        np.testing.assert_allclose(com, d.subtree_com[spec.torso_body_id], atol=1e-6)


def _controller(robot, tmp_path, cfg):
    path = export.save(tmp_path / "p.npz", cfg, robot, policy.default_table(cfg.table))
    return runtime.Controller.load(path, robot)


def test_the_runtime_estimates_as_jax_does_tick_for_tick(robot, tmp_path):
    cfg = config_lib.Config()
    spec, ctl = robot.spec, _controller(robot, tmp_path, cfg)
    assert ctl.estimates
    tau, dt, vt = ctl.tau_s, 0.02, cfg.sensors.com_velocity_tau_s
    upd = jax.jit(lambda st, th, enc, sup: estimate.update(st, th, enc, sup, dt, tau, vt,
                                                           spec.leg, spec.mass))
    st = estimate.initial_state()
    rng = np.random.default_rng(0)
    q = spec.q_stand.copy()
    for k in range(60):
        q[:12] += rng.normal(0, 0.02, 12)
        theta = rng.normal(0, 0.05, 2)
        sup = (k // 7) % 2                       # the support changes every 7 ticks
        st, e = upd(st, jnp.asarray(theta, jnp.float32), jnp.asarray(q, jnp.float32), sup)
        c, c_dot, xi = ctl.estimate(theta, q, sup, dt)
        np.testing.assert_allclose(c, e.com, atol=2e-6)
        np.testing.assert_allclose(c_dot, e.com_dot, atol=5e-5)
        np.testing.assert_allclose(xi, e.xi, atol=5e-5)


def test_an_export_before_version_8_gives_no_estimate(robot, tmp_path):
    cfg = config_lib.Config()
    path = export.save(tmp_path / "p.npz", cfg, robot, policy.default_table(cfg.table))
    with np.load(path) as z:
        raw = {k: z[k] for k in z.files}
    old = {k: v for k, v in raw.items() if not k.startswith("com_")}
    old["schema_version"] = np.asarray(7, np.int32)
    np.savez(tmp_path / "v7.npz", **old)
    ctl = runtime.Controller.load(tmp_path / "v7.npz", robot)
    assert not ctl.estimates
    out = ctl.step(np.zeros(3), np.array([0, 0, 9.81]), spec_q(robot), runtime.WalkPhase(0, 0,
                                                                                        False))
    assert out.xi is None and out.com is None
    part = dict(raw)
    del part["com_leg_com_m"]
    np.savez(tmp_path / "part.npz", **part)
    with pytest.raises(export.ExportError, match="missing field .com_leg_com_m."):
        export.load(tmp_path / "part.npz")
    bad = dict(raw, com_upper_kg=np.asarray(-1.0))
    np.savez(tmp_path / "bad.npz", **bad)
    with pytest.raises(export.ExportError, match="'com_upper_kg' must be > 0"):
        export.load(tmp_path / "bad.npz")


def spec_q(robot):
    return robot.spec.q_stand.copy()


@pytest.mark.slow
def test_along_a_pushed_walk_in_mujoco_c_it_follows_the_truth(tmp_path):
    """Walking forward with the hand-tuned table, pushed 1 N s at 60 deg: the runtime's
    estimate (through `runtime.Controller.step`, the readings as the robot has them) against
    MuJoCo C's CoM and its velocity from the support sole."""
    from pushrec_jax.eval import live
    cfg = config_lib.Config()
    cfg = dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, dt_s=0.002))
    robot = robot_lib.load(cfg.robot, dt_s=0.002)
    spec = robot.spec
    r = live.LiveRobot(cfg, robot, live.tables(cfg, robot), "default", reset_after_s=5)
    r.apply(live.Action("walk", (0.12, 0.0)))
    errs, v_errs = [], []
    for k in range(200):
        if k == 120:
            r.push(1.0, 60)
        r.tick()
        if k < 60:       # settling on the bare walk, then the table
            continue
        out = r._r
        sup = int(r._out.support)
        d = r.data
        mujoco.mj_subtreeVel(r.model, d)
        t, site = spec.torso_body_id, spec.sole_site_ids[sup]
        rot = d.site_xmat[site].reshape(3, 3)
        yaw = math.atan2(rot[1, 0], rot[0, 0])
        rz = np.array([[math.cos(yaw), math.sin(yaw)], [-math.sin(yaw), math.cos(yaw)]])
        errs.append(out.com - rz @ (d.subtree_com[t] - d.site_xpos[site])[:2])
        v_errs.append(out.com_dot - rz @ d.subtree_linvel[t, :2])
    assert r.fell_at is None
    rms = np.sqrt(np.mean(np.square(errs), 0))
    v_rms = np.sqrt(np.mean(np.square(v_errs), 0))
    assert np.all(rms < 0.008), rms            # measured: 6.2 and 4.6 mm
    assert np.all(v_rms < 0.08), v_rms         # measured: 4.9 and 5.4 cm/s
