"""What one control tick of the robot runtime costs, on the machine it runs on: NumPy only.

    python experiments/perf/runtime_bench.py                                  # the robot's table
    python experiments/perf/runtime_bench.py --params runs/ppo/params.npz --walk walking --json

This is the script to run on the robot's own computer: it imports `pushrec_jax.deploy.runtime` and
`pushrec_jax.deploy.export` (NumPy only, no JAX, no MuJoCo) and times `Controller.step`, the call
the robot makes every control tick, against the tick's budget (1 / the export's control
rate: 20 ms at 50 Hz).

The readings are synthetic but shaped like a pushed robot's, so every branch of the step
runs: every `--push-every-s` a push in a seeded random direction sets the torso rotating,
the tilt swings back as a damped oscillator, the accelerometer reads gravity in the tilted
body frame, and the joint angles stand still with a little encoder noise. With `--walk
walking` the walk state cycles DS1 / SS / DS2 at the export's step time and its `walk_json`
phases (ph1, ph2), the support foot alternating; when the controller asks for a capture step
(`step_override`), the next step counts as the capture step (`on_capture_step`), as the
robot's walk reports it. The first 100 ticks warm up and are not timed.

--json prints one JSON object: params, policy_kind, control_hz, budget_us, ticks, mean_us,
p50_us, p99_us, max_us, p99_share (p99 / budget), load_ms (`Controller.load`), capture_steps
and hip_bends (how often those branches fired), hip_offset_max_rad (the largest hip joint
offset asked for), python, numpy, machine, and jax_imported
(whether JAX got imported on the way: false, since the runtime needs none).
"""

from __future__ import annotations

import argparse
import math
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
# On the robot the package is a copied checkout, not installed (its install pulls in JAX).
sys.path.insert(0, str(ROOT))

from pushrec_jax import jsonout  # noqa: E402  (NumPy only)
from pushrec_jax.deploy import export as export_lib  # noqa: E402  (NumPy only)
from pushrec_jax.deploy import runtime  # noqa: E402

WARMUP_TICKS = 100
G = 9.81


