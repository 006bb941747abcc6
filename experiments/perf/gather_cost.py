"""The trials' all-gather against the process count: seconds to replicate one episode's results.

    python experiments/perf/gather_cost.py --processes 1,2,4 --trials 4104 --cells 288 --json

For each N of --processes, starts N processes on this machine (one CPU device each, JAX's
distributed runtime with gloo collectives, as `train_es.py --distributed` runs) and times
the step the trials' program ends with: an episode's results, sharded over the N devices,
made replicated on every device (`with_sharding_constraint` to a replicated sharding, the
same as `trial.evaluate_pairs`). The payload is a `trial.TrialResult` per trial: fitness
and mean R (float32), fell, the 3 fired flags and the (cells x 2) visited flags (bool):
`--trials` rows, `--cells` table cells (the `gpu` table: 288). Prints the median of
`--reps` timed gathers after a warm-up, per N; `--json` one line.
"""

from __future__ import annotations

import argparse
import json
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path


def worker(index: int, count: int, port: int, trials: int, cells: int, reps: int) -> None:
    import jax
    import jax.numpy as jnp
    import numpy as np
    from jax.sharding import NamedSharding, PartitionSpec as P

    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    if count > 1:
        jax.distributed.initialize(f"127.0.0.1:{port}", count, index,
                                   initialization_timeout=120)
    mesh = jax.sharding.Mesh(np.asarray(jax.devices()), ("trials",))
    rows = -(-trials // count) * count
    sharded, rep = NamedSharding(mesh, P("trials")), NamedSharding(mesh, P())

    def make(shape, dtype):
        return jax.make_array_from_callback(
            shape, sharded, lambda idx: np.zeros(shape, dtype)[idx])

    payload = (make((rows,), np.float32), make((rows,), np.float32), make((rows,), bool),
               make((rows, 3), bool), make((rows, cells, 2), bool))
    gather = jax.jit(lambda t: jax.tree.map(
        lambda x: jax.lax.with_sharding_constraint(x, rep), t), out_shardings=rep)
    jax.block_until_ready(gather(payload))
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        jax.block_until_ready(gather(payload))
        times.append(time.perf_counter() - t0)
    if index == 0:
        nbytes = sum(x.dtype.itemsize * x.size for x in payload)
        print(json.dumps({"processes": count, "seconds": statistics.median(times),
                          "bytes": int(nbytes)}), flush=True)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--processes", default="1,2,4")
    p.add_argument("--trials", type=int, default=4104)
    p.add_argument("--cells", type=int, default=288)
    p.add_argument("--reps", type=int, default=20)
    p.add_argument("--json", action="store_true")
    p.add_argument("--worker", nargs=3, type=int, metavar=("I", "N", "PORT"),
                   help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.worker:
        worker(*args.worker, args.trials, args.cells, args.reps)
        return 0
    try:
        counts = [int(x) for x in args.processes.split(",")]
    except ValueError:
        counts = []
    if not counts or min(counts) < 1 or args.trials < 1 or args.cells < 1 or args.reps < 1:
        p.exit(2, "gather_cost: --processes must be positive integers (1,2,4); --trials, "
                  "--cells and --reps >= 1\n")
    results = []
    for n in counts:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        procs = [subprocess.Popen(
            [sys.executable, str(Path(__file__).resolve()), "--worker", str(i), str(n),
             str(port), "--trials", str(args.trials), "--cells", str(args.cells), "--reps",
             str(args.reps)], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
            for i in range(n)]
        outs = [q.communicate(timeout=600)[0] for q in procs]
        if any(q.returncode for q in procs):
            print(f"gather_cost: {n} processes failed", file=sys.stderr)
            return 1
        # gloo prints to stdout too: the result is process 0's last JSON line.
        results.append(json.loads([x for x in outs[0].splitlines() if x.startswith("{")][-1]))
    if args.json:
        print(json.dumps({"trials": args.trials, "cells": args.cells, "gathers": results}))
    else:
        for r in results:
            print(f"{r['processes']} processes: {r['seconds'] * 1e3:.2f} ms "
                  f"({r['bytes'] / 1e6:.2f} MB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
