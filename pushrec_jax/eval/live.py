"""The robot live in MuJoCo C, pushed by a person or a script: the viewer's and the
recorder's model (`experiments/viewer.py`), with no window in it.

`LiveRobot` runs what `evaluate.mujoco_trials` runs, one control tick at a time and with no
end: the JAX walk controller (its command changeable while it runs), the sensors' filter
and latency, and the table through the NumPy runtime the robot runs
(`runtime.Controller`), over `mujoco.mj_step` and the servo law. A push is the trials'
push: an impulse on the torso in one physics step. After a reset the robot settles on
the bare walk for `settle_s` (the trials' warm-up) before the table takes over, so a push
then meets the state a trial's push meets. A fall (the trials' test, `evaluate.fallen`)
resets the robot to its standing keyframe `reset_after_s` later.

What a person does is an `Action`: from a key (`KEYS`, `key_action`) or from a script
(`parse_script`: "0.5:push 1.4@90, 2.0:push 1.6@0"). `LiveRobot.apply` carries it out and
`LiveRobot.overlay` gives what the viewer shows (`overlay_lines` as text).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import NamedTuple

import jax
import mujoco
import numpy as np

from pushrec_jax import config as config_lib
from pushrec_jax.control import rollout, walk
from pushrec_jax.deploy import runtime
from pushrec_jax.eval import evaluate
from pushrec_jax.sim import physics, sensors

WS_NAMES = ("STOP", "DS1", "SS", "DS2")
HIP_PHASES = ("idle", "going", "returning")
IMPULSE_STEP_NS = 0.1       # one press of '=' / '-'
IMPULSE_MAX_NS = 5.0        # a push past this is no push a small humanoid meets
SPEED_STEP = 0.04           # m/s per press (the walk clamps to its limits)
TURN_STEP = 0.2             # rad/s per press


class ScriptError(ValueError):
    """A script or an action that cannot be carried out: one line naming what is wrong."""


class Action(NamedTuple):
    """What a person does: `verb` and its numbers or name.

    push (J N s, direction deg: 0 the robot's forward, 90 its left), impulse (ΔJ N s: the
    push the arrow keys give), speed (Δvx m/s), turn (Δvyaw rad/s), walk (vx m/s, vyaw
    rad/s: set and start walking), start, stop, toggle (start or stop walking), table
    (a name of `LiveRobot.tables`), next_table, reset."""

    verb: str
    args: tuple = ()


# GLFW key codes (the viewer's key callback gets these). The MuJoCo viewer binds nearly
# every letter to a rendering flag, so the robot's keys are the ones it leaves free.
KEY_ENTER, KEY_INSERT, KEY_DELETE = 257, 260, 261
KEY_RIGHT, KEY_LEFT, KEY_DOWN, KEY_UP = 262, 263, 264, 265
KEY_PAGE_UP, KEY_PAGE_DOWN, KEY_HOME, KEY_END = 266, 267, 268, 269
KEY_MINUS, KEY_EQUAL = 45, 61

KEYS: dict[int, tuple[str, str]] = {
    KEY_UP: ("push forward", "push_dir 0"),
    KEY_LEFT: ("push to the left", "push_dir 90"),
    KEY_DOWN: ("push backward", "push_dir 180"),
    KEY_RIGHT: ("push to the right", "push_dir 270"),
    KEY_EQUAL: (f"push impulse +{IMPULSE_STEP_NS} N s", f"impulse {IMPULSE_STEP_NS}"),
    KEY_MINUS: (f"push impulse -{IMPULSE_STEP_NS} N s", f"impulse {-IMPULSE_STEP_NS}"),
    KEY_PAGE_UP: (f"walk faster (+{SPEED_STEP} m/s)", f"speed {SPEED_STEP}"),
    KEY_PAGE_DOWN: (f"walk slower / back (-{SPEED_STEP} m/s)", f"speed {-SPEED_STEP}"),
    KEY_HOME: (f"turn left (+{TURN_STEP} rad/s)", f"turn {TURN_STEP}"),
    KEY_END: (f"turn right (-{TURN_STEP} rad/s)", f"turn {-TURN_STEP}"),
    KEY_ENTER: ("start / stop walking", "toggle"),
    KEY_INSERT: ("next table (none, default, the loaded one)", "next_table"),
    KEY_DELETE: ("reset to standing", "reset"),
}
KEY_NAMES = {KEY_UP: "Up", KEY_LEFT: "Left", KEY_DOWN: "Down", KEY_RIGHT: "Right",
             KEY_EQUAL: "=", KEY_MINUS: "-", KEY_PAGE_UP: "PgUp", KEY_PAGE_DOWN: "PgDn",
             KEY_HOME: "Home", KEY_END: "End", KEY_ENTER: "Enter", KEY_INSERT: "Insert",
             KEY_DELETE: "Delete"}


def key_action(key: int, impulse_ns: float) -> Action | None:
    """The action of a key press (None: not one of the robot's keys); an arrow pushes with
    the impulse set now, `impulse_ns`."""
    if key not in KEYS:
        return None
    verb, *rest = KEYS[key][1].split()
    if verb == "push_dir":
        return Action("push", (impulse_ns, float(rest[0])))
    return Action(verb, tuple(float(x) for x in rest))


def key_help() -> list[str]:
    """One line per key, for the terminal and the docs."""
    return [f"{KEY_NAMES[k]:>6}  {what}" for k, (what, _) in KEYS.items()]


# --- scripts -------------------------------------------------------------------------------

SCRIPT_VERBS = {"push": "push J@DEG", "walk": "walk VX [VYAW]", "start": "start",
                "stop": "stop", "table": "table NAME", "reset": "reset"}


def _number(text: str, what: str, entry: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise ScriptError(f"script entry {entry!r}: {what} {text!r} is not a number") from None
    if not math.isfinite(x):
        raise ScriptError(f"script entry {entry!r}: {what} must be finite, got {text!r}")
    return x


def parse_action(text: str, entry: str | None = None) -> Action:
    """One action of a script: "push 1.4@90", "walk 0.12", "walk 0.1 0.3", "stop",
    "start", "table default", "reset"."""
    entry = text if entry is None else entry
    words = text.split()
    if not words or words[0] not in SCRIPT_VERBS:
        got = words[0] if words else ""
        raise ScriptError(f"script entry {entry!r}: unknown action {got!r} (one of "
                          f"{', '.join(SCRIPT_VERBS.values())})")
    verb, rest = words[0], words[1:]
    if verb == "push":
        if len(rest) != 1 or rest[0].count("@") != 1:
            raise ScriptError(f"script entry {entry!r}: push takes J@DEG (N s @ degrees: 0 "
                              f"forward, 90 left), e.g. push 1.4@90")
        mag, deg = rest[0].split("@")
        j = _number(mag, "impulse", entry)
        if not 0 < j <= IMPULSE_MAX_NS:
            raise ScriptError(f"script entry {entry!r}: impulse must be in (0, "
                              f"{IMPULSE_MAX_NS:g}] N s, got {j:g}")
        return Action("push", (j, _number(deg, "direction", entry) % 360.0))
    if verb == "walk":
        if len(rest) not in (1, 2):
            raise ScriptError(f"script entry {entry!r}: walk takes VX [VYAW] (m/s, rad/s)")
        return Action("walk", tuple(_number(x, "speed", entry) for x in rest) + (0.0,) *
                      (2 - len(rest)))
    if verb == "table":
        if len(rest) != 1:
            raise ScriptError(f"script entry {entry!r}: table takes one name")
        return Action("table", (rest[0],))
    if rest:
        raise ScriptError(f"script entry {entry!r}: {verb} takes no arguments")
    return Action(verb)


def parse_script(text: str) -> list[tuple[float, Action]]:
    """"T:ACTION, T:ACTION, ..." -> [(t s, Action)] in time order (entries at one time
    keep their order). Raises `ScriptError` naming the first bad entry."""
    out = []
    for raw in text.split(","):
        entry = raw.strip()
        if not entry:
            continue
        if entry.count(":") != 1:
            raise ScriptError(f"script entry {entry!r}: write it as T:ACTION, e.g. "
                              f"0.5:push 1.4@90")
        t_text, action = entry.split(":")
        t = _number(t_text.strip(), "time", entry)
        if t < 0:
            raise ScriptError(f"script entry {entry!r}: time must be >= 0 s, got {t:g}")
        out.append((t, parse_action(action.strip(), entry)))
    if not out:
        raise ScriptError("the script has no entries (T:ACTION, ...)")
    return sorted(out, key=lambda e: e[0])


# --- the robot -----------------------------------------------------------------------------

@dataclasses.dataclass
class Command:
    """The walk command a person sets: forward speed, turn rate, walking or standing."""

    vx: float = 0.0
    vyaw: float = 0.0
    walking: bool = False


class Push(NamedTuple):
    time_s: float
    impulse_ns: float
    direction_deg: float   # in the robot's frame: 0 forward, 90 left


class Overlay(NamedTuple):
    """What the viewer shows of the robot now (world frame, m; angles in degrees)."""

    time_s: float
    table: str
    ws: str                      # the walk state WS
    ps_hip: tuple[str, str]      # PS_hip, sagittal and lateral
    ps_step: bool                # PS_step
    theta_imu_deg: np.ndarray    # (2,) roll, pitch
    com: np.ndarray              # (2,) the CoM on the floor
    capture_point: np.ndarray    # (2,) ξ = c + ċ τ (the LIPM's instantaneous capture point)
    step_target: np.ndarray | None   # (2,) where the capture step lands (PS_step on)
    footsteps: np.ndarray        # (k, 3) x, y, yaw: the feet now and the next landing
    last_push: Push | None
    fell: bool
    settling: bool               # on the bare walk after a reset, the table not yet asked
    reset_in_s: float | None     # a fallen robot resets itself this much later
    command: Command
    impulse_ns: float            # the push the arrow keys give
    ticks: int                   # control ticks since the start
    physics_steps: int           # MuJoCo steps since the start


class LiveRobot:
    """One robot in MuJoCo C under the walk and a table, one control tick per `tick()`.

    `tables` maps names to runtime controllers (None: the bare walk); `table` is the one it
    starts with. `cfg` gives the walk, the sensors, the time step and the fall test (an
    export's config for its table, or `Config()`).
    """

    def __init__(self, cfg, robot, tables: dict[str, runtime.Controller | None],
                 table: str, reset_after_s: float = 1.5, settle_s: float = 1.0):
        if table not in tables:
            raise ScriptError(f"table {table!r} is not one of {', '.join(tables)}")
        spec = robot.spec
        self.cfg = config_lib.resolved(cfg, spec.scale)
        self.robot, self.spec, self.model = robot, spec, robot.model
        self.tables, self.reset_after_s = dict(tables), float(reset_after_s)
        self.settle_s = float(settle_s)
        params = walk.walk_params(self.cfg.walk, spec)
        self.dt = 1.0 / self.cfg.sim.control_hz
        self.substeps = self.cfg.sim.substeps
        self.tau = float(params.tau)
        self._plan = jax.jit(lambda w: walk.plan_reference(params, w))
        self.v_lo = np.asarray(params.v_lo, np.float64)   # the walk's command limits
        self.v_hi = np.asarray(params.v_hi, np.float64)
        c = self.cfg
        self._walk_tick = jax.jit(
            lambda w, o, i, cmd: walk.walk_step(params, w, cmd, i, o, self.dt))
        self._sense = jax.jit(lambda s, sd, sup: sensors.update(
            c.sensors, params.leg, s, sensors.read(spec, sd), sup, self.dt))
        self._start = jax.jit(lambda sd: rollout.start_loop(robot, c, params,
                                                            rollout._SensorData(sd)))
        self.tilt_max = math.radians(c.env.fall_tilt_deg)
        self.low = c.env.fall_height * spec.torso_height_m
        self.command = Command()
        self.impulse_ns = 1.0
        self.table = table
        self.last_push: Push | None = None
        self.ticks = self.physics_steps = 0
        self.resets = -1
        self.data = mujoco.MjData(self.model)
        self.reset()

    # --- state ---------------------------------------------------------------------------
    @property
    def controller(self) -> runtime.Controller | None:
        return self.tables[self.table]

    @property
    def settling(self) -> bool:
        """The bare walk holds the robot after a reset; the table is not yet asked."""
        return self._settle > 0

    @property
    def time_s(self) -> float:
        """Seconds simulated since the start (resets do not set it back)."""
        return self.ticks * self.dt

    def reset(self) -> None:
        """The standing keyframe, the walk in STOP, the filter on its readings; the command
        and the table stay as they are. The same `MjData` (a viewer holds it)."""
        m, spec, d = self.model, self.spec, self.data
        mujoco.mj_resetData(m, d)
        d.qpos[:] = spec.qpos_stand
        mujoco.mj_forward(m, d)
        start = self._start(d.sensordata.copy())
        self._w, self._s, self._obs = start.walk, start.sensors, start.obs
        self._out = None
        self.fell_at: float | None = None
        self._pending: np.ndarray | None = None
        # Ticks of the bare walk left before the table takes over: the trials' warm-up
        # (`evaluate.mujoco_trials`: warmup_s and one tick).
        self._settle = int(round(self.settle_s / self.dt)) + 1
        self._inputs, self._r = walk.WalkInputs.zero(), None   # runtime.Output once asked
        self.resets += 1

    def _restart_controller(self) -> None:
        """The table's controller from now: no strategy under way, its filter on the walk's
        θ_IMU, the readings on their way as the sensors hold them (as a trial starts)."""
        self._inputs, self._r = walk.WalkInputs.zero(), None
        ctl = self.controller
        if ctl is None or self.settling:
            return
        ctl.reset()
        ctl.rpy = np.asarray(self._s.rpy, np.float64)
        self._pipe = [tuple(np.asarray(x[k], np.float64) for x in self._s.delayed)
                      for k in range(self.cfg.sensors.latency_ticks)]

    def _walk_command(self) -> walk.WalkCommand:
        c = self.command
        return walk.WalkCommand.make(c.vx, 0.0, c.vyaw, c.walking)

    # --- one tick ------------------------------------------------------------------------
    def tick(self) -> None:
        """One control tick: the walk, `substeps` MuJoCo steps (a pending push in the
        first), the sensors, the fall test, the table's next inputs; a robot fallen for
        `reset_after_s` (or a step that went unstable) starts again from standing."""
        w, out = self._walk_tick(self._w, self._obs, self._inputs, self._walk_command())
        self.ticks += 1
        q_t = np.asarray(out.q_target, np.float64)
        kp = np.asarray(out.kp_scale, np.float64)
        for _ in range(self.substeps):
            push, self._pending = self._pending, None
            unstable = physics.mj_step(self.model, self.spec, self.data, q_t, kp, push)
            self.physics_steps += 1
            if unstable:
                self.reset()
                return
        self._w, self._out = w, out
        self._s, self._obs = self._sense(self._s, self.data.sensordata.copy(), w.support)
        if self.fell_at is None and evaluate.fallen(self.spec, self.data, self.tilt_max,
                                                    self.low):
            self.fell_at = self.time_s
        if self.fell_at is not None and self.time_s - self.fell_at >= self.reset_after_s:
            self.reset()
            return
        if self.settling:
            self._settle -= 1
            if not self.settling:
                self._restart_controller()
        elif self.controller is not None:
            self._inputs, self._r = evaluate.runtime_inputs(
                self.controller, self._pipe, self.data, self.spec, out, w, self.dt,
                self._plan)

    def run_for(self, seconds: float) -> None:
        """Ticks until `seconds` more of simulated time have passed."""
        for _ in range(int(round(seconds / self.dt))):
            self.tick()

    # --- what a person does --------------------------------------------------------------
    def heading(self) -> float:
        """The torso's yaw in the world, rad."""
        r = self.data.xmat[self.spec.torso_body_id].reshape(3, 3)
        return math.atan2(r[1, 0], r[0, 0])

    def push(self, impulse_ns: float, direction_deg: float) -> None:
        """Push the torso by `impulse_ns` N s toward `direction_deg` in the robot's frame
        (0 forward, 90 left), in the next tick's first physics step."""
        if not (math.isfinite(impulse_ns) and 0 < impulse_ns <= IMPULSE_MAX_NS):
            raise ScriptError(f"push: impulse must be in (0, {IMPULSE_MAX_NS:g}] N s, got "
                              f"{impulse_ns!r}")
        a = math.radians(direction_deg) + self.heading()
        self._pending = impulse_ns * np.array([math.cos(a), math.sin(a)])
        self.last_push = Push(self.time_s, float(impulse_ns), float(direction_deg) % 360.0)

    def set_table(self, name: str) -> None:
        if name not in self.tables:
            raise ScriptError(f"table {name!r} is not one of {', '.join(self.tables)}")
        self.table = name
        self._restart_controller()

    def apply(self, action: Action) -> None:
        """Carry out `action` (a key's or a script's)."""
        v, a, c = action.verb, action.args, self.command
        lo, hi = self.v_lo, self.v_hi
        if v == "push":
            self.push(*a)
        elif v == "impulse":
            self.impulse_ns = float(np.clip(round(self.impulse_ns + a[0], 3), IMPULSE_STEP_NS,
                                            IMPULSE_MAX_NS))
        elif v == "speed":
            c.vx = float(np.clip(round(c.vx + a[0], 3), lo[0], hi[0]))
        elif v == "turn":
            c.vyaw = float(np.clip(round(c.vyaw + a[0], 3), lo[2], hi[2]))
        elif v == "walk":
            c.vx = float(np.clip(a[0], lo[0], hi[0]))
            c.vyaw = float(np.clip(a[1], lo[2], hi[2]))
            c.walking = True
        elif v in ("start", "stop", "toggle"):
            c.walking = {"start": True, "stop": False, "toggle": not c.walking}[v]
        elif v == "table":
            self.set_table(a[0])
        elif v == "next_table":
            names = list(self.tables)
            self.set_table(names[(names.index(self.table) + 1) % len(names)])
        elif v == "reset":
            self.reset()
        else:
            raise ScriptError(f"unknown action {v!r}")

    # --- what the viewer shows -----------------------------------------------------------
    def _walk_to_world(self):
        """(rotation (2, 2), offset (2,), yaw) from the walk's frame to the world's, anchored
        at the support foot: the plan drawn where the real foot stands."""
        if self._out is None:
            sup, feet = 1, np.asarray(self._w.feet, np.float64)
        else:
            sup, feet = int(self._out.support), np.asarray(self._out.feet, np.float64)
        site = self.spec.sole_site_ids[sup]
        r = self.data.site_xmat[site].reshape(3, 3)
        yaw_world = math.atan2(r[1, 0], r[0, 0])
        dyaw = yaw_world - feet[sup, 2]
        rot = np.array([[math.cos(dyaw), -math.sin(dyaw)], [math.sin(dyaw), math.cos(dyaw)]])
        return rot, self.data.site_xpos[site, :2] - rot @ feet[sup, :2], dyaw

    def overlay(self) -> Overlay:
        d = self.data
        mujoco.mj_subtreeVel(self.model, d)
        com, vel = d.subtree_com[0, :2].copy(), d.subtree_linvel[0, :2].copy()
        rot, off, dyaw = self._walk_to_world()
        if self._out is None:
            feet = np.asarray(self._w.feet, np.float64)
            plan = feet
        else:
            feet = np.asarray(self._out.feet, np.float64)
            plan = np.vstack([feet, np.asarray(self._out.swing_end, np.float64)[None]])
        steps = np.column_stack([plan[:, :2] @ rot.T + off, plan[:, 2] + dyaw])
        r, target = self._r, None
        if r is not None and r.ps_step and self._out is not None:
            body = np.asarray(self._out.body, np.float64)      # x, y, yaw in the walk frame
            c, s = math.cos(body[2]), math.sin(body[2])
            local = np.array([[c, -s], [s, c]]) @ np.asarray(r.step_target, np.float64)
            target = rot @ (body[:2] + local) + off
        ws = WS_NAMES[int(self._out.ws)] if self._out is not None else "STOP"
        ps_hip = (tuple(HIP_PHASES[int(p)] for p in r.ps_hip) if r is not None
                  else ("idle", "idle"))
        reset_in = (None if self.fell_at is None
                    else max(0.0, self.reset_after_s - (self.time_s - self.fell_at)))
        return Overlay(
            time_s=self.time_s, table=self.table, ws=ws, ps_hip=ps_hip,
            ps_step=bool(r.ps_step) if r is not None else False,
            theta_imu_deg=np.degrees(np.asarray(self._obs.theta_imu, np.float64)),
            com=com, capture_point=com + vel * self.tau, step_target=target,
            footsteps=steps, last_push=self.last_push, fell=self.fell_at is not None,
            settling=self.settling,
            reset_in_s=reset_in, command=dataclasses.replace(self.command),
            impulse_ns=self.impulse_ns, ticks=self.ticks, physics_steps=self.physics_steps)


def tables(cfg, robot, params: str | None = None, name: str | None = None
           ) -> dict[str, runtime.Controller | None]:
    """The tables a person switches between: "none" (the bare walk), "default" (the
    hand-tuned table) and, with `params` (an export's path), that table under `name`
    (default: its file name); each a runtime controller as the robot runs it."""
    default = evaluate.named_table("default", cfg.table, robot)[0]
    out = {"none": None, "default": evaluate.table_controller(cfg, robot, default)}
    if params is not None:
        out[name or Path(params).name] = runtime.Controller.load(params, robot)
    return out


def overlay_lines(ov: Overlay) -> list[tuple[str, str]]:
    """The overlay as (label, value) lines."""
    c = ov.command
    push = ("none" if ov.last_push is None else
            f"{ov.last_push.impulse_ns:.2f} N s @ {ov.last_push.direction_deg:.0f} deg, "
            f"{ov.time_s - ov.last_push.time_s:.1f} s ago")
    state = (f"FELL (reset in {ov.reset_in_s:.1f} s)" if ov.fell
             else "settling (bare walk)" if ov.settling else "up")
    return [("table", ov.table), ("time", f"{ov.time_s:.2f} s"), ("robot", state),
            ("WS", ov.ws), ("PS_hip", f"{ov.ps_hip[0]} / {ov.ps_hip[1]}"),
            ("PS_step", "on" if ov.ps_step else "off"),
            ("theta_IMU", f"roll {ov.theta_imu_deg[0]:+.1f}  pitch {ov.theta_imu_deg[1]:+.1f}"
                          f" deg"),
            ("capture pt", f"{ov.capture_point[0]:+.3f} {ov.capture_point[1]:+.3f} m"),
            ("last push", push), ("push (arrows)", f"{ov.impulse_ns:.1f} N s"),
            ("walk", f"{'on' if c.walking else 'off'}  vx {c.vx:+.2f} m/s  "
                     f"vyaw {c.vyaw:+.2f} rad/s")]
