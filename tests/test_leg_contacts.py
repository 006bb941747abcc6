"""The leg contacts (`sim.leg_contacts`: foot with foot, shank with shank, in MuJoCo C and
MJX) and the crossover step (`walk.crossover`): its landing, its path around the support
foot, the settings that need each other."""

import dataclasses

import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from pushrec_jax import config as config_lib
from pushrec_jax.config import ConfigError
from pushrec_jax.control import walk
from pushrec_jax.sim import robot as robot_lib
from pushrec_jax.task.env import PushRecoveryEnv


@pytest.fixture(scope="module")
def touching():
    return robot_lib.load(leg_contacts=True)


def _feet_into_each_other(robot):
    """MuJoCo C data with the right leg rolled in so its foot overlaps the left one."""
    m = robot.model
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key(robot.spec.description.stand_key).id)
    q = robot.spec.qpos_adr[robot.spec.leg_slice(1)]
    d.qpos[q[1]] += 0.2           # right hip roll: the foot toward +y, into the left foot
    mujoco.mj_forward(m, d)
    return d


def _pair_contacts(robot, d):
    feet = set(robot.spec.foot_geom_ids.tolist())
    return [c for c in d.contact[:d.ncon] if {c.geom1, c.geom2} == feet]


def test_leg_contacts_add_two_frictionless_pairs(robot, touching):
    assert robot.model.npair == 0 and not robot.leg_contacts
    m = touching.model
    assert m.npair == 2 and touching.leg_contacts
    names = {frozenset((m.geom(int(a)).name, m.geom(int(b)).name))
             for a, b in zip(m.pair_geom1, m.pair_geom2)}
    assert names == {frozenset(("l_foot", "r_foot")), frozenset(("l_shank", "r_shank"))}
    assert list(m.pair_dim) == [robot_lib.LEG_CONTACT_CONDIM] * 2 == [1, 1]
    # The rest of the model is the same: masses, bodies, the robot's spec.
    np.testing.assert_array_equal(m.body_mass, robot.model.body_mass)
    assert touching.spec.total_mass_kg == robot.spec.total_mass_kg


def test_feet_collide_only_with_leg_contacts(robot, touching):
    d = _feet_into_each_other(touching)
    hits = _pair_contacts(touching, d)
    assert hits and min(c.dist for c in hits) < 0          # they overlap, and it is seen
    mujoco.mj_step(touching.model, d)
    feet = set(touching.spec.foot_geom_ids.tolist())
    normal = 0.0
    for i, c in enumerate(d.contact[:d.ncon]):
        if {c.geom1, c.geom2} == feet:
            f = np.zeros(6)
            mujoco.mj_contactForce(touching.model, d, i, f)
            normal += f[0]
    assert normal > 0                                        # and pushed apart
    assert not _pair_contacts(robot, _feet_into_each_other(robot))


def test_mjx_sees_the_same_foot_contact(touching):
    import jax

    mjx = robot_lib.mjx()
    d = _feet_into_each_other(touching)
    dx = jax.jit(mjx.forward)(touching.mjx_model, mjx.put_data(touching.model, d))
    c = dx._impl.contact if hasattr(dx, "_impl") else dx.contact
    geom = np.asarray(c.geom)
    feet = set(touching.spec.foot_geom_ids.tolist())
    rows = [i for i, g in enumerate(geom) if set(g.tolist()) == feet]
    # MJX's box-box pair gives 4 candidate points, the shank capsules 1: 8 + 5 in all.
    assert len(geom) == 13 and len(rows) == 4
    c_min = min(c.dist for c in _pair_contacts(touching, d))
    assert float(np.asarray(c.dist)[rows].min()) == pytest.approx(c_min, abs=2e-4)


def test_a_robot_without_shanks_cannot_touch(tmp_path):
    desc = dataclasses.replace(robot_lib.DARWIN_HP, shank_geoms=())
    with pytest.raises(robot_lib.RobotError, match="needs 'shank_geoms'"):
        robot_lib.load(desc, leg_contacts=True)
    assert robot_lib.load(desc).model.npair == 0          # optional without the contacts
    text = (robot_lib.ROBOTS / "darwin_hp" / "robot.json").read_text()
    bad = tmp_path / "robot.json"
    bad.write_text(text.replace('"shank_geoms": ["l_shank", "r_shank"]',
                                '"shank_geoms": ["l_shank"]').replace(
        '"mjcf": "scene.xml"', f'"mjcf": "{robot_lib.ROBOTS / "darwin_hp" / "scene.xml"}"'))
    with pytest.raises(robot_lib.RobotError, match="'shank_geoms' must be a list of 2 names"):
        robot_lib.read_description(bad)


def test_settings_that_need_each_other_are_one_line(robot):
    with pytest.raises(ConfigError, match="walk.crossover=true needs sim.leg_contacts=true"):
        config_lib.apply_overrides(config_lib.Config(), ["walk.crossover=true"]).validate()
    with pytest.raises(ConfigError, match="sim.leg_contacts must be true or false"):
        dataclasses.replace(config_lib.SimConfig(), leg_contacts=1).validate()
    cfg = config_lib.apply_overrides(config_lib.Config(), ["sim.leg_contacts=true"])
    with pytest.raises(ValueError, match="loaded with leg_contacts=False"):
        PushRecoveryEnv(cfg, robot)


