"""experiments/analysis/step_reach.py: its crossover landing rule, the rules it hands the env
and its forced first step (no physics), and its bad input."""

import jax.numpy as jnp
import numpy as np
import pytest
from conftest import load_script

from pushrec_jax.config import WalkConfig
from pushrec_jax.control import policy, rollout, walk


@pytest.fixture(scope="module")
def probe():
    return load_script("analysis/step_reach")


def _land(rule, p, target_y, support=walk.LEFT):
    feet = jnp.array([[0.0, 1.0, 0.0], [0.0, -1.0, 0.0]]) * jnp.array([1.0, p.foot_y, 1.0])
    inputs = walk.WalkInputs.zero()._replace(step_target=jnp.array([0.0, target_y]))
    return rule(p, feet, jnp.zeros(3), jnp.asarray(support, jnp.int32), jnp.zeros(3), inputs,
                jnp.asarray(True))


def test_crossover_lands_the_free_foot_across_the_loaded_one(probe, spec):
    p = walk.walk_params(WalkConfig(), spec)
    cross = probe.crossover_landing(clear_m=0.09, max_width_m=0.18, trigger_m=0.03)
    # Left foot loaded, the capture point 10 cm toward +y (5.4 cm beyond the left foot): the
    # right foot lands beyond the capture point by the stance half-width, at least `clear`
    # from the left foot, and the body point's end is the new midpoint.
    swing, torso_end, _ = _land(cross, p, 0.10)
    left_y = float(p.foot_y)
    assert float(swing[1]) == pytest.approx(0.10 + float(p.foot_y), abs=1e-6)
    assert float(swing[1]) - left_y >= 0.09 - 1e-6
    assert float(torso_end[1]) == pytest.approx(0.5 * (left_y + float(swing[1])), abs=1e-6)
    # The walk's own rule keeps the right foot on its side (min width from the left foot).
    own, _, _ = _land(walk.plan_landing, p, 0.10)
    assert float(own[1]) <= left_y - 0.07 + 1e-6
    # Far across, the width is capped; a capture point short of the trigger, or a step
    # toward the free foot's own side, lands as the walk's rule has it.
    far, _, _ = _land(cross, p, 0.5)
    assert float(far[1]) - left_y == pytest.approx(0.18, abs=1e-6)
    for y in (0.06, -0.05):
        np.testing.assert_allclose(_land(cross, p, y)[0], _land(walk.plan_landing, p, y)[0])


def test_each_variant_is_handed_to_the_env_as_rules(probe):
    import types

    own = walk.plan_landing, walk.walk_step, policy.act
    args = types.SimpleNamespace(clear=0.09, max_width=0.18, trigger=0.03, hold=False)
    assert probe.rules_for("capture", args) == rollout.Rules()
    cross = probe.rules_for("crossover", args)
    assert cross.landing is not walk.plan_landing and cross.walk_step is walk.walk_step
    held = probe.rules_for("crossover", types.SimpleNamespace(**{**vars(args), "hold": True}))
    assert held.walk_step is probe.holding_walk_step and held.act is policy.act
    hash(held)      # static: a jit over an env holding it can key on it
    # Nothing in the package was touched.
    assert (walk.plan_landing, walk.walk_step, policy.act) == own


def test_holding_walk_step_stops_in_the_crossed_stance(probe, spec):
    """A capture step across the loaded foot ends in STOP (closing set); the walk's own step,
    or a capture step on the free foot's own side, closes as the walk does."""
    p = walk.walk_params(WalkConfig(), spec)
    cross = probe.crossover_landing(clear_m=0.09, max_width_m=0.18, trigger_m=0.03)
    stand = walk.WalkCommand.make(walk=False)

    def first_tick(step, landing, target_y):
        # The right foot swings (forced), the left one loaded: +y is across it.
        inputs = walk.WalkInputs.zero()._replace(
            step_override=jnp.asarray(True), step_target=jnp.array([0.0, target_y]),
            swing_leg=jnp.asarray(walk.RIGHT, jnp.int32))
        return step(p, walk.initial_state(p), stand, inputs, None, 0.02, landing)[0]

    crossed = first_tick(probe.holding_walk_step, cross, 0.10)
    assert bool(crossed.overridden) and bool(crossed.closing)
    assert float(crossed.swing_end[1]) > float(p.foot_y)            # across the left foot
    plain = first_tick(walk.walk_step, cross, 0.10)
    assert not bool(plain.closing)
    np.testing.assert_array_equal(plain.swing_end, crossed.swing_end)
    own_side = first_tick(probe.holding_walk_step, cross, -0.05)
    assert not bool(own_side.closing)


