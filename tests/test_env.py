"""PushRecoveryEnv on MJX: Brax wrappers, the NaN guard, zero table = bare walk, signatures."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.wrappers import training
from conftest import programs_of, traces_of

from pushrec_jax import config as config_lib
from pushrec_jax.control import policy, walk
from pushrec_jax.task import env as env_lib
from pushrec_jax.task import trial

# One worker takes the module (pytest-xdist --dist loadgroup): its module-scoped
# compile runs once, not once per worker.
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group('test_env')]


@pytest.fixture(scope="module")
def env(robot):
    return env_lib.PushRecoveryEnv(config_lib.Config(), robot)


@pytest.fixture(scope="module")
def run_trials(env):
    """One table against a batch of impulses, through `trial.run_pairs`: one compile for
    every trial test here, and notebook 01's push trials (2 at the default config) load
    it from JAX's persistent cache."""
    pairs = trial.run_pairs(env)

    def run(table, impulses):
        n = impulses.shape[0]
        return pairs(jax.tree.map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), table),
                     impulses)
    return run


def test_brax_wrappers_batch_of_64_and_no_nan_for_huge_pushes(robot):
    """10x the largest impulse the bare walk survives (about 1.6 N s), drawn at random."""
    cfg = config_lib.apply_overrides(config_lib.Config(),
                                     ["push.random=true", "push.impulse_ns=16", "push.time_s=0.1"])
    env = training.wrap(env_lib.PushRecoveryEnv(cfg, robot), episode_length=40)
    state = jax.jit(env.reset)(jax.random.split(jax.random.PRNGKey(0), 64))
    assert state.obs.shape == (64, env_lib.OBS_SIZE)
    step = jax.jit(env.step)
    actions = jax.random.uniform(jax.random.PRNGKey(1), (64, env_lib.ACTION_SIZE), minval=-1)
    dones = []
    for _ in range(30):
        state = step(state, actions)
        for leaf in (state.obs, state.reward, state.pipeline_state.data.qpos):
            assert bool(jnp.all(jnp.isfinite(leaf)))
        dones.append(np.asarray(state.done))
    assert np.any(np.array(dones))  # the big pushes fell, and were reset by the wrapper
    assert 0 < np.mean(np.array(dones).any(axis=0)) < 1


def test_zero_table_reproduces_the_bare_walk(env, run_trials):
    impulses = jnp.asarray([[0.5, 0.0], [0.0, -0.8]], jnp.float32)
    _, tr = run_trials(policy.zeros(env.cfg.table), impulses)
    tick = env._tick
    zero_inputs = walk.WalkInputs.zero()

    def bare(impulse):
        data, start = jax.tree.map(lambda x: x[0], env.start_states())

        def body(c, i):
            data, loop = c
            data, loop, _ = tick(env.params, data, loop, env.command, zero_inputs,
                                 jax.random.PRNGKey(0), env.push_step(), impulse,
                                 i * env.substeps)
            return (data, loop), data.xpos[env.spec.torso_body_id]
        return jax.lax.scan(body, (data, start.loop), jnp.arange(env.n_ticks))[1]

    torso = jax.jit(jax.vmap(bare))(impulses)
    np.testing.assert_allclose(np.asarray(tr.torso_pos), np.asarray(torso), atol=1e-6, rtol=0)
    assert not np.any(np.asarray(tr.p_aux)) and not np.any(np.asarray(tr.ps_step))


FRONT_AND_SIDE = jnp.asarray([[1.2, 0.0], [0.0, 1.4]], jnp.float32)


def test_default_table_signatures_ankle_and_step(env, run_trials):
    res, tr = jax.tree.map(np.asarray, run_trials(policy.default_table(env.cfg.table),
                                                  FRONT_AND_SIDE))
    push_tick = env.push_step() // env.substeps
    # ankle: a push from behind puts p_aux ahead of the reference ZMP.
    assert tr.p_aux[0, push_tick:push_tick + 10, 0].max() > 0.005
    assert tr.p_aux[0, push_tick:push_tick + 10, 0].min() >= 0.0
    for k in range(2):
        assert not res.fell[k]
        ps = tr.ps_step[k]
        start = int(np.argmax(ps))
        assert ps.any() and start >= push_tick
        end = start + int(np.argmax(~ps[start:]))
        swing = 1 - int(tr.support[k, min(start + 2, end - 1)])
        pivot = 1 - swing
        # The walk frame sits where the soles were at the start.
        offset = tr.soles[k, 0, :, :2] - tr.feet[k, 0, :, :2]
        planned = tr.swing_end[k, start + 1, :2] + offset[swing]
        landed = tr.soles[k, end + 1, swing, :2]
        # Lands within 2.5 cm of its capture point (sideways, where the support foot rolls
        # onto its edge: 1.6 cm with a 0.28 s capture step, 2.1 cm with the quicker 0.22 s
        # one, whose swing servos lag further behind their target).
        assert np.linalg.norm(landed - planned) < 0.025, (k, landed, planned)
        # The pivot foot stayed put while the other one stepped. (Pushed from behind it rocks
        # onto its toe, which carries the sole point up to 6 mm sideways: measured 5.7 mm.)
        pivot_move = np.abs(tr.soles[k, start:end, pivot, :2] - tr.soles[k, start, pivot, :2])
        assert pivot_move.max() < 0.008
        assert np.linalg.norm(landed - tr.soles[k, start, swing, :2]) > 0.01


