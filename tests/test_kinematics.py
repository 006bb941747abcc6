"""Analytic leg FK/IK against MuJoCo's own kinematics (the reference nobody here wrote)."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from pushrec_jax.sim import kinematics as kin


def _random_leg_angles(rng, n):
    """Joint angles well inside the servo travel, knee bent (away from the straight-leg singularity)."""
    lo = np.array([-0.6, -0.4, -1.2, 0.2, -0.9, -0.5])
    hi = np.array([0.6, 0.4, 0.6, 2.0, 0.9, 0.5])
    return rng.uniform(lo, hi, size=(n, 6))


def test_fk_matches_mujoco(robot):
    m, spec = robot.model, robot.spec
    d = mujoco.MjData(m)
    rng = np.random.default_rng(0)
    fk = jax.jit(kin.leg_fk, static_argnums=())
    for _ in range(20):
        q = np.concatenate([_random_leg_angles(rng, 2).ravel(), rng.uniform(-1, 1, 8)])
        d.qpos[:] = 0
        d.qpos[3] = 1.0  # torso at the world origin, unrotated: world frame = torso frame
        d.qpos[spec.qpos_adr] = q
        mujoco.mj_kinematics(m, d)
        for side in (0, 1):
            p, r = fk(jnp.asarray(q[spec.leg_slice(side)]), spec.leg.hip_pos[side], spec.leg)
            foot_body = m.geom_bodyid[spec.foot_geom_ids[side]]
            np.testing.assert_allclose(p, d.xpos[foot_body], atol=1e-5)
            np.testing.assert_allclose(r, d.xmat[foot_body].reshape(3, 3), atol=1e-5)
            sole = kin.sole_from_ankle(p, r, spec.leg)
            np.testing.assert_allclose(sole, d.site_xpos[spec.sole_site_ids[side]], atol=1e-5)


def test_ik_fk_round_trip(spec):
    rng = np.random.default_rng(1)
    q_all = jnp.asarray(_random_leg_angles(rng, 1000), jnp.float32)
    for side in (0, 1):
        hip = spec.leg.hip_pos[side]
        p, r = kin.leg_fk(q_all, hip, spec.leg)
        # Reachable foot poses of a standing leg: the hip above the ankle in the foot frame.
        up = jnp.einsum("nji,nj->ni", r, hip - p)
        keep = up[:, 2] > 0.3 * jnp.linalg.norm(up, axis=1)
        q, p, r = q_all[keep], p[keep], r[keep]
        assert q.shape[0] > 300
        q_ik = jax.jit(jax.vmap(lambda p, r: kin.leg_ik(p, r, hip, spec.leg)))(p, r)
        p2, r2 = kin.leg_fk(q_ik, hip, spec.leg)
        assert float(jnp.max(jnp.abs(p2 - p))) <= 1e-5
        assert float(jnp.max(jnp.abs(r2 - r))) <= 1e-5
        # Inside the travel the solution is unique: the same angles come back.
        assert float(jnp.max(jnp.abs(q_ik - q))) <= 1e-3


def test_legs_ik_from_sole_pose_reproduces_stand(spec):
    """The standing keyframe's soles, fed to IK, give back the keyframe's leg angles."""
    q_stand = jnp.asarray(spec.q_stand[:12]).reshape(2, 6)
    soles, rpys = [], []
    for side in (0, 1):
        p, r = kin.leg_fk(q_stand[side], spec.leg.hip_pos[side], spec.leg)
        soles.append(kin.sole_from_ankle(p, r, spec.leg))
        rpys.append(kin.matrix_to_rpy(r))
    q = kin.legs_ik(jnp.stack(soles), jnp.stack(rpys), spec.leg)
    np.testing.assert_allclose(q, spec.q_stand[:12], atol=1e-5)


def test_unreachable_targets_are_clamped_not_nan(spec):
    hip = spec.leg.hip_pos[0]
    far = jnp.array([[0.0, 0.05, -1.0], [0.5, 0.5, 0.0], list(hip), [0.0, 0.0, 10.0]])
    r = jnp.broadcast_to(jnp.eye(3), (4, 3, 3))
    q = kin.leg_ik(far, r, hip, spec.leg)
    assert bool(jnp.all(jnp.isfinite(q)))
    # Far below the hip the leg goes straight and points at the target.
    p, _ = kin.leg_fk(q[0], hip, spec.leg)
    assert abs(float(q[0, 3])) < 1e-2
    reach = spec.leg.thigh_m + spec.leg.shank_m
    np.testing.assert_allclose(float(jnp.linalg.norm(p - hip)), reach, rtol=1e-3)


def test_rpy_round_trip():
    rpy = jnp.asarray(np.random.default_rng(2).uniform(-1.2, 1.2, (100, 3)), jnp.float32)
    np.testing.assert_allclose(kin.matrix_to_rpy(kin.rpy_to_matrix(rpy)), rpy, atol=1e-5)
