"""The high-level push-recovery controller for the robot: NumPy only, no JAX.

The robot's own walk controller keeps running its gait; each control tick (50 or 60 Hz) it
hands this controller the sensor readings and where the walk is, and applies what comes
back:

    from pushrec_jax.deploy.runtime import Controller, WalkPhase
    ctl = Controller.load("params.npz")
    out = ctl.step(gyro, accel, joint_angles, WalkPhase(ws, support, on_capture_step), dt)
    # out.p_aux -> the walk's auxiliary ZMP; out.hip_offset -> hip pitch / roll joints;
    # out.step_override, out.step_target, out.swing_leg -> the next footstep;
    # out.step_update -> re-aim the capture step under way at out.step_target;
    # out.step_from_sole: step_target is from the support sole (step_mode "state"), not
    # from the body point, and a re-aim moves the swing foot only, while the swing is
    # below out.reaim_until of its way; out.step_t -> the capture step's duration (0: the
    # walk's own);
    # out.swing_kp_scale, out.swing_level -> the capture step's swing leg.

It computes, in float64, exactly what the JAX controller computes in a trial
(`sensors.update` with no simulated noise or latency, `policy.act`, `recovery.step`):
θ_IMU from the complementary filter, θ_gyro, θ_foot from the support leg's encoders through
FK, the table lookup over Ŝ, f(θ; deadband, gain, punch, saturation), PS_hip and PS_step.
Joint angles are in the exported robot's role order (left leg, right leg: hip yaw, hip roll,
hip pitch, knee, ankle pitch, ankle roll; then arms and head); only the 12 leg joints are read.

Call order matches the trial: `step` for tick k takes the readings taken after the walk's
tick k and the walk's WS / support of that tick; its output drives tick k + 1.

Readings that are not measurements of this robot never reach the filter or the walk: a NaN
or an inf, or a value past the export's physical bounds (`export.reading_bounds`: the
gyro's full scale, ±2000 deg/s, on each axis; the accelerometer's, ±16 g; each leg
encoder's servo travel, the MJCF's range ± 0.25 rad) in the gyro, the accelerometer or a
leg encoder (a dropped or garbled packet). Such a tick is dropped: θ_IMU and the other
estimates hold their last values, the high level is not asked (A = 0, so no strategy
fires), the strategies under way go on by their clocks, and the output says
`readings_ok=False`; `Controller.bad_ticks` counts them. The bounds drop no tick of the
MuJoCo C trials (3.4x to 4.2x the largest readings there before a fall). θ_IMU is kept to roll in
[-π, π] and pitch in [-π/2, π/2] (the angles `accel_tilt` gives), so no run of readings
within the bounds leaves the filter where the accelerometer cannot bring it back. What to
do when bad ticks keep coming (stop the walk, sit down) is the robot's call. Arguments of
the wrong type or shape, or a WS / support / dt out of range (WS one of the integers 0-3,
support 0 or 1, dt a positive number of seconds) are the caller's bug: `step` raises
`ValueError` naming the argument and changing nothing.
"""

from __future__ import annotations

import math
import os
from typing import NamedTuple

import numpy as np

from pushrec_jax.config import SensorConfig
from pushrec_jax.deploy import export as export_lib

STOP, DS1, SS, DS2 = 0, 1, 2, 3
LEFT, RIGHT = 0, 1
IDLE, GOING, RETURNING = 0, 1, 2
HIP_SIGN = np.array([-1.0, 1.0])       # θ_target (torso bend) -> hip (pitch, roll) joints


class WalkPhase(NamedTuple):
    """What the robot's walk controller reports each tick."""

    ws: int                 # walk state WS: STOP 0, DS1 1, SS 2, DS2 3
    support: int            # support foot: 0 left, 1 right
    on_capture_step: bool   # the walk is executing an overridden (capture) step
    # Only for an export in the state step mode with xi_reference "plan", from each sole in
    # that foot's frame (left, right), m (`walk.plan_reference`): the capture point the
    # walk's plan expects, and the other foot's own next landing.
    xi_plan: np.ndarray | None = None       # (2, 2)
    landing_plan: np.ndarray | None = None  # (2, 2)


