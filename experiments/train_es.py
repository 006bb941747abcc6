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
Each episode's trials are split over every local device; one device runs the same
program, with the same result. With --distributed, several processes (one per host, or per
GPU) run one run: every process gets the same arguments plus its place (--coordinator,
--num-processes, --process-id, or none of them on a cluster that says them: SLURM, Open
MPI), the trials are split over every process's devices, and process 0 alone reads and
writes --out. A check that fails on any process stops every process with that line (exit
2). `experiments/launch_local.py N -- ARGS` starts N such processes on this machine
(docs/GUIDE.md: several processes).
Bad input (unknown preset, key or robot, wrong value, trials that do not fit the candidates,
an output folder that cannot be written) prints one line and exits with code 2 before any
compilation.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

T0 = time.perf_counter()    # the stage lines count from here


def _parser():
    from pushrec_jax.learn import presets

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
                   help="several processes, one run: jax.distributed.initialize (the place "
                        "below, or the cluster's environment), each episode split over "
                        "every process's devices")
    p.add_argument("--coordinator", default=None, metavar="HOST:PORT",
                   help="with --distributed: process 0's address")
    p.add_argument("--num-processes", type=int, default=None, metavar="N")
    p.add_argument("--process-id", type=int, default=None, metavar="I")
    p.add_argument("--distributed-timeout", type=int, default=120, metavar="S",
                   help="with --distributed: seconds to wait for the other processes (to "
                        "join, to agree, a silent one's heartbeat) (default 120)")
    return p


def read_args(argv):
    """The command line read (its syntax and the distributed flags); argparse's exit 2."""
    p = _parser()
    args = p.parse_args(argv)
    if not args.distributed and (args.coordinator or args.num_processes is not None
                                 or args.process_id is not None):
        p.exit(2, "train_es: --coordinator, --num-processes and --process-id need "
                  "--distributed\n")
    if args.distributed_timeout < 1:
        p.exit(2, f"train_es: --distributed-timeout must be >= 1 s, got "
                  f"{args.distributed_timeout}\n")
    return args


def check(args, writer: bool = True):
    """(config, out) of the command line; ConfigError / ExportError on bad input. The run
    folder is checked (and created) only where `writer` (process 0 of a distributed run)."""
    from pathlib import Path

    from pushrec_jax.learn import folder, presets

    sets = list(args.set)
    if args.episodes is not None:
        sets.append(f"train.episodes={args.episodes}")
    robot = presets.given_robot(args.robot, sets)
    cfg = presets.preset_config(args.preset, presets.robot_sets(robot) + sets)
    init = cfg.train.init if cfg.train.init.endswith(".npz") else None
    if init:    # an export to start from: its robot unless one is named
        robot = presets.export_robot(presets.export.load(init), f"train.init={init}", robot)
    out = args.out or presets.default_out(args.preset, robot or cfg.robot)
    if writer:
        folder.check_mode(out, args.resume, args.overwrite)
    if args.resume:
        if writer:
            folder.check_resumable(out, folder.CHECKPOINT)
        robot = presets.run_robot(out, robot)     # the run's robot unless one is named
    if robot is not None and robot != cfg.robot:
        cfg = presets.preset_config(args.preset, presets.robot_sets(robot) + sets)
    # MuJoCo C, before any JAX
    loaded = presets.load_robot(cfg.robot, cfg.sim.dt_s, cfg.sim.leg_contacts)
    if init:
        presets.check_export(init, loaded, f"train.init={init}")
    return cfg, (folder.check_out_dir(out) if writer else Path(out))


def parse(argv):
    """(args, config, out) of a one-process command line; bad input: one line, exit 2."""
    args = read_args(argv)
    return (args, *_checked(args))


def _checked(args):
    """`check(args)` for one process; bad input: one line, exit 2."""
    from pushrec_jax.config import ConfigError
    from pushrec_jax.learn import presets

    try:
        return check(args)
    except (ConfigError, presets.export.ExportError) as err:
        _parser().exit(2, f"train_es: {err}\n")


