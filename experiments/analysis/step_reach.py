"""How far the step strategy can reach standing: the two probes behind the 2x standing target.

    python experiments/analysis/step_reach.py lateral --json            # default landing vs crossover
    python experiments/analysis/step_reach.py lateral --trace 1.75 --figure docs/figures/step_reach_lateral.png
    python experiments/analysis/step_reach.py sagittal --json           # the table's sagittal step swept
    python experiments/analysis/step_reach.py sagittal --params assets/tables/walking_and_standing.npz \
        --first-step 0.06,0.09,0.12,0.15 --set recovery.x_capture_max_m=0.25 --json
    python experiments/analysis/step_reach.py sagittal --params assets/tables/walking_and_standing.npz \
        --first-step 0.15 --trace 1.6 --set recovery.x_capture_max_m=0.25 \
        --figure docs/figures/step_reach_sagittal.png

Both push the default table (`policy.default_table`), or an export's (`--params`, with its
own config), standing, MJX at `sim.dt_s` (0.002 here unless `--set` says otherwise), magnitudes 1.25 to 2.75 N·s in steps of 0.125, and report
the largest push survived below the first fall per direction.

`lateral` runs each direction twice: with the walk's capture landing (the swing foot stays on
its own side of the support foot, `walk.capture_min_width_m`), and with a **crossover**
landing: when the capture point lies beyond the support foot's centre by more than
`--trigger` m, the free foot lands across it, `-side * clip(beyond + foot_y, --clear,
--max-width)` from it. The model has no contact between the feet or the legs, so in MJX the
crossing foot passes through the other one: the crossover figure is an upper bound on what
the robot could do, not a controller for it. After a capture step the walk takes a closing
step, which here un-crosses the feet; with `--hold` a crossover step ends in STOP instead,
the feet left crossed. The probe hands the env its landing rule and, with `--hold`, its walk
step (`rollout.Rules`); nothing else changes.

`sagittal` sweeps the table's sagittal step entries (deadband, punch, gain, saturation of the
gyro input; the other entries as the default table) at 0 and 180 degrees, one compile for
the whole sweep (the tables are the candidate axis of `trial.evaluate`). With
`--first-step C,C` it pushes the table as it is instead, once with its own steps and once
for each C with its **first capture step forced**: the step the table fires from STOP lands
C m ahead of the body point along the push (behind it for a push from ahead), whatever
x_capture the table asked for; its lateral part and every later step are the table's (the
env's policy rule, `rollout.Rules.act`, wraps the table's). The table's own x_capture is
still capped at `recovery.x_capture_max_m`; C is not. One compile for all of it. `--trace J` pushes J N·s from the first direction under each of those step
rules and prints the path of both soles, their pitch and the torso's (from the trial's qpos,
MuJoCo C kinematics), the planned landing and ξ_x, tick by tick (`--figure`: drawn).
"""

from __future__ import annotations

import argparse
import itertools
import math
import sys
import time
from pathlib import Path

from pushrec_jax import jsonout

MAGNITUDES = [1.25 + 0.125 * i for i in range(13)]     # 1.25 ... 2.75 N·s


