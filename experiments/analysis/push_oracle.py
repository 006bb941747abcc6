"""Tables tuned to one push each, standing: the table family's reach, push by push.

    python experiments/analysis/push_oracle.py --pushes 0@1.8,180@2.0 --json
    python experiments/analysis/push_oracle.py --params assets/tables/robot_previous.npz \
        --pushes 0@1.8,0@2.0,45@2.0,90@1.8,135@2.2,180@2.2 --iterations 25 --pairs 16 \
        --mujoco --out runs/oracle --json

For each push (DEG@NS: 0 from behind toward +x, 90 toward +y), one OpenES search over the
whole table, starting from `--params` (an export, or `none` / `default`), scored on that push
alone in MJX (`pushrec_jax.analysis.oracle`). The cells the start reads standing before the push are
held at its values, so every push meets the same standing posture, as with one table
(`--free-rest` lets them move: a table may then lean against its own push before it comes).
A push is survived once any table of the search stood
through it. `--mujoco` replays each push's best table in MuJoCo C (`--mujoco-dt`, the
reference engine) at its magnitude plus each `--ladder` offset, along the same direction.
`--out DIR` keeps each push's best table as an export (oracle_<deg>deg_<ns>ns.npz, the
`.npz` schema) and the report as oracle.json.

`envelope_ns` is per direction the largest magnitude some table survived (MJX; and in
MuJoCo C with --mujoco); a direction where none was survived has none.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path

from pushrec_jax import jsonout

# The start of docs/FINDINGS.md's per-push searches: robot_previous.npz. The robot's table is
# export.robot_table(); pass it as --params to start from it.
START_TABLE = str(Path(__file__).resolve().parents[2] / "assets" / "tables"
                  / "robot_previous.npz")


def parse_pushes(text: str) -> list[tuple[float, float]]:
    """'DEG@NS,DEG@NS' -> [(deg, ns)]; ConfigError naming the bad item."""
    from pushrec_jax.config import ConfigError

    out = []
    for item in text.split(","):
        deg, at, ns = item.strip().partition("@")
        try:
            d, m = float(deg), float(ns)
        except ValueError:
            raise ConfigError(f"--pushes takes DEG@NS,DEG@NS,..., got {item!r}") from None
        if not at or not (m > 0.0 and m < float("inf")) or d != d or abs(d) == float("inf"):
            raise ConfigError(f"--pushes: {item!r} needs a finite direction and a "
                              f"magnitude > 0 N*s")
        out.append((d, m))
    if len(set(out)) != len(out):
        raise ConfigError(f"--pushes names a push twice: {text!r}")
    return out


def parse(argv):
    from pushrec_jax import config as config_lib
    from pushrec_jax.config import ConfigError
    from pushrec_jax.deploy import export
    from pushrec_jax.learn import runs

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--params", default=START_TABLE, metavar="PATH.npz|none|default",
                   help="the table every search starts from (default: robot_previous.npz, "
                        "the table docs/FINDINGS.md's searches start from)")
    p.add_argument("--pushes", required=True, metavar="DEG@NS,...")
    p.add_argument("--iterations", type=int, default=25)
    p.add_argument("--pairs", type=int, default=16, help="antithetic pairs per iteration")
    p.add_argument("--sigma", type=float, default=0.3, help="in each entry's unit")
    p.add_argument("--learning-rate", type=float, default=0.1, help="Adam, same units")
    p.add_argument("--free-rest", action="store_true",
                   help="let the search move the cells the robot reads standing before the "
                        "push too (its posture then differs from push to push)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--set", action="append", default=[], metavar="a.b=value")
    p.add_argument("--mujoco", action="store_true", help="replay the best tables in MuJoCo C")
    p.add_argument("--mujoco-dt", type=float, default=0.0005)
    p.add_argument("--ladder", default="-0.2,-0.1,0,0.1", metavar="DNS,...",  # --ladder=-0.1,0
                   help="offsets (N*s) of the MuJoCo C replays from each push's magnitude")
    p.add_argument("--out", default=None, metavar="DIR")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    try:
        args.pushes = parse_pushes(args.pushes)
        for name in ("iterations", "pairs"):
            if getattr(args, name) < 1:
                raise ConfigError(f"--{name} must be >= 1, got {getattr(args, name)}")
        for name in ("sigma", "learning_rate"):
            v = getattr(args, name)
            if not (v > 0.0 and v < float("inf")):
                raise ConfigError(f"--{name.replace('_', '-')} must be a positive number, "
                                  f"got {v}")
        try:
            args.ladder = sorted({float(x) for x in args.ladder.split(",")})
        except ValueError:
            raise ConfigError(f"--ladder takes numbers DNS,DNS,..., got {args.ladder!r}") \
                from None
        cfg = config_lib.Config()
        if args.params not in ("none", "default"):
            ex = export.load(args.params)
            if ex.policy_kind != "table":
                raise ConfigError(f"--params {args.params}: a {ex.policy_kind} export; the "
                                  "search tunes tables")
            cfg = config_lib.from_dict(config_lib.Config, ex.config)
        cfg = config_lib.apply_overrides(cfg, args.set)
        cfg = dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, walk="stop"),
                                  randomize=dataclasses.replace(cfg.randomize, enabled=False))
        cfg.validate()
        if not args.free_rest and cfg.table.cells == (1,) * len(cfg.table.cells):
            raise ConfigError("a one-cell table is read standing before the push, so holding "
                              "that posture holds every entry: pass --free-rest, or bins "
                              "(table.*) that tell the push apart")
        mujoco_cfg = None
        if args.mujoco:
            if not args.mujoco_dt > 0.0:
                raise ConfigError(f"--mujoco-dt must be > 0, got {args.mujoco_dt}")
            mujoco_cfg = dataclasses.replace(
                cfg, sim=dataclasses.replace(cfg.sim, dt_s=args.mujoco_dt))
            try:
                mujoco_cfg.validate()
            except ConfigError as err:
                raise ConfigError(f"--mujoco-dt {args.mujoco_dt}: {err}") from None
            if any(m + d <= 0.0 for _, m in args.pushes for d in args.ladder):
                raise ConfigError(f"--ladder {args.ladder} takes a push to 0 N*s or below")
        if args.out is not None:
            args.out = runs.check_out_dir(args.out)
    except (ConfigError, export.ExportError) as err:
        p.exit(2, f"push_oracle: {err}\n")
    return args, cfg, mujoco_cfg


def export_name(deg: float, ns: float) -> str:
    return f"oracle_{deg:g}deg_{ns:g}ns.npz"


def envelope(rows) -> dict:
    """Per direction the largest magnitude some table survived in MJX: {deg: ns or None}."""
    out: dict = {}
    for r in rows:
        d = f"{r['direction_deg']:g}"
        out.setdefault(d, None)
        if r["stood"] and (out[d] is None or r["impulse_ns"] > out[d]):
            out[d] = r["impulse_ns"]
    return out


def envelope_mujoco(rows) -> dict:
    """Per direction the largest magnitude a replay stood in MuJoCo C (of the ladders of the
    pushes some table survived in MJX): {deg: ns or None}."""
    out: dict = {}
    for r in rows:
        d = f"{r['direction_deg']:g}"
        out.setdefault(d, None)
        for m, stood in r.get("mujoco", {}).items():
            if stood and (out[d] is None or float(m) > out[d]):
                out[d] = float(m)
    return out


def main(argv=None) -> int:
    args, cfg, mujoco_cfg = parse(sys.argv[1:] if argv is None else argv)
    from pushrec_jax.jaxsetup import enable_compilation_cache

    enable_compilation_cache()
    import jax
    import numpy as np
    from jax.flatten_util import ravel_pytree

    from pushrec_jax.analysis import oracle
    from pushrec_jax.deploy import export
    from pushrec_jax.eval import evaluate
    from pushrec_jax.learn import train
    from pushrec_jax.sim import robot as robot_lib
    from pushrec_jax.task import env as env_lib

    t0 = time.perf_counter()
    env = env_lib.PushRecoveryEnv(cfg)
    start, _ = evaluate.named_table(args.params, cfg.table, env.robot)
    x0, unravel = ravel_pytree(start)
    scale, lower, upper = (ravel_pytree(t)[0]
                           for t in train.parameter_bounds(cfg, env.spec.scale))
    hold = None
    if not args.free_rest:
        # The cells the start reads standing before the push set the robot's posture (its
        # standing p_aux leans the CoM): held at the start's values, every push meets the
        # same standing robot, as it would with one table.
        from pushrec_jax.control import policy

        def hold(read_before_push):                 # (P, cells, 2): the start's trials
            read = np.any(read_before_push, axis=0)
            return np.asarray(ravel_pytree(policy.entries_of_cells(cfg.table, read))[0]) > 0
    impulses = np.stack([env_lib.push_impulse(m, d) for d, m in args.pushes])

    def progress(i, stood, best):
        if not args.json:
            print(f"iteration {i + 1}/{args.iterations}: stood "
                  + " ".join(f"{d:g}@{m:g}:{s}" for (d, m), s in zip(args.pushes, stood)),
                  file=sys.stderr, flush=True)

    found = oracle.specialise(oracle.mjx_score(env, unravel, impulses), x0, scale, lower,
                              upper, len(args.pushes), args.iterations, args.pairs,
                              args.sigma, args.learning_rate, jax.random.PRNGKey(args.seed),
                              progress, hold)
    rest_cells = ([] if found.held_by is None else
                  [[int(k), int(c)] for k, c in np.argwhere(np.any(found.held_by, axis=0))])
    search_s = time.perf_counter() - t0
    rows = []
    robot_c = None
    for p, (d, m) in enumerate(args.pushes):
        table = unravel(jax.numpy.asarray(found.best_x[p]))
        row = {"direction_deg": d, "impulse_ns": m, "stood": bool(found.stood[p]),
               "first_iteration": int(found.first_iteration[p]),
               "stood_max": int(found.stood_per_iteration[:, p].max()),
               "best_fitness": (round(float(found.best_fitness[p]), 4)
                                if found.stood[p] else None)}
        if args.out is not None:
            row["export"] = str(export.save(args.out / export_name(d, m), cfg, env.robot,
                                            table))
        if mujoco_cfg is not None and found.stood[p]:
            robot_c = robot_c or robot_lib.load(mujoco_cfg.robot, dt_s=mujoco_cfg.sim.dt_s,
                                                leg_contacts=mujoco_cfg.sim.leg_contacts)
            ctl = evaluate.table_controller(mujoco_cfg, robot_c, table)
            mags = [round(m + o, 6) for o in args.ladder]
            fell = evaluate.mujoco_trials(mujoco_cfg, ctl, [env_lib.push_impulse(x, d)
                                                            for x in mags], robot=robot_c)[0]
            row["mujoco"] = {f"{x:g}": not bool(f) for x, f in zip(mags, fell)}
        rows.append(row)
    report = {
        "params": args.params,
        "pushes": rows,
        "envelope_ns": envelope(rows),
        "rest_held": not args.free_rest,
        "rest_entries_held": int(found.held.sum()),
        "rest_cells": rest_cells,           # [cell, channel] read standing before the push
        "iterations": args.iterations,
        "tables_per_push": args.iterations * (2 * args.pairs + 1),
        "sigma": args.sigma,
        "learning_rate": args.learning_rate,
        "dt_s": cfg.sim.dt_s,
        "search_s": round(search_s, 2),
        "wall_s": round(time.perf_counter() - t0, 2),
        "backend": jax.default_backend(),
    }
    if mujoco_cfg is not None:
        report["mujoco_dt_s"] = mujoco_cfg.sim.dt_s
        report["envelope_ns_mujoco"] = envelope_mujoco(rows)
    if args.out is not None:
        tmp = args.out / ".oracle.json.tmp"
        tmp.write_text(jsonout.dumps(report, indent=1))
        os.replace(tmp, args.out / "oracle.json")
        report["out"] = str(args.out)
    if args.json:
        print(jsonout.dumps(report))
    else:
        for r in rows:
            c = r.get("mujoco")
            print(f"{r['direction_deg']:g} deg @ {r['impulse_ns']:g} N*s: "
                  f"{'stood' if r['stood'] else 'no table stood'}"
                  + (f" (iteration {r['first_iteration'] + 1}, at most {r['stood_max']} of "
                     f"{2 * args.pairs + 1})" if r["stood"] else "")
                  + (f"; MuJoCo C {c}" if c else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
