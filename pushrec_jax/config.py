"""Configuration: frozen dataclasses per stage, `--set a.b=value` overrides, JSON round trip.

Every stage has its own dataclass; `Config` holds them all. Shapes (batch sizes, bins,
horizons) are static; numbers may be traced. `validate()` checks everything at config time,
before any compilation, and raises `ConfigError` with one line naming the field.
"""

from __future__ import annotations

import dataclasses
import json
import math
import types
import typing
from typing import Any, NamedTuple


class ConfigError(ValueError):
    """A bad configuration value; the message names the field in one line."""


@dataclasses.dataclass(frozen=True)
class SimConfig:
    """Physics and control timing. The control period is a whole number of physics steps."""

    dt_s: float = 0.002        # physics step (MuJoCo timestep)
    control_hz: float = 50.0   # high-level + walk controller rate (paper: 50 Hz; robot: 60 Hz)
    # The feet collide with each other and so do the shanks (frictionless contact pairs,
    # robot.load): what a crossover step needs (walk.crossover). Off, only the feet touch
    # anything, the floor, and the legs pass through each other.
    leg_contacts: bool = False

    @property
    def substeps(self) -> int:
        """Physics steps per control tick."""
        return int(round(1.0 / (self.control_hz * self.dt_s)))

    def validate(self) -> None:
        _positive(self, "dt_s", "control_hz")
        if not isinstance(self.leg_contacts, bool):
            raise ConfigError(f"sim.leg_contacts must be true or false, got "
                              f"{self.leg_contacts!r}")
        n = 1.0 / (self.control_hz * self.dt_s)
        if abs(n - round(n)) > 1e-6 or round(n) < 1:
            raise ConfigError(
                f"sim: control period 1/{self.control_hz:g} s is not a whole number of "
                f"physics steps of {self.dt_s:g} s ({n:.4g})")


MAX_LATENCY_TICKS = 3   # the longest sensor lag, control ticks (the start states' pipe)


@dataclasses.dataclass(frozen=True)
class SensorConfig:
    """The robot's sensors (paper Sec. III.B): IMU filter, noise, latency."""

    filter_tau_s: float = 1.0     # complementary filter: gyro trusted below, accel above
    com_velocity_tau_s: float = 0.01   # low-pass of the estimated CoM velocity (estimate.py;
                                       # experiments/analysis/estimate_accuracy.py: 0 to 0.05)
    gyro_noise: float = 0.0       # rad/s, standard deviation per reading
    accel_noise: float = 0.0      # m/s^2
    encoder_noise: float = 0.0    # rad
    latency_ticks: int = 0        # readings reach the controller this many ticks late
    # None: every trial has `latency_ticks`. A number: each trial draws its lag uniformly
    # from latency_ticks..latency_max_ticks (with its push, shared by the candidates), for
    # a robot whose lag is known only to a range. MuJoCo C (evaluate.py) runs latency_ticks.
    latency_max_ticks: int | None = None

    def validate(self) -> None:
        _positive(self, "filter_tau_s", "com_velocity_tau_s")
        for n in ("gyro_noise", "accel_noise", "encoder_noise"):
            v = getattr(self, n)
            if not (math.isfinite(v) and v >= 0):
                raise ConfigError(f"sensors.{n} must be >= 0, got {v!r}")
        top = MAX_LATENCY_TICKS
        if self.latency_ticks not in range(top + 1):
            raise ConfigError(f"sensors.latency_ticks must be 0..{top}, got "
                              f"{self.latency_ticks!r}")
        hi = self.latency_max_ticks
        if hi is not None and not (isinstance(hi, int) and self.latency_ticks <= hi <= top):
            raise ConfigError(f"sensors.latency_max_ticks must be None or latency_ticks.."
                              f"{top} ({self.latency_ticks}..{top}), got {hi!r}")


