"""The state step mode (`recovery.step_mode = "state"`): where the capture step lands from the
estimate, how long it lasts, when another step follows; the walk's sole-relative landing;
the NumPy runtime's twin, tick for tick; the export's step geometry."""

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pushrec_jax import config as config_lib
from pushrec_jax.config import ConfigError, RecoveryConfig
from pushrec_jax.control import estimate, policy, recovery, walk
from pushrec_jax.control.policy import Action
from pushrec_jax.deploy import export, runtime

CFG = dataclasses.replace(
    config_lib.resolved_section(RecoveryConfig(), "recovery", config_lib.Scale()),
    step_mode="state", xi_reference="sole")
DT = 0.02


def _action(capture=(0.0, 0.0)):
    z = jnp.zeros(2)
    return Action(z, z, jnp.asarray(capture, jnp.float32))


def _sensed(c_feet, c_dot=(0.0, 0.0)):
    return estimate.EstimateState(jnp.asarray(c_feet, jnp.float32),
                                  jnp.asarray(c_dot, jnp.float32), jnp.asarray(True))


@pytest.fixture(scope="module")
def geo(walk_params):
    return recovery.step_geometry(walk_params)


def test_support_polygon_is_the_hull_of_both_soles(geo):
    e = np.asarray(geo.foot_edges)
    other = jnp.array([0.0, 0.08])               # the other sole 8 cm to the pivot's left
    inside = lambda xi: bool(recovery.in_support(jnp.asarray(xi), other, e[0], e[1]))  # noqa
    assert inside([0.0, 0.0]) and inside([0.0, 0.08]) and inside([0.0, 0.04])
    assert not inside([e[0, 1] + 0.01, 0.04])     # ahead of both toes
    assert not inside([0.0, e[0, 2] - 0.01])      # outside the pivot's outer edge
    # The other foot a sole length ahead and 8 cm to the left (a crossover): the hull holds
    # the diagonal between them, not the corners beside it.
    ahead = jnp.array([e[0, 1] - e[0, 0] + 0.01, 0.08])
    hull = lambda xi: bool(recovery.in_support(jnp.asarray(xi), ahead, e[0], e[1]))  # noqa
    assert hull([e[0, 1] + 0.005, 0.04])          # between the toe and the other's heel
    assert not hull([e[0, 1] + 0.005, e[0, 2] - 0.002])       # beside the pivot's corner
    assert not hull([e[0, 0], e[0, 3] + 0.02])   # behind-left: outside the diagonal
    assert hull([float(ahead[0]), 0.08]) and not hull([float(ahead[0]) + e[1, 1] + 0.01, 0.08])


def test_the_runtime_hull_is_the_jax_one(robot, tmp_path, geo):
    _, ctl = _state_controller(robot, tmp_path)
    e = np.asarray(geo.foot_edges)
    rng = np.random.default_rng(0)
    for _ in range(300):
        xi, other = rng.uniform(-0.2, 0.2, 2), rng.uniform(-0.2, 0.2, 2)
        pivot = int(rng.integers(2))
        want = bool(recovery.in_support(jnp.asarray(xi, jnp.float32), jnp.asarray(
            other, jnp.float32), e[pivot], e[1 - pivot]))
        assert ctl.in_support(xi, other, pivot) == want, (xi, other, pivot)


def test_capture_step_shortens_as_xi_runs_away(geo):
    t_cap, tau = float(geo.capture_t_step), float(geo.tau)
    reach = np.asarray(geo.capture_reach)
    dur = lambda xi: float(recovery.capture_duration(jnp.asarray(xi), geo, 0.6))  # noqa: E731
    assert dur([0.0, 0.0]) == pytest.approx(t_cap)
    d = 0.5 * np.exp(-0.0)                     # half the reach covered: τ ln 2, if in range
    want = np.clip(tau * np.log(1 / d), 0.6 * t_cap, t_cap)
    assert dur([d * reach[0], 0.0]) == pytest.approx(want, rel=1e-5)
    assert dur([reach[0], 0.0]) == pytest.approx(0.6 * t_cap)      # at the reach: shortest
    assert dur([0.0, 0.2 * reach[2]]) <= t_cap


