"""The periodic LIPM walk (paper Sec. III.A): footsteps, ZMP, torso, swing foot, IK.

Each step lasts t_step. Its ZMP is piecewise linear (`lipm.StepZmp`): from the body point at
the step's start to the support foot over DS1, held there over SS, on to the next body point
over DS2; the body point follows the analytic LIPM solution with both endpoint constraints
(`lipm.solve_torso`). Footsteps are planned at each step's start from the current
omnidirectional velocity command, so the walk is generated in real time.

Walk state WS, exactly as the paper defines it (eq. 7):
  STOP  double support, CoM and ZMP on the middle point of the two feet
  DS1   double support, ZMP and CoM moving toward the support foot  (ph < ph1)
  SS    single support, ZMP in the support foot                      (ph1 <= ph < ph2)
  DS2   double support, ZMP and CoM moving back to the middle        (ph >= ph2)

The recovery controllers act through `WalkInputs`: the auxiliary ZMP p_aux (eq. 1), an
override of the next footstep (the capture step, also from STOP), a forced swing leg, the
swing leg's servo gain, hip joint offsets (θ_target of the hip strategy) and torso / foot
orientation corrections. `WalkInputs.zero()` is the bare walk.

One tick (`walk_step`) runs the paper's steps in order: the command clamped to the limits;
the step boundary, where the swing foot lands and the next step is planned by a landing rule
(`plan_landing` unless another is passed in); a capture step retargeted under way; the body
point and the reference ZMP from the LIPM; the ankle strategy's p_aux; WS; the swing foot's
path; the joint targets (IK of both soles, servo-sag offsets, hip strategy, gyro stabiliser,
arms).

Frames: the walk frame is the walk's own odometry on the floor (x forward, y left at start);
the body point is the LIPM variable; the torso origin sits at body point + the standing
offset read from the model, `body_height` above the floor. Everything is pure JAX on
fixed-shape arrays, so one compiled tick serves any command, p_aux or parameter value.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from pushrec_jax import config as config_lib
from pushrec_jax.config import DS1, DS2, SS, STOP, WS_NAMES, WalkConfig  # noqa: F401  (walk.WS_NAMES)
from pushrec_jax.control import lipm
from pushrec_jax.sim import kinematics as kin
from pushrec_jax.sim.robot import LegGeometry, RobotSpec
from pushrec_jax.sim.sensors import Observation

LEFT, RIGHT = 0, 1


class WalkParams(NamedTuple):
    """Numbers of the walk, all traced (a sweep over them does not recompile)."""

    t_step: jnp.ndarray
    capture_t_step: jnp.ndarray  # duration of a capture (overridden) step
    ph1: jnp.ndarray
    ph2: jnp.ndarray
    step_height: jnp.ndarray
    body_height: jnp.ndarray
    tau: jnp.ndarray
    foot_y: jnp.ndarray
    support: jnp.ndarray        # (2,) ZMP point in the support foot: ahead, toward the midline
    body_tilt: jnp.ndarray
    hip_roll_comp: jnp.ndarray
    gyro_gains: jnp.ndarray     # (4,) ankle pitch, ankle roll, hip pitch, hip roll
    swing_level: jnp.ndarray    # (2,) share of θ_IMU (roll, pitch) the swing foot levels out in SS
    v_lo: jnp.ndarray           # (3,) command limits vx, vy, vyaw
    v_hi: jnp.ndarray
    aux_limit: jnp.ndarray
    capture_reach: jnp.ndarray  # (3,) capture step: max |dx|, min and max width from support
    crossover: jnp.ndarray      # bool: a capture step may cross the support foot
    crossover_reach: jnp.ndarray  # (2,) a crossover's max width past the support sole's
                                  # centre line and its least |dx| (clear of the sole)
    aux_omega: jnp.ndarray      # rad/s
    torso_offset: jnp.ndarray   # (2,) torso origin from the body point, standing (torso frame)
    q_upper: jnp.ndarray        # (n - 12,) arm and head targets (standing pose)
    arm_axes: jnp.ndarray       # (n - 12, 2) each's share of the arm offset (pitch, roll out)
    leg: LegGeometry            # hip points and link lengths (from the model)
    compliance: jnp.ndarray     # g / servo gain (m/s^2 per N*m/rad) times the compensation
    total_mass: jnp.ndarray     # kg
    distal_mass: jnp.ndarray    # (6,) mass hanging below each leg joint, kg
    com_offset: jnp.ndarray     # (2,) standing CoM ahead of / beside the body point, m
    foot_edges: jnp.ndarray     # (2, 4) each sole box from its sole point: heel x, toe x,
                                # right edge y, left edge y (foot frame)
    foot_center_y: jnp.ndarray  # (2,) each sole box's centre beside its sole point (y left)


def walk_params(cfg: WalkConfig, spec: RobotSpec) -> WalkParams:
    """Resolve `cfg` against the robot: the scaled defaults left at `None` become
    DARwIn-HP's scaled to it (`config.resolved`), the others come from the standing
    keyframe."""
    cfg.validate()
    cfg = config_lib.resolved_section(cfg, "walk", spec.scale)
    # Standing sole points relative to the torso origin, by FK of the stand pose.
    q = kin.leg_angles(np.asarray(spec.q_stand[:12]).reshape(2, 6), spec.leg)
    soles = np.stack([np.asarray(kin.sole_from_ankle(*kin.leg_fk(jnp.asarray(q[side]),
                                                                 spec.leg.hip_pos[side],
                                                                 spec.leg), spec.leg))
                      for side in (LEFT, RIGHT)])
    feet = spec.feet
    f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    return WalkParams(
        t_step=f32(cfg.t_step_s),
        capture_t_step=f32(cfg.t_step_s if cfg.capture_t_step_s is None
                           else cfg.capture_t_step_s),
        ph1=f32(cfg.ph1),
        ph2=f32(cfg.ph2),
        step_height=f32(cfg.step_height_m),
        body_height=f32(spec.torso_height_m if cfg.body_height_m is None
                        else cfg.body_height_m),
        tau=f32(lipm.tau_from_height(spec.com_height_m) if cfg.tau_s is None else cfg.tau_s),
        foot_y=f32(0.5 * (soles[LEFT, 1] - soles[RIGHT, 1]) if cfg.foot_y_m is None
                   else cfg.foot_y_m),
        support=f32([cfg.support_x_m, cfg.support_y_m]),
        body_tilt=f32(cfg.body_tilt_rad),
        hip_roll_comp=f32(cfg.hip_roll_comp_rad),
        gyro_gains=f32(cfg.gyro_gains),
        swing_level=f32(cfg.swing_level),
        v_lo=f32([cfg.vx_limits[0], cfg.vy_limits[0], cfg.vyaw_limits[0]]),
        v_hi=f32([cfg.vx_limits[1], cfg.vy_limits[1], cfg.vyaw_limits[1]]),
        aux_limit=f32(cfg.aux_limit_m),
        capture_reach=f32([cfg.capture_max_step_m, cfg.capture_min_width_m,
                           cfg.capture_max_width_m]),
        crossover=jnp.asarray(cfg.crossover),
        crossover_reach=f32([cfg.crossover_max_width_m, cfg.crossover_clear_m]),
        aux_omega=f32(2 * np.pi * cfg.aux_return_hz),
        torso_offset=f32(-soles[:, :2].mean(axis=0) - np.array([cfg.foot_x_m, 0.0])),
        q_upper=f32(spec.q_stand[12:]),
        compliance=f32(cfg.compliance_comp * 9.81 / spec.servo_kp),
        total_mass=f32(spec.total_mass_kg),
        distal_mass=f32(spec.leg_distal_mass_kg),
        com_offset=f32(spec.com_xy_m - soles[:, :2].mean(axis=0)),
        foot_edges=f32(np.stack([feet.center_m[:, 0] - 0.5 * feet.size_m[:, 0],
                                 feet.center_m[:, 0] + 0.5 * feet.size_m[:, 0],
                                 feet.center_m[:, 1] - 0.5 * feet.size_m[:, 1],
                                 feet.center_m[:, 1] + 0.5 * feet.size_m[:, 1]], -1)),
        foot_center_y=f32(feet.center_m[:, 1]),
        arm_axes=f32(spec.arm_offset_axes),
        leg=LegGeometry(*(f32(x) for x in spec.leg)),
    )


class WalkCommand(NamedTuple):
    """What the user asks for: velocity (3,) = (vx m/s, vy m/s, vyaw rad/s) and walk (0/1)."""

    velocity: jnp.ndarray
    walk: jnp.ndarray

    @staticmethod
    def make(vx=0.0, vy=0.0, vyaw=0.0, walk=True) -> "WalkCommand":
        return WalkCommand(jnp.asarray([vx, vy, vyaw], jnp.float32), jnp.asarray(walk, bool))


class WalkInputs(NamedTuple):
    """What the recovery controllers feed the walk every tick (zeros: the bare walk)."""

    p_aux: jnp.ndarray           # (2,) auxiliary ZMP, body frame (sagittal, lateral), m
    step_override: jnp.ndarray   # bool: the next step goes to the override target
    step_target: jnp.ndarray     # (2,) override landing point from the body point, body frame
                                 # (the capture point x_capture; the feet keep their spacing)
    swing_leg: jnp.ndarray       # int: -1 walk's choice, 0 left, 1 right
    swing_kp_scale: jnp.ndarray  # servo gain scale of the swing leg during an override step
    hip_offset: jnp.ndarray      # (2,) added to both hip joints (pitch, roll), rad
    torso_rpy: jnp.ndarray       # (3,) torso orientation correction, rad
    foot_rpy: jnp.ndarray        # (2, 3) foot orientation corrections (walk frame), rad
    swing_level: jnp.ndarray     # (2,) share of θ_IMU (roll, pitch) to level the swing foot by
    arm_offset: jnp.ndarray      # (2,) added to both shoulders: pitch, roll (outward +), rad
    step_update: jnp.ndarray     # bool: re-aim the override step under way at step_target
    step_from_sole: jnp.ndarray  # bool: step_target is from the support sole, its frame
                                 # (recovery.step_mode = "state"), not from the body point
    step_t: jnp.ndarray          # the override step's duration, s (0: walk.capture_t_step_s)
    step_keep_body: jnp.ndarray  # bool: a re-aim (step_update) moves the swing foot only;
                                 # the body point keeps its plan
    reaim_until: jnp.ndarray     # a re-aim is taken while the swing is below this share of
                                 # its way (1: until DS2)

    @staticmethod
    def zero() -> "WalkInputs":
        z = lambda *s: jnp.zeros(s, jnp.float32)  # noqa: E731
        return WalkInputs(z(2), jnp.asarray(False), z(2), jnp.asarray(-1, jnp.int32),
                          jnp.asarray(1.0, jnp.float32), z(2), z(3), z(2, 3), z(2), z(2),
                          jnp.asarray(False), jnp.asarray(False), z(), jnp.asarray(False),
                          jnp.asarray(1.0, jnp.float32))


class WalkState(NamedTuple):
    """Everything the walk carries from tick to tick."""

    active: jnp.ndarray        # bool: stepping (False: STOP)
    closing: jnp.ndarray       # bool: this step brings the feet together, then STOP
    overridden: jnp.ndarray    # bool: this step goes to an override target
    swing_kp: jnp.ndarray      # servo gain scale of this step's swing leg in SS
    t: jnp.ndarray             # time into the current step, s
    t_step: jnp.ndarray        # the current step's duration, s (a capture step's may be shorter)
    support: jnp.ndarray       # int: support leg of the current step
    feet: jnp.ndarray          # (2, 3) foot poses (x, y, yaw) at the step's start, walk frame
    swing_end: jnp.ndarray     # (3,) where the swing foot lands
    torso_start: jnp.ndarray   # (3,) body point and yaw at the step's start
    torso_end: jnp.ndarray     # (3,)
    zmp: lipm.StepZmp          # the step's ZMP (x, y channels)
    coeffs: lipm.TorsoCoeffs
    velocity: jnp.ndarray      # (3,) the clamped command in force
    aux_disp: jnp.ndarray      # (2,) torso displacement produced by p_aux, walk frame
    aux_vel: jnp.ndarray       # (2,)


class WalkOutput(NamedTuple):
    q_target: jnp.ndarray      # (n,) joint position targets, role order (the model's angles)
    kp_scale: jnp.ndarray      # (n,) servo gain scales
    ws: jnp.ndarray            # int walk state (STOP, DS1, SS, DS2)
    ph: jnp.ndarray            # step phase in [0, 1)
    support: jnp.ndarray       # support leg (0 left, 1 right)
    zmp: jnp.ndarray           # (2,) reference ZMP p_ref + p_aux, walk frame
    body: jnp.ndarray          # (3,) body point and yaw, walk frame
    feet: jnp.ndarray          # (2, 3) current foot poses, walk frame
    swing_end: jnp.ndarray     # (3,) planned landing pose of the swing foot
    clamped: jnp.ndarray       # bool: the command exceeded the limits and was clamped


def _rot2(yaw):
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    return jnp.array([[c, -s], [s, c]])


def pose_global(rel, base):
    """Pose `rel` (x, y, yaw) given in the frame of `base`, expressed in the base's frame."""
    xy = base[:2] + _rot2(base[2]) @ rel[:2]
    return jnp.concatenate([xy, base[2:] + rel[2:]])


