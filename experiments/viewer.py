"""Push the robot yourself: MuJoCo's viewer on the robot in MuJoCo C, in real time, under
the walk and the NumPy runtime the robot runs; or the same, headless, to a video.

    python experiments/viewer.py                                   # the robot's table
    python experiments/viewer.py --params runs/quick/params.npz --walk 0.12
    python experiments/viewer.py --recovery none                   # start on the bare walk
    python experiments/viewer.py --record push.mp4 --script "0.5:push 1.4@90, 2.0:push 1.6@0"
    python experiments/viewer.py --record clip.gif --compare none --script "1.5:push 1.8@0"

In the viewer (`mujoco.viewer.launch_passive`; the keys are the ones MuJoCo's viewer
leaves free, `--keys` lists them): the arrows push the torso forward / left / back / right
by the impulse shown ('=' and '-' change it by 0.1 N s); Page Up / Page Down set the
walking speed, Home / End the turn rate, Enter starts and stops walking; Insert switches
the table (none, default, the loaded one), Delete resets. The overlay shows the table, WS,
PS_hip, PS_step, θ_IMU, the capture point (red disc on the floor: ξ = c + ċ τ), the CoM
(white), the feet and the next landing (blue, green), the capture step's target (purple),
the last push, and whether the robot fell; a fallen robot stands up again after
`--reset-after` seconds. The frame and physics rates are on it and printed on exit.

Headless, `--record PATH.gif|PATH.mp4` renders the script's run with `mujoco.Renderer`
(`MUJOCO_GL=egl` unless set: EGL, or `osmesa`), the overlay on every frame; `--compare
TABLE` adds a second robot beside it under TABLE (none, default or an export) with the
same pushes. A script is "T:ACTION, ..." with the actions push J@DEG (N s at degrees in
the robot's frame: 0 forward, 90 left), walk VX [VYAW], start, stop, table NAME, reset;
for one script the video is the same on every run. `--json` prints one line of what it
cost.

The table: `--params` (an export), else the robot's own table (`assets/tables/robot.npz`
for DARwIn-HP), else the hand-tuned one; `--recovery none|default` starts on the bare walk
or the hand-tuned table instead (Insert still reaches the others). MuJoCo C at `--dt`
(default 0.0005 s, the reference engine's step) under the export's config. Bad input is
one line and exit code 2 before anything is built.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

ROBOT_TABLE = ROOT / "assets" / "tables" / "robot.npz"   # DARwIn-HP's table
MAX_LAG_TICKS = 25   # control ticks the viewer runs between two frames at most (0.5 s)


def parse(argv):
    from pushrec_jax import config as config_lib
    from pushrec_jax.config import ConfigError
    from pushrec_jax.deploy import export
    from pushrec_jax.eval import live, video
    from pushrec_jax.learn import presets

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--params", metavar="PATH.npz", default=None,
                   help="a table exported by train_es.py (default: the robot's own table, "
                        "assets/tables/robot.npz for DARwIn-HP)")
    presets.add_robot_arg(p)
    p.add_argument("--recovery", choices=("none", "default"), default=None,
                   help="start on the bare walk or the hand-tuned table")
    p.add_argument("--walk", type=float, default=None, metavar="VX",
                   help="start walking at VX m/s (default: standing)")
    p.add_argument("--dt", type=float, default=0.0005, help="MuJoCo C time step, s")
    p.add_argument("--latency-ticks", type=int, default=None,
                   help="sensor latency, control ticks (default: the export's)")
    p.add_argument("--reset-after", type=float, default=1.5,
                   help="seconds a fallen robot lies before it stands again")
    p.add_argument("--record", metavar="PATH", default=None,
                   help="render headless to a .gif or .mp4 instead of opening the viewer")
    p.add_argument("--script", default=None, help='"T:ACTION, ..." (see above)')
    p.add_argument("--seconds", type=float, default=None,
                   help="length of the recording (default: 3 s past the script's last "
                        "action); in the viewer, close it after this long")
    p.add_argument("--compare", metavar="TABLE", default=None,
                   help="record: a second robot beside the first under TABLE (none, "
                        "default or an export)")
    p.add_argument("--width", type=int, default=480, help="record: pixels per robot")
    p.add_argument("--height", type=int, default=360)
    p.add_argument("--fps", type=float, default=25.0)
    p.add_argument("--text", choices=("full", "short"), default="full",
                   help="record: the whole overlay or WS, PS_step and falls only")
    p.add_argument("--follow", action="store_true",
                   help="record: the camera follows the torso (default: still, on the start)")
    p.add_argument("--keys", action="store_true", help="list the viewer's keys and exit")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    if args.keys:
        print("\n".join(live.key_help()))
        p.exit(0)
    try:
        robot = args.robot
        if args.params is None and robot in (None, presets.DEFAULT_ROBOT) \
                and ROBOT_TABLE.exists():
            args.params = str(ROBOT_TABLE)
        if args.params is not None:
            ex = export.load(args.params)
            if ex.policy_kind != "table":
                raise ConfigError(f"--params {args.params}: the viewer runs tables, not "
                                  f"{ex.policy_kind!r} exports")
            robot = presets.export_robot(ex, f"--params {args.params}", robot)
            cfg = config_lib.from_dict(config_lib.Config, ex.config)
        else:
            cfg = config_lib.Config()
        cfg = config_lib.apply_overrides(cfg, presets.robot_sets(robot))
        lag = cfg.sensors.latency_ticks if args.latency_ticks is None else args.latency_ticks
        cfg = dataclasses.replace(
            cfg, sim=dataclasses.replace(cfg.sim, dt_s=args.dt),
            sensors=dataclasses.replace(cfg.sensors, latency_ticks=lag,
                                        latency_max_ticks=None),
            randomize=dataclasses.replace(cfg.randomize, enabled=False))
        if not args.dt > 0:
            raise ConfigError(f"--dt must be positive, got {args.dt}")
        cfg.validate()
        if not args.reset_after > 0:
            raise ConfigError(f"--reset-after must be positive, got {args.reset_after}")
        args.script_entries = live.parse_script(args.script) if args.script else []
        if args.seconds is not None and not args.seconds > 0:
            raise ConfigError(f"--seconds must be positive, got {args.seconds}")
        if args.record is not None:
            out = Path(args.record)
            if out.suffix not in video.VIDEO_SUFFIXES:
                raise ConfigError(f"--record {args.record}: write a .gif or an .mp4")
            if not out.parent.is_dir():
                raise ConfigError(f"--record {args.record}: no folder {out.parent}")
            if out.is_dir():
                raise ConfigError(f"--record {args.record} is a folder")
            if not (16 <= args.width <= 1920 and 16 <= args.height <= 1080):
                raise ConfigError("--width must be in 16..1920 and --height in 16..1080")
            if not 1 <= args.fps <= 60:
                raise ConfigError(f"--fps must be in 1..60, got {args.fps}")
            if args.seconds is None:
                args.seconds = (args.script_entries[-1][0] if args.script_entries else 0) + 3
            if out.suffix == ".mp4":
                try:
                    import imageio_ffmpeg   # boundary: the MP4 encoder, checked before the run
                    imageio_ffmpeg.get_ffmpeg_exe()
                except (ImportError, RuntimeError) as err:
                    raise ConfigError(f"--record {args.record}: no MP4 encoder "
                                      f"(imageio-ffmpeg: {err}); write a .gif") from None
        elif args.compare is not None:
            raise ConfigError("--compare is for --record (two robots side by side)")
        if args.compare not in (None, "none", "default"):
            presets.check_export(args.compare,
                                 presets.load_robot(cfg.robot, args.dt, cfg.sim.leg_contacts),
                                 f"--compare {args.compare}")
        args.loaded_robot = presets.load_robot(cfg.robot, args.dt, cfg.sim.leg_contacts)
        if args.params is not None:
            presets.check_export(args.params, args.loaded_robot, f"--params {args.params}")
        if args.walk is not None:
            args.script_entries.insert(0, (0.0, live.Action("walk", (args.walk, 0.0))))
    except (ConfigError, export.ExportError, live.ScriptError) as err:
        p.exit(2, f"viewer: {err}\n")
    return args, cfg


def build(args, cfg, table: str | None = None):
    """One LiveRobot: its tables, starting on `table` (default: --recovery, else the
    loaded one, else default)."""
    from pushrec_jax.eval import live
    tables = live.tables(cfg, args.loaded_robot, args.params)
    if table is None:
        table = args.recovery or (list(tables)[-1] if args.params else "default")
    elif table not in tables:          # --compare PATH.npz
        name = Path(table).name
        tables[name] = live.runtime.Controller.load(table, args.loaded_robot)
        table = name
    return live.LiveRobot(cfg, args.loaded_robot, tables, table, args.reset_after)


def record(args, cfg) -> dict:
    from pushrec_jax.eval import video
    robots = [build(args, cfg)]
    if args.compare is not None:
        robots.insert(0, build(args, cfg, args.compare))
    titles = [r.table for r in robots]
    return video.record(robots, args.script_entries, args.seconds, args.record, args.width,
                        args.height, args.fps, titles, args.text, args.follow)


def interactive(args, cfg, t_start: float) -> dict:
    """The viewer: the robot ticks in real time, keys become actions between ticks."""
    import queue

    import mujoco
    import mujoco.viewer

    from pushrec_jax.eval import live, video

    robot = build(args, cfg)
    keys: queue.Queue = queue.Queue()
    handle = mujoco.viewer.launch_passive(robot.model, robot.data, key_callback=keys.put,
                                          show_left_ui=False, show_right_ui=False)
    startup_s = time.perf_counter() - t_start
    cam = handle.cam
    cam.type = mujoco.mjtCamera.mjCAMERA_TRACKING
    cam.trackbodyid = robot.spec.torso_body_id
    cam.distance, cam.azimuth, cam.elevation = 1.1, 140.0, -18.0
    pending = list(args.script_entries)
    foot = robot.spec.foot_size_m
    frames = 0
    wall0 = time.perf_counter()
    sim0, steps0 = robot.time_s, robot.physics_steps
    rates = ""
    last_time = robot.data.time
    first_frame_s = None
    try:
        while handle.is_running():
            wall = time.perf_counter() - wall0
            if args.seconds is not None and wall >= args.seconds:
                break
            while not keys.empty():
                act = live.key_action(keys.get(), robot.impulse_ns)
                if act is not None:
                    robot.apply(act)
            # The physics keeps to the wall clock; the picture is drawn as often as the
            # screen allows (at most MAX_LAG_TICKS ticks between two frames: past that the
            # robot runs slower than real time, and the rates say so).
            with handle.lock():
                if robot.data.time < last_time:   # the viewer's own reset (Backspace)
                    robot.reset()
                for _ in range(MAX_LAG_TICKS):
                    if robot.time_s - sim0 > wall:
                        break
                    while pending and pending[0][0] <= robot.time_s + 1e-9:
                        robot.apply(pending.pop(0)[1])
                    robot.tick()
                last_time = robot.data.time
                ov = robot.overlay()
                handle.user_scn.ngeom = 0
                video.decorate(handle.user_scn, ov, foot)
            lines = live.overlay_lines(ov) + [("rates", rates)]
            handle.set_texts((None, mujoco.mjtGridPos.mjGRID_TOPLEFT,   # takes the lock
                              "\n".join(a for a, _ in lines),
                              "\n".join(b for _, b in lines)))
            handle.sync()
            frames += 1
            if first_frame_s is None:    # the first tick compiled the walk and the filter
                first_frame_s = time.perf_counter() - t_start
            wall = time.perf_counter() - wall0
            if frames % 10 == 0:
                rates = (f"{frames / wall:.0f} frames/s, "
                         f"{(robot.physics_steps - steps0) / wall:.0f} steps/s, "
                         f"{(robot.time_s - sim0) / wall:.2f}x real time")
            ahead = (robot.time_s - sim0) - wall
            if ahead > 0:
                time.sleep(min(ahead, robot.dt))
    finally:
        handle.close()
    wall = time.perf_counter() - wall0
    return {"window_s": round(startup_s, 2), "first_frame_s": first_frame_s and round(
                first_frame_s, 2), "wall_s": round(wall, 2), "frames": frames,
            "frames_per_s": round(frames / wall, 1),
            "physics_steps_per_s": round((robot.physics_steps - steps0) / wall, 1),
            "real_time_factor": round((robot.time_s - sim0) / wall, 3),
            "resets": robot.resets, "table": robot.table}


def main(argv=None) -> int:
    t_start = time.perf_counter()
    argv = sys.argv[1:] if argv is None else argv
    if "--record" in argv or any(a.startswith("--record=") for a in argv):
        os.environ.setdefault("MUJOCO_GL", "egl")    # before MuJoCo is imported
    args, cfg = parse(argv)
    if args.record is None and not os.environ.get("DISPLAY") and sys.platform != "darwin":
        print("viewer: no display ($DISPLAY is unset): run it on a desktop or under Xvfb "
              "(xvfb-run), or give --record PATH to render a video", file=sys.stderr)
        return 2
    from pushrec_jax import jsonout
    from pushrec_jax.jaxsetup import enable_compilation_cache
    enable_compilation_cache()
    stats = record(args, cfg) if args.record else interactive(args, cfg, t_start)
    stats["wall_s_total"] = round(time.perf_counter() - t_start, 2)
    if args.json:
        print(jsonout.dumps(stats))
    else:
        print(" ".join(f"{k} {v}" for k, v in stats.items()), file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
