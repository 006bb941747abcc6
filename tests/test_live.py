"""The viewer's logic without a display (pushrec_jax.eval.live): keys to actions, scripts,
the live robot's ticks (the MuJoCo C trials' loop), pushes, falls and resets, the tables,
and the overlay's values."""

import dataclasses
import math

import numpy as np
import pytest

from pushrec_jax import config as config_lib
from pushrec_jax.eval import evaluate, live

# --- keys and scripts (no MuJoCo) ----------------------------------------------------------

def test_arrows_push_by_the_impulse_shown():
    assert live.key_action(live.KEY_UP, 1.3) == live.Action("push", (1.3, 0.0))
    assert live.key_action(live.KEY_LEFT, 0.7) == live.Action("push", (0.7, 90.0))
    assert live.key_action(live.KEY_DOWN, 1.0).args[1] == 180.0
    assert live.key_action(live.KEY_RIGHT, 1.0).args[1] == 270.0
    assert live.key_action(live.KEY_EQUAL, 1.0) == live.Action("impulse",
                                                               (live.IMPULSE_STEP_NS,))
    assert live.key_action(live.KEY_ENTER, 1.0) == live.Action("toggle")
    assert live.key_action(live.KEY_INSERT, 1.0) == live.Action("next_table")
    assert live.key_action(ord("W"), 1.0) is None        # the viewer's own (wireframe)
    assert len(live.key_help()) == len(live.KEYS)


def test_script_parses_in_time_order():
    s = live.parse_script("2.0:push 1.6@0, 0.5:push 1.4@90,1:walk 0.1, 1: stop,"
                          "3:table none, 3.5:walk 0.1 -0.2, 4:start, 5:reset")
    assert [t for t, _ in s] == [0.5, 1.0, 1.0, 2.0, 3.0, 3.5, 4.0, 5.0]
    assert s[0][1] == live.Action("push", (1.4, 90.0))
    assert s[1][1] == live.Action("walk", (0.1, 0.0)) and s[2][1] == live.Action("stop")
    assert s[5][1] == live.Action("walk", (0.1, -0.2))
    assert live.parse_script("0:push 1@-90")[0][1].args == (1.0, 270.0)


@pytest.mark.parametrize("text, words", [
    ("0.5:pus 1.4@90", "unknown action 'pus'"),
    ("0.5 push 1.4@90", "write it as T:ACTION"),
    ("0.5:push 1.4", "push takes J@DEG"),
    ("0.5:push 1.4@ninety", "direction 'ninety' is not a number"),
    ("0.5:push 0@90", "impulse must be in (0, 5] N s"),
    ("0.5:push 9@90", "impulse must be in (0, 5] N s"),
    ("-1:push 1@0", "time must be >= 0 s"),
    ("nan:push 1@0", "time must be finite"),
    ("1:walk", "walk takes VX [VYAW]"),
    ("1:stop now", "stop takes no arguments"),
    (" , ", "no entries"),
])
def test_bad_script_entries_are_one_line(text, words):
    with pytest.raises(live.ScriptError) as err:
        live.parse_script(text)
    msg = str(err.value)
    assert words in msg and "\n" not in msg


# --- the robot in MuJoCo C ------------------------------------------------------------------

pytestmark_mujoco = pytest.mark.xdist_group("live")


@pytest.fixture(scope="module")
def cfg():
    c = config_lib.Config()
    return dataclasses.replace(c, sim=dataclasses.replace(c.sim, dt_s=0.002))


@pytest.fixture(scope="module")
def mj_robot(cfg):
    from pushrec_jax.sim import robot as robot_lib
    return robot_lib.load(cfg.robot, dt_s=cfg.sim.dt_s)


@pytest.fixture(scope="module")
def tables(cfg, mj_robot, tmp_path_factory):
    from pushrec_jax.control import policy
    from pushrec_jax.deploy import export
    path = export.save(tmp_path_factory.mktemp("t") / "mine.npz", cfg, mj_robot,
                       policy.default_table(cfg.table, mj_robot.spec.scale))
    return live.tables(cfg, mj_robot, str(path))


def make(cfg, mj_robot, tables, table="none", **kw):
    return live.LiveRobot(cfg, mj_robot, tables, table, **kw)


@pytestmark_mujoco
def test_the_bare_walk_ticks_as_the_mujoco_trials_do(cfg, mj_robot, tables):
    """Standing, then walking forward: the live loop's state after N ticks is the MuJoCo C
    trials' (`evaluate._settled`, the same walk, sensors and servo law) bit for bit."""
    for walk_name in ("stop", "forward"):
        c = dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, walk=walk_name))
        loop = evaluate._native_loop(c, mj_robot)
        d_ref = evaluate._settled(loop, 40)[0]
        r = make(c, mj_robot, tables)
        if walk_name == "forward":
            vx = config_lib.resolved(c, mj_robot.spec.scale).env.walk_vx
            r.apply(live.Action("walk", (vx, 0.0)))
        r.run_for(40 * r.dt)
        assert r.ticks == 40 and r.physics_steps == 40 * r.substeps
        np.testing.assert_array_equal(r.data.qpos, d_ref.qpos)