def _mid(a, b):
    return jnp.concatenate([(a[:2] + b[:2]) / 2, (a[2:] + b[2:]) / 2])


# --- footstep planning ------------------------------------------------------------------

def plan_landing(p: WalkParams, feet, body, support, velocity, inputs: WalkInputs,
                 use_override):
    """The walk's landing rule: where a step's swing foot lands (paper Sec. III.A) and, for
    a capture step, the landing at the capture point (eq. 6).

    feet (2, 3): foot poses (x m, y m, yaw rad) at the step's start; body (3,): the body
    point and yaw there; support: the support leg; velocity (3,): the command planned for
    (vx m/s, vy m/s, vyaw rad/s); use_override: land at the capture point instead, the body
    point + `inputs.step_target` (m, body frame), or with `inputs.step_from_sole` the
    support sole + `inputs.step_target` (m, that foot's frame). Returns, walk frame: the
    swing foot's landing pose (3,), the body point's end pose (3,) (the feet's midpoint
    after the step) and the ZMP point in the support foot (2,, m). `walk_step` takes any
    function of this signature as its `landing` (a `LandingRule`).
    """
    u_sup = feet[support]
    swing_left = support == RIGHT
    side = jnp.where(swing_left, 1.0, -1.0)
    dt = p.t_step
    # Sideways and turning steps open with the leading leg and close with the other, so the
    # feet never cross; forward steps advance one stride per step.
    lead = jnp.sign(velocity[1:]) == side
    lateral = jnp.where(lead[0], 2 * velocity[1] * dt, 0.0)
    yaw = jnp.where(lead[1], 2 * velocity[2] * dt, 0.0)
    rel = jnp.stack([velocity[0] * dt, side * 2 * p.foot_y + lateral, yaw])
    swing_end = pose_global(rel, u_sup)
    # A capture step lands at the body point + x_capture, beside it by the stance half-width
    # (or, `step_from_sole`, at step_target from the support sole in its frame), kept within
    # reach of the support foot and never across it.
    capture = body[:2] + _rot2(body[2]) @ (inputs.step_target + jnp.stack([0.0, side * p.foot_y]))
    rel_c = jnp.where(inputs.step_from_sole, inputs.step_target,
                      _rot2(u_sup[2]).T @ (capture - u_sup[:2]))
    # Past the support sole's far edge, a crossover (walk.crossover).
    far = jnp.where(swing_left, p.foot_edges[support, 2], p.foot_edges[support, 3])
    rel_c = jnp.where(p.crossover & (side * rel_c[1] < side * far),
                      crossover_landing(p, rel_c, side),
                      jnp.stack([jnp.clip(rel_c[0], -p.capture_reach[0], p.capture_reach[0]),
                                 side * jnp.clip(side * rel_c[1], p.capture_reach[1],
                                                 p.capture_reach[2])]))
    swing_end = jnp.where(use_override, jnp.concatenate([u_sup[:2] + _rot2(u_sup[2]) @ rel_c,
                                                        u_sup[2:]]), swing_end)
    new_feet = jnp.where(swing_left, jnp.stack([swing_end, u_sup]), jnp.stack([u_sup, swing_end]))
    torso_end = _mid(new_feet[LEFT], new_feet[RIGHT])
    # The ZMP point in the support foot: `support` from its sole point, the sole box's
    # centre laterally (an outboard foot's ZMP sits under the middle of the foot).
    zmp_point = u_sup[:2] + _rot2(u_sup[2]) @ (p.support * jnp.stack([1.0, -side])
                                               + jnp.stack([0.0, p.foot_center_y[support]]))
    return swing_end, torso_end, zmp_point