@dataclasses.dataclass(frozen=True)
class WalkConfig:
    """The periodic LIPM walk (paper Sec. III.A).

    Defaults: the DARwIn-OP walk's published values scaled to DARwIn-HP (lengths by
    56 / 45.5 = 1.23, times by its square root so the pendulum stays dynamically similar),
    then tuned on it. A field marked "scaled" is `None` by default: DARwIn-HP's value
    (`SCALED`) scaled to the robot by its leg length, foot size and LIPM time constant
    (`resolved`), so another robot starts where physics says DARwIn-HP's numbers go. The
    other `None`s mean "read from the robot model": the standing torso height, the LIPM
    time constant sqrt(z0 / g) from the standing CoM height, the lateral foot spacing.
    """

    t_step_s: float | None = None   # scaled: 0.28 s (DARwIn-OP 0.25 s * sqrt(1.23))
    ph1: float = 0.1                # end of DS1 (fraction of the step)
    ph2: float = 0.9                # start of DS2
    step_height_m: float | None = None   # scaled: 0.025 m (DARwIn-OP's 0.035 m, 0.043
                                         # scaled, lowered: docs/WALK.md)
    body_height_m: float | None = None   # torso origin above the soles; None: stand keyframe
    tau_s: float | None = None           # LIPM sqrt(z0/g); None: from the standing CoM height
    foot_y_m: float | None = None        # sole from the body midline; None: stand keyframe
    foot_x_m: float | None = None   # scaled: -0.008 m: the feet this far ahead of the
                                    # standing torso offset (tuned)
    support_x_m: float = 0.0        # ZMP point in the support foot, ahead of the sole point
    support_y_m: float = 0.0        # ZMP point in the support foot, toward the midline
    body_tilt_rad: float = 0.0      # torso pitch during the walk (forward positive)
    hip_roll_comp_rad: float = 0.0  # support hip roll added in single support (sag)
    # Servo compliance compensation: each leg's targets are offset by the joint torques that
    # the body weight on that foot needs, divided by the P gain, so the legs hold the plan
    # instead of sagging (1 = full, 0 = off).
    compliance_comp: float = 1.0
    # Gyro stabiliser on the support leg: joint += gain * torso rate (rad per rad/s), for
    # (ankle pitch, ankle roll, hip pitch, hip roll) from (pitch, roll, pitch, roll) rates.
    # Scaled: (0.06, 0.06, 0.03, 0.06) s, with τ.
    gyro_gains: tuple[float, float, float, float] | None = None
    # Foot levelling (paper Sec. II.C): in single support the swing foot is placed for this
    # share of the torso's measured tilt θ_IMU (roll, pitch), so it lands squarely. Pitch
    # stays 0 by default: the torso's pitch error then also moves the landing point, and
    # levelling it out lengthened forward steps by 30 % (docs/WALK.md).
    swing_level: tuple[float, float] = (0.0, 0.0)
    # Scaled: (-0.06, 0.15) m/s, (-0.05, 0.05) m/s, (-0.5, 0.5) rad/s (DARwIn-OP -0.04..0.08,
    # scaled, raised to reach the paper's 12 cm/s).
    vx_limits: tuple[float, float] | None = None
    vy_limits: tuple[float, float] | None = None
    vyaw_limits: tuple[float, float] | None = None
    aux_limit_m: float | None = None   # scaled: 0.03 m: |torso displacement| from p_aux
    # A capture step is quicker than a walk step: the capture point runs away from the pivot
    # as e^{t/τ}, so landing sooner needs a shorter step. Standing region of the default
    # table (16 x 8 grid to 3.2 N s): 6.25 N^2 s^2 at 0.25 s, 7.78 at 0.22, 7.29 at 0.18,
    # 7.16 at 0.14 (docs/WALK.md, the capture step). Scaled: 0.22 s.
    capture_t_step_s: float | None = None
    capture_max_step_m: float | None = None    # scaled: 0.15 m: at most this far ahead /
    capture_min_width_m: float | None = None   # behind; 0.07 m: this wide from the support
    capture_max_width_m: float | None = None   # foot (no crossing: the feet are 81 mm wide,
                                               # scales with the foot width); 0.18 m at most
    aux_return_hz: float | None = None   # scaled: 1.0 Hz: the p_aux displacement relaxes
    # Crossover: a capture step whose landing lies past the support sole's centre line (a
    # push toward the loaded foot) crosses in front of the support foot (behind it when the
    # landing is behind): it lands up to `crossover_max_width_m` beyond that line and at
    # least `crossover_clear_m` ahead of or behind the support sole, clear of its toe or
    # heel, and the swing foot goes there around the support foot: forward first, then
    # across. Needs sim.leg_contacts (the feet and shanks then collide). Scaled: 0.09 m
    # (the foot's width and a centimetre), 0.14 m (its length and a centimetre).
    crossover: bool = False
    crossover_max_width_m: float | None = None
    crossover_clear_m: float | None = None

    def validate(self) -> None:
        for n in ("t_step_s", "step_height_m", "aux_limit_m", "aux_return_hz",
                  "capture_max_step_m", "capture_min_width_m", "capture_max_width_m",
                  "body_height_m", "tau_s", "foot_y_m", "capture_t_step_s",
                  "crossover_max_width_m", "crossover_clear_m"):
            if getattr(self, n) is not None:
                _positive(self, n)
        if not isinstance(self.crossover, bool):
            raise ConfigError(f"walk.crossover must be true or false, got {self.crossover!r}")
        if self.foot_x_m is not None and not math.isfinite(self.foot_x_m):
            raise ConfigError(f"walk.foot_x_m must be a finite number, got {self.foot_x_m!r}")
        lo_w, hi_w = self.capture_min_width_m, self.capture_max_width_m
        if lo_w is not None and hi_w is not None and not lo_w < hi_w:
            raise ConfigError("walk: need capture_min_width_m < capture_max_width_m")
        if self.gyro_gains is not None and (len(self.gyro_gains) != 4 or not all(
                math.isfinite(g) for g in self.gyro_gains)):
            raise ConfigError(f"walk.gyro_gains must be 4 finite numbers, got "
                              f"{self.gyro_gains!r}")
        if not 0.0 < self.ph1 < self.ph2 < 1.0:
            raise ConfigError(
                f"walk: need 0 < ph1 < ph2 < 1, got ph1={self.ph1}, ph2={self.ph2}")
        for n in ("vx_limits", "vy_limits", "vyaw_limits"):
            if getattr(self, n) is None:
                continue
            if len(getattr(self, n)) != 2:
                raise ConfigError(f"walk.{n} must be [lo, hi], got {getattr(self, n)!r}")
            lo, hi = getattr(self, n)
            if not (math.isfinite(lo) and math.isfinite(hi) and lo <= 0.0 <= hi):
                raise ConfigError(f"walk.{n} must be finite with lo <= 0 <= hi, got {(lo, hi)}")


# The walk states WS (paper §III.A), in the order of the table's WS axis (walk.py).
WS_NAMES = ("STOP", "DS1", "SS", "DS2")
STOP, DS1, SS, DS2 = range(len(WS_NAMES))   # the walk state WS (eq. 7) as an index


