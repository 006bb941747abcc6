"""Train an MLP high level with Brax's PPO on `PushRecoveryEnv`: the unsimplified problem.

    python experiments/train_ppo.py                           # quick: a 2-core CPU, minutes
    python experiments/train_ppo.py --preset gpu --out runs/ppo_gpu
    python experiments/train_ppo.py --set ppo.num_timesteps=200000 --set env.walk=forward
    python experiments/train_ppo.py --robot op3               # another robot: runs/ppo_quick_op3
    # 41 M steps in calls of <= 600 s: each ends at the last evaluation that fits, exports
    # and scores what it has; the next goes on from there
    python experiments/train_ppo.py --preset gpu --time-limit 480 --out runs/ppo_gpu
    python experiments/train_ppo.py --preset gpu --time-limit 480 --restore runs/ppo_gpu \
        --out runs/ppo_gpu

The policy maps the continuous state S (eq. 8) to the continuous action A (eq. 9); the reward
is -R (eq. 10) per tick and -fall_penalty * ticks once on a fall, so an episode's return is
the ES fitness times the trial's ticks. Each episode's push is drawn as the ES trials draw
theirs (`push.like_es`: |J| in [es.impulse_min_ns, es.impulse_max_ns], any direction, any
walk phase), redrawn at every reset. Brax's `ppo.train` runs unchanged; the run folder gets
what `train_es.py` writes: config.json, metrics.jsonl / metrics.csv (one row per
evaluation), params.npz (`policy_kind` "mlp"), stability_region.png and summary.json with the
same keys where they apply, and brax_params.pkl (Brax's normalizer, policy and value params,
rewritten at every evaluation and at the end).

--restore DIR continues the run in DIR (its brax_params.pkl: the last evaluation's params, so
a run killed by a timeout can go on): Brax starts from those params (not from its Adam state,
which is not saved: the optimiser starts afresh), `ppo.num_timesteps` and `ppo.num_evals` stay
the whole run's (this call trains what is left, with its share of the evaluations, and a new
seed), and steps and wall clock count on from DIR's, whose metrics rows open the new
metrics.jsonl (and whose snapshots are copied, when --out is another folder): one curve.
--out may be DIR itself (--resume says so in one word). A folder holds one run: an --out that
holds one is refused unless it is the run --restore continues or --overwrite is given (its
files removed first). Bad input: one line and exit code 2, before anything compiles.

The robot: `--robot NAME|PATH` (a name in assets/robots/, or a robot.json or its folder), the
key `--set robot=...`, after the preset; by default the robot of the run --restore continues,
else DARwIn-HP (a --robot that is not that run's is refused in one line). The default --out
is runs/ppo_<preset> for DARwIn-HP, runs/ppo_<preset>_<robot> for another.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

# The MLP's hip and step fire only past this share of their action range
# (`recovery.mlp_deadband`): at 0 the initial policy's noise fired both on every tick.
MLP_DEADBAND = 0.25
# Every preset's: each episode's push drawn as the ES trials draw theirs.
BASE = ["push.like_es=true", f"recovery.mlp_deadband={MLP_DEADBAND}"]
# `--set` overrides of each preset (`config.PPOConfig`'s defaults are the quick one's),
# before the user's.
PRESETS = {
    # A 2-core CPU in minutes: 40,960 env steps (410 trials' worth).
    "quick": [],
    # One accelerator, the ES `gpu` preset's budget: 100 episodes x 4,104 trials x 100 ticks,
    # and its physics (train.PRESETS["gpu"] runs at dt 0.004 s).
    "gpu": ["ppo.num_timesteps=41040000", "ppo.num_envs=4096", "ppo.batch_size=1024",
            "ppo.num_minibatches=16", "ppo.unroll_length=20", "ppo.num_updates_per_batch=4",
            "ppo.num_evals=20", "ppo.num_eval_envs=1024", "ppo.learning_rate=3e-4",
            "ppo.hidden=[64,64]", "sim.dt_s=0.004"],
}


def parse_args(argv):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="quick", help=f"one of {', '.join(PRESETS)}")
    p.add_argument("--robot", default=None, metavar="NAME|PATH",
                   help="the robot: a name in assets/robots/ or a robot.json or its folder; "
                        "the same key as --set robot=... (default: the robot of the run "
                        "--restore continues, else darwin_hp)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="A.B=V",
                   help="override: ppo.NAME (config.PPOConfig) or any Config field (repeatable)")
    p.add_argument("--seed", type=int, default=None, help="PPO seed (default ppo.seed)")
    p.add_argument("--out", default=None, help="run folder (default runs/ppo_PRESET, "
                                                "runs/ppo_PRESET_ROBOT for another robot)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--no-figure", action="store_true", help="skip stability_region.png")
    p.add_argument("--json", action="store_true", help="print summary.json at the end")
    p.add_argument("--restore", default=None, metavar="DIR",
                   help="continue the PPO run in DIR from its brax_params.pkl")
    p.add_argument("--resume", action="store_true",
                   help="continue the PPO run in --out (--restore OUT --out OUT)")
    p.add_argument("--overwrite", action="store_true",
                   help="start afresh in an --out that holds a run, removing its files first")
    p.add_argument("--time-limit", type=float, default=None, metavar="SECONDS",
                   help="end training at the last evaluation that fits in SECONDS, then "
                        "export and score as usual (--restore continues it)")
    args = p.parse_args(argv)
    from pushrec_jax import config as config_lib
    from pushrec_jax.learn import folder, presets, runs

    try:
        if args.preset not in PRESETS:
            raise config_lib.ConfigError(f"unknown preset {args.preset!r} (choose from "
                                         f"{', '.join(PRESETS)})")
        if args.time_limit is not None and not args.time_limit > 0:
            raise config_lib.ConfigError(f"--time-limit must be > 0 seconds, got "
                                         f"{args.time_limit}")
        seed = [] if args.seed is None else [f"ppo.seed={args.seed}"]
        robot = presets.given_robot(args.robot, args.overrides)
        cfg = build_config(args.preset, [*presets.robot_sets(robot), *args.overrides, *seed])
        out = args.out or presets.default_out(f"ppo_{args.preset}", robot or cfg.robot)
        if args.resume:
            folder.check_mode(out, True, args.overwrite)     # not both
            if args.restore is not None and Path(args.restore).resolve() != Path(out).resolve():
                raise config_lib.ConfigError("--resume continues the run in --out; --restore "
                                             "DIR continues another folder's: give one")
            folder.check_resumable(out, folder.BRAX_PARAMS)
            args.restore = out
        into_self = (args.restore is not None
                     and Path(args.restore).resolve() == Path(out).resolve())
        folder.check_mode(out, into_self, args.overwrite)
        if args.restore is not None:    # the run's robot unless one is named
            robot = presets.run_robot(args.restore, robot,
                                      "--resume" if args.resume else "--restore")
            if robot is not None and robot != cfg.robot:
                cfg = build_config(args.preset, [*presets.robot_sets(robot), *args.overrides,
                                                 *seed])
        # MuJoCo C, before any JAX
        presets.load_robot(cfg.robot, cfg.sim.dt_s, cfg.sim.leg_contacts)
        restore = None
        if args.restore is not None:
            from pushrec_jax.learn import ppo

            restore = ppo.load_restore(args.restore, cfg)
        out = runs.check_out_dir(out)
    except config_lib.ConfigError as err:
        p.exit(2, f"train_ppo: {err}\n")
    args.restored = restore
    return args, cfg, out


def build_config(preset: str, overrides):
    """The preset's `Config` (with its `ppo` section), then the user's `--set` overrides
    (`ppo.NAME` or any Config field); validated."""
    from pushrec_jax import config as config_lib

    known = [f.name for f in dataclasses.fields(config_lib.PPOConfig)]
    for o in overrides:
        key, sep, _ = o.partition("=")
        if not sep:
            raise config_lib.ConfigError(f"--set {o!r}: expected A.B=VALUE")
        if key.startswith("ppo.") and key[4:] not in known:
            raise config_lib.ConfigError(f"--set {key}: unknown PPO setting (known: "
                                         f"{', '.join(known)})")
    cfg = config_lib.apply_overrides(config_lib.Config(),
                                     [*BASE, *PRESETS[preset], *overrides])
    return cfg.validate()


def main(argv=None) -> int:
    args, cfg, out = parse_args(sys.argv[1:] if argv is None else argv)
    from pushrec_jax.jaxsetup import enable_compilation_cache

    enable_compilation_cache()
    from pushrec_jax import jsonout
    from pushrec_jax.learn import ppo

    summary = ppo.run(cfg, out, progress=not args.no_progress, figure=not args.no_figure,
                      restore=args.restored, time_limit_s=args.time_limit,
                      overwrite=args.overwrite)
    if args.json:
        print(jsonout.dumps(summary))
    else:
        for k in ("wall_s", "env_steps", "area_ns2", "params"):
            print(f"{k:>10}: {summary[k]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
