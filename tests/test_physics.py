"""Standing under position control in MuJoCo C and MJX, and the two engines agreeing."""

import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from conftest import CHUNK

from pushrec_jax.sim import physics

STAND_S = 5.0
# The tests on `mjx_chunk` run on one pytest-xdist worker: its program compiles once.
ON_THE_CHUNK = pytest.mark.xdist_group("mjx_chunk")


def _c_rollout(robot, n, impulse=None, push_step=-1):
    m, spec = robot.model, robot.spec
    d = mujoco.MjData(m)
    d.qpos[:] = spec.qpos_stand
    mujoco.mj_forward(m, d)
    qpos, torso, zaxis, soles = [], [], [], []
    for i in range(n):
        physics.mj_step(m, spec, d, spec.q_stand, 1.0, impulse if i == push_step else None)
        qpos.append(d.qpos.copy())
        torso.append(d.xpos[spec.torso_body_id].copy())
        zaxis.append(d.xmat[spec.torso_body_id].reshape(3, 3)[2, 2])
        soles.append(d.site_xpos[spec.sole_site_ids].copy())
    return np.array(qpos), np.array(torso), np.array(zaxis), np.array(soles)


def _assert_stands(torso, zaxis, soles, spec):
    h0 = spec.torso_height_m
    assert np.max(np.abs(torso[:, 2] - h0)) < 0.01, "torso height changed by 1 cm or more"
    tilt_deg = np.degrees(np.arccos(np.clip(zaxis, -1, 1)))
    assert tilt_deg.max() < 2.0, f"torso tilted {tilt_deg.max():.2f} deg"
    slide = np.linalg.norm(soles[:, :, :2] - soles[:1, :, :2], axis=-1)
    assert slide.max() < 0.005, f"feet slid {slide.max() * 1000:.2f} mm"


def test_stands_five_seconds_mujoco_c(robot):
    n = int(round(STAND_S / robot.model.opt.timestep))
    _, torso, zaxis, soles = _c_rollout(robot, n)
    _assert_stands(torso, zaxis, soles, robot.spec)


@pytest.mark.slow
@ON_THE_CHUNK
def test_stands_five_seconds_mjx(robot, mjx_chunk):
    data = physics.mjx_stand_data(robot)
    traces = []
    for _ in range(int(round(STAND_S / robot.model.opt.timestep)) // CHUNK):
        data, trace = mjx_chunk(data, jnp.zeros(2), -1)
        traces.append([np.asarray(t) for t in trace])
    torso = np.concatenate([t[1] for t in traces])
    zaxis = np.concatenate([t[2][:, 2, 2] for t in traces])
    soles = np.concatenate([t[3] for t in traces])
    assert torso.shape[0] == STAND_S / robot.model.opt.timestep
    _assert_stands(torso, zaxis, soles, robot.spec)
    assert mjx_chunk._cache_size() == 1  # called ten times, compiled once


@pytest.mark.slow
@ON_THE_CHUNK
def test_mjx_agrees_with_mujoco_c_over_half_a_second(robot, mjx_chunk):
    """0.5 s with a push at 0.1 s. Tolerance: 0.1 mm on the torso, 1e-3 rad on every joint
    (float32 MJX against float64 C; measured here about 1e-7 on both)."""
    impulse = np.array([0.25, 0.1])
    _, (qx, px, _, _) = mjx_chunk(physics.mjx_stand_data(robot), jnp.asarray(impulse), 50)
    qc, pc, _, _ = _c_rollout(robot, CHUNK, impulse, 50)
    assert np.abs(pc[-1, 0] - pc[0, 0]) > 1e-3  # the push moved the robot: not a trivial match
    np.testing.assert_allclose(np.asarray(px), pc, atol=1e-4)
    np.testing.assert_allclose(np.asarray(qx)[:, 7:], qc[:, 7:], atol=1e-3)


def test_push_changes_momentum_by_the_impulse(robot):
    """J delivered as J/dt over exactly one step: total momentum jumps by J (contacts aside)."""
    m, spec = robot.model, robot.spec
    d = mujoco.MjData(m)
    d.qpos[:] = spec.qpos_stand
    d.qpos[2] += 0.05  # in the air: no contact forces to blur the momentum balance
    mujoco.mj_forward(m, d)
    impulse = np.array([0.3, -0.4])

    def momentum():
        mujoco.mj_forward(m, d)
        mujoco.mj_subtreeVel(m, d)
        return spec.total_mass_kg * d.subtree_linvel[spec.torso_body_id][:2]

    p0 = momentum()
    physics.mj_step(m, spec, d, spec.q_stand, 1.0, impulse)
    gravity_free = momentum() - p0
    np.testing.assert_allclose(gravity_free, impulse, rtol=0.02)
    physics.mj_step(m, spec, d, spec.q_stand, 1.0, None)
    assert np.all(d.xfrc_applied == 0)  # one step only


def test_cpu_linalg_avoids_the_lapack_thread_pool(robot):
    """Batched Cholesky solves reach LAPACK one matrix at a time on the CPU (jaxsetup), and
    give the same numbers as a single solve."""
    import jax
    import jax.numpy as jnp

    from pushrec_jax.sim import robot as robot_lib

    robot_lib.mjx()
    m = jax.random.normal(jax.random.PRNGKey(0), (3, 4, 6))
    a, b = m @ jnp.swapaxes(m, 1, 2), jnp.ones((3, 4))
    one = lambda a, b: jax.scipy.linalg.cho_solve(jax.scipy.linalg.cho_factor(a), b)  # noqa: E731
    solve = jax.jit(jax.vmap(one))
    if jax.default_backend() == "cpu":
        assert "while" in solve.lower(a, b).as_text()
    x = solve(a, b)
    for i in range(3):
        assert jnp.allclose(x[i], jax.jit(one)(a[i], b[i]), atol=1e-5)