def test_landing_follows_xi_from_the_pivot_sole(walk_params, geo):
    wstate = walk.initial_state(walk_params)
    c_feet = [[0.03, 0.01], [0.03, 0.09]]             # CoM ahead of both soles, left of both
    sensed = _sensed(c_feet, c_dot=(0.3, 0.0))
    state, inputs = recovery.step(CFG, recovery.initial_state(), _action((0.01, -0.005)),
                                  jnp.zeros(2), wstate, walk.STOP, DT, 0.0, sensed, geo)
    assert bool(inputs.step_override) and bool(inputs.step_from_sole)
    leg = int(inputs.swing_leg)
    pivot = 1 - leg
    xi = np.asarray(c_feet)[pivot] + float(geo.tau) * np.array([0.3, 0.0])
    np.testing.assert_allclose(inputs.step_target, CFG.xi_gain * xi + [0.01, -0.005],
                               atol=1e-6)
    assert 0.0 < float(inputs.step_t) <= float(geo.capture_t_step)
    assert int(state.capture_steps) == 1
    # The walk lands the foot at step_target from the pivot sole (within reach).
    wnext, _ = walk.walk_step(walk_params, wstate, walk.WalkCommand.make(walk=False), inputs,
                              None, DT)
    sole = np.asarray(wnext.feet[pivot])
    np.testing.assert_allclose(np.asarray(wnext.swing_end[:2]) - sole[:2],
                               np.asarray(inputs.step_target), atol=1e-6)
    assert float(wnext.t_step) == pytest.approx(float(inputs.step_t))
    # Re-aimed every tick while the step is under way: the landing follows ξ.
    state, inputs = recovery.step(CFG, state, _action(), jnp.zeros(2), wnext, walk.SS, DT,
                                  0.0, _sensed(c_feet, c_dot=(0.5, 0.0)), geo)
    assert bool(inputs.step_update) and not bool(inputs.step_override)
    assert bool(inputs.step_keep_body)
    xi2 = np.asarray(c_feet)[pivot] + float(geo.tau) * np.array([0.5, 0.0])
    np.testing.assert_allclose(inputs.step_target, xi2 + [0.01, -0.005], atol=1e-6)
    # The walk moves the swing foot to the new landing and leaves the body's plan.
    wlater, _ = walk.walk_step(walk_params, wnext, walk.WalkCommand.make(walk=False), inputs,
                               None, DT)
    np.testing.assert_allclose(np.asarray(wlater.swing_end[:2]) - sole[:2],
                               np.asarray(inputs.step_target), atol=1e-6)
    np.testing.assert_array_equal(wlater.torso_end, wnext.torso_end)
    for a, b in zip(wlater.coeffs, wnext.coeffs):
        np.testing.assert_array_equal(a, b)
    # Latched (xi_reaim false): the landing stays where the step fired.
    latched = dataclasses.replace(CFG, xi_reaim=False)
    st, first = recovery.step(latched, recovery.initial_state(), _action((0.01, -0.005)),
                              jnp.zeros(2), wstate, walk.STOP, DT, 0.0, sensed, geo)
    st, later = recovery.step(latched, st, _action(), jnp.zeros(2), wnext, walk.SS, DT, 0.0,
                              _sensed(c_feet, c_dot=(0.5, 0.0)), geo)
    assert not bool(later.step_update)
    np.testing.assert_array_equal(later.step_target, first.step_target)