class Output(NamedTuple):
    """A (eq. 9), the strategy phases and the walk inputs they make (body frame, SI)."""

    p_aux: np.ndarray          # (2,) m, added to the reference ZMP
    theta_target: np.ndarray   # (2,) rad, the table's hip target this tick (torso bend)
    x_capture: np.ndarray      # (2,) m, the table's capture offset this tick
    ps_hip: np.ndarray         # (2,) int, PS_hip per channel (sagittal, lateral)
    ps_step: bool              # PS_step
    swing_leg: int             # the leg that makes the capture step (-1: none yet)
    step_override: bool        # the next footstep goes to step_target
    step_target: np.ndarray    # (2,) m, latched x_capture from the body point (state mode:
                               # the landing from the support sole)
    step_update: bool          # the capture step under way is re-aimed at step_target
    hip_offset: np.ndarray     # (2,) rad, hip pitch and roll joint offsets
    swing_kp_scale: float      # swing-leg servo gain scale during the capture step
    swing_level: np.ndarray    # (2,) share of θ_IMU the swing foot levels out
    theta_imu: np.ndarray      # (2,) roll, pitch: what the table saw
    theta_gyro: np.ndarray     # (2,)
    theta_foot: np.ndarray     # (2,)
    readings_ok: bool = True   # False: a reading non-finite or out of bounds, tick dropped
    # The state estimate from the support foot, its frame (`estimate`); None for an export
    # without a mass model (schema version < 8).
    com: np.ndarray | None = None       # (2,) m
    com_dot: np.ndarray | None = None   # (2,) m/s
    xi: np.ndarray | None = None        # (2,) m, the instantaneous capture point ξ = c + ċ τ
    step_from_sole: bool = False        # step_target is from the support sole, its frame
                                        # (step_mode "state"), not from the body point
    step_t: float = 0.0                 # the capture step's duration, s (0: the walk's)
    reaim_until: float = 1.0            # re-aims taken while the swing is below this share


class Strategies(NamedTuple):
    """`Controller.strategies`: what recovery.step gives the walk, and the hip's bend."""

    pending: bool              # the next footstep goes to step_target
    update: bool               # the capture step under way is re-aimed
    hip_offset: np.ndarray     # (2,) rad, hip pitch and roll joint offsets
    level: np.ndarray          # (2,) share of θ_IMU the swing foot levels out
    hip_bend: np.ndarray       # (2,) rad, θ_target's axes
    step_target: np.ndarray    # (2,) m: the latched x_capture from the body point, or (state
                               # mode) the landing from the pivot sole
    step_t: float              # s, the capture step's duration (0: the walk's)