def parse(argv):
    from pushrec_jax import config as config_lib
    from pushrec_jax.config import ConfigError
    from pushrec_jax.deploy import export

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("probe", choices=("lateral", "sagittal"))
    p.add_argument("--params", default=None, metavar="PATH.npz",
                   help="an exported table (default: the hand-tuned one)")
    p.add_argument("--directions", default=None, metavar="DEG,DEG",
                   help="lateral: 67.5,90,112.5; sagittal: 0,180")
    p.add_argument("--clear", type=float, default=0.09, help="crossover: least width, m")
    p.add_argument("--max-width", type=float, default=0.18, help="crossover: most width, m")
    p.add_argument("--trigger", type=float, default=0.03,
                   help="crossover: the capture point this far across the support foot, m")
    p.add_argument("--hold", action="store_true",
                   help="crossover: stop in the crossed stance (no closing step after it)")
    p.add_argument("--trace", type=float, default=None, metavar="J",
                   help="lateral: one push of J N·s toward +y under both rules, tick by "
                        "tick; sagittal: from the first direction, with the table's own "
                        "step and each --first-step")
    p.add_argument("--first-step", default=None, metavar="M,M",
                   help="sagittal: the first capture step forced to land M m from the "
                        "body point along the push (instead of the sweep)")
    p.add_argument("--figure", default=None, metavar="PATH.png", help="with --trace: draw it")
    p.add_argument("--set", action="append", default=[], metavar="a.b=value")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    try:
        default_dirs = "67.5,90,112.5" if args.probe == "lateral" else "0,180"
        try:
            args.directions = [float(d) for d in (args.directions or default_dirs).split(",")]
        except ValueError:
            raise ConfigError(f"--directions {args.directions!r}: not a list of degrees")
        if not all(math.isfinite(d) for d in args.directions):
            raise ConfigError(f"--directions {args.directions}: not finite")
        if not 0.0 < args.clear < args.max_width:
            raise ConfigError("need 0 < --clear < --max-width")
        if not args.trigger >= 0.0:
            raise ConfigError("--trigger must be >= 0")
        args.first_step = parse_first_step(args.first_step, args.probe, args.directions)
        if args.trace is not None and not (args.trace > 0.0 and math.isfinite(args.trace)):
            raise ConfigError("--trace takes a positive impulse")
        if args.trace is not None and args.probe == "sagittal" and not args.first_step:
            raise ConfigError("--trace with the sagittal probe needs --first-step")
        if args.figure and (args.trace is None or not Path(args.figure).parent.is_dir()):
            raise ConfigError(f"--figure {args.figure}: needs --trace and an existing folder")
        cfg = config_lib.Config()
        if args.params:
            ex = export.load(args.params)
            if ex.policy_kind != "table":
                raise ConfigError(f"--params {args.params}: a {ex.policy_kind} export, not a table")
            cfg = config_lib.from_dict(config_lib.Config, ex.config)
        cfg = config_lib.apply_overrides(cfg, ["sim.dt_s=0.002"] + args.set)
        cfg = config_lib.apply_overrides(cfg, ["env.walk=stop"]).validate()
    except (ConfigError, export.ExportError) as err:
        p.exit(2, f"step_reach: {err}\n")
    return args, cfg


def parse_first_step(text, probe, directions):
    """`--first-step M,M` as a list of landing distances (m), or [] when not given."""
    from pushrec_jax.config import ConfigError

    if text is None:
        return []
    if probe != "sagittal":
        raise ConfigError("--first-step goes with the sagittal probe")
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise ConfigError(f"--first-step {text!r}: not a list of metres")
    if not all(math.isfinite(v) and v > 0.0 for v in values):
        raise ConfigError(f"--first-step {text}: every distance must be positive and finite")
    for d in directions:
        if abs(math.cos(math.radians(d))) < 1e-6:
            raise ConfigError(f"--first-step: direction {d:g} has no sagittal part")
    return values


def the_table(args, env):
    """The table pushed: `--params`'s, or the hand-tuned default."""
    from pushrec_jax.eval import evaluate

    return evaluate.named_table(args.params or "default", env.cfg.table, env.robot)[0]


def own_side_offset(support_pose, point, support):
    """How far `point` lies beside the support foot toward the free foot's own side, in the
    support foot's frame (m; < 0: across the support foot's centre)."""
    from pushrec_jax.control import walk

    side = (support == walk.RIGHT) * 2.0 - 1.0      # +1: the left foot is the free one
    rel = walk._rot2(support_pose[2]).T @ (point - support_pose[:2])
    return side * rel[1], rel[0], side


def crossover_landing(clear_m, max_width_m, trigger_m):
    """`walk.plan_landing` with a crossover capture step (module docstring): a
    `walk.LandingRule`."""
    import jax.numpy as jnp

    from pushrec_jax.control import walk

    own = walk.plan_landing

    def landing(p, feet, body, support, velocity, inputs, use_override):
        swing_end, torso_end, zmp_point = own(p, feet, body, support, velocity, inputs,
                                              use_override)
        u_sup = feet[support]
        capture = body[:2] + walk._rot2(body[2]) @ inputs.step_target
        beside, ahead, side = own_side_offset(u_sup, capture, support)
        across = use_override & (beside < -trigger_m)
        ry = -side * jnp.clip(-beside + p.foot_y, clear_m, max_width_m)
        rx = jnp.clip(ahead, -p.capture_reach[0], p.capture_reach[0])
        crossed = jnp.concatenate([u_sup[:2] + walk._rot2(u_sup[2]) @ jnp.stack([rx, ry]),
                                   u_sup[2:]])
        swing_end = jnp.where(across, crossed, swing_end)
        feet_after = jnp.where(support == walk.RIGHT, jnp.stack([swing_end, u_sup]),
                               jnp.stack([u_sup, swing_end]))
        torso_end = jnp.where(across, walk._mid(feet_after[0], feet_after[1]), torso_end)
        return swing_end, torso_end, zmp_point

    return landing