def crossover_landing(p: WalkParams, rel, side):
    """A crossover's landing (2,) from the support sole (its frame), for an aim `rel` past
    the sole's far edge (side +1 for a left swing foot): at most `crossover_max_width_m`
    past its centre line, and ahead of the sole by at least `crossover_clear_m` (behind it
    for an aim more than half that behind), within the capture step's reach."""
    ahead = jnp.where(rel[0] < -0.5 * p.crossover_reach[1], -1.0, 1.0)
    dx = jnp.clip(jnp.abs(rel[0]), jnp.minimum(p.crossover_reach[1], p.capture_reach[0]),
                  p.capture_reach[0])
    return jnp.stack([ahead * dx, side * jnp.maximum(side * rel[1], -p.crossover_reach[0])])


def crossing(start, end, support_pose):
    """Whether a swing from `start` to `end` (poses, walk frame) crosses the support foot
    at `support_pose`: the two lie on opposite sides of it, in its frame."""
    r = _rot2(support_pose[2]).T
    y0 = (r @ (start[:2] - support_pose[:2]))[1]
    y1 = (r @ (end[:2] - support_pose[:2]))[1]
    return y0 * y1 < 0.0


LandingRule = Callable[..., tuple]
"""(p, feet, body, support, velocity, inputs, use_override) -> (swing_end, torso_end,
zmp_point), as `plan_landing`."""