def _action(x_capture):
    from pushrec_jax.control.policy import Action

    return Action(jnp.array([0.01, 0.0]), jnp.zeros(2), jnp.asarray(x_capture, jnp.float32))


def test_first_step_replaces_only_the_step_fired_from_stop(probe):
    own = lambda *a: _action(a[-1])   # noqa: E731  (the "table" asks for its last argument)
    act = probe.first_step_act(own, 0.15)
    fired = act(None, None, None, None, walk.STOP, None, [0.04, 0.02])
    np.testing.assert_allclose(fired.x_capture, [0.15, 0.02])      # lateral part kept
    np.testing.assert_allclose(fired.p_aux, [0.01, 0.0])
    back = probe.first_step_act(own, -0.12)(None, None, None, None, walk.STOP, None,
                                            [-0.03, 0.0])
    np.testing.assert_allclose(back.x_capture, [-0.12, 0.0])
    # No step asked for, a later step (walking), or 0 (the table's own): untouched.
    for ws, x, c in ((walk.STOP, [0.0, 0.0], 0.15), (walk.SS, [0.04, 0.0], 0.15),
                     (walk.DS1, [0.04, 0.0], 0.15), (walk.STOP, [0.04, 0.0], 0.0)):
        out = probe.first_step_act(own, c)(None, None, None, None, ws, None, x)
        np.testing.assert_allclose(out.x_capture, x)


def test_no_script_assigns_to_the_package():
    """Probes pass their variants in: no script of experiments/ rebinds a package name."""
    import re
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent / "experiments"
    pattern = re.compile(r"^\s*(walk|policy|rollout|recovery|trial|env|env_lib|lipm|physics|"
                         r"sensors|kinematics|kin)\.\w+\s*=[^=]|setattr\(", re.M)
    hits = [f"{path.relative_to(root)}: {m.group(0).strip()}"
            for path in sorted(root.rglob("*.py"))
            for m in pattern.finditer(path.read_text())]
    assert not hits, hits


@pytest.mark.parametrize("argv, message", [
    (["lateral", "--clear", "0.3"], "need 0 < --clear < --max-width"),
    (["lateral", "--directions", "90,east"], "not a list of degrees"),
    (["lateral", "--directions", "90,nan"], "not finite"),
    (["lateral", "--trigger", "nan"], "--trigger must be >= 0"),
    (["lateral", "--params", "/no/such/table.npz"], "/no/such/table.npz"),
    (["sagittal", "--trace", "2"], "--trace with the sagittal probe needs --first-step"),
    (["lateral", "--trace", "-1"], "--trace takes a positive impulse"),
    (["lateral", "--first-step", "0.1"], "--first-step goes with the sagittal probe"),
    (["sagittal", "--first-step", "0.1,far"], "not a list of metres"),
    (["sagittal", "--first-step", "0.1,0"], "must be positive and finite"),
    (["sagittal", "--first-step", "0.1", "--directions", "0,90"], "direction 90 has no sagittal"),
    (["sagittal", "--first-step", "0.1", "--trace", "2", "--figure", "/no/such/a.png"],
     "an existing folder"),
    (["lateral", "--set", "walk.nope=1"], "unknown config key 'walk.nope'"),
    (["lateral", "--figure", "reach.png"], "--figure reach.png: needs --trace"),
    (["lateral", "--trace", "2", "--figure", "/no/such/reach.png"], "an existing folder"),
])
def test_bad_input_exits_2_with_one_line(probe, argv, message, capsys):
    with pytest.raises(SystemExit) as exc:
        probe.main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1, err
