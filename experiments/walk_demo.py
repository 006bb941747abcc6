"""Walk the robot with the periodic LIPM walk and report what it did.

    python experiments/walk_demo.py --vx 0.12 --seconds 10 --json
    python experiments/walk_demo.py --vx 0.12 --seconds 4 --figure docs/figures/walk_forward.png
    python experiments/walk_demo.py --vyaw 0.2 --engine mujoco
    python experiments/walk_demo.py --robot op3 --vx 0.1 --seconds 10 --json

Prints one JSON object with --json: fell, mean_vx, mean_vy (m/s, body frame), mean_vyaw
(rad/s), lateral_drift_m (sideways travel not asked for), max_tilt_deg, command_clamped.
`--robot NAME|PATH` (a name in assets/robots/, or a robot.json or its folder; the key
`--set robot=...`) chooses the robot, DARwIn-HP by default; one that does not load is one
line and exit code 2.
"""

from __future__ import annotations

import argparse
import math
import sys
import time

import numpy as np

from pushrec_jax import config as config_lib
from pushrec_jax import jsonout
from pushrec_jax.learn import presets


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--vx", type=float, default=0.0, help="forward speed command (m/s)")
    p.add_argument("--vy", type=float, default=0.0, help="sideways speed command (m/s)")
    p.add_argument("--vyaw", type=float, default=0.0, help="turning rate command (rad/s)")
    p.add_argument("--seconds", type=float, default=10.0, help="walking time (s)")
    p.add_argument("--engine", choices=("mjx", "mujoco"), default="mjx")
    presets.add_robot_arg(p, help="the robot: a name in assets/robots/ or a robot.json or its "
                                  "folder; the same key as --set robot=... (default darwin_hp)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="A.B=V",
                   help="config override, e.g. walk.t_step_s=0.3 (repeatable)")
    p.add_argument("--figure", metavar="PATH.png", help="save ZMP, CoM and footsteps here")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    args = p.parse_args(argv)
    try:
        robot = presets.given_robot(args.robot, args.overrides)
        cfg = config_lib.apply_overrides(config_lib.Config(), [*presets.robot_sets(robot),
                                                               *args.overrides]).validate()
        # before any JAX
        args.loaded_robot = presets.load_robot(cfg.robot, cfg.sim.dt_s, cfg.sim.leg_contacts)
    except config_lib.ConfigError as err:
        p.exit(2, f"walk_demo: {err}\n")
    for name in ("vx", "vy", "vyaw", "seconds"):
        if not math.isfinite(getattr(args, name)):
            p.exit(2, f"walk_demo: --{name} must be a finite number\n")
    if args.seconds <= 0:
        p.exit(2, f"walk_demo: --seconds must be positive, got {args.seconds}\n")
    if args.figure and not args.figure.endswith(".png"):
        p.exit(2, f"walk_demo: --figure must name a .png file, got {args.figure}\n")
    return args, cfg


def main(argv=None) -> int:
    args, cfg = parse_args(sys.argv[1:] if argv is None else argv)
    from pushrec_jax.jaxsetup import enable_compilation_cache

    enable_compilation_cache()
    import jax

    from pushrec_jax.control import rollout, walk
    from pushrec_jax.sim import physics

    t0 = time.perf_counter()
    robot = args.loaded_robot      # cfg.robot at cfg.sim.dt_s (parse_args)
    params = walk.walk_params(cfg.walk, robot.spec)
    dt = 1.0 / cfg.sim.control_hz
    n = int(round(args.seconds / dt))
    commands, inputs = rollout.constant_schedule(
        n, walk.WalkCommand.make(args.vx, args.vy, args.vyaw, True))
    if args.engine == "mjx":
        run = rollout.make_mjx_rollout(robot, cfg)
        _, _, trace = run(params, physics.mjx_stand_data(robot), commands, inputs,
                          jax.random.PRNGKey(0))
        trace = jax.tree.map(np.asarray, trace)
    else:
        trace = rollout.mujoco_rollout(robot, cfg, params, commands, inputs)
    report = rollout.summarize(trace, commands, dt, robot.spec.torso_height_m)
    report = {"engine": args.engine, "vx": args.vx, "vy": args.vy, "vyaw": args.vyaw,
              "seconds": args.seconds,
              **{k: (round(v, 4) if isinstance(v, float) else v) for k, v in report.items()},
              "wall_s": round(time.perf_counter() - t0, 2)}
    if args.figure:
        from pushrec_jax.eval import figures
        figures.plot_walk(trace, dt, robot.spec, args.figure,
                          f"walking at vx={args.vx} m/s, {args.seconds:g} s ({args.engine})")
    if args.json:
        print(jsonout.dumps(report))
    else:
        for k, v in report.items():
            print(f"{k:>16}: {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