def _plan_step(p: WalkParams, feet, body, support, velocity, inputs, use_override, t_step,
               landing: LandingRule):
    """A new step of `t_step` s from its start: landing, body end pose, the step's ZMP and
    LIPM solution (`lipm.step_from_phases`, `lipm.solve_torso`)."""
    swing_end, torso_end, zmp_point = landing(p, feet, body, support, velocity, inputs,
                                              use_override)
    step = lipm.step_from_phases(body[:2], zmp_point, torso_end[:2], t_step, p.ph1, p.ph2)
    return swing_end, torso_end, step, lipm.solve_torso(step, p.tau)


def initial_state(p: WalkParams) -> WalkState:
    """STOP on the standing pose: feet at ±foot_y, body point at the walk frame's origin."""
    feet = jnp.array([[0.0, 1.0, 0.0], [0.0, -1.0, 0.0]]) * jnp.array([1.0, p.foot_y, 1.0])
    body = jnp.zeros(3)
    z2 = jnp.zeros(2)
    step = lipm.step_from_phases(z2, z2, z2, p.t_step, p.ph1, p.ph2)
    return WalkState(
        active=jnp.asarray(False), closing=jnp.asarray(False), overridden=jnp.asarray(False),
        swing_kp=jnp.float32(1.0),
        t=jnp.float32(0.0), t_step=p.t_step, support=jnp.asarray(RIGHT, jnp.int32),
        feet=feet,
        swing_end=feet[LEFT], torso_start=body, torso_end=body, zmp=step,
        coeffs=lipm.solve_torso(step, p.tau), velocity=jnp.zeros(3),
        aux_disp=z2, aux_vel=z2)


def _smooth(s):
    """0 -> 1 with zero slope at both ends."""
    return 0.5 * (1.0 - jnp.cos(jnp.pi * s))


# --- one tick of the walk ---------------------------------------------------------------

def walk_step(p: WalkParams, state: WalkState, command: WalkCommand, inputs: WalkInputs,
              obs: Observation | None, dt_s, landing: LandingRule = plan_landing
              ) -> tuple[WalkState, WalkOutput]:
    """Advance the walk by one control tick of `dt_s` s and return the joint targets.

    `obs` (θ_IMU, θ_gyro, encoders) feeds foot levelling and the gyro stabiliser; None runs
    the walk open loop. `landing` places every footstep (default `plan_landing`).
    """
    if obs is None:
        obs = Observation(jnp.zeros(2), jnp.zeros(2), jnp.zeros(2), None)
    velocity, clamped = clamp_command(p, command)
    s, start = _next_step(p, state, command, inputs, velocity, dt_s, landing)
    s = _retarget(p, s, inputs, start, landing)
    body, zmp_ref, ph = _body_point(p, s)
    s, body, p_aux = _ankle_strategy(p, s, body, inputs, dt_s)
    ws = walk_state_of(p, s.active, ph)
    swing = 1 - s.support
    feet_now, feet_z = _swing_foot(p, s, swing, ph)
    weight = _weight_shares(p, ws, ph, s.support)
    q_target = _joint_targets(p, body, feet_now, feet_z, inputs, obs, ws, s.support, weight)
    kp_scale = _kp_scales(p, ws, swing, s.swing_kp)
    out = WalkOutput(q_target, kp_scale, ws, ph, s.support, zmp_ref + p_aux, body, feet_now,
                     s.swing_end, clamped)
    return s, out


def clamp_command(p: WalkParams, command: WalkCommand):
    """The velocity in force (3,: vx m/s, vy m/s, vyaw rad/s): the command clipped to the
    walk's limits, a NaN one stopped; and whether it differed from the command (bool)."""
    asked = jnp.nan_to_num(command.velocity, nan=0.0)
    velocity = jnp.clip(asked, p.v_lo, p.v_hi)
    clamped = jnp.any(velocity != command.velocity)
    return velocity, clamped