@dataclasses.dataclass(frozen=True)
class TableSpec:
    """The high-level table's discretisation of Ŝ (paper eq. 14): its shape, so static.

    Each channel (sagittal, lateral) indexes the table by its own components: |θ_IMU|,
    |θ_gyro|, |θ_foot| against the bin edges (n edges: n + 1 bins), and optionally the walk
    state WS, that channel's PS_hip and PS_step.
    """

    imu_edges: tuple[float, ...] = ()    # rad
    gyro_edges: tuple[float, ...] = ()   # rad/s
    foot_edges: tuple[float, ...] = ()   # rad
    use_ws: bool = False
    use_ps_hip: bool = False
    use_ps_step: bool = False

    @property
    def cells(self) -> tuple[int, ...]:
        return (len(self.imu_edges) + 1, len(self.gyro_edges) + 1, len(self.foot_edges) + 1,
                4 if self.use_ws else 1, 2 if self.use_ps_hip else 1,
                2 if self.use_ps_step else 1)

    def validate(self) -> None:
        for n in ("imu_edges", "gyro_edges", "foot_edges"):
            e = getattr(self, n)
            if any(not (math.isfinite(x) and x > 0) for x in e) or list(e) != sorted(set(e)):
                raise ConfigError(f"table.{n} must be positive and increasing, got {e!r}")


TABLE_PRESETS = {
    # 1 cell, 72 numbers: what the paper's 20 trials x 100 episodes can train.
    "small": TableSpec(),
    # 3 x 3 x 2 x 4 x 2 x 2 = 288 cells: for thousands of trials per episode.
    "large": TableSpec(imu_edges=(0.05, 0.15), gyro_edges=(0.5, 1.5), foot_edges=(0.05,),
                       use_ws=True, use_ps_hip=True, use_ps_step=True),
}


STEP_MODES = ("table", "state")   # recovery.step_mode


@dataclasses.dataclass(frozen=True)
class RecoveryConfig:
    """The three low-level strategies (paper Sec. II) and the action's scale."""

    # Fields marked "scaled" are None by default: DARwIn-HP's value scaled to the robot
    # (`SCALED`, `resolved`), as in WalkConfig.
    p_aux_max_m: float | None = None   # scaled: 0.03 m: ankle |p_aux| (half the foot: 64 mm)
    theta_target_max_rad: float = 0.5  # hip: |θ_target|
    x_capture_max_m: float | None = None   # scaled: 0.15 m: step |x_capture| (0.65 legs)
    hip_timeout_s: float | None = None     # scaled: 0.3 s: PS_hip = 1 at most this long
    hip_reach: float = 0.8             # ... or until the hip has moved this share of θ_target
    hip_return_s: float | None = None      # scaled: 0.2 s: then back to the initial angle
    hip_arms: bool = False             # swing the arms with θ_target (off on the real robot)
    swing_kp_scale: float = 0.6        # step: swing-leg servo gain during a capture step
    level_swing: bool = True           # step: level the swing foot with θ_IMU (Sec. II.C)
    # step: a capture step under way takes up an axis (sagittal, lateral) its latched
    # x_capture left at 0 once the table asks for it, re-aiming the foot in the air: a push's
    # direction shows in θ_gyro a few ticks apart (docs/WALK.md).
    step_add_axis: bool = True
    # A continuous policy (the MLP) never outputs an exact 0, and any nonzero θ_target or
    # x_capture fires its strategy. Below this share of the normalised action the two are 0
    # (off), above it rescaled to the full range: the MLP can leave them off, as the table's
    # deadbands do. p_aux (continuous) is left as it is. 0: no deadband (the table ignores it).
    mlp_deadband: float = 0.0
    # step: where the capture step lands. "table": the body point + x_capture, latched (paper
    # eq. 6). "state": from the pivot sole at xi_gain * ξ + x_capture (ξ = c + ċ τ from the
    # state estimate, `estimate.py`), re-aimed every tick in the air, shortened as ξ runs
    # away (e^{t/τ}), and followed by further steps while ξ is outside the support polygon.
    step_mode: str = "table"
    xi_gain: float = 1.0               # state: the share of ξ the landing follows
    # state: "sole": the landing is xi_gain * ξ + x_capture from the pivot sole; "plan":
    # the walk's own landing + xi_gain * (ξ - ξ_plan) + x_capture (ξ_plan: the capture point
    # the walk's plan expects, `walk.plan_reference`), so walking keeps its stride; it
    # does better standing and walking (docs/RESULTS.md, the state step mode).
    xi_reference: str = "plan"
    xi_reaim: bool = True              # state: re-aim at ξ every tick in the air (False:
                                       # the landing latched when the step fires) ...
    # ... while the swing is below this share of its way: a late re-aim leaves the foot no
    # time to get there (the swing leg's servos lag; docs/RESULTS.md, the state step mode).
    xi_reaim_until: float = 0.3
    capture_steps_max: int = 3         # state: capture steps in one recovery at most
    # state: a capture step lasts at least this share of walk.capture_t_step_s (1: never
    # shortened; shorter steps land shorter of their aim under position control).
    capture_t_min_share: float = 1.0

    def validate(self) -> None:
        _positive(self, "theta_target_max_rad", "swing_kp_scale", "hip_reach")
        if self.step_mode not in STEP_MODES:
            raise ConfigError(f"recovery.step_mode must be table or state, got "
                              f"{self.step_mode!r}")
        if not (isinstance(self.xi_gain, (int, float)) and not isinstance(self.xi_gain, bool)
                and math.isfinite(self.xi_gain) and 0.0 <= self.xi_gain <= 2.0):
            raise ConfigError(f"recovery.xi_gain must be in [0, 2], got {self.xi_gain!r}")
        if self.xi_reference not in ("sole", "plan"):
            raise ConfigError(f"recovery.xi_reference must be sole or plan, got "
                              f"{self.xi_reference!r}")
        if not isinstance(self.xi_reaim, bool):
            raise ConfigError(f"recovery.xi_reaim must be true or false, got {self.xi_reaim!r}")
        v = self.xi_reaim_until
        if not (isinstance(v, (int, float)) and not isinstance(v, bool) and 0.0 < v <= 1.0):
            raise ConfigError(f"recovery.xi_reaim_until must be in (0, 1], got {v!r}")
        n = self.capture_steps_max
        if not (isinstance(n, int) and not isinstance(n, bool) and 1 <= n <= 8):
            raise ConfigError(f"recovery.capture_steps_max must be an integer in 1-8, got {n!r}")
        v = self.capture_t_min_share
        if not (isinstance(v, (int, float)) and not isinstance(v, bool) and 0.2 <= v <= 1.0):
            raise ConfigError(f"recovery.capture_t_min_share must be in [0.2, 1], got {v!r}")
        for n in ("p_aux_max_m", "x_capture_max_m", "hip_timeout_s", "hip_return_s"):
            if getattr(self, n) is not None:
                _positive(self, n)
        if not 0.0 <= self.mlp_deadband < 1.0:
            raise ConfigError(f"recovery.mlp_deadband must be in [0, 1), got {self.mlp_deadband!r}")