def test_a_late_re_aim_is_not_taken(walk_params, geo):
    wstate = walk.initial_state(walk_params)
    sensed = _sensed([[0.03, 0.01], [0.03, 0.09]], c_dot=(0.3, 0.0))
    state, inputs = recovery.step(CFG, recovery.initial_state(), _action((0.01, 0.0)),
                                  jnp.zeros(2), wstate, walk.STOP, DT, 0.0, sensed, geo)
    cmd = walk.WalkCommand.make(walk=False)
    w, _ = walk.walk_step(walk_params, wstate, cmd, inputs, None, DT)
    late = float(walk_params.ph1 + 0.5 * (walk_params.ph2 - walk_params.ph1)) * float(w.t_step)
    w = w._replace(t=jnp.float32(late))            # half-way through the swing
    state, inputs = recovery.step(CFG, state, _action(), jnp.zeros(2), w, walk.SS, DT, 0.0,
                                  _sensed([[0.03, 0.01], [0.03, 0.09]], (0.6, 0.0)), geo)
    assert bool(inputs.step_update) and float(inputs.reaim_until) == pytest.approx(0.3)
    after, _ = walk.walk_step(walk_params, w, cmd, inputs, None, DT)
    np.testing.assert_array_equal(after.swing_end, w.swing_end)      # past 0.3: kept
    early = inputs._replace(reaim_until=jnp.float32(1.0))
    after, _ = walk.walk_step(walk_params, w, cmd, early, None, DT)
    assert not np.allclose(after.swing_end, w.swing_end)


def test_the_plan_reference_lands_at_the_walks_own_step_plus_the_error(walk_params, geo):
    wstate = walk.initial_state(walk_params)
    xi_plan, own = walk.plan_reference(walk_params, wstate)
    # Standing: the planned CoM over the middle of the feet, no velocity; the other foot's
    # own landing is where it stands, beside.
    foot_y = float(walk_params.foot_y)
    np.testing.assert_allclose(np.asarray(xi_plan)[:, 1], [-foot_y, foot_y], atol=1e-5)
    np.testing.assert_allclose(own, [[0.0, -2 * foot_y], [0.0, 2 * foot_y]], atol=1e-6)
    cfg = dataclasses.replace(CFG, xi_reference="plan")
    c_feet = np.asarray(xi_plan) + [0.02, 0.0]            # the CoM 2 cm ahead of the plan
    _, inputs = recovery.step(cfg, recovery.initial_state(), _action((0.01, 0.0)),
                              jnp.zeros(2), wstate, walk.STOP, DT, 0.0,
                              _sensed(c_feet, (0.1, 0.0)), geo, (xi_plan, own))
    pivot = 1 - int(inputs.swing_leg)
    err = np.array([0.02 + float(geo.tau) * 0.1, 0.0])
    np.testing.assert_allclose(inputs.step_target, np.asarray(own)[pivot] + err + [0.01, 0.0],
                               atol=1e-5)
    with pytest.raises(ValueError, match="needs the walk's plan_reference"):
        recovery.step(cfg, recovery.initial_state(), _action((0.01, 0.0)), jnp.zeros(2),
                      wstate, walk.STOP, DT, 0.0, _sensed(c_feet), geo)
    # Walking: ξ_plan leads the support sole by the body's motion, the stride by v t_step.
    walking = wstate._replace(active=jnp.asarray(True), velocity=jnp.array([0.1, 0.0, 0.0]))
    _, own = walk.plan_reference(walk_params, walking)
    np.testing.assert_allclose(np.asarray(own)[:, 0], 0.1 * float(walk_params.t_step),
                               rtol=1e-5)


def _landed(walk_params, geo, xi_landed):
    """A capture step by the right foot that has just ended, ξ at `xi_landed` from it."""
    wstate = walk.initial_state(walk_params)
    state = recovery.initial_state()._replace(
        ps_step=jnp.asarray(True), step_started=jnp.asarray(True),
        swing_leg=jnp.asarray(walk.RIGHT, jnp.int32), step_target=jnp.array([0.01, -0.02]),
        capture_steps=jnp.asarray(1, jnp.int32))
    # The right foot (landed) 8 cm to the right of the left one, the CoM still moving.
    c_right = np.asarray(xi_landed)
    sensed = _sensed([c_right + [0.0, -0.08], c_right])
    return state, wstate._replace(overridden=jnp.asarray(False)), sensed


