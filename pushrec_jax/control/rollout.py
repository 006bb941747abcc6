"""Closed-loop walk rollouts on MJX and on MuJoCo C: walk tick -> servo substeps -> repeat.

One control tick = `SimConfig.substeps` physics steps holding the walk's joint targets. The
MJX rollout is one jitted `lax.scan` over ticks (a scan over substeps inside); commands and
recovery inputs are per-tick arrays, so changing them never recompiles. The MuJoCo C rollout
runs the same jitted walk tick in a Python loop around `mujoco.mj_step`, the reference engine.

`Rules` names the functions a tick is built from (the walk step, its landing rule, the
table policy) and whether a scan starts from a batched carry; its defaults are the
controller this package ships, and a probe passes its own variants in.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from pushrec_jax.config import Config
from pushrec_jax.control import policy, walk
from pushrec_jax.sim import physics, sensors
from pushrec_jax.sim.robot import Robot


class Rules(NamedTuple):
    """The rules a closed-loop tick and a trial are built from; the defaults are the
    package's controller. A probe passes variants in (experiments/analysis/step_reach.py:
    a crossover landing, a forced first step). Hashable and static: functions compare by
    identity, so a jit over an env holding the same `Rules` keeps its cache, and the
    default builds the same programs as no `Rules` at all."""

    # (p, state, command, inputs, obs, dt_s, landing) -> (WalkState, WalkOutput)
    walk_step: Callable = walk.walk_step
    # (p, feet, body, support, velocity, inputs, use_override) -> (swing_end, torso_end,
    # zmp_point): where each footstep lands (`walk.plan_landing`, `walk.LandingRule`)
    landing: Callable = walk.plan_landing
    # (spec, rec, params, obs, ws, ps_hip, ps_step) -> policy.Action: the table policy π(Ŝ)
    act: Callable = policy.act
    # A scan starts from a carry batched like its inputs (`batched_like`); False: as it
    # comes (one more trace of the tick per vmap level, experiments/perf/trace_time.py)
    batched_carry: bool = True

    def start_carry(self, tree, *refs):
        """`tree` as a scan's initial carry: `batched_like(tree, *refs)`, or `tree` itself
        when `batched_carry` is off."""
        return batched_like(tree, *refs) if self.batched_carry else tree


class Trace(NamedTuple):
    """Per-tick record of a rollout (leading axis: ticks), world frame unless noted."""

    torso_pos: jnp.ndarray   # (T, 3)
    torso_rot: jnp.ndarray   # (T, 3, 3)
    com: jnp.ndarray         # (T, 3) whole-robot centre of mass
    soles: jnp.ndarray       # (T, 2, 3) sole sites
    ws: jnp.ndarray          # (T,) walk state
    zmp_ref: jnp.ndarray     # (T, 2) reference ZMP, walk frame
    body_ref: jnp.ndarray    # (T, 3) body point and yaw, walk frame
    feet_ref: jnp.ndarray    # (T, 2, 3) foot poses, walk frame
    clamped: jnp.ndarray     # (T,) the command was clamped
    finite: jnp.ndarray      # (T,) physics state is finite
    theta_imu: jnp.ndarray   # (T, 2) IMU roll, pitch estimate
    theta_foot: jnp.ndarray  # (T, 2) support-foot roll, pitch estimate
    support: jnp.ndarray     # (T,) support leg
    foot_rot: jnp.ndarray    # (T, 2, 3, 3) true foot orientations (MuJoCo), left, right


def _record(spec, data, out: walk.WalkOutput, obs: sensors.Observation) -> Trace:
    torso = spec.torso_body_id
    finite = jnp.all(jnp.isfinite(data.qpos)) & jnp.all(jnp.isfinite(data.qvel))
    return Trace(data.xpos[torso], data.xmat[torso], data.subtree_com[torso],
                 data.site_xpos[spec.sole_site_ids], out.ws, out.zmp, out.body, out.feet,
                 out.clamped, finite, obs.theta_imu, obs.theta_foot, out.support,
                 data.xmat[spec.foot_body_ids])


class _SensorData(NamedTuple):
    sensordata: jnp.ndarray


def _noisy(cfg: Config) -> bool:
    s = cfg.sensors
    return bool(s.gyro_noise or s.accel_noise or s.encoder_noise)


class Loop(NamedTuple):
    """The closed loop's carried state apart from the physics."""

    walk: walk.WalkState
    sensors: sensors.SensorState
    obs: sensors.Observation      # the latest sensor observation (drives the next tick)
    reading: sensors.Readings     # the latest raw readings (encoders for the hip strategy)