def parse(argv):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--params", default=None, metavar="PATH.npz",
                   help="an export (default: the robot's table, assets/tables/tables.json)")
    p.add_argument("--walk", choices=("stop", "walking"), default="stop",
                   help="the walk state the readings come with")
    p.add_argument("--ticks", type=int, default=5000, help="timed ticks (after 100 warm-up)")
    p.add_argument("--push-every-s", type=float, default=1.0)
    p.add_argument("--push-rad-s", type=float, default=1.5,
                   help="peak torso rate a push gives (rad/s)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    if args.ticks < 1:
        p.exit(2, f"runtime_bench: --ticks must be >= 1, got {args.ticks}\n")
    if not (args.push_every_s > 0 and math.isfinite(args.push_every_s)):
        p.exit(2, f"runtime_bench: --push-every-s must be a positive number, got "
                  f"{args.push_every_s}\n")
    if not (args.push_rad_s >= 0 and math.isfinite(args.push_rad_s)):
        p.exit(2, f"runtime_bench: --push-rad-s must be >= 0, got {args.push_rad_s}\n")
    if args.params is None:
        try:
            args.params = str(export_lib.robot_table())
        except export_lib.ExportError as err:
            p.exit(2, f"runtime_bench: {err}\n")
    if not Path(args.params).is_file():
        p.exit(2, f"runtime_bench: --params {args.params}: no such file\n")
    t0 = time.perf_counter()
    try:
        args.controller = runtime.Controller.load(args.params)
    except export_lib.ExportError as err:
        p.exit(2, f"runtime_bench: {err}\n")
    args.load_ms = (time.perf_counter() - t0) * 1e3
    return args


def walk_phases(ex: export_lib.Export, walk: str, n: int, dt: float):
    """(ws, support) per tick: STOP throughout, or DS1 / SS / DS2 at the export's step time
    and phases (`WalkConfig.ph1`, `ph2`), the support foot alternating every step."""
    if walk == "stop":
        return np.full(n, runtime.STOP), np.full(n, runtime.LEFT)
    ph1, ph2 = float(ex.walk["ph1"]), float(ex.walk["ph2"])
    t = np.arange(n) * dt
    step, frac = np.divmod(t / ex.walk_t_step_s, 1.0)
    ws = np.where(frac < ph1, runtime.DS1, np.where(frac < ph2, runtime.SS, runtime.DS2))
    return ws, (step.astype(int) % 2)


def readings(args, ex: export_lib.Export, n: int, dt: float):
    """Synthetic (gyro (n, 3), accel (n, 3), joint angles (n, 20)) of a robot pushed every
    `push_every_s` in a random direction: the torso rate (roll, pitch) jumps by `push_rad_s`,
    and the tilt swings back as a damped oscillator (1.5 Hz, damping ratio 0.5: the walk
    righting it); the accelerometer reads gravity in the tilted frame, plus noise."""
    rng = np.random.default_rng(args.seed)
    every = max(1, int(round(args.push_every_s / dt)))
    omega, zeta = 2 * math.pi * 1.5, 0.5
    rate, tilt = np.zeros((n, 2)), np.zeros((n, 2))
    w, th = np.zeros(2), np.zeros(2)
    for k in range(n):
        if k % every == every // 2:
            a = rng.uniform(0, 2 * math.pi)
            w = w + args.push_rad_s * np.array([math.sin(a), math.cos(a)])
        w = w + dt * (-omega ** 2 * th - 2 * zeta * omega * w)
        th = th + dt * w
        rate[k], tilt[k] = w, th
    roll, pitch = tilt[:, 0], tilt[:, 1]
    gyro = np.stack([rate[:, 0], rate[:, 1], np.zeros(n)], -1) + rng.normal(0, 0.01, (n, 3))
    accel = G * np.stack([-np.sin(pitch), np.sin(roll) * np.cos(pitch),
                          np.cos(roll) * np.cos(pitch)], -1) + rng.normal(0, 0.05, (n, 3))
    joints = rng.normal(0, 0.002, (n, 20))
    return gyro, accel, joints


def run(args) -> dict:
    ctl = args.controller
    ex = ctl.ex
    dt = 1.0 / ctl.control_hz
    n = WARMUP_TICKS + args.ticks
    ws, support = walk_phases(ex, args.walk, n, dt)
    gyro, accel, joints = readings(args, ex, n, dt)
    step_ticks = max(1, int(round(ex.walk_t_step_s / dt)))
    on_capture_until = -1
    capture_steps = hip_bends = 0
    hip_max = 0.0
    ns = np.empty(args.ticks, np.int64)
    for k in range(n):
        phase = runtime.WalkPhase(int(ws[k]), int(support[k]), k < on_capture_until)
        t0 = time.perf_counter_ns()
        out = ctl.step(gyro[k], accel[k], joints[k], phase, dt)
        t1 = time.perf_counter_ns()
        if k >= WARMUP_TICKS:
            ns[k - WARMUP_TICKS] = t1 - t0
        if out.step_override and k >= on_capture_until:      # the walk takes the step
            on_capture_until = k + 1 + step_ticks
            capture_steps += 1
        hip_bends += int(np.any(out.ps_hip))
        hip_max = max(hip_max, float(np.max(np.abs(out.hip_offset))))
    us = ns / 1e3
    budget = 1e6 / ctl.control_hz
    p99 = float(np.percentile(us, 99))
    return {
        "params": str(args.params), "policy_kind": ctl.kind, "walk": args.walk,
        "control_hz": ctl.control_hz, "budget_us": round(budget, 1), "ticks": args.ticks,
        "mean_us": round(float(us.mean()), 1), "p50_us": round(float(np.median(us)), 1),
        "p99_us": round(p99, 1), "max_us": round(float(us.max()), 1),
        "p99_share": round(p99 / budget, 5), "load_ms": round(args.load_ms, 2),
        "capture_steps": capture_steps, "hip_bends": hip_bends,
        "hip_offset_max_rad": round(hip_max, 5),
        "python": platform.python_version(), "numpy": np.__version__,
        "machine": platform.machine(), "jax_imported": "jax" in sys.modules,
    }


def main(argv=None) -> int:
    args = parse(sys.argv[1:] if argv is None else argv)
    r = run(args)
    if args.json:
        print(jsonout.dumps(r))
    else:
        print(f"{r['params']} ({r['policy_kind']}, {r['walk']}), {r['control_hz']:g} Hz: "
              f"budget {r['budget_us']:,.0f} µs a tick")
        print(f"Controller.step over {r['ticks']} ticks: mean {r['mean_us']:.1f} µs, "
              f"p50 {r['p50_us']:.1f}, p99 {r['p99_us']:.1f} ({r['p99_share']:.2%} of the "
              f"tick), max {r['max_us']:.1f}; load {r['load_ms']:.1f} ms")
        print(f"capture steps {r['capture_steps']}, ticks with a hip bend {r['hip_bends']} "
              f"(at most {r['hip_offset_max_rad']:.4f} rad); Python {r['python']}, NumPy "
              f"{r['numpy']}, {r['machine']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
