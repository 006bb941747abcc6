"""`PushRecoveryEnv`: one push trial as a Brax environment over MJX.

- obs: S (eq. 8) = θ_IMU (2), θ_gyro (2), θ_foot (2), WS one-hot (4), PS_hip (2), PS_step (1).
- action: A (eq. 9) normalised to [-1, 1]^6: (p_aux, θ_target, x_capture) × (x, y), scaled by
  the recovery limits.
- one control tick = `SimConfig.substeps` physics steps; reward = -R with
  R = |θ_gyro|² + (g / z0) |θ_IMU|² (eq. 10), from the robot's own sensors, and
  -fall_penalty * ticks once on the tick the robot falls (`step`).
- done = fall: torso tilt or height past the thresholds, or any non-finite number, in which
  case the physics state is held at its last finite value (NaN never propagates).
- reset: the standing pose (Sec. IV.B) or, with `env.walk`, a state of the walk at a chosen
  phase of its step (precomputed once); the push (J, N*s) lands at `push.time_s`. With
  `env.walk=mixed` both: start state 0 stands (and stays standing), states 1.. walk
  forward, each trial under its own walk command (`EnvCarry.command`).

The carried state lives in `State.pipeline_state` as an `EnvCarry`, so Brax's auto-reset
restores all of it, not only the physics.

The env holds the `rollout.Rules` its ticks and trials follow (the walk step, its landing
rule, the table policy; default: the package's controller). The start states settle under
the default walk whatever the rules: they carry no push and no recovery input.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pushrec_jax.sim import robot as robot_lib

robot_lib.mjx()  # brax imports MJX, which prints to stdout: import it quietly first
import copy
import dataclasses
import hashlib
import json
import os
from pathlib import Path

import mujoco
from brax.envs.base import Env, State  # noqa: E402

from pushrec_jax import config as config_lib
from pushrec_jax.config import Config  # noqa: E402
from pushrec_jax.control import estimate as estimate_lib, policy, recovery, rollout, walk
from pushrec_jax.sim import kinematics as kin, physics, sensors  # noqa: E402

OBS_SIZE = 13
ACTION_SIZE = 6
WARMUP_S = 1.0   # settling or walking before the reset states are taken


class EnvCarry(NamedTuple):
    data: object                  # mjx.Data
    loop: rollout.Loop
    recovery: recovery.RecoveryState
    ws: jnp.ndarray               # walk state WS of the last tick
    tick: jnp.ndarray             # control ticks since reset
    push_step: jnp.ndarray        # physics step index of the push (-1: none)
    impulse: jnp.ndarray          # (2,) N*s
    fallen: jnp.ndarray           # bool
    key: jnp.ndarray
    variation: physics.Variation  # this trial's masses, friction, P gains (randomize.*)
    command: walk.WalkCommand     # what the walk is asked for (read with env.walk=mixed;
                                  # otherwise the env's one command)
    estimate: estimate_lib.EstimateState  # the state estimate (recovery.step_mode = "state";
                                          # otherwise its initial value, never updated)


def observation(carry: EnvCarry) -> jnp.ndarray:
    """S as a flat vector (eq. 8)."""
    o = carry.loop.obs
    return jnp.concatenate([o.theta_imu, o.theta_gyro, o.theta_foot,
                            jax.nn.one_hot(carry.ws, 4),
                            recovery.ps_hip(carry.recovery).astype(jnp.float32),
                            carry.recovery.ps_step[None].astype(jnp.float32)])


def trigger_deadband(a, deadband):
    """(3, 2) normalised action: the θ_target and x_capture rows are 0 below `deadband`,
    sign(a) (|a| - d) / (1 - d) above (`recovery.mlp_deadband`); p_aux passes."""
    past = jnp.maximum(jnp.abs(a[1:]) - deadband, 0.0) / (1.0 - deadband)
    return a.at[1:].set(jnp.sign(a[1:]) * past)


def scale_action(cfg: Config, a) -> policy.Action:
    """[-1, 1]^6 -> A in metres and radians (θ_target and x_capture through
    `trigger_deadband`)."""
    a = jnp.clip(jnp.nan_to_num(jnp.asarray(a, jnp.float32)), -1.0, 1.0).reshape(3, 2)
    r = cfg.recovery
    a = trigger_deadband(a, r.mlp_deadband)
    return policy.Action(a[0] * r.p_aux_max_m, a[1] * r.theta_target_max_rad,
                         a[2] * r.x_capture_max_m)


class PushRecoveryEnv(Env):
    """A push trial on MJX; see the module docstring."""

    def __init__(self, cfg: Config | None = None, robot: robot_lib.Robot | None = None,
                 rules: rollout.Rules | None = None):
        cfg = (cfg or Config()).validate()
        self.robot = robot or robot_lib.load(cfg.robot, dt_s=cfg.sim.dt_s,
                                             leg_contacts=cfg.sim.leg_contacts)
        robot_lib.check_leg_contacts(self.robot, cfg.sim.leg_contacts)
        # The defaults that scale with the robot, set for this one (config.resolved).
        self.cfg = config_lib.resolved(cfg, self.robot.spec.scale)
        self.spec = self.robot.spec
        self.params = walk.walk_params(self.cfg.walk, self.spec)
        self.dt = 1.0 / self.cfg.sim.control_hz
        self.substeps = self.cfg.sim.substeps
        self.n_ticks = int(round(self.cfg.env.trial_s / self.dt))
        self.rules = rollout.Rules() if rules is None else rules
        self._tick = rollout.make_tick(self.robot, self.cfg, self.rules)
        self.mixed = self.cfg.env.walk == "mixed"
        vx = self.cfg.env.walk_vx if self.cfg.env.walk in ("forward", "mixed") else 0.0
        # The walk's command; with env.walk=mixed the walking trials' (start state 0's
        # trials stand: `stop_command`).
        self.command = walk.WalkCommand.make(vx, 0.0, 0.0, self.cfg.env.walk != "stop")
        self.stop_command = walk.WalkCommand.make(0.0, 0.0, 0.0, False)
        # z0 of eq. 10: the standing CoM height.
        self.g_over_z0 = 9.81 / self.spec.com_height_m
        # Held as NumPy: XLA compiles a trace that closes over these in seconds, but takes
        # minutes over the same values held as device arrays. (Not under
        # `ensure_compile_time_eval`: that runs the tick's constant maths op by op, one
        # small XLA compile each, 20 s more per env.)
        self._starts = _cached_starts(self)

    def with_table(self, spec) -> "PushRecoveryEnv":
        """This env (model, start states) with another table discretisation `spec`: the
        table is read only by the policy, so nothing is rebuilt."""

        return self._with_cfg(dataclasses.replace(self.cfg, table=spec))

    def with_mlp_deadband(self, deadband: float) -> "PushRecoveryEnv":
        """This env with another `recovery.mlp_deadband` (an MLP export's own, to score it
        as it was trained): the start states run with A = 0, which the deadband leaves 0,
        so nothing is rebuilt."""

        rec = dataclasses.replace(self.cfg.recovery, mlp_deadband=float(deadband))
        return self._with_cfg(dataclasses.replace(self.cfg, recovery=rec))

    def with_rules(self, rules: rollout.Rules) -> "PushRecoveryEnv":
        """This env (model, start states) with its ticks and trials following `rules`: the
        start states settle under the default walk, so nothing is rebuilt. Cheap enough to
        call inside a traced function (a rule closing over traced numbers)."""

        other = copy.copy(self)
        other.rules = rules
        other._tick = rollout.make_tick(self.robot, self.cfg, rules)
        return other

    def _with_cfg(self, cfg) -> "PushRecoveryEnv":
        """A shallow copy (model, start states shared) under `cfg`, which must not change
        what the start states depend on."""

        other = copy.copy(self)
        other.cfg = config_lib.resolved(cfg.validate(), self.spec.scale)
        return other

    # --- Brax interface ---------------------------------------------------------------
    @property
    def observation_size(self) -> int:
        return OBS_SIZE

    @property
    def action_size(self) -> int:
        return ACTION_SIZE

    @property
    def backend(self) -> str:
        return "mjx"

    def reset(self, rng) -> State:
        """A trial with the configured push: `push.impulse_ns` toward `push.direction_deg`;
        with `push.random` a draw of |J| in [0, impulse_ns] in any direction; with
        `push.like_es` a draw from the ES trials' distribution (`trial.draw_pushes`: |J| in
        [es.impulse_min_ns, es.impulse_max_ns], any direction, any walk phase)."""
        push, e = self.cfg.push, self.cfg.es
        rng, k_mag, k_dir, k_var = jax.random.split(rng, 4)
        phase = jnp.asarray(0, jnp.int32)
        if push.like_es:
            k_phase = jax.random.fold_in(k_dir, 1)
            mag = jax.random.uniform(k_mag, minval=e.impulse_min_ns, maxval=e.impulse_max_ns)
            a = 2 * jnp.pi * jax.random.uniform(k_dir)
            phase = self.draw_phase(k_phase)
        elif push.random:
            mag = push.impulse_ns * jax.random.uniform(k_mag)
            a = 2 * jnp.pi * jax.random.uniform(k_dir)
        else:
            mag, a = push.impulse_ns, jnp.deg2rad(push.direction_deg)
        impulse = (mag * jnp.stack([jnp.cos(a), jnp.sin(a)])).astype(jnp.float32)
        return self.reset_with(rng, impulse, jnp.asarray(self.push_step(), jnp.int32), phase,
                               variation=self.draw_variation(k_var))

    def step(self, state: State, action) -> State:
        """One tick of A in [-1, 1]^6. reward = -R, and -fall_penalty * ticks once, on the
        tick of a fall: an episode's return is then about the trial's ticks times the ES
        fitness (-mean R - fall_penalty * fell), so falling early never pays."""
        before = state.pipeline_state.fallen
        carry, reward = self.tick(state.pipeline_state, scale_action(self.cfg, action))
        reward = reward - jnp.where(carry.fallen & ~before,
                                    self.cfg.env.fall_penalty * self.n_ticks, 0.0)
        done = carry.fallen.astype(jnp.float32)
        metrics = dict(state.metrics, fell=done, R=-reward)
        return state.replace(pipeline_state=carry, obs=observation(carry), reward=reward,
                             done=done, metrics=metrics)

    # --- what trials use ----------------------------------------------------------------
    def push_step(self, time_s: float | None = None) -> int:
        """Physics step index of a push `time_s` (default `push.time_s`) into the trial."""
        t = self.cfg.push.time_s if time_s is None else time_s
        return int(round(t / self.cfg.sim.dt_s))

    @property
    def n_start_states(self) -> int:
        """Start states to choose from: 1 standing, one per control tick of a walk step
        (env.walk=mixed: 1 standing, then one per tick of a step)."""
        return int(jax.tree.leaves(self._starts)[0].shape[0])

    @property
    def walking_states(self) -> range:
        """The indices of the start states that walk (none standing; 1.. when mixed)."""
        if self.cfg.env.walk == "stop":
            return range(0)
        return range(1 if self.mixed else 0, self.n_start_states)

    def start_states(self):
        """The reset states: standing, or one per control tick over one walk step."""
        return self._starts

    def draw_phase(self, key, shape=()):
        """Start-state indices drawn for trials: uniform over the start states, or with
        env.walk=mixed standing (0) with probability `env.stand_share`, else uniform over
        the walking ones."""
        n = self.n_start_states
        if not self.mixed:
            return jax.random.randint(key, shape, 0, n)
        k_stand, k_phase = jax.random.split(key)
        stand = jax.random.bernoulli(k_stand, self.cfg.env.stand_share, shape)
        return jnp.where(stand, 0, jax.random.randint(k_phase, shape, 1, n)).astype(jnp.int32)

    def command_of(self, phase_index) -> walk.WalkCommand:
        """The walk command of a trial from start state `phase_index` (traced)."""
        if not self.mixed:
            return self.command
        walking = jnp.asarray(phase_index) != 0
        w, s = self.command, self.stop_command
        return walk.WalkCommand(jnp.where(walking[..., None], w.velocity, s.velocity),
                                jnp.where(walking, w.walk, s.walk))

    def draw_variation(self, key) -> physics.Variation:
        """This trial's physics: drawn from `randomize.*` when enabled, else nominal; and its
        sensor lag, drawn when `sensors.latency_max_ticks` is set (`sensors.draw_lag`)."""
        lag = sensors.draw_lag(self.cfg.sensors, jax.random.fold_in(key, 7))
        if self.cfg.randomize.enabled:
            v = physics.draw_variation(self.robot, self.cfg.randomize, key)
        else:
            v = physics.nominal_variation(self.robot)
        return v._replace(latency_ticks=lag)

    def reset_with(self, rng, impulse_ns, push_step, phase_index=0, variation=None) -> State:
        """A trial from start state `phase_index` with a given push (traced numbers).

        The start states were settled with the nominal model and `sensors.latency_ticks`: a
        randomised trial settles into its own masses, gains and lag (`variation`) during the
        `push.time_s` before the push. Their latency pipe holds the last
        `sensors.MAX_LATENCY_TICKS` readings, of which a trial keeps the newest it needs."""
        data, start = jax.tree.map(lambda x: jnp.asarray(x)[phase_index], self.start_states())
        variation = (physics.nominal_variation(self.robot, self.cfg.sensors.latency_ticks)
                     if variation is None else variation)
        loop = start.loop._replace(sensors=sensors.with_lag(
            start.loop.sensors, sensors.pipe_ticks(self.cfg.sensors), variation.latency_ticks))
        carry = EnvCarry(data, loop, recovery.initial_state(), start.walk_ws,
                         jnp.asarray(0, jnp.int32), jnp.asarray(push_step, jnp.int32),
                         jnp.asarray(impulse_ns, jnp.float32), jnp.asarray(False), rng,
                         variation, self.command_of(phase_index), estimate_lib.initial_state())
        zero = jnp.zeros((), jnp.float32)
        return State(carry, observation(carry), zero, zero, {"fell": zero, "R": zero}, {})

    def tick(self, carry: EnvCarry, action: policy.Action) -> tuple[EnvCarry, jnp.ndarray]:
        """One control tick with an action A in physical units; returns (carry, reward)."""
        loop = carry.loop
        legs = kin.leg_angles(loop.reading.encoders[:12].reshape(2, 6), self.params.leg)
        hip_q = jnp.stack([legs[:, 2].mean(), legs[:, 1].mean()])
        est = carry.estimate
        if self.cfg.recovery.step_mode == "state":   # the estimate from the lagged readings
            est, _ = estimate_lib.update(est, loop.obs.theta_imu, loop.obs.encoders,
                                         loop.walk.support, self.dt, self.params.tau,
                                         self.cfg.sensors.com_velocity_tau_s, self.params.leg,
                                         self.spec.mass)
        rstate, inputs = recovery.step(self.cfg.recovery, carry.recovery, action, hip_q,
                                       loop.walk, carry.ws, self.dt,
                                       recovery.falling_y(loop.obs, self.params.tau),
                                       est, recovery.step_geometry(self.params),
                                       walk.plan_reference(self.params, loop.walk)
                                       if self.cfg.recovery.xi_reference == "plan" else None)
        key, sub = jax.random.split(carry.key)
        # Nominal trials skip the model edit altogether.
        variation = carry.variation if self.cfg.randomize.enabled else None
        # One command for every trial (a constant of the program), but with env.walk=mixed.
        command = carry.command if self.mixed else self.command
        data, new_loop, out = self._tick(self.params, carry.data, loop, command, inputs,
                                         sub, carry.push_step, carry.impulse,
                                         carry.tick * self.substeps, variation)
        ok = (jnp.all(jnp.isfinite(data.qpos)) & jnp.all(jnp.isfinite(data.qvel))
              & jnp.all(jnp.isfinite(new_loop.obs.theta_imu)))
        # NaN guard: a non-finite step is dropped (the last finite state is kept) and ends
        # the trial as a fall.
        data = jax.tree.map(lambda n, o: jnp.where(ok, n, o), data, carry.data)
        new_loop = jax.tree.map(lambda n, o: jnp.where(ok, n, o), new_loop, loop)
        rot = data.xmat[self.spec.torso_body_id]
        tilt = physics.torso_tilt_rad(rot)
        height = data.xpos[self.spec.torso_body_id, 2]
        fell = (carry.fallen | ~ok | (tilt > math.radians(self.cfg.env.fall_tilt_deg))
                | (height < self.cfg.env.fall_height * self.spec.torso_height_m))
        o = new_loop.obs
        r = jnp.sum(o.theta_gyro**2) + self.g_over_z0 * jnp.sum(o.theta_imu**2)
        reward = jnp.where(ok, -r, 0.0)
        new = EnvCarry(data, new_loop, rstate, out.ws, carry.tick + 1, carry.push_step,
                       carry.impulse, fell, key, carry.variation, carry.command, est)
        return new, reward

    # --- the start states -----------------------------------------------------------------
    def _make_starts(self):
        """Standing: the keyframe after `WARMUP_S` of settling under the walk's STOP pose (the
        servos' compliance compensation moves the joints off the keyframe). Walking: one
        state per tick over one step, after `WARMUP_S` of walking. Mixed: the standing state,
        then the walking ones."""
        per_step = int(round(float(self.params.t_step) / self.dt))
        tick = jax.jit(rollout.make_tick(self.robot, self.cfg))     # the default walk
        if self.cfg.env.walk == "stop":
            return self._settle(tick, self.command, 1)
        if not self.mixed:
            return self._settle(tick, self.command, per_step)
        return jax.tree.map(lambda a, b: jnp.concatenate([a, b]),
                            self._settle(tick, self.stop_command, 1),
                            self._settle(tick, self.command, per_step))

    def _settle(self, tick, command: walk.WalkCommand, n_states: int):
        """`n_states` states, one per `tick` (the jitted default tick), after `WARMUP_S`
        under `command` (stacked)."""
        data0 = physics.mjx_stand_data(self.robot)
        loop0 = rollout.start_loop(self.robot, self.cfg, self.params, data0,
                                   sensors.MAX_LATENCY_TICKS)
        zero = walk.WalkInputs.zero()
        # Committed to the device from the first call: the tick's outputs are, and a first
        # call on uncommitted inputs would compile the tick a second time (30 s on a CPU).
        data, loop = jax.device_put((data0, loop0), jax.local_devices()[0])
        key = jax.random.PRNGKey(0)
        warm = int(round(WARMUP_S / self.dt))
        states = []
        for i in range(warm + n_states):
            data, loop, out = tick(self.params, data, loop, command, zero, key, -1,
                                   jnp.zeros(2), 0)
            if i >= warm:
                states.append((data, _Start(loop, out.ws)))
        return jax.tree.map(lambda *x: jnp.stack(x), *states)


class _Start(NamedTuple):
    loop: rollout.Loop
    walk_ws: jnp.ndarray


# Config sections that never reach the start states (the walk settles with no push, no
# table, no recovery input, no optimiser and the nominal physics): a change to them keeps
# the cached states. Of `env`, the settling walk reads only `walk` and `walk_vx`: the
# trial's length and its fall test come after the start. Of `sensors`, the trials' range of
# lags is not read: the start states' pipe is always `sensors.MAX_LATENCY_TICKS` long.
_NOT_IN_STARTS = ("es", "train", "table", "push", "recovery", "randomize")
_ENV_IN_STARTS = ("walk", "walk_vx")
_SENSORS_NOT_IN_STARTS = ("latency_max_ticks",)


def starts_cache_key(env: "PushRecoveryEnv") -> str:
    """What the start states depend on, hashed: the compiled model (every number of it),
    the config sections they read, this package's source, the JAX and MuJoCo versions and
    the device kind (XLA rounds differently on each backend)."""



    h = hashlib.sha256()
    m = env.robot.model
    buf = np.zeros(mujoco.mj_sizeModel(m), np.uint8)
    mujoco.mj_saveModel(m, None, buf)
    h.update(buf.tobytes())
    cfg = {k: v for k, v in config_lib.to_dict(env.cfg).items() if k not in _NOT_IN_STARTS}
    cfg["env"] = {k: cfg["env"][k] for k in _ENV_IN_STARTS}
    cfg["sensors"] = {k: v for k, v in cfg["sensors"].items() if k not in _SENSORS_NOT_IN_STARTS}
    h.update(json.dumps(cfg, sort_keys=True).encode())
    package = Path(__file__).resolve().parents[1]
    for src in sorted(package.rglob("*.py")):
        h.update(str(src.relative_to(package)).encode())
        h.update(src.read_bytes())
    dev = jax.devices()[0]
    h.update(f"{jax.__version__} {mujoco.__version__} {dev.platform} {dev.device_kind}"
             .encode())
    return h.hexdigest()[:32]


_STARTS_TEMPLATES: dict = {}   # starts_cache_key -> the start states' shapes (eval_shape)


def _cached_starts(env: "PushRecoveryEnv"):
    """The start states as NumPy, from the disk cache beside JAX's persistent compilation
    cache when one is set (`jaxsetup.enable_compilation_cache`), else computed.

    Computing them compiles an unbatched tick (about 25 s on a CPU, 50 s on an H100); the
    cached file holds exactly the arrays that computing them gives, so a cached env is the
    same env. Written atomically: concurrent processes (pytest workers) may race harmlessly.
    """

    where = jax.config.jax_compilation_cache_dir
    path = None
    if where:
        key = starts_cache_key(env)
        path = Path(where).parent / "starts" / f"{key}.npz"
        if path.exists():
            try:
                with np.load(path) as z:
                    leaves = [z[f"a{i}"] for i in range(len(z.files))]
                # Traces the settling walk (2-7 s on a CPU): once per key and process.
                if key not in _STARTS_TEMPLATES:
                    _STARTS_TEMPLATES[key] = jax.eval_shape(env._make_starts)
                template = _STARTS_TEMPLATES[key]
                treedef = jax.tree.structure(template)
                if treedef.num_leaves == len(leaves) and all(
                        t.shape == x.shape and t.dtype == x.dtype
                        for t, x in zip(jax.tree.leaves(template), leaves)):
                    return jax.tree.unflatten(treedef, leaves)
            except (OSError, ValueError, KeyError):
                pass        # unreadable or stale: compute and overwrite
    starts = jax.tree.map(np.asarray, jax.device_get(env._make_starts()))
    if path is not None:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(f".{os.getpid()}.tmp.npz")
            np.savez(tmp, **{f"a{i}": x for i, x in enumerate(jax.tree.leaves(starts))})
            os.replace(tmp, path)
        except OSError:
            pass            # a read-only cache only costs the next run the compile
    return starts


def push_impulse(magnitude_ns, direction_deg):
    """J (2,) from |J| and the direction (0 from behind toward +x, 90 toward +y)."""
    a = np.radians(direction_deg)
    return np.stack([magnitude_ns * np.cos(a), magnitude_ns * np.sin(a)], -1)
