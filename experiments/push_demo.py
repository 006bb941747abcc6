"""Push the robot once and report whether it fell and which strategies fired.

    python experiments/push_demo.py --impulse-ns 1.2 --recovery default --json
    python experiments/push_demo.py --impulse-ns 1.2 --recovery none --walk inplace
    python experiments/push_demo.py --engine mujoco --impulse-ns 0.6     (servos hold the stand)
    python experiments/push_demo.py --robot op3 --impulse-ns 1.0 --recovery default

Direction 0 pushes from behind toward +x, 90 toward +y. With --recovery the trial runs the
walk controller (STOP, or walking with --walk) and the high-level table in MJX: `none` is the
bare walk, `default` the hand-tuned table, PATH.npz a table exported by train_es.py (its
table spec is taken from the file). Prints one JSON object with --json (strict JSON).
`--robot NAME|PATH` (a name in assets/robots/, or a robot.json or its folder; the key
`--set robot=...`) chooses the robot; by default an export's own, else DARwIn-HP. A --robot
that is not the export's, or a robot that does not load, is one line and exit code 2.

A step that blows the physics up ends the trial as a fall, `"unstable": true`, with
`unstable_time_s` its time: in MuJoCo C one that trips an instability warning (MuJoCo would
reset the robot to its keyframe and go on), in MJX one that leaves a non-finite state. The
trial's tilt and height are then those of the steps before it, never NaN.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

from pushrec_jax import config as config_lib
from pushrec_jax import jsonout
from pushrec_jax.learn import presets

# A fall: torso tilted past 45 deg or torso origin below half its standing height.
FALL_TILT_DEG = 45.0
FALL_HEIGHT_FRACTION = 0.5


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=2.0, help="simulated time (s)")
    p.add_argument("--impulse-ns", type=float, default=0.0, help="push impulse |J| (N*s)")
    p.add_argument("--direction-deg", type=float, default=0.0,
                   help="push direction: 0 from behind toward +x, 90 toward +y")
    p.add_argument("--push-time-s", type=float, default=0.5, help="when the push lands (s)")
    p.add_argument("--engine", choices=("mjx", "mujoco"), default="mjx")
    p.add_argument("--recovery", default=None, metavar="none|default|PATH.npz",
                   help="run the walk + recovery controller with this table (MJX)")
    p.add_argument("--walk", choices=("stop", "inplace", "forward"), default="stop",
                   help="with --recovery: stand, walk in place or walk forward at 0.12 m/s")
    presets.add_robot_arg(p)
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="A.B=V",
                   help="config override, e.g. sim.dt_s=0.001 (repeatable)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    args = p.parse_args(argv)
    try:
        robot = presets.given_robot(args.robot, args.overrides)
        cfg = config_lib.apply_overrides(config_lib.Config(), [*presets.robot_sets(robot),
                                                               *args.overrides]).validate()
    except config_lib.ConfigError as err:
        p.exit(2, f"push_demo: {err}\n")
    for name in ("seconds", "impulse_ns", "push_time_s"):
        v = getattr(args, name)
        if not math.isfinite(v) or v < 0 or (name == "seconds" and v == 0):
            p.exit(2, f"push_demo: --{name.replace('_', '-')} must be a "
                      f"{'positive' if name == 'seconds' else 'non-negative'} number, got {v}\n")
    if not math.isfinite(args.direction_deg):
        p.exit(2, f"push_demo: --direction-deg must be finite, got {args.direction_deg}\n")
    if args.recovery not in (None, "none", "default") and not (
            args.recovery.endswith(".npz") and Path(args.recovery).is_file()):
        p.exit(2, f"push_demo: --recovery must be none, default or an existing .npz file, "
                  f"got {args.recovery}\n")
    if args.recovery is not None and args.engine != "mjx":
        p.exit(2, "push_demo: --recovery runs in MJX; leave --engine at mjx\n")
    if args.push_time_s >= args.seconds and args.impulse_ns > 0:
        p.exit(2, f"push_demo: --push-time-s {args.push_time_s} is not within --seconds "
                  f"{args.seconds}\n")
    try:   # the robot (an export's own unless one is named), loaded before any JAX
        exported = args.recovery not in (None, "none", "default")
        if exported:
            ex = presets.export.load(args.recovery)
            robot = presets.export_robot(ex, f"--recovery {args.recovery}", robot)
            if robot != cfg.robot:
                cfg = config_lib.apply_overrides(cfg, presets.robot_sets(robot)).validate()
        args.loaded_robot = presets.load_robot(cfg.robot, cfg.sim.dt_s, cfg.sim.leg_contacts)
        if exported:
            presets.check_export(args.recovery, args.loaded_robot)
    except (config_lib.ConfigError, presets.export.ExportError) as err:
        p.exit(2, f"push_demo: {err}\n")
    return args, cfg


def run_mujoco(robot, n_steps, push_step, impulse):
    """(torso height, torso zz, stable) per MuJoCo C step; the run stops at the first
    unstable step (`physics.mj_step`), the steps from it on marked not stable."""
    import mujoco

    from pushrec_jax.sim import physics

    m, spec = robot.model, robot.spec
    d = mujoco.MjData(m)
    d.qpos[:] = spec.qpos_stand
    mujoco.mj_forward(m, d)
    height, zz = np.full(n_steps, np.nan), np.full(n_steps, np.nan)
    stable = np.zeros(n_steps, bool)
    for i in range(n_steps):
        if physics.mj_step(m, spec, d, spec.q_stand, 1.0, impulse if i == push_step else None):
            break
        height[i] = d.xpos[spec.torso_body_id, 2]
        zz[i] = d.xmat[spec.torso_body_id, 8]
        stable[i] = True
    return height, zz, stable


def run_mjx(robot, n_steps, push_step, impulse):
    """(torso height, torso zz, stable: the state is finite) per MJX step."""
    import jax
    import jax.numpy as jnp

    from pushrec_jax.sim import physics

    spec, model = robot.spec, robot.mjx_model
    q_target = jnp.asarray(spec.q_stand, jnp.float32)

    def body(carry, i):
        data, imp, at = carry
        data = physics.mjx_step(model, spec, data, q_target, 1.0, jnp.where(i == at, imp, 0.0))
        ok = jnp.all(jnp.isfinite(data.qpos)) & jnp.all(jnp.isfinite(data.qvel))
        return (data, imp, at), (data.xpos[spec.torso_body_id, 2],
                                 data.xmat[spec.torso_body_id, 2, 2], ok)

    # The push is an argument: one program (per --seconds) for every push.
    rollout = jax.jit(lambda d, imp, at: jax.lax.scan(body, (d, imp, at),
                                                      jnp.arange(n_steps))[1])
    height, zz, ok = rollout(physics.mjx_stand_data(robot), jnp.asarray(impulse, jnp.float32),
                             jnp.asarray(push_step, jnp.int32))
    return np.asarray(height), np.asarray(zz), np.asarray(ok)


def outcome(height, zz, stable, dt_s, torso_height_m) -> dict:
    """The trial's report from per-step torso height, torso zz and `stable` (the step left
    a sound state): the steps from the first unstable one on do not count, and it is a
    fall; tilt and height are those of the stable steps before it (null if none)."""
    bad = np.flatnonzero(~np.asarray(stable, bool))
    end = int(bad[0]) if bad.size else len(height)
    h, z = np.asarray(height, float)[:end], np.asarray(zz, float)[:end]
    tilt_deg = np.degrees(np.arccos(np.clip(z, -1.0, 1.0)))
    fell = bool(bad.size or np.any(tilt_deg > FALL_TILT_DEG)
                or np.any(h < FALL_HEIGHT_FRACTION * torso_height_m))
    return {
        "fell": fell,
        "unstable": bool(bad.size),
        "unstable_time_s": round((end + 1) * dt_s, 6) if bad.size else None,
        "max_tilt_deg": round(float(tilt_deg.max()), 3) if end else None,
        "final_height_m": round(float(h[-1]), 4) if end else None,
    }


def load_table(name, spec, robot=None):
    """(table, its TableSpec): none, default, or an export written by train_es.py (for
    `robot`, when given)."""
    from pushrec_jax.deploy import export
    from pushrec_jax.eval import evaluate

    try:
        return evaluate.named_table(name, spec, robot)
    except export.ExportError as err:
        print(f"push_demo: {err}", file=sys.stderr)
        raise SystemExit(2) from None


def run_recovery(args, cfg, impulse):
    import dataclasses

    import jax
    import jax.numpy as jnp

    from pushrec_jax.task import env as env_lib
    from pushrec_jax.task import trial

    table, spec = load_table(args.recovery, cfg.table, args.loaded_robot)
    # The config's push is this demo's (none: at 0 s, of 0 N s), inside its --seconds.
    cfg = dataclasses.replace(cfg, table=spec, env=dataclasses.replace(
        cfg.env, walk=args.walk, trial_s=args.seconds), push=dataclasses.replace(
        cfg.push, time_s=args.push_time_s if args.impulse_ns > 0 else 0.0))
    from pushrec_jax.eval import evaluate

    deadband = evaluate.mlp_deadband(args.recovery)   # an MLP export: as it was trained
    if deadband is not None:
        cfg = dataclasses.replace(cfg, recovery=dataclasses.replace(
            cfg.recovery, mlp_deadband=deadband))
    env = env_lib.PushRecoveryEnv(cfg, args.loaded_robot)
    push_step = env.push_step(args.push_time_s) if args.impulse_ns > 0 else -1
    run = jax.jit(lambda j: trial.run(env, table, j, push_step))
    result, tr = run(jnp.asarray(impulse, jnp.float32))
    imu = np.degrees(np.abs(np.asarray(tr.theta_imu))).max()
    fired = np.asarray(result.fired)
    return {
        "fell": bool(result.fell),
        "max_tilt_deg": round(float(imu), 3),   # from θ_IMU, the robot's own estimate
        "final_height_m": round(float(np.asarray(tr.torso_pos)[-1, 2]), 4),
        "mean_R": round(float(result.mean_r), 5),
        "fitness": round(float(result.fitness), 5),
        "strategies_fired": [n for n, f in zip(("ankle", "hip", "step"), fired) if f],
    }


def main(argv=None) -> int:
    args, cfg = parse_args(sys.argv[1:] if argv is None else argv)
    from pushrec_jax.jaxsetup import enable_compilation_cache

    enable_compilation_cache()

    t0 = time.perf_counter()
    robot = args.loaded_robot      # cfg.robot at cfg.sim.dt_s (parse_args)
    dt = robot.model.opt.timestep
    n_steps = int(round(args.seconds / dt))
    push_step = int(round(args.push_time_s / dt)) if args.impulse_ns > 0 else -1
    a = math.radians(args.direction_deg)
    impulse = args.impulse_ns * np.array([math.cos(a), math.sin(a)])
    report = {
        "engine": args.engine,
        "seconds": args.seconds,
        "impulse_ns": args.impulse_ns,
        "direction_deg": args.direction_deg,
        "push_time_s": args.push_time_s if push_step >= 0 else None,
    }
    if args.recovery is not None:
        report.update(recovery=args.recovery, walk=args.walk,
                      **run_recovery(args, cfg, impulse))
    else:
        run = run_mjx if args.engine == "mjx" else run_mujoco
        report.update(outcome(*run(robot, n_steps, push_step, impulse), dt,
                              robot.spec.torso_height_m))
    report["wall_s"] = round(time.perf_counter() - t0, 2)
    if args.json:
        print(jsonout.dumps(report))
    else:
        for k, v in report.items():
            print(f"{k:>15}: {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