def test_hip_strategy_opposes_the_fall_then_returns(env, run_trials):
    """A table with only the hip strategy, lateral: θ_target toward the fall, PS_hip 1 -> 0."""
    spec = env.cfg.table
    z = policy.zeros(spec)
    hip, lat, gyro = 1, 1, 1
    table = z._replace(deadband=z.deadband.at[..., hip, lat, gyro].set(0.5),
                       punch=z.punch.at[..., hip, lat, gyro].set(0.2),
                       saturation=z.saturation.at[..., hip, lat, gyro].set(0.3))
    res, tr = jax.tree.map(np.asarray, run_trials(table, FRONT_AND_SIDE))
    side = 1  # pushed toward +y
    fired = np.flatnonzero(tr.theta_target[side, :, 1] != 0)
    assert fired.size and tr.theta_target[side, fired[0], 1] > 0     # torso bends toward +y
    ps = tr.ps_hip[side, :, 1]
    rise = int(np.argmax(ps))
    assert ps[rise] == 1 and not ps[rise:].all()                      # 1 ... then 0
    fall_back = rise + int(np.argmax(ps[rise:] == 0))
    assert np.all(ps[rise:fall_back] == 1)


def test_start_states_cache_gives_the_same_env(env, robot):
    """The start states come back from the disk cache beside JAX's persistent cache
    bit for bit; a corrupt file is recomputed and rewritten; the key follows what the
    states depend on and nothing else."""
    from pathlib import Path

    where = Path(jax.config.jax_compilation_cache_dir).parent / "starts"
    path = where / f"{env_lib.starts_cache_key(env)}.npz"
    assert path.exists()
    want = jax.tree.leaves(env.start_states())
    again = env_lib.PushRecoveryEnv(env.cfg, robot)
    assert all(np.array_equal(a, b) for a, b in zip(want, jax.tree.leaves(again.start_states())))
    with traces_of("_make_starts") as traced:   # the file's layout: once per key and process
        env_lib.PushRecoveryEnv(env.cfg, robot)
    assert not traced
    path.write_bytes(b"not an npz")
    with programs_of("tick") as lowered:
        rebuilt = env_lib.PushRecoveryEnv(env.cfg, robot)
    assert len(lowered) == 1, lowered     # one program for every tick of the settling walk
    assert all(np.array_equal(a, b)
               for a, b in zip(want, jax.tree.leaves(rebuilt.start_states())))
    with np.load(path) as z:
        assert len(z.files) == len(want)
    def key(overrides):   # an env shell: the key reads only .robot and .cfg
        shell = env_lib.PushRecoveryEnv.__new__(env_lib.PushRecoveryEnv)
        shell.robot, shell.cfg = robot, config_lib.apply_overrides(env.cfg, overrides)
        return env_lib.starts_cache_key(shell)

    assert key(["es.sigma=0.7", "table.use_ws=true", "env.trial_s=0.6",
                "env.fall_penalty=3", "recovery.mlp_deadband=0.25",
                "randomize.enabled=true"]) == key([]) == path.stem
    assert key(["walk.foot_x_m=-0.01"]) != key([]) != key(["env.walk=forward"])


def test_rules_passed_to_the_env_reach_its_tick_and_its_trials(env):
    """`PushRecoveryEnv(..., rules)` / `with_rules`: the walk step and the landing rule are
    the tick's, the policy rule the trial's; rules that only pass through build the very
    programs of the default, and a landing rule of its own moves the capture step."""
    from pushrec_jax.control import rollout

    calls = []

    def own_landing(*a):
        calls.append("landing")
        return walk.plan_landing(*a)

    def own_walk_step(*a):
        calls.append("walk_step")
        return walk.walk_step(*a)

    carry = env.reset_with(jax.random.PRNGKey(0), jnp.zeros(2), env.push_step()).pipeline_state
    action = policy.Action(jnp.zeros(2), jnp.zeros(2), jnp.asarray([0.05, 0.0]))
    program = lambda e: str(jax.make_jaxpr(e.tick)(carry, action))  # noqa: E731
    passing = env.with_rules(rollout.Rules(walk_step=own_walk_step, landing=own_landing))
    assert passing.start_states() is env.start_states()
    assert program(passing) == program(env) == program(env.with_rules(rollout.Rules()))
    assert calls == ["walk_step", "landing", "landing"]   # the step boundary, the retarget

    ahead = 0.03

    def further(*a):
        swing_end, torso_end, zmp_point = walk.plan_landing(*a)
        return swing_end.at[0].add(ahead), torso_end, zmp_point

    data, start = jax.tree.map(lambda x: x[0], env.start_states())
    inputs = walk.WalkInputs.zero()._replace(step_override=jnp.asarray(True),
                                             step_target=jnp.asarray([0.05, 0.0]),
                                             swing_leg=jnp.asarray(walk.LEFT))

    def landing_of(e):   # only the walk's part of the tick reaches the output: XLA drops MJX
        return np.asarray(jax.jit(lambda d, loop: e._tick(
            e.params, d, loop, e.command, inputs, jax.random.PRNGKey(0), -1, jnp.zeros(2),
            0)[2].swing_end)(data, start.loop))

    moved = env.with_rules(rollout.Rules(landing=further))
    np.testing.assert_allclose(landing_of(moved) - landing_of(env), [ahead, 0.0, 0.0],
                               atol=1e-6)

    class Acted(Exception):
        pass

    def act(*a):
        raise Acted

    with pytest.raises(Acted):     # the trial reads the table through the env's rule
        jax.eval_shape(lambda t: trial.run(env.with_rules(rollout.Rules(act=act)), t,
                                           jnp.zeros(2), env.push_step()),
                       policy.zeros(env.cfg.table))