@dataclasses.dataclass(frozen=True)
class PushConfig:
    """The push of a trial: impulse J (N*s) on the torso CoM for one physics step."""

    time_s: float = 0.5                # into the trial
    impulse_ns: float = 0.0            # |J| (the largest |J| when random)
    direction_deg: float = 0.0         # 0 from behind toward +x, 90 toward +y
    random: bool = False               # reset draws |J| in [0, impulse_ns], any direction
    like_es: bool = False              # reset draws the push as the ES trials do: |J| in
                                       # [es.impulse_min_ns, es.impulse_max_ns], any direction,
                                       # any walk phase (PPO's episodes, train_ppo.py)

    def validate(self) -> None:
        for n in ("time_s", "impulse_ns", "direction_deg"):
            v = getattr(self, n)
            if not math.isfinite(v) or (n != "direction_deg" and v < 0):
                raise ConfigError(f"push.{n} must be a finite non-negative number, got {v!r}")


# env.walk: where the pushes find the robot. `mixed` pushes it standing and walking
# forward in one episode (one table learns both: its WS = STOP cells and its walking ones).
WALKS = ("stop", "inplace", "forward", "mixed")


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """A push trial as a Brax environment."""

    trial_s: float = 2.0               # paper Sec. IV.B
    walk: str = "stop"                 # stop | inplace | forward | mixed (standing and
                                       # walking forward: start state 0 stands, the others
                                       # walk; `stand_share` of the pushes stand)
    stand_share: float = 0.5           # env.walk=mixed: the share of pushes while standing
    walk_vx: float | None = None       # scaled: 0.12 m/s, the forward walking speed (paper
                                       # Fig. 5), with the leg length over τ
    fall_tilt_deg: float = 45.0        # fallen past this torso tilt
    fall_height: float = 0.5           # ... or below this share of the standing torso height
    fall_penalty: float = 10.0         # fitness lost by a fall (in units of mean R)

    def validate(self) -> None:
        _positive(self, "trial_s", "fall_tilt_deg", "fall_height")
        if self.walk not in WALKS:
            raise ConfigError(f"env.walk must be stop, inplace, forward or mixed, got "
                              f"{self.walk!r}")
        v = self.stand_share
        if not (isinstance(v, (int, float)) and not isinstance(v, bool) and 0 < v < 1):
            raise ConfigError(f"env.stand_share must be in (0, 1), got {v!r}")


@dataclasses.dataclass(frozen=True)
class RandomizeConfig:
    """Domain randomisation of each trial's physics (drawn per push, shared by candidates).

    Sensor noise and latency are `sensors.*`, the control rate `sim.control_hz`.
    """

    enabled: bool = False
    mass_frac: float = 0.10                   # link masses (and inertias) x U[1 -/+ frac]
    friction: tuple[float, ...] = (0.5, 1.2)  # foot-floor sliding friction, uniform
    kp_frac: float = 0.15                     # servo P gain per joint x U[1 -/+ frac]

    def validate(self) -> None:
        for n in ("mass_frac", "kp_frac"):
            v = getattr(self, n)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and 0 <= v < 1):
                raise ConfigError(f"randomize.{n} must be in [0, 1), got {v!r}")
        f = self.friction
        if len(f) != 2 or not all(math.isfinite(x) and x > 0 for x in f) or f[0] > f[1]:
            raise ConfigError(f"randomize.friction must be [low, high] with 0 < low <= high, "
                              f"got {f!r}")