def holding_walk_step(p, state, command, inputs, obs, dt_s, landing):
    """`walk.walk_step` that ends a capture step landing across the support foot in STOP."""
    from pushrec_jax.control import walk

    s, out = walk.walk_step(p, state, command, inputs, obs, dt_s, landing)
    beside = own_side_offset(s.feet[s.support], s.swing_end[:2], s.support)[0]
    crossed = s.active & s.overridden & (beside < 0.0)
    return s._replace(closing=s.closing | crossed), out


def rules_for(variant, args):
    """The env's rules for one variant: "capture" the walk's own, "crossover" its landing
    rule (and with `--hold` the walk step that stops in the crossed stance)."""
    from pushrec_jax.control import rollout

    if variant == "capture":
        return rollout.Rules()
    landing = crossover_landing(args.clear, args.max_width, args.trigger)
    if args.hold:
        return rollout.Rules(walk_step=holding_walk_step, landing=landing)
    return rollout.Rules(landing=landing)


def pushes_for(env, directions):
    """Every direction x `MAGNITUDES`, standing, as one batch (direction-major)."""
    from pushrec_jax.task import trial

    return trial.region_pushes(env, trial.Grid(tuple(directions), tuple(MAGNITUDES)))


def largest(fell_by_direction):
    import numpy as np

    from pushrec_jax.task import trial

    return [float(r) for r in trial.largest_survived(np.asarray(MAGNITUDES),
                                                     ~np.asarray(fell_by_direction))]


def run_lateral(args, cfg):
    import jax
    import numpy as np

    from pushrec_jax.task import trial
    from pushrec_jax.task.env import PushRecoveryEnv

    out, pattern = {}, {}
    base = PushRecoveryEnv(cfg)
    for variant in ("capture", "crossover"):
        env = base.with_rules(rules_for(variant, args))
        table = the_table(args, env)
        batch = jax.tree.map(lambda x: x[None], table)
        res = jax.jit(lambda p, q: trial.evaluate(env, p, q))(
            batch, pushes_for(env, args.directions))
        fell = np.asarray(res.fell)[0].reshape(len(args.directions), len(MAGNITUDES))
        names = [str(d) for d in args.directions]
        out[variant] = dict(zip(names, largest(fell)))
        # Every magnitude, "." survived and "X" fell: a push past the first fall may stand.
        pattern[variant] = {n: "".join("X" if f else "." for f in row)
                            for n, row in zip(names, fell)}
    return out, pattern


