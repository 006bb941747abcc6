"""Validate an exported policy outside MJX: the stability region in native MuJoCo C.

    python experiments/evaluate_mujoco.py runs/quick/params.npz --json
    python experiments/evaluate_mujoco.py runs/gpu/params.npz --walk forward --phases 4 --json
    python experiments/evaluate_mujoco.py runs/ppo_quick/params.npz --json     # an MLP
    python experiments/evaluate_mujoco.py assets/tables/walking_and_standing.npz --walk stop --trial-s 4 --json
    python experiments/evaluate_mujoco.py none --walk forward --json      # the bare walk
    python experiments/evaluate_mujoco.py assets/tables/robot.npz --latency-ticks 1
    python experiments/evaluate_mujoco.py default --robot op3 --walk forward --json

The same push trials as training, twice: in MJX at the training time step (the high level
in JAX), and in MuJoCo C (`mujoco.mj_step`) at a finer step (`--dt`, default 0.0005 s) with
the high level run by the NumPy runtime the robot uses (`pushrec_jax.deploy.runtime`). Prints
`area_ns2_mjx`, `area_ns2_mujoco` and `retained` (their ratio), and the largest impulse per
direction in each engine; `unstable_trials_mujoco` counts the MuJoCo C trials that went
unstable (an instability warning or a non-finite state: a fall, `evaluate.mujoco_trials`). Both engines use the nominal model (no domain randomisation) and
no sensor noise; `--latency-ticks` delays every reading, the walk's and the high level's, by
that many control ticks in both. Both run one lag for every trial: a table trained over a
range of lags (`sensors.latency_max_ticks`) is checked at the range's low end,
`sensors.latency_ticks`, unless `--latency-ticks` names another.

`none` (the bare walk, a table of zeros) and `default` (the hand-tuned `policy.default_table`)
in place of a path score the references under the default config, as
`stability_region.py --recovery none|default` does: the denominator of "N x the bare walk"
in the reference engine.

The robot: an export's own; `--robot NAME|PATH` (a name in assets/robots/, or a robot.json
or its folder) for the references, DARwIn-HP by default. A --robot that is not the export's
(or a model that is not the one it was exported for), or a robot that does not load, is one
line and exit code 2, before anything compiles.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time

from pushrec_jax import jsonout

REFERENCES = ("none", "default")


def parse(argv):
    from pushrec_jax import config as config_lib
    from pushrec_jax.config import ConfigError
    from pushrec_jax.deploy import export
    from pushrec_jax.learn import presets

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("params", metavar="PATH.npz",
                   help="a table exported by train_es.py or an MLP by train_ppo.py; or none "
                        "or default, the references under the default config")
    p.add_argument("--walk", choices=("stop", "inplace", "forward"), default=None,
                   help="default: the walk the table was trained on")
    presets.add_robot_arg(p, help="the robot: a name in assets/robots/ or a robot.json or its "
                                  "folder (default: the export's robot; for none and "
                                  "default, darwin_hp)")
    p.add_argument("--dt", type=float, default=0.0005, help="MuJoCo C time step, s")
    p.add_argument("--directions", type=int, default=16)
    p.add_argument("--max-ns", type=float, default=3.0)
    p.add_argument("--magnitudes", type=int, default=15)
    p.add_argument("--phases", type=int, default=4, help="walk phases when walking (>= 1)")
    p.add_argument("--trial-s", type=float, default=None,
                   help="trial length, s (default: the export's env.trial_s, the paper's 2)")
    p.add_argument("--latency-ticks", type=int, default=None,
                   help="sensor latency in control ticks, in both engines (default: the "
                        "export's sensors.latency_ticks)")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    try:
        robot = args.robot
        if args.params in REFERENCES:   # as stability_region.py --recovery none|default
            ex, cfg = None, config_lib.Config()
        else:
            ex = export.load(args.params)
            robot = presets.export_robot(ex, args.params, robot)
            cfg = config_lib.from_dict(config_lib.Config, ex.config)
        cfg = config_lib.apply_overrides(cfg, presets.robot_sets(robot))
        if args.walk:
            cfg = dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, walk=args.walk))
        elif cfg.env.walk == "mixed":
            raise ConfigError(f"{args.params} was trained standing and walking "
                              f"(env.walk=mixed): give --walk stop or --walk forward")
        if args.trial_s is not None:   # cfg.validate() refuses one that ends before the push
            cfg = dataclasses.replace(cfg, env=dataclasses.replace(cfg.env,
                                                                   trial_s=args.trial_s))
        # One lag in both engines (MuJoCo C runs no range: evaluate.mujoco_trials).
        lag = cfg.sensors.latency_ticks if args.latency_ticks is None else args.latency_ticks
        cfg = dataclasses.replace(cfg, sensors=dataclasses.replace(   # validate(): 0..3
            cfg.sensors, latency_ticks=lag, latency_max_ticks=None))
        # Both engines run the model as written: the comparison is of engines, not of draws
        # (a table trained with randomize.enabled is still evaluated nominally here).
        cfg = dataclasses.replace(cfg, randomize=dataclasses.replace(cfg.randomize,
                                                                     enabled=False))
        if not (args.dt > 0):
            raise ConfigError(f"--dt must be positive, got {args.dt}")
        if args.directions < 3 or args.magnitudes < 1 or not args.max_ns > 0:
            raise ConfigError("need --directions >= 3, --magnitudes >= 1, --max-ns > 0")
        if args.phases < 1:
            raise ConfigError(f"--phases must be at least 1, got {args.phases}")
        fine = dataclasses.replace(cfg, sim=dataclasses.replace(cfg.sim, dt_s=args.dt))
        fine.validate()
        cfg.validate()
        # The robot at both time steps (MuJoCo C only); an export made for this model.
        args.loaded_robot = presets.load_robot(cfg.robot, cfg.sim.dt_s, cfg.sim.leg_contacts)
        args.fine_robot = presets.load_robot(cfg.robot, args.dt, cfg.sim.leg_contacts)
        if ex is not None:
            presets.check_export(args.params, args.loaded_robot)
    except (ConfigError, export.ExportError) as err:
        p.exit(2, f"evaluate_mujoco: {err}\n")
    return args, ex, cfg, fine


def reference_controller(cfg, robot, table):
    """The robot runtime for a reference table (`none`, `default`), through the same export
    file a trained table would come in (`evaluate.table_controller`)."""
    from pushrec_jax.eval import evaluate

    return evaluate.table_controller(cfg, robot, table)


def main(argv=None) -> int:
    args, _, cfg, fine = parse(sys.argv[1:] if argv is None else argv)
    from pushrec_jax.jaxsetup import enable_compilation_cache

    enable_compilation_cache()
    import jax

    from pushrec_jax.deploy import runtime
    from pushrec_jax.eval import evaluate
    from pushrec_jax.task import env as env_lib
    from pushrec_jax.task import trial

    t0 = time.perf_counter()
    env = env_lib.PushRecoveryEnv(cfg, args.loaded_robot)
    grid = trial.Grid.for_env(env, args.directions, args.max_ns, args.magnitudes, args.phases)
    # A table or an MLP (train_ppo.py's export, its trigger deadband in `cfg.recovery`).
    pol, _ = evaluate.named_table(args.params, cfg.table, env.robot)
    mjx_region = trial.stability_region(env, jax.tree.map(lambda x: x[None], pol), grid)[0]
    t_mjx = time.perf_counter() - t0
    robot = args.fine_robot         # cfg.robot at --dt (parse)
    ctl = reference_controller(cfg, robot, pol) if args.params in REFERENCES \
        else runtime.Controller.load(args.params, robot)
    t1 = time.perf_counter()
    mj_region, unstable = evaluate.mujoco_sweep(fine, ctl, grid, robot)
    t_mj = time.perf_counter() - t1
    a_mjx, a_mj = float(mjx_region.area_ns2.mean()), float(mj_region.area_ns2.mean())
    report = {
        "params": args.params,
        "walk": cfg.env.walk,
        "dt_mjx_s": cfg.sim.dt_s,
        "dt_mujoco_s": args.dt,
        "trial_s": cfg.env.trial_s,
        "area_ns2_mjx": round(a_mjx, 4),
        "area_ns2_mujoco": round(a_mj, 4),
        "retained": round(a_mj / a_mjx, 4) if a_mjx > 0 else None,
        "directions_deg": list(grid.directions_deg),
        "phases": list(grid.phases),
        "max_impulse_ns_mjx": [round(float(x), 3) for x in mjx_region.max_impulse_ns.min(0)],
        "max_impulse_ns_mujoco": [round(float(x), 3) for x in mj_region.max_impulse_ns.min(0)],
        "trials_per_engine": int(mj_region.survived.size),
        "unstable_trials_mujoco": int(unstable.sum()),
        "wall_s_mjx": round(t_mjx, 2),
        "wall_s_mujoco": round(t_mj, 2),
    }
    if args.json:
        print(jsonout.dumps(report))
    else:
        print(f"area MJX {a_mjx:.3f} N^2 s^2, MuJoCo C {a_mj:.3f} N^2 s^2, retained "
              f"{report['retained']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
