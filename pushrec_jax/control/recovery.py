"""The three low-level push-recovery strategies (paper Sec. II), as inputs to the walk.

- ankle: p_aux is added to the reference ZMP (eq. 1); the walk turns it into the torso
  motion of eq. 2, i.e. the effective ankle torque M g p_aux of eq. 3.
- hip: bang-bang through the hip servos (eqs. 4–5). A nonzero θ_target starts PS_hip = 1:
  the hips are sent to θ_target (a high-gain position servo then applies about full torque
  until it nearly arrives and brakes); once the hip has moved `hip_reach` of the way (or
  after `hip_timeout_s`) PS_hip = 0 and the hips return to their initial angle over
  `hip_return_s`. Per channel: hip pitch (sagittal), hip roll (lateral).
- step: a nonzero x_capture starts PS_step = 1 and overrides the next footstep (eq. 6): the
  swing foot lands at the body point + x_capture. The swing leg is chosen so that the pivot
  foot (the one the robot is falling onto) never steps; in single support the support foot
  is the pivot, so the airborne foot is retargeted at once. x_capture is latched when the
  step fires, except that an axis it left at 0 is taken up once the table asks for it
  (`step_add_axis`: the foot in the air is re-aimed). During the capture step the swing foot
  is levelled with θ_IMU and its leg's servo gain is lowered.

`step_mode = "state"` (beyond the paper) lands the capture step from the state estimate
(`estimate.py`) instead. The table still decides when a step fires and gives its offset:
the swing foot lands at the walk's own landing + xi_gain * (ξ - ξ_plan) + x_capture from
the pivot sole (`xi_reference` "plan"; ξ_plan the capture point the walk's plan expects,
`walk.plan_reference`), or at xi_gain * ξ + x_capture from it ("sole"); ξ = c + ċ τ, the
instantaneous capture point, in the pivot foot's frame; the offset's lateral part is
mirrored for a left or right step. It is re-aimed every tick while the swing is below
`xi_reaim_until` of its way (the swing foot only: the body keeps its plan), or latched
(`xi_reaim` false). The step lasts τ ln(1 / d), d the share of the step's reach that ξ
already covers (the capture point runs away as e^{t/τ}), within [capture_t_min_share, 1]
of walk.capture_t_step_s (by default 1: never shortened). When it lands with ξ still
outside the support polygon (the hull of both soles), the other foot steps next, up to
`capture_steps_max` steps.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

from pushrec_jax import config as config_lib
from pushrec_jax.config import RecoveryConfig
from pushrec_jax.control import walk as walk_lib
from pushrec_jax.control.policy import Action

IDLE, GOING, RETURNING = 0, 1, 2
# θ_target (torso forward, torso toward +y) in hip joint angles (pitch, roll): a positive hip
# pitch turns the torso backward over planted legs, a positive hip roll tips it toward +y.
HIP_SIGN = (-1.0, 1.0)


class RecoveryState(NamedTuple):
    hip_phase: jnp.ndarray    # (2,) IDLE / GOING (PS_hip = 1) / RETURNING, per channel
    hip_target: jnp.ndarray   # (2,) θ_target latched when the hip strategy fired
    hip_start: jnp.ndarray    # (2,) measured hip angle then
    hip_time: jnp.ndarray     # (2,) time in the current hip phase
    ps_step: jnp.ndarray      # bool: a capture step is pending or under way
    step_target: jnp.ndarray  # (2,) x_capture latched when the step strategy fired
    swing_leg: jnp.ndarray    # int: the leg that makes the capture step
    step_started: jnp.ndarray  # bool: the walk has taken the capture step on
    capture_steps: jnp.ndarray  # int: capture steps fired in this recovery (state mode)
    landing: jnp.ndarray      # (2,) the landing from the pivot sole (state mode)


def initial_state() -> RecoveryState:
    z2 = jnp.zeros(2, jnp.float32)
    return RecoveryState(jnp.zeros(2, jnp.int32), z2, z2, z2, jnp.asarray(False), z2,
                         jnp.asarray(-1, jnp.int32), jnp.asarray(False),
                         jnp.asarray(0, jnp.int32), z2)


class StepGeometry(NamedTuple):
    """What the state mode needs of the walk (`step_geometry`; the runtime's from the export)."""

    tau: jnp.ndarray            # the LIPM time constant, s
    capture_reach: jnp.ndarray  # (3,) walk.capture_reach: max |dx|, min and max width, m
    capture_t_step: jnp.ndarray  # the walk's capture step duration, s
    foot_edges: jnp.ndarray     # (2, 4) each sole box from its sole point: heel x, toe x,
                                # right y, left y (foot frame), m


def step_geometry(p: walk_lib.WalkParams) -> StepGeometry:
    return StepGeometry(p.tau, p.capture_reach, p.capture_t_step, p.foot_edges)


def in_support(xi, other, edges_pivot, edges_other):
    """Whether ξ (2,, from the pivot sole, its frame) lies in the support polygon of both
    soles, the convex hull of the two sole boxes. `other` (2,) is the other sole from the
    pivot sole (the feet taken as parallel). The hull of two boxes A, B is the union over
    t in [0, 1] of the boxes (1 - t) A + t B, so ξ is inside where some t puts it in that
    box: each edge is a linear bound on t."""
    a = jnp.asarray(edges_pivot)
    b = jnp.asarray(edges_other) + jnp.stack([other[0], other[0], other[1], other[1]])
    # Lower edges: a + t (b - a) <= ξ; upper edges: a + t (b - a) >= ξ; as c t <= d.
    c = jnp.stack([b[0] - a[0], a[1] - b[1], b[2] - a[2], a[3] - b[3]])
    d = jnp.stack([xi[0] - a[0], a[1] - xi[0], xi[1] - a[2], a[3] - xi[1]])
    safe = jnp.where(c == 0.0, 1.0, c)
    hi = jnp.min(jnp.where(c > 0.0, d / safe, jnp.inf), initial=1.0)
    lo = jnp.max(jnp.where(c < 0.0, d / safe, -jnp.inf), initial=0.0)
    flat_ok = jnp.all(jnp.where(c == 0.0, d >= 0.0, True))
    return flat_ok & (lo <= hi)


def capture_duration(xi, geo: StepGeometry, min_share):
    """The capture step's duration (s) for ξ (2,) from the pivot sole: τ ln(1 / d), d =
    max(|ξ_x| / max step, |ξ_y| / max width), within [min_share, 1] x the walk's."""
    d = jnp.maximum(jnp.abs(xi[0]) / geo.capture_reach[0], jnp.abs(xi[1]) / geo.capture_reach[2])
    t = geo.tau * jnp.log(1.0 / jnp.maximum(d, 1e-6))
    return jnp.clip(t, min_share * geo.capture_t_step, geo.capture_t_step)


def ps_hip(state: RecoveryState) -> jnp.ndarray:
    """PS_hip per channel (0/1), as the high-level controller sees it."""
    return (state.hip_phase == GOING).astype(jnp.int32)


def choose_swing_leg(ws, support, fall_y):
    """The leg that steps: never the pivot foot.

    In DS1 / SS the support foot is the pivot, so the other (airborne or lifting) leg steps.
    In DS2 the foot that has just landed takes the weight: it is the pivot and the old support
    foot steps, as the walk's next step would. In STOP the pivot is the foot on the side the
    robot is falling toward (`fall_y` > 0: toward +y, the left foot), so the other leg steps.
    """
    pivot_by_fall = jnp.where(fall_y > 0, walk_lib.LEFT, walk_lib.RIGHT)
    single = (ws == walk_lib.DS1) | (ws == walk_lib.SS)
    pivot = jnp.where(single, support,
                      jnp.where(ws == walk_lib.DS2, 1 - support, pivot_by_fall))
    return (1 - pivot).astype(jnp.int32)


def falling_y(obs, tau_s):
    """The measured lateral fall, signed toward +y: the tilt τ seconds ahead,
    θ_IMU + τ θ_gyro, of the lateral channel (minus roll: a roll about +x tips the top to -y)."""
    return -(obs.theta_imu[0] + tau_s * obs.theta_gyro[0])


def step(cfg: RecoveryConfig, state: RecoveryState, action: Action, hip_q, walk_state,
         ws, dt_s, fall_y=0.0, sensed=None, geo: StepGeometry | None = None, plan=None
         ) -> tuple[RecoveryState, walk_lib.WalkInputs]:
    """One control tick: the strategies' phases and the walk inputs they produce.

    hip_q (2,): measured hip pitch and roll (mean of both legs, from the encoders), rad.
    walk_state / ws: the walk as it stands before this tick's walk step.
    fall_y: the measured lateral fall (`falling_y`), for the pivot foot of a capture step
    whose x_capture has no lateral part (a push from ahead or behind and to one side).
    sensed, geo (step_mode "state" only): this tick's `estimate.EstimateState` (the CoM from
    each sole and ċ) and the walk's `StepGeometry`; with `xi_reference` "plan" also `plan`,
    `walk.plan_reference`'s (ξ_plan, the walk's own landing), (2, 2) each from each sole.
    """
    config_lib.require_resolved(cfg, "recovery")
    state_mode = cfg.step_mode == "state"
    if state_mode and (sensed is None or geo is None):
        raise ValueError("recovery.step: step_mode 'state' needs the estimate and the geometry")
    if state_mode and cfg.xi_reference == "plan" and plan is None:
        raise ValueError("recovery.step: xi_reference 'plan' needs the walk's plan_reference")
    # --- hip: bang-bang with two phases ---------------------------------------------------
    fire = (state.hip_phase == IDLE) & (action.theta_target != 0.0)
    bend = jnp.asarray(HIP_SIGN) * hip_q          # measured torso bend, θ_target's axes
    moved = jnp.abs(bend - state.hip_start)
    reached = moved >= cfg.hip_reach * jnp.abs(state.hip_target)
    t = state.hip_time + dt_s
    going_done = (state.hip_phase == GOING) & (reached | (t >= cfg.hip_timeout_s))
    return_done = (state.hip_phase == RETURNING) & (t >= cfg.hip_return_s)
    phase = jnp.where(fire, GOING, jnp.where(going_done, RETURNING,
                                             jnp.where(return_done, IDLE, state.hip_phase)))
    target = jnp.where(fire, action.theta_target, state.hip_target)
    start = jnp.where(fire, bend, state.hip_start)
    t = jnp.where(fire | going_done | return_done, 0.0, t)
    share = jnp.where(phase == GOING, 1.0,
                      jnp.where(phase == RETURNING, 1.0 - t / cfg.hip_return_s, 0.0))
    hip_offset = target * share

    # --- step: capture point override -----------------------------------------------------
    step_fire = ~state.ps_step & jnp.any(action.x_capture != 0.0)
    side = jnp.where(action.x_capture[1] != 0.0, action.x_capture[1], fall_y)
    leg = jnp.where(step_fire, choose_swing_leg(ws, walk_state.support, side), state.swing_leg)
    target_step = jnp.where(step_fire, action.x_capture, state.step_target)
    on_step = walk_state.overridden & walk_state.active
    started = state.step_started | (state.ps_step & on_step)
    finished = state.ps_step & state.step_started & ~on_step
    ps_step = (state.ps_step | step_fire) & ~finished
    started = started & ps_step
    pending = ps_step & ~started
    # Under way, an axis the latched x_capture left at 0 is taken up when the table asks.
    added = (target_step == 0.0) & (action.x_capture != 0.0) & cfg.step_add_axis
    update = ps_step & started & ~step_fire & jnp.any(added)
    target_step = jnp.where(update & added, action.x_capture, target_step)
    count = jnp.where(step_fire, 1, state.capture_steps)
    landing, step_t = target_step, jnp.float32(0.0)
    if state_mode:
        xi = sensed.c_feet + geo.tau * sensed.c_dot     # (2, 2) ξ from each sole
        # Landed with ξ outside the hull of both soles: the other foot steps next, mirrored.
        pivot_now = jnp.clip(state.swing_leg, 0, 1)     # the foot that has just landed
        other = sensed.c_feet[pivot_now] - sensed.c_feet[1 - pivot_now]
        outside = ~in_support(xi[pivot_now], other, geo.foot_edges[pivot_now],
                              geo.foot_edges[1 - pivot_now])
        again = finished & outside & (state.capture_steps < cfg.capture_steps_max)
        ps_step = ps_step | again
        leg = jnp.where(again, 1 - state.swing_leg, leg)
        target_step = jnp.where(again, target_step * jnp.array([1.0, -1.0]), target_step)
        count = jnp.where(again, state.capture_steps + 1, count)
        started = started & ~again
        pending = ps_step & ~started
        pivot = jnp.clip(1 - leg, 0, 1)
        if cfg.xi_reference == "plan":
            xi_plan, own = plan
            aim = own[pivot] + cfg.xi_gain * (xi[pivot] - xi_plan[pivot]) + target_step
        else:
            aim = cfg.xi_gain * xi[pivot] + target_step
        if cfg.xi_reaim:    # every tick until the walk's DS2
            update, landing = ps_step & started, aim
        else:               # latched when the step fires (or fires again)
            update = jnp.asarray(False)
            landing = jnp.where(step_fire | again, aim, state.landing)
        step_t = capture_duration(xi[pivot], geo, cfg.capture_t_min_share)

    inputs = walk_lib.WalkInputs.zero()._replace(
        p_aux=action.p_aux,
        step_override=pending,
        step_target=landing,
        step_from_sole=jnp.asarray(state_mode),
        step_t=jnp.where(ps_step, step_t, 0.0).astype(jnp.float32),
        step_keep_body=jnp.asarray(state_mode),
        reaim_until=jnp.asarray(cfg.xi_reaim_until if state_mode else 1.0, jnp.float32),
        swing_leg=leg,
        swing_kp_scale=jnp.asarray(cfg.swing_kp_scale, jnp.float32),
        hip_offset=jnp.asarray(HIP_SIGN) * hip_offset,
        swing_level=jnp.where(ps_step & cfg.level_swing, 1.0, 0.0) * jnp.ones(2),
        arm_offset=hip_offset if cfg.hip_arms else jnp.zeros(2),  # arms swing with the bend
        step_update=update,
    )
    new = RecoveryState(phase.astype(jnp.int32), target, start, t, ps_step, target_step,
                        leg.astype(jnp.int32), started, count.astype(jnp.int32),
                        jnp.asarray(landing, jnp.float32))
    return new, inputs
