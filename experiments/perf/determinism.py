"""Is the trial program deterministic under the XLA flags of this process, and how fast?

    XLA_FLAGS=--xla_gpu_deterministic_ops=true python experiments/perf/determinism.py \
        --preset robot --reps 4 --json
    XLA_FLAGS=--xla_gpu_deterministic_ops=false python experiments/perf/determinism.py ...

Builds the preset's `Trainer`, draws one episode's candidates and pushes, and runs the
episode's trial program `--reps` times on those same inputs after one warm-up (its
compile). Reports the median trials/s, whether every repeat returned the warm-up's
results bit for bit (`identical`; on a GPU, atomic adds in scatters make repeats differ),
the largest fitness difference between repeats, and the compiled program's scatter count
(the ops whose order of addition the flags decide), and the SHA-256 of the first call's
fitnesses (`fitness_sha256`: two processes with the same flags that print the same digest
computed the same numbers; with `--cold` each compiles afresh, no persistent cache, so
autotuning runs again and a digest that holds across `--cold` processes is reproducible on
a fresh machine). The flags come from `$XLA_FLAGS` as the command was started with;
`--json` prints one line.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import re
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="robot")
    p.add_argument("--set", action="append", default=[], metavar="a.b=value")
    p.add_argument("--reps", type=int, default=3)
    p.add_argument("--cold", action="store_true",
                   help="no persistent compilation cache: compile (and autotune) afresh")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    from pushrec_jax.config import ConfigError
    from pushrec_jax.learn import presets

    try:
        cfg = presets.preset_config(args.preset, args.set)
    except ConfigError as err:
        p.exit(2, f"determinism: {err}\n")
    if args.reps < 1:
        p.exit(2, f"determinism: --reps must be >= 1, got {args.reps}\n")

    import jax
    import numpy as np

    from pushrec_jax import jsonout
    from pushrec_jax.jaxsetup import enable_compilation_cache
    from pushrec_jax.learn import train

    if not args.cold:
        enable_compilation_cache()
    t = train.Trainer(cfg)
    state = t.init()
    k_ask, k_push = jax.random.split(train.episode_key(0, 0))
    cand = jax.block_until_ready(t._ask(state, t.hyper, k_ask))
    inputs = (t._to_mesh((cand, state.mean)), t._draw(t._to_mesh(k_push), cfg.es.pushes),
              *t._pairs)
    hlo = t._trials.lower(*inputs).compile().as_text()
    scatters = len(re.findall(r"= \S+ scatter\(", hlo))

    def fitness(res):
        return np.asarray(t._to_one(res).fitness)

    t0 = time.perf_counter()
    first = jax.block_until_ready(t._trials(*inputs))
    compile_s = time.perf_counter() - t0
    ref = jax.tree.map(np.asarray, t._to_one(first))
    secs, identical, worst = [], True, 0.0
    for _ in range(args.reps):
        t0 = time.perf_counter()
        res = jax.block_until_ready(t._trials(*inputs))
        secs.append(time.perf_counter() - t0)
        now = jax.tree.map(np.asarray, t._to_one(res))
        identical &= all(np.array_equal(a, b) for a, b in
                         zip(jax.tree.leaves(ref), jax.tree.leaves(now)))
        worst = max(worst, float(np.max(np.abs(fitness(res) - ref.fitness))))
    n = t.trials_per_episode + cfg.es.pushes
    out = {"preset": args.preset, "sets": args.set, "xla_flags": os.environ.get("XLA_FLAGS", ""),
           "backend": jax.default_backend(), "device_kind": jax.devices()[0].device_kind,
           "trials": n, "reps": args.reps, "first_call_s": round(compile_s, 2),
           "trials_per_s": round(n / statistics.median(secs), 1), "identical": identical,
           "max_fitness_diff": worst, "scatters": scatters, "cold": args.cold,
           "fitness_sha256": hashlib.sha256(ref.fitness.tobytes()).hexdigest()[:16]}
    if args.json:
        print(jsonout.dumps(out))
    else:
        print(f"{out['trials_per_s']} trials/s, identical={identical} (max fitness diff "
              f"{worst:.3g}), {scatters} scatters, flags {out['xla_flags']!r}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
