"""capturability.py and experiments/analysis/capture_bound.py: the LIPM bound on the standing region
against closed forms and a brute-force ZMP search (NumPy only, no MJX)."""

import json
import math

import numpy as np
import pytest
from conftest import load_script

from pushrec_jax import config
from pushrec_jax.analysis import capturability as cb
from pushrec_jax.control import walk
from pushrec_jax.sim import robot as robot_lib

DIRS = [22.5 * i for i in range(16)]


@pytest.fixture(scope="module")
def model(spec):
    return cb.from_walk(walk.walk_params(config.WalkConfig(), spec), fire_s=0.05)


def _walk():
    """The walk config with its defaults set for DARwIn-HP (the scaled ones at scale 1)."""
    return config.resolved(config.Config(), config.Scale()).walk


def test_model_reads_the_walk_and_the_robot(model, spec):
    assert model.mass_kg == pytest.approx(spec.total_mass_kg)
    assert model.tau_s == pytest.approx(math.sqrt(spec.com_height_m / 9.81), rel=1e-5)
    heel, toe, half = model.sole_box_m
    assert toe - heel == pytest.approx(spec.foot_size_m[0]) and half == pytest.approx(
        spec.foot_size_m[1] / 2)
    w = _walk()
    assert model.ds_s + model.ss_s == pytest.approx((w.ph2 * w.capture_t_step_s), rel=1e-5)
    assert model.reach_m == pytest.approx([w.capture_max_step_m, w.capture_min_width_m,
                                           w.capture_max_width_m])


def test_no_step_is_the_capture_point_inside_both_soles(model):
    """J = M (edge - c0) / τ along each axis (paper eq. 6: ξ = c + τ v)."""
    heel, toe, half = model.sole_box_m
    k = model.mass_kg / model.tau_s
    r, _ = cb.region(model, DIRS, steps=0, resolution_ns=0.001)
    assert r[0] == pytest.approx(k * (toe - model.com_xy_m[0]), abs=0.002)      # from behind
    assert r[8] == pytest.approx(k * (model.com_xy_m[0] - heel), abs=0.002)      # from ahead
    assert r[4] == pytest.approx(k * (model.foot_y_m + half), abs=0.002)         # sideways
    assert r[12] == pytest.approx(r[4], abs=0.002)


def test_one_step_from_behind_matches_its_closed_form(model):
    """Straight from behind the best is the ZMP at the toe throughout and the longest step:
    ξ(T) = toe + (ξ0 - toe) e^{T/τ} must reach toe + reach, T = fire + DS1 + SS."""
    heel, toe, _ = model.sole_box_m
    t = model.fire_s + model.ds_s + model.ss_s
    j = model.mass_kg / model.tau_s * (toe + model.reach_m[0] * math.exp(-t / model.tau_s)
                                       - model.com_xy_m[0])
    r, _ = cb.region(model, [0.0, 120.0, 240.0], steps=1, resolution_ns=0.001)
    assert r[0] == pytest.approx(j, abs=0.002)
    assert cb.captured(model, [[j - 0.005, 0.0]]).all()
    assert not cb.captured(model, [[j + 0.005, 0.0]]).any()


def brute_force_one_step(m, impulse, n=7):
    """ξ through constant ZMPs on a grid of each phase's box and every landing of a grid,
    the touchdown ξ tested against the two soles' hull, edge by edge (no slab test)."""
    xi0 = m.com_xy_m + m.tau_s * np.asarray(impulse) / m.mass_kg
    heel, toe, half = m.sole_box_m
    e1, e2 = np.exp((m.fire_s + m.ds_s) / m.tau_s), np.exp(m.ss_s / m.tau_s)
    fy = m.foot_y_m
    g = np.linspace(0.0, 1.0, n)
    gx, gy = [a.ravel() for a in np.meshgrid(g, g)]
    both = np.stack([heel + gx * (toe - heel), -fy - half + gy * (2 * fy + 2 * half)], -1)
    xi1 = both + (xi0 - both) * e1                                         # (n^2, 2)
    for stance_y, side in ((fy, -1.0), (-fy, 1.0)):
        sole = np.stack([heel + gx * (toe - heel), stance_y - half + gy * 2 * half], -1)
        xi2 = (sole[None] + (xi1[:, None] - sole[None]) * e2).reshape(-1, 2)   # (n^4, 2)
        corners = np.array([[x, y] for x in (heel, toe)
                            for y in (stance_y - half, stance_y + half)])
        for d in cb.landings(m, side, 13, 5):
            if in_hull(xi2, np.concatenate([corners, corners + d])).any():
                return True
    return False


