"""One ES episode in parts (ask, trials, gather, tell, checkpoint): the scaling model's seconds.

    python experiments/perf/episode_parts.py --preset gpu --set es.trials=512 --json
    python experiments/perf/episode_parts.py --preset gpu --episodes 5 --json      # on a GPU

Builds the preset's `Trainer` and runs `--episodes` timed episodes after one warm-up (its
compiles), each part blocked on before the next starts:
- ask: the C perturbed tables (`Trainer._ask`, the optimiser's device);
- trials: the (C + 1) x P trials on the mesh (`Trainer._trials`), results replicated;
- gather: the results from the mesh to the optimiser's device (`Trainer._to_one`; the
  all-gather across devices is inside the trials' program, timed apart by
  `gather_cost.py`);
- tell: the ES update from the fitness (`Trainer._tell`);
- checkpoint: `checkpoint.save` of the state and the snapshot export (`train._keep`).
Prints the median of each part and the trials/s; `--json` one line. The table and the ES
maths are the preset's own (their cost does not depend on the trial count); on a CPU,
`--set es.trials=...` shrinks only the trials.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="gpu")
    p.add_argument("--set", action="append", default=[], metavar="a.b=value")
    p.add_argument("--episodes", type=int, default=3)
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    from pushrec_jax.config import ConfigError
    from pushrec_jax.learn import presets

    try:
        cfg = presets.preset_config(args.preset, args.set)
    except ConfigError as err:
        p.exit(2, f"episode_parts: {err}\n")
    if args.episodes < 1:
        p.exit(2, f"episode_parts: --episodes must be >= 1, got {args.episodes}\n")

    import jax

    from pushrec_jax import jsonout
    from pushrec_jax.jaxsetup import enable_compilation_cache
    from pushrec_jax.learn import checkpoint, runs, train
    from pushrec_jax.deploy import export

    enable_compilation_cache()
    t = train.Trainer(cfg)
    state = t.init()
    block = jax.block_until_ready
    parts = {k: [] for k in ("ask", "trials", "gather", "tell", "checkpoint")}
    cfg_json = train.config_lib.to_json(cfg)
    with tempfile.TemporaryDirectory() as tmp:
        for ep in range(args.episodes + 1):
            k_ask, k_push = jax.random.split(train.episode_key(0, ep))
            t0 = time.perf_counter()
            cand = block(t._ask(state, t.hyper, k_ask))
            t1 = time.perf_counter()
            res = block(t._trials(t._to_mesh((cand, state.mean)),
                                  t._draw(t._to_mesh(k_push), cfg.es.pushes), *t._pairs))
            t2 = time.perf_counter()
            res = block(t._to_one(res))
            t3 = time.perf_counter()
            state, m = block(t._tell(state, cand, res, t.hyper))
            t4 = time.perf_counter()
            export.save(runs.snapshot_path(Path(tmp), episode=ep + 1), cfg, t.env.robot,
                        t.table(state))
            checkpoint.save(Path(tmp) / "checkpoint.npz", state, ep + 1, cfg_json, 0)
            t5 = time.perf_counter()
            if ep:              # the first: compiles
                for k, v in zip(parts, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4)):
                    parts[k].append(v)
    med = {k: statistics.median(v) for k, v in parts.items()}
    n = t.trials_per_episode + cfg.es.pushes
    out = {"preset": args.preset, "sets": args.set, "backend": jax.default_backend(),
           "device_kind": jax.devices()[0].device_kind, "devices": jax.device_count(),
           "candidates": cfg.es.candidates, "parameters": int(t.x0.size),
           "trials": n, "episodes_timed": args.episodes,
           "seconds": {k: round(v, 5) for k, v in med.items()},
           "trials_per_s": round(n / med["trials"], 1)}
    if args.json:
        print(jsonout.dumps(out))
    else:
        print(" ".join(f"{k} {v * 1e3:.1f} ms" for k, v in med.items()),
              f"({n} trials: {out['trials_per_s']} trials/s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
