"""The LIPM's bound on the standing region: what an ideal controller could stop on our feet.

    python experiments/capture_bound.py --json
    python experiments/capture_bound.py --fire-s 0.05 --set walk.capture_max_step_m=0.2 --json
    python experiments/stability_region.py --params assets/tables/merged.npz --walk stop \
        --against none,default --json > merged.json
    python experiments/capture_bound.py --measured merged=merged.json \
        --figure docs/figures/capture_bound.png

`pushrec_jax.capturability`: for each direction the largest push whose capture point the
linear inverted pendulum can bring inside the support polygon, with no step (ZMP anywhere in
both soles: the ankle strategy at its best) and with one capture step from STOP at the walk's
timing and reach (`walk.capture_t_step_s`, ph1, ph2, `walk.capture_max_step_m`, the widths),
`--fire-s` after the push. The walk's numbers come from the default config, an export's
(`--params`) and `--set`. NumPy only, no MJX: a second or two.

`--measured [NAME=]PATH.json` puts measured regions (the JSON line of `stability_region.py
--walk stop --json`, on the same directions: its table, under NAME if given, and each of its
`--against` tables) beside the bounds: each one's area and its share of each bound, and the
issue's target, twice the area of the one named `none`.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path


def parse(argv):
    from pushrec_jax import config as config_lib
    from pushrec_jax import export
    from pushrec_jax.config import ConfigError

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--params", default=None, metavar="PATH.npz",
                   help="take the walk from this export's config")
    p.add_argument("--directions", type=int, default=16)
    p.add_argument("--fire-s", type=float, default=0.0,
                   help="push to the capture step's start, s (0: at once, the loosest bound)")
    p.add_argument("--resolution", type=float, default=0.01, help="N·s")
    p.add_argument("--max-ns", type=float, default=5.0)
    p.add_argument("--measured", action="append", default=[], metavar="[NAME=]PATH.json")
    p.add_argument("--figure", default=None, metavar="PATH.png")
    p.add_argument("--set", action="append", default=[], metavar="a.b=value")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    try:
        cfg = config_lib.Config()
        if args.params:
            cfg = config_lib.from_dict(config_lib.Config, export.load(args.params).config)
        cfg = config_lib.apply_overrides(cfg, args.set)
        cfg.validate()
        if args.directions < 3:
            raise ConfigError(f"--directions must be at least 3, got {args.directions}")
        if not args.fire_s >= 0.0:
            raise ConfigError(f"--fire-s must be >= 0, got {args.fire_s}")
        if not (0.0 < args.resolution <= args.max_ns):
            raise ConfigError(f"need 0 < --resolution <= --max-ns, got {args.resolution}, "
                              f"{args.max_ns}")
        directions = [360.0 * i / args.directions for i in range(args.directions)]
        measured = {}
        for text in args.measured:
            for name, radii in read_measured(text, directions):
                if name in measured:
                    raise ConfigError(f"--measured: {name!r} given twice")
                measured[name] = radii
        args.measured = measured
        if args.figure and not Path(args.figure).parent.is_dir():
            raise ConfigError(f"--figure {args.figure}: no such folder")
    except (ConfigError, export.ExportError) as err:
        p.exit(2, f"capture_bound: {err}\n")
    return args, cfg, directions


def read_measured(text, directions):
    """[NAME=]PATH.json -> [(name, radii)]: a stability_region.py --json line on `directions`,
    its table under NAME (default: its own `table`) and each of its `--against` tables."""
    from pushrec_jax.config import ConfigError

    name, sep, path = text.rpartition("=")
    if (sep and not name) or not path:
        raise ConfigError(f"--measured takes [NAME=]PATH.json, got {text!r}")
    try:
        report = json.loads(Path(path).read_text())
        rows = [(name or report["table"], report)] + list(report.get("against", {}).items())
        got = report["directions_deg"]
        out = [(n, [float(r) for r in row["max_impulse_ns"]]) for n, row in rows]
    except FileNotFoundError:
        raise ConfigError(f"--measured: no such file {path}") from None
    except (json.JSONDecodeError, KeyError, TypeError, AttributeError):
        raise ConfigError(f"--measured: {path} is not a stability_region.py --json line "
                          "(table, directions_deg, max_impulse_ns)") from None
    if len(got) != len(directions) or any(abs(a - b) > 1e-6 for a, b in zip(got, directions)):
        raise ConfigError(f"--measured: {path}'s directions {got} are not the "
                          f"{len(directions)} of --directions")
    if report.get("walk") != "stop":
        raise ConfigError(f"--measured: {path} is a {report.get('walk')!r} region; the bound "
                          "is for a standing robot (--walk stop)")
    if any(len(r) != len(directions) for _, r in out):
        raise ConfigError(f"--measured: {path} has radii for other directions")
    return out


def main(argv=None) -> int:
    args, cfg, directions = parse(sys.argv[1:] if argv is None else argv)
    from pushrec_jax import capturability, trial, walk
    from pushrec_jax import robot as robot_lib

    t0 = time.perf_counter()
    model = capturability.from_walk(walk.walk_params(cfg.walk, robot_lib.load().spec),
                                    args.fire_s)
    bounds = {}
    for steps, name in ((0, "no step"), (1, "one step")):
        radii, area = capturability.region(model, directions, steps, args.max_ns,
                                           args.resolution)
        bounds[name] = {"area_ns2": round(area, 3),
                        "max_impulse_ns": [round(float(r), 3) for r in radii]}
    measured = {}
    for name, radii in args.measured.items():
        area = float(trial.region_area(directions, radii))
        measured[name] = {"area_ns2": round(area, 3), "max_impulse_ns": radii,
                          "share_of_bound": {b: round(area / v["area_ns2"], 3)
                                             for b, v in bounds.items()}}
    report = {"directions_deg": directions, "fire_s": args.fire_s,
              "capture_step_s": {"ds": round(model.ds_s, 4), "ss": round(model.ss_s, 4)},
              "reach_m": [round(float(r), 4) for r in model.reach_m],
              "bound": bounds, "measured": measured}
    if "none" in measured:
        report["target_ns2"] = round(2.0 * measured["none"]["area_ns2"], 3)
    if args.figure:
        plot(directions, bounds, measured, report.get("target_ns2"), args.figure)
        report["figure"] = args.figure
    report["wall_s"] = round(time.perf_counter() - t0, 3)
    if args.json:
        print(json.dumps(report))
    else:
        for name, b in {**bounds, **measured}.items():
            print(f"{name}: {b['area_ns2']:.2f} N^2 s^2, radii {b['max_impulse_ns']}")
    return 0


def plot(directions, bounds, measured, target_ns2, path):
    """The measured regions as `evaluate.plot_regions` draws them, the bounds as lines over
    them, and the target's area as a circle for scale."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from pushrec_jax import evaluate, trial

    d = np.asarray(directions)
    fig, ax = plt.subplots(figsize=(5.6, 5.6))
    evaluate.plot_regions(
        {name: trial.Region(d, np.asarray([m["max_impulse_ns"]]), np.asarray([m["area_ns2"]]),
                            None, None) for name, m in measured.items()},
        ax=ax, title="Standing: the LIPM's bound against measured regions")
    a = np.radians(np.concatenate([d, d[:1]]))
    for (name, b), (colour, ls) in zip(bounds.items(), (("0.45", "--"), ("k", "-"))):
        r = np.asarray(b["max_impulse_ns"] + b["max_impulse_ns"][:1])
        ax.plot(r * np.cos(a), r * np.sin(a), ls, color=colour, lw=1.5,
                label=f"LIPM bound, {name}: {b['area_ns2']:.2f} N²s²")
    if target_ns2:
        rc, t = np.sqrt(target_ns2 / np.pi), np.linspace(0, 2 * np.pi, 200)
        ax.plot(rc * np.cos(t), rc * np.sin(t), ":", color="tab:red", lw=1,
                label=f"2x none's area ({target_ns2:.2f} N²s²) as a circle")
    lim = 1.1 * max(max(b["max_impulse_ns"]) for b in bounds.values())
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.legend(loc="lower left", fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
