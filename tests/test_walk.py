"""The walk controller on its own (no physics): states, footsteps, limits, recompilation."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pushrec_jax import config as config_lib
from pushrec_jax.config import ConfigError, WalkConfig
from pushrec_jax.control import walk

DT = 0.02


@pytest.fixture(scope="module")
def params(spec):
    return walk.walk_params(WalkConfig(), spec)


@pytest.fixture(scope="module")
def step_fn():
    return jax.jit(walk.walk_step, static_argnums=5)


def _run(step_fn, params, schedule, inputs=None):
    """Drive the walk through [(n_ticks, command), ...]; returns per-tick outputs and states."""
    inputs = walk.WalkInputs.zero() if inputs is None else inputs
    state = walk.initial_state(params)
    outs, states = [], []
    for n, cmd in schedule:
        for _ in range(n):
            state, out = step_fn(params, state, cmd, inputs, None, DT)
            outs.append(jax.tree.map(np.asarray, out))
            states.append(state)
    return outs, states


def test_walk_state_sequence_is_the_papers(step_fn, params):
    outs, _ = _run(step_fn, params, [(3, walk.WalkCommand.make(walk=False)),
                                     (60, walk.WalkCommand.make(0.05))])
    ws = np.array([o.ws for o in outs])
    assert np.all(ws[:3] == walk.STOP)
    # While walking: DS1 -> SS -> DS2 -> DS1 ..., the phase ordering each step.
    transitions = {(a, b) for a, b in zip(ws[3:-1], ws[4:]) if a != b}
    assert transitions <= {(walk.DS1, walk.SS), (walk.SS, walk.DS2), (walk.DS2, walk.DS1),
                           (walk.DS2, walk.SS)}  # DS1 may fall between two 20 ms ticks
    ph = np.array([o.ph for o in outs[3:]])
    np.testing.assert_array_equal(ws[3:] == walk.SS, (ph >= params.ph1) & (ph < params.ph2))
    # The support leg alternates each step.
    support = np.array([o.support for o in outs[3:]])
    changes = np.flatnonzero(np.diff(support))
    assert len(changes) >= 3 and np.all(np.diff(changes) == round(float(params.t_step) / DT))


def test_zmp_in_support_foot_during_single_support(step_fn, params):
    outs, _ = _run(step_fn, params, [(60, walk.WalkCommand.make(0.08))])
    for o in outs:
        if o.ws == walk.SS:
            foot = o.feet[o.support]
            assert np.linalg.norm(o.zmp - foot[:2]) < 0.02


def test_stop_walk_stop_returns_feet_together(step_fn, params):
    outs, _ = _run(step_fn, params, [(5, walk.WalkCommand.make(walk=False)),
                                     (40, walk.WalkCommand.make(0.08, 0.02, 0.2)),
                                     (40, walk.WalkCommand.make(walk=False))])
    last = outs[-1]
    assert last.ws == walk.STOP
    left, right = last.feet
    assert abs(left[2] - right[2]) < 1e-5                  # same heading
    rel = np.array([np.cos(left[2]), np.sin(left[2])]) @ (left[:2] - right[:2])
    assert abs(rel) < 1e-5                                 # side by side
    np.testing.assert_allclose(np.linalg.norm(left[:2] - right[:2]), 2 * params.foot_y, atol=1e-5)
    np.testing.assert_allclose(last.body[:2], (left[:2] + right[:2]) / 2, atol=1e-6)


def test_swing_foot_has_zero_speed_at_lift_off_and_touchdown(step_fn, params):
    """Finite differences of the swing foot with a fine tick around ph1 and ph2."""
    dt = 0.001
    state = walk.initial_state(params)
    cmd = walk.WalkCommand.make(0.1)
    zero = walk.WalkInputs.zero()
    fine = jax.jit(walk.walk_step, static_argnums=5)
    poses, phs = [], []
    for _ in range(int(2 * float(params.t_step) / dt)):
        state, out = fine(params, state, cmd, zero, None, dt)
        poses.append(np.asarray(out.feet[1 - int(out.support)]))
        phs.append(float(out.ph))
    poses, phs = np.array(poses), np.array(phs)
    speed = np.linalg.norm(np.diff(poses[:, :2], axis=0), axis=1) / dt
    peak = speed.max()
    assert peak > 0.2  # it does move
    for edge in (float(params.ph1), float(params.ph2)):
        near = np.abs(phs[1:] - edge) < 0.01
        assert near.any() and speed[near].max() < 0.05 * peak


def test_command_beyond_limits_is_clamped_and_flagged(step_fn, params):
    state = walk.initial_state(params)
    for v in ([1.0, 0.0, 0.0], [0.0, -5.0, 9.0], [np.inf, 0.0, 0.0], [np.nan, 0.0, 0.0]):
        cmd = walk.WalkCommand(jnp.asarray(v, jnp.float32), jnp.asarray(True))
        for _ in range(30):
            state, out = step_fn(params, state, cmd, walk.WalkInputs.zero(), None, DT)
            assert bool(out.clamped)
            assert np.all(np.isfinite(np.asarray(out.q_target)))
        assert np.all(np.asarray(state.velocity) <= np.asarray(params.v_hi) + 1e-7)
        assert np.all(np.asarray(state.velocity) >= np.asarray(params.v_lo) - 1e-7)
    _, out = step_fn(params, state, walk.WalkCommand.make(0.05), walk.WalkInputs.zero(), None, DT)
    assert not bool(out.clamped)


def test_changing_command_or_p_aux_does_not_recompile(params):
    # A wrapper of its own: jit objects of one function share their compilation cache.
    fn = jax.jit(lambda *a: walk.walk_step(*a), static_argnums=5)
    state = walk.initial_state(params)
    for k in range(6):
        cmd = walk.WalkCommand.make(0.02 * k, -0.01 * k, 0.05 * k, k % 2 == 0)
        inputs = walk.WalkInputs.zero()._replace(p_aux=jnp.asarray([0.01 * k, -0.005 * k]))
        state, _ = fn(params, state, cmd, inputs, None, DT)
    sweep = params._replace(t_step=jnp.asarray(0.3, jnp.float32))  # a traced walk number
    fn(sweep, state, cmd, inputs, None, DT)
    assert fn._cache_size() == 1


def test_p_aux_moves_the_torso_against_it(step_fn, params):
    """Eq. 2: p_aux ahead acts as an inertial force backward on the torso."""
    push = walk.WalkInputs.zero()._replace(p_aux=jnp.asarray([0.02, 0.0]))
    stand = walk.WalkCommand.make(walk=False)
    outs, _ = _run(step_fn, params, [(10, stand)], push)
    body = np.array([o.body[0] for o in outs])
    assert body[-1] < -0.002 and np.all(np.diff(body) <= 1e-7)
    zero_outs, _ = _run(step_fn, params, [(10, stand)])
    np.testing.assert_allclose(outs[-1].zmp - zero_outs[-1].zmp, [0.02, 0.0], atol=1e-6)
    assert zero_outs[-1].body[0] == 0.0  # no p_aux, no displacement: the bare walk


def test_step_override_from_stop_with_forced_leg(step_fn, params):
    target = jnp.asarray([0.05, 0.02])
    inputs = walk.WalkInputs.zero()._replace(step_override=jnp.asarray(True), step_target=target,
                                             swing_leg=jnp.asarray(walk.LEFT),
                                             swing_kp_scale=jnp.asarray(0.5))
    state = walk.initial_state(params)
    state, out = step_fn(params, state, walk.WalkCommand.make(walk=False), inputs, None, DT)
    assert bool(state.active) and int(out.support) == walk.RIGHT  # left swings, at once
    # Lands at the body point + x_capture, one stance half-width to the swing side.
    np.testing.assert_allclose(out.swing_end[:2], [0.05, params.foot_y + 0.02], atol=1e-6)
    # The swing leg's gain drops in single support of the override step only.
    zero = walk.WalkInputs.zero()
    scales = []
    for _ in range(14):
        state, out = step_fn(params, state, walk.WalkCommand.make(walk=False), zero, None, DT)
        scales.append(np.asarray(out.kp_scale)[:6].min() if out.ws == walk.SS else 1.0)
    assert min(scales) == pytest.approx(0.5)
    # Afterwards the walk closes the feet and stops.
    for _ in range(40):
        state, out = step_fn(params, state, walk.WalkCommand.make(walk=False), zero, None, DT)
    assert out.ws == walk.STOP


def test_a_landing_rule_passed_in_places_every_capture_step(step_fn, params):
    """`walk_step(..., landing)`: the rule places the capture step from STOP and the one
    retargeted in the air; the default is `plan_landing` itself."""
    ahead = 0.03
    ruled = jax.jit(walk.walk_step, static_argnums=(5, 6))

    def further(p, feet, body, support, velocity, inputs, use_override):
        swing_end, torso_end, zmp_point = walk.plan_landing(p, feet, body, support, velocity,
                                                            inputs, use_override)
        return swing_end.at[0].add(ahead), torso_end, zmp_point

    inputs = walk.WalkInputs.zero()._replace(step_override=jnp.asarray(True),
                                             step_target=jnp.asarray([0.05, 0.02]),
                                             swing_leg=jnp.asarray(walk.LEFT))
    stand = walk.WalkCommand.make(walk=False)
    state = walk.initial_state(params)
    own, _ = step_fn(params, state, stand, inputs, None, DT)
    moved, _ = ruled(params, state, stand, inputs, None, DT, further)
    np.testing.assert_allclose(moved.swing_end - own.swing_end, [ahead, 0.0, 0.0], atol=1e-6)
    same, _ = ruled(params, state, stand, inputs, None, DT, walk.plan_landing)
    for a, b in zip(jax.tree.leaves(own), jax.tree.leaves(same)):
        np.testing.assert_array_equal(a, b)
    # Walking, a capture step arriving in the air retargets the swing foot by the rule too.
    walking = walk.WalkCommand.make(0.05)
    for _ in range(8):
        state, out = step_fn(params, state, walking, walk.WalkInputs.zero(), None, DT)
    assert out.ws == walk.SS
    late = inputs._replace(swing_leg=jnp.asarray(-1, jnp.int32))
    own, _ = step_fn(params, state, walking, late, None, DT)
    moved, _ = ruled(params, state, walking, late, None, DT, further)
    assert bool(own.overridden) and bool(moved.overridden)
    np.testing.assert_allclose(moved.swing_end - own.swing_end, [ahead, 0.0, 0.0], atol=1e-6)


@pytest.mark.parametrize("field, value, words", [
    ("t_step_s", 0.0, "t_step_s must be a positive number"),
    ("t_step_s", -0.2, "t_step_s must be a positive number"),
    ("ph1", 0.9, "0 < ph1 < ph2 < 1"),
    ("ph2", 1.2, "0 < ph1 < ph2 < 1"),
    ("vx_limits", (0.1, 0.2), "lo <= 0 <= hi"),
    ("step_height_m", float("nan"), "step_height_m"),
])
def test_invalid_walk_config_fails_at_config_time(field, value, words):
    cfg = dataclasses.replace(config_lib.Config(),
                              walk=dataclasses.replace(WalkConfig(), **{field: value}))
    with pytest.raises(ConfigError) as err:
        cfg.validate()
    assert words in str(err.value) and "\n" not in str(err.value)