@dataclasses.dataclass(frozen=True)
class ESConfig:
    """The optimiser of the table (es.py): its structure is static, its numbers traced."""

    algorithm: str = "kohl_stone"      # kohl_stone (the paper's) | openes
    candidates: int = 20               # perturbed tables per episode
    trials: int = 20                   # trials per episode: candidates x pushes each faces
    sigma: float = 0.1                 # perturbation, in units of each parameter's scale
    learning_rate: float = 0.05        # step of the optax transformation, same units
    optimizer: str = "sgd"             # sgd | adam
    impulse_min_ns: float = 0.8        # training pushes: |J| uniform in [min, max], any
    impulse_max_ns: float = 2.2        # direction, at push.time_s (and any walk phase)
    # The controllers whose table entries the optimiser changes; the others keep their
    # starting values (the default table's hip is off: perturbing it away from its bound
    # only ever turns it on, docs/FINDINGS.md: small budgets).
    learn: tuple[str, ...] = ("ankle", "hip", "step")
    # Update each table entry only from the candidates whose trials read its cell (es.py,
    # visited entries): a large table's cells that few trials reach stop drifting with noise.
    visited_only: bool = False
    # Hold the entries of every (cell, controller, channel, input) that the start table
    # leaves off (saturation 0): the optimiser tunes the strategies the start uses and
    # never switches on a new one (docs/FINDINGS.md: small budgets).
    hold_off: bool = False
    # The walk states WS whose table cells the optimiser changes; the cells of the others
    # keep their starting values. ["STOP"] tunes a table's standing cells and leaves its
    # walking cells (and so its walking region) as they were: needs table.use_ws.
    learn_ws: tuple[str, ...] = WS_NAMES

    @property
    def pushes(self) -> int:
        """Pushes each candidate faces per episode (common random numbers)."""
        return self.trials // self.candidates

    def validate(self) -> None:
        if self.algorithm not in ("kohl_stone", "openes"):
            raise ConfigError(f"es.algorithm must be kohl_stone or openes, got {self.algorithm!r}")
        if self.optimizer not in ("sgd", "adam"):
            raise ConfigError(f"es.optimizer must be sgd or adam, got {self.optimizer!r}")
        if not (isinstance(self.candidates, int) and self.candidates >= 2):
            raise ConfigError(f"es.candidates must be an integer >= 2, got {self.candidates!r}")
        if self.algorithm == "openes" and self.candidates % 2:
            raise ConfigError(f"es.candidates must be even for openes (antithetic pairs), "
                              f"got {self.candidates}")
        if not isinstance(self.trials, int) or self.trials < self.candidates \
                or self.trials % self.candidates:
            raise ConfigError(f"es.trials={self.trials!r} is not a whole multiple of "
                              f"es.candidates={self.candidates} (every candidate faces the "
                              f"same pushes)")
        _positive(self, "sigma", "learning_rate", "impulse_max_ns")
        known = ("ankle", "hip", "step")
        if not self.learn or any(c not in known for c in self.learn) \
                or len(set(self.learn)) != len(self.learn):
            raise ConfigError(f"es.learn must be a non-empty list of distinct controllers from "
                              f"{list(known)}, got {list(self.learn)!r}")
        if not isinstance(self.hold_off, bool):
            raise ConfigError(f"es.hold_off must be true or false, got {self.hold_off!r}")
        if not self.learn_ws or any(w not in WS_NAMES for w in self.learn_ws) \
                or len(set(self.learn_ws)) != len(self.learn_ws):
            raise ConfigError(f"es.learn_ws must be a non-empty list of distinct walk states "
                              f"from {list(WS_NAMES)}, got {list(self.learn_ws)!r}")
        if not isinstance(self.visited_only, bool):
            raise ConfigError(f"es.visited_only must be true or false, got "
                              f"{self.visited_only!r}")
        if not (0 <= self.impulse_min_ns <= self.impulse_max_ns):
            raise ConfigError(f"es: need 0 <= impulse_min_ns <= impulse_max_ns, got "
                              f"{self.impulse_min_ns!r}, {self.impulse_max_ns!r}")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """The episode loop (train.py) and its final evaluation."""

    episodes: int = 100
    # The start: the hand-tuned table (default), zeros, or an exported table (PATH.npz, the
    # table only; its bins must be this config's `table`): go on training the robot's table.
    init: str = "default"
    checkpoint_every: int = 10         # episodes between checkpoints
    region_directions: int = 16        # stability-region grid of the final evaluation
    region_max_ns: float = 3.0
    region_magnitudes: int = 15
    region_phases: int = 4             # walk phases sampled when env.walk is not stop
    # Score the table on a fixed validation set of (C + 1) P pushes at the start and at
    # every checkpoint, and hand over (params.npz) the best so scored, not the last: an
    # episode's few pushes make each step noisy, and the last table is not always the best.
    select_best: bool = True
    # What the validation measures: `pushes`, the mean fitness on (C + 1) P pushes of the
    # training distribution through the episode's program; or `region`, the stability
    # region on the final region's grid (standing and walking for env.walk=mixed: their
    # sum), at `validation_dt_s` (None: the training dt) in a program of its own. A table
    # trained at dt 0.004 is ranked by its region at the scoring dt 0.002 that way.
    validation: str = "pushes"
    validation_dt_s: float | None = None
    # After the final region: the learned table's region in MuJoCo C at this physics step
    # (the reference engine, through the robot runtime; each walk of the run, one process
    # per walk phase), into summary.json's `mujoco`. None: not scored.
    mujoco_dt_s: float | None = None
    # Stop the episode loop after the first episode that ends this many seconds into the
    # run (compile, start states and validation included; a resumed run's earlier calls
    # count): that episode is validated and checkpointed as the last, and the run is
    # finished as after `episodes` (a resume under a larger budget goes on). Time to
    # quality: a table for a wall-clock budget. None: the episodes alone.
    time_budget_s: float | None = None
    # XLA's deterministic GPU ops (`jaxsetup.deterministic_gpu_ops`, set by train_es.py
    # before JAX starts): the same seed trains the same table on the same card, at about
    # half an H100's trials/s on this model (docs/PERFORMANCE.md). CPUs: no change.
    deterministic_gpu: bool = False
    shards: int = 0                    # chunks each episode's trials are cut into, a
                                       # multiple of the devices (0: one per device, the
                                       # fastest); the trials on 1 and D devices match bit
                                       # for bit at equal shards >= 2 D (evaluate_sharded)

    def validate(self) -> None:
        if not isinstance(self.init, str) or (self.init not in ("default", "zeros")
                                              and not self.init.endswith(".npz")):
            raise ConfigError(f"train.init must be default, zeros or a table export "
                              f"PATH.npz, got {self.init!r}")
        for n in ("episodes", "checkpoint_every", "region_directions", "region_magnitudes",
                  "region_phases"):
            v = getattr(self, n)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= 1):
                raise ConfigError(f"train.{n} must be a positive integer, got {v!r}")
        if self.validation not in ("pushes", "region"):
            raise ConfigError(f"train.validation must be pushes or region, got "
                              f"{self.validation!r}")
        for n, what in (("validation_dt_s", "a positive time step in s"),
                        ("mujoco_dt_s", "a positive time step in s"),
                        ("time_budget_s", "a positive number of seconds")):
            v = getattr(self, n)
            if v is not None and not (isinstance(v, (int, float)) and not isinstance(v, bool)
                                      and math.isfinite(v) and v > 0):
                raise ConfigError(f"train.{n} must be {what} or null, got {v!r}")
        if not isinstance(self.deterministic_gpu, bool):
            raise ConfigError(f"train.deterministic_gpu must be true or false, got "
                              f"{self.deterministic_gpu!r}")
        if not isinstance(self.select_best, bool):
            raise ConfigError(f"train.select_best must be true or false, got "
                              f"{self.select_best!r}")
        if not (isinstance(self.shards, int) and not isinstance(self.shards, bool)
                and self.shards >= 0):
            raise ConfigError(f"train.shards must be an integer >= 0, got {self.shards!r}")
        if self.region_directions < 16:
            raise ConfigError(f"train.region_directions must be >= 16, got "
                              f"{self.region_directions}")
        _positive(self, "region_max_ns")


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """Brax PPO on the push env (ppo.py, `experiments/train_ppo.py`): `ppo.train`'s
    arguments, the policy's hidden layers and its initial exploration noise."""

    num_timesteps: int = 40_960        # env steps of the whole run (a restore included)
    num_envs: int = 32
    batch_size: int = 32
    num_minibatches: int = 4
    unroll_length: int = 10
    num_updates_per_batch: int = 4
    num_evals: int = 4                 # evaluations of the deterministic policy, the first
                                       # at step 0: metrics rows, snapshots, saved params
    num_eval_envs: int = 32
    learning_rate: float = 3e-4
    entropy_cost: float = 1e-3
    discounting: float = 0.97
    reward_scaling: float = 0.01
    hidden: tuple[int, ...] = (32, 32)  # the policy MLP's hidden layers (the value's: 64, 64)
    seed: int = 0
    init_std: float = 0.1              # exploration noise (pre-tanh) at the start

    def validate(self) -> None:
        for n in ("num_timesteps", "num_envs", "batch_size", "num_minibatches",
                  "unroll_length", "num_updates_per_batch", "num_evals", "num_eval_envs"):
            v = getattr(self, n)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= 1):
                raise ConfigError(f"ppo.{n} must be >= 1, got {v!r}")
        if (self.batch_size * self.num_minibatches) % self.num_envs:
            raise ConfigError(f"ppo.batch_size x ppo.num_minibatches ({self.batch_size} x "
                              f"{self.num_minibatches}) must be a multiple of ppo.num_envs "
                              f"({self.num_envs})")
        for n in ("learning_rate", "reward_scaling", "init_std"):
            v = getattr(self, n)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ConfigError(f"ppo.{n} must be > 0, got {v!r}")
        if not (isinstance(self.entropy_cost, (int, float)) and math.isfinite(self.entropy_cost)):
            raise ConfigError(f"ppo.entropy_cost must be a finite number, got "
                              f"{self.entropy_cost!r}")
        if not (isinstance(self.discounting, (int, float)) and 0 < self.discounting <= 1):
            raise ConfigError(f"ppo.discounting must be in (0, 1], got {self.discounting!r}")
        if not self.hidden or any(not (isinstance(h, int) and not isinstance(h, bool) and h >= 1)
                                  for h in self.hidden):
            raise ConfigError(f"ppo.hidden must be a non-empty list of positive integers, got "
                              f"{list(self.hidden)!r}")
        if not (isinstance(self.seed, int) and not isinstance(self.seed, bool)):
            raise ConfigError(f"ppo.seed must be an integer, got {self.seed!r}")


