"""A push that blows the physics up is a fall, flagged `unstable`, in MuJoCo C and in MJX
alike: never a false survival (MuJoCo C resets the state to its keyframe and goes on), never
a NaN in any output, and MuJoCo's log file never lands in the working directory."""

import json
import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest
from conftest import CHUNK, load_script

from pushrec_jax import jsonout
from pushrec_jax.sim import physics

ABSURD_NS = (10.0, 100.0, 1000.0, 1e6)
PUSH_STEP = 25
DEMO = Path(__file__).resolve().parent.parent / "experiments" / "push_demo.py"


def strict_loads(text: str):
    """json.loads that refuses NaN, Infinity and -Infinity."""
    def refuse(token):
        raise ValueError(f"not strict JSON: {token}")
    return json.loads(text, parse_constant=refuse)


def _numbers(obj):
    if isinstance(obj, dict):
        return [x for v in obj.values() for x in _numbers(v)]
    if isinstance(obj, list):
        return [x for v in obj for x in _numbers(v)]
    return [obj] if isinstance(obj, float) else []


def _stand(robot):
    d = mujoco.MjData(robot.model)
    d.qpos[:] = robot.spec.qpos_stand
    mujoco.mj_forward(robot.model, d)
    return d


def test_mj_step_flags_the_step_that_goes_unstable_and_no_other(robot):
    m, spec = robot.model, robot.spec
    d = _stand(robot)
    flags = [physics.mj_step(m, spec, d, spec.q_stand, 1.0, (1e6, 0.0) if i == 5 else None)
             for i in range(12)]
    assert not any(flags[:5]) and any(flags[5:])
    # MuJoCo C reset the robot to qpos0 and went on: what a trial without the check saw.
    assert np.isfinite(d.qpos).all()
    d = _stand(robot)
    assert not any(physics.mj_step(m, spec, d, spec.q_stand, 1.0, (0.3, 0.0) if i == 5 else None)
                   for i in range(CHUNK))


def test_a_reset_is_seen_when_the_counter_had_counted_before(robot):
    """MuJoCo's reset zeroes the counters before counting the new warning: one that stood
    at 1 stays at 1; the time going back gives the reset away."""
    m, spec = robot.model, robot.spec
    d = _stand(robot)
    for _ in range(10):
        assert not physics.mj_step(m, spec, d, spec.q_stand, 1.0)
    d.warning.number[int(mujoco.mjtWarning.mjWARN_BADQACC)] = 1
    flags = [physics.mj_step(m, spec, d, spec.q_stand, 1.0, (1e6, 0.0) if i == 0 else None)
             for i in range(4)]
    assert d.warning.number[int(mujoco.mjtWarning.mjWARN_BADQACC)] == 1 and any(flags)


def _report(demo, robot, height, zz, stable):
    rep = demo.outcome(height, zz, stable, robot.model.opt.timestep, robot.spec.torso_height_m)
    parsed = strict_loads(jsonout.dumps(rep))
    assert "not_finite" not in parsed
    assert all(np.isfinite(_numbers(parsed)))
    return parsed


@pytest.mark.parametrize("impulse", ABSURD_NS)
def test_mujoco_c_absurd_push_is_a_fall_in_strict_json(robot, impulse):
    demo = load_script("push_demo")
    rep = _report(demo, robot, *demo.run_mujoco(robot, CHUNK, PUSH_STEP, np.array([impulse, 0])))
    assert rep["fell"] is True
    if rep["unstable"]:
        assert rep["unstable_time_s"] > PUSH_STEP * robot.model.opt.timestep


def test_mujoco_c_survival_is_untouched(robot):
    demo = load_script("push_demo")
    rep = _report(demo, robot, *demo.run_mujoco(robot, CHUNK, PUSH_STEP, np.array([0.3, 0])))
    assert rep["fell"] is False and rep["unstable"] is False and rep["unstable_time_s"] is None


def test_no_log_file_in_the_working_directory(tmp_path):
    """The case of the report: 1e6 N s in MuJoCo C said `fell: false` and left
    MUJOCO_LOG.TXT in the working directory."""
    out = subprocess.run([sys.executable, str(DEMO), "--engine", "mujoco", "--seconds", "1",
                          "--impulse-ns", "1e6", "--json"], capture_output=True, text=True,
                         timeout=300, cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-2000:]
    rep = strict_loads(out.stdout)
    assert rep["fell"] is True and rep["unstable"] is True
    assert list(tmp_path.iterdir()) == []
    assert "unstable" not in out.stderr.lower(), out.stderr


@pytest.mark.slow
@pytest.mark.xdist_group("mjx_chunk")
def test_mjx_and_mujoco_c_agree_on_absurd_pushes(robot, mjx_chunk):
    """MJX's guard (a non-finite state ends the trial) and MuJoCo C's give the same verdict
    on the same pushes, with no NaN anywhere: MJX at 1000 N s printed
    `"final_height_m": NaN`; now the steps after the blow-up do not count and the report
    says `unstable` and when."""
    demo = load_script("push_demo")
    data0 = physics.mjx_stand_data(robot)
    for impulse in ABSURD_NS:
        _, (qpos, torso, xmat, _) = mjx_chunk(data0, np.array([impulse, 0.0]), PUSH_STEP)
        qpos, torso, xmat = map(np.asarray, (qpos, torso, xmat))
        ok = np.isfinite(qpos).all(-1) & np.isfinite(torso).all(-1)
        mjx = _report(demo, robot, torso[:, 2], xmat[:, 2, 2], ok)
        c = _report(demo, robot,
                    *demo.run_mujoco(robot, CHUNK, PUSH_STEP, np.array([impulse, 0.0])))
        assert mjx["fell"] is True and c["fell"] is True, (impulse, mjx, c)
        if impulse >= 1000:
            assert mjx["unstable"] and c["unstable"], (impulse, mjx, c)


def test_mujoco_rollout_ends_as_a_fall_where_the_physics_blows_up(robot):
    """A model that blows up at once (negative joint damping): MuJoCo C would reset it to
    its keyframe every time and the walk would look finite and upright throughout."""
    import copy
    import dataclasses

    from pushrec_jax import config as config_lib
    from pushrec_jax.control import rollout, walk

    cfg = config_lib.Config()
    model = copy.deepcopy(robot.model)
    model.dof_damping[6:] = -50.0
    params = walk.walk_params(cfg.walk, robot.spec)
    cmd, inp = rollout.constant_schedule(20, walk.WalkCommand.make(0.0, 0.0, 0.0, False))
    tr = rollout.mujoco_rollout(dataclasses.replace(robot, model=model), cfg, params, cmd, inp)
    assert len(tr.finite) == 20 and not np.asarray(tr.finite).any()
    s = rollout.summarize(tr, cmd, 1.0 / cfg.sim.control_hz, robot.spec.torso_height_m)
    assert s["fell"] is True and np.isfinite(s["final_height_m"])
