"""Stability regions compared and drawn: the paper's Fig. 3 (region over 2-D impulses) and
Fig. 5 (pushes during walking, by walk phase).

The sweep itself is `trial.stability_region`; this module names the tables people compare
(none = the bare walk, default = the hand-tuned table, a learned export) and draws them.
"""

from __future__ import annotations

import os

import numpy as np

from pushrec_jax import trial

COLOURS = {"none": "#888888", "default": "#1f77b4", "learned": "#d62728"}


def named_table(name: str, spec, robot=None):
    """'none', 'default' or a path to an export `.npz` -> (TableParams, TableSpec)."""
    from pushrec_jax import export, policy

    if name == "none":
        return policy.zeros(spec), spec
    if name == "default":
        return policy.default_table(spec), spec
    ex = export.load(name, robot)
    return export.table_params(ex), export.table_spec(ex)


def region_polygon(region: trial.Region, phase: int = 0) -> np.ndarray:
    """(D + 1, 2) closed polygon of the largest impulses survived, (J_x, J_y) in N*s."""
    a = np.radians(region.directions_deg)
    r = region.max_impulse_ns[phase]
    xy = np.stack([r * np.cos(a), r * np.sin(a)], -1)
    return np.concatenate([xy, xy[:1]])


def plot_regions(regions: dict, path: str | os.PathLike | None = None, title: str = "",
                 ax=None):
    """Draw each named region (phase 0, and the phase mean dashed when there are several)."""
    import matplotlib
    if ax is None and path is not None:
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    own = ax is None
    if own:
        fig, ax = plt.subplots(figsize=(5.2, 5.2))
    rmax = 0.1
    for name, reg in regions.items():
        c = COLOURS.get(name)
        n_ph = reg.max_impulse_ns.shape[0]
        area = float(np.mean(reg.area_ns2))
        label = f"{name}: {area:.2f} N²s²" + (f" (mean of {n_ph} phases)" if n_ph > 1 else "")
        if n_ph > 1:
            worst = trial.Region(reg.directions_deg, reg.max_impulse_ns.min(axis=0)[None],
                                 reg.area_ns2, reg.survived, reg.fitness)
            p = region_polygon(worst)
            ax.plot(p[:, 0], p[:, 1], "--", color=c, lw=1, alpha=0.8)
        p = region_polygon(reg, 0) if n_ph == 1 else _mean_polygon(reg)
        ax.fill(p[:, 0], p[:, 1], color=c, alpha=0.15)
        ax.plot(p[:, 0], p[:, 1], "-o", color=c, ms=3, label=label)
        rmax = max(rmax, float(reg.max_impulse_ns.max()))
    lim = 1.1 * rmax
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.set_aspect("equal")
    ax.axhline(0, color="k", lw=0.5)
    ax.axvline(0, color="k", lw=0.5)
    ax.set_xlabel("J_x (N·s), + = push from behind")
    ax.set_ylabel("J_y (N·s), + = push toward the left")
    ax.set_title(title or "Stability region: largest impulse survived")
    ax.legend(loc="lower left", fontsize=8)
    ax.grid(alpha=0.3)
    if own and path is not None:
        fig.tight_layout()
        fig.savefig(path, dpi=120)
        plt.close(fig)
    return ax


def _mean_polygon(reg: trial.Region) -> np.ndarray:
    mean = trial.Region(reg.directions_deg, reg.max_impulse_ns.mean(axis=0)[None],
                        reg.area_ns2, reg.survived, reg.fitness)
    return region_polygon(mean)
