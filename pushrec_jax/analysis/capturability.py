"""What the LIPM allows: the largest push an ideal controller of this robot could stop.

The measured stability region (`trial.stability_region`) says what our controller does. This
says what the linear inverted pendulum (paper eq. 1-2, the walk's own model) allows on the
same feet, the same reach and the same step timing, so a target can be read against both.
It is the N-step capturability of Koolen et al. (IJRR 2012) for N = 0, 1, 2 and 3, on our
feet:

- the push sets the CoM moving at v0 = J / M from where it stands, so the capture point
  (paper eq. 6) starts at ξ0 = c0 + τ v0 (τ = sqrt(z0 / g)) and runs as ξ' = (ξ - p) / τ;
- 0 steps: the ZMP p may be anywhere in the support polygon (both soles), and the push is
  stopped iff ξ0 lies inside it (the ankle strategy at its best);
- 1 step, as the walk's capture step from STOP (`walk.walk_step`): first `fire_s` (the time
  the high level takes to fire the step) and DS1 (ph1 of `walk.capture_t_step_s`) with p in
  both soles, then SS (ph2 - ph1 of it) with p in the stance sole, then the swing foot lands
  within the walk's reach of the stance foot (`walk.capture_max_step_m` ahead or behind,
  `capture_min_width_m` to `capture_max_width_m` out, never across); stopped iff ξ at
  touchdown lies in the hull of the two soles.
- 2 steps: after the first touchdown the capture step's DS2 (1 - ph2 of it) and the next
  capture step's DS1 with p in the hull of both soles, then its SS in the landed sole, then
  the old stance foot lands within the walk's reach of the new one; stopped iff ξ at that
  touchdown lies in the hull of those two soles.
- 3 steps: the same again from the second touchdown, the first foot stepping once more; the
  first two landings on a grid (`THREE_STEP_GRID`), the third exact. Each step adds less:
  straight from behind, the k-th step's reach counts e^{-(k-1) T / τ} (0.28 for the second,
  0.08 for the third).

A constant p per phase loses nothing: ξ(t) = p + (ξ - p) e^{t/τ} for constant p, and any p(t)
in a convex sole gives a point of the same set. The soles are boxes in the walk frame
(standing, no yaw), so each reachable set of ξ is a box, and "ξ can reach the hull of sole A
and sole A + d" is "the segment s d, 0 <= s <= 1, meets the box R - A" (a slab test). After
the first step the hull of two soles is not a box, so two steps track support functions
h_X(u) = max_{x in X} u.x, which add under the phases' Minkowski sums and scale with them.
The last test (two convex polygons meet iff h_X(u) + h_Y(-u) >= 0 for every u) is checked on
their edge normals, which is exact (the separating axis theorem). The first landing is
searched on the grid of `landings`, the second one exactly.

With `push_lever_m` = `shed` = 0 it is an upper bound for this robot and walk: it takes a
perfect ZMP to the sole's edge, no foot tipping, no servo lag or torque limit, no angular
momentum from a push above the CoM, and a landing exactly where planned.

**The push's angular momentum.** The push lands on the torso, h = `push_lever_m` above the
CoM, so it also gives the body L0 = h J of angular momentum about the CoM (centroidal, about
the axis across the push). With it the capture point runs as ξ' = (ξ - p)/τ - L'/(M g τ)
(the ZMP equation M ẍ z = M g (x - p) - L', z = g τ²), and a bounded ξ needs

    ξ0 + κ L0 / (M g τ) = ∫ p(t) e^{-t/τ} dt / τ,   κ = 1 - ∫ L(t)/L0 e^{-t/τ} dt / τ,

for a given history L(t) (by parts, L(∞) = 0). κ = `shed` is the share of L0 the robot takes
out through its feet, weighted by e^{-t/τ}: 0 if it held the angular momentum for good (the
LIPM above), 1 if it shed it at once; L = L0 e^{-t/T} gives τ / (τ + T). So the bound with
shedding is the LIPM's with ξ0 moved out by κ h J / (M g τ), i.e. J scaled by 1 + κ h / z.
κ is a property of the controller, not of the robot: `measure_shed` measures it, with h and
the standing CoM, in MuJoCo C. A pure NumPy model, no MJX: a region in milliseconds.
"""

