"""Brax PPO on `PushRecoveryEnv` (the CLI is `experiments/train_ppo.py`).

`run` calls Brax's own `ppo.train` unchanged, with one custom training wrapper
(`RedrawPushWrapper`): Brax's auto-reset replays each env's first state, so every episode of
an env would face the same push; here a finished episode restarts from a fresh
`env.reset`, i.e. a fresh push from the ES trials' distribution (`push.like_es`). It then
exports the deterministic policy (`mlp.from_brax`), scores it on the same stability-region
grid as `train.finish` and writes the same run folder.
"""

from __future__ import annotations

import csv
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

from pushrec_jax import export, mlp, policy, trial
from pushrec_jax import config as config_lib
from pushrec_jax.env import PushRecoveryEnv

from brax.envs.base import State, Wrapper  # noqa: E402  (after env: MJX imported quietly)
from brax.envs.wrappers.training import EpisodeWrapper, VmapWrapper  # noqa: E402

METRIC_FIELDS = ("step", "eval_return", "eval_fall_rate", "eval_episode_length", "wall_s",
                 "steps_per_s")


class RedrawPushWrapper(Wrapper):
    """Auto-reset that draws a new episode (a new push) instead of replaying the first."""

    def reset(self, rng) -> State:
        state = self.env.reset(rng)
        state.info["reset_key"] = jax.vmap(lambda k: jax.random.fold_in(k, 7))(rng)
        return state

    def step(self, state: State, action) -> State:
        if "steps" in state.info:
            steps = jnp.where(state.done, jnp.zeros_like(state.info["steps"]),
                              state.info["steps"])
            state.info.update(steps=steps)
        state = state.replace(done=jnp.zeros_like(state.done))
        state = self.env.step(state, action)
        keys = jax.vmap(jax.random.split)(state.info["reset_key"])
        fresh = self.env.reset(keys[:, 0])

        def where_done(new, old):
            d = jnp.reshape(state.done, (-1,) + (1,) * (new.ndim - 1)) > 0
            return jnp.where(d, new, old)

        pipeline = jax.tree.map(where_done, fresh.pipeline_state, state.pipeline_state)
        obs = where_done(fresh.obs, state.obs)
        state.info["reset_key"] = keys[:, 1]
        return state.replace(pipeline_state=pipeline, obs=obs)


def wrap_for_training(env, episode_length=1000, action_repeat=1, randomization_fn=None):
    """Brax's `envs.training.wrap`, with `RedrawPushWrapper` as the auto-reset."""
    if randomization_fn is not None:
        raise ValueError("ppo: Brax's randomization_fn is not used; set randomize.* instead")
    return RedrawPushWrapper(EpisodeWrapper(VmapWrapper(env), episode_length, action_repeat))


def train_policy(env: PushRecoveryEnv, c: dict, progress_fn=None, params_fn=None):
    """Brax PPO with the settings `c` (train_ppo.PPO_DEFAULTS keys) ->
    (mlp.MLPPolicy, make_policy, brax params). `params_fn(step, policy)` sees the
    deterministic policy at every evaluation."""
    import functools

    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.ppo import train as ppo_train

    from pushrec_jax.jaxsetup import brax_pmap_compat

    brax_pmap_compat()

    factory = functools.partial(ppo_networks.make_ppo_networks,
                                policy_hidden_layer_sizes=tuple(c["hidden"]),
                                value_hidden_layer_sizes=(64, 64))
    make_policy, params, _ = ppo_train.train(
        environment=env, num_timesteps=int(c["num_timesteps"]),
        episode_length=env.n_ticks, num_envs=int(c["num_envs"]),
        batch_size=int(c["batch_size"]), num_minibatches=int(c["num_minibatches"]),
        unroll_length=int(c["unroll_length"]),
        num_updates_per_batch=int(c["num_updates_per_batch"]),
        num_evals=int(c["num_evals"]), num_eval_envs=int(c["num_eval_envs"]),
        learning_rate=float(c["learning_rate"]), entropy_cost=float(c["entropy_cost"]),
        discounting=float(c["discounting"]), reward_scaling=float(c["reward_scaling"]),
        normalize_observations=True, network_factory=factory, seed=int(c["seed"]),
        wrap_env_fn=wrap_for_training, progress_fn=progress_fn or (lambda *_: None),
        policy_params_fn=(lambda step, _, p: params_fn(int(step), mlp.from_brax(p[0], p[1])))
        if params_fn else (lambda *_: None))
    return mlp.from_brax(params[0], params[1]), make_policy, params


