"""Figures people look at: the walk (ZMP, CoM, footsteps), one push (θ_IMU, θ_gyro, R and
the strategies over time), training curves, region against wall seconds, and a rendered
filmstrip of the robot.

Stability regions are drawn by `evaluate.plot_regions`. Every function takes NumPy arrays
(or JAX arrays, converted here) and either draws into the axes it is given or makes its own
figure; `path` saves it and closes it. Units are on every axis.
"""

from __future__ import annotations

import os

import jax
import mujoco
import numpy as np

from pushrec_jax.control import walk

# Strategy colours shared by every figure of one push.
STRATEGY_COLOURS = {"ankle": "tab:green", "hip": "tab:orange", "step": "tab:purple"}


class RenderUnavailable(RuntimeError):
    """No OpenGL context could be made (no display, no EGL / OSMesa): draw plots instead."""


def _pyplot(path):
    import matplotlib  # boundary: the backend is chosen before pyplot loads
    if path is not None:
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # boundary: the backend is chosen before pyplot loads
    return plt


def _save(fig, plt, path):
    if path is not None:
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)


def plot_walk(trace, dt: float, spec, path: str | os.PathLike | None = None, title: str = "",
              axes=None):
    """ZMP reference, CoM and footsteps in the floor plane, and x, y against time.

    `trace` is a `rollout.Trace`. The CoM is drawn in the walk frame, shifted by its
    standing offset from the LIPM body point. Returns the three axes.
    """

    plt = _pyplot(path)
    trace = _numpy(trace)
    t = np.arange(len(trace.ws)) * dt
    com = trace.com[:, :2] - (trace.com[0, :2] - trace.body_ref[0, :2])
    zmp = trace.zmp_ref
    length, width = spec.foot_size_m
    fig = None
    if axes is None:
        fig, axes = plt.subplots(1, 3, figsize=(14, 4.2),
                                 gridspec_kw={"width_ratios": [1.6, 1, 1]})
    ax = axes[0]
    for side, colour in ((walk.LEFT, "tab:blue"), (walk.RIGHT, "tab:red")):
        landed = trace.feet_ref[(trace.ws == walk.DS2) | (trace.ws == walk.STOP), side]
        spots = np.unique(np.round(landed[:, :2], 4), axis=0)
        cx, cy = spec.feet.center_m[side]          # the sole box from its sole point
        for x, y in spots:
            ax.add_patch(plt.Rectangle((x + cx - length / 2, y + cy - width / 2), length,
                                       width, fill=False, ec=colour, lw=1))
        ax.plot([], [], color=colour, label=f"{'left' if side == walk.LEFT else 'right'} "
                                            f"footsteps")
    ax.plot(zmp[:, 0], zmp[:, 1], "k-", lw=1, label="reference ZMP")
    ax.plot(com[:, 0], com[:, 1], "g-", lw=1.5, label="CoM (simulated)")
    ax.set(xlabel="x (m)", ylabel="y (m)", title=title or "ZMP, CoM and footsteps",
           aspect="equal")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.3), ncol=2, fontsize=8)
    for k, (ax, name) in enumerate(zip(axes[1:], ("x (forward)", "y (lateral)"))):
        ax.plot(t, zmp[:, k], "k-", lw=1, label="reference ZMP")
        ax.plot(t, trace.body_ref[:, k], "b--", lw=1, label="LIPM body point")
        ax.plot(t, com[:, k], "g-", lw=1.5, label="CoM (simulated)")
        ax.set(xlabel="time (s)", ylabel=f"{name} (m)", title=f"{name} against time")
        ax.legend(fontsize=8)
    if fig is not None:
        _save(fig, plt, path)
    return axes


def strategy_activity(trace) -> dict[str, np.ndarray]:
    """Per tick, whether each strategy acted: ankle (p_aux != 0), hip (PS_hip > 0), step
    (PS_step, or the walk executing a capture step). `trace` is one `trial.TrialTrace`."""
    trace = _numpy(trace)
    return {"ankle": np.any(trace.p_aux != 0, axis=-1),
            "hip": np.any(trace.ps_hip > 0, axis=-1),
            "step": (trace.ps_step > 0) | trace.on_capture_step.astype(bool)}


def strategies_fired(trace, dt: float) -> dict[str, float | None]:
    """The time (s, from the trial's start) each strategy first acted; None if it never did."""
    out = {}
    for name, on in strategy_activity(trace).items():
        idx = np.flatnonzero(on)
        out[name] = round(float(idx[0] * dt), 3) if idx.size else None
    return out