def _next_step(p: WalkParams, state: WalkState, command: WalkCommand, inputs: WalkInputs,
               velocity, dt_s, landing: LandingRule):
    """The step boundary, `dt_s` s on: the swing foot lands when its step ends; then the
    walk stops (after a closing step with no walk asked) or plans the next step (its support
    leg, duration in s, landing and LIPM solution). Returns the state and whether a step
    starts at this tick (bool)."""
    walk = command.walk
    override = inputs.step_override
    t = state.t + dt_s
    ended = state.active & (t >= state.t_step)
    landed = jnp.where(state.support == RIGHT, jnp.stack([state.swing_end, state.feet[RIGHT]]),
                       jnp.stack([state.feet[LEFT], state.swing_end]))
    feet = jnp.where(ended, landed, state.feet)
    body_now = jnp.where(ended, state.torso_end, state.torso_start)
    stop_now = ended & ~walk & ~override & state.closing
    start = (ended & ~stop_now) | (~state.active & (walk | override))
    from_stop = ~state.active
    support = _next_support(state, inputs, velocity, from_stop)
    # The first step from STOP and a closing step go nowhere: they shift the weight or bring
    # the feet together. An override step from STOP moves only by its target.
    v_plan = jnp.where(from_stop | ~walk, 0.0, velocity)
    # A capture step may be quicker than the walk's (walk.capture_t_step_s): the capture
    # point runs away as e^{t/τ}, so every 0.05 s less before touchdown is 25 % less to cover.
    # The recovery may set it per step (`inputs.step_t`, recovery.step_mode = "state").
    t_capture = jnp.where(inputs.step_t > 0.0, inputs.step_t, p.capture_t_step)
    t_step_new = jnp.where(override, t_capture, p.t_step)
    plan = _plan_step(p, feet, body_now, support, v_plan, inputs, override, t_step_new, landing)
    keep = lambda new, old: jnp.where(start, new, old)  # noqa: E731
    new_state = WalkState(
        active=(state.active & ~stop_now) | start,
        closing=keep(~walk & ~override, state.closing),
        overridden=keep(override, state.overridden),
        swing_kp=keep(jnp.where(override, inputs.swing_kp_scale, 1.0), state.swing_kp),
        t=jnp.where(start, jnp.where(ended, t - state.t_step, 0.0), jnp.where(ended, 0.0, t)),
        t_step=keep(t_step_new, state.t_step),
        support=keep(support, state.support),
        feet=feet,
        swing_end=keep(plan[0], state.swing_end),
        torso_start=keep(body_now, jnp.where(stop_now, state.torso_end, state.torso_start)),
        # (At a stop the end pose stays: XLA folds this select of torso_end with itself.)
        torso_end=keep(plan[1], jnp.where(stop_now, state.torso_end, state.torso_end)),
        zmp=lipm.StepZmp(*[keep(a, b) for a, b in zip(plan[2], state.zmp)]),
        coeffs=lipm.TorsoCoeffs(*[keep(a, b) for a, b in zip(plan[3], state.coeffs)]),
        velocity=velocity,
        aux_disp=state.aux_disp, aux_vel=state.aux_vel,
    )
    return new_state, start


def _next_support(state: WalkState, inputs: WalkInputs, velocity, from_stop):
    """The next step's support leg (int32): the other leg of a forced swing leg
    (`inputs.swing_leg`, a capture step's); from STOP the leg away from a sideways command
    (the right one for vy > 0: the left foot leads); else the legs alternate."""
    forced = inputs.step_override & (inputs.swing_leg >= 0)
    return jnp.where(forced, 1 - inputs.swing_leg,
                     jnp.where(from_stop, jnp.where(velocity[1] > 0, RIGHT, LEFT)
                               .astype(jnp.int32), 1 - state.support)).astype(jnp.int32)


def _retarget(p: WalkParams, s: WalkState, inputs: WalkInputs, start, landing: LandingRule
              ) -> WalkState:
    """A capture step arriving before the swing foot has landed retargets it at once (the
    support foot, the pivot, stays down), as does a re-aimed capture step under way
    (`step_update`); the body point re-plans its LIPM solution from where it is now."""
    override = inputs.step_override
    ph_now = s.t / s.t_step
    sigma = jnp.clip((ph_now - p.ph1) / (p.ph2 - p.ph1), 0.0, 1.0)   # the swing's share
    reaim = inputs.step_update & s.overridden & (sigma < inputs.reaim_until)
    retarget = (((override & ~s.overridden) | reaim)
                & s.active & ~start & (ph_now < p.ph2)
                & ((inputs.swing_leg < 0) | (inputs.swing_leg == 1 - s.support)))
    x_now, _, _ = lipm.torso_at(s.t, s.zmp, s.coeffs, p.tau)
    yaw_now = s.torso_start[2] + (s.torso_end[2] - s.torso_start[2]) * ph_now
    swing_r, torso_end_r, _ = landing(p, s.feet, jnp.concatenate([x_now, yaw_now[None]]),
                                      s.support, jnp.zeros(3), inputs, True)
    zmp_r = s.zmp._replace(x1=torso_end_r[:2])
    coeffs_r = lipm.solve_torso(zmp_r, p.tau, t_start=s.t, x_start=x_now)
    re = lambda new, old: jnp.where(retarget, new, old)  # noqa: E731
    # A re-aim with `step_keep_body` leaves the body point's plan as it was.
    body = retarget & ~(inputs.step_keep_body & inputs.step_update & s.overridden)
    rb = lambda new, old: jnp.where(body, new, old)  # noqa: E731
    return s._replace(
        overridden=s.overridden | retarget,
        swing_kp=re(inputs.swing_kp_scale, s.swing_kp),
        closing=s.closing & ~retarget,
        swing_end=re(swing_r, s.swing_end),
        torso_end=rb(torso_end_r, s.torso_end),
        zmp=lipm.StepZmp(*[rb(a, b) for a, b in zip(zmp_r, s.zmp)]),
        coeffs=lipm.TorsoCoeffs(*[rb(a, b) for a, b in zip(coeffs_r, s.coeffs)]))