def in_hull(x, pts):
    """(N,) whether each row of x lies in the convex hull of pts (monotone chain, then the
    side of every edge)."""
    pts = sorted(map(tuple, pts))

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    def half(points):
        h = []
        for q in points:
            while len(h) >= 2 and cross(h[-2], h[-1], q) <= 0:
                h.pop()
            h.append(q)
        return h[:-1]

    hull = np.array(half(pts) + half(pts[::-1]))            # counter-clockwise
    a, b = hull, np.roll(hull, -1, axis=0)
    side = ((b[:, 0] - a[:, 0]) * (x[:, None, 1] - a[:, 1])
            - (b[:, 1] - a[:, 1]) * (x[:, None, 0] - a[:, 0]))
    return np.all(side >= -1e-12, axis=-1)


@pytest.mark.parametrize("direction", [0.0, 45.0, 157.5, 202.5])
def test_one_step_agrees_with_a_brute_force_search(model, direction):
    """Just inside the bound a coarse search finds a capture; a little outside none does."""
    r, _ = cb.region(model, [direction, direction + 120.0, direction + 240.0], steps=1,
                     resolution_ns=0.01)
    u = np.array([math.cos(math.radians(direction)), math.sin(math.radians(direction))])
    assert not brute_force_one_step(model, (r[0] + 0.05) * u)
    assert brute_force_one_step(model, (r[0] - 0.15) * u)


def test_coarse_then_fine_is_the_fine_scan(model):
    fine, a_fine = cb.region(model, DIRS, steps=1, max_ns=3.5, coarse=1)
    fast, a_fast = cb.region(model, DIRS, steps=1, max_ns=3.5)
    np.testing.assert_allclose(fast, fine, atol=1e-9)
    assert a_fast == pytest.approx(a_fine)


def test_the_bound_moves_the_right_way(model):
    r0, a0 = cb.region(model, DIRS, steps=0)
    r1, a1 = cb.region(model, DIRS, steps=1)
    assert np.all(r1 >= r0) and a1 > a0
    far = model._replace(reach_m=model.reach_m * np.array([1.5, 1.0, 1.5]))
    late = model._replace(fire_s=model.fire_s + 0.05)
    rf, af = cb.region(far, DIRS, steps=1)
    rl, al = cb.region(late, DIRS, steps=1)
    assert np.all(rf >= r1) and af > a1
    assert np.all(rl <= r1) and al < a1
    r2, a2 = cb.region(model, DIRS, steps=2)
    assert np.all(r2 >= r1) and a2 > a1
    assert np.all(cb.region(far, DIRS, steps=2)[0] >= r2)
    # (a later first step is not always worse with two: at 45° 0.05 s later gains 0.008 N·s)
    assert np.all(cb.region(late, DIRS, steps=2)[0][[0, 4, 8, 12]] <= r2[[0, 4, 8, 12]])
    with pytest.raises(ValueError, match="steps must be 0, 1, 2 or 3"):
        cb.captured(model, [[1.0, 0.0]], steps=4)


def test_two_steps_straight_match_their_closed_form(model):
    """Straight from behind (ahead) the best is the ZMP at the toe (heel) of every support and
    both steps at full reach: ξ must reach toe + 2 reach, so
    ξ0 = toe + reach (1 + e^{-T2/τ}) e^{-T1/τ}, T1 = fire + DS1 + SS, T2 = DS2 + DS1 + SS."""
    heel, toe, _ = model.sole_box_m
    r, tau = model.reach_m[0], model.tau_s
    t1 = model.fire_s + model.ds_s + model.ss_s
    t2 = model.ds2_s + model.ds_s + model.ss_s
    reach = r * (1.0 + math.exp(-t2 / tau)) * math.exp(-t1 / tau)
    k = model.mass_kg / tau
    radii, _ = cb.region(model, [0.0, 90.0, 180.0, 270.0], steps=2, resolution_ns=0.001)
    assert radii[0] == pytest.approx(k * (toe + reach - model.com_xy_m[0]), abs=0.002)
    assert radii[2] == pytest.approx(k * (model.com_xy_m[0] - heel + reach), abs=0.002)
    assert model.ds2_s == pytest.approx((1.0 - _walk().ph2) * _walk().capture_t_step_s,
                                        rel=1e-5)