def run(cfg, c: dict, out, progress: bool = True, figure: bool = True, robot=None) -> dict:
    """Train, export, score; write the run folder `out`; return the summary."""
    from pushrec_jax import train

    t_start = time.perf_counter()
    out = train.check_out_dir(out)
    (out / "config.json").write_text(json.dumps({"ppo": {k: (list(v) if isinstance(v, tuple)
                                                             else v) for k, v in c.items()},
                                                 "config": json.loads(
                                                     config_lib.to_json(cfg))}, indent=1))
    env = PushRecoveryEnv(cfg, robot)
    rows: list[dict] = []
    bar = None
    if progress:
        from tqdm.auto import tqdm
        bar = tqdm(total=int(c["num_timesteps"]), unit="step", unit_scale=True,
                   dynamic_ncols=True)
    fj = open(out / "metrics.jsonl", "w")
    fc = open(out / "metrics.csv", "w", newline="")
    writer = csv.DictWriter(fc, fieldnames=METRIC_FIELDS)
    writer.writeheader()
    last = {"t": time.perf_counter(), "step": 0}

    def on_eval(step, metrics):
        now = time.perf_counter()
        row = dict(step=int(step),
                   eval_return=float(metrics.get("eval/episode_reward", np.nan)),
                   eval_fall_rate=float(metrics.get("eval/episode_fell", np.nan)),
                   eval_episode_length=float(metrics.get("eval/avg_episode_length", np.nan)),
                   wall_s=now - t_start,
                   steps_per_s=(int(step) - last["step"]) / max(now - last["t"], 1e-9))
        last.update(t=now, step=int(step))
        rows.append(row)
        fj.write(json.dumps(row) + "\n")
        fj.flush()
        writer.writerow(row)
        fc.flush()
        if bar is not None:
            bar.update(int(step) - bar.n)
            bar.set_postfix(ret=f"{row['eval_return']:.0f}",
                            falls=f"{row['eval_fall_rate']:.0%}")

    try:
        # The policy at every evaluation, exported: the region-against-budget curves.
        def snapshot(step, pol):
            export.save(out / "snapshots" / f"step_{step:010d}.npz", cfg, env.robot, pol)

        learned, _, _ = train_policy(env, c, on_eval, snapshot)
    finally:
        fj.close()
        fc.close()
        if bar is not None:
            bar.close()
    train_s = time.perf_counter() - t_start
    for leaf in jax.tree.leaves(learned):
        if not np.all(np.isfinite(np.asarray(leaf))):
            raise FloatingPointError("ppo: the trained policy holds non-finite numbers; "
                                     "nothing exported")
    export.save(out / "params.npz", cfg, env.robot, learned)
    grid = train.region_grid(cfg, env)
    t0 = time.perf_counter()
    tables = {"none": policy.zeros(cfg.table), "default": policy.default_table(cfg.table)}
    regions = dict(zip(tables, trial.stability_region(
        env, jax.tree.map(lambda *x: jnp.stack(x), *tables.values()), grid)))
    regions["learned"] = trial.stability_region(env, jax.tree.map(lambda x: x[None], learned),
                                                grid)[0]
    region_s = time.perf_counter() - t0
    grid_fitness = {k: float(np.mean(r.fitness)) for k, r in regions.items()}
    summary = {
        "algorithm": "ppo",
        "env_steps": int(rows[-1]["step"]) if rows else 0,
        "evals": len(rows),
        # No starting table: the first figure is the bare walk's (a zero action).
        "fitness_first": round(grid_fitness["none"], 4),
        "fitness_last": round(grid_fitness["learned"], 4),
        "fitness_grid": {k: round(v, 4) for k, v in grid_fitness.items()},
        "eval_return_first": rows[0]["eval_return"] if rows else None,
        "eval_return_last": rows[-1]["eval_return"] if rows else None,
        "eval_fall_rate_first": rows[0]["eval_fall_rate"] if rows else None,
        "eval_fall_rate_last": rows[-1]["eval_fall_rate"] if rows else None,
        "wall_s": round(time.perf_counter() - t_start, 2),
        "train_s": round(train_s, 2),
        "region_s": round(region_s, 2),
        "devices": jax.device_count(),
        "backend": jax.default_backend(),
        "device_kind": jax.devices()[0].device_kind,
        "seed": int(c["seed"]),
        "walk": cfg.env.walk,
        "parameters": mlp.n_params(learned),
        **train.region_summary(regions, grid),
        "params": str(out / "params.npz"),
    }
    return train.write_summary(out, summary, regions if figure else None,
                               f"Stability region ({cfg.env.walk}), PPO MLP, "
                               f"{summary['env_steps']:,} env steps")