def plan_reference(p: WalkParams, s: WalkState):
    """What the walk's plan expects, from each sole in that foot's frame (planned poses, the
    swing foot's at its landing):
    its capture point ξ_plan (2, 2) = the planned CoM (the body point + the standing CoM
    offset) + τ × the body point's velocity, and the other foot's own next landing (2, 2)
    (one stride of the command ahead, the stance width beside; standing: beside). The
    state step mode's `xi_reference = "plan"` lands at the latter + (ξ − ξ_plan)."""
    t_in = jnp.where(s.active, s.t, 0.0)
    _, v, _ = lipm.torso_at(t_in, s.zmp, s.coeffs, p.tau)
    body, _, _ = _body_point(p, s)
    v = jnp.where(s.active, v, 0.0)
    com = body[:2] + _rot2(body[2]) @ p.com_offset
    xi_walk = com + p.tau * v
    stride = jnp.where(s.active, s.velocity[0] * p.t_step, 0.0)
    # Where each sole is planned to be once down: the swing foot at its landing (in DS2 it
    # is the pivot).
    swing = 1 - s.support
    feet = s.feet.at[swing].set(jnp.where(s.active, s.swing_end, s.feet[swing]))
    xi, landing = [], []
    for f in (LEFT, RIGHT):
        rot = _rot2(feet[f, 2]).T
        xi.append(rot @ (xi_walk - feet[f, :2]))
        side = 1.0 if f == RIGHT else -1.0        # the other foot is to the left of the right
        landing.append(jnp.stack([stride, side * 2.0 * p.foot_y]))
    return jnp.stack(xi), jnp.stack(landing)


def _body_point(p: WalkParams, s: WalkState):
    """The body point and yaw (3,: m, m, rad, walk frame) and the reference ZMP p_ref (2,, m)
    at this tick: the step's LIPM solution while stepping, the feet's midpoint in STOP; and
    the step's phase ph in [0, 1) (0 in STOP)."""
    t_in = jnp.where(s.active, s.t, 0.0)
    ph = t_in / s.t_step
    x_lipm, _, _ = lipm.torso_at(t_in, s.zmp, s.coeffs, p.tau)
    yaw = s.torso_start[2] + (s.torso_end[2] - s.torso_start[2]) * ph
    mid = _mid(s.feet[LEFT], s.feet[RIGHT])
    body = jnp.where(s.active, jnp.concatenate([x_lipm, yaw[None]]), mid)
    zmp_ref = jnp.where(s.active, lipm.zmp_at(t_in, s.zmp), mid[:2])
    return body, zmp_ref, ph


def _ankle_strategy(p: WalkParams, s: WalkState, body, inputs: WalkInputs, dt_s):
    """The ankle strategy's torso motion: p_aux (m, body frame) acts on the torso as the
    inertial force f = -(M g / z0) p_aux (eq. 2), an acceleration -p_aux / τ² (m/s²),
    relaxed back to zero by a critically damped spring (`aux_omega`, rad/s) so that the
    displacement stays within `aux_limit` (m). Returns the state with the displacement and
    its rate, the body point moved by it and p_aux in the walk frame (2,, m)."""
    p_aux = _rot2(body[2]) @ inputs.p_aux
    acc = -p_aux / p.tau**2 - 2 * p.aux_omega * s.aux_vel - p.aux_omega**2 * s.aux_disp
    aux_vel = s.aux_vel + acc * dt_s
    aux_disp = s.aux_disp + aux_vel * dt_s
    over = jnp.linalg.norm(aux_disp) / p.aux_limit
    aux_disp = aux_disp / jnp.maximum(over, 1.0)
    aux_vel = jnp.where(over > 1.0, 0.0, aux_vel)
    s = s._replace(aux_disp=aux_disp, aux_vel=aux_vel)
    body = body.at[:2].add(aux_disp)
    return s, body, p_aux


def walk_state_of(p: WalkParams, active, ph):
    """WS (eq. 7) from the step's phase ph: DS1 below ph1, SS below ph2, then DS2; STOP when
    not stepping."""
    return jnp.where(active, jnp.where(ph < p.ph1, DS1, jnp.where(ph < p.ph2, SS, DS2)), STOP)


def _swing_foot(p: WalkParams, s: WalkState, swing, ph):
    """The feet at this tick: the swing foot moves from its start to its landing pose over
    SS with zero end speeds, lifted by up to `step_height` (m). Returns the poses (2, 3: m,
    m, rad, walk frame) and each sole's height above the floor (2,, m)."""
    sigma = jnp.clip((ph - p.ph1) / (p.ph2 - p.ph1), 0.0, 1.0)
    swing_start = s.feet[swing]
    # A crossover goes around the support foot: along it in the first half of the swing,
    # then across it in the second (walk.crossover).
    around = p.crossover & crossing(swing_start, s.swing_end, s.feet[1 - swing])
    share = jnp.where(around, jnp.stack([_smooth(jnp.clip(2 * sigma, 0.0, 1.0)),
                                         _smooth(jnp.clip(2 * sigma - 1, 0.0, 1.0)),
                                         _smooth(sigma)]), _smooth(sigma))
    swing_pose = swing_start + (s.swing_end - swing_start) * share
    lift = jnp.where(s.active, p.step_height * 0.5 * (1 - jnp.cos(2 * jnp.pi * sigma)), 0.0)
    feet_now = s.feet.at[swing].set(jnp.where(s.active, swing_pose, s.feet[swing]))
    feet_z = jnp.zeros(2).at[swing].set(lift)
    return feet_now, feet_z