def test_three_steps_straight_match_their_closed_form(model):
    """Straight from behind (ahead), as two steps with a third at full reach:
    ξ0 = toe + reach (1 + e^{-T2/τ} + e^{-2 T2/τ}) e^{-T1/τ}; a third step gains less than
    the second and never loses."""
    heel, toe, _ = model.sole_box_m
    r, tau = model.reach_m[0], model.tau_s
    t1 = model.fire_s + model.ds_s + model.ss_s
    q = math.exp(-(model.ds2_s + model.ds_s + model.ss_s) / tau)
    reach = r * (1.0 + q + q * q) * math.exp(-t1 / tau)
    k = model.mass_kg / tau
    dirs = [0.0, 90.0, 180.0, 270.0]
    r3, _ = cb.region(model, dirs, steps=3, resolution_ns=0.001)
    assert r3[0] == pytest.approx(k * (toe + reach - model.com_xy_m[0]), abs=0.002)
    assert r3[2] == pytest.approx(k * (model.com_xy_m[0] - heel + reach), abs=0.002)
    r2, a2 = cb.region(model, DIRS, steps=2)
    r1, a1 = cb.region(model, DIRS, steps=1)
    r3, a3 = cb.region(model, DIRS, steps=3)
    assert np.all(r3 >= r2) and a3 - a2 < a2 - a1


def test_three_steps_do_not_hang_on_the_landing_grid(model):
    """The first two landings are searched on `THREE_STEP_GRID`; a finer grid finds the same
    region on the walk's model."""
    dirs = [22.5, 45.0, 157.5, 292.5]
    coarse, _ = cb.region(model, dirs, steps=3)
    assert cb._three_steps.__defaults__[0] == cb.THREE_STEP_GRID
    fine = []
    for a in dirs:
        u = np.array([math.cos(math.radians(a)), math.sin(math.radians(a))])
        # the coarse grid's radius is captured on the fine grid, 0.02 N s more is not
        pushes = np.outer([coarse[dirs.index(a)], coarse[dirs.index(a)] + 0.02], u)
        xi = model.com_xy_m + model.tau_s * pushes / model.mass_kg
        both_lo, both_hi = cb._sole(model, 0.0)
        outer = model.foot_y_m + model.sole_outboard_m + model.sole_box_m[2]
        both_lo[1], both_hi[1] = -outer, outer
        got = np.zeros(2, bool)
        for stance_y, side in ((model.foot_y_m, -1.0), (-model.foot_y_m, 1.0)):
            got |= cb._three_steps(model, xi, stance_y, side, both_lo, both_hi, grid=(21, 9))
        got |= cb.captured(model, pushes, steps=2)
        fine.append(got.tolist())
    assert fine == [[True, False]] * len(dirs)


def brute_force_two_steps(m, impulse, n=3):
    """ξ through constant ZMPs on grids of each phase's set (both soles, A, points between A
    and B for their hull, B), a grid of first and of second landings, the last touchdown's ξ
    tested against the two soles' hull edge by edge."""
    xi0 = m.com_xy_m + m.tau_s * np.asarray(impulse) / m.mass_kg
    heel, toe, half = m.sole_box_m
    fy, tau = m.foot_y_m, m.tau_s
    e1, e_ss = np.exp((m.fire_s + m.ds_s) / tau), np.exp(m.ss_s / tau)
    e_ds = np.exp((m.ds2_s + m.ds_s) / tau)
    g = np.linspace(0.0, 1.0, n)
    gx, gy = [a.ravel() for a in np.meshgrid(g, g)]

    def box(y0, y1):
        return np.stack([heel + gx * (toe - heel), y0 + gy * (y1 - y0)], -1)

    def run(xi, p, e):                       # every ξ of xi (N, 2) under every p (P, 2)
        return (p[None] + (xi[:, None] - p[None]) * e).reshape(-1, 2)

    xi1 = run(xi0[None], box(-fy - half, fy + half), e1)
    for stance_y, side in ((fy, -1.0), (-fy, 1.0)):
        a = box(stance_y - half, stance_y + half)
        xi2 = run(xi1, a, e_ss)
        for d1 in cb.landings(m, side, 5, 3):
            b = a + d1
            between = np.concatenate([a, b, 0.5 * (a + b)])
            xi4 = run(run(xi2, between, e_ds), b, e_ss)
            xi4 = np.unique(np.round(xi4, 6), axis=0)
            corners = np.array([[x, y] for x in (heel, toe)
                                for y in (stance_y - half, stance_y + half)]) + d1
            for d2 in cb.landings(m, -side, 5, 3):
                if in_hull(xi4, np.concatenate([corners, corners + d2])).any():
                    return True
    return False