def test_another_step_follows_while_xi_is_outside(walk_params, geo):
    e = np.asarray(geo.foot_edges)
    state, wstate, sensed = _landed(walk_params, geo, [e[1, 1] + 0.03, 0.0])
    state, inputs = recovery.step(CFG, state, _action(), jnp.zeros(2), wstate, walk.DS1, DT,
                                  0.0, sensed, geo)
    assert bool(state.ps_step) and bool(inputs.step_override)
    assert int(inputs.swing_leg) == walk.LEFT and int(state.capture_steps) == 2
    np.testing.assert_allclose(state.step_target, [0.01, 0.02])   # the lateral offset mirrored
    # Inside: the recovery ends.
    state, wstate, sensed = _landed(walk_params, geo, [0.0, 0.0])
    state, inputs = recovery.step(CFG, state, _action(), jnp.zeros(2), wstate, walk.DS1, DT,
                                  0.0, sensed, geo)
    assert not bool(state.ps_step) and not bool(inputs.step_override)
    # At capture_steps_max no more steps.
    state, wstate, sensed = _landed(walk_params, geo, [e[1, 1] + 0.03, 0.0])
    state = state._replace(capture_steps=jnp.asarray(CFG.capture_steps_max, jnp.int32))
    state, _ = recovery.step(CFG, state, _action(), jnp.zeros(2), wstate, walk.DS1, DT, 0.0,
                             sensed, geo)
    assert not bool(state.ps_step)


def test_table_mode_is_unchanged_by_the_estimate(walk_params, geo):
    table = dataclasses.replace(CFG, step_mode="table")
    wstate = walk.initial_state(walk_params)
    a = _action((0.05, 0.02))
    plain = recovery.step(table, recovery.initial_state(), a, jnp.zeros(2), wstate, walk.STOP,
                          DT)
    given = recovery.step(table, recovery.initial_state(), a, jnp.zeros(2), wstate, walk.STOP,
                          DT, 0.0, _sensed([[0.1, 0.0], [0.1, 0.0]], (1.0, 0.0)), geo)
    for x, y in zip(jax.tree.leaves(plain), jax.tree.leaves(given)):
        np.testing.assert_array_equal(x, y)
    assert not bool(plain[1].step_from_sole) and float(plain[1].step_t) == 0.0
    with pytest.raises(ValueError, match="needs the estimate"):
        recovery.step(CFG, recovery.initial_state(), a, jnp.zeros(2), wstate, walk.STOP, DT)


@pytest.mark.parametrize("key, value, msg", [
    ("step_mode", "capture", "recovery.step_mode must be table or state"),
    ("xi_gain", -0.5, "recovery.xi_gain must be in"),
    ("capture_steps_max", 0, "recovery.capture_steps_max must be an integer"),
    ("xi_reaim", 1, "recovery.xi_reaim must be true or false"),
    ("capture_t_min_share", 0.05, "recovery.capture_t_min_share must be in")])
def test_bad_state_mode_settings_are_one_line(key, value, msg):
    with pytest.raises(ConfigError, match=msg):
        dataclasses.replace(RecoveryConfig(), **{key: value}).validate()


def _state_controller(robot, tmp_path, sets=()):
    cfg = config_lib.apply_overrides(config_lib.Config(), ["recovery.step_mode=state", *sets])
    path = export.save(tmp_path / "state.npz", cfg, robot, policy.default_table(cfg.table))
    return cfg, runtime.Controller.load(path, robot)


class _Walk(NamedTuple):      # the three fields of the walk state recovery.step reads
    support: jnp.ndarray
    overridden: jnp.ndarray
    active: jnp.ndarray


@pytest.mark.parametrize("reaim, reference", [(True, "sole"), (False, "sole"),
                                               (True, "plan")])
