"""One physics step of the robot under its servos, in MJX and in MuJoCo C.

The servo model (Dynamixel position control): every physics step, each joint gets
    tau = clip(kp * kp_scale * (q_target - q), -tau_max, tau_max)
through a torque actuator, with the motor's back-EMF damping and the gearbox armature in the
MJCF joint (integrated implicitly by MuJoCo). Running the P law here instead of in a MuJoCo
position actuator lets the step strategy lower one leg's gain (`kp_scale`) at run time
without touching the compiled model.

The push: an impulse J (N*s, horizontal) becomes the force J / dt on the torso at its centre
of mass (`xfrc_applied`, which MuJoCo applies at the body's CoM) for exactly one step.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from pushrec_jax.sim import robot as robot_lib
from pushrec_jax.sim.robot import RobotSpec


def servo_torque(spec: RobotSpec, q, q_target, kp_scale):
    """Joint torques (N*m, (..., n)) from the P law; q, q_target in role order (rad)."""
    lo, hi = spec.joint_range[:, 0], spec.joint_range[:, 1]
    err = jnp.clip(q_target, lo, hi) - q  # the servo's travel bounds its goal position
    return jnp.clip(spec.servo_kp * kp_scale * err, -spec.tau_max, spec.tau_max)


def push_xfrc(spec: RobotSpec, nbody: int, impulse_ns, dt_s):
    """`xfrc_applied` (nbody, 6) that delivers the horizontal impulse J (2,) within one step."""
    return jnp.zeros((nbody, 6)).at[spec.torso_body_id, :2].set(jnp.asarray(impulse_ns) / dt_s)


def mjx_step(mjx_model, spec: RobotSpec, data, q_target, kp_scale, impulse_ns=(0.0, 0.0)):
    """One MJX physics step with the servo law; `impulse_ns` (2,) is delivered in this step."""
    q = data.qpos[spec.qpos_adr]
    ctrl = jnp.zeros(mjx_model.nu).at[spec.actuator_ids].set(
        servo_torque(spec, q, q_target, kp_scale))
    xfrc = push_xfrc(spec, mjx_model.nbody, impulse_ns, mjx_model.opt.timestep)
    return robot_lib.mjx().step(mjx_model, data.replace(ctrl=ctrl, xfrc_applied=xfrc))


class Variation(NamedTuple):
    """One trial's randomised physics (domain randomisation), applied to the MJX model, and
    its sensor lag (`sensors.draw_lag`), which the trial's sensor state carries."""

    mass_scale: jnp.ndarray   # (nbody,) link masses and inertias are multiplied by this
    friction: jnp.ndarray     # () sliding friction of the feet and the floor (their max acts)
    kp_scale: jnp.ndarray     # (n,) servo P gain multiplier, role order
    latency_ticks: jnp.ndarray   # () int32, control ticks


def nominal_variation(robot, latency_ticks: int = 0) -> Variation:
    """The model as written: the identity variation (and a fixed lag)."""
    m, spec = robot.model, robot.spec
    return Variation(jnp.ones(m.nbody, jnp.float32),
                     jnp.asarray(m.geom_friction[spec.foot_geom_ids[0], 0], jnp.float32),
                     jnp.ones(spec.n_joints, jnp.float32),
                     jnp.asarray(latency_ticks, jnp.int32))


def draw_variation(robot, cfg, key) -> Variation:
    """A variation from `RandomizeConfig` `cfg` (the world body keeps its zero mass), with
    lag 0 (`env.draw_variation` sets the trial's own)."""
    km, kf, kk = jax.random.split(key, 3)
    m, spec = robot.model, robot.spec
    mass = 1.0 + cfg.mass_frac * jax.random.uniform(km, (m.nbody,), minval=-1.0, maxval=1.0)
    return Variation(mass.astype(jnp.float32),
                     jax.random.uniform(kf, (), minval=cfg.friction[0], maxval=cfg.friction[1]),
                     (1.0 + cfg.kp_frac * jax.random.uniform(kk, (spec.n_joints,), minval=-1.0,
                                                             maxval=1.0)).astype(jnp.float32),
                     jnp.zeros((), jnp.int32))