@pytest.mark.parametrize("direction", [45.0, 202.5])
def test_two_steps_agree_with_a_brute_force_search(model, direction):
    """A coarse search finds a capture inside the two-step bound, none a little outside, and
    one the one-step bound calls a fall."""
    dirs = [direction, direction + 120.0, direction + 240.0]
    r2, _ = cb.region(model, dirs, steps=2)
    r1, _ = cb.region(model, dirs, steps=1)
    u = np.array([math.cos(math.radians(direction)), math.sin(math.radians(direction))])
    assert r2[0] > r1[0] + 0.1
    assert not brute_force_two_steps(model, (r2[0] + 0.05) * u)
    assert brute_force_two_steps(model, (r1[0] + 0.05) * u)


def test_segment_meets_box():
    d = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0], [0.0, 0.0]])
    lo, hi = np.array([0.5, -0.1]), np.array([2.0, 0.1])   # on the +x axis, from x = 0.5
    assert cb._segment_meets_box(d, lo, hi).tolist() == [True, False, False, False]
    lo, hi = np.array([-0.1, -0.1]), np.array([0.1, 0.1])  # around the start: every segment
    assert cb._segment_meets_box(d, lo, hi).tolist() == [True] * 4
    lo, hi = np.array([[1.5, -0.1]]), np.array([[2.0, 0.1]])   # beyond the segment's end
    assert cb._segment_meets_box(d, lo, hi).tolist() == [[False] * 4]


def test_the_push_lever_and_its_shedding_scale_the_push(model):
    """ξ0 = c0 + τ J/M (1 + κ h / z): no step, each axis's radius is the LIPM's over 1 + κ h/z;
    κ = 0 or h = 0 is the LIPM."""
    heel, toe, half = model.sole_box_m
    k = model.mass_kg / model.tau_s
    z = cb.GRAVITY * model.tau_s ** 2
    for lever, shed in ((0.12, 0.0), (0.0, 0.7), (0.12, 0.6), (0.12, 1.0)):
        m = model._replace(push_lever_m=lever, shed=shed)
        r, _ = cb.region(m, DIRS, steps=0, resolution_ns=0.001)
        scale = 1.0 + shed * lever / z
        assert r[0] == pytest.approx(k * (toe - model.com_xy_m[0]) / scale, abs=0.002)
        assert r[8] == pytest.approx(k * (model.com_xy_m[0] - heel) / scale, abs=0.002)
        assert r[4] == pytest.approx(k * (model.foot_y_m + half) / scale, abs=0.002)
    one = [cb.region(model._replace(push_lever_m=0.12, shed=s), DIRS)[1] for s in (0, .5, 1)]
    assert one[0] == pytest.approx(cb.region(model, DIRS)[1]) and one[0] > one[1] > one[2]


def test_shed_fraction_closed_forms():
    """κ = 1 - ∫ L/L0 e^{-t/τ} dt/τ: L = L0 e^{-t/T} gives τ / (τ + T); held, 0; a record
    cut short is held at its last value."""
    tau, t = 0.17, np.linspace(0.0, 3.0, 30001)
    for big_t in (0.02, 0.17, 1.0):
        assert cb.shed_fraction(t, np.exp(-t / big_t), tau) == pytest.approx(
            tau / (tau + big_t), abs=1e-4)
    assert cb.shed_fraction(t, np.ones_like(t), tau) == pytest.approx(0.0, abs=1e-6)
    short = t[t <= 0.2]
    assert cb.shed_fraction(short, np.full_like(short, 0.5), tau) == pytest.approx(0.5, abs=1e-6)


