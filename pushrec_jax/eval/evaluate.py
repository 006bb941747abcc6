"""Stability regions compared and drawn: the paper's Fig. 3 (region over 2-D impulses) and
Fig. 5 (pushes during walking, by walk phase).

The sweep itself is `trial.stability_region`; this module names the tables people compare
(none = the bare walk, default = the hand-tuned table, a learned export) and draws them.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import functools
import multiprocessing
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from pushrec_jax import config as config_lib
from pushrec_jax.control import policy, rollout, walk
from pushrec_jax.deploy import export, runtime
from pushrec_jax.sim import physics, sensors
from pushrec_jax.sim import robot as robot_lib
from pushrec_jax.task import trial

COLOURS = {"none": "#888888", "default": "#1f77b4", "learned": "#d62728"}


def named_table(name: str, spec, robot=None):
    """'none', 'default' or a path to an export `.npz` -> (policy, TableSpec): a
    `TableParams` and its spec, or for an MLP export an `mlp.MLPPolicy` and `spec` as given
    (the MLP does not read the table's bins)."""

    if name == "none":
        return policy.zeros(spec), spec
    if name == "default":
        scale = robot.spec.scale if robot is not None else config_lib.Scale()
        return policy.default_table(spec, scale), spec
    ex = export.load(name, robot)
    if ex.policy_kind == "mlp":
        return export.mlp_policy(ex), spec
    return export.table_params(ex), export.table_spec(ex)


def mlp_deadband(name: str) -> float | None:
    """The trigger deadband (`recovery.mlp_deadband`) an MLP export was trained with, to
    score it with (`PushRecoveryEnv.with_mlp_deadband`); None for a table, 'none' or
    'default'. The loader gives schema versions without the field their 0."""
    if name in ("none", "default"):
        return None
    ex = export.load(name)
    return float(ex.recovery["mlp_deadband"]) if ex.policy_kind == "mlp" else None


def region_polygon(region: trial.Region, phase: int = 0) -> np.ndarray:
    """(D + 1, 2) closed polygon of the largest impulses survived, (J_x, J_y) in N*s."""
    a = np.radians(region.directions_deg)
    r = region.max_impulse_ns[phase]
    xy = np.stack([r * np.cos(a), r * np.sin(a)], -1)
    return np.concatenate([xy, xy[:1]])


def plot_regions(regions: dict, path: str | os.PathLike | None = None, title: str = "",
                 ax=None):
    """Draw each named region: with several walk phases, the mean of the phases' radii
    (solid, filled) and the worst phase's, direction by direction (dashed)."""
    import matplotlib  # boundary: the backend is chosen before pyplot loads
    if ax is None and path is not None:
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # boundary: the backend is chosen before pyplot loads

    own = ax is None
    if own:
        fig, ax = plt.subplots(figsize=(5.2, 5.2))
    rmax = 0.1
    # A region without a colour of its own takes the next free one of the cycle, the same
    # for its fill and its line.
    taken = {matplotlib.colors.to_hex(c) for c in COLOURS.values()}
    free = iter(h for h in map(matplotlib.colors.to_hex,
                               plt.rcParams["axes.prop_cycle"].by_key()["color"])
                if h not in taken)
    for name, reg in regions.items():
        c = COLOURS.get(name) or next(free, None)
        n_ph = reg.max_impulse_ns.shape[0]
        area = float(np.mean(reg.area_ns2))
        label = f"{name}: {area:.2f} N²s²" + (f" (mean of {n_ph} phases)" if n_ph > 1 else "")
        if n_ph > 1:
            worst = trial.Region(reg.directions_deg, reg.max_impulse_ns.min(axis=0)[None],
                                 reg.area_ns2, reg.survived, reg.fitness)
            p = region_polygon(worst)
            ax.plot(p[:, 0], p[:, 1], "--", color=c, lw=1, alpha=0.8)
        p = region_polygon(reg, 0) if n_ph == 1 else _mean_polygon(reg)
        ax.fill(p[:, 0], p[:, 1], color=c, alpha=0.15)
        ax.plot(p[:, 0], p[:, 1], "-o", color=c, ms=3, label=label)
        rmax = max(rmax, float(reg.max_impulse_ns.max()))
    lim = 1.1 * rmax
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.set_aspect("equal")
    ax.axhline(0, color="k", lw=0.5)
    ax.axvline(0, color="k", lw=0.5)
    ax.set_xlabel("J_x (N·s), + = push from behind")
    ax.set_ylabel("J_y (N·s), + = push toward the left")
    ax.set_title(title or "Stability region: largest impulse survived")
    ax.legend(loc="lower left", fontsize=8)
    ax.grid(alpha=0.3)
    if own and path is not None:
        fig.tight_layout()
        fig.savefig(path, dpi=120)
        plt.close(fig)
    return ax


def _mean_polygon(reg: trial.Region) -> np.ndarray:
    mean = trial.Region(reg.directions_deg, reg.max_impulse_ns.mean(axis=0)[None],
                        reg.area_ns2, reg.survived, reg.fitness)
    return region_polygon(mean)


# --- the same trials in MuJoCo C, the high level through the NumPy runtime -----------------

def table_controller(cfg, robot, table):
    """The robot runtime (`runtime.Controller`) for a table given as arrays (`none`, `default`),
    through the same export file a trained table would come in."""
    with tempfile.TemporaryDirectory() as d:
        path = export.save(Path(d) / "reference.npz", cfg, robot, table)
        return runtime.Controller.load(path, robot)


class MujocoTrials(NamedTuple):
    """The record of MuJoCo C trials, (len(phase_ticks), len(pushes_ns)) each."""

    fell: np.ndarray       # bool: fell, or went unstable
    unstable: np.ndarray   # bool: a MuJoCo C step went unstable (`physics.mj_step`), a fall


def mujoco_trials(cfg, controller, pushes_ns, phase_ticks=(0,), robot=None, warmup_s=1.0,
                  observe=None) -> np.ndarray:
    """fell (len(phase_ticks), len(pushes_ns)) bool of `mujoco_trial_records`."""
    return mujoco_trial_records(cfg, controller, pushes_ns, phase_ticks, robot, warmup_s,
                                observe).fell


def mujoco_trial_records(cfg, controller, pushes_ns, phase_ticks=(0,), robot=None,
                         warmup_s=1.0, observe=None) -> MujocoTrials:
    """Survival of each push in native MuJoCo (`mujoco.mj_step` at `cfg.sim.dt_s`).

    The protocol of the MJX trials: from the standing keyframe, `warmup_s` of the bare walk
    (standing still, or walking per `cfg.env`) plus `phase_tick` ticks, then a trial of
    `env.trial_s` with the push at `push.time_s`. Each tick: the robot's readings go through
    `controller` (a `runtime.Controller`, or None for the bare walk), its output through the
    JAX walk controller, then `substeps` MuJoCo C steps of the servo law. With
    `sensors.latency_ticks` = L the controller gets the readings L ticks late, as the walk's
    own feedback does (`sensors.update`) and as the MJX trials' high level does; the
    first L come from the start state's latency pipe. No sensor noise is added here.
    `observe(a, b, d, pushed)`, if given, is called after every MuJoCo step of trial (phase
    a, push b) with its `MjData` and whether the push was delivered in that step
    (`capturability.measure_shed`); not after an unstable step.
    A step that trips one of MuJoCo's instability warnings or leaves a non-finite state
    (`physics.mj_step`) ends its trial as a fall, flagged `unstable` (MuJoCo would reset
    the state and go on); a start that went unstable while settling makes every trial from
    it one. A trial that trips none runs exactly as it would without the check.
    """
    robot = robot or robot_lib.load(cfg.robot, dt_s=cfg.sim.dt_s,
                                    leg_contacts=cfg.sim.leg_contacts)
    robot_lib.check_leg_contacts(robot, cfg.sim.leg_contacts)
    loop = _native_loop(cfg, robot)
    warm = int(round(warmup_s / loop.dt))
    fell = np.zeros((len(phase_ticks), len(pushes_ns)), bool)
    unstable = np.zeros_like(fell)
    for a, ph in enumerate(phase_ticks):
        start = _settled(loop, warm + int(ph) + 1)   # as env._make_starts
        for b, push in enumerate(np.asarray(pushes_ns, np.float64)):
            seen = None if observe is None else functools.partial(observe, a, b)
            fell[a, b], unstable[a, b] = _native_trial(loop, controller, start, push, seen)
    return MujocoTrials(fell, unstable)


class _NativeLoop(NamedTuple):
    """What a MuJoCo C trial runs each tick: the model, the JAX walk controller and sensor
    filter (jitted), and the trial's constants from `cfg`."""

    model: mujoco.MjModel
    spec: robot_lib.RobotSpec
    dt: float                  # the control period, s
    substeps: int              # MuJoCo steps per tick
    walk_tick: Callable        # (walk state, obs, WalkInputs) -> (walk state, WalkOutputs)
    sense: Callable            # (sensor state, sensordata, support) -> (sensor state, obs)
    start: Callable            # sensordata -> the start state of the tick loop
    zero: walk.WalkInputs      # the walk's inputs with no high level
    plan: Callable             # walk state -> walk.plan_reference (the state step mode's)
    n_ticks: int               # ticks of a trial
    push_step: int             # the MuJoCo step the push is delivered in
    latency_ticks: int
    tilt_max: float            # fallen past this torso tilt, rad
    low: float                 # ... or below this torso height, m


def _native_loop(cfg, robot) -> _NativeLoop:
    spec = robot.spec
    cfg = config_lib.resolved(cfg, spec.scale)
    params = walk.walk_params(cfg.walk, spec)
    dt = 1.0 / cfg.sim.control_hz
    if cfg.env.walk == "mixed":
        raise ValueError("MuJoCo C trials run one walk: set env.walk to stop or forward "
                         "(a table trained with env.walk=mixed is scored once per walk)")
    vx = cfg.env.walk_vx if cfg.env.walk == "forward" else 0.0
    command = walk.WalkCommand.make(vx, 0.0, 0.0, cfg.env.walk != "stop")
    return _NativeLoop(
        model=robot.model, spec=spec, dt=dt, substeps=cfg.sim.substeps,
        walk_tick=jax.jit(lambda w, o, i: walk.walk_step(params, w, command, i, o, dt)),
        sense=jax.jit(lambda s, sd, sup: sensors.update(cfg.sensors, params.leg, s,
                                                        sensors.read(spec, sd), sup, dt)),
        start=jax.jit(lambda sd: rollout.start_loop(robot, cfg, params,
                                                    rollout._SensorData(sd))),
        zero=walk.WalkInputs.zero(),
        plan=jax.jit(lambda w: walk.plan_reference(params, w)),
        n_ticks=int(round(cfg.env.trial_s / dt)),
        push_step=int(round(cfg.push.time_s / cfg.sim.dt_s)),
        latency_ticks=cfg.sensors.latency_ticks,
        tilt_max=np.radians(cfg.env.fall_tilt_deg),
        low=cfg.env.fall_height * spec.torso_height_m)


def _settled(loop: _NativeLoop, ticks: int):
    """(MjData, walk state, sensor state, obs, unstable) after `ticks` ticks of the bare
    walk from the standing keyframe: a trial's start (`unstable`: a step of it was)."""
    m, spec = loop.model, loop.spec
    d = mujoco.MjData(m)
    d.qpos[:] = spec.qpos_stand
    mujoco.mj_forward(m, d)
    state = loop.start(d.sensordata.copy())
    w, s, obs = state.walk, state.sensors, state.obs
    for _ in range(ticks):
        w, out = loop.walk_tick(w, obs, loop.zero)
        _, unstable = _physics_tick(loop, d, out)
        if unstable:
            return d, w, s, obs, True
        s, obs = loop.sense(s, d.sensordata.copy(), w.support)
    return d, w, s, obs, False


def _native_trial(loop: _NativeLoop, controller, start, push,
                  observe=None) -> tuple[bool, bool]:
    """(fell, unstable) of one trial from `start` (`_settled`), pushed by `push` (N s,
    (x, y)) at `loop.push_step`; `observe(d, pushed)` after every stable MuJoCo step. An
    unstable step ends the trial: (True, True)."""
    d0, w, s, obs, unstable = start
    if unstable:
        return True, True
    d = mujoco.MjData(loop.model)
    d.qpos[:], d.qvel[:], d.act[:] = d0.qpos, d0.qvel, d0.act
    d.time = 0.0
    mujoco.mj_forward(loop.model, d)
    inputs = loop.zero
    if controller is not None:
        controller.reset()
        controller.rpy = np.asarray(s.rpy, np.float64)
        # The readings on their way to the controller, oldest first (sensors._delay).
        pipe = [tuple(np.asarray(x[k], np.float64) for x in s.delayed)
                for k in range(loop.latency_ticks)]
    step_i = 0
    for _ in range(loop.n_ticks):
        w, out = loop.walk_tick(w, obs, inputs)
        step_i, unstable = _physics_tick(loop, d, out, push, step_i, observe)
        if unstable:
            return True, True
        s, obs = loop.sense(s, d.sensordata.copy(), w.support)
        if _fallen(loop, d):
            return True, False
        if controller is not None:
            inputs = _high_level(loop, controller, pipe, d, out, w)
    return False, False


def _physics_tick(loop: _NativeLoop, d, out, push=None, step_i: int = 0,
                  observe=None) -> tuple[int, bool]:
    """One tick's MuJoCo C steps of the servo law toward the walk's targets `out`, pushed
    in step `loop.push_step` (counting from `step_i`) when `push` is given: (the next
    step's index, unstable). The tick stops at an unstable step (`physics.mj_step`)."""
    q_t, kp = np.asarray(out.q_target, np.float64), np.asarray(out.kp_scale, np.float64)
    for _ in range(loop.substeps):
        pushed = push is not None and step_i == loop.push_step
        if physics.mj_step(loop.model, loop.spec, d, q_t, kp, push if pushed else None):
            return step_i + 1, True
        if observe is not None:
            observe(d, pushed)
        step_i += 1
    return step_i, False


def _fallen(loop: _NativeLoop, d) -> bool:
    return fallen(loop.spec, d, loop.tilt_max, loop.low)


def fallen(spec, d, tilt_max: float, low: float) -> bool:
    """Non-finite state, the torso tilted past `tilt_max` rad (`env.fall_tilt_deg`) or below
    `low` m (`env.fall_height` of its standing height): the trials' fall, in MuJoCo C."""
    rot = d.xmat[spec.torso_body_id].reshape(3, 3)
    return bool(not np.all(np.isfinite(d.qpos))
                or np.arccos(np.clip(rot[2, 2], -1, 1)) > tilt_max
                or d.xpos[spec.torso_body_id, 2] < low)


def _high_level(loop: _NativeLoop, controller, pipe: list, d, out, w) -> walk.WalkInputs:
    return runtime_inputs(controller, pipe, d, loop.spec, out, w, loop.dt, loop.plan)[0]


def runtime_inputs(controller, pipe: list, d, spec, out, w, dt: float, plan=None
                   ) -> tuple[walk.WalkInputs, runtime.Output]:
    """The runtime controller's step on the readings `sensors.latency_ticks` ticks old
    (`pipe`, oldest first, takes this tick's from `d`): (the walk's next inputs, the
    runtime's output). `out` and `w` are the walk's output and state of this tick; `plan`
    (w -> `walk.plan_reference`) gives a controller that needs it (`needs_plan`) the walk's
    plan."""
    sd = d.sensordata
    pipe.append((sd[spec.gyro_adr:spec.gyro_adr + 3].copy(),
                 sd[spec.accel_adr:spec.accel_adr + 3].copy(),
                 sd[spec.encoder_adr].copy()))
    gyro, accel, encoders = pipe.pop(0)
    ref = [np.asarray(x, np.float64) for x in plan(w)] if controller.needs_plan else [None] * 2
    r = controller.step(gyro, accel, encoders,
                        runtime.WalkPhase(int(out.ws), int(w.support),
                                          bool(w.overridden & w.active), *ref), dt)
    arms = r.hip_offset * runtime.HIP_SIGN if controller.hip_arms else np.zeros(2)
    return walk.WalkInputs.zero()._replace(
        p_aux=jnp.asarray(r.p_aux, jnp.float32),
        step_override=jnp.asarray(r.step_override),
        step_target=jnp.asarray(r.step_target, jnp.float32),
        step_update=jnp.asarray(r.step_update),
        step_from_sole=jnp.asarray(r.step_from_sole),
        step_keep_body=jnp.asarray(r.step_from_sole),
        reaim_until=jnp.asarray(r.reaim_until, jnp.float32),
        step_t=jnp.asarray(r.step_t, jnp.float32),
        swing_leg=jnp.asarray(r.swing_leg, jnp.int32),
        swing_kp_scale=jnp.asarray(r.swing_kp_scale, jnp.float32),
        hip_offset=jnp.asarray(r.hip_offset, jnp.float32),
        swing_level=jnp.asarray(r.swing_level, jnp.float32),
        arm_offset=jnp.asarray(arms, jnp.float32)), r


class MujocoRegion(NamedTuple):
    """A region swept in MuJoCo C and which of its trials went unstable (all falls)."""

    region: trial.Region
    unstable: np.ndarray   # (phases, directions, magnitudes) bool, as `region.survived`


def mujoco_region(cfg, controller, grid: trial.Grid, robot=None) -> trial.Region:
    """`trial.stability_region`'s sweep with MuJoCo C physics (see `mujoco_trials`)."""
    return mujoco_sweep(cfg, controller, grid, robot).region


def mujoco_sweep(cfg, controller, grid: trial.Grid, robot=None) -> MujocoRegion:
    """`mujoco_region` with its trials' `unstable` flags (`mujoco_trial_records`)."""
    d = np.radians(np.asarray(grid.directions_deg))
    mags = np.asarray(grid.magnitudes_ns)
    pushes = np.stack([np.outer(np.cos(d), mags), np.outer(np.sin(d), mags)], -1).reshape(-1, 2)
    rec = mujoco_trial_records(cfg, controller, pushes, grid.phases, robot)
    shape = (len(grid.phases), len(grid.directions_deg), len(mags))
    return MujocoRegion(trial.region_of(grid, ~rec.fell.reshape(shape), np.zeros(shape)),
                        rec.unstable.reshape(shape))


# --- an export's regions in MuJoCo C, one process per walk phase ---------------------------

class MujocoWalkRegions(NamedTuple):
    """An export's MuJoCo C regions per walk (`mujoco_export_regions`)."""

    area_ns2: dict          # {walk: the mean area over its phases}
    regions: dict           # {walk: trial.Region}
    unstable_trials: int    # trials ended by a MuJoCo instability (counted as falls)


def mujoco_export_regions(path, grids: dict, dt_s: float = 0.0005,
                          workers: int | None = None) -> MujocoWalkRegions:
    """The MuJoCo C region of the table exported at `path`, for each walk of `grids`
    ({walk: trial.Grid}, the phases a walking env's start-state indices; `stop` one
    phase), at physics step `dt_s`, through the robot runtime (`mujoco_sweep`), nominal
    physics and the export's fixed sensor lag. Each (walk, phase) runs in a process of its
    own (up to `workers`, default every core), with JAX on the CPU: the trials are MuJoCo C
    and NumPy, and a GPU stays the parent's."""
    jobs = [(w, p) for w, g in grids.items() for p in g.phases]
    n = max(1, min(len(jobs), workers or os.cpu_count() or 1))
    saved = os.environ.get("JAX_PLATFORMS")
    os.environ["JAX_PLATFORMS"] = "cpu"     # read by each worker as it starts
    try:
        with concurrent.futures.ProcessPoolExecutor(
                n, mp_context=multiprocessing.get_context("spawn")) as pool:
            futures = [pool.submit(_mujoco_phase, str(path), w, grids[w]._replace(phases=(p,)),
                                   float(dt_s)) for w, p in jobs]
            results = [f.result() for f in futures]
    finally:
        if saved is None:
            os.environ.pop("JAX_PLATFORMS", None)
        else:
            os.environ["JAX_PLATFORMS"] = saved
    regions, areas, unstable = {}, {}, 0
    for w, g in grids.items():
        mine = [r for (jw, _), r in zip(jobs, results) if jw == w]
        survived = np.concatenate([s for s, _ in mine])
        unstable += int(sum(u.sum() for _, u in mine))
        regions[w] = trial.region_of(g, survived, np.zeros(survived.shape))
        areas[w] = float(np.mean(regions[w].area_ns2))
    return MujocoWalkRegions(areas, regions, unstable)


def _mujoco_phase(path: str, walk_name: str, grid: trial.Grid, dt_s: float):
    """One worker of `mujoco_export_regions`: (survived, unstable), (1, D, M) each."""
    ex = export.load(path)
    cfg = config_lib.from_dict(config_lib.Config, ex.config)
    s = cfg.sensors
    cfg = dataclasses.replace(
        cfg, env=dataclasses.replace(cfg.env, walk=walk_name),
        sim=dataclasses.replace(cfg.sim, dt_s=dt_s),
        sensors=dataclasses.replace(s, latency_max_ticks=None),
        randomize=dataclasses.replace(cfg.randomize, enabled=False)).validate()
    robot = robot_lib.load(export.robot_of(ex), dt_s=dt_s, leg_contacts=cfg.sim.leg_contacts)
    sweep = mujoco_sweep(cfg, runtime.Controller.load(path, robot), grid, robot)
    return sweep.region.survived, sweep.unstable