def _weight_shares(p: WalkParams, ws, ph, support):
    """Share of the weight on each foot (2,: left, right): 1/2 each in STOP, all on the
    support foot in SS, shifting linearly over DS1 and DS2 as the ZMP moves."""
    w_sup = jnp.where(ws == DS1, 0.5 + 0.5 * ph / p.ph1,
                      jnp.where(ws == DS2, 1.0 - 0.5 * (ph - p.ph2) / (1.0 - p.ph2), 1.0))
    w_sup = jnp.where(ws == STOP, 0.5, w_sup)
    return jnp.where(support == LEFT, jnp.stack([w_sup, 1 - w_sup]),
                     jnp.stack([1 - w_sup, w_sup]))


def _kp_scales(p: WalkParams, ws, swing, swing_kp):
    """Servo gain scales (n,): the swing leg's six joints at `swing_kp` in SS, else 1."""
    return jnp.ones(12 + p.q_upper.shape[0]).at[jnp.where(swing == LEFT, 0, 6) + jnp.arange(6)].set(
        jnp.where(ws == SS, swing_kp, 1.0))


# --- joint targets ----------------------------------------------------------------------

def _load_offsets(q, sole, up, weight, p: WalkParams):

    """Target offsets (2, 6) that cancel each leg's servo sag under its share of the weight.

    The floor pushes up on foot i with its share of the weight, under the CoM's standing
    offset from the sole point. Joint j carries that less the leg mass below it, F_j, and its
    servo must supply tau_j = -((c - p_j) x F_j) . a_j (c the contact point, p_j and a_j the
    joint's point and axis, all in the torso frame); a P servo sits tau_j / kp short of its
    target, so the target moves by that much.
    """
    r_hip = kin.rot_z(q[:, 0]) @ kin.rot_x(q[:, 1])
    r_thigh = r_hip @ kin.rot_y(q[:, 2])
    r_shank = r_hip @ kin.rot_y(q[:, 2] + q[:, 3])
    r_ankle = r_hip @ kin.rot_y(q[:, 2] + q[:, 3] + q[:, 4])
    hip = p.leg.hip_pos
    knee = hip - p.leg.thigh_m * r_thigh[:, :, 2]
    ankle = knee - p.leg.shank_m * r_shank[:, :, 2]
    ez, ex = jnp.array([0.0, 0.0, 1.0]), jnp.array([1.0, 0.0, 0.0])
    axes = jnp.stack([jnp.broadcast_to(ez, (2, 3)), kin.rot_z(q[:, 0]) @ ex, r_hip[:, :, 1],
                      r_hip[:, :, 1], r_hip[:, :, 1], r_ankle @ ex], axis=1)      # (2, 6, 3)
    points = jnp.stack([hip, hip, hip, knee, ankle, ankle], axis=1)               # (2, 6, 3)
    load = jnp.maximum(weight[:, None] * p.total_mass - p.distal_mass[None, :], 0.0)   # (2, 6)
    moment = jnp.cross(sole[:, None, :] - points, up[:, None, :])
    return -p.compliance * load * jnp.sum(moment * axes, axis=-1)


def _pivot_edge(edges, r_foot_world, min_tilt_rad=0.02):
    """Point of the sole box (sole frame; `edges` (4,): heel x, toe x, right y, left y) a
    foot with world orientation `r_foot_world` rests on: the toe or heel, the right or left
    edge, the sole point itself below `min_tilt_rad`."""
    up = r_foot_world[2]                       # world up in the foot frame
    ex = jnp.where(up[0] < 0, edges[1], edges[0])
    ey = jnp.where(up[1] > 0, edges[2], edges[3])
    return jnp.stack([jnp.where(jnp.abs(up[0]) > min_tilt_rad, ex, 0.0),
                      jnp.where(jnp.abs(up[1]) > min_tilt_rad, ey, 0.0), 0.0])


def _joint_targets(p: WalkParams, body, feet, feet_z, inputs: WalkInputs, obs: Observation, ws,
                   support, weight):
    """Joint targets (n,, rad, role order, the model's angles): IK of both soles from the
    walk-frame poses of torso and feet, then the servo-sag, hip and gyro offsets on the legs
    (all in leg angles, `kinematics.py`); the arms."""
    r_torso, level, share = _leg_torso_frames(p, body, inputs, obs, ws, support)
    torso_pos = _torso_position(p, body)
    sole_pos = jnp.concatenate([feet[:, :2], feet_z[:, None]], axis=1)
    torso_legs = _torso_per_leg(p, torso_pos, sole_pos, feet, r_torso, obs, support, level,
                                share)
    legs = _leg_ik(p, feet, sole_pos, torso_legs, r_torso, inputs)
    legs = legs + _sag_offsets(p, legs, feet, sole_pos, torso_pos, r_torso, weight)
    legs = _hip_offsets(p, legs, inputs, ws, support)
    legs = _gyro_stabiliser(p, legs, obs, ws, support)
    arms = _arm_targets(p, inputs)
    return jnp.concatenate([kin.joint_angles(legs, p.leg).reshape(12), arms])


def _leg_torso_frames(p: WalkParams, body, inputs: WalkInputs, obs: Observation, ws, support):
    """The torso orientation each leg's IK works from (2, 3, 3: left, right, walk frame):
    the plan (`torso_rpy` + `body_tilt`, rad), except that in SS the swing foot is placed for
    the torso's measured tilt θ_IMU by `share` (2,: roll, pitch; foot levelling, paper
    Sec. II.C), so it lands squarely and where planned; the support leg keeps the plan.
    Returns the rotations, whether the swing foot is levelled (bool) and `share`."""
    torso_rpy = inputs.torso_rpy + jnp.stack([0.0, p.body_tilt, 0.0])
    level = ws == SS
    share = jnp.maximum(p.swing_level, inputs.swing_level)
    measured = torso_rpy.at[:2].add(share * (obs.theta_imu - torso_rpy[:2]))
    rpy_legs = jnp.stack([torso_rpy, torso_rpy]).at[1 - support].set(
        jnp.where(level, measured, torso_rpy))
    return kin.rot_z(body[2]) @ kin.rpy_to_matrix(rpy_legs), level, share


