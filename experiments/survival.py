"""Largest push survived, per direction, with and without the recovery controller.

    python experiments/survival.py --walk stop --json
    python experiments/survival.py --walk inplace --directions 0,90 --json
    python experiments/survival.py --robot op3 --json

For each table (none = the bare walk, default = the hand-tuned table) and direction, every
impulse on the grid is tried once in MJX (one vmapped batch); the report gives the largest
impulse below the first fall (N*s). The full stability region is experiments/stability_region.py's
job once the trainer lands. `--robot NAME|PATH` (a name in assets/robots/, or a robot.json or
its folder) chooses the robot, DARwIn-HP by default; one that does not load is one line and
exit code 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys

import numpy as np

from pushrec_jax import config as config_lib
from pushrec_jax import jsonout
from pushrec_jax.learn import presets


def _only(controller):
    """The default table (scaled to the robot) with every controller but `controller`
    zeroed."""
    def make(policy, spec, scale):
        d = policy.default_table(spec, scale)
        keep = np.zeros(policy.N_CTRL, bool)
        keep[policy.CONTROLLERS.index(controller)] = True
        mask = keep[:, None, None]
        return policy.TableParams(*(a * mask for a in d))
    return make


def _hip(policy, spec, scale):
    """A bang-bang hip alone: 0.3 rad past 0.6 rad/s of tilt rate (+0.1 rad per rad/s, 0.4 max);
    DARwIn-HP's numbers on every robot (`scale` unused)."""
    z = np.zeros(policy.shape(spec), np.float32)
    hip, gyro = policy.CONTROLLERS.index("hip"), policy.INPUTS.index("theta_gyro")
    db, gain, punch, sat = (z.copy() for _ in range(4))
    db[..., hip, :, gyro], gain[..., hip, :, gyro] = 0.6, 0.1
    punch[..., hip, :, gyro], sat[..., hip, :, gyro] = 0.3, 0.4
    return policy.TableParams(db, gain, punch, sat)


TABLES = {
    "none": lambda policy, spec, scale: policy.zeros(spec),
    "default": lambda policy, spec, scale: policy.default_table(spec, scale),
    "ankle": _only("ankle"),
    "step": _only("step"),
    "hip": _hip,
}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--walk", choices=("stop", "inplace", "forward"), default="stop")
    presets.add_robot_arg(p, help="the robot: a name in assets/robots/ or a robot.json or its "
                                  "folder (default darwin_hp)")
    p.add_argument("--directions", default="0,90,180,270", help="degrees, comma separated")
    p.add_argument("--max-ns", type=float, default=3.0)
    p.add_argument("--step-ns", type=float, default=0.2)
    p.add_argument("--tables", default="none,default",
                   help="comma separated: none, default, ankle, step, hip (the default table's "
                        "ankle or step part alone, or a bang-bang hip alone)")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    try:
        dirs = [float(d) for d in args.directions.split(",")]
    except ValueError:
        p.exit(2, f"survival: --directions must be numbers, got {args.directions}\n")
    tables = args.tables.split(",")
    unknown = sorted(set(tables) - set(TABLES))
    if unknown:
        p.exit(2, f"survival: unknown table {unknown[0]!r} (choose from {', '.join(TABLES)})\n")
    if not (0 < args.step_ns <= args.max_ns):
        p.exit(2, "survival: need 0 < --step-ns <= --max-ns\n")
    try:
        cfg = config_lib.apply_overrides(config_lib.Config(), presets.robot_sets(args.robot))
        cfg = dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, walk=args.walk))
        cfg.validate()
        # MuJoCo C, before any JAX
        robot = presets.load_robot(cfg.robot, cfg.sim.dt_s, cfg.sim.leg_contacts)
    except config_lib.ConfigError as err:
        p.exit(2, f"survival: {err}\n")

    import jax
    import jax.numpy as jnp

    from pushrec_jax.jaxsetup import enable_compilation_cache
    from pushrec_jax.task import env as env_lib

    enable_compilation_cache()
    from pushrec_jax.control import policy
    from pushrec_jax.task import trial

    env = env_lib.PushRecoveryEnv(cfg, robot)
    mags = np.arange(args.step_ns, args.max_ns + 1e-9, args.step_ns)
    impulses = jnp.asarray(np.stack([env_lib.push_impulse(m, d) for d in dirs for m in mags]),
                           jnp.float32)
    run = jax.jit(jax.vmap(lambda t, j: trial.run(env, t, j, env.push_step())[0],
                           in_axes=(None, 0)))
    report = {"walk": args.walk, "directions_deg": dirs, "max_survived_ns": {}}
    for name in tables:
        table = TABLES[name](policy, cfg.table, robot.spec.scale)
        fell = np.asarray(run(table, impulses).fell).reshape(len(dirs), len(mags))
        best = [float(mags[:np.argmax(f)].max()) if f.any() and np.argmax(f) > 0
                else (0.0 if f.any() else float(mags[-1])) for f in fell]
        report["max_survived_ns"][name] = [round(b, 3) for b in best]
    if args.json:
        print(jsonout.dumps(report))
    else:
        for name, best in report["max_survived_ns"].items():
            print(name, dict(zip(dirs, best)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