@pytest.fixture(scope="module")
def cross_params(spec):
    cfg = config_lib.apply_overrides(config_lib.Config(), [
        "sim.leg_contacts=true", "walk.crossover=true", "walk.capture_min_width_m=0.09"])
    return walk.walk_params(cfg.walk, spec)


def _land(p, aim, support=walk.LEFT):
    """The capture landing from the standing feet, `aim` from the support sole."""
    s = walk.initial_state(p)
    inputs = walk.WalkInputs.zero()._replace(step_target=jnp.asarray(aim, jnp.float32),
                                             step_from_sole=jnp.asarray(True))
    end, _, _ = walk.plan_landing(p, s.feet, jnp.zeros(3), support, jnp.zeros(3), inputs, True)
    return np.asarray(end[:2]) - np.asarray(s.feet[support, :2])


def test_a_landing_past_the_far_edge_crosses_in_front(walk_params, cross_params):
    p = cross_params
    clear, width = (float(x) for x in p.crossover_reach[::-1])
    far = float(p.foot_edges[walk.LEFT, 3])            # the left sole's left edge
    # Left support, the right foot steps: an aim left of the left foot crosses in front.
    rel = _land(p, (0.02, far + 0.03))
    assert rel[0] == pytest.approx(clear) and rel[1] == pytest.approx(far + 0.03)
    assert _land(p, (0.02, 0.5))[1] == pytest.approx(width)           # at most this far across
    assert _land(p, (-0.12, far + 0.03))[0] == pytest.approx(-clear)  # clearly behind: behind
    assert _land(p, (0.2, far + 0.03))[0] == pytest.approx(float(p.capture_reach[0]))
    # An aim inside the support foot keeps the own side, at least the least width away.
    assert _land(p, (0.02, far - 0.01))[1] == pytest.approx(-0.09)
    # Without the crossover no aim crosses (the walk's rule as it was).
    assert _land(walk_params, (0.02, far + 0.03))[1] == pytest.approx(
        -float(walk_params.capture_reach[1]))


def test_the_crossover_goes_around_the_support_foot(cross_params):
    p = cross_params
    s = walk.initial_state(p)
    sup, swing = walk.LEFT, walk.RIGHT
    end = s.feet[sup] + jnp.asarray([0.14, 0.06, 0.0])
    s = s._replace(active=jnp.asarray(True), support=jnp.asarray(sup), swing_end=end)
    assert bool(walk.crossing(s.feet[swing], end, s.feet[sup]))
    edges = np.asarray(p.foot_edges)
    sole = np.asarray(s.feet[sup, :2])
    half = p.ph1 + 0.5 * (p.ph2 - p.ph1)
    for ph in np.linspace(float(p.ph1), float(p.ph2), 41):
        feet, _ = walk._swing_foot(p, s, swing, jnp.asarray(ph))
        r = np.asarray(feet[swing, :2]) - sole
        overlap_x = (r[0] + edges[swing, 0] < edges[sup, 1]) & (r[0] + edges[swing, 1]
                                                                 > edges[sup, 0])
        overlap_y = (r[1] + edges[swing, 2] < edges[sup, 3]) & (r[1] + edges[swing, 3]
                                                                 > edges[sup, 2])
        assert not (overlap_x and overlap_y), f"the swing foot meets the support foot at {ph}"
        if abs(ph - half) < 1e-6:       # halfway: along, not yet across
            np.testing.assert_allclose(r, [0.14, float(s.feet[swing, 1] - sole[1])], atol=1e-6)
    # A step that does not cross keeps the one smooth path.
    s2 = s._replace(swing_end=s.feet[swing] + jnp.asarray([0.05, -0.02, 0.0]))
    assert not bool(walk.crossing(s2.feet[swing], s2.swing_end, s2.feet[sup]))


@pytest.fixture(scope="module")
def screen_probe():
    from conftest import load_script

    return load_script("analysis/crossover_screen")


@pytest.mark.parametrize("argv, message", [
    (["--variant", "oops"], "want NAME=KEY=VALUE"),
    (["--variant", "x=walk.crossover=true"], "variant x: walk.crossover=true needs sim.leg"),
    (["--directions", "90,east"], "not a list of numbers"),
    (["--magnitudes", "nan"], "not finite"),
    (["--phases", "0"], "--phases must be >= 1"),
    (["--params", "/no/such/table.npz"], "/no/such/table.npz"),
])
def test_the_screen_refuses_bad_input_in_one_line(screen_probe, argv, message, capsys):
    assert screen_probe.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1, err


@pytest.mark.slow
def test_the_walks_feet_brush_when_they_can_touch(screen_probe, capsys):
    """The bare walk's feet, 9.8 mm apart at the stance, meet in its swing once they can
    (MuJoCo C, a push too small to step for): what the walk's width costs with contacts."""
    assert screen_probe.main(["--walk", "forward", "--directions", "90", "--magnitudes", "0.05",
                              "--variant", "touching=sim.leg_contacts=true", "--json"]) == 0
    import json

    out = json.loads(capsys.readouterr().out)["variants"]["touching"]
    assert out["max_impulse_ns"] == [0.05]
    assert out["leg_contacts"]["foot"]["trials"] == 1
    assert 0 < out["leg_contacts"]["foot"]["deepest_mm"] < 10
