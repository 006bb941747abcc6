"""The LIPM's bound on the standing region: what an ideal controller could stop on our feet.

    python experiments/analysis/capture_bound.py --json
    python experiments/analysis/capture_bound.py --fire-s 0.05 --set walk.capture_max_step_m=0.2 --json
    python experiments/stability_region.py --params assets/tables/walking_and_standing.npz \
        --walk stop --against none,default --json > measured.json
    python experiments/analysis/capture_bound.py --measured learned=measured.json \
        --figure docs/figures/capture_bound.png
    python experiments/analysis/capture_bound.py --fire-s 0.04 \
        --shed-from assets/tables/walking_and_standing.npz --measured learned=measured.json \
        --figure docs/figures/capture_bound.png --json

`pushrec_jax.analysis.capturability`: for each direction the largest push whose capture point the
linear inverted pendulum can bring inside the support polygon, with no step (ZMP anywhere in
both soles: the ankle strategy at its best), with one capture step from STOP at the walk's
timing and reach (`walk.capture_t_step_s`, ph1, ph2, `walk.capture_max_step_m`, the widths),
`--fire-s` after the push, and with a second and a third capture step after it at the same
timing (`capturability`: the three-step bound searches its first two landings on a grid). The
walk's numbers come from the default config, an export's (`--params`) and `--set`. NumPy
only, no MJX: a few seconds.

`--shed-from none|default|PATH.npz` adds the bounds with the push's angular momentum (the
push lands on the torso, above the CoM: `capturability` module docstring). That table (an
export's under its own config, which then also gives the walk unless `--params` does) is
pushed standing in MuJoCo C (`--shed-dt`) at each magnitude of `--shed-ns` from each
direction. The runs give the standing CoM (under that table: its p_aux moves it), the
angular momentum per N·s about the CoM and κ, the share of it the robot sheds through its
feet, weighted by e^{-t/τ}. κ falls as the push grows, so each direction takes the κ of its
largest push below the first fall, the one nearest its limit. The bounds `no step, shed`,
`one step, shed`, `two steps, shed` and `three steps, shed` take that CoM and those κ. A
direction whose
smallest push fell gives no κ of its own: it takes the smallest of the others (the
loosest). With a target (below), `shed_for_target` gives, for one, two and three steps, the κ
(all directions alike) at which the bound's area is the target's: a controller has to shed
less than that for the target to lie inside. A MuJoCo C trial takes a second or two; the
walk's JAX tick compiles once.

`--measured [NAME=]PATH.json` puts measured regions (the JSON line of `stability_region.py
--walk stop --json`, on the same directions: its table, under NAME if given, and each of its
`--against` tables) beside the bounds: each one's area and its share of each bound, and the
issue's target, twice the area of the one named `none`.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

from pushrec_jax import jsonout


def parse(argv):
    from pushrec_jax import config as config_lib
    from pushrec_jax.config import ConfigError
    from pushrec_jax.deploy import export

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--params", default=None, metavar="PATH.npz",
                   help="take the walk from this export's config")
    p.add_argument("--directions", type=int, default=16)
    p.add_argument("--fire-s", type=float, default=0.0,
                   help="push to the capture step's start, s (0: at once, the loosest bound)")
    p.add_argument("--resolution", type=float, default=0.01, help="N·s")
    p.add_argument("--max-ns", type=float, default=5.0)
    p.add_argument("--measured", action="append", default=[], metavar="[NAME=]PATH.json")
    p.add_argument("--target", type=float, default=None, metavar="NS2",
                   help="the target area, N²s² (default: twice the measured none's)")
    p.add_argument("--shed-from", default=None, metavar="none|default|PATH.npz",
                   help="measure the push's angular momentum and its shedding on this table "
                        "in MuJoCo C, and add the bounds with it")
    p.add_argument("--shed-ns", default="1.2,1.4,1.6,1.8,2.0", metavar="J,J",
                   help="the pushes each direction gets for --shed-from, N·s, rising")
    p.add_argument("--shed-dt", type=float, default=0.0005,
                   help="MuJoCo C time step for --shed-from, s")
    p.add_argument("--figure", default=None, metavar="PATH.png")
    p.add_argument("--set", action="append", default=[], metavar="a.b=value")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    try:
        if args.shed_from not in (None, "none", "default") and args.params is None:
            args.params = args.shed_from          # the table's own walk
        cfg = config_lib.Config()
        if args.params:
            cfg = config_lib.from_dict(config_lib.Config, export.load(args.params).config)
        cfg = config_lib.apply_overrides(cfg, args.set)
        cfg.validate()
        if args.directions < 3:
            raise ConfigError(f"--directions must be at least 3, got {args.directions}")
        if args.target is not None and not args.target > 0:
            raise ConfigError(f"--target must be a positive area, got {args.target}")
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
        shed_cfg = None
        if args.shed_from is not None:
            try:
                ladder = [float(x) for x in args.shed_ns.split(",")]
            except ValueError:
                raise ConfigError(f"--shed-ns takes numbers J,J,..., got {args.shed_ns!r}") \
                    from None
            if not ladder or not all(b > a for a, b in zip([0.0] + ladder, ladder)):
                raise ConfigError(f"--shed-ns must rise from above 0, got {args.shed_ns!r}")
            args.shed_ns = ladder
            if not args.shed_dt > 0.0:
                raise ConfigError(f"--shed-dt must be > 0, got {args.shed_dt}")
            if args.shed_from not in ("none", "default"):
                ex = export.load(args.shed_from)
                if ex.policy_kind != "table":
                    raise ConfigError(f"--shed-from {args.shed_from}: a {ex.policy_kind} "
                                      "export; the runtime here takes a table")
            shed_cfg = dataclasses.replace(
                cfg, env=dataclasses.replace(cfg.env, walk="stop"),
                sim=dataclasses.replace(cfg.sim, dt_s=args.shed_dt),
                randomize=dataclasses.replace(cfg.randomize, enabled=False))
            shed_cfg.validate()
    except (ConfigError, export.ExportError) as err:
        p.exit(2, f"capture_bound: {err}\n")
    return args, cfg, directions, shed_cfg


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
    args, cfg, directions, shed_cfg = parse(sys.argv[1:] if argv is None else argv)
    from pushrec_jax.analysis import capturability
    from pushrec_jax.control import walk
    from pushrec_jax.sim import robot as robot_lib
    from pushrec_jax.task import trial

    t0 = time.perf_counter()
    model = capturability.from_walk(walk.walk_params(cfg.walk, robot_lib.load(cfg.robot).spec),
                                    args.fire_s)
    bounds, shed = {}, None

    def add_bounds(m, suffix="", per_direction=None):
        for steps, name in ((0, "no step"), (1, "one step"), (2, "two steps"),
                            (3, "three steps")):
            radii, area = capturability.region(m, directions, steps, args.max_ns,
                                               args.resolution, shed=per_direction)
            bounds[name + suffix] = {"area_ns2": round(area, 3),
                                     "max_impulse_ns": [round(float(r), 3) for r in radii]}

    add_bounds(model)
    if shed_cfg is not None:
        shed, model_shed = measure(args, shed_cfg, model, directions)
        add_bounds(model_shed, ", shed", shed["kappa"])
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
    if shed is not None:
        report["shed"] = shed
    if "none" in measured or args.target is not None:
        report["target_ns2"] = round(args.target if args.target is not None
                                     else 2.0 * measured["none"]["area_ns2"], 3)
        if shed is not None:
            report["shed_for_target"] = {}
            for steps, name in ((1, "one step"), (2, "two steps"), (3, "three steps")):
                k = capturability.shed_for_area(model_shed, directions, report["target_ns2"],
                                                steps, max_ns=args.max_ns,
                                                resolution_ns=args.resolution)
                report["shed_for_target"][name] = None if k is None else round(k, 3)
    if args.figure:
        plot(directions, bounds, measured, report.get("target_ns2"), args.figure)
        report["figure"] = args.figure
    report["wall_s"] = round(time.perf_counter() - t0, 3)
    if args.json:
        print(jsonout.dumps(report))
    else:
        for name, b in {**bounds, **measured}.items():
            print(f"{name}: {b['area_ns2']:.2f} N^2 s^2, radii {b['max_impulse_ns']}")
    return 0


def measure(args, shed_cfg, model, directions):
    """κ per direction, the lever and the standing CoM of `--shed-from` in MuJoCo C: the
    report's `shed` and the model with that CoM and lever."""
    import numpy as np

    from pushrec_jax.analysis import capturability
    from pushrec_jax.deploy import runtime
    from pushrec_jax.eval import evaluate
    from pushrec_jax.sim import robot as robot_lib

    robot = robot_lib.load(shed_cfg.robot, dt_s=shed_cfg.sim.dt_s,
                           leg_contacts=shed_cfg.sim.leg_contacts)
    controller = None
    if args.shed_from == "default":
        table, _ = evaluate.named_table("default", shed_cfg.table, robot)
        controller = evaluate.table_controller(shed_cfg, robot, table)
    elif args.shed_from != "none":
        controller = runtime.Controller.load(args.shed_from, robot)
    a = np.radians(directions)
    u = np.stack([np.cos(a), np.sin(a)], -1)                              # (D, 2)
    ladder = np.asarray(args.shed_ns)
    pushes = (ladder[None, :, None] * u[:, None, :]).reshape(-1, 2)       # (D * K, 2)
    r = capturability.measure_shed(shed_cfg, controller, pushes, robot, model.tau_s)
    fell = r.fell.reshape(len(directions), len(ladder))
    measured_k = r.shed.reshape(fell.shape)
    # each direction's largest push below its first fall (-1: its smallest fell)
    last = np.where(fell.any(1), fell.argmax(1), len(ladder)) - 1
    stood = last >= 0
    if not stood.any():
        raise SystemExit(f"capture_bound: every direction fell at {ladder[0]} N·s; start "
                         "--shed-ns lower")
    own = measured_k[np.arange(len(directions)), np.maximum(last, 0)]
    kappa = np.where(stood, own, own[stood].min())
    lever = float(np.median(r.lever_m))
    report = {"from": args.shed_from, "ladder_ns": list(args.shed_ns),
              "dt_s": shed_cfg.sim.dt_s,
              "kappa": [round(float(k), 3) for k in kappa],
              "kappa_at_ns": [float(ladder[i]) if i >= 0 else None for i in last],
              "kappa_measured": [[round(float(k), 3) for k in row] for row in measured_k],
              "fell": [[bool(f) for f in row] for row in fell],
              "lever_m": round(lever, 4),
              "com_xy_m": [round(float(c), 4) for c in r.com_xy_m],
              "com_xy_m_walk_model": [round(float(c), 4) for c in model.com_xy_m]}
    return report, model._replace(com_xy_m=np.asarray(r.com_xy_m, np.float64),
                                  push_lever_m=lever)


