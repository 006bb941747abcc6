"""How long one trial program takes to trace, lower and compile (no persistent cache).

    python experiments/perf/trace_time.py                   # 2 tables x 8 pushes, 0.5 s trials
    python experiments/perf/trace_time.py --plain-carry     # the scan's carry as it comes
    python experiments/perf/trace_time.py --compile --json  # and XLA's compile, and one run

`trial.evaluate` (tables x pushes, standing) under one `jax.jit`, timed stage by stage in a
fresh process. `--plain-carry` builds the env with `rollout.Rules(batched_carry=False)`, so
the trial's scan starts from a partly batched carry and vmap traces its MJX tick twice per
level: run both, one after the other, to see what `rollout.batched_like` saves on this
machine.
"""

from __future__ import annotations

import argparse
import sys
import time

from pushrec_jax import jsonout


def parse(argv):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tables", type=int, default=2)
    p.add_argument("--pushes", type=int, default=8)
    p.add_argument("--trial-s", type=float, default=0.5)
    p.add_argument("--plain-carry", action="store_true",
                   help="no rollout.batched_like: the scan's carry as reset leaves it "
                        "(rollout.Rules.batched_carry off)")
    p.add_argument("--compile", action="store_true", help="compile and run it too")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    for name in ("tables", "pushes"):
        if getattr(args, name) < 1:
            p.exit(2, f"trace_time: --{name} must be >= 1, got {getattr(args, name)}\n")
    if not args.trial_s > 0.2:
        p.exit(2, f"trace_time: --trial-s must be > 0.2 (the push lands at 0.2 s), got "
                  f"{args.trial_s}\n")
    return args


def main(argv=None) -> int:
    args = parse(sys.argv[1:] if argv is None else argv)
    import jax
    import jax.numpy as jnp

    import pushrec_jax  # noqa: F401  (XLA's CPU flags first)

    jax.config.update("jax_enable_compilation_cache", False)
    from pushrec_jax import config as config_lib
    from pushrec_jax.control import policy, rollout
    from pushrec_jax.task import env as env_lib
    from pushrec_jax.task import trial

    cfg = config_lib.apply_overrides(config_lib.Config(), [
        f"env.trial_s={args.trial_s}", "push.time_s=0.2"]).validate()
    env = env_lib.PushRecoveryEnv(cfg, rules=rollout.Rules(batched_carry=not args.plain_carry))
    tables = [policy.zeros(cfg.table), policy.default_table(cfg.table)]
    batch = jax.tree.map(lambda *x: jnp.stack(x),
                         *[tables[k % 2] for k in range(args.tables)])
    pushes = trial.draw_pushes(env, jax.random.PRNGKey(0), args.pushes, 0.5, 1.5)
    fn = jax.jit(lambda t, q: trial.evaluate(env, t, q).fitness)
    out = {"tables": args.tables, "pushes": args.pushes, "trial_s": args.trial_s,
           "batched_carry": not args.plain_carry, "backend": jax.default_backend()}
    t = time.perf_counter()
    traced = fn.trace(batch, pushes)
    out["trace_s"] = round(time.perf_counter() - t, 2)
    t = time.perf_counter()
    lowered = traced.lower()
    out["lower_s"] = round(time.perf_counter() - t, 2)
    if args.compile:
        t = time.perf_counter()
        compiled = lowered.compile()
        out["compile_s"] = round(time.perf_counter() - t, 2)
        compiled(batch, pushes).block_until_ready()
        t = time.perf_counter()
        fitness = compiled(batch, pushes).block_until_ready()
        out["run_s"] = round(time.perf_counter() - t, 3)
        out["fitness_mean"] = float(jnp.mean(fitness))
    if args.json:
        print(jsonout.dumps(out))
    else:
        print(" ".join(f"{k} {v}" for k, v in out.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
