"""Linear inverted pendulum maths for the periodic walk (paper §III-A, eq. 6).

The torso centre of mass at constant height z0 obeys the ZMP equation

    x(t) - tau**2 * xddot(t) = p(t),        tau = sqrt(z0 / g)  [s],

where p is the zero moment point on the ground. One walk step of duration
t_step has a piecewise-linear ZMP with endpoint constraints:

    p(t) = x0 + m1 * t              0  <= t <= t1   (DS1: ramp to the support foot)
    p(t) = xs                       t1 <= t <= t2   (SS: held on the support foot)
    p(t) = xs + m2 * (t - t2)       t2 <= t <= t_step (DS2: ramp to the end point)

    m1 = (xs - x0) / t1,   m2 = (x1 - xs) / (t_step - t2),
    t1 = ph1 * t_step,     t2 = ph2 * t_step,   precondition 0 < t1 < t2 < t_step.

Its analytic torso solution, one formula for the whole step, is

    x(t) = p(t) + aP * exp(t / tau) + aN * exp(-t / tau) + h(t),
    h(t) = -m1 * tau * sinh((t - t1) / tau)   for t < t1,
           0                                  for t1 <= t <= t2,
           -m2 * tau * sinh((t - t2) / tau)   for t > t2.

Why this works: a linear p has pddot = 0 so p is a particular solution, and
exp(±t/tau) and sinh((t - c)/tau) all solve y = tau**2 * yddot. At a kink the
ZMP slope jumps (by -m1 at t1, by +m2 at t2); h is zero there and its slope
(-m1 resp. -m2) cancels that jump, so x, xdot and xddot are all continuous.
aP, aN [m] are fixed by two endpoint constraints, x(t_start) = x_start and
x(t_step) = x1 (see `solve_torso`).

Arrays: every function is elementwise and broadcasts, so a position may be a
scalar or (..., 2) with the sagittal x and lateral y channels in the last axis;
times and tau broadcast against it by NumPy rules (a batch of (n, 2) positions
wants times of shape (n, 1) or a scalar; under vmap a scalar per step is fine).
Everything is pure jax.numpy with no Python branching on values, so it is safe
under jit, vmap and grad. Nothing is validated here (config.py does that);
divisions are guarded so that a degenerate step gives finite numbers, not NaN,
but only the documented preconditions give meaningful ones.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp

# Smallest interval treated as non-empty. Only keeps degenerate inputs finite;
# valid walk timings are orders of magnitude larger.
_TINY_S = 1e-9


class StepZmp(NamedTuple):
    """Piecewise-linear ZMP of one walk step. Positions in m, times in s.

    Attributes:
      x0: torso start point, where the ZMP starts at t = 0. Shape (...,) or (..., 2).
      xs: support-foot point, where the ZMP is held over [t1, t2].
      x1: torso end point, where the ZMP ends at t = t_step.
      t1: end of the first ramp (DS1 -> SS).
      t2: start of the last ramp (SS -> DS2).
      t_step: step duration. Precondition 0 < t1 < t2 < t_step.
    """

    x0: jnp.ndarray
    xs: jnp.ndarray
    x1: jnp.ndarray
    t1: jnp.ndarray
    t2: jnp.ndarray
    t_step: jnp.ndarray


class TorsoCoeffs(NamedTuple):
    """Coefficients of the analytic torso solution (see the module docstring).

    Attributes:
      aP: coefficient of exp(t / tau), the divergent part [m].
      aN: coefficient of exp(-t / tau), the convergent part [m].
      m1: ZMP slope over [0, t1] [m/s].
      m2: ZMP slope over [t2, t_step] [m/s].
    """

    aP: jnp.ndarray
    aN: jnp.ndarray
    m1: jnp.ndarray
    m2: jnp.ndarray


def tau_from_height(z0_m, g=9.81):
    """Pendulum time constant tau = sqrt(z0 / g) [s] for CoM height z0_m [m]."""
    return jnp.sqrt(jnp.asarray(z0_m) / g)


def step_from_phases(x0, xs, x1, t_step, ph1, ph2):
    """`StepZmp` with t1 = ph1 * t_step and t2 = ph2 * t_step.

    ph1, ph2 are the walk phases (fractions of the step, 0 < ph1 < ph2 < 1) at
    which double support ends and starts again.
    """
    t_step = jnp.asarray(t_step)
    return StepZmp(
        x0=jnp.asarray(x0),
        xs=jnp.asarray(xs),
        x1=jnp.asarray(x1),
        t1=ph1 * t_step,
        t2=ph2 * t_step,
        t_step=t_step,
    )


def _safe_div(num, den):
    """num / den, and 0 where |den| <= _TINY_S (an empty ramp has no slope)."""
    ok = jnp.abs(den) > _TINY_S
    return jnp.where(ok, num / jnp.where(ok, den, 1.0), 0.0)


def zmp_slopes(step: StepZmp):
    """Ramp slopes (m1, m2) [m/s] of the step's ZMP; 0 for an empty ramp."""
    m1 = _safe_div(step.xs - step.x0, step.t1)
    m2 = _safe_div(step.x1 - step.xs, step.t_step - step.t2)
    return m1, m2