def _rot_x(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rot_y(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rot_z(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def accel_tilt(accel) -> np.ndarray:
    """Roll and pitch of gravity in a specific-force reading (sensors.accel_tilt)."""
    a = np.asarray(accel, np.float64)
    return np.array([math.atan2(a[1], a[2]), math.atan2(-a[0], math.hypot(a[1], a[2]))])


def foot_tilt(q_leg, theta_imu) -> np.ndarray:
    """World roll and pitch of a foot: θ_IMU composed with the leg's rotations (FK)."""
    q = np.asarray(q_leg, np.float64)
    r_foot = (_rot_z(q[0]) @ _rot_x(q[1]) @ _rot_y(q[2] + q[3]) @ _rot_y(q[4]) @ _rot_x(q[5]))
    r = _rot_y(theta_imu[1]) @ _rot_x(theta_imu[0]) @ r_foot
    return np.array([math.atan2(r[2, 1], r[2, 2]), math.atan2(-r[2, 0], math.hypot(r[2, 1],
                                                                                   r[2, 2]))])


def segment_frames(q, hip_pos, thigh_m: float, shank_m: float):
    """estimate.segment_frames: one leg's segment origins (6, 3) and rotations (6, 3, 3) in
    the torso frame for leg angles q (6,)."""
    r0 = _rot_z(q[0])
    r1 = r0 @ _rot_x(q[1])
    r2 = r1 @ _rot_y(q[2])
    r3 = r1 @ _rot_y(q[2] + q[3])
    r4 = r3 @ _rot_y(q[4])
    r5 = r4 @ _rot_x(q[5])
    down = np.array([0.0, 0.0, -1.0])
    knee = hip_pos + thigh_m * (r2 @ down)
    ankle = knee + shank_m * (r3 @ down)
    return np.stack([hip_pos, hip_pos, hip_pos, knee, ankle, ankle]), np.stack(
        [r0, r1, r2, r3, r4, r5])


def f(x, deadband, gain, punch, saturation) -> np.ndarray:
    """policy.f: Σ_k sign(x_k) clip(punch_k + gain_k (|x_k| - deadband_k), ±saturation_k)
    where |x_k| > deadband_k; x (3,), parameters (..., 3)."""
    past = np.abs(x) - deadband
    out = np.sign(x) * np.clip(punch + gain * past, -saturation, saturation)
    return np.sum(np.where(past > 0, out, 0.0), axis=-1)


class MLP:
    """mlp.normalised_action in NumPy: S (13,) -> [-1, 1]^6 (float64 arithmetic)."""

    def __init__(self, m: dict):
        self.mean = np.asarray(m["obs_mean"], np.float64)
        self.std = np.asarray(m["obs_std"], np.float64)
        self.weights = [np.asarray(w, np.float64) for w in m["weights"]]
        self.biases = [np.asarray(b, np.float64) for b in m["biases"]]

    def __call__(self, obs) -> np.ndarray:
        x = (np.asarray(obs, np.float64) - self.mean) / self.std
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            x = x @ w + b
            if i < last:
                x = x / (1.0 + np.exp(-x))        # SiLU
        return np.tanh(x[:6])


class Controller:
    """The exported policy (table or MLP) and the recovery strategies' state machine."""

    def __init__(self, ex: export_lib.Export):
        self.ex = ex
        self.kind = ex.policy_kind
        self.mlp = None if ex.mlp is None else MLP(ex.mlp)
        self.table = {k: np.asarray(v, np.float64) for k, v in ex.table.items()}
        self.edges = ex.edges
        self.use = ex.use
        self.limits = np.asarray(ex.recovery_limits, np.float64)
        rec = ex.recovery
        self.hip_reach = float(rec["hip_reach"])
        self.hip_timeout_s = float(rec["hip_timeout_s"])
        self.hip_return_s = float(rec["hip_return_s"])
        self.hip_arms = bool(rec["hip_arms"])
        self.swing_kp_scale = float(rec["swing_kp_scale"])
        self.level_swing = bool(rec["level_swing"])
        # Keys an export's version lacks are at their defaults here (`export.load`).
        self.step_add_axis = bool(rec["step_add_axis"])
        self.mlp_deadband = float(rec["mlp_deadband"])    # in [0, 1) (`export.load`)
        # The capture step's mode (recovery.step_mode; "table" before schema version 9) and
        # what the state mode needs of the walk (`recovery.StepGeometry`).
        self.step_mode = str(rec["step_mode"])
        self.xi_gain = float(rec["xi_gain"])
        self.xi_reference = str(rec["xi_reference"])
        self.xi_reaim = bool(rec["xi_reaim"])
        self.xi_reaim_until = float(rec["xi_reaim_until"])
        self.capture_steps_max = int(rec["capture_steps_max"])
        self.capture_t_min_share = float(rec["capture_t_min_share"])
        self.step_geo = ex.step
        self.filter_tau_s = float(ex.sensors["filter_tau_s"])
        self.control_hz = float(ex.control_hz)
        self.tau_s = float(ex.walk_tau_s)   # the LIPM time constant (recovery.falling_y)
        # Leg angle = sign * joint angle + zero (`kinematics.leg_angles`), per leg joint.
        self.leg_sign = np.asarray(ex.leg_sign, np.float64).reshape(12)
        self.leg_zero = np.asarray(ex.leg_zero, np.float64).reshape(12)
        # The readings' physical bounds (`export.reading_bounds`; an export before version 6
        # at `export.DEFAULT_BOUNDS`).
        bounds = export_lib.DEFAULT_BOUNDS if ex.bounds is None else ex.bounds
        self.gyro_max = np.asarray(bounds["gyro"], np.float64)
        self.accel_max = np.asarray(bounds["accel"], np.float64)
        self.encoder_lo, self.encoder_hi = np.asarray(bounds["encoder"], np.float64).T
        # The state estimate (`estimate.py`): the mass model, the legs' geometry.
        self.mass = ex.mass
        self.hip_pos = None if ex.leg_hip_pos is None else np.asarray(ex.leg_hip_pos)
        self.leg_lengths = None if ex.leg_lengths is None else np.asarray(ex.leg_lengths)
        self.com_velocity_tau_s = float(ex.sensors.get(     # an older export: the default
            "com_velocity_tau_s", SensorConfig.com_velocity_tau_s))
        self.reset()

    @classmethod
    def load(cls, path: str | os.PathLike, robot=None) -> "Controller":
        """Load and check an export (`export.load`); `robot` also checks the MJCF hash."""
        return cls(export_lib.load(path, robot))

    def reset(self, accel=None) -> None:
        """Forget the strategies' phases; the filter starts on `accel`'s tilt (or the first
        good reading `step` sees); an `accel` past the bounds raises `ValueError`."""
        if accel is not None:
            a = _vector("reset", "accel", accel, 3, "3 specific forces (m/s^2, x y z)")
            if not np.all(np.abs(a) <= self.accel_max):
                raise ValueError(f"runtime.Controller.reset: accel must be finite and within "
                                 f"±{self.accel_max.max():g} m/s^2, got {a.tolist()}")
        self.rpy = None if accel is None else _clamp_tilt(accel_tilt(accel))
        self.hip_phase = np.zeros(2, np.int64)
        self.hip_target = np.zeros(2)
        self.hip_start = np.zeros(2)
        # float32 like the trained controller's clock: 15 ticks of 0.02 s reach the 0.3 s
        # timeout on the same tick as in the trials (in float64 one tick earlier).
        self.hip_time = np.zeros(2, np.float32)
        self.ps_step = False
        self.step_target = np.zeros(2)
        self.swing_leg = -1
        self.step_started = False
        self.capture_steps = 0
        self.landing = np.zeros(2)
        self.bad_ticks = 0                 # ticks dropped for a non-finite / out-of-bounds reading
        self._held = None                  # (θ_gyro, θ_foot, hip_q) of the last good tick
        self.com_feet = None               # (2, 2) the CoM from each sole last tick
        self.com_dot = np.zeros(2)
        self._estimate = None              # (c, ċ, ξ) of the last good tick

    # --- the pieces, each the NumPy twin of a JAX function ---------------------------------
    def observe(self, gyro, accel, joint_angles, support: int, dt_s: float):
        """sensors.update: (θ_IMU, θ_gyro, θ_foot) after one reading."""
        w = np.asarray(gyro, np.float64)
        if self.rpy is None:
            self.rpy = accel_tilt(accel)
        roll, pitch = self.rpy
        d_roll = w[0] + math.tan(pitch) * (math.sin(roll) * w[1] + math.cos(roll) * w[2])
        d_pitch = math.cos(roll) * w[1] - math.sin(roll) * w[2]
        predicted = self.rpy + dt_s * np.array([d_roll, d_pitch])
        alpha = self.filter_tau_s / (self.filter_tau_s + dt_s)
        self.rpy = _clamp_tilt(alpha * predicted + (1.0 - alpha) * accel_tilt(accel))
        q = self.leg_angles(joint_angles)
        leg = q[0:6] if support == LEFT else q[6:12]
        return self.rpy.copy(), w[:2].copy(), foot_tilt(leg, self.rpy)

    @property
    def needs_plan(self) -> bool:
        """Whether `step` needs `WalkPhase.xi_plan` and `landing_plan` (the state step mode
        with xi_reference "plan")."""
        return self.step_mode == "state" and self.xi_reference == "plan"

    @property
    def estimates(self) -> bool:
        """Whether the export carries what the state estimate needs (schema version 8)."""
        return self.mass is not None and self.hip_pos is not None

    def com_in_torso(self, legs, frames=None) -> np.ndarray:
        """estimate.com_in_torso: the whole-body CoM (3,) for leg angles (12,); `frames`,
        each leg's `segment_frames` if already computed."""
        m = self.mass
        total, kg = m["upper_kg"] * m["upper_com_m"], m["upper_kg"]
        frames = frames or [self._frames(legs, side) for side in (0, 1)]
        for side in (0, 1):
            o, r = frames[side]
            p = o + np.einsum("kij,kj->ki", r, m["leg_com_m"][side])
            total = total + m["leg_kg"][side] @ p
            kg += float(m["leg_kg"][side].sum())
        return total / kg

    def com_from_feet(self, theta_imu, legs):
        """estimate.com_from_feet: (c (2, 2), height (2,)) from each sole, its frame."""
        level = _rot_y(theta_imu[1]) @ _rot_x(theta_imu[0])
        frames = [self._frames(legs, side) for side in (0, 1)]
        com = self.com_in_torso(legs, frames)
        to_sole = self.leg_lengths[2]
        cs, hs = [], []
        for side in (0, 1):
            o, r = frames[side]
            sole = o[5] - to_sole * r[5][:, 2]
            v = level @ (com - sole)
            rf = level @ r[5]
            yaw = math.atan2(rf[1, 0], rf[0, 0])
            c, s = math.cos(yaw), math.sin(yaw)
            cs.append([c * v[0] + s * v[1], -s * v[0] + c * v[1]])
            hs.append(v[2])
        return np.array(cs), np.array(hs)

    def _frames(self, legs, side: int):
        return segment_frames(legs[6 * side:6 * side + 6], self.hip_pos[side],
                              *self.leg_lengths[:2])

    def estimate(self, theta_imu, joint_angles, support: int, dt_s: float):
        """estimate.update: (c, ċ, ξ) from the support foot after one reading (θ_IMU from
        `observe`); in float32 between ticks, as the JAX state is."""
        c_feet, _ = self.com_from_feet(theta_imu, self.leg_angles(joint_angles))
        c = c_feet[support]
        if self.com_feet is None:
            c_dot = np.zeros(2)
        else:
            raw = (c - self.com_feet[support]) / dt_s
            alpha = self.com_velocity_tau_s / (self.com_velocity_tau_s + dt_s)
            c_dot = alpha * self.com_dot + (1.0 - alpha) * raw
        self.com_feet = c_feet.astype(np.float32).astype(np.float64)
        self.com_dot = c_dot.astype(np.float32).astype(np.float64)
        return c, c_dot, c + np.float32(self.tau_s) * c_dot

    def leg_angles(self, joint_angles) -> np.ndarray:
        """The 12 leg joints' readings as leg angles (`kinematics.leg_angles`)."""
        return self.leg_sign * np.asarray(joint_angles, np.float64)[:12] + self.leg_zero

    def _bin(self, x, edges):
        return int(np.searchsorted(edges, abs(x), side="left")) if len(edges) else 0

    def act(self, theta_imu, theta_gyro, theta_foot, ws, ps_hip, ps_step):
        """policy.act (or the MLP): A = (p_aux, θ_target, x_capture), each (sagittal x,
        lateral y)."""
        if self.mlp is not None:
            obs = np.concatenate([theta_imu, theta_gyro, theta_foot, np.eye(4)[int(ws)],
                                  np.asarray(ps_hip, np.float64), [float(ps_step)]])
            a = self.mlp(obs).reshape(3, 2)
            d = self.mlp_deadband           # env.trigger_deadband
            a[1:] = np.sign(a[1:]) * np.maximum(np.abs(a[1:]) - d, 0.0) / (1.0 - d)
            u = a * self.limits[:, None]
            return u[0], u[1], u[2]
        comps = np.stack([theta_imu, theta_gyro, theta_foot], axis=-1)    # (roll/pitch, in)
        x = comps[::-1] * np.array([1.0, -1.0])[:, None]                  # (channel, in)
        u = np.zeros((3, 2))
        for c in range(2):
            cell = (self._bin(x[c, 0], self.edges["imu"]), self._bin(x[c, 1], self.edges["gyro"]),
                    self._bin(x[c, 2], self.edges["foot"]), ws if self.use["ws"] else 0,
                    int(ps_hip[c]) if self.use["ps_hip"] else 0,
                    int(ps_step) if self.use["ps_step"] else 0)
            w = {k: v[cell][:, c] for k, v in self.table.items()}          # (controller, in)
            u[:, c] = f(x[c][None, :], w["deadband"], w["gain"], w["punch"], w["saturation"])
        u = np.clip(u, -self.limits[:, None], self.limits[:, None])
        return u[0], u[1], u[2]

    def _swing_leg(self, ws, support, fall_y):
        if ws in (DS1, SS):
            pivot = support
        elif ws == DS2:
            pivot = 1 - support          # the foot that has just landed
        else:
            pivot = LEFT if fall_y > 0 else RIGHT
        return 1 - pivot

    def in_support(self, xi, other, pivot: int) -> bool:
        """recovery.in_support: ξ (from the pivot sole) within the convex hull of both sole
        boxes; `other`, the other sole from the pivot sole."""
        a = np.asarray(self.step_geo["foot_edges_m"][pivot], np.float64)
        b = (np.asarray(self.step_geo["foot_edges_m"][1 - pivot], np.float64)
             + np.array([other[0], other[0], other[1], other[1]]))
        c = np.array([b[0] - a[0], a[1] - b[1], b[2] - a[2], a[3] - b[3]])
        d = np.array([xi[0] - a[0], a[1] - xi[0], xi[1] - a[2], a[3] - xi[1]])
        lo, hi = 0.0, 1.0
        for ck, dk in zip(c, d):
            if ck > 0:
                hi = min(hi, dk / ck)
            elif ck < 0:
                lo = max(lo, dk / ck)
            elif dk < 0:
                return False
        return lo <= hi

    def capture_duration(self, xi) -> float:
        """recovery.capture_duration: τ ln(1 / d) within [min share, 1] x the capture step's."""
        reach, t_cap = self.step_geo["capture_reach_m"], float(self.step_geo["capture_t_step_s"])
        d = max(abs(xi[0]) / reach[0], abs(xi[1]) / reach[2])
        t = self.tau_s * math.log(1.0 / max(d, 1e-6))
        return float(np.clip(t, self.capture_t_min_share * t_cap, t_cap))

    def strategies(self, theta_target, x_capture, hip_q, phase: WalkPhase, dt_s, fall_y=0.0):
        """recovery.step: the phases and the walk inputs, from A and the measured hips
        (`Strategies`); with step_mode "state", from this tick's estimate too."""
        fire = (self.hip_phase == IDLE) & (theta_target != 0.0)
        bend = HIP_SIGN * np.asarray(hip_q, np.float64)
        reached = np.abs(bend - self.hip_start) >= self.hip_reach * np.abs(self.hip_target)
        t = (self.hip_time + np.float32(dt_s)).astype(np.float32)
        going_done = (self.hip_phase == GOING) & (reached | (t >= np.float32(self.hip_timeout_s)))
        return_done = (self.hip_phase == RETURNING) & (t >= np.float32(self.hip_return_s))
        self.hip_phase = np.where(fire, GOING, np.where(going_done, RETURNING,
                                  np.where(return_done, IDLE, self.hip_phase)))
        self.hip_target = np.where(fire, theta_target, self.hip_target)
        self.hip_start = np.where(fire, bend, self.hip_start)
        self.hip_time = np.where(fire | going_done | return_done, np.float32(0.0), t)
        share = np.where(self.hip_phase == GOING, 1.0, np.where(
            self.hip_phase == RETURNING, 1.0 - self.hip_time / self.hip_return_s, 0.0))
        hip_bend = self.hip_target * share

        step_fire = (not self.ps_step) and bool(np.any(x_capture != 0.0))
        if step_fire:
            side = x_capture[1] if x_capture[1] != 0.0 else fall_y
            self.swing_leg = self._swing_leg(phase.ws, phase.support, side)
            self.step_target = np.array(x_capture, np.float64)
        started = self.step_started or (self.ps_step and phase.on_capture_step)
        finished = self.ps_step and self.step_started and not phase.on_capture_step
        self.ps_step = (self.ps_step or step_fire) and not finished
        self.step_started = started and self.ps_step
        pending = self.ps_step and not self.step_started
        added = (self.step_target == 0.0) & (np.asarray(x_capture) != 0.0) & self.step_add_axis
        update = self.ps_step and self.step_started and not step_fire and bool(np.any(added))
        if update:
            self.step_target = np.where(added, np.asarray(x_capture, np.float64),
                                        self.step_target)
        if step_fire:
            self.capture_steps = 1
        landing, step_t = self.step_target.copy(), 0.0
        if self.step_mode == "state":
            xi = self.com_feet + np.float32(self.tau_s) * self.com_dot   # ξ from each sole
            landed = min(max(self.swing_leg, 0), 1)     # the foot that has just landed
            other = self.com_feet[landed] - self.com_feet[1 - landed]
            again = (finished and self.capture_steps < self.capture_steps_max
                     and not self.in_support(xi[landed], other, landed))
            if again:
                self.ps_step, self.step_started = True, False
                self.swing_leg = 1 - self.swing_leg
                self.step_target = self.step_target * np.array([1.0, -1.0])
                self.capture_steps += 1
            pending = self.ps_step and not self.step_started
            pivot = min(max(1 - self.swing_leg, 0), 1)
            if self.xi_reference == "plan":
                xi_plan = np.asarray(phase.xi_plan, np.float64)[pivot]
                own = np.asarray(phase.landing_plan, np.float64)[pivot]
                aim = own + self.xi_gain * (xi[pivot] - xi_plan) + self.step_target
            else:
                aim = self.xi_gain * xi[pivot] + self.step_target
            if self.xi_reaim:
                update, landing = self.ps_step and self.step_started, aim
            else:
                update = False
                if step_fire or again:
                    self.landing = aim.astype(np.float32).astype(np.float64)
                landing = self.landing.copy()
            step_t = self.capture_duration(xi[pivot]) if self.ps_step else 0.0
        level = (1.0 if (self.ps_step and self.level_swing) else 0.0) * np.ones(2)
        return Strategies(pending, update, HIP_SIGN * hip_bend, level, hip_bend, landing, step_t)

    def readings_plausible(self, gyro, accel, joint_angles) -> bool:
        """Every reading finite and within the export's bounds (the 12 leg encoders only)."""
        q = np.asarray(joint_angles, np.float64)[:12]
        return bool(np.all(np.abs(gyro) <= self.gyro_max)
                    and np.all(np.abs(accel) <= self.accel_max)
                    and np.all((q >= self.encoder_lo) & (q <= self.encoder_hi)))

    # --- one tick --------------------------------------------------------------------------
    def step(self, gyro, accel, joint_angles, walk_phase: WalkPhase, dt_s: float | None = None
             ) -> Output:
        """One control tick (dt_s defaults to 1 / the export's control rate)."""
        dt = 1.0 / self.control_hz if dt_s is None else dt_s
        w, a, q, ws, support, dt = _check_step_args(gyro, accel, joint_angles, walk_phase, dt,
                                                    self.needs_plan)
        readings_ok = self.readings_plausible(w, a, q)
        legs = self.leg_angles(q)
        hip_q = np.array([(legs[2] + legs[8]) / 2, (legs[1] + legs[7]) / 2])
        if readings_ok:
            theta_imu, theta_gyro, theta_foot = self.observe(w, a, q, support, dt)
            self._held = (theta_gyro, theta_foot, hip_q)
            if self.estimates:
                self._estimate = self.estimate(theta_imu, q, support, dt)
            ps_hip = (self.hip_phase == GOING).astype(np.int64)
            p_aux, theta_target, x_capture = self.act(theta_imu, theta_gyro, theta_foot, ws,
                                                      ps_hip, self.ps_step)
        else:   # dropped: hold the estimates, ask nothing of the high level
            self.bad_ticks += 1
            zero = np.zeros(2)
            theta_imu = zero if self.rpy is None else self.rpy.copy()
            theta_gyro, theta_foot, hip_q = (zero, zero, zero) if self._held is None \
                else self._held
            p_aux, theta_target, x_capture = zero, zero, zero
        # recovery.falling_y: the lateral tilt τ seconds ahead, toward +y.
        fall_y = -(theta_imu[0] + np.float32(self.tau_s) * theta_gyro[0])
        st = self.strategies(theta_target, x_capture, hip_q, walk_phase, dt, fall_y)
        return Output(p_aux, theta_target, x_capture, (self.hip_phase == GOING).astype(np.int64),
                      bool(self.ps_step), int(self.swing_leg), bool(st.pending),
                      st.step_target, bool(st.update), st.hip_offset, self.swing_kp_scale,
                      st.level, theta_imu, theta_gyro.copy(), theta_foot.copy(), readings_ok,
                      *(self._estimate if self._estimate is not None else (None,) * 3),
                      self.step_mode == "state", st.step_t,
                      self.xi_reaim_until if self.step_mode == "state" else 1.0)


TILT_MAX = np.array([math.pi, math.pi / 2])   # |roll|, |pitch|: accel_tilt's ranges


def _clamp_tilt(rpy) -> np.ndarray:
    """θ_IMU kept within the angles it can be: NaN-free in, bounded out."""
    return np.clip(rpy, -TILT_MAX, TILT_MAX)


def _vector(where, name, x, n, what, at_least=False) -> np.ndarray:
    """`x` as a float64 vector of `n` (or at least `n`) numbers, or a ValueError naming it."""
    try:
        v = np.asarray(x, np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"runtime.Controller.{where}: {name} must be {what}, got "
                         f"{type(x).__name__} {x!r:.40}") from None
    if v.ndim != 1 or (v.size < n if at_least else v.size != n):
        raise ValueError(f"runtime.Controller.{where}: {name} must be {what}, got shape "
                         f"{v.shape}")
    return v


def _real(x) -> float | None:
    """`x` as a float if it is one number (not a bool or a string), else None."""
    if isinstance(x, (bool, np.bool_, str, bytes)) or np.ndim(x) != 0:
        return None
    try:
        return float(x)
    except (TypeError, ValueError):
        return None


def _integer(name, x, allowed, what) -> int:
    """`x` as one of the integers `allowed` (an integral float like 2.0 too), or a ValueError
    naming it: 2.7, NaN, a string or True are refused, never rounded."""
    v = _real(x)
    if v is None or not math.isfinite(v) or v != int(v) or int(v) not in allowed:
        raise ValueError(f"runtime.Controller.step: {name} must be {what}, got {x!r}")
    return int(v)


def _check_step_args(gyro, accel, joint_angles, walk_phase, dt, needs_plan=False):
    """`Controller.step`'s arguments as float64 arrays, ints and a float, or a ValueError
    naming the one that is wrong (readings non-finite or out of bounds pass: `step` drops
    those ticks)."""
    w = _vector("step", "gyro", gyro, 3, "3 body rates (rad/s, x y z)")
    a = _vector("step", "accel", accel, 3, "3 specific forces (m/s^2, x y z)")
    q = _vector("step", "joint_angles", joint_angles, 12, "the joint angles in role order, at "
                "least the 12 leg joints", at_least=True)
    if not all(hasattr(walk_phase, k) for k in WalkPhase._fields[:3]):
        raise ValueError(f"runtime.Controller.step: walk_phase must be a WalkPhase(ws, support, "
                         f"on_capture_step), got {type(walk_phase).__name__}")
    ws = _integer("walk_phase.ws", walk_phase.ws, (STOP, DS1, SS, DS2),
                  "one of the integers 0-3 (STOP, DS1, SS, DS2)")
    support = _integer("walk_phase.support", walk_phase.support, (LEFT, RIGHT),
                       "0 (left) or 1 (right)")
    on_step = walk_phase.on_capture_step
    if not (isinstance(on_step, (bool, np.bool_)) or _real(on_step) in (0.0, 1.0)):
        raise ValueError(f"runtime.Controller.step: walk_phase.on_capture_step must be True "
                         f"or False, got {on_step!r}")
    plan_needed = needs_plan
    for name in ("xi_plan", "landing_plan"):
        v = getattr(walk_phase, name, None)
        if plan_needed and v is None:
            raise ValueError(f"runtime.Controller.step: walk_phase.{name} is needed (an export "
                             f"in the state step mode with xi_reference 'plan'), got None")
        if v is not None:
            a2 = np.asarray(v, np.float64) if np.ndim(v) else None
            if a2 is None or a2.shape != (2, 2) or not np.all(np.isfinite(a2)):
                raise ValueError(f"runtime.Controller.step: walk_phase.{name} must be (2, 2) "
                                 f"finite numbers (m, from each sole), got {v!r:.60}")
    dt_s = _real(dt)
    if dt_s is None or not (dt_s > 0 and math.isfinite(dt_s)):
        raise ValueError(f"runtime.Controller.step: dt_s must be a positive number of "
                         f"seconds, got {dt!r}")
    return w, a, q, ws, support, dt_s
