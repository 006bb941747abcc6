"""Push trials (paper Sec. IV.B): reset, one impulse, `env.trial_s` of control, a score.

A trial runs the table policy in closed loop: each tick the high-level controller maps the
latest observation and the walk / strategy phases to A (`policy.act`), the recovery
controllers and the walk turn A into joint targets, MJX steps the physics. Its fitness is
-(mean R over the trial) - fall_penalty * fell, higher is better (DESIGN: fitness sign).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from pushrec_jax import policy, recovery
from pushrec_jax.env import PushRecoveryEnv


class TrialResult(NamedTuple):
    fitness: jnp.ndarray     # -(mean R) - fall_penalty * fell
    mean_r: jnp.ndarray      # mean R over the trial (up to a fall)
    fell: jnp.ndarray        # bool
    fired: jnp.ndarray       # (3,) bool: ankle, hip, step strategies acted


class TrialTrace(NamedTuple):
    theta_imu: jnp.ndarray   # (T, 2)
    theta_gyro: jnp.ndarray  # (T, 2)
    r: jnp.ndarray           # (T,)
    ws: jnp.ndarray          # (T,)
    ps_hip: jnp.ndarray      # (T, 2)
    ps_step: jnp.ndarray     # (T,)
    p_aux: jnp.ndarray       # (T, 2)
    theta_target: jnp.ndarray  # (T, 2)
    x_capture: jnp.ndarray   # (T, 2)
    torso_pos: jnp.ndarray   # (T, 3)
    com: jnp.ndarray         # (T, 3) whole-body CoM
    soles: jnp.ndarray       # (T, 2, 3)
    support: jnp.ndarray     # (T,)
    swing_end: jnp.ndarray   # (T, 3) planned landing of the swing foot, walk frame
    feet: jnp.ndarray        # (T, 2, 3) foot poses at the step's start, walk frame
    fallen: jnp.ndarray      # (T,)


def run(env: PushRecoveryEnv, params: policy.TableParams, impulse_ns, push_step,
        phase_index=0, key=None) -> tuple[TrialResult, TrialTrace]:
    """One trial (traceable: vmap it over params and pushes)."""
    cfg = env.cfg
    key = jax.random.PRNGKey(0) if key is None else key
    state = env.reset_with(key, impulse_ns, push_step, phase_index)
    params = policy.project(params)
    torso = env.spec.torso_body_id

    def body(carry, _):
        c = carry
        action = policy.act(cfg.table, cfg.recovery, params, c.loop.obs, c.ws,
                            recovery.ps_hip(c.recovery), c.recovery.ps_step.astype(jnp.int32))
        new, reward = env.tick(c, action)
        alive = ~c.fallen
        d = new.data
        row = TrialTrace(new.loop.obs.theta_imu, new.loop.obs.theta_gyro,
                         jnp.where(alive, -reward, 0.0), new.ws, recovery.ps_hip(new.recovery),
                         new.recovery.ps_step, action.p_aux, action.theta_target,
                         action.x_capture, d.xpos[torso], d.subtree_com[torso],
                         d.site_xpos[env.spec.sole_site_ids],
                         new.loop.walk.support, new.loop.walk.swing_end, new.loop.walk.feet,
                         new.fallen)
        return new, row

    final, trace = jax.lax.scan(body, state.pipeline_state, None, length=env.n_ticks)
    alive = ~jnp.concatenate([jnp.zeros(1, bool), trace.fallen[:-1]])
    mean_r = jnp.sum(trace.r) / jnp.maximum(jnp.sum(alive), 1)
    fell = final.fallen
    fired = jnp.stack([jnp.any(trace.p_aux != 0), jnp.any(trace.ps_hip > 0),
                       jnp.any(trace.ps_step)])
    fitness = -mean_r - cfg.env.fall_penalty * fell
    return TrialResult(fitness, mean_r, fell, fired), trace