def start_loop(robot: Robot, cfg: Config, params, data, pipe_length: int | None = None) -> Loop:
    """Walk in STOP and the IMU filter started on the readings of `data` (a latency pipe of
    `pipe_length` readings, default `sensors.latency_ticks`)."""
    reading = sensors.read(robot.spec, data.sensordata)
    sstate = sensors.init(cfg.sensors, reading, pipe_length)
    wstate = walk.initial_state(params)
    _, obs = sensors.update(cfg.sensors, params.leg, sstate, reading, wstate.support, 0.0)
    return Loop(wstate, sstate, obs, reading)


def make_tick(robot: Robot, cfg: Config, rules: Rules = Rules()):
    """One control tick on MJX: walk (from the latest observation) -> substeps -> sensors.

    tick(params, data, loop, command, inputs, key, push_step, impulse_ns, step0,
         variation=None) -> (data, loop, WalkOutput)
    The impulse lands in the physics step whose global index `step0 + i` equals `push_step`.
    `variation` (`physics.Variation`) randomises this tick's masses, friction and P gains.
    The walk is `rules.walk_step` with `rules.landing`.
    """
    spec, nominal, sim = robot.spec, robot.mjx_model, cfg.sim
    dt_control = 1.0 / sim.control_hz
    noisy = _noisy(cfg)

    def tick(params, data, loop: Loop, command, inputs, key, push_step, impulse_ns, step0,
             variation=None):
        wstate, out = rules.walk_step(params, loop.walk, command, inputs, loop.obs, dt_control,
                                      rules.landing)
        model, kp = nominal, out.kp_scale
        if variation is not None:
            model = physics.vary_model(nominal, spec, variation)
            kp = kp * variation.kp_scale

        def one(d, i):
            imp = jnp.where(step0 + i == push_step, impulse_ns, 0.0)
            return physics.mjx_step(model, spec, d, out.q_target, kp, imp), None

        data = jax.lax.scan(one, data, jnp.arange(sim.substeps))[0]
        reading = sensors.read(spec, data.sensordata)
        sstate, obs = sensors.update(cfg.sensors, params.leg, loop.sensors, reading,
                                     wstate.support, dt_control, key if noisy else None)
        return data, Loop(wstate, sstate, obs, reading), out

    return tick


def batched_like(tree, *refs):
    """`tree` exactly, but batched under every vmap that batches any of `refs`.

    Under vmap, `lax.scan` traces its body once with the carry as batched as its initial
    value and again for every carry the body's outputs batch further, until nothing
    changes. A trial's initial state is only partly batched (its tick counter, fall flag
    and recovery state start as constants; nothing starts batched over the tables), and a
    walk starts from one standing robot, so each vmap level would trace the whole MJX tick
    twice. Selecting each leaf against itself under a condition batched like `refs`
    batches it from the start: one trace per level (a tables x pushes trial program traces
    in 10-12 s instead of 15-18 s on a 2-core CPU: experiments/perf/trace_time.py).
    `where(c, x, x)` is `x` whatever `c` is, and XLA folds the select away."""
    c = jnp.asarray(True)
    for ref in jax.tree.leaves(refs):
        ref = jnp.asarray(ref)
        if jax.dtypes.issubdtype(ref.dtype, jax.dtypes.prng_key):
            ref = jax.random.key_data(ref)
        first = jnp.ravel(ref)[0] if ref.size else jnp.asarray(0)
        c = c & (first == first)
    # (`where` hands a size-0 array back unbatched; with no elements any sum is exact.)
    return jax.tree.map(lambda x: jnp.where(c, x, x) if jnp.size(x) else
                        x + jnp.zeros((), jnp.result_type(x)) * c.astype(jnp.result_type(x)),
                        tree)


