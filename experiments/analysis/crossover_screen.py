"""Sideways pushes in MuJoCo C, one table under several step rules (the crossover's screen).

    python experiments/analysis/crossover_screen.py --params assets/tables/robot.npz \
        --variant "state=recovery.step_mode=state" \
        --variant "crossover=recovery.step_mode=state,sim.leg_contacts=true,walk.crossover=true" \
        --json

Each `--variant NAME=KEY=VALUE,KEY=VALUE...` is the export's config with those overrides
(`NAME=` alone: as exported); its table is the export's. For every variant and direction it
reports the largest push survived below the first fall (N s) and, with sim.leg_contacts,
in how many trials the feet and the shanks touched each other, and how deep. Standing by default
(`--walk forward --phases N` for the walk). MuJoCo C at `--dt` (0.0005), the reference
engine, through the NumPy runtime (`evaluate.mujoco_trials`).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

from pushrec_jax import config as config_lib
from pushrec_jax.config import ConfigError
from pushrec_jax.deploy import export, runtime
from pushrec_jax.sim import robot as robot_lib

ROOT = Path(__file__).resolve().parents[2]


def parse_variant(text: str) -> tuple[str, list[str]]:
    name, sep, rest = text.partition("=")
    if not sep or not name:
        raise ConfigError(f"--variant {text!r}: want NAME=KEY=VALUE,KEY=VALUE (or NAME=)")
    return name, [s for s in rest.split(",") if s]


def variant_config(ex, sets: list[str], walk: str, dt_s: float):
    """The export's config with a variant's overrides, at `walk` and `dt_s`, validated."""
    cfg = config_lib.from_dict(config_lib.Config, ex.config)
    return config_lib.apply_overrides(cfg, list(sets) + [f"env.walk={walk}",
                                                          f"sim.dt_s={dt_s}"]).validate()


def screen(ex, cfg, directions, magnitudes, phases):
    """(largest survived per direction (D,), the leg contacts seen) for one variant."""
    from pushrec_jax.eval import evaluate  # boundary: JAX after the arguments are checked
    from pushrec_jax.task import trial  # boundary: JAX after the arguments are checked

    walk, dt_s = cfg.env.walk, cfg.sim.dt_s
    robot = robot_lib.load(export.robot_of(ex), dt_s=dt_s, leg_contacts=cfg.sim.leg_contacts)
    with tempfile.TemporaryDirectory() as tmp:
        path = export.save(Path(tmp) / "variant.npz", cfg, robot, export.table_params(ex))
        ctl = runtime.Controller.load(path, robot)
    m = robot.model
    pairs = {frozenset((int(g1), int(g2))): m.geom(int(g1)).name.split("_", 1)[-1]
             for g1, g2 in zip(m.pair_geom1, m.pair_geom2)}
    touched = {name: set() for name in pairs.values()}
    deepest = {name: 0.0 for name in pairs.values()}

    def observe(a, b, d, pushed):
        for c in d.contact[:d.ncon]:
            name = pairs.get(frozenset((int(c.geom1), int(c.geom2))))
            if name is not None and c.dist < 0:
                touched[name].add((a, b))
                deepest[name] = min(deepest[name], float(c.dist))

    d = np.radians(np.asarray(directions, float))
    mags = np.asarray(magnitudes, float)
    pushes = np.stack([np.outer(np.cos(d), mags), np.outer(np.sin(d), mags)], -1).reshape(-1, 2)
    # The walk phases as the MJX grid spreads them (trial.Grid.for_env): ticks into a step.
    n = int(round(ex.walk_t_step_s * cfg.sim.control_hz))
    ticks = (tuple(int(t) for t in np.linspace(0, n, min(phases, n), endpoint=False))
             if walk != "stop" else (0,))
    fell = evaluate.mujoco_trials(cfg, ctl, pushes, ticks, robot,
                                  observe=observe if pairs else None)
    fell = fell.reshape(len(ticks), len(d), len(mags)).any(axis=0)
    best = trial.largest_survived(mags, ~fell)
    return best, {n: {"trials": len(t), "deepest_mm": round(-1000 * deepest[n], 1)}
                  for n, t in touched.items()}


def _numbers(flag: str, text: str) -> list[float]:
    try:
        out = [float(x) for x in text.split(",")]
    except ValueError:
        raise ConfigError(f"{flag} {text!r}: not a list of numbers") from None
    if not all(np.isfinite(out)):
        raise ConfigError(f"{flag} {text!r}: not finite")
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--params", default=str(ROOT / "assets/tables/robot.npz"))
    p.add_argument("--variant", action="append", default=None)
    p.add_argument("--walk", choices=("stop", "forward"), default="stop")
    p.add_argument("--directions", default="45,90,135,225,270,315")
    p.add_argument("--magnitudes", default="0.8,1.0,1.2,1.4,1.6,1.8,2.0")
    p.add_argument("--phases", type=int, default=1)
    p.add_argument("--dt", type=float, default=0.0005)
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    try:
        variants = [parse_variant(v) for v in (args.variant or ["as exported="])]
        directions = _numbers("--directions", args.directions)
        magnitudes = sorted(_numbers("--magnitudes", args.magnitudes))
        if args.phases < 1 or min(magnitudes) <= 0 or not args.dt > 0:
            raise ConfigError("--phases must be >= 1, --magnitudes and --dt positive")
        ex = export.load(args.params)
        cfgs = []
        for name, sets in variants:
            try:
                cfgs.append(variant_config(ex, sets, args.walk, args.dt))
            except ConfigError as err:
                raise ConfigError(f"variant {name}: {err}") from None
    except (ConfigError, ValueError) as err:
        print(f"crossover_screen: {err}", file=sys.stderr)
        return 2
    rows = {}
    for (name, _), cfg in zip(variants, cfgs):
        best, touched = screen(ex, cfg, directions, magnitudes, args.phases)
        rows[name] = {"max_impulse_ns": [round(float(x), 3) for x in best],
                      "leg_contacts": touched}
        if not args.json:
            cells = " ".join(f"{x:4.1f}" for x in best)
            seen = ", ".join(f"{k} touch in {v['trials']} trials (deepest {v['deepest_mm']} mm)"
                             for k, v in touched.items())
            print(f"{name:>14}: {cells}   {seen}", flush=True)
    if args.json:
        print(json.dumps({"directions_deg": directions, "walk": args.walk, "variants": rows}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