def plot(directions, bounds, measured, target_ns2, path):
    """The measured regions as `evaluate.plot_regions` draws them, the bounds as lines over
    them, and the target's area as a circle for scale."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from pushrec_jax.eval import evaluate
    from pushrec_jax.task import trial

    d = np.asarray(directions)
    fig, ax = plt.subplots(figsize=(5.6, 7.2))
    evaluate.plot_regions(
        {name: trial.Region(d, np.asarray([m["max_impulse_ns"]]), np.asarray([m["area_ns2"]]),
                            None, None) for name, m in measured.items()},
        ax=ax, title="Standing: the LIPM's bounds (black), with the push's\n"
              "angular momentum shed (purple), measured regions")
    a = np.radians(np.concatenate([d, d[:1]]))
    for name, b in bounds.items():
        colour = "tab:purple" if name.endswith(", shed") else "k"
        ls = {"no": ":", "one": "--", "two": "-", "three": "-."}[name.split()[0]]
        r = np.asarray(b["max_impulse_ns"] + b["max_impulse_ns"][:1])
        ax.plot(r * np.cos(a), r * np.sin(a), ls, color=colour, lw=1.5,
                label=f"LIPM bound, {name}: {b['area_ns2']:.2f} N²s²")
    if target_ns2:
        rc, t = np.sqrt(target_ns2 / np.pi), np.linspace(0, 2 * np.pi, 200)
        ax.plot(rc * np.cos(t), rc * np.sin(t), ":", color="tab:red", lw=1,
                label=f"the target ({target_ns2:.2f} N²s²) as a circle")
    lim = 1.1 * max(max(b["max_impulse_ns"]) for b in bounds.values())
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.11), ncol=2, fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