# --- defaults that scale with the robot -----------------------------------------------------
G = 9.81   # m/s^2, as lipm.tau_from_height
# DARwIn-HP's sizes, the robot the defaults were tuned on (assets/robots/darwin_hp as
# robot.py reads it; tests/test_robot.py checks these are its numbers to the bit).
REFERENCE_LEG_M = 0.229                 # thigh + shank
REFERENCE_TAU_S = 0.17071067118215347   # sqrt(z0 / g), z0 the standing CoM height 0.2859 m
REFERENCE_FOOT_M = (0.128, 0.0812)      # sole box length, width

# DARwIn-HP's tuned value of every field that is None by default ("scaled"), and what it
# scales with: the leg length L, the LIPM time constant τ, the foot's length or width.
# Dynamic similarity of the LIPM: lengths with L (or the foot), times with τ, speeds with
# L / τ, rates with 1 / τ; a gyro gain (rad per rad/s) is a time.
SCALED: dict[str, tuple[Any, str]] = {
    "walk.t_step_s": (0.28, "time"),
    "walk.step_height_m": (0.025, "leg"),
    "walk.foot_x_m": (-0.008, "foot"),
    "walk.gyro_gains": ((0.06, 0.06, 0.03, 0.06), "time"),
    "walk.vx_limits": ((-0.06, 0.15), "speed"),
    "walk.vy_limits": ((-0.05, 0.05), "speed"),
    "walk.vyaw_limits": ((-0.5, 0.5), "rate"),
    "walk.aux_limit_m": (0.03, "foot"),
    "walk.capture_t_step_s": (0.22, "time"),
    "walk.capture_max_step_m": (0.15, "leg"),
    "walk.capture_min_width_m": (0.07, "width"),
    "walk.capture_max_width_m": (0.18, "leg"),
    "walk.aux_return_hz": (1.0, "rate"),
    "walk.crossover_max_width_m": (0.09, "width"),
    "walk.crossover_clear_m": (0.14, "foot"),
    "recovery.p_aux_max_m": (0.03, "foot"),
    "recovery.x_capture_max_m": (0.15, "leg"),
    "recovery.hip_timeout_s": (0.3, "time"),
    "recovery.hip_return_s": (0.2, "time"),
    "env.walk_vx": (0.12, "speed"),
}