def test_per_direction_shed_and_the_shed_for_a_target(model):
    m = model._replace(push_lever_m=0.12)
    r1, a1 = cb.region(m, DIRS, shed=[0.6] * 16)
    r2, a2 = cb.region(m._replace(shed=0.6), DIRS)
    assert np.allclose(r1, r2) and a1 == pytest.approx(a2)
    mixed, _ = cb.region(m, DIRS, shed=[0.0] * 8 + [1.0] * 8)
    assert np.allclose(mixed[:8], cb.region(m, DIRS)[0][:8])
    assert np.allclose(mixed[8:], cb.region(m._replace(shed=1.0), DIRS)[0][8:])
    eight = DIRS[::2]
    full, none_ = cb.region(m, eight)[1], cb.region(m._replace(shed=1.0), eight)[1]
    target = 0.5 * (full + none_)
    k = cb.shed_for_area(m, eight, target, tol=1e-3)
    assert 0.0 < k < 1.0
    assert cb.region(m._replace(shed=k), eight)[1] == pytest.approx(target, rel=5e-3)
    assert cb.shed_for_area(m, eight, full + 1.0) is None
    assert cb.shed_for_area(m, eight, none_ - 1.0) == 1.0


def test_measure_shed_in_mujoco_c(robot):
    """The bare walk pushed standing in MuJoCo C: the angular momentum about the CoM just after
    a push is close to the torso CoM's height above the body's CoM times J (less the feet's
    reaction in the same step), and the robot sheds a share of it, weighted by e^{-t/τ},
    between held (0) and at once (1); a push far past the region falls."""
    import mujoco

    cfg = config.apply_overrides(config.Config(), ["env.walk=stop", "sim.dt_s=0.001"])
    fast = robot_lib.load(dt_s=0.001)
    r = cb.measure_shed(cfg, None, [[0.8, 0.0], [0.0, -0.8], [3.0, 0.0]], fast)
    m, d = fast.model, mujoco.MjData(fast.model)
    d.qpos[:] = fast.spec.qpos_stand
    mujoco.mj_forward(m, d)
    torso = fast.spec.torso_body_id
    lever = d.xipos[torso, 2] - d.subtree_com[torso, 2]
    assert r.fell.tolist() == [False, False, True]
    assert np.all((r.lever_m > 0.85 * lever) & (r.lever_m < lever))
    assert np.all((r.shed[:2] > 0.3) & (r.shed[:2] < 0.95))
    heel, toe, _, _ = np.asarray(walk.walk_params(cfg.walk, fast.spec).foot_edges)[0]
    assert heel < r.com_xy_m[0] < toe and abs(r.com_xy_m[1]) < 1e-3


@pytest.fixture(scope="module")
def script():
    return load_script("analysis/capture_bound")