from __future__ import annotations

from typing import NamedTuple

import mujoco
import numpy as np

from pushrec_jax.control import walk
from pushrec_jax.eval import evaluate
from pushrec_jax.sim import robot as robot_lib
from pushrec_jax.task import trial

GRAVITY = 9.81          # m/s², as the walk's τ = sqrt(z0 / g) (walk.walk_params)


class CaptureModel(NamedTuple):
    """The numbers of the bound, SI units, walk frame at the standing pose."""

    mass_kg: float
    tau_s: float                 # LIPM time constant sqrt(z0 / g)
    com_xy_m: np.ndarray         # (2,) standing CoM from the soles' midpoint
    foot_y_m: float              # each sole point this far from the midline
    sole_box_m: np.ndarray       # (3,) heel x, toe x, half-width, from the sole point
                                 # (the box's centre sits `sole_outboard_m` outboard of it)
    fire_s: float                # push to the step's start (the high level's delay)
    ds_s: float                  # DS1 of a capture step: weight onto the stance foot
    ss_s: float                  # SS of a capture step: the swing, up to touchdown
    reach_m: np.ndarray          # (3,) max |dx| from the stance foot, min and max width
    ds2_s: float = 0.0           # DS2 of a capture step, after touchdown (two steps)
    push_lever_m: float = 0.0    # h: the push's angular momentum about the CoM per N·s, m
    shed: float = 0.0            # κ: the share of it shed through the feet (module docstring)
    sole_outboard_m: float = 0.0  # each sole box's centre, outboard of its sole point


def from_walk(params, fire_s: float = 0.0) -> CaptureModel:
    """The model for a resolved `walk.WalkParams` (feet, CoM, τ, capture timing and reach),
    with the push's angular momentum left out (the LIPM)."""
    t = float(params.capture_t_step)
    edges = np.asarray(params.foot_edges, np.float64)[0]   # the left foot's (mirrored: right)
    return CaptureModel(
        mass_kg=float(params.total_mass), tau_s=float(params.tau),
        com_xy_m=np.asarray(params.com_offset, np.float64),
        foot_y_m=float(params.foot_y),
        sole_box_m=np.array([edges[0], edges[1], (edges[3] - edges[2]) / 2]),
        sole_outboard_m=float((edges[3] + edges[2]) / 2),
        fire_s=float(fire_s), ds_s=float(params.ph1) * t,
        ss_s=float(params.ph2 - params.ph1) * t, ds2_s=float(1.0 - params.ph2) * t,
        reach_m=np.asarray(params.capture_reach, np.float64))


def _sole(m: CaptureModel, y):
    """Box (lo (2,), hi (2,)) of a sole whose sole point is at (0, y)."""
    heel, toe, half = m.sole_box_m
    y = y + np.sign(y) * m.sole_outboard_m
    return np.array([heel, y - half]), np.array([toe, y + half])


def _run(lo, hi, p_lo, p_hi, dt, tau):
    """Box of ξ after `dt` s from the box [lo, hi] with the ZMP anywhere in [p_lo, p_hi]."""
    e = np.exp(dt / tau)
    return e * lo - (e - 1.0) * p_hi, e * hi - (e - 1.0) * p_lo