class Scale(NamedTuple):
    """A robot's size relative to DARwIn-HP's (1 each for DARwIn-HP itself)."""

    leg: float = 1.0     # leg length
    time: float = 1.0    # LIPM time constant
    foot: float = 1.0    # foot length
    width: float = 1.0   # foot width

    @staticmethod
    def of(leg_m: float, com_height_m: float, foot_length_m: float,
           foot_width_m: float) -> "Scale":
        tau = math.sqrt(com_height_m / G)
        return Scale(float(leg_m) / REFERENCE_LEG_M, tau / REFERENCE_TAU_S,
                     float(foot_length_m) / REFERENCE_FOOT_M[0],
                     float(foot_width_m) / REFERENCE_FOOT_M[1])

    def factor(self, kind: str) -> float:
        return {"leg": self.leg, "time": self.time, "foot": self.foot, "width": self.width,
                "speed": self.leg / self.time, "rate": 1.0 / self.time}[kind]

    def value(self, key: str):
        """The default of `SCALED` field `key` for this robot."""
        v, kind = SCALED[key]
        k = self.factor(kind)
        return tuple(x * k for x in v) if isinstance(v, tuple) else v * k


def resolved(cfg: "Config", scale: Scale) -> "Config":
    """`cfg` with every scaled field left at None set to DARwIn-HP's value scaled by
    `scale`; a field the user set keeps its value. DARwIn-HP's own (scale 1) are its tuned
    numbers exactly."""
    sections: dict[str, dict[str, Any]] = {}
    for key in SCALED:
        sec, name = key.split(".")
        if getattr(getattr(cfg, sec), name) is None:
            sections.setdefault(sec, {})[name] = scale.value(key)
    return dataclasses.replace(cfg, **{sec: dataclasses.replace(getattr(cfg, sec), **kw)
                                       for sec, kw in sections.items()})


def require_resolved(section, prefix: str) -> None:
    """Raise ConfigError if a scaled field of `section` is still None: a function that has
    no robot in hand (policy.act, recovery.step) needs the numbers `resolved` sets."""
    for key in SCALED:
        sec, name = key.split(".")
        if sec == prefix and getattr(section, name) is None:
            raise ConfigError(f"{key} is not set for a robot: pass config.resolved(cfg, "
                              f"robot.spec.scale) (or set it)")


def resolved_section(section, prefix: str, scale: Scale):
    """One section (`walk`, `recovery`, `env`) of `resolved`."""
    kw = {key.split(".")[1]: scale.value(key) for key in SCALED
          if key.startswith(prefix + ".") and getattr(section, key.split(".")[1]) is None}
    return dataclasses.replace(section, **kw) if kw else section


@dataclasses.dataclass(frozen=True)
class Config:
    """The whole configuration of a run."""

    # The robot: a shipped robot's name (assets/robots/<name>), or a folder or file with its
    # robot.json (sim/robot.py).
    robot: str = "darwin_hp"
    sim: SimConfig = SimConfig()
    sensors: SensorConfig = SensorConfig()
    walk: WalkConfig = WalkConfig()
    table: TableSpec = TABLE_PRESETS["small"]
    recovery: RecoveryConfig = RecoveryConfig()
    push: PushConfig = PushConfig()
    env: EnvConfig = EnvConfig()
    randomize: RandomizeConfig = RandomizeConfig()
    es: ESConfig = ESConfig()
    train: TrainConfig = TrainConfig()
    ppo: PPOConfig = PPOConfig()

    def validate(self) -> "Config":
        if not (isinstance(self.robot, str) and self.robot.strip()):
            raise ConfigError(f"robot must name a robot (a name or a robot.json path), got "
                              f"{self.robot!r}")
        for f in dataclasses.fields(self):
            if f.name != "robot":
                getattr(self, f.name).validate()
        # The push must land on a physics step of the trial, not at its end or past it
        # (every trial pushes: ES trials at es.impulse_*, regions at their grid).
        n_steps = round(self.env.trial_s * self.sim.control_hz) * self.sim.substeps
        if not round(self.push.time_s / self.sim.dt_s) < n_steps:
            raise ConfigError(f"push.time_s={self.push.time_s:g} s must fall inside the trial "
                              f"(env.trial_s={self.env.trial_s:g} s)")
        for name in ("validation_dt_s", "mujoco_dt_s"):
            v = getattr(self.train, name)
            n = 1.0 / (self.sim.control_hz * v) if v is not None else 1.0
            if abs(n - round(n)) > 1e-6 or round(n) < 1:
                raise ConfigError(
                    f"train.{name}: control period 1/{self.sim.control_hz:g} s is not a "
                    f"whole number of physics steps of {v:g} s ({n:.4g})")
        vdt = self.train.validation_dt_s
        if vdt is not None:
            if vdt != self.sim.dt_s and self.train.validation != "region":
                raise ConfigError("train.validation_dt_s needs train.validation=region (the "
                                  "pushes validation runs in the episode's own program)")
        if set(self.es.learn_ws) != set(WS_NAMES) and not self.table.use_ws:
            raise ConfigError(f"es.learn_ws={list(self.es.learn_ws)} needs a table with a "
                              f"walk-state axis (table.use_ws=true, the large table)")
        if self.walk.crossover and not self.sim.leg_contacts:
            raise ConfigError("walk.crossover=true needs sim.leg_contacts=true (a crossover "
                              "step with legs that pass through each other is not a step)")
        if self.es.hold_off and self.train.init == "zeros":
            raise ConfigError("es.hold_off=true with train.init=zeros leaves nothing to learn "
                              "(every entry of the zero table is off)")
        return self


