"""Tests of pushrec_jax.control.lipm: the ZMP equation, endpoint constraints, continuity, capture point."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pushrec_jax.control import lipm

# Realistic DARwIn-HP-sized numbers: tau = sqrt(z0 / g) ~ 0.18 s.
Z0_M = 0.318
TAU = float(np.sqrt(Z0_M / 9.81))
T_STEP = 0.28
PH1, PH2 = 0.1, 0.9


def _x64():
    """Float64 scope; the context manager moved from jax.experimental to jax."""
    if hasattr(jax, "enable_x64"):
        return jax.enable_x64(True)
    from jax.experimental import enable_x64  # older JAX

    return enable_x64()


@pytest.fixture
def x64():
    with _x64():
        yield


def _step2d(x0=(0.0, 0.0), xs=(0.02, 0.025), x1=(0.04, 0.0), t_step=T_STEP):
    """A sagittal (x) / lateral (y) step: forward 4 cm, lateral shift to the support foot and back."""
    return lipm.step_from_phases(
        np.asarray(x0, np.float64), np.asarray(xs, np.float64), np.asarray(x1, np.float64), t_step, PH1, PH2
    )


def _times_in_pieces(step, n, margin):
    """n times strictly inside each of the three pieces, margin [s] away from every kink."""
    t1, t2, ts = float(step.t1), float(step.t2), float(step.t_step)
    return np.concatenate(
        [
            np.linspace(margin, t1 - margin, n),
            np.linspace(t1 + margin, t2 - margin, n),
            np.linspace(t2 + margin, ts - margin, n),
        ]
    )


def _fd(step, coeffs, t, h):
    """Central finite differences of x: (x, xdot_fd, xddot_fd), shapes (n, 2)."""
    t = t[:, None]
    xm, _, _ = lipm.torso_at(t - h, step, coeffs, TAU)
    x0, _, _ = lipm.torso_at(t, step, coeffs, TAU)
    xp, _, _ = lipm.torso_at(t + h, step, coeffs, TAU)
    xm, x0, xp = (np.asarray(a) for a in (xm, x0, xp))
    return x0, (xp - xm) / (2 * h), (xp - 2 * x0 + xm) / h**2


def test_tau_from_height():
    np.testing.assert_allclose(float(lipm.tau_from_height(Z0_M)), 0.18, atol=2e-3)
    np.testing.assert_allclose(float(lipm.tau_from_height(1.0, g=4.0)), 0.5, rtol=1e-6)


def test_zmp_is_piecewise_linear(x64):
    step = _step2d()
    t1, t2 = PH1 * T_STEP, PH2 * T_STEP
    p = lambda t: np.asarray(lipm.zmp_at(t, step))
    np.testing.assert_allclose(p(0.0), step.x0, atol=1e-15)
    np.testing.assert_allclose(p(t1), step.xs, atol=1e-15)
    np.testing.assert_allclose(p(0.5 * (t1 + t2)), step.xs, atol=1e-15)
    np.testing.assert_allclose(p(t2), step.xs, atol=1e-15)
    np.testing.assert_allclose(p(T_STEP), step.x1, atol=1e-15)
    np.testing.assert_allclose(p(0.5 * t1), 0.5 * (step.x0 + step.xs), atol=1e-15)
    np.testing.assert_allclose(p(0.5 * (t2 + T_STEP)), 0.5 * (step.xs + step.x1), atol=1e-15)
    np.testing.assert_allclose(p(-1.0), step.x0, atol=1e-15)
    np.testing.assert_allclose(p(T_STEP + 1.0), step.x1, atol=1e-15)


@pytest.mark.parametrize("t_start", [0.0, 0.015, 0.14, 0.265])
def test_zmp_equation_holds_on_every_piece(x64, t_start):
    """x - tau^2 xddot = p, with xddot from finite differences of x, for classic and re-planned solutions."""
    step = _step2d()
    x_start = None if t_start == 0.0 else np.array([0.011, 0.018])
    coeffs = lipm.solve_torso(step, TAU, t_start=t_start, x_start=x_start)
    h = 1e-4
    t = _times_in_pieces(step, 15, margin=3 * h)
    x, xd_fd, xdd_fd = _fd(step, coeffs, t, h)
    p = np.asarray(lipm.zmp_at(t[:, None], step))
    np.testing.assert_allclose(x - TAU**2 * xdd_fd, p, rtol=0, atol=1e-6)

    _, xd, xdd = lipm.torso_at(t[:, None], step, coeffs, TAU)
    np.testing.assert_allclose(np.asarray(xd), xd_fd, rtol=0, atol=1e-6)
    np.testing.assert_allclose(np.asarray(xdd), xdd_fd, rtol=0, atol=1e-4)
    np.testing.assert_allclose(x - TAU**2 * np.asarray(xdd), p, rtol=0, atol=1e-12)


def test_endpoint_constraints(x64):
    rng = np.random.default_rng(0)
    for _ in range(20):
        step = _step2d(
            x0=rng.uniform(-0.03, 0.03, 2), xs=rng.uniform(-0.04, 0.04, 2), x1=rng.uniform(-0.03, 0.03, 2),
            t_step=rng.uniform(0.2, 0.5),
        )
        coeffs = lipm.solve_torso(step, TAU)
        x_begin, _, _ = lipm.torso_at(0.0, step, coeffs, TAU)
        x_end, _, _ = lipm.torso_at(step.t_step, step, coeffs, TAU)
        np.testing.assert_allclose(np.asarray(x_begin), step.x0, rtol=0, atol=1e-9)
        np.testing.assert_allclose(np.asarray(x_end), step.x1, rtol=0, atol=1e-9)


@pytest.mark.parametrize("t_start", [0.01, 0.1, 0.27])
def test_replan_meets_the_current_state(x64, t_start):
    step = _step2d()
    x_start = np.array([0.013, 0.021])
    coeffs = lipm.solve_torso(step, TAU, t_start=t_start, x_start=x_start)
    x_here, _, _ = lipm.torso_at(t_start, step, coeffs, TAU)
    x_end, _, _ = lipm.torso_at(T_STEP, step, coeffs, TAU)
    np.testing.assert_allclose(np.asarray(x_here), x_start, rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.asarray(x_end), step.x1, rtol=0, atol=1e-9)


@pytest.mark.parametrize("t_start", [0.01, 0.1, 0.27])
def test_replan_from_own_trajectory_changes_nothing(x64, t_start):
    """Re-planning from a point on the classic trajectory gives back the same solution."""
    step = _step2d()
    classic = lipm.solve_torso(step, TAU)
    x_here, _, _ = lipm.torso_at(t_start, step, classic, TAU)
    replanned = lipm.solve_torso(step, TAU, t_start=t_start, x_start=x_here)
    np.testing.assert_allclose(np.asarray(replanned.aP), np.asarray(classic.aP), rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(replanned.aN), np.asarray(classic.aN), rtol=0, atol=1e-12)


def test_position_and_velocity_continuous_at_kinks(x64):
    step = _step2d()
    coeffs = lipm.solve_torso(step, TAU)
    eps = 1e-9
    m1, m2 = (np.asarray(m) for m in lipm.zmp_slopes(step))
    assert np.all(np.abs(m1) > 0.5) and np.all(np.abs(m2) > 0.5)  # a kink big enough to notice
    for tk in (float(step.t1), float(step.t2)):
        xa, xda, xdda = lipm.torso_at(tk - eps, step, coeffs, TAU)
        xb, xdb, xddb = lipm.torso_at(tk + eps, step, coeffs, TAU)
        # A slope jump the sinh term failed to cancel would show up as |m| ~ 0.7 m/s here.
        np.testing.assert_allclose(np.asarray(xa), np.asarray(xb), rtol=0, atol=1e-8)
        np.testing.assert_allclose(np.asarray(xda), np.asarray(xdb), rtol=0, atol=1e-6)
        np.testing.assert_allclose(np.asarray(xdda), np.asarray(xddb), rtol=0, atol=1e-5)


def test_capture_point_offset_is_eq6():
    xdot = np.array([0.3, -0.12])
    expected = xdot * np.sqrt(Z0_M / 9.81)
    got = lipm.capture_point_offset(jnp.asarray(xdot), lipm.tau_from_height(Z0_M))
    np.testing.assert_allclose(np.asarray(got), expected, rtol=1e-6)
    np.testing.assert_allclose(
        np.asarray(lipm.capture_point(jnp.asarray([0.01, 0.02]), jnp.asarray(xdot), TAU)),
        np.array([0.01, 0.02]) + xdot * TAU, rtol=1e-6,
    )


def _rk4_lipm(x, xd, p, tau, t_end, dt=1e-3):
    """Independent numeric integration of xddot = (x - p) / tau^2 with the ZMP held at p."""
    f = lambda s: np.array([s[1], (s[0] - p) / tau**2])
    s = np.array([x, xd], dtype=np.float64)
    for _ in range(int(round(t_end / dt))):
        k1 = f(s)
        k2 = f(s + 0.5 * dt * k1)
        k3 = f(s + 0.5 * dt * k2)
        k4 = f(s + dt * k3)
        s = s + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return s


def test_holding_zmp_at_capture_point_brings_the_pendulum_to_rest(x64):
    x, xd = 0.01, 0.35
    cp = float(lipm.capture_point(x, xd, TAU))
    # Analytic: a ZMP held at cp (no ramps) with the pendulum's own initial state.
    long_t = 3.0
    held = lipm.StepZmp(*(jnp.asarray(v) for v in (cp, cp, cp, 1.0, 2.0, long_t)))
    coeffs = lipm.TorsoCoeffs(
        aP=jnp.asarray(0.5 * (x - cp + TAU * xd)), aN=jnp.asarray(0.5 * (x - cp - TAU * xd)),
        m1=jnp.asarray(0.0), m2=jnp.asarray(0.0),
    )
    assert abs(float(coeffs.aP)) < 1e-15  # the divergent component vanishes exactly at the capture point
    x_end, xd_end, _ = lipm.torso_at(long_t, held, coeffs, TAU)
    assert abs(float(x_end) - cp) < 1e-7 and abs(float(xd_end)) < 1e-6
    # Numeric: the same by integration; 5 mm short of the capture point the CoM runs away.
    s = _rk4_lipm(x, xd, cp, TAU, 1.5)
    assert abs(s[0] - cp) < 1e-4 and abs(s[1]) < 1e-3
    s_short = _rk4_lipm(x, xd, cp - 0.005, TAU, 1.5)
    assert abs(s_short[0] - cp) > 0.5


def _trajectory(x0, xs, x1, t_step, tau, t):
    step = lipm.step_from_phases(x0, xs, x1, t_step, PH1, PH2)
    coeffs = lipm.solve_torso(step, tau)
    return lipm.torso_at(t, step, coeffs, tau)


def test_jit_and_vmap_over_a_batch_of_2d_steps():
    rng = np.random.default_rng(1)
    n = 16
    x0 = rng.uniform(-0.02, 0.02, (n, 2)).astype(np.float32)
    xs = rng.uniform(-0.04, 0.04, (n, 2)).astype(np.float32)
    x1 = rng.uniform(-0.02, 0.02, (n, 2)).astype(np.float32)
    t_step = rng.uniform(0.25, 0.32, n).astype(np.float32)
    tau = rng.uniform(0.17, 0.19, n).astype(np.float32)
    t = (rng.uniform(0.0, 1.0, n) * t_step).astype(np.float32)

    batched = jax.jit(jax.vmap(_trajectory))(x0, xs, x1, t_step, tau, t)
    for i in range(n):
        single = _trajectory(x0[i], xs[i], x1[i], t_step[i], tau[i], t[i])
        for b, s in zip(batched, single):
            np.testing.assert_allclose(np.asarray(b[i]), np.asarray(s), rtol=1e-5, atol=1e-6)
    # Plain broadcasting (no vmap) agrees when times carry a trailing axis of 1.
    plain = _trajectory(x0, xs, x1, t_step[:, None], tau[:, None], t[:, None])
    for b, s in zip(batched, plain):
        np.testing.assert_allclose(np.asarray(b), np.asarray(s), rtol=1e-5, atol=1e-6)
    assert all(np.all(np.isfinite(np.asarray(b))) for b in batched)


def test_gradients_are_finite_across_pieces():
    """jnp.where picks branches; the unused ones must not poison gradients with NaN or inf."""

    def x_at(xs, t):
        return _trajectory(jnp.zeros(2), xs, jnp.array([0.04, 0.0]), T_STEP, TAU, t)[0].sum()

    grad = jax.jit(jax.vmap(jax.grad(x_at), in_axes=(None, 0)))
    g = np.asarray(grad(jnp.array([0.02, 0.025]), jnp.linspace(0.0, T_STEP, 29)))
    assert np.all(np.isfinite(g)) and np.any(np.abs(g) > 0.1)
