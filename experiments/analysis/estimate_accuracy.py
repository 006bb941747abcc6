"""How well the state estimate follows the truth: the runtime's c, ċ and ξ against MuJoCo C's.

    python experiments/analysis/estimate_accuracy.py --json
    python experiments/analysis/estimate_accuracy.py --latency-ticks 1 --walk 0 --json

The robot (`pushrec_jax.eval.live.LiveRobot`: MuJoCo C at `--dt`, the walk, the table
through the NumPy runtime) walks forward at `--walk` m/s (0: stands) under `--params`
(default the robot's table) and is pushed by `--impulse` N·s from each of `--directions`
directions in turn, one push every `--every` s. Every control tick after the table took
over, the runtime's estimate from the support sole (`runtime.Output.com`, `com_dot`, `xi`:
the readings as the robot has them, `--latency-ticks` late) is compared with MuJoCo's
whole-body CoM, its velocity and ξ = c + ċ τ, from the support sole in that foot's frame.
Prints the RMS and the 95th percentile of each error (m, m/s), per axis, and how many ticks
the robot was down (those are left out).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--params", default=str(ROOT / "assets" / "tables" / "robot.npz"))
    p.add_argument("--walk", type=float, default=0.12, help="forward speed, m/s (0: stand)")
    p.add_argument("--impulse", type=float, default=1.0, help="each push, N s")
    p.add_argument("--directions", type=int, default=8)
    p.add_argument("--every", type=float, default=2.0, help="seconds between pushes")
    p.add_argument("--dt", type=float, default=0.0005)
    p.add_argument("--latency-ticks", type=int, default=0)
    p.add_argument("--velocity-tau", type=float, default=None, metavar="S",
                   help="the CoM velocity's low-pass, s (default: the export's "
                        "sensors.com_velocity_tau_s; 0: none)")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    from pushrec_jax import config as config_lib
    from pushrec_jax.config import ConfigError
    from pushrec_jax.deploy import export
    from pushrec_jax.learn import presets

    try:
        ex = export.load(args.params)
        cfg = config_lib.from_dict(config_lib.Config, ex.config)
        cfg = dataclasses.replace(
            cfg, sim=dataclasses.replace(cfg.sim, dt_s=args.dt),
            sensors=dataclasses.replace(cfg.sensors, latency_ticks=args.latency_ticks,
                                        latency_max_ticks=None)).validate()
        if not (0 < args.impulse <= 5 and args.directions >= 1 and args.every >= 1.0):
            raise ConfigError("need 0 < --impulse <= 5, --directions >= 1, --every >= 1")
        if args.velocity_tau is not None and not args.velocity_tau >= 0:
            raise ConfigError(f"--velocity-tau must be >= 0, got {args.velocity_tau}")
        robot = presets.load_robot(presets.export_robot(ex, args.params, None), args.dt)
        presets.check_export(args.params, robot, f"--params {args.params}")
        if ex.mass is None:
            raise ConfigError(f"--params {args.params}: an export before schema 8 has no "
                              f"mass model (no estimate)")
    except (ConfigError, export.ExportError) as err:
        p.exit(2, f"estimate_accuracy: {err}\n")

    import mujoco
    import numpy as np

    from pushrec_jax import jsonout
    from pushrec_jax.eval import live

    t0 = time.perf_counter()
    tables = live.tables(cfg, robot, args.params, "table")
    if args.velocity_tau is not None:        # this controller's filter constant
        tables["table"].com_velocity_tau_s = args.velocity_tau
    r = live.LiveRobot(cfg, robot, tables, "table", reset_after_s=1.0)
    if args.walk:
        r.apply(live.Action("walk", (args.walk, 0.0)))
    spec, tau = robot.spec, r.tau
    errs = {"com": [], "com_dot": [], "xi": []}
    down = 0
    ticks = int(round((r.settle_s + 1.0 + args.directions * args.every) / r.dt))
    for k in range(ticks):
        t = r.time_s - r.settle_s - 1.0
        if t >= 0 and abs(t / args.every - round(t / args.every)) < 0.5 * r.dt / args.every:
            i = int(round(t / args.every))
            if i < args.directions:
                r.push(args.impulse, 360.0 * i / args.directions)
        r.tick()
        if r.settling or r._r is None:
            continue
        if r.fell_at is not None:
            down += 1
            continue
        d, out, sup = r.data, r._r, int(r._out.support)
        mujoco.mj_subtreeVel(r.model, d)
        body, site = spec.torso_body_id, spec.sole_site_ids[sup]
        rot = d.site_xmat[site].reshape(3, 3)
        yaw = math.atan2(rot[1, 0], rot[0, 0])
        rz = np.array([[math.cos(yaw), math.sin(yaw)], [-math.sin(yaw), math.cos(yaw)]])
        c = rz @ (d.subtree_com[body] - d.site_xpos[site])[:2]
        v = rz @ d.subtree_linvel[body, :2]
        for name, est, true in (("com", out.com, c), ("com_dot", out.com_dot, v),
                                ("xi", out.xi, c + tau * v)):
            errs[name].append(np.asarray(est) - true)
    report = {"params": args.params, "walk_m_s": args.walk, "impulse_ns": args.impulse,
              "directions": args.directions, "dt_s": args.dt,
              "latency_ticks": args.latency_ticks,
              "velocity_tau_s": tables["table"].com_velocity_tau_s, "ticks_compared": len(errs["xi"]),
              "ticks_down": down, "resets": r.resets}
    for name, e in errs.items():
        e = np.abs(np.asarray(e))
        report[f"{name}_rms"] = [round(float(x), 4) for x in np.sqrt(np.mean(e ** 2, 0))]
        report[f"{name}_p95"] = [round(float(x), 4) for x in np.percentile(e, 95, 0)]
    report["wall_s"] = round(time.perf_counter() - t0, 1)
    if args.json:
        print(jsonout.dumps(report))
    else:
        for name in errs:
            print(f"{name}: rms {report[name + '_rms']}, p95 {report[name + '_p95']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