def test_runtime_steps_from_the_state_as_jax_does(robot, tmp_path, walk_params, reaim,
                                                  reference):
    cfg, ctl = _state_controller(robot, tmp_path, [f"recovery.xi_reaim={str(reaim).lower()}",
                                                   f"recovery.xi_reference={reference}"])
    assert ctl.step_mode == "state" and ctl.estimates
    rec = config_lib.resolved(cfg, robot.spec.scale).recovery
    geo = recovery.step_geometry(walk_params)
    np.testing.assert_allclose(ctl.step_geo["foot_edges_m"], geo.foot_edges, atol=1e-7)
    step = jax.jit(lambda s, a, q, w, ws, fy, sn, pl: recovery.step(rec, s, a, q, w, ws, DT,
                                                                    fy, sn, geo, pl))
    state = recovery.initial_state()
    rng = np.random.default_rng(3)
    fired = refired = 0
    for _ in range(400):
        cap = rng.normal(0, 0.03, 2) * (rng.random() < 0.1)
        a = Action(jnp.zeros(2), jnp.zeros(2), jnp.asarray(cap, jnp.float32))
        plan = tuple(rng.normal(0, 0.05, (2, 2, 2)).astype(np.float32))
        phase = runtime.WalkPhase(int(rng.integers(4)), int(rng.integers(2)),
                                  bool(rng.random() < 0.5), *(np.asarray(x, np.float64)
                                                              for x in plan))
        c_feet = (rng.normal(0, 0.04, (2, 2)) + [[0.0, 0.04], [0.0, -0.04]]).astype(np.float32)
        c_dot = rng.normal(0, 0.3, 2).astype(np.float32)
        ctl.com_feet, ctl.com_dot = c_feet.astype(np.float64), c_dot.astype(np.float64)
        fall_y = np.float32(rng.normal())
        before = int(state.capture_steps)
        w = _Walk(jnp.asarray(phase.support), jnp.asarray(phase.on_capture_step),
                  jnp.asarray(True))
        state, inputs = step(state, a, jnp.zeros(2), w, phase.ws, fall_y, _sensed(c_feet, c_dot),
                             tuple(jnp.asarray(x) for x in plan))
        st = ctl.strategies(np.zeros(2), cap.astype(np.float32), np.zeros(2), phase, DT, fall_y)
        fired += int(state.capture_steps) == 1 and before != 1
        refired += int(state.capture_steps) > before > 0
        assert st.pending == bool(inputs.step_override) and st.update == bool(inputs.step_update)
        assert ctl.ps_step == bool(state.ps_step) and ctl.swing_leg == int(state.swing_leg)
        assert ctl.capture_steps == int(state.capture_steps)
        np.testing.assert_allclose(st.step_target, inputs.step_target, atol=1e-5)
        assert st.step_t == pytest.approx(float(inputs.step_t), abs=1e-5)
        assert ctl.xi_reaim_until == pytest.approx(float(inputs.reaim_until))
    assert fired >= 3 and refired >= 1     # the sequence fired steps and followed one up


def test_the_plan_reference_is_asked_of_the_robots_walk(robot, tmp_path):
    _, ctl = _state_controller(robot, tmp_path, ["recovery.xi_reference=plan"])
    assert ctl.needs_plan
    args = (np.zeros(3), np.array([0.0, 0.0, 9.81]), np.zeros(20))
    with pytest.raises(ValueError, match=r"walk_phase.xi_plan is needed"):
        ctl.step(*args, runtime.WalkPhase(0, 0, False))
    with pytest.raises(ValueError, match=r"walk_phase.landing_plan must be \(2, 2\)"):
        ctl.step(*args, runtime.WalkPhase(0, 0, False, np.zeros((2, 2)), np.zeros(3)))
    out = ctl.step(*args, runtime.WalkPhase(0, 0, False, np.zeros((2, 2)), np.zeros((2, 2))))
    assert out.readings_ok


def test_an_export_in_the_state_mode_needs_its_geometry(robot, tmp_path):
    _, ctl = _state_controller(robot, tmp_path)
    raw = dict(np.load(tmp_path / "state.npz"))
    assert int(raw["schema_version"]) == 9
    del raw["step_foot_edges_m"]
    np.savez(tmp_path / "broken.npz", **raw)
    with pytest.raises(export.ExportError, match="missing field 'step_foot_edges_m'"):
        export.load(tmp_path / "broken.npz")
    # A version-8 file has no geometry and steps in the table mode.
    raw = dict(np.load(tmp_path / "state.npz"))
    for k in export.STEP:
        del raw[k]
    raw["schema_version"] = np.asarray(8, np.int32)
    np.savez(tmp_path / "v8.npz", **raw)
    with pytest.raises(export.ExportError, match="step_mode 'state' needs"):
        export.load(tmp_path / "v8.npz")
