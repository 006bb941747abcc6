"""Domain randomisation: draws stay in their ranges, the nominal variation changes nothing,
and randomised MJX trials differ from nominal ones while staying finite."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pushrec_jax import config as config_lib
from pushrec_jax.config import ConfigError, RandomizeConfig
from pushrec_jax.control import policy
from pushrec_jax.sim import physics
from pushrec_jax.task import env as env_lib
from pushrec_jax.task import trial

pytestmark = pytest.mark.slow


def test_draws_stay_in_range(robot):
    cfg = RandomizeConfig(enabled=True)
    v = jax.vmap(lambda k: physics.draw_variation(robot, cfg, k))(
        jax.random.split(jax.random.PRNGKey(0), 500))
    mass, fr, kp, lag = (np.asarray(x) for x in v)
    assert 0.9 <= mass.min() and mass.max() <= 1.1 and mass.std() > 0.03
    assert 0.5 <= fr.min() and fr.max() <= 1.2 and fr.max() - fr.min() > 0.5
    assert 0.85 <= kp.min() and kp.max() <= 1.15 and kp.shape == (500, robot.spec.n_joints)
    assert not lag.any()      # the lag is the env's to draw (sensors.draw_lag)


def test_nominal_variation_is_the_model(robot):
    m = robot.mjx_model
    v = physics.vary_model(m, robot.spec, physics.nominal_variation(robot))
    for f in ("body_mass", "body_inertia", "geom_friction"):
        np.testing.assert_array_equal(np.asarray(getattr(v, f)), np.asarray(getattr(m, f)))


@pytest.mark.parametrize("bad, words", [("randomize.mass_frac=1.5", "randomize.mass_frac"),
                                        ("randomize.friction=[1.2,0.5]", "randomize.friction")])
def test_bad_ranges_are_config_errors(bad, words):
    with pytest.raises(ConfigError, match=words):
        config_lib.apply_overrides(config_lib.Config(), [bad]).validate()


def test_randomised_trials_differ_and_stay_finite(robot):
    sets = ["env.trial_s=0.6", "push.time_s=0.1", "randomize.enabled=true"]
    cfg = config_lib.apply_overrides(config_lib.Config(), sets)
    env = env_lib.PushRecoveryEnv(cfg, robot)
    pushes = trial.Pushes(jnp.tile(jnp.asarray([[0.6, 0.0]], jnp.float32), (3, 1)),
                          jnp.full((3,), env.push_step(), jnp.int32), jnp.zeros(3, jnp.int32),
                          jax.random.split(jax.random.PRNGKey(3), 3))
    table = policy.default_table(cfg.table)
    nominal_v = physics.nominal_variation(robot)

    # One program for both kinds: each world's physics is the draw `trial.run` makes from
    # its key when given none (`env.draw_variation(fold_in(key, 1))`), or the nominal model.
    def one(key, nominal):
        drawn = env.draw_variation(jax.random.fold_in(key, 1))
        v = jax.tree.map(lambda n, d: jnp.where(nominal, n, d), nominal_v, drawn)
        return trial.run(env, table, pushes.impulse_ns[0], env.push_step(), 0, key, v)[1]

    keys = jnp.concatenate([pushes.key[:2], pushes.key[:2]])
    nominal = jnp.asarray([False, False, True, True])
    torso = np.asarray(jax.jit(jax.vmap(one))(keys, nominal).torso_pos)
    torso_r, torso_n = torso[:2], torso[2:]
    assert np.all(np.isfinite(torso_r))
    np.testing.assert_allclose(torso_n[0], torso_n[1], atol=1e-6)   # nominal: same physics
    assert np.abs(torso_r[0] - torso_r[1]).max() > 1e-4             # drawn: not the same
    assert np.abs(torso_r[0] - torso_n[0]).max() > 1e-4             # the same key, nominal