def zmp_at(t, step: StepZmp):
    """ZMP p(t) [m] of the step, with t [s] clipped to [0, t_step].

    Same shape as the step's positions broadcast with t.
    """
    m1, m2 = zmp_slopes(step)
    t = jnp.clip(t, 0.0, step.t_step)
    ramp_in = step.x0 + m1 * t
    ramp_out = step.xs + m2 * (t - step.t2)
    return jnp.where(t < step.t1, ramp_in, jnp.where(t > step.t2, ramp_out, step.xs))


def _kink_terms(t, step: StepZmp, m1, m2, tau):
    """h(t) and its first two time derivatives (module docstring)."""
    # Evaluate both branches at every t (where() needs them) but keep each
    # sinh argument on its own piece so the unused one cannot overflow.
    s1 = jnp.minimum(t - step.t1, 0.0) / tau
    s2 = jnp.maximum(t - step.t2, 0.0) / tau
    before = t < step.t1
    after = t > step.t2
    h = jnp.where(before, -m1 * tau * jnp.sinh(s1), jnp.where(after, -m2 * tau * jnp.sinh(s2), 0.0))
    hd = jnp.where(before, -m1 * jnp.cosh(s1), jnp.where(after, -m2 * jnp.cosh(s2), 0.0))
    hdd = jnp.where(before, -m1 / tau * jnp.sinh(s1), jnp.where(after, -m2 / tau * jnp.sinh(s2), 0.0))
    return h, hd, hdd


def solve_torso(step: StepZmp, tau, t_start=0.0, x_start=None) -> TorsoCoeffs:
    """Fit aP, aN so that x(t_start) = x_start and x(t_step) = x1.

    With t_start = 0 and x_start = x0 (the default) this is the classic
    periodic-walk step: the torso starts and ends on the ZMP end points. The
    general form lets the walk re-plan mid-step from the measured or current
    torso position x_start [m] at t_start [s], e.g. after p_aux moved the ZMP;
    the torso velocity is then whatever the new solution gives (the LIPM is
    second order and both constraints are positions).

    Precondition 0 <= t_start < t_step. x_start None means step.x0.

    The 2x2 system is solved in the variables A = aP * exp(t_start / tau) and
    B = aN * exp(-t_start / tau), i.e. the two modes' values at t_start, so
    the matrix entries are 1 and exp(±d), d = (t_step - t_start) / tau:

        A + B                       = r0 = x_start - p(t_start) - h(t_start)
        A * exp(d) + B * exp(-d)    = r1 = x1 - p(t_step) - h(t_step)

    with determinant -2 sinh(d), which stays well away from 0 for a real step.
    """
    x_start = step.x0 if x_start is None else jnp.asarray(x_start)
    tau = jnp.asarray(tau)
    m1, m2 = zmp_slopes(step)
    t_start = jnp.clip(t_start, 0.0, step.t_step)
    h0, _, _ = _kink_terms(t_start, step, m1, m2, tau)
    h1, _, _ = _kink_terms(step.t_step, step, m1, m2, tau)
    r0 = x_start - zmp_at(t_start, step) - h0
    r1 = step.x1 - zmp_at(step.t_step, step) - h1
    d = (step.t_step - t_start) / tau
    # With no time left (d -> 0) the end constraint cannot be met; A falls to
    # 0 and B = r0 - A still honours the start constraint exactly.
    a_scaled = _safe_div(r1 - r0 * jnp.exp(-d), 2.0 * jnp.sinh(d))
    b_scaled = r0 - a_scaled
    return TorsoCoeffs(
        aP=a_scaled * jnp.exp(-t_start / tau),
        aN=b_scaled * jnp.exp(t_start / tau),
        m1=m1,
        m2=m2,
    )


def torso_at(t, step: StepZmp, coeffs: TorsoCoeffs, tau):
    """Torso position [m], velocity [m/s] and acceleration [m/s²] at time t [s].

    t is clipped to [0, t_step]: the solution is only defined within the step,
    the walk moves on to the next step at t_step. Returns (x, xdot, xddot),
    each of the step's position shape broadcast with t.
    """
    tau = jnp.asarray(tau)
    t = jnp.clip(t, 0.0, step.t_step)
    p = zmp_at(t, step)
    pd = jnp.where(t < step.t1, coeffs.m1, jnp.where(t > step.t2, coeffs.m2, 0.0))
    h, hd, hdd = _kink_terms(t, step, coeffs.m1, coeffs.m2, tau)
    ep = coeffs.aP * jnp.exp(t / tau)
    en = coeffs.aN * jnp.exp(-t / tau)
    x = p + ep + en + h
    xdot = pd + (ep - en) / tau + hd
    xddot = (ep + en) / tau**2 + hdd
    return x, xdot, xddot


def capture_point_offset(xdot, tau):
    """Capture point relative to the CoM, x_capture = xdot * sqrt(z0 / g) [m] (paper eq. 6).

    xdot [m/s], tau = sqrt(z0 / g) [s]. Same sign as xdot: step forward when
    moving forward.
    """
    return xdot * tau


def capture_point(x, xdot, tau):
    """Instantaneous capture point on the ground, x + xdot * tau [m].

    Holding the ZMP here zeroes the divergent mode of the LIPM, so the CoM
    comes to rest over this point (x(t) -> capture point as t -> inf).
    """
    return x + capture_point_offset(xdot, tau)