def _segment_meets_box(d, q_lo, q_hi):
    """(..., K) whether the segment s * d (s in [0, 1], d (K, 2)) meets the box [q_lo, q_hi]
    (..., 2): the slab test, axis by axis."""
    d = d[None] if q_lo.ndim > 1 else d
    q_lo, q_hi = q_lo[..., None, :], q_hi[..., None, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        a, b = q_lo / d, q_hi / d
    inside = (q_lo <= 0.0) & (q_hi >= 0.0)      # d = 0 on an axis: s free iff 0 is in the slab
    s_in = np.where(d != 0.0, np.minimum(a, b), np.where(inside, -np.inf, np.inf))
    s_out = np.where(d != 0.0, np.maximum(a, b), np.where(inside, np.inf, -np.inf))
    return np.maximum(s_in.max(-1), 0.0) <= np.minimum(s_out.min(-1), 1.0)


def landings(m: CaptureModel, swing_side: float, n_x: int = 61, n_w: int = 23) -> np.ndarray:
    """(n_x * n_w, 2) grid of landing points from the stance sole point within the walk's
    reach, on the swing side (+1 left, -1 right)."""
    dx = np.linspace(-m.reach_m[0], m.reach_m[0], n_x)
    w = np.linspace(m.reach_m[1], m.reach_m[2], n_w)
    x, y = np.meshgrid(dx, swing_side * w, indexing="ij")
    return np.stack([x.ravel(), y.ravel()], -1)


def _h_box(lo, hi, u):
    """Support function max_{x in box} u.x of the box [lo, hi] (2,) on directions u (..., 2)."""
    c, r = 0.5 * (lo + hi), 0.5 * (hi - lo)
    return u @ c + np.abs(u) @ r


def _two_steps(m: CaptureModel, xi0, stance_y, swing_side, both_lo, both_hi, chunk=16):
    """(N,) bool: ξ0 (N, 2) stopped by a capture step of the foot at -stance_y, then one of
    the foot at stance_y (module docstring), on support functions."""
    e1 = np.exp((m.fire_s + m.ds_s) / m.tau_s)
    e_ss = np.exp(m.ss_s / m.tau_s)
    e_ds = np.exp((m.ds2_s + m.ds_s) / m.tau_s)
    a_lo, a_hi = _sole(m, stance_y)
    d1 = landings(m, swing_side)                                      # (L, 2): B = A + d1
    r = m.reach_m                                                     # D2: from B, the old
    d2_lo = np.array([-r[0], min(-swing_side * r[1], -swing_side * r[2])])   # stance foot
    d2_hi = np.array([r[0], max(-swing_side * r[1], -swing_side * r[2])])    # on its side
    # The separating axes of the last test: the two sets' edge normals. Every set of the
    # chain is a Minkowski sum of boxes and hull(A, B), so its normals are the axes and
    # ±d1⊥; conv({0} ∪ D2) adds ±c⊥ for D2's corners c.
    corners = np.array([[x, y] for x in (d2_lo[0], d2_hi[0]) for y in (d2_lo[1], d2_hi[1])])
    fixed = np.concatenate([np.eye(2), -np.eye(2), corners[:, ::-1] * [1, -1],
                            corners[:, ::-1] * [-1, 1]])              # (12, 2)
    perp = d1[:, ::-1] * [1.0, -1.0]
    u = np.concatenate([np.broadcast_to(fixed, (len(d1),) + fixed.shape),
                        perp[:, None], -perp[:, None]], 1)            # (L, K, 2)
    dot_d1 = np.einsum("lkd,ld->lk", u, d1)
    h_a_neg = _h_box(a_lo, a_hi, -u)                                  # (L, K)
    h_b_neg = h_a_neg - dot_d1
    h_hull_neg = np.maximum(h_a_neg, h_b_neg)                         # hull(A, B) at -u
    h_cone_neg = np.maximum(_h_box(d2_lo, d2_hi, -u), 0.0)            # conv({0} ∪ D2) at -u
    # ξ's support after each phase: ξ -> e ξ - (e - 1) P adds (e - 1) h_P(-u)
    rest = e_ss * (e_ds * (e_ss * (e1 - 1.0) * _h_box(both_lo, both_hi, -u)
                           + (e_ss - 1.0) * h_a_neg) + (e_ds - 1.0) * h_hull_neg) \
        + (e_ss - 1.0) * h_b_neg                                      # DS1, SS A, DS, SS B
    gap = rest + h_b_neg + h_cone_neg                                 # ξ - B against the cone
    scale = e1 * e_ss * e_ds * e_ss
    out = np.zeros(len(xi0), bool)
    for i in range(0, len(xi0), chunk):
        h_xi = scale * np.einsum("lkd,nd->nlk", u, xi0[i:i + chunk])
        out[i:i + chunk] = ((h_xi + gap[None]).min(-1) >= 0.0).any(-1)
    return out


THREE_STEP_GRID = (15, 7)   # the first two landings of a three-step capture: dx x width
# (tests/test_capturability.py: the region is the same on a 21 x 9 grid)


def _three_steps(m: CaptureModel, xi0, stance_y, swing_side, both_lo, both_hi,
                 grid=THREE_STEP_GRID, chunk=4):
    """(N,) bool: ξ0 (N, 2) stopped by three capture steps: the foot at -stance_y lands at
    B = A + d1, the foot at stance_y at C = B + d2, the first again at C + d3; the first two
    landings on a `grid` of the walk's reach (`landings`), the third exact (as the second of
    `_two_steps`). Between touchdowns: the capture step's DS2 and the next one's DS1 with p
    in the hull of the two soles, then SS in the landed one."""
    e1 = np.exp((m.fire_s + m.ds_s) / m.tau_s)
    e_ss = np.exp(m.ss_s / m.tau_s)
    e_ds = np.exp((m.ds2_s + m.ds_s) / m.tau_s)
    a_lo, a_hi = _sole(m, stance_y)
    d1 = landings(m, swing_side, *grid)                                # A -> B, swing side
    d2 = landings(m, -swing_side, *grid)                               # B -> C, back
    i, j = np.meshgrid(np.arange(len(d1)), np.arange(len(d2)), indexing="ij")
    d1, d2 = d1[i.ravel()], d2[j.ravel()]                              # (L, 2) each
    r = m.reach_m                                                      # D3: from C, to the
    d3_lo = np.array([-r[0], min(swing_side * r[1], swing_side * r[2])])    # swing side
    d3_hi = np.array([r[0], max(swing_side * r[1], swing_side * r[2])])
    corners = np.array([[x, y] for x in (d3_lo[0], d3_hi[0]) for y in (d3_lo[1], d3_hi[1])])
    fixed = np.concatenate([np.eye(2), -np.eye(2), corners[:, ::-1] * [1, -1],
                            corners[:, ::-1] * [-1, 1]])               # (12, 2)
    perp1, perp2 = d1[:, ::-1] * [1.0, -1.0], d2[:, ::-1] * [1.0, -1.0]
    u = np.concatenate([np.broadcast_to(fixed, (len(d1),) + fixed.shape), perp1[:, None],
                        -perp1[:, None], perp2[:, None], -perp2[:, None]], 1)   # (L, K, 2)
    h_a = _h_box(a_lo, a_hi, -u)                                       # (L, K), at -u
    h_b = h_a - np.einsum("lkd,ld->lk", u, d1)
    h_c = h_b - np.einsum("lkd,ld->lk", u, d2)
    h_cone = np.maximum(_h_box(d3_lo, d3_hi, -u), 0.0)                 # conv({0} ∪ D3)
    rest = (e1 - 1.0) * _h_box(both_lo, both_hi, -u)                   # DS1 in both soles
    for e, h in ((e_ss, h_a), (e_ds, np.maximum(h_a, h_b)), (e_ss, h_b),
                 (e_ds, np.maximum(h_b, h_c)), (e_ss, h_c)):
        rest = e * rest + (e - 1.0) * h                                # ξ -> e ξ - (e - 1) P
    gap = rest + h_c + h_cone                                          # ξ - C against the cone
    scale = e1 * e_ss ** 3 * e_ds ** 2
    out = np.zeros(len(xi0), bool)
    for k in range(0, len(xi0), chunk):
        h_xi = scale * np.einsum("lkd,nd->nlk", u, xi0[k:k + chunk])
        out[k:k + chunk] = ((h_xi + gap[None]).min(-1) >= 0.0).any(-1)
    return out


def captured(m: CaptureModel, impulse_ns, steps: int = 1) -> np.ndarray:
    """(N,) bool: whether a push of `impulse_ns` (N, 2) N·s on the standing robot can be
    stopped within `steps` (0, 1, 2 or 3) capture steps, in the LIPM."""
    if steps not in (0, 1, 2, 3):
        raise ValueError(f"steps must be 0, 1, 2 or 3, got {steps}")
    j = np.atleast_2d(np.asarray(impulse_ns, np.float64))
    z = GRAVITY * m.tau_s ** 2
    xi0 = m.com_xy_m + m.tau_s * j / m.mass_kg * (1.0 + m.shed * m.push_lever_m / z)  # (N, 2)
    both_lo, both_hi = _sole(m, 0.0)
    outer = m.foot_y_m + m.sole_outboard_m + m.sole_box_m[2]
    both_lo[1], both_hi[1] = -outer, outer
    ok = np.all((xi0 >= both_lo) & (xi0 <= both_hi), axis=-1)
    if steps == 0:
        return ok
    for stance_y, swing_side in ((m.foot_y_m, -1.0), (-m.foot_y_m, 1.0)):
        lo, hi = _run(xi0, xi0, both_lo, both_hi, m.fire_s + m.ds_s, m.tau_s)
        s_lo, s_hi = _sole(m, stance_y)
        lo, hi = _run(lo, hi, s_lo, s_hi, m.ss_s, m.tau_s)
        # Touchdown: ξ must reach the hull of the stance sole A and the landed one A + d,
        # i.e. s d must meet R - A for some s in [0, 1].
        meets = _segment_meets_box(landings(m, swing_side), lo - s_hi, hi - s_lo)
        ok = ok | meets.any(-1)
        if steps >= 2 and not ok.all():
            rest = ~ok
            ok[rest] = _two_steps(m, xi0[rest], stance_y, swing_side, both_lo, both_hi)
    if steps == 3 and not ok.all():
        for stance_y, swing_side in ((m.foot_y_m, -1.0), (-m.foot_y_m, 1.0)):
            rest = ~ok
            if rest.any():
                ok[rest] = _three_steps(m, xi0[rest], stance_y, swing_side, both_lo, both_hi)
    return ok


def region(m: CaptureModel, directions_deg, steps: int = 1, max_ns: float = 5.0,
           resolution_ns: float = 0.01, coarse: int = 10, shed=None):
    """Largest push stopped along each direction (below the first one that is not) and the
    polygon's area, as `trial.stability_region` scores a table: (radii (D,) N·s, area N²s²).
    `shed` (D,), if given, is κ direction by direction (`measure_shed`), in place of m.shed.

    Magnitudes go up in steps of `coarse` x `resolution_ns`, then in steps of `resolution_ns`
    across the first coarse step that fails (a gap narrower than a coarse step would be
    missed; tests/test_capturability.py checks the walk's model against the fine scan)."""

    if shed is not None:
        shed = np.broadcast_to(np.asarray(shed, np.float64), (len(directions_deg),))
        radii = np.array([region(m._replace(shed=float(k)), [a], steps, max_ns, resolution_ns,
                                 coarse)[0][0] for a, k in zip(directions_deg, shed)])
        return radii, float(trial.region_area(directions_deg, radii))
    d = np.radians(np.asarray(directions_deg, np.float64))
    u = np.stack([np.cos(d), np.sin(d)], -1)                           # (D, 2)

    def first_fall(mags):                                              # (D, K) -> radii (D,)
        ok = captured(m, (mags[..., None] * u[:, None, :]).reshape(-1, 2), steps)
        return trial.largest_survived(mags, ok.reshape(mags.shape))

    step = coarse * resolution_ns
    top = first_fall(np.broadcast_to(np.arange(1, int(np.ceil(max_ns / step)) + 1) * step,
                                     (len(d), int(np.ceil(max_ns / step)))))
    fine = top[:, None] + np.arange(1, coarse + 1) * resolution_ns     # (D, coarse)
    radii = np.where(top + step <= max_ns + 1e-9,
                     np.maximum(first_fall(np.minimum(fine, max_ns)), top), top)
    radii = np.round(radii / resolution_ns) * resolution_ns
    return radii, float(trial.region_area(directions_deg, radii))


def shed_fraction(t_s, l_rel, tau_s: float) -> float:
    """κ = 1 - ∫ L(t)/L0 e^{-t/τ} dt / τ from samples of L/L0 at times t (from the push,
    trapezoids); the record is taken as held at its last value after its end."""
    t, rel = np.asarray(t_s, np.float64), np.asarray(l_rel, np.float64)
    f = rel * np.exp(-t / tau_s) / tau_s
    held = np.sum(0.5 * (f[1:] + f[:-1]) * np.diff(t)) + rel[-1] * np.exp(-t[-1] / tau_s)
    return float(1.0 - held)


class ShedReading(NamedTuple):
    """`measure_shed`: per push, what the robot did with the push's angular momentum."""

    shed: np.ndarray        # (N,) κ (module docstring), over the trial after the push
    lever_m: np.ndarray     # (N,) L0 / |J|: the angular momentum about the CoM just after it
    com_xy_m: np.ndarray    # (2,) the standing CoM from the soles' midpoint, before the push
    fell: np.ndarray        # (N,) bool


def measure_shed(cfg, controller, pushes_ns, robot=None, tau_s: float | None = None) -> ShedReading:
    """Push the standing robot in MuJoCo C (`evaluate.mujoco_trials`: the walk, `controller`
    as the high level or None for the bare walk) and record, every physics step, the
    whole body's angular momentum about its CoM (`mj_subtreeVel`), taken about the axis
    across each push (z x J / |J|), from the push to the end of the trial or the fall."""


    robot = robot or robot_lib.load(cfg.robot, dt_s=cfg.sim.dt_s, leg_contacts=cfg.sim.leg_contacts)
    m, spec = robot.model, robot.spec
    tau = float(walk.walk_params(cfg.walk, spec).tau) if tau_s is None else tau_s
    root = spec.torso_body_id
    pushes = np.atleast_2d(np.asarray(pushes_ns, np.float64))
    records = [[] for _ in pushes]
    com = []

    def observe(_, b, d, pushed):
        # Positions and velocities after the step (mj_step leaves the derived ones before it).
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_comVel(m, d)
        mujoco.mj_subtreeVel(m, d)
        if pushed and b == 0:
            # the CoM of the step before the push: the push moves it by J/M dt only
            com.append(d.subtree_com[root, :2] - d.site_xpos[spec.sole_site_ids, :2].mean(0))
        records[b].append((pushed, d.time, *d.subtree_angmom[root, :2]))

    fell = evaluate.mujoco_trials(cfg, controller, pushes, robot=robot, observe=observe)[0]
    shed, lever = np.zeros(len(pushes)), np.zeros(len(pushes))
    for b, (j, rec) in enumerate(zip(pushes, records)):
        r = np.asarray(rec, np.float64)
        k = int(np.nonzero(r[:, 0])[0][0])
        axis = np.array([-j[1], j[0]]) / np.linalg.norm(j)
        ell = r[:, 2:] @ axis
        l0 = ell[k] - (ell[k - 1] if k > 0 else 0.0)
        lever[b] = l0 / np.linalg.norm(j)
        shed[b] = shed_fraction(r[k:, 1] - r[k, 1], (ell[k:] - ell[k] + l0) / l0, tau)
    return ShedReading(shed, lever, np.asarray(com[0]), np.asarray(fell))


def shed_for_area(m: CaptureModel, directions_deg, target_ns2: float, steps: int = 1,
                  tol: float = 1e-3, **kw) -> float | None:
    """The κ (every direction alike) at which the bound's area is `target_ns2`: any κ below it
    leaves the target inside the bound. None if even κ = 0 leaves it outside; 1.0 if κ = 1
    still leaves it inside."""
    area = lambda k: region(m._replace(shed=k), directions_deg, steps, **kw)[1]  # noqa: E731
    if area(0.0) < target_ns2:
        return None
    if area(1.0) >= target_ns2:
        return 1.0
    lo, hi = 0.0, 1.0
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if area(mid) >= target_ns2 else (lo, mid)
    return 0.5 * (lo + hi)