def test_script_reports_bounds_measured_and_target(script, tmp_path, capsys):
    # one stability_region.py line with --against none, one more under a name of its own
    (tmp_path / "merged.json").write_text(json.dumps(
        {"table": "x.npz", "walk": "stop", "directions_deg": DIRS,
         "max_impulse_ns": [1.25] * 16, "against": {"none": {"max_impulse_ns": [1.0] * 16}}}))
    (tmp_path / "other.json").write_text(json.dumps(
        {"table": "default", "walk": "stop", "directions_deg": DIRS,
         "max_impulse_ns": [1.5] * 8 + [1.0] * 8}))
    fig = tmp_path / "bound.png"
    assert script.main(["--json", "--fire-s", "0.05", "--measured",
                        f"merged={tmp_path / 'merged.json'}", "--measured",
                        str(tmp_path / "other.json"), "--figure", str(fig)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert list(out["measured"]) == ["merged", "none", "default"]
    area = 8 * math.sin(math.radians(22.5))          # 16 triangles of 1/2 sin(22.5) r^2
    assert out["measured"]["none"]["area_ns2"] == pytest.approx(area, abs=1e-3)
    assert out["target_ns2"] == pytest.approx(2 * area, abs=2e-3)
    one = out["bound"]["one step"]["area_ns2"]
    assert out["measured"]["merged"]["share_of_bound"]["one step"] == pytest.approx(
        1.5625 * area / one, abs=1e-3)
    assert out["bound"]["one step"]["area_ns2"] > out["bound"]["no step"]["area_ns2"]
    assert fig.stat().st_size > 10_000
    assert "shed" not in out and "shed_for_target" not in out


@pytest.mark.slow
def test_script_adds_the_bounds_with_the_push_shed(script, tmp_path, capsys):
    dirs = [0.0, 90.0, 180.0, 270.0]
    (tmp_path / "none.json").write_text(json.dumps(
        {"table": "none", "walk": "stop", "directions_deg": dirs,
         "max_impulse_ns": [0.4, 0.6, 0.6, 0.6]}))
    fig = tmp_path / "bound.png"
    assert script.main(["--json", "--directions", "4", "--shed-from", "none", "--shed-ns",
                        "0.6,0.9", "--shed-dt", "0.001", "--measured",
                        str(tmp_path / "none.json"), "--figure", str(fig)]) == 0
    out = json.loads(capsys.readouterr().out)
    b, shed = out["bound"], out["shed"]
    assert list(b) == ["no step", "one step", "two steps", "three steps", "no step, shed",
                       "one step, shed", "two steps, shed", "three steps, shed"]
    for steps in ("no step", "one step", "two steps", "three steps"):
        assert b[steps + ", shed"]["area_ns2"] < b[steps]["area_ns2"]
    assert b["three steps, shed"]["area_ns2"] >= b["two steps, shed"]["area_ns2"]
    assert len(shed["kappa"]) == 4 and all(0.0 < k < 1.0 for k in shed["kappa"])
    assert np.array(shed["fell"]).shape == (4, 2) and shed["kappa_at_ns"][1] in (0.6, 0.9)
    assert 0.1 < shed["lever_m"] < 0.13
    assert list(out["shed_for_target"]) == ["one step", "two steps", "three steps"]
    one, two, three = out["shed_for_target"].values()
    assert one is None or two is None or 0.0 <= one <= two <= 1.0
    assert two is None or three is None or two <= three <= 1.0
    assert set(out["measured"]["none"]["share_of_bound"]) == set(b)
    assert fig.stat().st_size > 10_000


@pytest.mark.parametrize("argv, message", [
    (["--fire-s", "-0.1"], "--fire-s must be >= 0"),
    (["--directions", "2"], "--directions must be at least 3"),
    (["--resolution", "0"], "need 0 < --resolution"),
    (["--measured", "none="], "--measured takes [NAME=]PATH.json"),
    (["--measured", "none=/no/such.json"], "no such file /no/such.json"),
    (["--set", "walk.no_such=1"], "no_such"),
    (["--params", "/no/such.npz"], "/no/such.npz: no such file"),
    (["--figure", "/no/such/dir/f.png"], "no such folder"),
    (["--shed-from", "none", "--shed-ns", "1.2,1.0"], "--shed-ns must rise from above 0"),
    (["--shed-from", "none", "--shed-ns", "0,1"], "--shed-ns must rise from above 0"),
    (["--shed-from", "none", "--shed-ns", "big"], "--shed-ns takes numbers"),
    (["--shed-from", "none", "--shed-dt", "0"], "--shed-dt must be > 0"),
    (["--shed-from", "none", "--shed-dt", "0.003"], "sim"),
    (["--shed-from", "/no/such.npz"], "/no/such.npz: no such file"),
])
def test_script_bad_input_one_line_exit_2(script, argv, message, capsys):
    with pytest.raises(SystemExit) as e:
        script.main(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1


def test_script_refuses_a_measured_region_it_cannot_compare(script, tmp_path, capsys):
    line = {"table": "none", "walk": "stop", "directions_deg": DIRS,
            "max_impulse_ns": [1.0] * 16}
    bad = {"other.json": dict(line, directions_deg=[0.0, 120.0, 240.0]),
           "walking.json": dict(line, walk="forward"),
           "junk.json": {"area_ns2": 3.0},
           "short.json": dict(line, against={"default": {"max_impulse_ns": [1.0] * 3}})}
    for name, body in bad.items():
        (tmp_path / name).write_text(json.dumps(body))
    (tmp_path / "none.json").write_text(json.dumps(line))
    for argv, message in (
            ([str(tmp_path / "other.json")], "are not the 16 of --directions"),
            ([str(tmp_path / "walking.json")], "for a standing robot"),
            ([str(tmp_path / "junk.json")], "is not a stability_region.py --json line"),
            ([str(tmp_path / "short.json")], "radii for other directions"),
            ([str(tmp_path / "none.json")] * 2, "'none' given twice")):
        with pytest.raises(SystemExit) as e:
            script.main([a for p in argv for a in ("--measured", p)])
        assert e.value.code == 2 and message in capsys.readouterr().err