def _positive(obj, *names: str) -> None:
    for n in names:
        v = getattr(obj, n)
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ConfigError(f"{type(obj).__name__}.{n} must be a positive number, got {v!r}")


def _field_type(cls, name: str):
    return typing.get_type_hints(cls)[name]


def _coerce(text: str, typ, key: str):
    """Parse `text` as a value of type `typ` (bool, int, float, str, tuple, or a union of them)."""
    origin = typing.get_origin(typ)
    if origin in (typing.Union, types.UnionType):
        errors = []
        for t in typing.get_args(typ):
            if t is type(None):
                if text.lower() in ("none", "null"):
                    return None
                continue
            try:
                return _coerce(text, t, key)
            except ConfigError as err:
                errors.append(str(err))
        raise ConfigError(errors[0] if errors else f"{key}: cannot parse {text!r}")
    if origin is tuple:
        try:
            items = json.loads(text if text.startswith("[") else f"[{text}]")
        except json.JSONDecodeError:
            raise ConfigError(f"{key}: expected a list like [1, 2], got {text!r}") from None
        args = typing.get_args(typ)
        inner = args[0] if args else str
        return tuple(_coerce(json.dumps(i) if not isinstance(i, str) else i, inner, key)
                     for i in items)
    if typ is bool:
        low = text.lower()
        if low in ("true", "1", "yes", "on"):
            return True
        if low in ("false", "0", "no", "off"):
            return False
        raise ConfigError(f"{key}: expected true or false, got {text!r}")
    if typ is int:
        try:
            return int(text)
        except ValueError:
            pass
        try:                  # a whole number written as a float: 4.1e7, 1000.0
            v = float(text)
        except ValueError:
            v = math.nan
        if math.isfinite(v) and v == int(v):
            return int(v)
        raise ConfigError(f"{key}: expected an integer, got {text!r}")
    if typ is float:
        try:
            return float(text)
        except ValueError:
            raise ConfigError(f"{key}: expected a number, got {text!r}") from None
    if typ is str:
        return text
    raise ConfigError(f"{key}: cannot set a field of type {typ}")


def override(cfg, key: str, text: str):
    """Return `cfg` with the dotted field `key` (e.g. 'sim.dt_s') set from the string `text`."""
    return _set(cfg, key.split("."), text, key)


def _set(cfg, path: list[str], text: str, key: str):
    head, rest = path[0], path[1:]
    names = {f.name for f in dataclasses.fields(cfg)}
    if head not in names:
        where = type(cfg).__name__
        raise ConfigError(f"unknown config key '{key}' ({where} has: {', '.join(sorted(names))})")
    value = getattr(cfg, head)
    if rest:
        if not dataclasses.is_dataclass(value):
            raise ConfigError(f"unknown config key '{key}': '{head}' has no fields")
        return dataclasses.replace(cfg, **{head: _set(value, rest, text, key)})
    if dataclasses.is_dataclass(value):
        raise ConfigError(f"config key '{key}' is a section; set one of its fields")
    return dataclasses.replace(cfg, **{head: _coerce(text, _field_type(type(cfg), head), key)})


def apply_overrides(cfg, assignments: list[str]):
    """Apply `a.b=value` strings in order."""
    for a in assignments:
        key, sep, text = a.partition("=")
        if not sep or not key:
            raise ConfigError(f"override {a!r} must look like section.field=value")
        cfg = override(cfg, key.strip(), text.strip())
    return cfg


def to_dict(cfg) -> dict[str, Any]:
    return dataclasses.asdict(cfg)


def to_json(cfg) -> str:
    return json.dumps(to_dict(cfg), indent=2, sort_keys=True)


def from_dict(cls, data: dict[str, Any]):
    """Build dataclass `cls` from a dict like `to_dict`'s (unknown keys are an error; a
    missing field or section takes its default, so a config written before a section
    existed, e.g. an export's without `ppo`, still loads)."""
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = set(data) - names
    if unknown:
        raise ConfigError(f"{cls.__name__}: unknown keys {sorted(unknown)}")
    kwargs = {}
    for name, value in data.items():
        typ = hints[name]
        if dataclasses.is_dataclass(typ):
            kwargs[name] = from_dict(typ, value)
        elif _is_tuple_type(typ) and value is not None:
            kwargs[name] = tuple(value)
        else:
            kwargs[name] = value
    return cls(**kwargs)


def _is_tuple_type(typ) -> bool:
    """A tuple type, or a union with one (`tuple[float, float] | None`)."""
    if typing.get_origin(typ) in (typing.Union, types.UnionType):
        return any(typing.get_origin(t) is tuple for t in typing.get_args(typ))
    return typing.get_origin(typ) is tuple


def from_json(text: str) -> Config:
    return from_dict(Config, json.loads(text))