def make_mjx_rollout(robot: Robot, cfg: Config, rules: Rules = Rules()):
    """Jitted (params, data, commands, inputs, key) -> (data, walk state, Trace).

    Starts the walk and the IMU filter from the standing robot in `data`. commands / inputs:
    `WalkCommand` / `WalkInputs` with a leading ticks axis (their length sets the horizon).
    The tick follows `rules` (`make_tick`).
    """
    tick = make_tick(robot, cfg, rules)
    no_push = jnp.zeros(2)

    def body(carry, xs):
        params, data, loop = carry
        command, inputs, key = xs
        data, loop, out = tick(params, data, loop, command, inputs, key, -1, no_push, 0)
        return (params, data, loop), _record(robot.spec, data, out, loop.obs)

    @jax.jit
    def rollout(params, data, commands, inputs, key):
        loop = start_loop(robot, cfg, params, data)
        keys = jax.random.split(key, commands.walk.shape[0])
        carry0 = rules.start_carry((params, data, loop), params, data.qpos, commands, inputs,
                                   key)
        (_, data, loop), trace = jax.lax.scan(body, carry0, (commands, inputs, keys))
        return data, loop.walk, trace

    return rollout


def make_mjx_walks(robot: Robot, cfg: Config):
    """Jitted (params, commands (B, T), inputs (B, T)) -> Trace (B, T, ...): B closed-loop
    walks, one per row of commands and inputs, all from the standing robot
    (`physics.mjx_stand_data`) with one key, the walk's parameters shared. One vmapped MJX
    call; one compile per (B, T). Notebook 01 and `tests/test_walk_sim.py` run it at
    (4, 500), so either loads the other's program from JAX's persistent cache."""
    one = make_mjx_rollout(robot, cfg)
    data0 = physics.mjx_stand_data(robot)
    key = jax.random.PRNGKey(0)
    return jax.jit(jax.vmap(lambda p, c, i: one(p, data0, c, i, key)[2], in_axes=(None, 0, 0)))