def trace_lateral(args, cfg):
    """One push of `--trace` N·s toward +y with each landing rule: the tick-by-tick path of
    the soles, the planned landing and ξ_y, from the push to the fall or the trial's end."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from pushrec_jax.control import walk
    from pushrec_jax.task import trial
    from pushrec_jax.task.env import PushRecoveryEnv

    traces = {}
    base = PushRecoveryEnv(cfg)
    for variant in ("capture", "crossover"):
        env = base.with_rules(rules_for(variant, args))
        table = the_table(args, env)
        _, tr = jax.jit(lambda p: trial.run(env, p, jnp.asarray([0.0, args.trace]),
                                            env.push_step()))(table)
        com, soles = np.asarray(tr.com), np.asarray(tr.soles)
        xi_y = com[:, 1] + float(env.params.tau) * np.gradient(com[:, 1], env.dt)
        rows = []
        for i in range(env.push_step() // env.substeps - 1, env.n_ticks):
            rows.append({"t_s": round((i + 1) * env.dt, 3),
                         "ws": walk.WS_NAMES[int(tr.ws[i])],
                         "support": "LR"[int(tr.support[i])],
                         "landing_y": round(float(tr.swing_end[i][1]), 3),
                         "left_y": round(float(soles[i, 0, 1]), 3),
                         "right_y": round(float(soles[i, 1, 1]), 3),
                         "xi_y": round(float(xi_y[i]), 3),
                         "roll_deg": round(float(np.degrees(tr.theta_imu[i][0])), 1)})
            if bool(tr.fallen[i]):
                rows[-1]["fell"] = True
                break
        traces[variant] = rows
    return traces, 0.5 * env.spec.foot_size_m[1]


def plot_traces(traces, half_width_m, impulse_ns, table_name, path):
    """The soles' lateral extent, the planned landing and ξ_y against time, per rule."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, axes = plt.subplots(1, len(traces), figsize=(5.2 * len(traces), 4.0), sharey=True)
    titles = {"capture": "the walk's capture landing (no crossing)",
              "crossover": "crossover landing (upper bound: no foot contacts)"}
    for ax, (variant, rows) in zip(np.atleast_1d(axes), traces.items()):
        t = np.array([r["t_s"] for r in rows])
        for foot, colour in (("left_y", "tab:blue"), ("right_y", "tab:red")):
            y = np.array([r[foot] for r in rows])
            ax.fill_between(t, y - half_width_m, y + half_width_m, color=colour, alpha=0.25,
                            label=f"{foot[:-2]} sole ({2000 * half_width_m:.0f} mm)")
        ax.plot(t, [r["xi_y"] for r in rows], "k", lw=2, label="capture point ξ_y")
        ax.plot(t, [r["landing_y"] for r in rows], "k:", label="planned landing of the swing foot")
        if rows[-1].get("fell"):
            ax.axvline(rows[-1]["t_s"], color="grey", ls="--", label="fall")
        ax.set_title(titles[variant], fontsize=10)
        ax.set_xlabel("time (s); the push at %.2f s" % rows[0]["t_s"])
        ax.grid(alpha=0.3)
    np.atleast_1d(axes)[0].set_ylabel("y (m), + = toward the push")
    np.atleast_1d(axes)[0].legend(fontsize=7, loc="upper left")
    fig.suptitle(f"{impulse_ns:g} N·s toward +y, standing, table {table_name} (MJX)",
                 fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_sagittal(traces, impulse_ns, direction_deg, table_name, path):
    """Per step rule: the soles' x, the planned landing and ξ_x (top); each sole's pitch and
    the torso's (bottom), against time."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    n = len(traces)
    fig, axes = plt.subplots(2, n, figsize=(4.6 * n, 6.4), sharex=True, sharey="row",
                             squeeze=False)
    for k, (rule, rows) in enumerate(traces.items()):
        t = np.array([r["t_s"] for r in rows])
        top, bottom = axes[0, k], axes[1, k]
        for foot, colour in (("left", "tab:blue"), ("right", "tab:red")):
            top.plot(t, [r[f"{foot}_x"] for r in rows], color=colour, label=f"{foot} sole x")
            bottom.plot(t, [r[f"{foot}_pitch_deg"] for r in rows], color=colour,
                        label=f"{foot} sole")
        top.plot(t, [r["xi_x"] for r in rows], "k", lw=2, label="capture point ξ_x")
        top.plot(t, [r["landing_x"] for r in rows], "k:", label="planned landing")
        bottom.plot(t, [r["torso_pitch_deg"] for r in rows], "k", lw=2, label="torso")
        for ax in (top, bottom):
            if rows[-1].get("fell"):
                ax.axvline(rows[-1]["t_s"], color="grey", ls="--",
                           label="fall" if ax is top else None)
            ax.grid(alpha=0.3)
        top.set_title(rule if rule == "table" else rule.replace("first step", "first step at"),
                      fontsize=10)
        bottom.set_xlabel("time (s); the push at %.2f s" % rows[0]["t_s"])
    axes[0, 0].set_ylabel("x (m), + = forward")
    axes[1, 0].set_ylabel("pitch (deg), + = forward / toe down")
    axes[0, 0].legend(fontsize=7, loc="upper left")
    axes[1, 0].legend(fontsize=7, loc="upper left")
    fig.suptitle(f"{impulse_ns:g} N·s at {direction_deg:g}°, standing, table {table_name} (MJX)",
                 fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run_sagittal(args, cfg):
    import jax
    import jax.numpy as jnp
    import numpy as np

    from pushrec_jax.control import policy
    from pushrec_jax.task import trial
    from pushrec_jax.task.env import PushRecoveryEnv

    env = PushRecoveryEnv(cfg)
    base = the_table(args, env)._asdict()
    # (deadband rad/s, punch m, gain m per rad/s, saturation m), set in every cell; the
    # default table's: 1.0, 0.03, 0.05, 0.15 (`policy.default_table`).
    fields = ("deadband", "punch", "gain", "saturation")
    grid = list(itertools.product([0.6, 1.0], [0.03, 0.06, 0.1], [0.05, 0.1], [0.15, 0.25]))
    step, sagittal, gyro = 2, 0, 1          # controller, channel, input axes of a cell
    tables = []
    for values in grid:
        t = {k: np.array(a) for k, a in base.items()}
        for name, v in zip(fields, values):
            t[name][..., step, sagittal, gyro] = v
        tables.append(t)
    batch = policy.TableParams(**{k: jnp.asarray(np.stack([t[k] for t in tables]))
                                  for k in base})
    res = jax.jit(lambda p, q: trial.evaluate(env, p, q))(batch,
                                                          pushes_for(env, args.directions))
    fell = np.asarray(res.fell).reshape(len(grid), len(args.directions), len(MAGNITUDES))
    rows = [{"deadband": g[0], "punch_m": g[1], "gain": g[2], "saturation_m": g[3],
             "largest_ns": dict(zip([str(d) for d in args.directions], largest(f)))}
            for g, f in zip(grid, fell)]
    best = {str(d): max(r["largest_ns"][str(d)] for r in rows) for d in args.directions}
    return {"sweep": rows, "best_ns": best}


def first_step_act(own_act, landing_m):
    """`policy.act` whose first capture step lands `landing_m` from the body point: when the
    table fires the step strategy from STOP, its sagittal x_capture becomes `landing_m`
    (signed: negative steps back). Every other tick and every later step is the table's.
    `landing_m` may be traced (0: the table's own step)."""
    import jax.numpy as jnp

    from pushrec_jax.control import walk

    def act(spec, rec, params, obs, ws, ps_hip, ps_step):
        a = own_act(spec, rec, params, obs, ws, ps_hip, ps_step)
        x = a.x_capture
        first = (ws == walk.STOP) & jnp.any(x != 0.0) & (landing_m != 0.0)
        return a._replace(x_capture=jnp.where(first, x.at[0].set(landing_m), x))

    return act


def _forced_trials(env, table, landing, pushes):
    """Trial results and traces of `table` against `pushes`, each trial with its own forced
    first step (`landing` (P,), m; 0 the table's own)."""
    import jax

    from pushrec_jax.task import trial

    def one(c, impulse, push_step, phase, key):
        forced = env.with_rules(env.rules._replace(act=first_step_act(env.rules.act, c)))
        return trial.run(forced, table, impulse, push_step, phase, key)

    return jax.jit(jax.vmap(one))(landing, *pushes)


def run_first_step(args, cfg):
    """The table's largest push per direction with its own steps and with each forced first
    step, one compile for all."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from pushrec_jax.task.env import PushRecoveryEnv

    env = PushRecoveryEnv(cfg)
    table = the_table(args, env)
    pushes = pushes_for(env, args.directions)
    rules = [0.0] + list(args.first_step)
    sign = np.sign(np.cos(np.radians(args.directions)))
    n = len(MAGNITUDES)
    landing = np.concatenate([np.repeat(c * sign, n) for c in rules]).astype(np.float32)
    tiled = jax.tree.map(lambda a: jnp.concatenate([a] * len(rules)), pushes)
    res, _ = _forced_trials(env, table, jnp.asarray(landing), tiled)
    fell = np.asarray(res.fell).reshape(len(rules), len(args.directions), n)
    names = [str(d) for d in args.directions]
    rows = [{"first_step_m": "table" if c == 0.0 else c,
             "largest_ns": dict(zip(names, largest(f))),
             "survived": {k: "".join("X" if x else "." for x in row)
                          for k, row in zip(names, f)}}
            for c, f in zip(rules, fell)]
    return {"first_step": rows}


def pitches_deg(model, qpos, sole_site_ids, torso_body_id):
    """Pitch (deg, forward / toe down positive) of each sole and of the torso at every row
    of `qpos` (T, nq): (T, 3), left sole, right sole, torso, from MuJoCo C kinematics."""
    import mujoco
    import numpy as np

    data = mujoco.MjData(model)
    out = np.zeros((len(qpos), 3))
    for i, q in enumerate(qpos):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        frames = [data.site_xmat[s] for s in sole_site_ids] + [data.xmat[torso_body_id]]
        for j, r in enumerate(frames):
            r = r.reshape(3, 3)
            out[i, j] = np.degrees(np.arctan2(-r[2, 0], r[2, 2]))
    return out


def trace_sagittal(args, cfg):
    """One push of `--trace` N·s from the first direction with the table's own step and each
    forced first step: both soles, their pitch, the planned landing and ξ_x, tick by tick."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from pushrec_jax.control import walk
    from pushrec_jax.task import trial
    from pushrec_jax.task.env import PushRecoveryEnv

    env = PushRecoveryEnv(cfg)
    table = the_table(args, env)
    d = math.radians(args.directions[0])
    rules = [0.0] + list(args.first_step)
    k = len(rules)
    sign = math.copysign(1.0, math.cos(d))
    push = trial.region_pushes(env, trial.Grid((args.directions[0],), (args.trace,)))
    one = jax.tree.map(lambda a: jnp.concatenate([a] * k), push)     # the same push, k rules
    res, tr = _forced_trials(env, table, jnp.asarray([c * sign for c in rules], jnp.float32),
                             one)
    traces = {}
    start = env.push_step() // env.substeps - 1
    for r, c in enumerate(rules):
        com, soles = np.asarray(tr.com[r]), np.asarray(tr.soles[r])
        xi = com[:, 0] + float(env.params.tau) * np.gradient(com[:, 0], env.dt)
        pitch = pitches_deg(env.robot.model, np.asarray(tr.qpos[r]),
                            env.spec.sole_site_ids, env.spec.torso_body_id)
        rows = []
        for i in range(start, env.n_ticks):
            rows.append({"t_s": round((i + 1) * env.dt, 3),
                         "ws": walk.WS_NAMES[int(tr.ws[r][i])],
                         "support": "LR"[int(tr.support[r][i])],
                         "landing_x": round(float(tr.swing_end[r][i][0]), 3),
                         "left_x": round(float(soles[i, 0, 0]), 3),
                         "right_x": round(float(soles[i, 1, 0]), 3),
                         "left_z": round(float(soles[i, 0, 2]), 3),
                         "right_z": round(float(soles[i, 1, 2]), 3),
                         "left_pitch_deg": round(float(pitch[i, 0]), 1),
                         "right_pitch_deg": round(float(pitch[i, 1]), 1),
                         "xi_x": round(float(xi[i]), 3),
                         "torso_pitch_deg": round(float(pitch[i, 2]), 1),
                         "theta_imu_pitch_deg": round(float(np.degrees(tr.theta_imu[r][i][1])),
                                                      1)})
            if bool(tr.fallen[r][i]):
                rows[-1]["fell"] = True
                break
        traces["table" if c == 0.0 else f"first step {c:g} m"] = rows
    return traces


def main(argv=None) -> int:
    args, cfg = parse(sys.argv[1:] if argv is None else argv)
    from pushrec_jax.jaxsetup import enable_compilation_cache

    enable_compilation_cache()

    t0 = time.perf_counter()
    if args.trace is not None and args.probe == "sagittal":
        result = {"trace": trace_sagittal(args, cfg)}
        if args.figure:
            plot_sagittal(result["trace"], args.trace, args.directions[0],
                          args.params or "default", args.figure)
    elif args.trace is not None:
        traces, half_width = trace_lateral(args, cfg)
        result = {"trace": traces}
        if args.figure:
            plot_traces(traces, half_width, args.trace, args.params or "default",
                        args.figure)
    elif args.probe == "lateral":
        largest_ns, pattern = run_lateral(args, cfg)
        result = {"largest_ns": largest_ns, "survived": pattern}
    elif args.first_step:
        result = run_first_step(args, cfg)
    else:
        result = run_sagittal(args, cfg)
    result.update(probe=args.probe, table=args.params or "default", hold=args.hold, dt_s=cfg.sim.dt_s, magnitudes_ns=MAGNITUDES,
                  wall_s=round(time.perf_counter() - t0, 1))
    if args.json:
        print(jsonout.dumps(result))
    elif args.trace is not None:
        for variant, rows in result["trace"].items():
            print(variant)
            for row in rows:
                print("  ".join(f"{k} {v}" for k, v in row.items()))
    else:
        print(jsonout.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