def _join(args):
    """Several processes: join the run, check the command line on each (the run folder on
    process 0), and agree: (group, config, out), or (None, the line that stops every
    process)."""
    from pushrec_jax import config as config_lib
    from pushrec_jax.config import ConfigError
    from pushrec_jax.learn import distributed, presets

    try:
        group = distributed.initialize(args.coordinator, args.num_processes,
                                       args.process_id, args.distributed_timeout,
                                       on_timeout=lambda: print(
                                           f"train_es: could not join the run within "
                                           f"{args.distributed_timeout} s (a process is "
                                           f"missing, or --coordinator is wrong)",
                                           file=sys.stderr, flush=True))
    except Exception as err:   # the runtime's errors: a bad address, a refused port
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        return None, f"could not join the run: {first}", None
    cfg = out = error = None
    try:
        cfg, out = check(args, writer=group.writer)
    except (ConfigError, presets.export.ExportError) as err:
        error = str(err)
    try:
        group.agree("command line", error)
        # One run: every process must train process 0's config and seed.
        mine = f"{config_lib.to_json(cfg)}\nseed {args.seed}"
        theirs = str(group.broadcast_text(mine))
        group.agree("config", None if theirs == mine else
                    "its config or seed differs from process 0's (give every process the "
                    "same arguments; a --resume reads the run's robot from --out: name it "
                    "with --robot where --out is not on a shared filesystem)")
    except distributed.DistributedError as err:
        return None, str(err), None
    return group, cfg, out


def main(argv=None) -> int:
    args = read_args(sys.argv[1:] if argv is None else argv)
    group = None
    out_json = sys.stdout
    if args.distributed:
        # gloo's C++ prints to fd 1: stdout goes to stderr, and the --json line to the
        # original stdout, alone.
        sys.stdout.flush()
        out_json = os.fdopen(os.dup(1), "w")
        os.dup2(2, 1)
    if args.distributed:      # JAX's runtime joined before any computation
        group, cfg, out = _join(args)
        if group is None:
            print(f"train_es: {cfg}", file=sys.stderr)
            return 2
        if not group.writer:  # the others compute their share and say nothing
            args.no_progress, args.json = True, False
    else:
        cfg, out = _checked(args)
    from pushrec_jax.learn import distributed, folder

    group = group or distributed.SINGLE
    say = folder.Stages("train_es", enabled=not args.no_progress, t0=T0)
    say("importing JAX, MuJoCo and the trainer")
    from pushrec_jax import jsonout
    from pushrec_jax.config import ConfigError
    from pushrec_jax.jaxsetup import deterministic_gpu_ops, enable_compilation_cache
    from pushrec_jax.learn import checkpoint, train

    if cfg.train.deterministic_gpu:   # before JAX's backend starts ($XLA_FLAGS may differ)
        deterministic_gpu_ops()
    enable_compilation_cache()
    say.note = train.compile_note()
    try:
        summary = None
        if args.resume:
            error = None
            if group.writer:
                try:
                    summary = train.finished_summary(cfg, out, args.seed)
                except (checkpoint.CheckpointError, ConfigError) as err:
                    if group.count == 1:
                        raise
                    error = str(err)
            if group.count > 1:
                group.agree("the finished run", error)
                if group.broadcast_text("finished" if summary is not None else "") == (
                        "finished"):
                    summary = summary or {}
        if summary is not None:
            say(f"{out}: this run is finished, its summary.json follows (--overwrite "
                f"starts afresh)")
        else:
            run = train.train(cfg, out, seed=args.seed, resume=args.resume,
                              overwrite=args.overwrite, progress=not args.no_progress,
                              stages=say, group=group)
    except (checkpoint.CheckpointError, ConfigError, distributed.DistributedError) as err:
        print(f"train_es: {err}", file=sys.stderr)
        return 2
    if summary is None:
        summary = train.finish(run, out, args.seed, figure=not args.no_figure, stages=say,
                               group=group)
        say("done")
    if not group.writer:
        group.done_together()       # process 0 is still writing: leave after it
        return 0
    if args.json:
        print(jsonout.dumps(summary), file=out_json, flush=True)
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
    group.done_together()
    return 0


if __name__ == "__main__":
    sys.exit(main())