@pytestmark_mujoco
def test_a_push_shows_then_a_fall_resets(cfg, mj_robot, tables):
    r = make(cfg, mj_robot, tables, "default", reset_after_s=0.5)
    r.run_for(0.5)
    ov = r.overlay()
    assert not ov.fell and ov.ws == "STOP" and ov.last_push is None
    # At rest the capture point is the CoM, inside the feet; the drawn feet lie on the
    # real soles.
    assert np.linalg.norm(ov.capture_point - ov.com) < 0.01
    soles = r.data.site_xpos[mj_robot.spec.sole_site_ids, :2]
    np.testing.assert_allclose(ov.footsteps[:2, :2], soles, atol=0.01)
    r.push(0.5, 90)
    r.tick()
    ov = r.overlay()
    assert ov.last_push == live.Push(0.5, 0.5, 90.0)   # lands in the next physics step
    assert ov.capture_point[1] > ov.com[1] + 0.005     # ξ runs ahead of the CoM, leftward
    r.run_for(1.5)
    assert not r.overlay().fell                         # a small push is survived
    r.apply(live.Action("push", (4.0, 0.0)))
    t_push = r.time_s
    for _ in range(100):
        r.tick()
        if r.fell_at is not None:
            break
    ov = r.overlay()
    assert ov.fell and 0 < ov.reset_in_s <= 0.5
    lines = dict(live.overlay_lines(ov))
    assert lines["robot"].startswith("FELL") and "4.00 N s @ 0 deg" in lines["last push"]
    resets = r.resets
    r.run_for(0.6)
    ov = r.overlay()
    assert r.resets == resets + 1 and not ov.fell          # stood up again
    assert r.time_s > t_push + 0.6                          # the clock goes on
    assert r.data.qpos[2] > 0.9 * mj_robot.spec.qpos_stand[2]


@pytestmark_mujoco
def test_commands_tables_and_reset(cfg, mj_robot, tables):
    r = make(cfg, mj_robot, tables)
    assert list(r.tables) == ["none", "default", "mine.npz"]
    r.apply(live.Action("next_table"))
    assert r.table == "default" and r.controller is tables["default"]
    r.apply(live.Action("next_table"))
    r.apply(live.Action("next_table"))
    assert r.table == "none"
    r.apply(live.Action("table", ("mine.npz",)))
    with pytest.raises(live.ScriptError, match="'other' is not one of none, default"):
        r.apply(live.Action("table", ("other",)))
    for _ in range(40):
        r.apply(live.Action("speed", (live.SPEED_STEP,)))
    assert r.command.vx == pytest.approx(r.v_hi[0])        # the walk's limit
    r.apply(live.Action("turn", (-live.TURN_STEP,)))
    assert r.command.vyaw == pytest.approx(-live.TURN_STEP)
    for _ in range(100):
        r.apply(live.Action("impulse", (-live.IMPULSE_STEP_NS,)))
    assert r.impulse_ns == live.IMPULSE_STEP_NS
    r.apply(live.Action("toggle"))
    assert r.command.walking
    r.run_for(1.0)
    ov = r.overlay()
    assert ov.ws != "STOP" and ov.table == "mine.npz"
    assert len(ov.footsteps) == 3                           # both feet and the next landing
    x0 = r.data.qpos[0]
    r.run_for(1.0)
    assert math.cos(r.heading()) > 0 and r.data.qpos[0] > x0   # it walks forward
    r.apply(live.Action("reset"))
    assert r.data.qpos[0] == mj_robot.spec.qpos_stand[0] and r.command.walking
    with pytest.raises(live.ScriptError, match="impulse must be in"):
        r.push(float("nan"), 0)


@pytestmark_mujoco
def test_a_push_after_settling_meets_what_a_trial_meets(cfg, mj_robot, tables):
    """The table takes over after the trials' warm-up, so pushes at the trials' push time
    end as `evaluate.mujoco_trials` ends them."""
    pushes = np.array([[1.0, 0.0], [0.0, -2.8]])
    fell_trials = evaluate.mujoco_trials(cfg, tables["default"], pushes, robot=mj_robot)[0]
    fell_live = []
    for push in pushes:
        r = make(cfg, mj_robot, tables, "default", reset_after_s=5.0)
        assert r.overlay().settling
        r.run_for(1.0 + r.dt)
        assert not r.overlay().settling and r.controller is tables["default"]
        r.run_for(cfg.push.time_s)
        r.push(float(np.hypot(*push)), math.degrees(math.atan2(push[1], push[0])))
        r.run_for(cfg.env.trial_s - cfg.push.time_s)
        fell_live.append(r.fell_at is not None)
    assert fell_live == list(fell_trials) == [False, True]
