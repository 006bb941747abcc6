"""The stability region of a table: the largest impulse survived per direction, and its area.

    python experiments/stability_region.py --recovery none --json
    python experiments/stability_region.py --params runs/quick/params.npz --walk forward --json
    python experiments/stability_region.py --recovery default --figure region.png
    python experiments/stability_region.py --params X.npz --against none,default --figure f.png
    python experiments/stability_region.py --robot op3 --recovery default --json

Each grid point (direction x magnitude, and walk phase when walking) is one push trial in MJX;
`max_impulse_ns` is the largest magnitude below the first fall along each direction (with
several phases, the smallest over them), `area_ns2` the area of that polygon in the (J_x, J_y)
plane in N^2 s^2 (with several phases, their mean; per phase in `area_ns2_by_phase`).
`--against none,default` scores those tables beside it in the same batch, under the same
config and table bins (the paper's Fig. 3: learned against no recovery and hand-tuned), into
`against` and the figure.
The robot: `--robot NAME|PATH` (a name in assets/robots/, or a robot.json or its folder; the
key `--set robot=...`); by default the --params export's own, else DARwIn-HP. A --robot that
is not the export's (or a model that is not the one it was exported for), or a robot that
does not load, is one line and exit code 2, before anything compiles.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

from pushrec_jax import jsonout


def parse(argv):
    from pushrec_jax import config as config_lib
    from pushrec_jax.config import ConfigError
    from pushrec_jax.deploy import export
    from pushrec_jax.learn import presets

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    g = p.add_mutually_exclusive_group()
    g.add_argument("--params", default=None, metavar="PATH.npz", help="an exported table")
    g.add_argument("--recovery", choices=("none", "default"), default=None)
    p.add_argument("--walk", choices=("stop", "inplace", "forward"), default="stop")
    presets.add_robot_arg(p)
    p.add_argument("--directions", type=int, default=16,
                   help="push directions around the circle, at least 16 (default 16)")
    p.add_argument("--max-ns", type=float, default=3.0,
                   help="largest push, N s, > 0 (default 3.0)")
    p.add_argument("--magnitudes", type=int, default=15,
                   help="push magnitudes from max-ns/magnitudes to max-ns, at least 1 "
                        "(default 15)")
    p.add_argument("--phases", type=int, default=4,
                   help="walk phases when walking, at least 1 (default 4)")
    p.add_argument("--set", action="append", default=[], metavar="a.b=value")
    p.add_argument("--figure", default=None, metavar="PATH.png")
    p.add_argument("--against", default="", metavar="none,default",
                   help="reference tables scored beside it (none, default)")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    try:
        args.against = [a for a in args.against.split(",") if a]
        for a in args.against:
            if a not in ("none", "default") or args.against.count(a) > 1:
                raise ConfigError(f"--against takes none and/or default once each, got "
                                  f"{','.join(args.against)!r}")
        cfg = config_lib.Config()
        table_name = args.params or args.recovery or "default"
        robot = presets.given_robot(args.robot, args.set)
        if args.params:
            ex = export.load(args.params)
            robot = presets.export_robot(ex, f"--params {args.params}", robot)
            cfg = config_lib.from_dict(config_lib.Config, ex.config)
        cfg = config_lib.apply_overrides(cfg, [*presets.robot_sets(robot), *args.set])
        cfg = dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, walk=args.walk))
        cfg = config_lib.apply_overrides(cfg, [
            f"train.region_directions={args.directions}", f"train.region_max_ns={args.max_ns}",
            f"train.region_magnitudes={args.magnitudes}", f"train.region_phases={args.phases}"])
        cfg.validate()
        if args.figure and not Path(args.figure).parent.is_dir():
            raise ConfigError(f"--figure {args.figure}: no such folder")
        # MuJoCo C only
        args.loaded_robot = presets.load_robot(cfg.robot, cfg.sim.dt_s, cfg.sim.leg_contacts)
        if args.params:   # made for this model (its MJCF hash)
            presets.check_export(args.params, args.loaded_robot)
    except (ConfigError, export.ExportError) as err:
        p.exit(2, f"stability_region: {err}\n")
    return args, cfg, table_name


def main(argv=None) -> int:
    args, cfg, table_name = parse(sys.argv[1:] if argv is None else argv)
    from pushrec_jax.jaxsetup import enable_compilation_cache

    enable_compilation_cache()
    import jax

    from pushrec_jax.eval import evaluate
    from pushrec_jax.learn import runs
    from pushrec_jax.task import env as env_lib
    from pushrec_jax.task import trial

    t0 = time.perf_counter()
    env = env_lib.PushRecoveryEnv(cfg, args.loaded_robot)
    names = [table_name] + [a for a in args.against if a != table_name]
    tables = [evaluate.named_table(n, cfg.table, env.robot)[0] for n in names]
    grid = runs.region_grid(cfg, env)
    regions = trial.stability_region(env, jax.tree.map(lambda *x: jax.numpy.stack(x), *tables),
                                     grid)
    region = regions[0]
    label = "learned" if args.params else table_name
    if args.figure:
        shown = {n: r for n, r in zip(names[1:], regions[1:])}
        shown[label] = region
        evaluate.plot_regions(shown, args.figure,
                              title=f"Stability region ({cfg.env.walk}): {label}")
    report = {
        "table": table_name,
        "walk": cfg.env.walk,
        "area_ns2": round(float(region.area_ns2.mean()), 4),
        "area_ns2_by_phase": [round(float(a), 4) for a in region.area_ns2],
        "phases": list(grid.phases),
        "directions_deg": list(grid.directions_deg),
        "max_impulse_ns": [round(float(x), 3) for x in region.max_impulse_ns.min(axis=0)],
        "trials": len(grid.phases) * len(grid.directions_deg) * len(grid.magnitudes_ns),
        "wall_s": round(time.perf_counter() - t0, 2),
        "backend": jax.default_backend(),
    }
    if len(names) > 1:
        report["against"] = {n: {"area_ns2": round(float(r.area_ns2.mean()), 4),
                                 "max_impulse_ns": [round(float(x), 3)
                                                    for x in r.max_impulse_ns.min(axis=0)]}
                             for n, r in zip(names[1:], regions[1:])}
    if args.figure:
        report["figure"] = args.figure
    if args.json:
        print(jsonout.dumps(report))
    else:
        print(f"{table_name} ({cfg.env.walk}): area {report['area_ns2']:.3f} N^2 s^2; "
              f"max impulse per direction {report['max_impulse_ns']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