def plot_push(traces: dict, dt: float, push_time_s: float | None = None,
              path: str | os.PathLike | None = None, title: str = ""):
    """One push seen by each named table (columns): θ_IMU and θ_gyro (roll, pitch), R, and
    when each strategy acted. `traces` maps a name to a `trial.TrialTrace`."""
    plt = _pyplot(path)
    names = list(traces)
    fig, axes = plt.subplots(4, len(names), figsize=(5.2 * len(names), 9.5), sharex=True,
                             squeeze=False, gridspec_kw={"height_ratios": [1, 1, 1, 0.55]})
    for j, name in enumerate(names):
        tr = _numpy(traces[name])
        t = (np.arange(len(tr.r)) + 1) * dt
        fallen = np.flatnonzero(tr.fallen)
        col = axes[:, j]
        for k, lab in enumerate(("roll", "pitch")):
            col[0].plot(t, np.degrees(tr.theta_imu[:, k]), label=f"θ_IMU {lab}")
            col[1].plot(t, tr.theta_gyro[:, k], label=f"θ_gyro {lab}")
        col[0].set(ylabel="θ_IMU (deg)", title=f"{name}" + (f" — fell at {t[fallen[0]]:.2f} s"
                                                            if fallen.size else " — stood"))
        col[1].set(ylabel="θ_gyro (rad/s)")
        col[2].plot(t, tr.r, "k-", lw=1)
        col[2].set(ylabel="R (eq. 10)")
        for i, (sname, on) in enumerate(strategy_activity(tr).items()):
            col[3].fill_between(t, i - 0.4, i + 0.4, where=on, step="mid",
                                color=STRATEGY_COLOURS[sname], alpha=0.8)
        col[3].set(yticks=range(3), yticklabels=list(STRATEGY_COLOURS), ylim=(-0.6, 2.6),
                   xlabel="time (s)", ylabel="acting")
        for ax in col[:3]:
            ax.grid(alpha=0.3)
            if push_time_s is not None:
                ax.axvline(push_time_s, color="r", lw=0.8, ls=":")
        col[0].legend(fontsize=8)
        col[1].legend(fontsize=8)
    if title:
        fig.suptitle(title)
    _save(fig, plt, path)
    return axes


def plot_training(runs: dict, path: str | os.PathLike | None = None, axes=None,
                  title: str = ""):
    """Training curves of named runs: the current table's fitness and fall rate per episode.
    `runs` maps a name to metric rows (dicts with episode, fitness, fall_rate, as in
    metrics.jsonl)."""
    plt = _pyplot(path)
    fig = None
    if axes is None:
        fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    for name, rows in runs.items():
        ep = [r["episode"] for r in rows]
        axes[0].plot(ep, [r["fitness"] for r in rows], label=name)
        axes[1].plot(ep, [100 * r["fall_rate"] for r in rows], label=name)
    axes[0].set(xlabel="episode", ylabel="fitness (−mean R − fall penalty)",
                title=title or "current table, this episode's pushes")
    axes[1].set(xlabel="episode", ylabel="falls (%)", title="fall rate")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    if fig is not None:
        _save(fig, plt, path)
    return axes


def plot_region_against_time(runs: dict, path: str | os.PathLike | None = None,
                             targets: dict | None = None, title: str = ""):
    """Time to quality: the validated region (N² s²) of each named run against its wall
    seconds, standing and walking side by side. `runs` maps a name to metric rows (dicts
    with wall_s, validation_stand_ns2, validation_walk_ns2, as a `train.validation=region`
    run writes to metrics.jsonl; rows without a validation are skipped). `targets` maps
    "stop" / "forward" to a region drawn as a dashed line (the table to beat)."""
    plt = _pyplot(path)
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8), sharex=True)
    for ax, key, walk_name in ((axes[0], "validation_stand_ns2", "stop"),
                               (axes[1], "validation_walk_ns2", "forward")):
        for name, rows in runs.items():
            pts = [(r["wall_s"], r[key]) for r in rows if r.get(key) is not None]
            if pts:
                ax.plot(*zip(*pts), marker="o", ms=3, label=name)
        if targets and walk_name in targets:
            ax.axhline(targets[walk_name], ls="--", color="k", lw=1,
                       label=f"target {targets[walk_name]:g}")
        ax.set(xlabel="wall seconds (compile included)", ylabel="region (N² s²)",
               title=f"{'standing' if walk_name == 'stop' else 'walking'}"
                     + (f": {title}" if title else ""))
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    _save(fig, plt, path)
    return axes


def filmstrip(robot, qpos, frame_ticks, width: int = 320, height: int = 320,
              distance: float = 1.1, azimuth: float = 135.0, elevation: float = -12.0
              ) -> np.ndarray:
    """Render the robot at `qpos[i]` for each i in `frame_ticks`, side by side: a
    (height, width * n, 3) uint8 image. Raises RenderUnavailable without OpenGL (set
    MUJOCO_GL=egl or osmesa on a headless machine)."""

    m = robot.model
    try:
        renderer = mujoco.Renderer(m, height, width)
    except Exception as err:   # no display / EGL / OSMesa: the caller draws plots instead
        raise RenderUnavailable(f"no OpenGL context for mujoco.Renderer "
                                f"({type(err).__name__}: {err})") from None
    d = mujoco.MjData(m)
    cam = mujoco.MjvCamera()
    cam.distance, cam.azimuth, cam.elevation = distance, azimuth, elevation
    frames = []
    try:
        for i in frame_ticks:
            d.qpos[:] = np.asarray(qpos[int(i)], np.float64)
            mujoco.mj_forward(m, d)
            cam.lookat[:] = d.subtree_com[robot.spec.torso_body_id]
            renderer.update_scene(d, camera=cam)
            frames.append(renderer.render().copy())
    finally:
        renderer.close()
    return np.concatenate(frames, axis=1)


def _numpy(tree):
    return jax.tree.map(np.asarray, tree)
