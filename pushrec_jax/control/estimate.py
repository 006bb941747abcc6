"""The state estimate: where the CoM is and where it goes, from the robot's own sensors.

From the leg encoders (FK of `kinematics`, the mass of each segment: `robot.MassModel`) the
whole-body CoM and both sole points in the torso frame; θ_IMU (the complementary filter of
`sensors`, the gyro's integral over short times) levels them. Expressed from each sole in
that foot's frame (x along the foot, y to its left, z up), the CoM is

    c_f = Rz(-ψ_f) R_level (c_torso - sole_f),   R_level = Ry(θ_pitch) Rx(θ_roll),

with ψ_f the foot's yaw in the levelled torso frame. Its velocity ċ is the tick-to-tick
difference of c from the support foot, low-passed with `sensors.com_velocity_tau_s` (the
difference is taken from the same foot, so a change of support does not jump it). The
instantaneous capture point (paper eq. 6, Pratt et al. 2006) is ξ = c + ċ τ, τ = sqrt(z0 / g).

The readings are those the high level gets (with the lag and noise of `sensors`); a planted,
flat support foot is assumed (a foot tipping about an edge reads as a CoM moving). The NumPy
runtime computes the same, tick for tick (`runtime.Controller.estimate`).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from pushrec_jax.sim import kinematics as kin
from pushrec_jax.sim.robot import LegGeometry, MassModel


class EstimateState(NamedTuple):
    c_feet: jnp.ndarray   # (2, 2) the CoM from each sole (that foot's frame) last tick, m
    c_dot: jnp.ndarray    # (2,) the filtered CoM velocity from the support foot, m/s
    ready: jnp.ndarray    # bool: c_feet holds a reading (the first tick has no velocity)


class Estimate(NamedTuple):
    """The state from the support foot, in its frame (m, m/s)."""

    com: jnp.ndarray      # (2,) c: the CoM over the floor from the support sole
    com_dot: jnp.ndarray  # (2,) ċ
    xi: jnp.ndarray       # (2,) ξ = c + ċ τ, the instantaneous capture point
    height: jnp.ndarray   # () the CoM above the support sole


def initial_state() -> EstimateState:
    return EstimateState(jnp.zeros((2, 2), jnp.float32), jnp.zeros(2, jnp.float32),
                         jnp.asarray(False))


def segment_frames(q, hip_pos, geom: LegGeometry):
    """One leg's segment frames (`MassModel`): origins (6, 3) and rotations (6, 3, 3) in the
    torso frame, for leg angles q (6,)."""
    r0 = kin.rot_z(q[0])
    r1 = r0 @ kin.rot_x(q[1])
    r2 = r1 @ kin.rot_y(q[2])
    r3 = r1 @ kin.rot_y(q[2] + q[3])
    r4 = r3 @ kin.rot_y(q[4])
    r5 = r4 @ kin.rot_x(q[5])
    down = jnp.array([0.0, 0.0, -1.0])
    knee = hip_pos + geom.thigh_m * (r2 @ down)
    ankle = knee + geom.shank_m * (r3 @ down)
    origins = jnp.stack([hip_pos, hip_pos, hip_pos, knee, ankle, ankle])
    return origins, jnp.stack([r0, r1, r2, r3, r4, r5])


def com_in_torso(legs, geom: LegGeometry, mass: MassModel):
    """The whole-body CoM (3,) in the torso frame for leg angles `legs` (2, 6)."""
    total = mass.upper_kg * jnp.asarray(mass.upper_com_m)
    kg = mass.upper_kg
    for side in (0, 1):
        o, r = segment_frames(legs[side], jnp.asarray(geom.hip_pos[side]), geom)
        p = o + jnp.einsum("kij,kj->ki", r, jnp.asarray(mass.leg_com_m[side]))
        total = total + jnp.asarray(mass.leg_kg[side]) @ p
        kg = kg + float(mass.leg_kg[side].sum())
    return total / kg


def com_from_feet(theta_imu, legs, geom: LegGeometry, mass: MassModel):
    """(c (2, 2), height (2,)): the CoM from each sole (left, right), in that foot's frame."""
    level = kin.rot_y(theta_imu[1]) @ kin.rot_x(theta_imu[0])
    com = com_in_torso(legs, geom, mass)
    cs, hs = [], []
    for side in (0, 1):
        p_ankle, r_foot = kin.leg_fk(legs[side], jnp.asarray(geom.hip_pos[side]), geom)
        sole = kin.sole_from_ankle(p_ankle, r_foot, geom)
        v = level @ (com - sole)
        r = level @ r_foot
        yaw = jnp.arctan2(r[1, 0], r[0, 0])
        c, s = jnp.cos(yaw), jnp.sin(yaw)
        cs.append(jnp.stack([c * v[0] + s * v[1], -s * v[0] + c * v[1]]))
        hs.append(v[2])
    return jnp.stack(cs), jnp.stack(hs)


def update(state: EstimateState, theta_imu, encoders, support, dt_s, tau_s, velocity_tau_s,
           geom: LegGeometry, mass: MassModel) -> tuple[EstimateState, Estimate]:
    """One tick: the CoM from the feet, its velocity from the support foot, ξ.

    theta_imu (2,) and encoders (n,) as the high level reads them (`sensors.Observation`);
    support 0 left / 1 right; tau_s the LIPM time constant."""
    legs = kin.leg_angles(encoders[:12].reshape(2, 6), geom)
    c_feet, heights = com_from_feet(theta_imu, legs, geom, mass)
    c = c_feet[support]
    raw = jnp.where(state.ready, (c - state.c_feet[support]) / dt_s, 0.0)
    alpha = velocity_tau_s / (velocity_tau_s + dt_s)
    c_dot = jnp.where(state.ready, alpha * state.c_dot + (1.0 - alpha) * raw, 0.0)
    new = EstimateState(c_feet.astype(jnp.float32), c_dot.astype(jnp.float32),
                        jnp.asarray(True))
    return new, Estimate(c, c_dot, c + tau_s * c_dot, heights[support])
