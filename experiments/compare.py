"""Trained policies side by side: the table (ES) against the MLP (PPO), on one machine.

    python experiments/compare.py --run es_gpu=runs/gpu --run ppo_gpu=runs/ppo_gpu \\
        --run es_paper=runs/paper --mujoco --figure docs/figures/es_vs_ppo.png --json

Each --run LABEL=DIR names a run folder of `train_es.py` or `train_ppo.py` (its
`params.npz`, `summary.json` and `snapshots/`); --curve LABEL=DIR one whose snapshots alone
are scored (a run cut short). On the nominal model, for every run:
- the standing stability region of every snapshot, against the environment steps (control
  ticks) trained on when it was taken: the region-against-budget curve (the figure);
- for the final policy: the region standing and walking forward (`env.walk_vx`, 4 phases),
  the fall rate at fixed impulses (1.0, 1.5 and 2.0 N s, every direction, and every phase
  walking), with --mujoco the standing region in MuJoCo C (`evaluate.mujoco_region`, dt
  0.0005 s) and its share of the MJX region, training wall time, parameter count.
The bare walk (`none`) and the hand-tuned table (`default`) are scored alongside.
--json prints one object: {"device", "backend", "rows": [...], "curves": {...}}.
The robot: the runs' own (each run's config.json; all runs must be of one robot), DARwIn-HP
with none; `--robot NAME|PATH` (a name in assets/robots/, or a robot.json or its folder)
names it, and a run of another robot is then refused.
Bad input (a missing folder or file, a label twice, runs of two robots, a robot that does not
load) exits with code 2 before anything compiles.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import re
import sys
import tempfile
import time
from pathlib import Path

from pushrec_jax import jsonout

FIXED_NS = (1.0, 1.5, 2.0)


def parse(argv):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run", action="append", default=[], metavar="LABEL=DIR", required=True)
    p.add_argument("--robot", default=None, metavar="NAME|PATH",
                   help="the robot: a name in assets/robots/ or a robot.json or its folder "
                        "(default: the runs' robot, else darwin_hp)")
    p.add_argument("--curve", action="append", default=[], metavar="LABEL=DIR",
                   help="a run folder scored for its snapshots only (e.g. one cut short: "
                        "no params.npz or summary.json)")
    p.add_argument("--directions", type=int, default=16)
    p.add_argument("--max-ns", type=float, default=3.0)
    p.add_argument("--magnitudes", type=int, default=15)
    p.add_argument("--phases", type=int, default=4, help="walk phases walking forward")
    p.add_argument("--mujoco", default="", metavar="LABEL[,LABEL]",
                   help="also the standing region in MuJoCo C of these policies (run labels, "
                        "none, default; 'all')")
    p.add_argument("--every", type=int, default=1,
                   help="score every k-th snapshot of each run (the last is always scored)")
    p.add_argument("--figure", default=None, metavar="PATH.png")
    p.add_argument("--out", default=None, metavar="PATH.json", help="write the report here")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    runs, curves_only = {}, {}
    for item, final in [(r, True) for r in args.run] + [(c, False) for c in args.curve]:
        label, sep, d = item.partition("=")
        if not sep or not label:
            p.exit(2, f"compare: --run / --curve want LABEL=DIR, got {item!r}\n")
        if label in runs or label in curves_only or label in ("none", "default"):
            p.exit(2, f"compare: run label {label!r} used twice (none, default are taken)\n")
        d = Path(d)
        for f in ("params.npz", "summary.json", "config.json") if final else ("config.json",):
            if not (d / f).is_file():
                p.exit(2, f"compare: {d}: no {f} (not a finished run of train_es.py or "
                          f"train_ppo.py)\n")
        if not final and not list((d / "snapshots").glob("*.npz")):
            p.exit(2, f"compare: {d}: no snapshots/*.npz to draw a curve from\n")
        (runs if final else curves_only)[label] = d
    if args.directions < 16 or args.magnitudes < 2 or not args.max_ns > 0 or args.phases < 1:
        p.exit(2, "compare: need --directions >= 16, --magnitudes >= 2, --max-ns > 0, "
                  "--phases >= 1\n")
    for f in (args.figure, args.out):
        if f and not Path(f).parent.is_dir():
            p.exit(2, f"compare: {f}: no such folder\n")
    labels = ["none", "default", *runs]
    args.mujoco = labels if args.mujoco == "all" else [m for m in args.mujoco.split(",") if m]
    unknown = [m for m in args.mujoco if m not in labels]
    if unknown:
        p.exit(2, f"compare: --mujoco {unknown}: not a run label (have {', '.join(labels)})\n")
    if args.every < 1:
        p.exit(2, f"compare: --every must be >= 1, got {args.every}\n")
    args.runs, args.curves_only = runs, curves_only
    from pushrec_jax import config as config_lib
    from pushrec_jax.learn import presets

    try:   # one robot: the runs' (each one's config.json and export), or --robot's
        robot, source = args.robot, f"--robot {args.robot}"
        for label, d in {**runs, **curves_only}.items():
            theirs = presets.run_robot(d, None) or presets.DEFAULT_ROBOT
            if robot is None:
                robot, source = theirs, f"--run {label}={d}"
            elif not presets.same_robot(theirs, robot):
                raise config_lib.ConfigError(
                    f"--run {label}={d} is a run of robot {theirs!r}, {source} names "
                    f"{robot!r}: compare runs of one robot")
        args.base = config_lib.apply_overrides(config_lib.Config(),
                                               presets.robot_sets(robot)).validate()
        args.loaded_robot = presets.load_robot(args.base.robot, args.base.sim.dt_s,
                                               args.base.sim.leg_contacts)
        for label, d in runs.items():
            presets.check_export(str(d / "params.npz"), args.loaded_robot,
                                 f"--run {label}={d}")
    except config_lib.ConfigError as err:
        p.exit(2, f"compare: {err}\n")
    return args


def batches(items) -> dict:
    """items: (key, policy, how) -> {(kind, how, parameter shapes): [(key, policy)]}: the
    policies that stack into one batch (one kind, one table spec or deadband, and one set of
    parameter shapes: MLPs of two widths do not stack)."""
    import numpy as np
    from jax import tree

    groups: dict = {}
    for key, pol, how in items:
        shapes = tuple(np.shape(x) for x in tree.leaves(pol))
        groups.setdefault((type(pol).__name__, how, shapes), []).append((key, pol))
    return groups


def budget(run_dir: Path, snapshot: Path) -> int:
    """Environment steps (control ticks of trials) trained on when `snapshot` was taken."""
    m = re.fullmatch(r"step_(\d+)\.npz", snapshot.name)
    if m:                                          # PPO: Brax's env step count
        return int(m.group(1))
    m = re.fullmatch(r"episode_(\d+)\.npz", snapshot.name)
    if not m:
        raise ValueError(f"compare: {snapshot}: not a snapshot name")
    c = json.loads((run_dir / "config.json").read_text())
    ticks = round(c["env"]["trial_s"] * c["sim"]["control_hz"])
    e = c["es"]
    per_episode = e["trials"] + e["trials"] // e["candidates"]  # candidates + the mean's
    return int(m.group(1)) * per_episode * ticks


def main(argv=None) -> int:
    args = parse(sys.argv[1:] if argv is None else argv)
    from pushrec_jax.jaxsetup import enable_compilation_cache

    enable_compilation_cache()
    import jax
    import jax.numpy as jnp
    import numpy as np

    from pushrec_jax.deploy import export, runtime
    from pushrec_jax.eval import evaluate
    from pushrec_jax.sim import robot as robot_lib
    from pushrec_jax.task import trial
    from pushrec_jax.task.env import PushRecoveryEnv

    t0 = time.perf_counter()
    base = args.base                  # cfg.robot: the runs' robot (parse)
    robot = args.loaded_robot
    envs = {w: PushRecoveryEnv(dataclasses.replace(base, env=dataclasses.replace(
        base.env, walk=w)), robot) for w in ("stop", "forward")}
    grids = {w: trial.Grid.for_env(e, args.directions, args.max_ns, args.magnitudes,
                                   args.phases) for w, e in envs.items()}

    # Every policy to score, grouped by what it compiles to: (kind, table spec).
    finals = {"none": ("none", None), "default": ("default", None)}
    finals.update({k: (str(d / "params.npz"), d) for k, d in args.runs.items()})
    snaps = {}
    for k, d in {**args.runs, **args.curves_only}.items():
        ss = sorted((d / "snapshots").glob("*.npz"))
        snaps[k] = [s for i, s in enumerate(ss) if i % args.every == args.every - 1
                    or i == len(ss) - 1]

    def load(name):
        """(policy, how to score it): a table's spec, or an MLP's trigger deadband (the
        one it was trained with, from its export)."""
        pol, spec = evaluate.named_table(name, base.table, robot)
        is_table = type(pol).__name__ == "TableParams"
        return pol, (spec if is_table else evaluate.mlp_deadband(name))

    def regions(walk, items):
        """items: list of (key, policy, how) -> {key: Region}, one batch each (`batches`)."""
        out = {}
        for (kind, how, _), members in batches(items).items():
            env = (envs[walk].with_table(how) if kind == "TableParams"
                   else envs[walk].with_mlp_deadband(how))
            batch = jax.tree.map(lambda *x: jnp.stack(x), *[m[1] for m in members])
            for (key, _), reg in zip(members, trial.stability_region(env, batch,
                                                                     grids[walk])):
                out[key] = reg
        return out

    final_pols = {k: load(v[0]) for k, v in finals.items()}
    items = [(k, pol, spec) for k, (pol, spec) in final_pols.items()]
    curve_items = [((k, i), *load(str(s))) for k, ss in snaps.items() for i, s in enumerate(ss)]
    t_mjx = time.perf_counter()
    stand = regions("stop", items + curve_items)
    fwd = regions("forward", items)
    mjx_s = time.perf_counter() - t_mjx

    mags = np.asarray(grids["stop"].magnitudes_ns)
    def fall_rate(reg, j):
        """Share of falls at the grid magnitude nearest j, over directions (and phases)."""
        i = int(np.argmin(np.abs(mags - j)))
        return round(float(1.0 - reg.survived[..., i].mean()), 3)

    rows = []
    for k, (name, d) in finals.items():
        s = json.loads((d / "summary.json").read_text()) if d else {}
        pol = final_pols[k][0]
        row = {"policy": k,
               "kind": "mlp" if type(pol).__name__ == "MLPPolicy" else "table",
               "parameters": int(sum(np.size(x) for x in jax.tree.leaves(pol))),
               "area_stand_ns2": round(float(stand[k].area_ns2.mean()), 3),
               "area_forward_ns2": round(float(fwd[k].area_ns2.mean()), 3),
               "train_wall_s": s.get("wall_s"), "train_device": s.get("device_kind"),
               "env_steps": (budget(d, snaps[k][-1]) if d and snaps[k] else 0)}
        for j in FIXED_NS:
            row[f"fall_stand_{j:g}"] = fall_rate(stand[k], j)
            row[f"fall_forward_{j:g}"] = fall_rate(fwd[k], j)
        rows.append(row)

    if args.mujoco:
        fine = dataclasses.replace(base, sim=dataclasses.replace(base.sim, dt_s=0.0005))
        fine_robot = robot_lib.load(base.robot, dt_s=0.0005, leg_contacts=base.sim.leg_contacts)
        t1 = time.perf_counter()
        for row in rows:
            k = row["policy"]
            if k not in args.mujoco:
                continue
            name = finals[k][0]
            if name == "none":
                ctl = None                                  # the bare walk
            elif name == "default":
                path = Path(tempfile.mkdtemp()) / "default.npz"
                export.save(path, base, robot, final_pols[k][0])
                ctl = runtime.Controller.load(path, fine_robot)
            else:
                ctl = runtime.Controller.load(name, fine_robot)
            reg, unstable = evaluate.mujoco_sweep(fine, ctl, grids["stop"], fine_robot)
            a = float(reg.area_ns2.mean())
            row["area_stand_mujoco_ns2"] = round(a, 3)
            row["unstable_trials_mujoco"] = int(unstable.sum())
            row["mujoco_retained"] = (round(a / row["area_stand_ns2"], 3)
                                      if row["area_stand_ns2"] > 0 else None)
        mujoco_s = time.perf_counter() - t1
    else:
        mujoco_s = 0.0

    curves = {}
    dirs = {**args.runs, **args.curves_only}
    for k, ss in snaps.items():
        steps = [budget(dirs[k], s) for s in ss]
        area = [round(float(stand[(k, i)].area_ns2.mean()), 3) for i in range(len(ss))]
        c = json.loads((dirs[k] / "config.json").read_text())
        if "train" in c:    # an ES run: its starting table at 0 steps
            start = "default" if c["train"]["init"] == "default" else "none"
            steps, area = [0] + steps, [round(float(stand[start].area_ns2.mean()), 3)] + area
        curves[k] = {"env_steps": steps, "area_stand_ns2": area}
    report = {"device": jax.devices()[0].device_kind, "backend": jax.default_backend(),
              "grid": {"directions": args.directions, "max_ns": args.max_ns,
                       "magnitudes": args.magnitudes, "phases_forward": args.phases},
              "rows": rows, "curves": curves, "wall_s_mjx": round(mjx_s, 1),
              "wall_s_mujoco": round(mujoco_s, 1),
              "wall_s": round(time.perf_counter() - t0, 1)}
    if args.figure:
        plot(report, args.figure)
    text = jsonout.dumps(report)
    if args.out:
        export_tmp = Path(args.out).with_suffix(".json.tmp")
        export_tmp.write_text(text)
        export_tmp.replace(args.out)
    if args.json:
        print(text)
    else:
        print_table(report)
    return 0


def plot(report: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for k, c in report["curves"].items():
        if c["env_steps"]:
            ax.plot(np.maximum(c["env_steps"], 1), c["area_stand_ns2"], "o-", label=k)
    for row in report["rows"]:
        if row["policy"] in ("none", "default"):
            ax.axhline(row["area_stand_ns2"], ls="--" if row["policy"] == "none" else ":",
                       color="grey", label=f"{row['policy']} (table)")
    ax.set_xscale("log")
    ax.set_xlabel("environment steps trained on (control ticks)")
    ax.set_ylabel("stability region standing (N² s²)")
    ax.set_title(f"Region against training budget (scored on {report['device']})")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def print_table(report: dict) -> None:
    keys = [k for k in report["rows"][0] if k != "policy"]
    print("policy | " + " | ".join(keys))
    for r in report["rows"]:
        print(r["policy"] + " | " + " | ".join(str(r.get(k)) for k in keys))


if __name__ == "__main__":
    sys.exit(main())
