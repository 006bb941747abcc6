"""The sensor latency: a lag carried as a traced number reads as a fixed one does, each
trial of one MJX program gets its own (`sensors.latency_max_ticks`), and bad ranges are
config errors."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pushrec_jax import config as config_lib
from pushrec_jax.config import ConfigError, SensorConfig
from pushrec_jax.control import policy
from pushrec_jax.sim import physics, sensors
from pushrec_jax.task import env as env_lib
from pushrec_jax.task import trial


def _stream(n, seed=0):
    rng = np.random.default_rng(seed)
    return [sensors.Readings(jnp.asarray(rng.normal(0, 1.0, 3), jnp.float32),
                             jnp.asarray(np.array([0, 0, 9.81]) + rng.normal(0, 2.0, 3),
                                         jnp.float32),
                             jnp.asarray(rng.uniform(-0.6, 0.6, 20), jnp.float32))
            for _ in range(n)]


@pytest.mark.parametrize("lag, trial_pipe", [(0, 0), (0, 2), (1, 1), (1, 3), (2, 2), (2, 3),
                                             (3, 3)])
def test_a_traced_lag_reads_as_the_fixed_latency(robot, lag, trial_pipe):
    """A state settled with the start states' long pipe at lag L, then cut to a trial's pipe
    (`with_lag`), gives tick for tick the observations of `latency_ticks` = L, and each
    reading it gives is the one L ticks old."""
    leg = jax.tree.map(jnp.asarray, robot.spec.leg)
    fixed_cfg = SensorConfig(latency_ticks=lag)
    update = jax.jit(lambda s, r: sensors.update(fixed_cfg, leg, s, r, 0, 0.02))
    r = _stream(12, seed=lag)
    fixed = sensors.init(fixed_cfg, r[0])
    ranged = sensors.init(fixed_cfg, r[0], sensors.MAX_LATENCY_TICKS)
    for t, reading in enumerate(r[1:]):
        if t == 5:      # the start of a trial: keep the pipe its range needs
            ranged = sensors.with_lag(ranged, trial_pipe, lag)
        fixed, obs_f = update(fixed, reading)
        ranged, obs_r = update(ranged, reading)
        for a, b in zip(obs_f, obs_r):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=f"tick {t}")
        np.testing.assert_array_equal(np.asarray(obs_r.theta_gyro),
                                      np.asarray(r[max(t + 1 - lag, 0)].gyro[:2]))
    assert ranged.delayed.gyro.shape == (trial_pipe, 3)


def test_a_pipe_too_short_for_the_lag_is_refused():
    r = _stream(1)[0]
    with pytest.raises(ValueError, match="cannot hold a lag of 2"):
        sensors.init(SensorConfig(latency_ticks=2), r, 1)
    with pytest.raises(ValueError, match="holds 2 readings, not 3"):
        sensors.with_lag(sensors.init(SensorConfig(latency_ticks=2), r), 3, 1)


def test_lags_are_drawn_over_the_range():
    keys = jax.random.split(jax.random.PRNGKey(0), 400)
    lags = np.asarray(jax.vmap(lambda k: sensors.draw_lag(
        SensorConfig(latency_ticks=1, latency_max_ticks=3), k))(keys))
    assert set(lags.tolist()) == {1, 2, 3} and np.bincount(lags)[1:].min() > 100
    fixed = jax.vmap(lambda k: sensors.draw_lag(SensorConfig(latency_ticks=2), k))(keys)
    assert set(np.asarray(fixed).tolist()) == {2}
    assert sensors.pipe_ticks(SensorConfig(latency_ticks=1, latency_max_ticks=3)) == 3
    assert sensors.pipe_ticks(SensorConfig(latency_ticks=2)) == 2


@pytest.mark.parametrize("sets, words", [
    (["sensors.latency_ticks=2", "sensors.latency_max_ticks=1"], "latency_ticks..3 \\(2..3\\)"),
    (["sensors.latency_max_ticks=4"], "sensors.latency_max_ticks"),
    (["sensors.latency_max_ticks=one"], "sensors.latency_max_ticks: expected an integer")])
def test_bad_latency_ranges_are_config_errors(sets, words):
    with pytest.raises(ConfigError, match=words):
        config_lib.apply_overrides(config_lib.Config(), sets).validate()


def test_none_parses_back_to_a_fixed_lag():
    cfg = config_lib.apply_overrides(config_lib.Config(), [
        "sensors.latency_max_ticks=2", "sensors.latency_max_ticks=none"]).validate()
    assert cfg.sensors.latency_max_ticks is None
    assert config_lib.from_json(config_lib.to_json(cfg)) == cfg


@pytest.mark.slow
def test_each_mjx_trial_gets_its_own_lag(robot):
    """One compiled trial program over lags 0, 1, 2 (`latency_max_ticks` = 2): in each, the
    high level's θ_gyro at tick t is the raw gyro of tick t - lag, the lag drawn from the
    push's key when no variation is given; and the start states are the default config's."""
    cfg = config_lib.apply_overrides(config_lib.Config(), [
        "env.trial_s=0.3", "push.time_s=0.1", "sensors.latency_max_ticks=2"]).validate()
    env = env_lib.PushRecoveryEnv(cfg, robot)
    assert env_lib.starts_cache_key(env) == env_lib.starts_cache_key(
        env_lib.PushRecoveryEnv._with_cfg(env, config_lib.Config()))
    table = policy.default_table(cfg.table)
    lags = jnp.arange(3, dtype=jnp.int32)

    def one(lag):
        v = physics.nominal_variation(robot, 0)._replace(latency_ticks=lag)
        return trial.run(env, table, jnp.asarray([0.6, 0.0]), env.push_step(), 0,
                         jax.random.PRNGKey(1), v)[1]

    tr = jax.jit(jax.vmap(one))(lags)
    obs, raw = np.asarray(tr.theta_gyro), np.asarray(tr.gyro)[..., :2]
    for lag in range(3):
        np.testing.assert_array_equal(obs[lag, lag:], raw[lag, :obs.shape[1] - lag])
    assert np.abs(obs[0] - obs[2]).max() > 1e-3      # the lag changes the pushed trial
    drawn = jax.vmap(lambda k: env.draw_variation(k).latency_ticks)(
        jax.random.split(jax.random.PRNGKey(2), 200))
    assert set(np.asarray(drawn).tolist()) == {0, 1, 2}