def mujoco_rollout(robot: Robot, cfg: Config, params, commands, inputs, key=None,
                   rules: Rules = Rules()) -> Trace:
    """The same closed loop with MuJoCo C physics (NumPy in, NumPy out); the walk follows
    `rules` (`make_tick`). A step that goes unstable (`physics.mj_step`: MuJoCo would reset
    the state and go on) ends the rollout as a fall: from its tick on, the trace holds the
    last stable tick's record (the start's, before any) with `finite` False."""
    spec, m, sim = robot.spec, robot.model, cfg.sim
    if abs(m.opt.timestep - sim.dt_s) > 1e-12:
        raise ValueError(f"model timestep {m.opt.timestep} differs from sim.dt_s {sim.dt_s}")
    dt_control = 1.0 / sim.control_hz
    noisy = _noisy(cfg)
    key = jax.random.PRNGKey(0) if key is None else key

    @jax.jit
    def walk_tick(params, wstate, obs, command, inputs):
        return rules.walk_step(params, wstate, command, inputs, obs, dt_control, rules.landing)

    @jax.jit
    def sense(params, sstate, sensordata, support, key):
        reading = sensors.read(spec, sensordata)
        return sensors.update(cfg.sensors, params.leg, sstate, reading, support, dt_control,
                              key if noisy else None)

    d = mujoco.MjData(m)
    d.qpos[:] = spec.qpos_stand
    mujoco.mj_forward(m, d)
    loop = jax.jit(lambda p, sd: start_loop(robot, cfg, p, _SensorData(sd)))(params, d.sensordata)
    wstate, sstate, obs = loop.walk, loop.sensors, loop.obs
    rows = []
    n = commands.velocity.shape[0]
    keys = jax.random.split(key, n)
    torso = spec.torso_body_id

    def record(out, finite):
        return Trace(d.xpos[torso].copy(), d.xmat[torso].reshape(3, 3).copy(),
                     d.subtree_com[torso].copy(), d.site_xpos[spec.sole_site_ids].copy(),
                     np.asarray(out.ws), np.asarray(out.zmp), np.asarray(out.body),
                     np.asarray(out.feet), np.asarray(out.clamped), finite,
                     np.asarray(obs.theta_imu), np.asarray(obs.theta_foot),
                     np.asarray(wstate.support),
                     d.xmat[spec.foot_body_ids].reshape(2, 3, 3).copy())

    for i in range(n):
        cmd = jax.tree.map(lambda x: x[i], commands)
        inp = jax.tree.map(lambda x: x[i], inputs)
        wstate, out = walk_tick(params, wstate, obs, cmd, inp)
        q_t, kp = np.asarray(out.q_target, np.float64), np.asarray(out.kp_scale, np.float64)
        held = rows[-1] if rows else record(out, True)
        if any(physics.mj_step(m, spec, d, q_t, kp) for _ in range(sim.substeps)):
            rows += [held._replace(finite=False)] * (n - i)
            break
        sstate, obs = sense(params, sstate, d.sensordata.copy(), wstate.support, keys[i])
        rows.append(record(out, np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all()))
    return Trace(*[np.stack(x) for x in zip(*rows)])


def constant_schedule(n_ticks: int, command: walk.WalkCommand, inputs: walk.WalkInputs | None
                      = None):
    """Per-tick arrays holding one command (and inputs, default zero) for `n_ticks`."""
    inputs = walk.WalkInputs.zero() if inputs is None else inputs
    tile = lambda x: jnp.broadcast_to(x, (n_ticks,) + jnp.shape(x))  # noqa: E731
    return jax.tree.map(tile, command), jax.tree.map(tile, inputs)


def summarize(trace: Trace, commands: walk.WalkCommand, dt_control: float,
              torso_height_m: float) -> dict:
    """Walk metrics: fell, mean body-frame velocities, lateral drift, from a (NumPy) trace."""
    pos = np.asarray(trace.torso_pos)
    rot = np.asarray(trace.torso_rot)
    tilt = np.degrees(np.arccos(np.clip(rot[:, 2, 2], -1, 1)))
    yaw = np.unwrap(np.arctan2(rot[:, 1, 0], rot[:, 0, 0]))
    fell = bool(np.any(tilt > 45.0) or np.any(pos[:, 2] < 0.5 * torso_height_m)
                or not np.all(np.asarray(trace.finite)))
    com = np.asarray(trace.com)
    vel = np.diff(com[:, :2], axis=0) / dt_control
    c, s = np.cos(yaw[1:]), np.sin(yaw[1:])
    v_fwd = c * vel[:, 0] + s * vel[:, 1]
    v_lat = -s * vel[:, 0] + c * vel[:, 1]
    cmd = np.asarray(commands.velocity)[1:]
    duration = dt_control * len(v_fwd)
    return {
        "fell": fell,
        "max_tilt_deg": float(tilt.max()),
        "mean_vx": float(v_fwd.mean()),
        "mean_vy": float(v_lat.mean()),
        "mean_vyaw": float((yaw[-1] - yaw[0]) / duration),
        "lateral_drift_m": float(abs(np.sum((v_lat - cmd[:, 1]) * dt_control))),
        "final_height_m": float(pos[-1, 2]),
        "command_clamped": bool(np.any(np.asarray(trace.clamped))),
    }
