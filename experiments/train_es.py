"""Train the push-recovery table with the paper's policy gradient (or OpenES) on MJX.

    python experiments/train_es.py                          # preset quick: a 2-core CPU, walking pushes
    python experiments/train_es.py --preset paper           # 20 trials x 100 episodes
    python experiments/train_es.py --preset gpu --out runs/gpu
    python experiments/train_es.py --robot op3              # another robot: runs/quick_op3
    python experiments/train_es.py --set es.sigma=0.2 --set env.walk=forward --episodes 50
    python experiments/train_es.py --out runs/quick --resume  # go on from the checkpoint
    python experiments/train_es.py --out runs/quick --overwrite  # start afresh there

Writes under --out: metrics.jsonl / metrics.csv (one row per episode), checkpoint.npz (every
train.checkpoint_every episodes, atomically), config.json, params.npz (the robot export),
stability_region.png (learned vs hand-tuned vs none) and summary.json.
A folder holds one run: an --out that holds one is refused unless --resume (go on from its
checkpoint; a finished run's summary is reported again) or --overwrite (its files removed
first). A line on stderr as each stage starts, with the seconds so far.
The robot: `--robot NAME|PATH` (a name in assets/robots/, or a robot.json or its folder), the
key `--set robot=...`, after the preset; by default the robot of a `train.init` export, or
of the run `--resume` goes on from, else DARwIn-HP. The default --out is runs/<preset> for
DARwIn-HP and runs/<preset>_<robot> for another. A --robot that is not the export's or the
run's robot is refused in one line.
Each episode's trials are split over every local device (and with --distributed over every
host's); one device runs the same program, with the same result.
Bad input (unknown preset, key or robot, wrong value, trials that do not fit the candidates,
an output folder that cannot be written) prints one line and exits with code 2 before any
compilation.
"""

from __future__ import annotations

import argparse
import sys
import time

T0 = time.perf_counter()    # the stage lines count from here


def parse(argv):
    from pushrec_jax.config import ConfigError
    from pushrec_jax.learn import folder, presets

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="quick", help=f"one of {', '.join(presets.PRESETS)}")
    p.add_argument("--episodes", type=int, default=None, help="override train.episodes")
    presets.add_robot_arg(p)
    p.add_argument("--set", action="append", default=[], metavar="a.b=value",
                   help="config override, repeatable (after the preset)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None,
                   help="output folder (default runs/<preset>, runs/<preset>_<robot> for a "
                        "robot other than darwin_hp)")
    p.add_argument("--resume", action="store_true",
                   help="go on from --out/checkpoint.npz (a finished run: its summary)")
    p.add_argument("--overwrite", action="store_true",
                   help="start afresh in an --out that holds a run, removing its files first")
    p.add_argument("--no-progress", action="store_true", help="no progress bar, no stage lines")
    p.add_argument("--json", action="store_true", help="print summary.json to stdout")
    p.add_argument("--no-figure", action="store_true", help="skip the stability-region figure")
    p.add_argument("--distributed", action="store_true",
                   help="several hosts: jax.distributed.initialize() (coordinator from the "
                        "cluster's environment), each episode split over every host's devices")
    args = p.parse_args(argv)
    try:
        sets = list(args.set)
        if args.episodes is not None:
            sets.append(f"train.episodes={args.episodes}")
        robot = presets.given_robot(args.robot, sets)
        cfg = presets.preset_config(args.preset, presets.robot_sets(robot) + sets)
        init = cfg.train.init if cfg.train.init.endswith(".npz") else None
        if init:    # an export to start from: its robot unless one is named
            robot = presets.export_robot(presets.export.load(init), f"train.init={init}",
                                         robot)
        out = args.out or presets.default_out(args.preset, robot or cfg.robot)
        folder.check_mode(out, args.resume, args.overwrite)
        if args.resume:
            folder.check_resumable(out, folder.CHECKPOINT)
            robot = presets.run_robot(out, robot)     # the run's robot unless one is named
        if robot is not None and robot != cfg.robot:
            cfg = presets.preset_config(args.preset, presets.robot_sets(robot) + sets)
        loaded = presets.load_robot(cfg.robot, cfg.sim.dt_s)   # MuJoCo C, before any JAX
        if init:
            presets.check_export(init, loaded, f"train.init={init}")
        out = folder.check_out_dir(out)
    except (ConfigError, presets.export.ExportError) as err:
        p.exit(2, f"train_es: {err}\n")
    return args, cfg, out


def main(argv=None) -> int:
    args, cfg, out = parse(sys.argv[1:] if argv is None else argv)
    from pushrec_jax.learn import folder

    say = folder.Stages("train_es", enabled=not args.no_progress, t0=T0)
    say("importing JAX, MuJoCo and the trainer")
    from pushrec_jax import jsonout
    from pushrec_jax.config import ConfigError
    from pushrec_jax.jaxsetup import deterministic_gpu_ops, enable_compilation_cache
    from pushrec_jax.learn import checkpoint, runs, train

    deterministic_gpu_ops()     # the same seed, the same table ($XLA_FLAGS may say otherwise)
    enable_compilation_cache()
    say.note = train.compile_note()
    if args.distributed:
        import jax

        jax.distributed.initialize()
        if jax.process_index() != 0:    # every host computes; host 0 keeps the run folder
            out = runs.check_out_dir(out / f".process{jax.process_index()}")
            args.no_progress, args.json = True, False
            say.enabled = False
    try:
        summary = (train.finished_summary(cfg, out, args.seed) if args.resume else None)
        if summary is not None:
            say(f"{out}: this run is finished, its summary.json follows (--overwrite "
                f"starts afresh)")
        else:
            run = train.train(cfg, out, seed=args.seed, resume=args.resume,
                              overwrite=args.overwrite, progress=not args.no_progress,
                              stages=say)
    except (checkpoint.CheckpointError, ConfigError) as err:
        print(f"train_es: {err}", file=sys.stderr)
        return 2
    if summary is None:
        summary = train.finish(run, out, args.seed, figure=not args.no_figure, stages=say)
        say("done")
    if args.json:
        print(jsonout.dumps(summary))
    else:
        a = summary["area_ns2"]

        def area(name):   # a float, or per walk (env.walk=mixed): "stop 8.1 / forward 6.2"
            v = a[name]
            return (" / ".join(f"{w} {x:.2f}" for w, x in v.items()) if isinstance(v, dict)
                    else f"{v:.2f}")
        print(f"{summary['episodes']} episodes in {summary['wall_s']:.0f} s "
              f"({summary['backend']}, {summary['devices']} device(s)); fitness "
              f"{summary['fitness_first']:.3f} -> {summary['fitness_last']:.3f}; region area "
              f"(N^2 s^2): none {area('none')}, default {area('default')}, "
              f"learned {area('learned')}; wrote {out}/params.npz", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