def _torso_position(p: WalkParams, body):
    """The torso origin (3,, m, walk frame) the plan puts at the body point + the standing
    offset, `body_height` above the floor."""
    torso_xy = body[:2] + _rot2(body[2]) @ p.torso_offset
    return jnp.concatenate([torso_xy, p.body_height[None]])


def _torso_per_leg(p: WalkParams, torso_pos, sole_pos, feet, r_torso, obs: Observation,
                   support, level, share):
    """The torso origin each leg's IK works from (2, 3, m, walk frame): the plan's, except
    for a levelled swing foot with encoders in `obs`. A tilted robot has also carried its
    torso away from the plan (it turned about the support foot): the levelled swing foot is
    placed from where the torso is, found from the support foot through the support leg's
    encoders and θ_IMU, by the largest levelling share."""
    torso_legs = jnp.stack([torso_pos, torso_pos])
    if obs.encoders is None:
        return torso_legs
    legs = kin.leg_angles(obs.encoders[:12].reshape(2, 6), p.leg)
    q_sup = jnp.where(support == LEFT, legs[LEFT], legs[RIGHT])
    hip_sup = jnp.where(support == LEFT, p.leg.hip_pos[LEFT], p.leg.hip_pos[RIGHT])
    ankle, r_foot = kin.leg_fk(q_sup, hip_sup, p.leg)
    sole_in_torso = kin.sole_from_ankle(ankle, r_foot, p.leg)
    r_meas = r_torso[1 - support]
    # A tipped support foot pivots on the edge it stands on, which stays where the plan put
    # it; the flat foot's terms cancel.
    edge = _pivot_edge(p.foot_edges[support], r_meas @ r_foot)
    ground = sole_pos[support] + jnp.concatenate([_rot2(feet[support, 2]) @ edge[:2],
                                                  jnp.zeros(1)])
    torso_est = ground - r_meas @ (sole_in_torso + r_foot @ edge)
    w = jnp.where(level, jnp.max(share), 0.0)
    return torso_legs.at[1 - support].set(torso_pos + w * (torso_est - torso_pos))


def _leg_ik(p: WalkParams, feet, sole_pos, torso_legs, r_torso, inputs: WalkInputs):
    """Leg joint angles (2, 6, rad) that put each sole at `sole_pos` (2, 3, m) with its
    foot's yaw and `inputs.foot_rpy` (rad), from each leg's torso pose (`kin.leg_ik`)."""
    r_feet = kin.rot_z(feet[:, 2]) @ kin.rpy_to_matrix(inputs.foot_rpy)
    rel_pos = jnp.einsum("lji,lj->li", r_torso, sole_pos - torso_legs)  # R_torso^T (p - p_torso)
    rel_rot = jnp.swapaxes(r_torso, -1, -2) @ r_feet
    return kin.leg_ik(kin.ankle_from_sole(rel_pos, rel_rot, p.leg), rel_rot, p.leg.hip_pos, p.leg)


def _sag_offsets(p: WalkParams, legs, feet, sole_pos, torso_pos, r_torso, weight):
    """Target offsets (2, 6, rad) that cancel the servos' sag under each foot's share of the
    weight, the floor pushing up under the CoM's standing offset from the sole point
    (`_load_offsets`)."""
    up = jnp.swapaxes(r_torso, -1, -2)[:, :, 2]     # world up in each leg's torso frame
    c, s = jnp.cos(feet[:, 2]), jnp.sin(feet[:, 2])
    ox, oy = p.com_offset[0], p.com_offset[1]
    contact = sole_pos.at[:, :2].add(jnp.stack([c * ox - s * oy, s * ox + c * oy], axis=1))
    contact_rel = jnp.einsum("lji,lj->li", r_torso, contact - torso_pos)
    return _load_offsets(legs, contact_rel, up, weight, p)


def _hip_offsets(p: WalkParams, legs, inputs: WalkInputs, ws, support):
    """The hip strategy's offsets (`inputs.hip_offset`: pitch, roll, rad) on both hips, and
    in SS the support hip's roll sag compensation (`hip_roll_comp`, rad)."""
    legs = legs.at[:, 2].add(inputs.hip_offset[0])
    legs = legs.at[:, 1].add(inputs.hip_offset[1])
    comp = jnp.where(ws == SS, p.hip_roll_comp, 0.0)
    return legs.at[support, 1].add(jnp.where(support == LEFT, comp, -comp))


def _gyro_stabiliser(p: WalkParams, legs, obs: Observation, ws, support):
    """Damp the torso's pitch and roll rates θ_gyro (rad/s) through the support leg's ankle
    and hip (in STOP, both legs): `gyro_gains` (ankle pitch, ankle roll, hip pitch, hip roll,
    rad per rad/s)."""
    rates = obs.theta_gyro[jnp.array([1, 0, 1, 0])]
    fb = p.gyro_gains * rates
    on = jnp.where(ws == STOP, jnp.ones(2), jnp.zeros(2).at[support].set(1.0))
    return legs.at[:, jnp.array([4, 5, 2, 1])].add(on[:, None] * fb[None, :])


def _arm_targets(p: WalkParams, inputs: WalkInputs):
    """Arm and head targets (n - 12,, rad): the standing pose, the shoulders moved by
    `inputs.arm_offset` (the optional arm part of the hip strategy): pitch together, roll
    outward (`RobotSpec.arm_offset_axes`)."""
    return p.q_upper + p.arm_axes @ inputs.arm_offset