def vary_model(mjx_model, spec: RobotSpec, var: Variation):
    """The MJX model with `var` applied (traced numbers: vmap over variations)."""
    floor_and_feet = jnp.concatenate([jnp.asarray(spec.floor_geom_ids),
                                      jnp.asarray(spec.foot_geom_ids)])
    return mjx_model.replace(
        body_mass=mjx_model.body_mass * var.mass_scale,
        body_inertia=mjx_model.body_inertia * var.mass_scale[:, None],
        geom_friction=mjx_model.geom_friction.at[floor_and_feet, 0].set(var.friction))


# MuJoCo C's instability warnings: on a NaN, Inf or huge value in qpos, qvel or qacc it
# resets the state to the model's qpos0 (`mj_resetData`) and goes on; a bad ctrl is zeroed.
UNSTABLE_WARNINGS = np.array([int(mujoco.mjtWarning.mjWARN_BADQPOS),
                              int(mujoco.mjtWarning.mjWARN_BADQVEL),
                              int(mujoco.mjtWarning.mjWARN_BADQACC),
                              int(mujoco.mjtWarning.mjWARN_BADCTRL)])
_log_off = False


def mj_log_off() -> None:
    """MuJoCo C's warning messages go nowhere (by default it prints them and appends them to
    MUJOCO_LOG.TXT in the working directory); `mj_step` reports an instability itself. The
    handler is process-wide (`mujoco.set_mju_user_warning`)."""
    global _log_off
    mujoco.set_mju_user_warning(lambda msg: None)
    _log_off = True


def mj_step(model: mujoco.MjModel, spec: RobotSpec, data: mujoco.MjData, q_target,
            kp_scale=1.0, impulse_ns=None) -> bool:
    """The same step in MuJoCo C (NumPy, in place). `impulse_ns` pushes during this step.
    Returns whether the step was unstable: it raised one of `UNSTABLE_WARNINGS` (MuJoCo
    then resets the state: what `data` holds is no longer the trial's), or left a non-finite
    qpos or qvel, or (a reset) did not advance the time. A stable step is untouched by the
    check."""
    if not _log_off:
        mj_log_off()
    q = data.qpos[spec.qpos_adr]
    err = np.clip(q_target, spec.joint_range[:, 0], spec.joint_range[:, 1]) - q
    data.ctrl[spec.actuator_ids] = np.clip(spec.servo_kp * kp_scale * err,
                                           -spec.tau_max, spec.tau_max)
    data.xfrc_applied[:] = 0.0
    if impulse_ns is not None:
        data.xfrc_applied[spec.torso_body_id, :2] = np.asarray(impulse_ns) / model.opt.timestep
    warned = data.warning.number[UNSTABLE_WARNINGS]
    t0 = data.time
    mujoco.mj_step(model, data)
    return bool((data.warning.number[UNSTABLE_WARNINGS] != warned).any()
                or data.time < t0 + 0.5 * model.opt.timestep
                or not (np.isfinite(data.qpos).all() and np.isfinite(data.qvel).all()))


def mjx_stand_data(robot, qpos=None):
    """MJX data at the standing keyframe (or `qpos`), kinematics computed."""
    data = mujoco.MjData(robot.model)
    data.qpos[:] = robot.spec.qpos_stand if qpos is None else qpos
    mujoco.mj_forward(robot.model, data)
    return robot_lib.mjx().put_data(robot.model, data, device=jax.local_devices()[0])


def torso_tilt_rad(xmat):
    """Angle between a body's z axis and the world vertical, from its rotation (..., 3, 3)."""
    return jnp.arccos(jnp.clip(xmat[..., 2, 2], -1.0, 1.0))
